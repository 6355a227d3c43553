"""The 6-DOF simulator (SimOptions(dof=6), cpasjax.model.sequence6, issue 16): the whole
extraction-separation sequence in 3-D equals the planar run on a shipped flight - every channel,
every event, the derived outputs - to the solver tolerance, and stays in the plane; its
trajectory.csv carries the lateral columns."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import cpasjax as cj
from cpasjax.io.outputs import LATERAL, trajectory_csv

ROOT = Path(__file__).parent.parent
TIGHT = dict(rtol=1e-9, atol=1e-9, deck_rtol=1e-10)
#: measured (2026-12-20) on CDT39 / CDT310: pitch 1.6e-6 / 2.3e-8 deg, q 4.0e-6 / 7.6e-7 deg/s,
#: az 1.6e-5 / 2.2e-5 g, ax 4.8e-7 / 1.5e-6 g, v 5e-7 / 3.3e-7 ft/s, line load 1.0e-4 / 1.0e-2
#: lbf (of 3.8e4 / 3.7e4), events 1.5e-9 / 1.3e-10 s; the bounds are ~10x (the line load's
#: relative to its peak)
BOUNDS = {
    "pitch_deg": 2e-5,
    "q_dps": 5e-5,
    "ax_g": 2e-5,
    "az_g": 2e-4,
    "vx_fps": 1e-5,
    "vz_fps": 1e-5,
    "alt_ft": 1e-5,
    "x_ft": 1e-5,
    "line_load_lbf": 3e-6,  # x the peak load
}


def _pair(test_id):
    fl = cj.load_flight(ROOT / "flights" / test_id)
    runs = {
        dof: cj.simulate(fl, options=cj.sim_options("lumped", dof=dof, **TIGHT)) for dof in (3, 6)
    }
    return fl, runs[3], runs[6]


def _check(planar, six):
    assert int(planar.status) == 0 and int(six.status) == 0
    for k, bound in BOUNDS.items():
        a, b = np.asarray(planar.channels[k]), np.asarray(six.channels[k])
        m = np.isfinite(a)
        assert np.array_equal(m, np.isfinite(b)), k
        if k == "line_load_lbf":
            bound *= np.max(np.abs(a[m]))
        assert np.max(np.abs(a[m] - b[m])) <= bound, (k, np.max(np.abs(a[m] - b[m])))
    for k, t in planar.events.items():
        t, t6 = float(t), float(six.events[k])
        assert (np.isnan(t) and np.isnan(t6)) or abs(t - t6) <= 1e-7, (k, t, t6)
    for k in ("min_pitch_deg", "max_q_dps", "window_entry_pitch_deg", "handover_alpha_deg"):
        assert abs(float(planar.outputs[k]) - float(six.outputs[k])) <= 1e-4, k
    for k in ("roll_deg", "yaw_deg", "p_dps", "r_dps", "ay_g", "vy_fps", "y_ft", "beta_deg"):
        v = np.asarray(six.channels[k])
        assert np.nanmax(np.abs(v)) < 1e-10, (k, np.nanmax(np.abs(v)))
    assert "roll_deg" not in planar.channels


def test_standard_flight_in_3d_is_the_planar_flight():
    _, planar, six = _pair("CDT39")
    _check(planar, six)
    header = trajectory_csv(six).splitlines()[0].split(",")
    assert header[-len(LATERAL) :] == list(LATERAL)
    assert trajectory_csv(planar).splitlines()[0].split(",")[-1] == "line_load_lbf"


@pytest.mark.extended
def test_backstop_flight_in_3d_is_the_planar_flight():
    """The backstop sequence (reposition line, confluence release, EPJD) in 3-D."""
    _, planar, six = _pair("CDT310")
    _check(planar, six)


def test_dof_is_checked_and_effects_are_refused():
    with pytest.raises(ValueError, match="dof must be 3"):
        cj.sim_options("lumped", dof=4)
    fl = cj.load_flight(ROOT / "flights" / "CDT39")
    with pytest.raises(ValueError, match="effects are planar"):
        cj.simulate(fl, effects=cj.Effects(), options=cj.sim_options("lumped", dof=6, **TIGHT))
