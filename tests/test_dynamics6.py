"""The 3-D state equations (cpasjax.model.dynamics6, issue 16): a lifted planar state's 3-D
derivative is the lifted planar derivative - every phase kind of both configurations, both line
models, at states that load the lines, the contacts and the aerodynamics - and nothing leaves
the plane; a lateral offset breaks the symmetry the way its mirror image does; forward-mode
derivatives w.r.t. out-of-plane state match central differences."""

from __future__ import annotations

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cpasjax as cj
from cpasjax.config import mass_split
from cpasjax.model import dynamics as dyn
from cpasjax.model import dynamics6 as d6
from cpasjax.model import simulate as sm

SYS = cj.system()
SYS6 = d6.System6.from_system(SYS, ixx_over_iyy=0.6, izz_over_iyy=1.1)
ROOT = Path(__file__).parent.parent
FLIGHTS = {"standard": "CDT39", "backstop_reposition": "CDT310"}


def _setup(configuration, line):
    flight = cj.load_flight(ROOT / "flights" / FLIGHTS[configuration])
    cond = cj.conditions_from_flight(flight)
    params = cj.nominal_params_for(flight)
    sim = cj.make_simulator(configuration, cj.sim_options(line))
    locked_deck_free, free2, sep = sim._build_phases()
    specs = list(locked_deck_free) + ([free2] if free2 is not locked_deck_free[-1] else []) + [sep]
    return cond, params, specs


def _state(spec, carried, cond, kind_index):
    """A planar state of ``spec``'s layout: the initial (locked) state of the carried network,
    then moved so that each phase kind's forces act (stretched lines, penetrating contacts, the
    vehicle in the air); nodes the carried network lacks (backstop hardware) near the attach
    points."""
    y0, ctx = sm._initial_state(carried, SYS, cond, jnp.asarray(-3.0))
    rng = np.random.default_rng(kind_index)
    shift = {"locked": 0.0, "deck": 2.0, "free_mated": 30.0, "separated": 60.0}[spec.kind]
    e_deck = np.array([np.cos(y0.theta_ac_rad), -np.sin(y0.theta_ac_rad)])
    pos = np.asarray(y0.body_pos_ft) - shift * e_deck
    dth = {"locked": 0.0, "deck": 2e-4, "free_mated": 0.2, "separated": 0.35}[spec.kind]
    carried_pos = dict(zip(carried.node_names, np.asarray(y0.node_pos_ft), strict=True))
    nodes = np.stack(
        [
            carried_pos[n] - (shift + 0.8) * e_deck
            if n in carried_pos
            else pos[0] + np.array([-8.0, 1.0]) + rng.standard_normal(2)
            for n in spec.network.node_names
        ]
    )
    nn = len(nodes)
    nodes = nodes + 0.05 * rng.standard_normal((nn, 2))
    y = dyn.State(
        body_pos_ft=jnp.asarray(pos),
        body_theta_rad=y0.body_theta_rad + dth,
        body_vel_fps=jnp.asarray([[-30.0, 4.0]]),
        body_q_rps=jnp.asarray([0.3]),
        node_pos_ft=jnp.asarray(nodes),
        node_vel_fps=jnp.asarray(-60.0 + 5.0 * rng.standard_normal((nn, 2))),
        theta_ac_rad=y0.theta_ac_rad,
    )
    if spec.n_bodies == 2:  # PTV and CPSS at their places in the mated body, slightly apart
        ms = mass_split(SYS, cond)
        R = dyn.rot(y.body_theta_rad[0])
        cgs = jnp.stack([ms.ptv_cg_ft, ms.cpss_cg_ft])
        pos2 = y.body_pos_ft[0] + (cgs - ms.mated_cg_ft) @ R.T + jnp.array([[0.0, -0.2], [0, 0]])
        y = dyn.State(
            body_pos_ft=pos2,
            body_theta_rad=y.body_theta_rad[0] + jnp.array([0.05, -0.02]),
            body_vel_fps=jnp.asarray([[-32.0, 6.0], [-28.0, 3.0]]),
            body_q_rps=jnp.asarray([0.4, -0.1]),
            node_pos_ft=y.node_pos_ft,
            node_vel_fps=y.node_vel_fps,
            theta_ac_rad=y.theta_ac_rad,
        )
    ctx = dyn.Context(
        t_start_s=ctx.t_start_s,
        t_rc_s=jnp.asarray(-0.04),
        ac_x0_ft=ctx.ac_x0_ft,
        ac_z_ft=ctx.ac_z_ft,
    )
    return y, ctx


