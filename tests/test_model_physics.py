"""Analytic checks of the state equations (cpasjax.model.dynamics.evaluate).

Each test builds a small special set-up from the reference System / Conditions / Params (zero or
uniform density, zero gravity, frictionless level deck, steady or slowly growing CdS, undamped or
custom line networks) and checks ``evaluate`` directly or integrates it with diffrax (Tsit5, PID
controller) against a closed-form or quasi-static result. What is analytic is stated in each test.

State frame. Positions and velocities are written here in the earth frame of MODEL.md Sec. 1 and
converted to whatever inertial frame the model carries its state in (earth, or a frame translating
with the aircraft CG): ``_probe_frame`` reads the frame's origin and velocity off
``dynamics.aircraft`` (the ramp edge is aircraft CG + the REF offset, the CG flies level at V0), so
the checks do not depend on that convention. Both frames are Galilean: accelerations, forces and
energies in the frame moving with the aircraft are the same.

Uniform-density tables put the air at any altitude at the same density, so the set-ups sit near
z = 0 (small coordinates keep the relative error control of the integrator meaningful).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cpasjax
from cpasjax.config import make_conditions, mass_split
from cpasjax.model.dynamics import (
    Context,
    PhaseSpec,
    State,
    _ramp_contacts,
    aircraft,
    evaluate,
    rot,
)
from cpasjax.model.network import Network, build_network
from cpasjax.physics.lines import segment_tension_lbf

jax.config.update("jax_enable_x64", True)

REF = cpasjax.load_reference()
SYSTEM = cpasjax.system()
TEST = REF["tests"]["CDT35"]
V0 = float(TEST["velocity_fps"])
W_LBF = float(TEST["mated_mass_lbm"])  # mated weight, lbf (1 lbm weighs 1 lbf at standard g)
AC_Z = -100.0  # aircraft CG earth z in the uniform-density set-ups
CARRIED = build_network(SYSTEM, "carried", "lumped", body=0)
NN = CARRIED.n_nodes
A_S = CARRIED.seg_a_lbf_per_ft2
B_S = CARRIED.seg_b_lbf_per_ft


# ---------------------------------------------------------------------------------------------
# Set-up helpers
# ---------------------------------------------------------------------------------------------


def _f(x):
    return jnp.asarray(x, dtype=float)


def _conditions(rho=None, ramp_deg=0.0, rate=None, altitude_ft=25000.0):
    """CDT35 mass properties and speed; uniform density ``rho`` (None: US 1976); aircraft rate
    ``rate`` = (t, q_dps) table (None: zero)."""
    dens = None if rho is None else ([0.0, 60000.0], [rho, rho])
    return make_conditions(
        REF,
        altitude_ft=altitude_ft,
        velocity_fps=V0,
        ramp_angle_deg=ramp_deg,
        mated_mass_lbm=TEST["mated_mass_lbm"],
        mated_iyy_lbm_in2=TEST["mated_iyy_lbm_in2"],
        density_table=dens,
        aircraft_rate=([-100.0, 100.0], [0.0, 0.0]) if rate is None else rate,
        bag_strip_s=0.0,
    )


def _params(**kw):
    """Nominal parameters; by default inflation long past (t - t_i = 100 s: CdS = cds_ft2)."""
    kw.setdefault("t_inflation_s", -100.0)
    return cpasjax.nominal_params(REF, 25000.0, "CDT35", bag_strip_s=0.0).replace(**kw)


def _system(**kw):
    s = SYSTEM
    for name, value in kw.items():
        s = eqx.tree_at(lambda x, n=name: getattr(x, n), s, value)
    return s


def _context(ac_x0=0.0, ac_z=AC_Z, t_start=0.0):
    return Context(t_start_s=_f(t_start), t_rc_s=_f(jnp.nan), ac_x0_ft=_f(ac_x0), ac_z_ft=_f(ac_z))


def _mass(cond):
    ms = mass_split(SYSTEM, cond)
    return float(ms.mated_mass_slug), np.asarray(ms.mated_cg_ft)


@dataclass(frozen=True)
class Frame:
    """Earth origin (at t0) and earth velocity of the model's state frame."""

    origin: np.ndarray
    velocity: np.ndarray
    t0: float

    def pos_earth(self, r, t):
        return (
            np.asarray(r) + self.origin + self.velocity * (np.asarray(t)[..., None, None] - self.t0)
        )

    def vel_earth(self, v):
        return np.asarray(v) + self.velocity


def _probe_frame(cond, system, ctx) -> Frame:
    """Frame of the model's state, read off ``aircraft``: its ramp edge (position, velocity at
    t_start, deck level, rate off) against the earth-frame edge of MODEL.md Sec. 3, aircraft CG
    (ac_x0, ac_z) + REF offset, moving at (V0, 0)."""
    probe = State(
        body_pos_ft=jnp.zeros((1, 2)),
        body_theta_rad=jnp.zeros(1),
        body_vel_fps=jnp.zeros((1, 2)),
        body_q_rps=jnp.zeros(1),
        node_pos_ft=jnp.zeros((1, 2)),
        node_vel_fps=jnp.zeros((1, 2)),
        theta_ac_rad=_f(0.0),
    )
    _, edge, v_edge, _, _ = aircraft(ctx.t_start_s, probe, cond, system, ctx, rate_on=False)
    off = np.asarray(system.ramp_edge_from_ac_cg_ft)
    edge_earth = np.array([float(ctx.ac_x0_ft), float(ctx.ac_z_ft)]) + off
    frame = Frame(
        origin=edge_earth - np.asarray(edge),
        velocity=np.array([float(cond.velocity_fps), 0.0]) - np.asarray(v_edge),
        t0=float(ctx.t_start_s),
    )
    # a Galilean frame: earth (0, 0) or the aircraft's (V0, 0)
    assert np.allclose(frame.velocity, 0.0) or np.allclose(frame.velocity, [V0, 0.0])
    return frame


