"""The 6-DOF simulator (SimOptions(dof=6), cpasjax.model.sequence6, issue 16): the whole
extraction-separation sequence in 3-D equals the planar run on a shipped flight - every channel,
every event, the derived outputs - to the solver tolerance, and stays in the plane; its
trajectory.csv carries the lateral columns.

Wind and the lateral offsets (in this module so that they share its compiled simulators): a
crosswind (with a lateral CG shift and a lateral line-attach offset) from the left mirrors one
from the right, an in-plane head wind gives the planar run, the derivatives of the lateral miss
w.r.t. the crosswind and the offsets (forward mode, through every event; ``extended``) match
central differences, the 1-cosine gust profile, and the planar model's refusals."""

from __future__ import annotations

import argparse
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import grids

import cpasjax as cj
from cpasjax import config, exported, sim_cli
from cpasjax.errors import DataError
from cpasjax.io.outputs import HANDOVER_LATERAL, LATERAL, events_dict, trajectory_csv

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
#: every load of the 1 kHz grid (planar Solution.loads), x its peak: as the line load channel
LOADS_BOUND = 3e-6


def _run(fl, options, cond=None, params=None):
    """The simulation on the flight's BET frames and a 1 kHz loads grid (helpers.grids: the
    shapes test_accuracy's runs have, so the planar program is shared), padding trimmed."""
    ts, n, lts, nl = grids(fl)
    cond = cj.conditions_from_flight(fl) if cond is None else cond
    params = cj.nominal_params_for(fl) if params is None else params
    sim = cj.make_simulator(fl.configuration, options)
    return sim(params, cond, jnp.asarray(ts), jnp.asarray(lts)).trim(n, nl)


def _pair(test_id):
    fl = cj.load_flight(ROOT / "flights" / test_id)
    runs = {dof: _run(fl, cj.sim_options("lumped", dof=dof, **TIGHT)) for dof in (3, 6)}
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
    assert planar.loads and set(planar.loads) == set(six.loads)
    for k, a in planar.loads.items():  # every line and segment on the 1 kHz grid
        a, b = np.asarray(a), np.asarray(six.loads[k])
        m = np.isfinite(a)
        assert np.array_equal(m, np.isfinite(b)), k
        err = np.max(np.abs(a[m] - b[m]), initial=0.0)
        assert err <= LOADS_BOUND * max(np.max(np.abs(a[m]), initial=0.0), 1.0), (k, err)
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


# ---------------------------------------------------------------------------------------------
# wind and the lateral offsets
# ---------------------------------------------------------------------------------------------

OPT6 = cj.sim_options("lumped", dof=6, **TIGHT)
OPT3 = cj.sim_options("lumped", dof=3, **TIGHT)
FLIP = ("y_ft", "roll_deg", "yaw_deg", "p_dps", "r_dps", "ay_g", "vy_fps", "beta_deg")
#: mirror pair (crosswind 20 ft/s, CPSS CG 3 in, attach 2 in; measured 2026-12-20 with the
#: crosswind alone: in-plane az 1.4e-5 g, q 2.7e-6 deg/s, pitch 3.6e-7 deg, line load 9e-5 lbf;
#: lateral r 1.6e-5 deg/s, roll 3.6e-6 deg, y 3.5e-7 ft; events 6e-9 s): bounds ~10x
MIRROR_BOUNDS = {
    "pitch_deg": 5e-6,
    "q_dps": 5e-5,
    "ax_g": 5e-6,
    "az_g": 2e-4,
    "vx_fps": 3e-6,
    "vz_fps": 3e-6,
    "alt_ft": 3e-6,
    "x_ft": 1e-6,
    "line_load_lbf": 1e-3,
    "y_ft": 5e-6,
    "roll_deg": 5e-5,
    "yaw_deg": 5e-5,
    "p_dps": 5e-5,
    "r_dps": 2e-4,
    "ay_g": 5e-5,
    "vy_fps": 1e-5,
    "beta_deg": 2e-5,
}


