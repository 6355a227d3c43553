"""Monte Carlo runs (issue 6): draws, determinism across batch sizes and workers, resume,
failed-case accounting, summary schema, window tuning. Massless lines, a few cases, one lane width
(4), so every in-process run shares one compiled ``jit(vmap(sim))``."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest
from helpers import load_chunks

import cpasjax as cj
from cpasjax import mc_cli
from cpasjax import montecarlo as mc
from cpasjax.errors import DataError

FLIGHTS = Path(__file__).parent.parent / "flights"
CDT39 = str(FLIGHTS / "CDT39")
# Ray starts its own daemons (gcs_server, raylet, ...) with subprocess fork+exec; JAX's at-fork hook
# warns about any fork once its backend runs. No JAX code runs in those children (the workers are
# fresh interpreters started by the raylet), so the warning is ignored here.
pytestmark = pytest.mark.filterwarnings(r"ignore:os\.fork\(\) was called:RuntimeWarning")
WORKER_TEST = "test_two_worker_processes_equal_single_process"
COMMON = ["--line", "massless", "--lanes", "4", "--seed", "3", "--no-plots"]


def run_cli(argv, sub="montecarlo") -> int:
    p = argparse.ArgumentParser()
    if sub == "montecarlo":
        mc_cli.add_montecarlo_parser(p)
        return mc_cli.cmd_montecarlo(p.parse_args(argv))
    mc_cli.add_window_tune_parser(p)
    return mc_cli.cmd_window_tune(p.parse_args(argv))


def assert_same_results(a: Path, b: Path) -> None:
    ra, rb = load_chunks(a), load_chunks(b)
    assert sorted(ra) == sorted(rb)
    for k in ra:
        assert np.array_equal(ra[k], rb[k], equal_nan=True), k  # bit-identical
    assert (a / "cases.csv").read_text() == (b / "cases.csv").read_text()
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    for s in (sa, sb):
        s.pop("fingerprint")
        s.pop("provenance")  # the command line and time differ; the results do not
    assert sa == sb


@pytest.fixture(scope="module")
def worker_run(tmp_path_factory):
    """The same 8 cases on 2 worker processes (Ray, else a spawn pool), started in a thread
    before anything else: the workers compile while this process compiles for ``base_run``."""
    out = tmp_path_factory.mktemp("mc") / "w2"
    box = {}

    def go():
        try:
            argv = [CDT39, "--n", "8", "--batch", "4", "--out", str(out), "--workers", "2"]
            box["rc"] = run_cli(argv + COMMON)
        except BaseException as e:  # noqa: BLE001 - re-raised by the test
            box["error"] = e

    thread = threading.Thread(target=go, daemon=True)
    thread.start()
    yield out, thread, box
    thread.join(timeout=900)


@pytest.fixture(scope="module")
def base_run(request, tmp_path_factory):
    """8 cases in 2 chunks of 4, in process (compiles the shared function). Where the worker
    test is selected, its run starts first, so both compile at the same time."""
    if any(WORKER_TEST in item.nodeid for item in request.session.items):
        request.getfixturevalue("worker_run")
    out = tmp_path_factory.mktemp("mc") / "base"
    assert run_cli([CDT39, "--n", "8", "--batch", "4", "--out", str(out), *COMMON]) == 0
    return out


# ---------------------------------------------------------------------------------------------
# draws and inputs (no simulation)
# ---------------------------------------------------------------------------------------------


def test_draws_depend_only_on_seed_and_case_index():
    names = ("cds_ft2", "cmq", "ramp_angle_deg")
    u = mc.uniforms(7, np.arange(10), names)
    assert u.shape == (10, 3) and np.all((u >= 0) & (u < 1))
    assert np.array_equal(mc.uniforms(7, np.array([6, 2]), names), u[[6, 2]])
    # a variable's draw does not depend on which other variables are dispersed
    assert np.array_equal(mc.uniforms(7, np.arange(10), ("cmq",))[:, 0], u[:, 1])
    assert not np.array_equal(mc.uniforms(8, np.arange(10), names), u)
    # the key of case i is fold_in(PRNGKey(seed), i)
    import jax

    k = jax.random.fold_in(jax.random.PRNGKey(7), 6)
    v = jax.random.uniform(jax.random.fold_in(k, mc._tag("cmq")), (), dtype=float)
    assert float(v) == u[6, 1]


def _disp(variables, correlations=None):
    doc = {"format": mc.FORMAT, "variables": variables}
    if correlations is not None:
        doc["correlations"] = correlations
    return mc.parse_dispersions(doc, 25000.0, "d.json")


def test_normal_truncated_and_correlated_dispersions():
    """normal / truncated_normal marginals and a Gaussian-copula pair: moments, truncation,
    correlation, and draws that still depend on (seed, case index) only."""
    d = _disp(
        {
            "cmq": {"distribution": "normal", "mean": 0.5, "sigma": 0.2},
            "cmq_wake": {
                "distribution": "truncated_normal",
                "mean": 5.0,
                "sigma": 1.0,
                "range": [4.0, 5.5],
            },
            "kcm_ptv": {"mode": "scale", "range": [0.9, 1.1]},
        },
        [{"variables": ["cmq", "kcm_ptv"], "rho": -0.6}],
    )
    nominal = {"cmq": 0.0, "cmq_wake": 0.0, "kcm_ptv": 2.0}
    idx = np.arange(20000)
    x = mc.draw_inputs(d, 3, idx, nominal)
    assert np.mean(x["cmq"]) == pytest.approx(0.5, abs=0.006)
    assert np.std(x["cmq"]) == pytest.approx(0.2, rel=0.02)
    w = x["cmq_wake"]
    assert w.min() >= 4.0 and w.max() <= 5.5 and np.mean(w < 4.5) > np.mean(w > 5.25)
    z = np.corrcoef(x["cmq"], x["kcm_ptv"])[0, 1]
    # uniform marginal: Pearson correlation (6 / pi) asin(rho / 2) of the copula's rho ~ 0.97 rho
    assert z == pytest.approx(-0.6 * 0.97, abs=0.02)
    assert 1.8 <= x["kcm_ptv"].min() and x["kcm_ptv"].max() <= 2.2
    part = mc.draw_inputs(d, 3, idx[[7, 19999, 3]], nominal)
    for k in x:
        assert np.array_equal(part[k], x[k][[7, 19999, 3]]), k
    # the bounds check covers every draw of an untruncated normal
    v = d.variables[[u.name for u in d.variables].index("cmq")]
    assert v.low == pytest.approx(0.5 - mc.Z_MAX * 0.2) and v.high == pytest.approx(
        0.5 + mc.Z_MAX * 0.2
    )
    assert v.drawn(np.array([0.0]))[0] == pytest.approx(v.low)


@pytest.mark.parametrize(
    ("variables", "correlations", "field"),
    [
        ({"cmq": {"distribution": "gamma"}}, None, "variables.cmq.distribution"),
        ({"cmq": {"distribution": "normal", "mean": 0.5, "sigma": 0}}, None, "variables.cmq.sigma"),
        ({"cmq": {"distribution": "normal", "sigma": 1}}, None, "variables.cmq.mean"),
        (
            {"cmq": {"distribution": "normal", "mean": 0, "sigma": 1, "range": [0, 1]}},
            None,
            "variables.cmq.range",
        ),
        (
            {"cmq": {"range": [0, 1]}},
            [{"variables": ["cmq", "ck"], "rho": 0.5}],
            "correlations[0].variables",
        ),
        (
            {"cmq": {"range": [0, 1]}, "ck": {"range": [1, 2]}},
            [{"variables": ["cmq", "ck"], "rho": 1.0}],
            "correlations[0].rho",
        ),
        (
            {"cmq": {"range": [0, 1]}, "ck": {"range": [1, 2]}, "n_fill": {"range": [3, 5]}},
            [
                {"variables": ["cmq", "ck"], "rho": 0.9},
                {"variables": ["ck", "n_fill"], "rho": 0.9},
                {"variables": ["cmq", "n_fill"], "rho": -0.9},
            ],
            "correlations",
        ),
    ],
)
def test_bad_distribution_or_correlation_named(variables, correlations, field):
    with pytest.raises(cj.DataError) as e:
        _disp(variables, correlations)
    assert e.value.field == field and "d.json" in str(e.value)


def test_default_dispersions_resolve_by_altitude():
    d25 = mc.load_dispersions(None, 24988.0)
    d35 = mc.load_dispersions(None, 35264.0)
    r25 = {v.name: (v.low, v.high) for v in d25.variables}
    r35 = {v.name: (v.low, v.high) for v in d35.variables}
    assert r25["ramp_angle_deg"] == (3.5, 5.0) and r35["ramp_angle_deg"] == (5.0, 7.0)
    assert r25["ac_rate_factor"] == tuple(cj.reference()["aircraft"]["dispersion_factor_range_nd"])
    assert r25["separation_lag_s"] == (0.04, 0.08)
    tests = cj.reference()["tests"].values()
    assert r25["cmq_wake"] == (
        min(t["table2_mated_cmq_wake_nd"] for t in tests),
        max(t["table2_mated_cmq_wake_nd"] for t in tests),
    )
    assert d25.anchor == "nominal_simulated_first_motion"


@pytest.mark.parametrize(
    "doc, field",
    [
        ({"format": "x", "variables": {}}, "format"),
        ({"format": mc.FORMAT, "variables": {"cdS": {"range": [1, 2]}}}, "variables.cdS"),
        ({"format": mc.FORMAT, "variables": {"cmq": {"range": [2, 1]}}}, "variables.cmq.range"),
        (
            {"format": mc.FORMAT, "variables": {"cmq": {"mode": "x", "range": [1, 2]}}},
            "variables.cmq.mode",
        ),
    ],
)
def test_dispersion_file_errors_name_the_field(tmp_path, doc, field):
    f = tmp_path / "d.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(DataError) as e:
        mc.load_dispersions(f, 25000.0)
    assert e.value.field == field and str(f) in str(e.value)


def test_fixed_length_rate_table_matches_mean_aircraft_rate():
    ref = cj.reference()
    t = np.linspace(-4.0, 6.0, 2001)
    lengths = set()
    for alt, fm in ((25000.0, -2.24), (25000.0, -2.0), (35264.0, -1.85)):
        tt, qq = mc.aircraft_rate_table(ref, alt, fm, np.array([0.7, 1.3]))
        lengths.add(tt.size)
        for j, f in enumerate((0.7, 1.3)):
            t_ref, q_ref = cj.mean_aircraft_rate(ref, alt, fm, f)
            a = np.interp(t, tt, qq[j], left=0.0, right=0.0)
            b = np.interp(t, t_ref, q_ref, left=0.0, right=0.0)
            assert np.allclose(a, b, atol=1e-12)
    assert len(lengths) == 1  # one table length: cases batch


# ---------------------------------------------------------------------------------------------
# runs
# ---------------------------------------------------------------------------------------------


def test_summary_schema_and_cases_table(base_run):
    s = json.loads((base_run / "summary.json").read_text())
    for key in (
        "counts",
        "failures_by_reason",
        "window_entry_fraction",
        "handover_class_fractions",
        "separation_command_s",
        "physical_separation_s",
        "min_pitch_deg",
        "max_q_dps",
        "peak_loads_lbf",
        "statistics_over",
        "aircraft_rate_anchor",
        "nominal_case",
        "dispersions",
    ):
        assert key in s, key
    c = s["counts"]
    assert c["cases"] == 8 and c["successful"] + c["window_not_entered"] + c["failed"] == 8
    assert sum(s["failures_by_reason"].values()) == c["failed"]
    assert set(s["failures_by_reason"]) >= {"max_steps reached", "non-finite state (NaN/inf)"}
    # a window never entered is an outcome, counted apart from the failures
    assert mc.WINDOW_NOT_ENTERED not in s["failures_by_reason"]
    assert s["outcomes"][mc.WINDOW_NOT_ENTERED] == c["window_not_entered"]
    assert sum(s["outcomes"].values()) == 8
    fr = s["handover_class_fractions"]
    assert set(fr) == set(mc.HANDOVER_CLASSES) and abs(sum(fr.values()) - 1.0) < 1e-12
    for k in ("p1", "p5", "p50", "p95", "p99", "min", "max", "mean", "n"):
        assert k in s["physical_separation_s"]
    assert s["min_pitch_deg"]["n"] == c["successful"]
    assert set(s["peak_loads_lbf"]) == {"extraction_line", "reposition_line", "sling_per_leg"}
    # the anchor is the nominal case's simulated first motion
    assert s["aircraft_rate_anchor"]["first_motion_s"] == pytest.approx(-2.24, abs=0.05)
    lines = (base_run / "cases.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert len(lines) == 9 and header[0] == "case"
    for col in (
        "cds_ft2",
        "ramp_angle_deg",
        "ac_rate_factor",
        "separation_lag_s",
        "first_motion_s",
        "window_entered",
        "window_entry_pitch_deg",
        "handover_alpha_deg",
        "handover_class",
        "min_pitch_deg",
        "max_q_dps",
        "peak_line_load_lbf",
        "status",
        "outcome",
    ):
        assert col in header, col
    rows = [dict(zip(header, r.split(","), strict=True)) for r in lines[1:]]
    for r in rows:  # events relative to the simulated ramp clear, inputs inside their ranges
        assert -3.0 < float(r["first_motion_s"]) < -1.5
        assert 0.04 <= float(r["separation_lag_s"]) <= 0.08
        assert 3.5 <= float(r["ramp_angle_deg"]) <= 5.0
        assert r["handover_class"] == cj.handover_class(float(r["handover_alpha_deg"]))


def test_results_in_memory_and_intervals(base_run):
    """cj.load_montecarlo: cases.csv as a DataFrame, the kept trajectories as an xarray Dataset
    (case x time, units), summary.json with Wilson 95 % intervals around every fraction and the
    provenance block."""
    run = cj.load_montecarlo(base_run)
    assert len(run.cases) == 8 and run.cases.index.name == "case"
    assert set(run.cases["handover_class"]) <= set(mc.HANDOVER_CLASSES)
    tr = run.trajectories
    assert tr["pitch_deg"].dims == ("case", "time_s") and tr.sizes["case"] == 8
    assert tr["q_dps"].attrs["units"] == "deg/s" and tr["time_s"].attrs["units"] == "s"
    assert tr.sizes["time_s"] == len(cj.default_grid(*run.manifest["arguments"]["grid"]))
    s = run.summary
    ci = s["confidence_intervals_95"]
    for c, f in s["handover_class_fractions"].items():
        lo, hi = ci["handover_class_fractions"][c]
        assert 0.0 <= lo <= f <= hi <= 1.0, c
    lo, hi = ci["window_entry_fraction"]["of_completed_cases"]
    assert lo <= s["window_entry_fraction"]["of_completed_cases"] <= hi
    prov = s["provenance"]
    assert prov["inputs"]["flight/meta.json"]["sha256"] and prov["versions"]["jax"]
    assert json.loads((base_run / "run.json").read_text())["provenance"] == prov


def test_same_seed_bit_identical_for_batch_4_and_8(base_run, tmp_path):
    out = tmp_path / "b8"
    assert run_cli([CDT39, "--n", "8", "--batch", "8", "--out", str(out), *COMMON]) == 0
    assert len(list((out / "chunks").glob("*.npz"))) == 1
    assert_same_results(base_run, out)


def test_resume_recomputes_only_missing_chunk(base_run, tmp_path, capsys):
    out = tmp_path / "resume"
    shutil.copytree(base_run, out)
    keep, gone = out / "chunks" / "chunk_00000.npz", out / "chunks" / "chunk_00001.npz"
    before = keep.stat().st_mtime_ns
    gone.unlink()
    capsys.readouterr()
    assert run_cli([CDT39, "--n", "8", "--batch", "4", "--out", str(out), *COMMON]) == 0
    err = capsys.readouterr().err
    assert "(1 on disk, 1 to run)" in err
    assert keep.stat().st_mtime_ns == before and gone.exists()
    assert_same_results(base_run, out)
    # other arguments into the same folder: refused, naming the difference
    with pytest.raises(DataError) as e:
        run_cli(
            [
                CDT39,
                "--n",
                "8",
                "--batch",
                "4",
                "--out",
                str(out),
                *COMMON[:-3],
                "--seed",
                "4",
                "--no-plots",
            ]
        )
    assert "seed 3 (on disk) vs 4 (now)" in str(e.value)


def test_failed_cases_counted_with_reason(tmp_path, monkeypatch):
    doc = json.loads(mc.default_dispersions_text())
    # CdS down to 1 % of nominal: the line tension never reaches half the weight on those cases.
    # Such a CdS is outside the dispersion bounds (rejected before compiling, tests/test_hostile);
    # the bound is widened here because this test is about how failed cases are counted.
    bounds = mc.dispersions.param_bounds
    monkeypatch.setattr(
        mc.dispersions, "param_bounds", lambda bag: {**bounds(bag), "cds_ft2": (1.0, 1000.0)}
    )
    doc["variables"]["cds_ft2"] = {"mode": "scale", "range": [0.01, 1.0]}
    f = tmp_path / "absurd.json"
    f.write_text(json.dumps(doc))
    out = tmp_path / "fail"
    assert (
        run_cli(
            [CDT39, "--n", "8", "--batch", "8", "--out", str(out), "--dispersions", str(f), *COMMON]
        )
        == 0
    )
    s = json.loads((out / "summary.json").read_text())
    lock = "lock release never reached (line tension below 0.5 x weight)"
    n_lock = s["failures_by_reason"][lock]
    assert n_lock >= 1 and s["counts"]["successful"] >= 1
    assert s["counts"]["failed"] == sum(s["failures_by_reason"].values())
    assert s["min_pitch_deg"]["n"] == s["counts"]["successful"]  # failures not averaged in
    header, *rows = (out / "cases.csv").read_text().splitlines()
    cols = header.split(",")
    status = [dict(zip(cols, r.split(","), strict=True))["status"] for r in rows]
    assert status.count(lock) == n_lock


@pytest.mark.extended  # 2 worker processes compile on a 2-core machine: ~11 min
def test_two_worker_processes_equal_single_process(base_run, worker_run):
    out, thread, box = worker_run
    thread.join(timeout=900)
    assert not thread.is_alive(), "worker run did not finish"
    if "error" in box:
        raise box["error"]
    assert box["rc"] == 0
    timing = json.loads((out / "timing.json").read_text())
    assert timing["executor"] == ("ray" if mc.ray_available() else "process")
    pids = {int(np.load(p)["pid"]) for p in (out / "chunks").glob("*.npz")}
    assert os.getpid() not in pids  # solved in worker processes
    assert_same_results(base_run, out)


def test_window_tune_small(tmp_path):
    out = tmp_path / "tune"
    argv = [CDT39, "--n", "4", "--batch", "4", "--out", str(out), "--rounds", "1", *COMMON[:-1]]
    assert run_cli(argv, sub="window-tune") == 0
    r = json.loads((out / "window_tune.json").read_text())
    f = r["heat_shield_forward_fraction"]
    assert 0.0 <= f["before"] <= f["after"] <= 1.0
    assert r["search"]["candidates_evaluated"] == 13
    assert r["reference_window"]["pitch_box_deg"] == [-11.0, 2.0]
    assert (out / "plots" / "fraction_vs_candidate.png").exists()
    assert (out / "plots" / "window_entry_before_after.png").exists()
    assert len((out / "candidates.csv").read_text().splitlines()) == 14