def _state(frame, body_pos, theta, body_vel, q, node_pos, node_vel, theta_ac=0.0) -> State:
    """State from earth-frame positions/velocities at the frame's t0."""
    return State(
        body_pos_ft=_f(np.asarray(body_pos) - frame.origin),
        body_theta_rad=_f(theta),
        body_vel_fps=_f(np.asarray(body_vel) - frame.velocity),
        body_q_rps=_f(q),
        node_pos_ft=_f(np.asarray(node_pos) - frame.origin),
        node_vel_fps=_f(np.asarray(node_vel) - frame.velocity),
        theta_ac_rad=_f(theta_ac),
    )


def _line_aft(start, seg_len):
    """Node positions of a straight horizontal chain aft of ``start`` (node i starts segment i;
    the last segment ends at ``start``)."""
    dist = np.cumsum(np.asarray(seg_len)[::-1])[::-1]
    return np.asarray(start)[None] - dist[:, None] * np.array([1.0, 0.0])


def _static_stretch(force_lbf):
    """Per-segment stretch solving A_s d^2 + B_s d = F (MODEL.md Sec. 6 force law)."""
    return (-B_S + np.sqrt(B_S**2 + 4.0 * A_S * force_lbf)) / (2.0 * A_S)


def _detached(net: Network) -> Network:
    """``net`` without segments or lumped damping: bodies and nodes all free."""
    m = net.incidence.shape[1]
    return dataclasses.replace(
        net,
        incidence=np.zeros((0, m)),
        seg_l0_ft=np.zeros(0),
        seg_a_lbf_per_ft2=np.zeros(0),
        seg_b_lbf_per_ft=np.zeros(0),
        seg_c_lbf_s_per_ft=np.zeros(0),
        seg_line=(),
        damping=np.zeros((net.n_nodes, m)),
        probes={},
    )


N_SAVE = 121  # one save-grid length for every integration, so equal specs share one compile


@eqx.filter_jit
def _solve(spec, y0, args, t1, ts, tol):
    def rhs(t, y, a):
        return evaluate(spec, t, y, *a)[0]

    def save(t, y, a):
        dy, aux = evaluate(spec, t, y, *a)
        return {"y": y, "dy": dy, "aux": aux}

    return diffrax.diffeqsolve(
        diffrax.ODETerm(rhs),
        diffrax.Tsit5(),
        0.0,
        t1,
        None,
        y0,
        args,
        saveat=diffrax.SaveAt(ts=ts, fn=save),
        stepsize_controller=diffrax.PIDController(rtol=tol, atol=tol),
        adjoint=diffrax.ForwardMode(),  # plain while loop: no reverse-mode machinery to compile
        max_steps=200_000,
    ).ys


def _integrate(spec, y0, args, t1, ts, tol):
    """Integrate evaluate(spec, ...) from 0 to t1 (Tsit5, PID rtol = atol = tol); returns
    {"y", "dy", "aux"} saved at ``ts``. Times, tolerance and every float of the set-up are traced,
    so integrations of one PhaseSpec share one compile."""
    ts = np.asarray(ts, dtype=float)
    assert ts.shape == (N_SAVE,)
    # System holds Python floats, which filter_jit would treat as static: make them arrays
    args = jax.tree_util.tree_map(lambda x: _f(x) if isinstance(x, float) else x, args)
    return _solve(spec, y0, args, _f(t1), _f(ts), _f(tol))


def _deck_static_layout(cond, ctx):
    """Vehicle at rest on a level deck with the lever-rule static penetrations (earth frame).

    Returns (body_pos, theta, p_aft, p_fwd, n_aft, n_fwd)."""
    m, cg = _mass(cond)
    w = m * SYSTEM.g_fps2
    k = SYSTEM.contact_k_lbf_per_ft
    xa, xf = float(SYSTEM.aft_corner_ft[0]), float(SYSTEM.fwd_corner_ft[0])
    n_fwd = w * (cg[0] - xa) / (xf - xa)  # lever rule about the aft corner
    n_aft = w - n_fwd
    p_aft, p_fwd = n_aft / k, n_fwd / k
    edge = np.array([float(ctx.ac_x0_ft), float(ctx.ac_z_ft)]) + np.asarray(
        SYSTEM.ramp_edge_from_ac_cg_ft
    )
    # level deck: the corners' earth z differ by p_fwd - p_aft = -sin(theta) (x_fwd - x_aft)
    theta = -np.arcsin((p_fwd - p_aft) / (xf - xa))
    origin = edge + np.array([SYSTEM.cpss_origin_from_edge_ft, p_aft])  # aft corner = CPSS origin
    body_pos = origin + np.asarray(rot(_f(theta))) @ cg
    return body_pos, theta, p_aft, p_fwd, n_aft, n_fwd


def _corner_penetrations(y, frame, t, cond, ctx):
    """Earth-frame corner penetrations below a level deck."""
    m, cg = _mass(cond)
    edge_z = float(ctx.ac_z_ft) + float(SYSTEM.ramp_edge_from_ac_cg_ft[1])
    r_cg = frame.pos_earth(np.asarray(y.body_pos_ft)[..., 0:1, :], t)[..., 0, :]
    th = np.asarray(y.body_theta_rad)[..., 0]
    out = []
    for corner in (SYSTEM.aft_corner_ft, SYSTEM.fwd_corner_ft):
        d = np.asarray(corner) - cg
        z = r_cg[..., 1] - np.sin(th) * d[0] + np.cos(th) * d[1]
        out.append(z - edge_z)
    return out