@pytest.fixture(scope="module")
def cdt39():
    fl = cj.load_flight(ROOT / "flights" / "CDT39")
    ts, _, lts, _ = grids(fl)  # cj.simulate's frames and a 1 kHz loads grid (as _run)
    p0 = cj.nominal_params_for(fl)
    return fl, cj.conditions_from_flight(fl), p0, jnp.asarray(ts), jnp.asarray(lts)


def _lateral(cond, wind_y_fps, cg_y_ft=0.0, attach_y_ft=0.0, frame=None):
    """``cond`` with a crosswind W_y, a lateral CPSS CG shift and a lateral attach offset (and
    a held command frame); traced values allowed."""
    zero = 0.0 * jnp.asarray(wind_y_fps)
    c = eqx.tree_at(
        lambda c: (c.wind_fps, c.cpss_cg_y_ft, c.attach_y_ft),
        cond,
        (
            jnp.stack([zero, jnp.asarray(wind_y_fps, dtype=float), zero]),
            jnp.asarray(cg_y_ft, dtype=float),
            jnp.asarray(attach_y_ft, dtype=float),
        ),
    )
    if frame is not None:
        c = eqx.tree_at(lambda c: c.command_frame, c, jnp.asarray(float(frame)))
    return c


def _assert_mirrored(right, left):
    """Channels of a mirror pair within MIRROR_BOUNDS (FLIP ones of opposite sign, the rest
    equal, NaN at the same frames) and every event time within 1e-7 s."""
    for k, bound in MIRROR_BOUNDS.items():
        a, b = np.asarray(right.channels[k]), np.asarray(left.channels[k])
        m = np.isfinite(a)
        assert np.array_equal(m, np.isfinite(b)), k
        sign = -1.0 if k in FLIP else 1.0
        err = np.max(np.abs(a[m] - sign * b[m]))
        assert err <= bound, (k, err)
    for k, t_r in right.events.items():
        t_r, t_l = float(t_r), float(left.events[k])
        assert (np.isnan(t_r) and np.isnan(t_l)) or abs(t_r - t_l) <= 1e-7, (k, t_r, t_l)


def test_crosswind_from_the_left_mirrors_one_from_the_right(cdt39):
    fl, cond, p0, ts, lts = cdt39
    sim = cj.make_simulator("standard", OPT6)
    right = sim(p0, _lateral(cond, 20.0, 0.25, 2 / 12), ts, lts)
    before = dict(exported.STATS)
    left = sim(p0, _lateral(cond, -20.0, -0.25, -2 / 12), ts, lts)
    if exported.enabled():  # new lateral values run the same compiled program (nothing built)
        assert exported.STATS["built"] == before["built"], exported.STATS
        assert exported.STATS["loaded"] == before["loaded"], exported.STATS
        assert exported.STATS["memory"] == before["memory"] + 1, exported.STATS
    assert int(right.status) == 0 and int(left.status) == 0
    _assert_mirrored(right, left)
    # out of the plane: a real response, of opposite signs
    out_r, out_l = right.outputs, left.outputs
    assert float(out_r["handover_y_ft"]) > 1.0
    for k in ("handover_y_ft", "handover_roll_deg", "handover_yaw_deg"):
        assert abs(float(out_r[k]) + float(out_l[k])) < 1e-4, k
    assert (
        abs(float(out_r["handover_alpha_total_deg"]) - float(out_l["handover_alpha_total_deg"]))
        < 1e-4
    )
    assert np.nanmax(np.abs(np.asarray(right.channels["yaw_deg"]))) > 1.0
    ev = events_dict(right)  # events.json of cpasjax simulate --dof 6
    assert all(ev[k] == float(out_r[k]) for k in HANDOVER_LATERAL)


