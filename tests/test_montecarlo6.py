"""Monte Carlo in 6-DOF (issue 16): the out-of-plane dispersions (crosswind speed and direction,
sideslip, lateral CG and line-attach offsets) and the lateral hand-over outputs; results
bit-identical across chunk sizes at one lane width; no lateral response without lateral
dispersions; the planar model refuses them. CDT39, lumped lines, 4 cases, one lane width (2),
so every run shares one compiled ``jit(vmap(sim))``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
from helpers import load_chunks

import cpasjax as cj
from cpasjax import mc_cli
from cpasjax import montecarlo as mc
from cpasjax.errors import DataError

CDT39 = str(Path(__file__).parent.parent / "flights" / "CDT39")
COMMON = ["--dof", "6", "--lanes", "2", "--seed", "5", "--n", "4"]
LATERAL = {
    "crosswind_speed_fps": {"mode": "absolute", "range": [5.0, 25.0]},
    "crosswind_from_deg": {"mode": "absolute", "range": [30.0, 150.0]},
    "sideslip_deg": {"mode": "absolute", "range": [-2.0, 2.0]},
    "cpss_cg_dy_in": {"mode": "absolute", "range": [-2.0, 2.0]},
    "attach_dy_in": {"mode": "absolute", "range": [-1.0, 1.0]},
}
IN_PLANE = {"cds_ft2": {"mode": "scale", "range": [0.9, 1.1]}}


def _disp_file(path: Path, variables: dict) -> str:
    path.write_text(json.dumps({"format": mc.FORMAT, "variables": variables}))
    return str(path)


def run_cli(argv) -> int:
    p = argparse.ArgumentParser()
    mc_cli.add_montecarlo_parser(p)
    return mc_cli.cmd_montecarlo(p.parse_args(argv))


@pytest.mark.extended  # make test-full: its own 6-DOF Monte Carlo program, ~3 min cold on 2 cores
def test_crosswind_monte_carlo_in_3d(tmp_path):
    lateral = _disp_file(tmp_path / "lateral.json", {**IN_PLANE, **LATERAL})
    a, b = tmp_path / "b2", tmp_path / "b4"
    assert run_cli([CDT39, "--batch", "2", "--out", str(a), "--dispersions", lateral, *COMMON]) == 0
    argv = [CDT39, "--batch", "4", "--out", str(b), "--dispersions", lateral, "--no-plots"]
    assert run_cli(argv + COMMON) == 0
    ra, rb = load_chunks(a), load_chunks(b)
    assert sorted(ra) == sorted(rb)
    for k in ra:
        assert np.array_equal(ra[k], rb[k], equal_nan=True), k  # bit-identical
    assert (a / "cases.csv").read_text() == (b / "cases.csv").read_text()
    header = (a / "cases.csv").read_text().splitlines()[0].split(",")
    for k in mc.LATERAL_OUTPUT_NAMES + mc.LATERAL_VARS:
        assert k in header, k
    summary = json.loads((a / "summary.json").read_text())
    assert summary["dof"] == 6 and summary["counts"]["failed"] == 0
    lat = summary["lateral_handover"]
    assert sorted(lat) == sorted(mc.LATERAL_OUTPUT_NAMES)
    assert lat["handover_y_ft"]["n"] == summary["counts"]["successful"] > 0
    # the PTV drifts with the air: to the left (y < 0) under a lateral air velocity from the
    # right (crosswind S sin(psi) + sideslip V0 tan(beta))
    y = ra["out_handover_y_ft"]
    v0 = cj.load_flight(CDT39).table1.velocity_fps  # not dispersed here
    from_right = ra["in_crosswind_speed_fps"] * np.sin(np.radians(ra["in_crosswind_from_deg"]))
    from_right = from_right + v0 * np.tan(np.radians(ra["in_sideslip_deg"]))
    strong = np.abs(from_right) > 5.0
    assert strong.any() and np.all(np.sign(y[strong]) == -np.sign(from_right[strong]))
    assert np.all(np.abs(y) > 0.1) and np.all(np.isfinite(ra["out_handover_yaw_deg"]))
    assert (a / "plots" / "lateral.png").stat().st_size > 0

    # the same model without lateral dispersions stays in the plane
    c = tmp_path / "plane"
    plane = _disp_file(tmp_path / "plane.json", IN_PLANE)
    argv = [CDT39, "--batch", "4", "--out", str(c), "--dispersions", plane, "--no-plots"]
    assert run_cli(argv + COMMON) == 0
    rc = load_chunks(c)
    for k in mc.LATERAL_OUTPUT_NAMES:
        if k != "handover_alpha_total_deg":
            assert np.max(np.abs(rc["out_" + k])) < 1e-9, k
    assert np.all(np.isfinite(rc["out_handover_alpha_total_deg"]))


def test_planar_monte_carlo_refuses_lateral_dispersions(tmp_path):
    for name in LATERAL:
        d = _disp_file(tmp_path / f"{name}.json", {name: LATERAL[name]})
        with pytest.raises(DataError, match=f"variables.{name}"):
            mc.setup(CDT39, d)  # dof 3, before anything is compiled
        with pytest.raises(DataError, match="dof 3"):
            mc.tune_window(CDT39, tmp_path / f"t_{name}", n=2, dispersions=d, plots=False)