def _contact_normal_sum(y, aux, cond, system):
    """Sum of the deck normal forces (lbf, +up on the body) from the model's contact routine."""
    _, cg = _mass(cond)
    th_ac = y.theta_ac_rad
    n_deck = jnp.stack([jnp.sin(th_ac), jnp.cos(th_ac)])
    fc, _ = _ramp_contacts(
        y,
        system,
        _f(cg)[None],
        aux["edge_ft"],
        aux["v_edge_fps"],
        aux["e_deck"],
        n_deck,
        aux["q_ac_rps"],
    )
    return -float(fc[0] @ n_deck)


# ---------------------------------------------------------------------------------------------
# 1. Free fall in vacuum
# ---------------------------------------------------------------------------------------------


def _free_fall_state(frame, slack_line: bool, cond):
    """Mated body pitched 0.1 rad, moving at (V0 + 3, 12) ft/s with q = 0; nodes moving with it,
    far away in a row, or as the real line slack (straight, horizontal through the EFTC, every
    segment at half its unstretched length)."""
    m, cg = _mass(cond)
    theta, v = 0.1, np.array([V0 + 3.0, 12.0])
    body_pos = np.array([40.0, 0.0])
    eftc = body_pos + np.asarray(rot(_f(theta))) @ (np.asarray(SYSTEM.eftc_ft) - cg)
    if slack_line:
        nodes = _line_aft(eftc, 0.5 * CARRIED.seg_l0_ft)
    else:
        nodes = np.stack([np.linspace(-400.0, -100.0, NN), np.full(NN, -30.0)], -1)
    y0 = _state(frame, body_pos[None], [theta], v[None], [0.0], nodes, np.tile(v, (NN, 1)))
    return y0, body_pos, v, theta, eftc


def test_vacuum_free_fall():
    """Zero density, 'free_mated', no line (custom network: the carried nodes with no segment and
    no lumped damping). Analytic: the mated body and every node fall with
    r(t) = r0 + v0 t + (0, g) t^2 / 2 (1e-6 ft over 2 s; derivative (0, g) to 1e-12 at t = 0) and
    the body does not rotate (q = 0 and theta constant, exactly)."""
    cond, ctx, params = _conditions(rho=0.0), _context(), _params()
    frame = _probe_frame(cond, SYSTEM, ctx)
    spec = PhaseSpec("free_mated", _detached(CARRIED), 1)
    y0, r0, v0, th0, _ = _free_fall_state(frame, False, cond)
    g = np.array([0.0, SYSTEM.g_fps2])
    dy, _ = evaluate(spec, 0.0, y0, params, cond, SYSTEM, ctx)
    np.testing.assert_allclose(dy.body_vel_fps, g[None], rtol=0, atol=1e-12)
    np.testing.assert_allclose(dy.node_vel_fps, np.tile(g, (NN, 1)), rtol=0, atol=1e-12)
    assert float(dy.body_q_rps[0]) == 0.0

    ts = np.linspace(0.0, 2.0, N_SAVE)
    y = _integrate(spec, y0, (params, cond, SYSTEM, ctx), 2.0, ts, 1e-10)["y"]
    r = frame.pos_earth(y.body_pos_ft, ts)[:, 0]
    np.testing.assert_allclose(r, r0 + v0 * ts[:, None] + 0.5 * g * ts[:, None] ** 2, atol=1e-6)
    rn = frame.pos_earth(y.node_pos_ft, ts)
    fall = v0 * ts[:, None, None] + 0.5 * g * ts[:, None, None] ** 2
    np.testing.assert_allclose(rn, rn[0][None] + fall, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(y.body_theta_rad), th0)
    np.testing.assert_array_equal(np.asarray(y.body_q_rps), 0.0)


def test_slack_line_tension_floor():
    """Zero density, 'free_mated', the real carried line slack around a falling body (every segment
    at half its length, all moving together).

    Declared (MODEL.md Sec. 6): T = 0 for delta <= 0, so a = (0, g) and dq/dt = 0. Implementation:
    ``segment_tension_lbf`` floors the tension smoothly with ``smooth_relu(raw, 1 lbf)``, so every
    slack segment carries 0.5 lbf. Pinned here: each slack tension is in [0.5, 0.5 + 1e-4] lbf and
    the body's derivative is exactly that pull at the EFTC (horizontal here, toward the line):
    a_z = g (1e-12), a_x = -T / m and dq/dt = r_z (-T) / Iyy (1e-9 relative); a_x ~ -5e-4 ft/s^2,
    dq/dt ~ -3e-5 rad/s^2, i.e. ~1e-3 ft and ~7e-5 rad after 2 s."""
    cond, ctx, params = _conditions(rho=0.0), _context(), _params()
    frame = _probe_frame(cond, SYSTEM, ctx)
    spec = PhaseSpec("free_mated", CARRIED, 1)
    y0, r0, _, _, eftc = _free_fall_state(frame, True, cond)
    dy, aux = evaluate(spec, 0.0, y0, params, cond, SYSTEM, ctx)
    tension = np.asarray(aux["tension_lbf"])
    assert np.all((tension >= 0.5) & (tension <= 0.5 + 1e-4)), tension
    m, _ = _mass(cond)
    iyy = float(mass_split(SYSTEM, cond).mated_iyy_slug_ft2)
    t_last = float(tension[-1])
    assert float(dy.body_vel_fps[0, 1]) == pytest.approx(SYSTEM.g_fps2, rel=0, abs=1e-12)
    assert float(dy.body_vel_fps[0, 0]) == pytest.approx(-t_last / m, rel=1e-9)
    rel_z = (eftc - r0)[1]
    assert float(dy.body_q_rps[0]) == pytest.approx(rel_z * (-t_last) / iyy, rel=1e-9)


# ---------------------------------------------------------------------------------------------
# 2. Towing: first motion, steady pull on a frictionless level deck
# ---------------------------------------------------------------------------------------------