def test_aircraft_roll_at_release(cdt39):
    """The aircraft rolled at release (6-DOF, Conditions.aircraft_roll_deg): on the deck the
    rails hold the platform at the deck's roll; gravity's component along the deck shrinks by
    cos(phi), so the vehicle leaves the ramp later; a roll to the left mirrors one to the right
    (the lateral outputs change sign, the rest is equal); the same compiled program."""
    fl, cond, p0, ts, lts = cdt39
    sim = cj.make_simulator("standard", OPT6)

    def rolled(phi):
        return eqx.tree_at(lambda c: c.aircraft_roll_deg, cond, jnp.asarray(phi))

    level = sim(p0, cond, ts, lts)
    before = dict(exported.STATS)
    right, left = sim(p0, rolled(5.0), ts, lts), sim(p0, rolled(-5.0), ts, lts)
    if exported.enabled():
        assert exported.STATS["built"] == before["built"], exported.STATS
    assert int(right.status) == 0 and int(left.status) == 0
    t = np.asarray(right.t_s)
    deck = (t < float(right.events["aft_edge_off_s"])) & np.asarray(right.valid)
    roll = np.asarray(right.channels["roll_deg"])[deck]
    # measured 5.010-5.030 deg (the rails' compliance under the lateral weight component)
    assert np.all(np.abs(roll - 5.0) < 0.05), (roll.min(), roll.max())
    d_rc = float(right.events["ramp_clear_s"]) - float(level.events["ramp_clear_s"])
    assert 1e-3 < d_rc < 5e-3, d_rc  # measured +2.85 ms
    _assert_mirrored(right, left)
    out_r, out_l = right.outputs, left.outputs
    for k in (
        "handover_y_ft",
        "handover_roll_deg",
        "handover_yaw_deg",
        "handover_x_axis_out_of_plane_deg",
        "handover_y_axis_bank_deg",
    ):
        assert abs(float(out_r[k]) + float(out_l[k])) < 1e-4, k
    # rolled right (right wing down), the deck's centreline below the aircraft CG swings left
    assert float(out_r["handover_y_ft"]) < -0.5
    assert float(out_r["handover_roll_deg"]) > 1.0


def test_aircraft_roll_and_yaw_rates(cdt39):
    """The aircraft rolling and yawing during the deck roll (6-DOF, Conditions' roll and yaw
    rate tables): the rails turn the platform with the deck, so at the last deck frame the
    vehicle's roll and yaw are the aircraft's (the integrated rates); a roll and yaw to the left
    mirrors one to the right; zero tables are the run without them (the same program)."""
    fl, cond, p0, ts, lts = cdt39
    sim = cj.make_simulator("standard", OPT6)
    p_dps, r_dps = 1.5, 1.0  # constant over the run (the locked phase does not turn the state)

    def turning(sign):
        table = lambda v: (np.array([-10.0, 10.0]), np.array([v, v]))  # noqa: E731
        return config.with_aircraft_rates(
            cond, roll_rate=table(sign * p_dps), yaw_rate=table(sign * r_dps)
        )

    still = sim(p0, cond, ts, lts)
    before = dict(exported.STATS)
    right, left = sim(p0, turning(1.0), ts, lts), sim(p0, turning(-1.0), ts, lts)
    zero = sim(p0, config.with_aircraft_rates(cond, roll_rate=([0.0], [0.0])), ts, lts)
    if exported.enabled():
        assert exported.STATS["built"] == before["built"], exported.STATS
    assert all(int(s.status) == 0 for s in (right, left, zero))
    for k in ("pitch_deg", "q_dps", "az_g", "yaw_deg"):
        np.testing.assert_array_equal(np.asarray(zero.channels[k]), np.asarray(still.channels[k]))
    _assert_mirrored(right, left)
    # the last frame on the deck: the platform turned with the aircraft since the lock release;
    # the deck's 3-2-1 angles from the body rates (Euler's kinematics, integrated here with the
    # pitch-rate table; theta starts at the ramp angle)
    t = np.asarray(right.t_s)
    k = np.flatnonzero((t < float(right.events["aft_edge_off_s"])) & np.asarray(right.valid))[-1]
    t_fm = float(right.events["first_motion_s"])
    assert t[k] - t_fm > 1.0
    phi, theta, psi = 0.0, np.radians(float(cond.ramp_angle_deg)), 0.0
    p, r = np.radians(p_dps), np.radians(r_dps)
    h = (t[k] - t_fm) / 20000
    for tau in t_fm + h * (np.arange(20000) + 0.5):  # midpoint rule
        q = np.radians(np.interp(tau, cond.ac_rate_t_rc_s, cond.ac_rate_dps, left=0, right=0))
        qr = q * np.sin(phi) + r * np.cos(phi)
        phi, theta, psi = (
            phi + h * (p + np.tan(theta) * qr),
            theta + h * (q * np.cos(phi) - r * np.sin(phi)),
            psi + h * qr / np.cos(theta),
        )
    roll, yaw = (float(np.asarray(right.channels[c])[k]) for c in ("roll_deg", "yaw_deg"))
    # measured 2026-12-22: roll 2.8675 deg against the deck's 2.8664, yaw 1.8562 against 1.8564
    # (the rails' and contacts' compliance); p t alone would be 2.700
    assert abs(roll - np.degrees(phi)) < 0.05, (roll, np.degrees(phi))
    assert abs(yaw - np.degrees(psi)) < 0.05, (yaw, np.degrees(psi))
    assert abs(np.degrees(phi) - p_dps * (t[k] - t_fm)) > 0.1  # the tan(theta) r term counts
    # and it leaves with the deck's rates
    r_rate = float(np.asarray(right.channels["r_dps"])[k])
    assert abs(r_rate - r_dps) < 0.3 * r_dps, r_rate
    assert float(right.outputs["handover_y_ft"]) != 0.0
    with pytest.raises(ValueError, match="strictly increasing"):
        config.with_aircraft_rates(cond, yaw_rate=([0.0, 0.0], [1.0, 1.0]))