#: every phase layout; the massless-line ones in `make test-full` (the suite's time budget)
CASES = [
    pytest.param(c, line, i, marks=[pytest.mark.extended] if line == "massless" else [])
    for c in FLIGHTS
    for line in ("lumped", "massless")
    for i in range(5 if c == "backstop_reposition" else 4)
]


@pytest.mark.parametrize("configuration,line,index", CASES)
def test_planar_state_gives_the_planar_derivative(configuration, line, index):
    cond, params, specs = _setup(configuration, line)
    if index >= len(specs):
        pytest.skip("no such phase")
    spec = specs[index]
    y, ctx = _state(spec, specs[0].network, cond, index)
    t = jnp.asarray(0.5)
    dy2, aux2 = dyn.evaluate(spec, t, y, params, cond, SYS, ctx)
    y6 = d6.lift(y)
    dy6, aux6 = d6.evaluate6(spec, t, y6, params, cond, SYS, SYS6, ctx)
    # the planar tangent of the 3-D derivative (d/dt of the projection) and what leaves the plane
    (_, _), (dplanar, dresidue) = jax.jvp(d6.project, (y6,), (dy6,))
    for name in (
        "body_pos_ft",
        "body_theta_rad",
        "body_vel_fps",
        "body_q_rps",
        "node_pos_ft",
        "node_vel_fps",
        "theta_ac_rad",
    ):
        a, b = np.asarray(getattr(dplanar, name)), np.asarray(getattr(dy2, name))
        scale = max(np.abs(b).max(), 1.0)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-10 * scale, err_msg=name)
    for k, v in dresidue.items():
        assert np.all(np.asarray(v) == 0.0), (k, v)
    np.testing.assert_allclose(aux6["tension_lbf"], aux2["tension_lbf"], rtol=1e-12, atol=1e-9)
    assert np.abs(np.asarray(aux2["tension_lbf"])).max() > 10.0  # the lines are loaded
    if spec.kind in ("free_mated", "separated"):
        np.testing.assert_allclose(
            aux6["alpha_total_deg"], np.abs(np.asarray(aux2["alpha_deg"])), atol=1e-9
        )


def _lateral(y6, dy=0.0, vy=0.0, yaw=0.0, p=0.0):
    from cpasjax.model import rigid6 as r6

    q_yaw = r6.quat_from_euler(jnp.asarray(0.0), jnp.asarray(0.0), jnp.asarray(yaw))
    return d6.State6(
        body_pos_ft=y6.body_pos_ft + jnp.array([0.0, dy, 0.0]),
        body_quat=r6.quat_mul(q_yaw, y6.body_quat),
        body_vel_fps=y6.body_vel_fps + jnp.array([0.0, vy, 0.0]),
        body_omega_rps=y6.body_omega_rps + jnp.array([p, 0.0, 0.0]),
        node_pos_ft=y6.node_pos_ft,
        node_vel_fps=y6.node_vel_fps,
        theta_ac_rad=y6.theta_ac_rad,
        phi_ac_rad=y6.phi_ac_rad,
        psi_ac_rad=y6.psi_ac_rad,
    )


@pytest.mark.parametrize("index", [1, 2, pytest.param(3, marks=pytest.mark.extended)])
def test_mirror_image_and_out_of_plane_derivatives(index):
    """A lateral offset, side velocity, yaw and roll rate of one sign and of the other: mirrored
    lateral derivatives, equal in-plane ones; d(derivative)/d(lateral state) by forward mode
    against central differences."""
    cond, params, specs = _setup("standard", "lumped")
    spec = specs[index]
    y, ctx = _state(spec, specs[0].network, cond, index)
    y6 = d6.lift(y)
    t = jnp.asarray(0.5)

    @jax.jit
    def f(x):
        yy = _lateral(y6, *x)
        dy6, _ = d6.evaluate6(spec, t, yy, params, cond, SYS, SYS6, ctx)
        return jnp.concatenate(
            [
                dy6.body_vel_fps.reshape(-1),
                dy6.body_omega_rps.reshape(-1),
                dy6.node_vel_fps.reshape(-1),
            ]
        )

    x = jnp.array([0.05, 0.8, 0.01, 0.05])
    a, b = np.asarray(f(x)), np.asarray(f(-x))
    nb, nn = spec.n_bodies, spec.network.n_nodes
    mirror = np.concatenate(
        [np.tile([1, -1, 1], nb), np.tile([-1, 1, -1], nb), np.tile([1, -1, 1], nn)]
    ).astype(float)
    scale = max(np.abs(a).max(), 1.0)
    np.testing.assert_allclose(b, a * mirror, rtol=1e-8, atol=1e-9 * scale)
    assert np.abs(a * (mirror < 0)).max() > 1e-6  # the lateral state does act
    J = np.asarray(jax.jacfwd(f)(x))
    # the yaw step small: a yaw moves the corners 24 ft x h, and the contact switches are 1e-5 ft
    for k, h in enumerate((1e-5, 1e-5, 1e-7, 1e-6)):
        e = np.zeros(4)
        e[k] = h
        fd = (np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h)
        np.testing.assert_allclose(J[:, k], fd, rtol=2e-4, atol=1e-5 * np.abs(J[:, k]).max() + 1e-9)