def _tow_setup(rho, g_fps2=0.0, **param_kw):
    """Locked vehicle (theta 0) with the carried line straight aft of the EFTC, all at V0."""
    params = _params(**param_kw)
    cond, ctx, system = _conditions(rho=rho), _context(), _system(g_fps2=g_fps2)
    frame = _probe_frame(cond, system, ctx)
    _, cg = _mass(cond)
    origin = np.array([0.0, AC_Z]) + np.array([10.0, 9.0])  # CPSS origin, earth
    eftc = origin + np.asarray(SYSTEM.eftc_ft)
    v = np.array([V0, 0.0])
    y0 = _state(
        frame,
        (origin + cg)[None],
        [0.0],
        v[None],
        [0.0],
        _line_aft(eftc, CARRIED.seg_l0_ft),
        np.tile(v, (NN, 1)),
    )
    return PhaseSpec("locked", CARRIED, 1), y0, (params, cond, system, ctx), frame, eftc


def test_locked_first_motion_time_quasi_static():
    """Locked vehicle, g = 0, uniform density, CdS(t) = CdS (t / t_f)^2 (expopen 2, Ck 1,
    t_f = n D0 / V = 4 s) with steady drag D_ss = 1/2 rho V0^2 CdS = W (mated weight, lbf): the
    EFTC tension reaches the release threshold 0.5 W at the time predicted analytically.

    Analytic (quasi-static, massless line, tethered chute): T(t) = 1/2 rho CdS(t) V_c^2 with the
    chute air speed V_c = V0 - dL/dt, L = line stretch, T = A L^2 + B L (whole-line A, B). Zeroth
    order t0 = t_f sqrt(0.5 W / D_ss); first order in (dL/dt) / V0: t* = t0 (1 + Ldot / V0),
    Ldot = (dT/dt) / (2 A L + B), dT/dt = 2 T / t0 (T ~ t^2). The neglected terms (chute inertia
    m_c Lddot ~ 10 lbf, segment damping c_s Ldot / 11 ~ 4 lbf, the second-order speed term, the
    line's dynamic lag ~ 4 D_ss / (t_f omega)^2) are each below 1e-3 of the 0.5 W crossing
    tension, i.e. below 5e-4 of t* (T ~ t^2): tolerance 5e-4 of t* (measured 4e-5; the zeroth
    order alone is off by 1.1 %). The crossing is interpolated between 1 ms frames."""
    rho, t_f = 1.0e-3, 4.0
    spec, y0, args, _, _ = _tow_setup(
        rho,
        cds_ft2=W_LBF / (0.5 * rho * V0**2),
        expopen=2.0,
        ck=1.0,
        n_fill=t_f * V0 / SYSTEM.chute_d0_ft,  # Eq. 28: t_f = n D0 / V_i
        t_inflation_s=0.0,
    )
    ts = np.linspace(2.80, 2.92, N_SAVE)
    sol = _integrate(spec, y0, args, ts[-1], ts, 1e-9)
    threshold = SYSTEM.release_fraction_of_weight * W_LBF  # 0.5 x weight (Eq. 32 text)
    g = np.asarray(sol["aux"]["tension_lbf"][:, -1]) - threshold
    k = int(np.argmax(g >= 0.0))
    assert g[0] < 0.0 and k > 0, "crossing outside the frames"
    t_sim = ts[k - 1] + (ts[k] - ts[k - 1]) * (-g[k - 1]) / (g[k] - g[k - 1])

    a_line = float(SYSTEM.extraction_line.a_lbf_per_ft2)
    b_line = float(SYSTEM.extraction_line.b_lbf_per_ft)
    t_half = threshold
    stretch = (-b_line + np.sqrt(b_line**2 + 4 * a_line * t_half)) / (2 * a_line)
    t0 = t_f * np.sqrt(t_half / W_LBF)
    ldot = (2.0 * t_half / t0) / (2.0 * a_line * stretch + b_line)
    t_pred = t0 * (1.0 + ldot / V0)
    assert abs(t_sim - t_pred) <= 5e-4 * t_pred, (t_sim, t_pred, t0)
    assert abs(t_sim - t0) > 3 * abs(t_sim - t_pred)  # the first-order correction is resolved