def test_handover_axis_angles_are_defined_through_vertical_pitch():
    """The hand-over's axis angles (body x out of the pitch plane, body y from the horizontal)
    are smooth through 90 deg pitch, where the 3-2-1 roll and yaw are ill-defined (a body
    tipped 2 deg out of the plane: its Euler roll swings by 28 deg between 89.5 and 90.5 deg
    pitch)."""
    from cpasjax.model import rigid6 as r6
    from cpasjax.model.dynamics6 import State6
    from cpasjax.model.sequence6 import MODEL6

    cond = cj.conditions_from_flight(cj.load_flight(ROOT / "flights" / "CDT39"))

    def outputs(pitch_deg):
        # the body tipped 2 deg out of the plane about the level x axis, then pitched
        q_tip = r6.quat_from_euler(jnp.radians(2.0), 0.0, 0.0)
        q = r6.quat_mul(q_tip, r6.quat_from_euler(0.0, jnp.radians(pitch_deg), 0.0))
        y = State6(
            body_pos_ft=jnp.zeros((1, 3)),
            body_quat=q[None],
            body_vel_fps=jnp.zeros((1, 3)),
            body_omega_rps=jnp.zeros((1, 3)),
            node_pos_ft=jnp.zeros((1, 3)),
            node_vel_fps=jnp.zeros((1, 3)),
            theta_ac_rad=jnp.zeros(()),
            phi_ac_rad=jnp.zeros(()),
            psi_ac_rad=jnp.zeros(()),
        )
        o = MODEL6.handover_outputs(y, {"alpha_total_deg": jnp.zeros(1)}, cond)
        return {k: float(v) for k, v in o.items()}

    below, above = outputs(89.5), outputs(90.5)
    assert abs(below["handover_roll_deg"] - above["handover_roll_deg"]) > 20.0
    for k in ("handover_x_axis_out_of_plane_deg", "handover_y_axis_bank_deg"):
        assert abs(below[k] - above[k]) < 1e-3, (k, below[k], above[k])
    # the tip about level x: the y axis 2 deg from horizontal at any pitch, the x axis
    # asin(sin(pitch) sin(2 deg)) out of the plane
    for th, o in ((89.5, below), (90.5, above), (30.0, outputs(30.0))):
        assert abs(o["handover_y_axis_bank_deg"] - 2.0) < 1e-9
        x_out = np.degrees(np.arcsin(np.sin(np.radians(th)) * np.sin(np.radians(2.0))))
        assert abs(o["handover_x_axis_out_of_plane_deg"] - x_out) < 1e-9