def _integrate(rhs, y0, t1):
    import diffrax

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs),
        diffrax.Tsit5(),
        0.5,
        t1,
        None,
        y0,
        stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-10),
        max_steps=20000,
    )
    return jax.tree_util.tree_map(lambda a: a[-1], sol.ys)


@pytest.mark.parametrize("index", [2, pytest.param(3, marks=pytest.mark.extended)])
def test_planar_trajectory_and_its_mirror(index):
    """Integrated for 0.25 s (free mated flight under the extraction line; PTV and CPSS apart):
    the 3-D run from a lifted planar state stays planar and ends on the planar run; a side-slip
    start and its mirror image end mirrored."""
    cond, params, specs = _setup("standard", "lumped")
    spec = specs[index]
    y, ctx = _state(spec, specs[0].network, cond, index)
    y6 = d6.lift(y)

    @jax.jit
    def run2(y):
        return _integrate(
            lambda t, yy, a: dyn.evaluate(spec, t, yy, params, cond, SYS, ctx)[0], y, 0.75
        )

    @jax.jit
    def run6(y6):
        return _integrate(
            lambda t, yy, a: d6.evaluate6(spec, t, yy, params, cond, SYS, SYS6, ctx)[0], y6, 0.75
        )

    end2, end6 = run2(y), run6(y6)
    planar, residue = d6.project(end6)
    for name in ("body_pos_ft", "body_theta_rad", "body_vel_fps", "body_q_rps", "node_pos_ft"):
        a, b = np.asarray(getattr(planar, name)), np.asarray(getattr(end2, name))
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-7 * max(np.abs(b).max(), 1.0))
    for k, v in residue.items():
        assert np.abs(np.asarray(v)).max() < 1e-12, k
    assert abs(float(planar.body_theta_rad[0] - y.body_theta_rad[0])) > 1e-3  # it did move
    side = _lateral(y6, vy=6.0, p=0.05)
    a6, b6 = run6(side), run6(_lateral(y6, vy=-6.0, p=-0.05))
    pa, ra = d6.project(a6)
    pb, rb = d6.project(b6)
    np.testing.assert_allclose(pa.body_theta_rad, pb.body_theta_rad, rtol=1e-8, atol=1e-10)
    for k in ("y_ft", "vy_fps", "roll_rad", "yaw_rad", "node_y_ft"):
        np.testing.assert_allclose(ra[k], -np.asarray(rb[k]), rtol=1e-7, atol=1e-9)
    assert np.abs(np.asarray(ra["yaw_rad"])).max() > 1e-4  # the side-slip turns the vehicle