def test_deck_pull_frictionless_level_deck():
    """Deck phase, level deck (ramp 0, aircraft rate 0), mu = 0, uniform density, CdS steady
    (inflation 100 s ago): vehicle on the deck at the lever-rule static penetrations, the line
    straight aft at the quasi-static stretch for the drag F = 1/2 rho V0^2 CdS = 20,000 lbf.

    At the start the contacts carry the weight: sum N = m g within 0.1 %, |a_z| < 1e-3 g.
    Analytic, instant by instant (0.6 s, 121 frames): with mu = 0 the deck forces are normal
    (vertical), so the along-deck acceleration is exactly the x component of the EFTC segment's
    tension over the mass (1e-9 relative). Quasi-static: the whole system (vehicle + line + chute,
    M_tot) decelerates rigidly at a = -D(t) / M_tot, D from the chute's own air speed. The release
    from the uniform-tension layout excites a line oscillation (initial error 0.8 %, the line +
    chute mass fraction); over 0.1..0.6 s a_x matches within 0.5 % at every frame and 0.2 % on
    average (measured 0.21 % and 0.04 %). Vertically the vehicle stays on the deck: mean a_z over
    0.1..0.6 s within 1e-3 g of 0."""
    rho, force = 1.0e-3, 20000.0
    cds = force / (0.5 * rho * V0**2)
    cond, ctx = _conditions(rho=rho), _context()
    params, system = _params(cds_ft2=cds), _system(friction_mu=0.0)
    frame = _probe_frame(cond, system, ctx)
    m, cg = _mass(cond)
    w = m * SYSTEM.g_fps2
    body, theta, _, _, _, _ = _deck_static_layout(cond, ctx)
    eftc = body + np.asarray(rot(_f(theta))) @ (np.asarray(SYSTEM.eftc_ft) - cg)
    nodes = _line_aft(eftc, CARRIED.seg_l0_ft + _static_stretch(force))
    v = np.array([V0, 0.0])
    y0 = _state(frame, body[None], [theta], v[None], [0.0], nodes, np.tile(v, (NN, 1)))
    spec = PhaseSpec("deck", CARRIED, 1)
    args = (params, cond, system, ctx)

    dy, aux = evaluate(spec, 0.0, y0, *args)
    assert abs(float(dy.body_vel_fps[0, 1])) < 1e-3 * SYSTEM.g_fps2
    assert abs(_contact_normal_sum(y0, aux, cond, system) / w - 1.0) < 1e-3

    ts = np.linspace(0.0, 0.6, N_SAVE)
    sol = _integrate(spec, y0, args, 0.6, ts, 1e-9)
    y, dy, aux = sol["y"], sol["dy"], sol["aux"]
    th = np.asarray(y.body_theta_rad[:, 0])
    d_e = np.asarray(SYSTEM.eftc_ft) - cg
    rel = np.stack(
        [np.cos(th) * d_e[0] + np.sin(th) * d_e[1], -np.sin(th) * d_e[0] + np.cos(th) * d_e[1]], -1
    )
    r_eftc = frame.pos_earth(y.body_pos_ft, ts)[:, 0] + rel
    r_last = frame.pos_earth(y.node_pos_ft, ts)[:, -1]
    u = (r_eftc - r_last) / np.linalg.norm(r_eftc - r_last, axis=-1, keepdims=True)
    t_vec = -np.asarray(aux["tension_lbf"][:, -1])[:, None] * u  # force of the line on the EFTC
    a_x = np.asarray(dy.body_vel_fps[:, 0, 0])
    np.testing.assert_allclose(a_x, t_vec[:, 0] / m, rtol=1e-9, atol=1e-9 * np.abs(a_x).max())

    v_c = frame.vel_earth(y.node_vel_fps)[:, CARRIED.drag_node]
    drag = 0.5 * rho * np.sum(v_c**2, -1) * cds
    m_tot = m + CARRIED.node_mass_slug.sum()
    late = ts >= 0.1
    rigid = -drag / m_tot
    assert np.abs(a_x[late] / rigid[late] - 1.0).max() < 5e-3
    assert abs(a_x[late].mean() / rigid[late].mean() - 1.0) < 2e-3
    assert abs(np.asarray(dy.body_vel_fps[:, 0, 1])[late].mean()) < 1e-3 * SYSTEM.g_fps2


# ---------------------------------------------------------------------------------------------
# 3. Static stretch of the lumped line
# ---------------------------------------------------------------------------------------------


def test_lumped_line_static_stretch():
    """Locked vehicle, g = 0, uniform density, steady CdS: a constant end force F = 20,000 lbf once
    the chute tows at the aircraft speed (drag 1/2 rho V0^2 CdS). From the straight unstretched line
    (all at V0) the line and chute oscillate and settle (chute mode damped by the speed dependence
    of the drag, line modes by the lumped damping). Analytic: after 3 s every segment's stretch
    solves A_s d^2 + B_s d = F (A_s = 121 A, B_s = 11 B from the network) to 1e-5 relative, the
    total length is L0 + sum d to 1e-4 ft, the EFTC tension equals the drag at the chute's current
    speed to 1e-5 and the chute moves at the aircraft speed (1e-3 ft/s)."""
    rho, force = 1.0e-3, 20000.0
    cds = force / (0.5 * rho * V0**2)
    spec, y0, args, frame, eftc = _tow_setup(rho, cds_ft2=cds)
    ts = np.linspace(2.0, 3.0, N_SAVE)
    sol = _integrate(spec, y0, args, 3.0, ts, 1e-9)
    y = jax.tree_util.tree_map(lambda x: x[-1], sol["y"])
    tension = np.asarray(sol["aux"]["tension_lbf"][-1])
    v = np.array([V0, 0.0])
    pts = np.concatenate([frame.pos_earth(y.node_pos_ft, 3.0), eftc[None] + v * 3.0], 0)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=-1)
    d_exact = _static_stretch(force)
    np.testing.assert_allclose(seg - CARRIED.seg_l0_ft, d_exact, rtol=1e-5)
    assert abs(seg.sum() - (CARRIED.seg_l0_ft.sum() + d_exact.sum())) < 1e-4
    v_c = frame.vel_earth(y.node_vel_fps)[CARRIED.drag_node]
    np.testing.assert_allclose(v_c, v, rtol=0, atol=1e-3)
    drag = 0.5 * rho * float(np.sum(v_c**2)) * cds
    np.testing.assert_allclose(tension, drag, rtol=1e-5)


# ---------------------------------------------------------------------------------------------
# 4. Energy of an undamped line
# ---------------------------------------------------------------------------------------------


def _undamped(net: Network) -> Network:
    return dataclasses.replace(
        net,
        seg_c_lbf_s_per_ft=np.zeros_like(net.seg_c_lbf_s_per_ft),
        damping=np.zeros_like(net.damping),
    )


def _segment_stretch(net, y, frame, t, cond):
    """(frames, S) stretch of every segment of ``net`` (attach points on body 0)."""
    _, cg = _mass(cond)
    th = np.asarray(y.body_theta_rad)[:, 0]
    r_cg = frame.pos_earth(y.body_pos_ft, t)[:, 0]
    d = np.asarray(net.attach_point_ft) - cg
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    r_att = r_cg[:, None] + np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)
    pts = np.concatenate([frame.pos_earth(y.node_pos_ft, t), r_att], 1)
    return np.linalg.norm(np.einsum("sm,tmk->tsk", net.incidence, pts), axis=-1) - net.seg_l0_ft


def _kinetic(net, y, frame):
    """Node kinetic energy in the frame moving with the locked vehicle (V0, 0)."""
    v = frame.vel_earth(y.node_vel_fps) - np.array([V0, 0.0])
    return 0.5 * np.sum(net.node_mass_slug[None, :, None] * v**2, axis=(1, 2))