def test_head_wind_in_3d_is_the_planar_head_wind(cdt39):
    fl = cdt39[0]
    wind = (-15.0, 0.0, 4.0)  # head wind and a down-draught, ft/s
    windy = cj.with_wind(cj.conditions_from_flight(fl), wind)
    planar, six = (_run(fl, o, cond=windy) for o in (OPT3, OPT6))
    still = _run(fl, OPT3)
    assert int(planar.status) == 0 and int(six.status) == 0
    # the wind acts in the planar model (peak line load up by the higher dynamic pressure)
    assert (
        float(planar.outputs["peak_line_load_lbf"])
        > float(still.outputs["peak_line_load_lbf"]) + 100
    )
    # the planar reduction's bounds (measured with this wind: pitch 1.1e-6 deg, q 2.0e-6 deg/s,
    # az 1.4e-5 g, line load 7.8e-5 lbf, events 5.3e-10 s)
    _check(planar, six)
    assert not set(HANDOVER_LATERAL) & set(events_dict(planar))  # planar: no lateral outputs


@pytest.mark.extended  # its own compiled program: the forward-mode Jacobian (~6-8 min cold)
def test_lateral_miss_derivatives_match_central_differences(cdt39):
    """Forward mode (adjoint "forward") through every event vs central differences of the
    primal simulator, the command frame held at the logic's own (so the discrete separation
    command is the differentiable t_rc + n F): d(lateral miss, hand-over yaw)/d(W_y, CPSS CG y,
    attach y) in still air, and d(lateral miss, ramp clear)/d(W_y) in a 20 ft/s crosswind.

    Measured 2026-12-20 (CDT39, rtol 1e-9): in still air with steps (0.1 ft/s, 0.01 ft,
    0.01 ft) the six agree to 1.0e-4 (hand-over yaw w.r.t. W_y; the others to 6e-6); with
    steps 5x larger the crosswind's and the attach offset's differences are off by 20-190 %
    (the attach's of the wrong sign; the CG shift's still 3e-5): the platform meets a guide
    rail, so the map is smooth only within the 0.5 in rail clearance. In the crosswind the
    lateral miss agrees to 3.4e-4 and the ramp clear to 1.1e-3 (h = 0.1 ft/s; 4.4e-4 and 3.2e-5
    with h = 0.02 ft/s); there the offsets' differences do not converge (rail contact) and are
    not tested."""
    fl, cond, p0, ts, lts = cdt39
    sim = cj.make_simulator("standard", OPT6)
    fwd = cj.make_simulator("standard", cj.sim_options("lumped", dof=6, adjoint="forward", **TIGHT))

    def outs(s):
        return np.array(
            [float(s.outputs[k]) for k in ("handover_y_ft", "handover_yaw_deg")]
            + [float(s.events["ramp_clear_s"])]
        )

    def check(x0, h, rows, cols, rtol):
        base = sim(p0, _lateral(cond, *x0), ts, lts)
        n = (
            float(base.events["separation_command_s"]) - float(base.events["ramp_clear_s"])
        ) / cj.FRAME_S
        frame = round(n)

        def f(x):
            s = fwd(p0, _lateral(cond, x[0], x[1], x[2], frame=frame), ts)
            return jnp.stack(
                [
                    s.outputs["handover_y_ft"],
                    s.outputs["handover_yaw_deg"],
                    s.events["ramp_clear_s"],
                ]
            )

        J = np.asarray(jax.jacfwd(f)(jnp.asarray(x0)))
        for j in cols:
            e = np.eye(3)[j] * h[j]
            up, dn = (sim(p0, _lateral(cond, *(x0 + s * e), frame=frame), ts, lts) for s in (1, -1))
            assert int(up.status) == 0 and int(dn.status) == 0
            fd = (outs(up) - outs(dn)) / (2 * h[j])
            for i in rows:
                assert abs(fd[i]) > 1e-5, (i, j, fd[i])  # a real dependence
                assert J[i, j] == pytest.approx(fd[i], rel=rtol), (i, j, J[i, j], fd[i])

    still = np.zeros(3)  # W_y ft/s, CPSS CG y ft, attach y ft
    check(still, np.array([0.1, 0.01, 0.01]), rows=(0, 1), cols=(0, 1, 2), rtol=1e-3)
    check(
        np.array([20.0, 0.0, 0.0]), np.array([0.1, 0.01, 0.01]), rows=(0, 2), cols=(0,), rtol=4e-3
    )


