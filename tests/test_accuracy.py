"""The default simulator (declared lumped lines, default tolerances) against a tight-tolerance
reference run of the same model: every output within the stated tolerances (issue 12).

Tolerances (:data:`TOL`): event times <= 1 ms, pitch <= 0.01 deg, pitch rate <= 0.05 deg/s,
peak line loads (1 kHz loads grid) <= 0.5 %. Reference: rtol = atol = 1e-10, deck 1e-11.
Two parameter sets on CDT39 (nominal and a perturbed one) share the two compiled functions.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pytest
from helpers import grids

import cpasjax as cj

FLIGHTS = Path(__file__).parent.parent / "flights"
TOL = {"event_s": 1e-3, "pitch_deg": 0.01, "q_dps": 0.05, "peak_load_rel": 0.005}
#: The tolerances are data (not part of the compiled function's key): the reference run reuses
#: the default simulator's compiled function (same max_steps, measured to suffice).
REFERENCE = {"rtol": 1e-10, "atol": 1e-10, "deck_rtol": 1e-11}
EVENTS = (
    "first_motion_s",
    "aft_edge_off_s",
    "cg_over_edge_s",
    "ramp_clear_s",
    "window_entry_s",
    "separation_command_s",
    "physical_separation_s",
)


@pytest.fixture(scope="module")
def runs():
    fl = cj.load_flight(FLIGHTS / "CDT39")
    cond = cj.conditions_from_flight(fl)
    p0 = cj.nominal_params_for(fl)
    ts, n, lts, nl = grids(fl)  # the shapes of test_sequence6's planar runs: one program
    default = cj.make_simulator(fl.configuration, cj.sim_options("lumped"))
    reference = cj.make_simulator(fl.configuration, cj.sim_options("lumped", **REFERENCE))
    params = [p0, p0.replace(cmq=float(p0.cmq) + 2.0, cds_ft2=float(p0.cds_ft2) * 1.1, n_fill=5.5)]
    out = []
    for p in params:
        a = jax.block_until_ready(default(p, cond, ts, lts)).trim(n, nl)
        b = jax.block_until_ready(reference(p, cond, ts, lts)).trim(n, nl)
        out.append((a, b))
    return out


@pytest.mark.slow
def test_default_simulator_matches_tight_reference(runs) -> None:
    for a, b in runs:
        assert int(a.status) == 0 and int(b.status) == 0
        assert int(b.steps) > int(a.steps)  # the reference is really tighter
        for k in EVENTS:
            ea, eb = float(a.events[k]), float(b.events[k])
            assert np.isfinite(ea) and np.isfinite(eb), k
            assert abs(ea - eb) <= TOL["event_s"], f"{k}: {ea - eb:+.2e} s"
        v = np.asarray(a.valid) & np.asarray(b.valid)
        assert v.sum() > 0.9 * v.size
        for c in ("pitch_deg", "q_dps"):
            d = np.max(np.abs(np.asarray(a.channels[c]) - np.asarray(b.channels[c]))[v])
            assert d <= TOL[c], f"{c}: max |default - reference| = {d:.3g}"
        for name, la in a.loads.items():
            pa, pb = float(np.nanmax(np.asarray(la))), float(np.nanmax(np.asarray(b.loads[name])))
            if pb > 100.0:
                assert abs(pa - pb) <= TOL["peak_load_rel"] * pb, f"{name}: {pa} vs {pb} lbf"