def _declared_potential(net, delta):
    d = np.maximum(delta, 0.0)
    return np.sum(net.seg_a_lbf_per_ft2 * d**3 / 3 + net.seg_b_lbf_per_ft * d**2 / 2, -1)


def test_undamped_taut_line_conserves_energy():
    """Undamped line (seg_c = 0, lumped damping 0), g = 0, zero density, both ends pinned to the
    locked vehicle (custom network: the chute end of the first segment moved to a second attach
    point; the chute node is left free and unloaded). Pre-stretched 0.5 ft per segment, the 10
    masses displaced along (0.3 ft half-sine) and across (0.5 ft full sine) the line and released
    at rest; every segment stays taut. Kinetic + spring energy, U = sum A_s d^3 / 3 + B_s d^2 / 2,
    is conserved over 1 s (~20 periods of the slowest mode) to 1e-8 of the total and 1e-6 of the
    exchanged (peak kinetic) energy, with rtol = atol = 1e-10."""
    cond, ctx, params, system = _conditions(rho=0.0), _context(), _params(), _system(g_fps2=0.0)
    frame = _probe_frame(cond, system, ctx)
    _, cg = _mass(cond)
    n_att = len(CARRIED.attach_names)
    inc = np.concatenate([CARRIED.incidence, np.zeros((CARRIED.n_segments, 1))], 1)
    inc[0, CARRIED.drag_node] = 0.0
    inc[0, -1] = -1.0  # the first segment now starts at the anchor
    delta0 = 0.5
    span = CARRIED.seg_l0_ft.sum() + CARRIED.n_segments * delta0
    eftc_b = np.asarray(SYSTEM.eftc_ft)
    net = dataclasses.replace(
        _undamped(CARRIED),
        attach_names=(*CARRIED.attach_names, "anchor"),
        attach_body=np.zeros(n_att + 1, dtype=int),
        attach_point_ft=np.concatenate([CARRIED.attach_point_ft, [eftc_b - [span, 0.0]]]),
        incidence=inc,
        damping=np.zeros((NN, inc.shape[1])),
        probes={},
    )
    origin = np.array([0.0, AC_Z]) + np.array([10.0, 9.0])
    anchor = origin + eftc_b - [span, 0.0]
    i = np.arange(1, NN)
    x = anchor[0] + np.cumsum(CARRIED.seg_l0_ft + delta0)[:-1] + 0.3 * np.sin(np.pi * i / NN)
    z = anchor[1] + 0.5 * np.sin(2 * np.pi * i / NN)
    nodes = np.concatenate([[origin + [-400.0, 0.0]], np.stack([x, z], -1)])
    v = np.array([V0, 0.0])
    y0 = _state(frame, (origin + cg)[None], [0.0], v[None], [0.0], nodes, np.tile(v, (NN, 1)))
    spec = PhaseSpec("locked", net, 1)
    ts = np.linspace(0.0, 1.0, N_SAVE)
    y = _integrate(spec, y0, (params, cond, system, ctx), 1.0, ts, 1e-10)["y"]
    delta = _segment_stretch(net, y, frame, ts, cond)
    assert delta.min() > 0.1  # taut throughout
    kin = _kinetic(net, y, frame)
    energy = kin + _declared_potential(net, delta)
    assert np.abs(energy - energy[0]).max() <= 1e-8 * energy[0]
    assert np.abs(energy - energy[0]).max() <= 1e-6 * kin.max()
    assert kin.max() > 1e-2 * energy[0]  # a real exchange took place


def _implementation_potential(a, b):
    """U(d) = integral_0^d T(x) dx of the model's smoothed tension law (rate 0), tabulated."""
    grid = np.concatenate(
        [
            np.linspace(-20.0, -1e-3, 40001)[:-1],
            np.linspace(-1e-3, 1e-3, 20001)[:-1],
            np.linspace(1e-3, 5.0, 40001),
        ]
    )
    t = np.asarray(segment_tension_lbf(_f(grid), 0.0, a, b, 0.0))
    u = np.concatenate([[0.0], np.cumsum(0.5 * (t[1:] + t[:-1]) * np.diff(grid))])
    u -= np.interp(0.0, grid, u)
    return lambda d: np.interp(d, grid, u)


def test_undamped_released_line_energy_and_slack_floor():
    """Undamped carried line, g = 0, zero density, EFTC on the locked vehicle and the chute free:
    stretched 0.5 ft per segment and released at rest. The line snaps back and goes slack.

    (a) The model's line force is conservative: kinetic + sum U_impl(d), U_impl the integral of
    the implemented (smoothed) tension law, is conserved to 1e-6 over 1 s.
    (b) Against the declared law (T = 0 when slack) the energy is not conserved: it grows by the
    work of the 0.5 lbf slack-tension floor, E_decl - E0 = 0.5 lbf x (sum of slack lengths), to
    1e-3 of that work + 1e-6 E0 (measured: 39 ft lbf, 1.5e-3 E0, after 1 s)."""
    cond, ctx, params, system = _conditions(rho=0.0), _context(), _params(), _system(g_fps2=0.0)
    frame = _probe_frame(cond, system, ctx)
    _, cg = _mass(cond)
    net = _undamped(CARRIED)
    origin = np.array([0.0, AC_Z]) + np.array([10.0, 9.0])
    nodes = _line_aft(origin + np.asarray(SYSTEM.eftc_ft), CARRIED.seg_l0_ft + 0.5)
    v = np.array([V0, 0.0])
    y0 = _state(frame, (origin + cg)[None], [0.0], v[None], [0.0], nodes, np.tile(v, (NN, 1)))
    spec = PhaseSpec("locked", net, 1)
    ts = np.linspace(0.0, 1.0, N_SAVE)
    y = _integrate(spec, y0, (params, cond, system, ctx), 1.0, ts, 1e-10)["y"]
    delta = _segment_stretch(net, y, frame, ts, cond)
    assert delta.min() < -1.0  # it did go slack
    kin = _kinetic(net, y, frame)
    u_impl = _implementation_potential(float(A_S[0]), float(B_S[0]))
    e_impl = kin + u_impl(delta).sum(-1)
    assert np.abs(e_impl - e_impl[0]).max() <= 1e-6 * e_impl[0]
    e_decl = kin + _declared_potential(net, delta)
    floor_work = 0.5 * np.maximum(-delta, 0.0).sum(-1)
    err = np.abs(e_decl - e_decl[0] - floor_work)
    assert err.max() <= 1e-3 * floor_work.max() + 1e-6 * e_decl[0]