def test_one_minus_cosine_gust_profile():
    cond = cj.with_wind(
        cj.conditions_from_flight(ROOT / "flights" / "CDT39"),
        wind_fps=(1.0, 2.0, 3.0),
        gust_fps=(0.0, 10.0, -4.0),
        gust_start_s=0.5,
        gust_length_s=2.0,
    )
    w = lambda t: np.asarray(cond.wind_at(jnp.asarray(t)))  # noqa: E731
    steady = np.array([1.0, 2.0, 3.0])
    for t in (-1.0, 0.5, 2.5, 4.0):
        np.testing.assert_allclose(w(t), steady, atol=1e-12)
    np.testing.assert_allclose(w(1.5), steady + [0.0, 10.0, -4.0], atol=1e-12)  # the peak
    np.testing.assert_allclose(w(1.0), steady + [0.0, 5.0, -2.0], atol=1e-12)  # a quarter in
    # no gust (length 0): finite, and its derivative w.r.t. the peak is 0
    still = cj.with_wind(cond, gust_length_s=0.0)
    np.testing.assert_array_equal(np.asarray(still.wind_at(jnp.asarray(1.5))), steady)
    g = jax.grad(lambda a: eqx.tree_at(lambda c: c.gust_fps, still, a).wind_at(1.5)[1])(jnp.ones(3))
    assert np.all(np.isfinite(g)) and np.all(np.asarray(g) == 0.0)
    with pytest.raises(ValueError, match="wind_fps must have shape"):
        cj.with_wind(cond, wind_fps=(1.0, 2.0))
    with pytest.raises(ValueError, match="gust_length_s must be >= 0"):
        cj.with_wind(cond, gust_length_s=-1.0)


def test_planar_model_refuses_what_it_cannot_represent(tmp_path):
    fl = cj.load_flight(ROOT / "flights" / "CDT39")
    with pytest.raises(ValueError, match=r"wind_fps\[1\] \(lateral wind"):
        cj.simulate(fl, options=OPT3, wind_fps=(0.0, 5.0, 0.0))
    with pytest.raises(ValueError, match=r"gust_fps\[1\]"):
        cj.simulate(fl, gust_fps=(0.0, 5.0, 0.0), gust_length_s=1.0)
    cond = cj.conditions_from_flight(fl)
    for name in ("cpss_cg_y_ft", "attach_y_ft", "aircraft_roll_deg"):
        c = eqx.tree_at(lambda c, n=name: getattr(c, n), cond, jnp.asarray(0.1))
        with pytest.raises(ValueError, match=name):
            cj.check_planar(c)
    cj.check_planar(cj.with_wind(cond, wind_fps=(-10.0, 0.0, 2.0)))  # in-plane: taken
    p = argparse.ArgumentParser()
    sim_cli.add_simulate_parser(p)
    args = p.parse_args([str(fl.path), "--out", str(tmp_path / "o"), "--wind-fps", "0,5,0"])
    with pytest.raises(DataError, match="--wind-fps"):
        sim_cli.cmd_simulate(args)
    with pytest.raises(ValueError, match="aircraft_roll_deg"):
        cj.simulate(fl, aircraft_roll_deg=3.0)
    args = p.parse_args([str(fl.path), "--out", str(tmp_path / "o"), "--aircraft-roll-deg", "3"])
    with pytest.raises(DataError, match="--aircraft-roll-deg"):
        sim_cli.cmd_simulate(args)
    with pytest.raises(SystemExit):  # outside +-60 deg: argparse's error
        p.parse_args([str(fl.path), "--out", str(tmp_path / "o"), "--aircraft-roll-deg", "90"])