def test_yaw_plane_table_reaches_the_bodies():
    """System.mated_yaw_aero (the non-axisymmetric switch) in the state equations: in the pitch
    plane the derivative is the axisymmetric one whatever the yaw table; with side-slip a yaw
    table with twice the CN pushes the vehicle sideways harder and changes no in-plane force of
    the lines."""
    import equinox as eqx

    from cpasjax.physics.aero import AeroTable

    cond, params, specs = _setup("standard", "lumped")
    spec = specs[2]  # free mated
    y, ctx = _state(spec, specs[0].network, cond, 2)
    y6 = d6.lift(y)
    t = jnp.asarray(0.5)
    m = SYS.mated_aero
    twice = AeroTable(alpha_deg=m.alpha_deg, ca_nd=m.ca_nd, cn_nd=2.0 * m.cn_nd, cm_nd=m.cm_nd)
    sys_yaw = eqx.tree_at(lambda s: s.mated_yaw_aero, SYS, twice, is_leaf=lambda x: x is None)

    @jax.jit
    def f(system, yy):
        dy6, aux = d6.evaluate6(spec, t, yy, params, cond, system, SYS6, ctx)
        return dy6.body_vel_fps, aux["tension_lbf"]

    a, b = f(SYS, y6), f(sys_yaw, y6)
    np.testing.assert_allclose(np.asarray(b[0]), np.asarray(a[0]), rtol=1e-9, atol=1e-9)
    slip = _lateral(y6, vy=15.0)
    a, b = f(SYS, slip), f(sys_yaw, slip)
    ay_a, ay_b = float(a[0][0, 1]), float(b[0][0, 1])
    assert ay_a < -0.1 and ay_b < 1.5 * ay_a, (ay_a, ay_b)  # the side force opposes v
    np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b[1]))


def test_aircraft_deck_kinematics():
    """The deck's attitude follows the aircraft's body rates: d/dt deck_dcm(phi, theta, psi)
    along the Euler-angle rates of :func:`aircraft6` is R [omega]x (omega the body rates), the
    ramp edge moves at omega_earth x edge, and zero roll and yaw rates are the planar aircraft
    exactly (deck directions, edge, pitch rate)."""
    fl = cj.load_flight(Path(__file__).resolve().parents[1] / "flights" / "CDT39")
    cond = cj.conditions_from_flight(fl)
    t = jnp.asarray(-1.2)
    y2 = dyn.State(
        body_pos_ft=jnp.zeros((1, 2)),
        body_theta_rad=jnp.zeros(1),
        body_vel_fps=jnp.zeros((1, 2)),
        body_q_rps=jnp.zeros(1),
        node_pos_ft=jnp.zeros((1, 2)),
        node_vel_fps=jnp.zeros((1, 2)),
        theta_ac_rad=jnp.asarray(0.09),
    )
    q_ac, edge2, v_edge2, e_deck2, n_deck2 = dyn.aircraft(t, y2, cond, SYS, None, True)
    R0, w0, edge0, v_edge0, rates0 = d6.aircraft6(t, d6.lift(y2), cond, SYS, True)
    np.testing.assert_array_equal(np.asarray(R0)[[0, 2]][:, [0, 2]].T, [e_deck2, n_deck2])
    np.testing.assert_array_equal(np.asarray(edge0)[[0, 2]], edge2)
    np.testing.assert_allclose(np.asarray(v_edge0)[[0, 2]], v_edge2, rtol=1e-15, atol=1e-15)
    assert float(rates0[1]) == float(q_ac) and float(rates0[0]) == float(rates0[2]) == 0.0

    turning = cj.config.with_aircraft_rates(
        cond, roll_rate=([-5.0, 5.0], [2.0, -1.0]), yaw_rate=([-5.0, 5.0], [-1.5, 3.0])
    )
    y6 = _with_angles(d6.lift(y2), 0.07, -0.04)
    R, w_e, edge, v_edge, rates = d6.aircraft6(t, y6, turning, SYS, True)
    pqr = np.asarray(turning.aircraft_rates_rps(t))
    assert np.all(np.abs(pqr) > 1e-3)
    _, dR = jax.jvp(
        d6.deck_dcm,
        (y6.phi_ac_rad, y6.theta_ac_rad, y6.psi_ac_rad),
        tuple(jnp.asarray(r) for r in rates),
    )
    p, q, r = pqr
    skew = np.array([[0.0, -r, q], [r, 0.0, -p], [-q, p, 0.0]])
    np.testing.assert_allclose(np.asarray(dR), np.asarray(R) @ skew, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.asarray(w_e), np.asarray(R) @ pqr, rtol=0, atol=1e-15)
    np.testing.assert_allclose(v_edge, np.cross(w_e, edge), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(R).T @ np.asarray(R), np.eye(3), atol=1e-15)


def _with_angles(y6, phi, psi):
    """``y6`` with the aircraft rolled by ``phi`` and yawed by ``psi`` (rad) since release."""
    return eqx.tree_at(
        lambda s: (s.phi_ac_rad, s.psi_ac_rad), y6, (jnp.asarray(phi), jnp.asarray(psi))
    )