# ---------------------------------------------------------------------------------------------
# 5. Ramp contact
# ---------------------------------------------------------------------------------------------


def test_deck_static_contact_lever_rule():
    """Level deck, zero density, vehicle at rest, the line slack (every segment at half length,
    horizontal aft of the EFTC: 0.5 lbf floor tension, negligible against the weight).

    (a) At the analytic static penetrations p_i = N_i / k, N_fwd = W (x_cg - x_aft) / L,
    N_aft = W - N_fwd (lever rule about the corners), the deck-phase derivative is static:
    |a| < 1e-4 g, |dq/dt| < 1e-4 rad/s^2, sum N = W within 0.1 %.
    (b) Released from zero penetration (corners on the deck, contacts carrying nothing: the
    layout the simulator releases at first motion) and integrated 0.4 s, the vehicle settles
    (contact heave ~17 Hz, damping ratio ~0.2; peak 1.35 x static) at the lever-rule
    penetrations within 0.1 % and sum N = W within 0.1 % (measured 1.3e-5 and 1.3e-6)."""
    cond, ctx, params = _conditions(rho=0.0), _context(), _params()
    frame = _probe_frame(cond, SYSTEM, ctx)
    m, cg = _mass(cond)
    w = m * SYSTEM.g_fps2
    spec = PhaseSpec("deck", CARRIED, 1)
    body, theta, p_aft, p_fwd, _, _ = _deck_static_layout(cond, ctx)
    v = np.array([V0, 0.0])
    eftc = body + np.asarray(rot(_f(theta))) @ (np.asarray(SYSTEM.eftc_ft) - cg)
    nodes = _line_aft(eftc, 0.5 * CARRIED.seg_l0_ft)
    y0 = _state(frame, body[None], [theta], v[None], [0.0], nodes, np.tile(v, (NN, 1)))
    dy, aux = evaluate(spec, 0.0, y0, params, cond, SYSTEM, ctx)
    assert np.abs(np.asarray(dy.body_vel_fps)).max() < 1e-4 * SYSTEM.g_fps2
    assert abs(float(dy.body_q_rps[0])) < 1e-4
    assert abs(_contact_normal_sum(y0, aux, cond, SYSTEM) / w - 1.0) < 1e-3

    edge = np.array([0.0, AC_Z]) + np.asarray(SYSTEM.ramp_edge_from_ac_cg_ft)
    origin = edge + [SYSTEM.cpss_origin_from_edge_ft, 0.0]  # theta 0, corners on the deck
    nodes = _line_aft(origin + np.asarray(SYSTEM.eftc_ft), 0.5 * CARRIED.seg_l0_ft)
    lifted = _state(frame, (origin + cg)[None], [0.0], v[None], [0.0], nodes, np.tile(v, (NN, 1)))
    ts = np.linspace(0.0, 0.4, N_SAVE)
    sol = _integrate(spec, lifted, (params, cond, SYSTEM, ctx), 0.4, ts, 1e-10)
    pa, pf = _corner_penetrations(sol["y"], frame, ts, cond, ctx)
    assert abs(pa[0]) < 1e-12 and abs(pf[0]) < 1e-12
    np.testing.assert_allclose([pa[-1], pf[-1]], [p_aft, p_fwd], rtol=1e-3)
    y_end = jax.tree_util.tree_map(lambda x: x[-1], sol["y"])
    aux_end = jax.tree_util.tree_map(lambda x: x[-1], sol["aux"])
    assert abs(_contact_normal_sum(y_end, aux_end, cond, SYSTEM) / w - 1.0) < 1e-3


def test_deck_phase_starts_in_static_contact():
    """At the start of the deck phase (the simulator's layout, which the locked phase carries
    unchanged to first motion: zero body acceleration and rotation) the contacts should already
    carry the weight: sum N = W cos(ramp angle) within 1 %."""
    from cpasjax.model import simulate

    ramp = float(TEST["ramp_angle_deg"])
    cond = _conditions(ramp_deg=ramp)
    params = _params(t_inflation_s=0.0)
    y0, ctx = simulate._initial_state(CARRIED, SYSTEM, cond, _f(0.0))
    dy, _ = evaluate(PhaseSpec("locked", CARRIED, 1), 0.0, y0, params, cond, SYSTEM, ctx)
    assert np.all(np.asarray(dy.body_vel_fps) == 0.0) and float(dy.body_theta_rad[0]) == 0.0
    m, _ = _mass(cond)
    _, aux = evaluate(PhaseSpec("deck", CARRIED, 1), 0.0, y0, params, cond, SYSTEM, ctx)
    n_sum = _contact_normal_sum(y0, aux, cond, SYSTEM)
    assert abs(n_sum / (m * SYSTEM.g_fps2 * np.cos(np.radians(ramp))) - 1.0) < 1e-2, n_sum


# ---------------------------------------------------------------------------------------------
# 6. Invariance
# ---------------------------------------------------------------------------------------------


