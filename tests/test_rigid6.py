"""6-DOF rigid bodies (cpasjax.model.rigid6, issue 16 step 1): the physics a 3-D model must keep.

Torque-free motion conserves energy and angular momentum and shows the intermediate-axis
instability; free fall is exact; the quaternion stays on the unit sphere; a planar start with
planar loads stays planar and equals the planar body equations; the scene rotated about the
vertical gives the rotated result; a mirror image in the x-z plane gives the mirrored result;
gradients match central finite differences; vmap equals a loop.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpasjax.model import rigid6 as r6

G = 32.174
#: An asymmetric body (slug, slug ft^2) with a product of inertia in its plane of symmetry.
BODY = r6.RigidBody6.from_principal(600.0, 9000.0, 15000.0, 12000.0, ixz=800.0)


def _solve(rhs, y0, t1, ts, rtol=1e-10):
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs),
        diffrax.Tsit5(),
        0.0,
        t1,
        1e-3,
        y0,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=rtol),
        max_steps=200_000,
    )
    return sol.ys


def _torque_free(t, y, args):
    return r6.rigid_body_rhs(y, BODY, jnp.zeros(3), jnp.zeros(3), g_fps2=0.0)


@eqx.filter_jit
def _spin(omega0, t1=20.0):
    y0 = r6.Body6(jnp.zeros(3), jnp.zeros(3), jnp.array([1.0, 0.0, 0.0, 0.0]), omega0)
    return _solve(_torque_free, y0, t1, jnp.linspace(0.0, t1, 201)), y0


def test_torque_free_conserves_energy_momentum_and_norm():
    ys, y0 = _spin(jnp.array([0.3, 0.05, -0.4]))
    e0 = float(r6.kinetic_energy(y0, BODY))
    h0 = np.asarray(r6.angular_momentum_earth(y0, BODY))
    e = np.asarray(jax.vmap(lambda y: r6.kinetic_energy(y, BODY))(ys))
    h = np.asarray(jax.vmap(lambda y: r6.angular_momentum_earth(y, BODY))(ys))
    norm = np.linalg.norm(np.asarray(ys.quat), axis=-1)
    assert np.max(np.abs(e / e0 - 1.0)) < 1e-8
    assert np.max(np.abs(h - h0)) < 1e-8 * np.linalg.norm(h0)
    assert np.max(np.abs(norm - 1.0)) < 1e-9


@pytest.mark.parametrize("axis, unstable", [(0, False), (1, True), (2, False)])
def test_intermediate_axis_instability(axis, unstable):
    """Spin about the principal axes of a body without products of inertia: about the largest
    (y) and smallest (x) moments a 1e-3 perturbation stays small, about the intermediate one (z)
    it grows to order one (the tennis-racket theorem)."""
    body = r6.RigidBody6.from_principal(600.0, 9000.0, 15000.0, 12000.0)
    spin_axis = {0: 0, 1: 2, 2: 1}[axis]  # x smallest, z intermediate, y largest
    w0 = np.full(3, 1e-3)
    w0[spin_axis] = 2.0

    def rhs(t, y, args):
        return r6.rigid_body_rhs(y, body, jnp.zeros(3), jnp.zeros(3), g_fps2=0.0)

    y0 = r6.Body6(jnp.zeros(3), jnp.zeros(3), jnp.array([1.0, 0.0, 0.0, 0.0]), jnp.asarray(w0))
    ys = _solve(rhs, y0, 30.0, jnp.linspace(0.0, 30.0, 301), rtol=1e-9)
    off = np.delete(np.asarray(ys.omega_rps), spin_axis, axis=1)
    grows = np.max(np.abs(off)) > 0.3
    assert grows == unstable, np.max(np.abs(off))


def test_free_fall_is_exact():
    def rhs(t, y, args):
        return r6.rigid_body_rhs(y, BODY, jnp.zeros(3), jnp.zeros(3), g_fps2=G)

    v0 = jnp.array([250.0, -10.0, 5.0])
    y0 = r6.Body6(jnp.zeros(3), v0, r6.quat_from_euler(0.1, -0.2, 0.3), jnp.zeros(3))
    ts = jnp.linspace(0.0, 3.0, 7)
    ys = _solve(rhs, y0, 3.0, ts)
    t = np.asarray(ts)[:, None]
    want = np.asarray(v0)[None] * t + 0.5 * np.array([0.0, 0.0, G])[None] * t**2
    np.testing.assert_allclose(np.asarray(ys.pos_ft), want, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(np.asarray(ys.quat), np.broadcast_to(y0.quat, (7, 4)), atol=1e-12)


def _planar_loads(t, x, z, theta, vx, vz, q):
    """A pitch spring and damper, an aerodynamic-like drag and a lift-like normal force."""
    speed = jnp.sqrt(vx * vx + vz * vz)
    fx = -0.8 * speed * vx - 3000.0 * jnp.sin(theta)
    fz = -0.8 * speed * vz + 2000.0 * jnp.cos(theta) - 600.0 * G
    my = -4.0e4 * theta - 5.0e3 * q + 2.0e3 * jnp.sin(3.0 * t)
    return fx, fz, my


def test_planar_start_with_planar_loads_is_the_planar_model():
    """6-DOF with loads in the x-z plane and a pitch moment only, from a planar start: y, roll,
    yaw, p and r stay zero (exactly) and the in-plane motion equals the planar body equations
    m a = F, Iyy theta'' = M (to solver tolerance)."""
    iyy = float(BODY.inertia_slug_ft2[1, 1])

    def rhs6(t, y, args):
        p = r6.to_planar(y)
        fx, fz, my = _planar_loads(
            t, p["x_ft"], p["z_ft"], p["theta_rad"], p["vx_fps"], p["vz_fps"], p["q_rps"]
        )
        return r6.rigid_body_rhs(
            y, BODY, jnp.stack([fx, 0.0, fz]), jnp.stack([0.0, my, 0.0]), g_fps2=G
        )

    def rhs2(t, s, args):
        x, z, theta, vx, vz, q = s
        fx, fz, my = _planar_loads(t, x, z, theta, vx, vz, q)
        m = BODY.mass_slug
        return jnp.stack([vx, vz, q, fx / m, fz / m + G, my / iyy])

    s0 = jnp.array([0.0, 0.0, 0.3, 240.0, 12.0, -0.4])
    y0 = r6.from_planar(*s0)
    ts = jnp.linspace(0.0, 4.0, 41)
    ys = _solve(rhs6, y0, 4.0, ts)
    ss = np.asarray(_solve(rhs2, s0, 4.0, ts))
    p = r6.to_planar(ys)
    for k in ("y_ft", "vy_fps", "p_rps", "r_rps", "roll_rad", "yaw_rad"):
        assert np.max(np.abs(np.asarray(p[k]))) == 0.0, k
    for j, k in enumerate(("x_ft", "z_ft", "theta_rad", "vx_fps", "vz_fps", "q_rps")):
        np.testing.assert_allclose(np.asarray(p[k]), ss[:, j], rtol=1e-7, atol=1e-7, err_msg=k)


def _rot_z(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _loaded(t, y, args):
    """Gravity plus a drag opposite the velocity and a body-fixed moment: loads that rotate
    with the scene about the vertical and mirror with it in the x-z plane."""
    body = args
    speed = jnp.linalg.norm(y.vel_fps)
    f = -0.8 * speed * y.vel_fps
    m = jnp.array([300.0, -2000.0, 500.0]) - 4000.0 * y.omega_rps
    return r6.rigid_body_rhs(y, body, f, m, g_fps2=G)


@eqx.filter_jit
def _fly(y0, body, field=_loaded):
    return diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        diffrax.Tsit5(),
        0.0,
        3.0,
        1e-3,
        y0,
        body,
        saveat=diffrax.SaveAt(t1=True),
        stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-10),
        max_steps=100_000,
    ).ys


def _y0():
    return r6.Body6(
        jnp.array([0.0, 0.0, 0.0]),
        jnp.array([250.0, 15.0, -8.0]),
        r6.quat_from_euler(0.2, -0.3, 0.1),
        jnp.array([0.1, -0.2, 0.05]),
    )


def test_rotation_about_the_vertical_rotates_the_result():
    psi = 0.7
    Rz = jnp.asarray(_rot_z(psi))
    y0 = _y0()
    qz = jnp.array([np.cos(psi / 2), 0.0, 0.0, np.sin(psi / 2)])
    y0r = r6.Body6(Rz @ y0.pos_ft, Rz @ y0.vel_fps, r6.quat_mul(qz, y0.quat), y0.omega_rps)
    a, b = _fly(y0, BODY), _fly(y0r, BODY)
    np.testing.assert_allclose(np.asarray(Rz @ a.pos_ft[0]), np.asarray(b.pos_ft[0]), atol=1e-7)
    np.testing.assert_allclose(np.asarray(Rz @ a.vel_fps[0]), np.asarray(b.vel_fps[0]), atol=1e-8)
    np.testing.assert_allclose(np.asarray(a.omega_rps), np.asarray(b.omega_rps), atol=1e-10)
    Ra, Rb = np.asarray(r6.dcm(a.quat[0])), np.asarray(r6.dcm(b.quat[0]))
    np.testing.assert_allclose(np.asarray(Rz) @ Ra, Rb, atol=1e-9)


def test_mirror_in_the_xz_plane_mirrors_the_result():
    """y -> -y: positions and velocities mirror, roll and yaw (and p, r) change sign, pitch and
    q keep theirs, for a body symmetric in the x-z plane and loads mirrored with it."""
    y0 = _y0()
    S = jnp.diag(jnp.array([1.0, -1.0, 1.0]))
    m0 = jnp.array([300.0, -2000.0, 500.0])

    def mirrored(t, y, args):
        speed = jnp.linalg.norm(y.vel_fps)
        m = jnp.array([-m0[0], m0[1], -m0[2]]) - 4000.0 * y.omega_rps
        return r6.rigid_body_rhs(y, args, -0.8 * speed * y.vel_fps, m, g_fps2=G)

    e = r6.euler_deg(y0.quat)
    q_m = r6.quat_from_euler(-jnp.radians(e[0]), jnp.radians(e[1]), -jnp.radians(e[2]))
    w = y0.omega_rps
    y0m = r6.Body6(S @ y0.pos_ft, S @ y0.vel_fps, q_m, jnp.stack([-w[0], w[1], -w[2]]))
    a, b = _fly(y0, BODY), _fly(y0m, BODY, mirrored)
    np.testing.assert_allclose(np.asarray(S @ a.pos_ft[0]), np.asarray(b.pos_ft[0]), atol=1e-7)
    ea, eb = np.asarray(r6.euler_deg(a.quat[0])), np.asarray(r6.euler_deg(b.quat[0]))
    np.testing.assert_allclose(ea * np.array([-1, 1, -1]), eb, atol=1e-7)
    wa, wb = np.asarray(a.omega_rps[0]), np.asarray(b.omega_rps[0])
    np.testing.assert_allclose(wa * np.array([-1, 1, -1]), wb, atol=1e-10)


def test_gradient_matches_finite_differences_and_vmap_equals_loop():
    def final_pitch(w0):
        y0 = eqx.tree_at(lambda y: y.omega_rps, _y0(), w0)
        return r6.euler_deg(_fly(y0, BODY).quat[0])[1]

    w0 = _y0().omega_rps
    g = np.asarray(jax.grad(final_pitch)(w0))
    h = 1e-4
    fd = np.array(
        [(final_pitch(w0.at[i].add(h)) - final_pitch(w0.at[i].add(-h))) / (2 * h) for i in range(3)]
    )
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6)
    batch = jnp.stack([w0, 0.5 * w0, -w0])
    vm = np.asarray(jax.vmap(final_pitch)(batch))
    loop = np.array([float(final_pitch(b)) for b in batch])
    np.testing.assert_allclose(vm, loop, rtol=1e-10, atol=1e-10)


def test_body_on_an_undamped_3d_line_conserves_energy():
    """A body hung from a fixed point by one undamped non-linear line attached off its CG
    (spherical elastic pendulum with rotation): kinetic + gravity + elastic energy
    (A d^3 / 3 + B d^2 / 2, the line taut throughout) is conserved; with damping it falls."""
    a_c, b_c, l0 = 40.0, 3000.0, 20.0
    r_att = jnp.array([1.5, 0.3, -1.0])
    anchor = jnp.array([0.0, 0.0, -25.0])

    def make(c):
        def rhs(t, y, args):
            p, v = r6.body_point(y, r_att)
            f = r6.segment_force_lbf(p, v, anchor, jnp.zeros(3), l0, a_c, b_c, c)
            m = jnp.cross(r_att, r6.dcm(y.quat).T @ f)
            return r6.rigid_body_rhs(y, BODY, f, m, g_fps2=G)

        return rhs

    def energy(y):
        p, _ = r6.body_point(y, r_att)
        d = jnp.linalg.norm(anchor - p) - l0
        return (
            r6.kinetic_energy(y, BODY)
            - BODY.mass_slug * G * y.pos_ft[2]
            + a_c * d**3 / 3.0
            + b_c * d**2 / 2.0
        )

    y0 = r6.Body6(
        jnp.array([6.0, -4.0, 0.0]),
        jnp.array([0.0, 8.0, 0.0]),
        r6.quat_from_euler(0.1, 0.2, -0.1),
        jnp.array([0.2, -0.1, 0.3]),
    )
    ts = jnp.linspace(0.0, 6.0, 61)
    ys = _solve(make(0.0), y0, 6.0, ts)
    e = np.asarray(jax.vmap(energy)(ys))
    stretch = np.asarray(
        jax.vmap(lambda y: jnp.linalg.norm(anchor - r6.body_point(y, r_att)[0]) - l0)(ys)
    )
    assert stretch.min() > 0.05, stretch.min()  # taut: the smooth slack gate is not involved
    assert np.max(np.abs(e - e[0])) < 1e-6 * abs(e[0]), np.max(np.abs(e - e[0]))
    e_damped = np.asarray(jax.vmap(energy)(_solve(make(200.0), y0, 6.0, ts)))
    assert e_damped[-1] < e_damped[0] - 0.01 * abs(e_damped[0])