def _generic_state(frame, n_bodies, rng, ctx):
    """A deck-like, perturbed state laid out from the ramp edge: vehicle near the static
    penetration, line taut with random stretch, random node velocities (earth frame)."""
    cond = _conditions()
    _, cg = _mass(cond)
    body, theta, *_ = _deck_static_layout(cond, ctx)
    eftc = body + np.asarray(rot(_f(theta))) @ (np.asarray(SYSTEM.eftc_ft) - cg)
    nodes = _line_aft(eftc, CARRIED.seg_l0_ft + rng.uniform(-0.2, 1.0, NN))
    nodes = nodes + rng.normal(0.0, 0.3, nodes.shape) * [0.0, 1.0]
    node_vel = np.array([V0, 0.0]) + rng.normal(0.0, 5.0, (NN, 2))
    if n_bodies == 1:
        bp, bt, bv, bq = body[None], [theta + 0.01], [[V0 - 3.0, 0.2]], [0.05]
    else:
        ms = mass_split(SYSTEM, cond)
        R = np.asarray(rot(_f(theta)))
        cgs = np.stack([np.asarray(ms.ptv_cg_ft), np.asarray(ms.cpss_cg_ft)])
        bp = body[None] + (cgs - cg) @ R.T
        bt, bv, bq = [theta - 0.3, theta - 0.2], [[V0 - 5.0, 20.0], [V0 - 8.0, 25.0]], [0.2, -0.1]
    return _state(frame, bp, bt, bv, bq, nodes, node_vel, theta_ac=np.radians(4.0))


PHASES = [("locked", 1), ("deck", 1), ("free_mated", 1), ("separated", 2)]
AC_RATE = ([-1.0, 0.0, 0.5, 1.0, 3.0], [0.0, 1.0, 2.5, -1.0, 0.0])  # t, q_dps


def _assert_same(a, b, rtol=1e-9):
    for x, z in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        x, z = np.asarray(x), np.asarray(z)
        scale = max(float(np.abs(x).max(initial=0.0)), 1e-300)
        np.testing.assert_allclose(x, z, rtol=rtol, atol=rtol * scale)


@pytest.mark.parametrize("kind,n_bodies", PHASES)
def test_translation_invariance_in_earth_x(kind, n_bodies):
    """Shifting every earth x (bodies, nodes, aircraft x0) by 1,234.5 ft leaves every derivative
    (and the segment tensions, body accelerations) unchanged to 1e-9 relative: US 1976 density at
    25,000 ft, mid-inflation CdS, aircraft rate on, ramp 4 deg, a generic taut-line state."""
    spec = PhaseSpec(kind, build_network(SYSTEM, "carried", "lumped", body=n_bodies - 1), n_bodies)
    cond = _conditions(rate=AC_RATE, ramp_deg=4.0)
    params = _params(t_inflation_s=-0.3)
    out = []
    for dx in (0.0, 1234.5):
        ctx = _context(ac_x0=dx, ac_z=-25000.0)
        frame = _probe_frame(cond, SYSTEM, ctx)
        y = _generic_state(frame, n_bodies, np.random.default_rng(7), ctx)
        dy, aux = evaluate(spec, 0.2, y, params, cond, SYSTEM, ctx)
        out.append((dy, aux["tension_lbf"], aux["a_body_fps2"], aux["dq_rps2"]))
    _assert_same(out[0], out[1])


@pytest.mark.parametrize("kind,n_bodies", PHASES)
def test_time_translation_invariance(kind, n_bodies):
    """Shifting the time axis (t, simulation start, inflation start, aircraft-rate table) by
    0.75 s leaves every derivative unchanged to 1e-9 relative: nothing depends on absolute time."""
    spec = PhaseSpec(kind, build_network(SYSTEM, "carried", "lumped", body=n_bodies - 1), n_bodies)
    out = []
    for tau in (0.0, 0.75):
        cond = _conditions(rate=(np.asarray(AC_RATE[0]) + tau, AC_RATE[1]), ramp_deg=4.0)
        params = _params(t_inflation_s=-0.3 + tau)
        ctx = _context(ac_z=-25000.0, t_start=tau)
        frame = _probe_frame(cond, SYSTEM, ctx)
        y = _generic_state(frame, n_bodies, np.random.default_rng(11), ctx)
        dy, aux = evaluate(spec, 0.2 + tau, y, params, cond, SYSTEM, ctx)
        out.append((dy, aux["tension_lbf"], aux["a_body_fps2"], aux["dq_rps2"]))
    _assert_same(out[0], out[1])


@pytest.mark.parametrize("kind,n_bodies", [("locked", 1), ("separated", 2)])
def test_translation_invariance_relative_to_aircraft(kind, n_bodies):
    """Phases in which nothing refers to the aircraft (locked: lines and chute only; separated:
    no contacts, no wake blend): shifting the bodies and nodes by 1,234.5 ft in x with the aircraft
    left in place leaves every derivative unchanged to 1e-9 relative (non-trivial in either state
    frame)."""
    spec = PhaseSpec(kind, build_network(SYSTEM, "carried", "lumped", body=n_bodies - 1), n_bodies)
    cond = _conditions(rate=AC_RATE, ramp_deg=4.0)
    params = _params(t_inflation_s=-0.3)
    ctx = _context(ac_z=-25000.0)
    frame = _probe_frame(cond, SYSTEM, ctx)
    y = _generic_state(frame, n_bodies, np.random.default_rng(3), ctx)
    shift = _f([1234.5, 0.0])
    y_shifted = eqx.tree_at(
        lambda s: (s.body_pos_ft, s.node_pos_ft), y, (y.body_pos_ft + shift, y.node_pos_ft + shift)
    )
    out = []
    for state in (y, y_shifted):
        dy, aux = evaluate(spec, 0.2, state, params, cond, SYSTEM, ctx)
        out.append((dy, aux["tension_lbf"], aux["a_body_fps2"], aux["dq_rps2"]))
    _assert_same(out[0], out[1])
