"""Aerodynamics out of the pitch plane (cpasjax.physics.aero6, issue 16): the 3-D force and
moment reduce to the planar ones in the pitch plane for every reference table (signed alpha
included), are axisymmetric for an axisymmetric table (a roll of the incidence plane rolls the
loads), mirror with a side-slip of the other sign, are continuous through zero incidence and
through w = 0 at side-slip, and their derivatives match central finite differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cpasjax as cj
from cpasjax.physics.aero import AeroTable, body_aero
from cpasjax.physics.aero6 import body_aero6, split_coefficients

SYS = cj.system()
TABLES = {"mated": SYS.mated_aero, "ptv": SYS.ptv_aero, "cpss": SYS.cpss_aero}
RHO = 1.8e-3  # slug/ft^3
CMQ = -0.4
OMEGA = jnp.array([0.3, 0.25, -0.15])  # rad/s


def _axisymmetric(t: AeroTable) -> AeroTable:
    """The table made axisymmetric: CA even, CN and Cm odd in alpha."""
    a = t.alpha_deg
    even = lambda c: 0.5 * (c + jnp.interp(-a, a, c))  # noqa: E731
    odd = lambda c: 0.5 * (c - jnp.interp(-a, a, c))  # noqa: E731
    return AeroTable(alpha_deg=a, ca_nd=even(t.ca_nd), cn_nd=odd(t.cn_nd), cm_nd=odd(t.cm_nd))


@jax.jit
def _aero6_jit(table, vel, omega, cm_scale):
    return body_aero6(table, vel, RHO, SYS.sref_ft2, SYS.lref_ft, omega, CMQ, cm_scale)


def _aero6(table, vel, omega=OMEGA, cm_scale=1.1):
    """(force, moment, alpha_t, qbar) as numpy."""
    out = _aero6_jit(
        table, jnp.asarray(vel, dtype=float), jnp.asarray(omega, dtype=float), cm_scale
    )
    return tuple(np.asarray(x) for x in out)


def _rot_x(phi):
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@pytest.mark.parametrize("name", sorted(TABLES))
def test_pitch_plane_is_the_planar_model(name):
    """v = 0, p = r = 0: Fx, Fz, My equal the planar body_aero at the signed alpha (negative
    alpha and beyond 90 deg included), Fy = Mx = Mz = 0."""
    table = TABLES[name]
    speed = 250.0
    for alpha in np.linspace(-175.0, 175.0, 71):
        a = np.radians(alpha)
        u, w = speed * np.cos(a), speed * np.sin(a)
        f2, m2, alpha2, qbar2 = body_aero(
            table, jnp.array([u, w]), RHO, SYS.sref_ft2, SYS.lref_ft, 0.25, CMQ, 1.1
        )
        f3, m3, alpha_t, qbar3 = _aero6(table, [u, 0.0, w], jnp.array([0.0, 0.25, 0.0]))
        np.testing.assert_allclose(f3[[0, 2]], f2, rtol=1e-9, atol=1e-4)  # lbf, of ~1e4
        np.testing.assert_allclose(m3[1], m2, rtol=1e-9, atol=1e-3)
        np.testing.assert_allclose([f3[1], m3[0], m3[2]], 0.0, atol=1e-6)
        assert abs(float(alpha_t) - abs(float(alpha2))) < 1e-6
        assert abs(float(qbar3) - float(qbar2)) < 1e-9 * float(qbar2)


def test_split_is_exact_and_the_reference_symmetries():
    """C_odd + C_even = C(alpha) and C_even - C_odd = C(-alpha); the CPSS table is
    axisymmetric (CA even, CN and Cm odd); the PTV table is not (its trim offset)."""
    a = jnp.linspace(0.0, 180.0, 37)
    for table in TABLES.values():
        parts = split_coefficients(table, a)
        for (o, e), plus, minus in zip(
            parts, table.coefficients(a), table.coefficients(-a), strict=True
        ):
            np.testing.assert_allclose(o + e, plus, atol=1e-12)
            np.testing.assert_allclose(e - o, minus, atol=1e-12)
    (_, ca_e), (cn_o, cn_e), (cm_o, cm_e) = split_coefficients(TABLES["cpss"], a)
    cpss = TABLES["cpss"].coefficients(a)
    np.testing.assert_allclose(ca_e, cpss[0], atol=1e-12)
    np.testing.assert_allclose(cn_e, 0.0, atol=1e-12)
    np.testing.assert_allclose(cm_e, 0.0, atol=1e-12)
    (_, _), (_, ptv_cn_e), (_, _) = split_coefficients(TABLES["ptv"], a)
    assert float(jnp.max(jnp.abs(ptv_cn_e))) > 0.1


@pytest.mark.parametrize("name", sorted(TABLES))
def test_axisymmetric_table_rolls_with_the_incidence_plane(name):
    """For the axisymmetric part of a table, rotating the air velocity and the body rates about
    body x by phi rotates force and moment by phi (side force and yaw moment from the same
    curves at the total angle; yaw damping equal to pitch damping)."""
    table = _axisymmetric(TABLES[name])
    vel = np.array([220.0, 0.0, 95.0])
    omega = np.array([0.0, 0.3, 0.0])
    f0, m0, a0, _ = _aero6(table, vel, omega)
    for phi in np.radians([17.0, 90.0, 135.0, -60.0, 180.0]):
        R = _rot_x(phi)
        f, m, a, _ = _aero6(table, R @ vel, R @ omega)
        np.testing.assert_allclose(f, R @ np.asarray(f0), rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(m, R @ np.asarray(m0), rtol=1e-9, atol=1e-5)
        assert abs(float(a) - float(a0)) < 1e-9


@pytest.mark.parametrize("name", sorted(TABLES))
def test_side_slip_mirrors(name):
    """v -> -v, r -> -r, p -> -p (the mirror image in the x-z plane): Fy, Mz (and Mx) change
    sign, Fx, Fz, My do not - for every table, the asymmetric PTV included."""
    table = TABLES[name]
    vel = np.array([210.0, 60.0, -40.0])
    f, m, _, _ = _aero6(table, vel)
    fm, mm, _, _ = _aero6(table, vel * [1, -1, 1], OMEGA * jnp.array([-1.0, 1.0, -1.0]))
    np.testing.assert_allclose(fm, np.asarray(f) * [1, -1, 1], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(mm, np.asarray(m) * [-1, 1, -1], rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("name", sorted(TABLES))
def test_continuous_through_zero_incidence_and_w_zero(name):
    """No jump where the incidence plane turns: crossing w = 0 at side-slip, and passing
    through zero incidence (alpha_t = 0)."""
    table = TABLES[name]
    eps = 1e-7
    for vel in ([230.0, 40.0, 0.0], [230.0, 0.0, 0.0], [230.0, -25.0, 0.0]):
        lo = _aero6(table, np.array(vel) - [0, 0, eps])
        hi = _aero6(table, np.array(vel) + [0, 0, eps])
        side_lo = _aero6(table, np.array(vel) - [0, eps, 0])
        side_hi = _aero6(table, np.array(vel) + [0, eps, 0])
        for a, b in ((lo, hi), (side_lo, side_hi)):
            np.testing.assert_allclose(a[0], b[0], atol=1e-3)
            np.testing.assert_allclose(a[1], b[1], atol=1e-2)


@pytest.mark.parametrize("name", sorted(TABLES))
def test_derivatives_match_central_differences(name):
    """d(force, moment)/d(u, v, w, p, q, r) by forward mode against central differences at
    states off the table's break points (tables are piecewise linear in alpha)."""
    table = TABLES[name]

    def f(x):
        F, M, _, _ = _aero6_jit(table, x[:3], x[3:], 1.1)
        return jnp.concatenate([F, M])

    for x0 in (
        np.array([215.0, 37.0, 61.0, 0.2, -0.3, 0.1]),
        np.array([-120.0, -45.0, 80.0, 0.0, 0.5, -0.4]),
    ):
        J = np.asarray(jax.jacfwd(f)(jnp.asarray(x0)))
        h = 1e-4
        for k in range(6):
            d = np.zeros(6)
            d[k] = h
            fd = (np.asarray(f(jnp.asarray(x0 + d))) - np.asarray(f(jnp.asarray(x0 - d)))) / (2 * h)
            np.testing.assert_allclose(J[:, k], fd, rtol=1e-5, atol=1e-4 * np.abs(fd).max())


@jax.jit
def _aero6_two_plane(table, yaw_table, vel, omega):
    return body_aero6(
        table, vel, RHO, SYS.sref_ft2, SYS.lref_ft, omega, CMQ, 1.1, yaw_table=yaw_table
    )


def _scaled(t: AeroTable, cn=1.0, cm=1.0) -> AeroTable:
    return AeroTable(alpha_deg=t.alpha_deg, ca_nd=t.ca_nd, cn_nd=cn * t.cn_nd, cm_nd=cm * t.cm_nd)


@pytest.mark.parametrize("name", sorted(TABLES))
def test_two_plane_switch(name):
    """The non-axisymmetric switch (a yaw-plane table): in the pitch plane (v = 0) it is the
    axisymmetric model whatever the yaw table; in the yaw plane (w = 0) with the pitch table made
    odd as the yaw table it is the axisymmetric model too; a yaw table with CN x 1.5 and Cm x 0.5
    scales the side force and the static yaw moment at pure side-slip, nothing else."""
    table = TABLES[name]
    odd = _axisymmetric(table)
    other = _scaled(odd, cn=1.3, cm=0.7)
    for alpha in (-150.0, -40.0, 0.0, 12.0, 95.0):
        a = np.radians(alpha)
        vel = jnp.array([240.0 * np.cos(a), 0.0, 240.0 * np.sin(a)])
        om = jnp.array([0.0, 0.25, 0.0])
        ref = _aero6_jit(table, vel, om, 1.1)
        two = _aero6_two_plane(table, other, vel, om)
        for x, y in zip(ref[:2], two[:2], strict=True):  # lbf / lbf ft, of ~1e4
            np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-9, atol=1e-3)
    for beta in (-120.0, -20.0, 7.0, 60.0):
        b = np.radians(beta)
        vel = jnp.array([240.0 * np.cos(b), 240.0 * np.sin(b), 0.0])
        ref = _aero6_jit(odd, vel, OMEGA, 1.1)
        two = _aero6_two_plane(odd, odd, vel, OMEGA)
        for x, y in zip(ref[:2], two[:2], strict=True):
            np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-9, atol=1e-3)
        zero = jnp.zeros(3)
        base = _aero6_two_plane(odd, odd, vel, zero)
        scaled = _aero6_two_plane(odd, _scaled(odd, cn=1.5, cm=0.5), vel, zero)
        f0, m0, f1, m1 = (np.asarray(x) for x in (base[0], base[1], scaled[0], scaled[1]))
        np.testing.assert_allclose(f1[1], 1.5 * f0[1], rtol=1e-12)
        np.testing.assert_allclose(m1[2], 0.5 * m0[2], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(f1[[0, 2]], f0[[0, 2]], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(m1[[0, 1]], m0[[0, 1]], rtol=1e-12, atol=1e-9)


def test_yaw_plane_tables_from_the_reference_file():
    """``aerodynamics.<body>_yaw_plane`` in a reference dict becomes System.<body>_yaw_aero (the
    package's reference has none: axisymmetric); a malformed one is refused, naming it."""
    import copy

    from cpasjax.config import System, load_reference
    from cpasjax.errors import DataError

    assert SYS.mated_yaw_aero is None and SYS.ptv_yaw_aero is None and SYS.cpss_yaw_aero is None
    ref = copy.deepcopy(load_reference())
    ref["aerodynamics"]["ptv_alone_yaw_plane"] = dict(ref["aerodynamics"]["ptv_alone"])
    sys2 = System.from_reference(ref)
    np.testing.assert_array_equal(sys2.ptv_yaw_aero.cn_nd, SYS.ptv_aero.cn_nd)
    assert sys2.mated_yaw_aero is None
    bad = dict(ref["aerodynamics"]["ptv_alone"])
    bad["alpha_deg"] = list(reversed(bad["alpha_deg"]))
    ref["aerodynamics"]["cpss_alone_yaw_plane"] = bad
    with pytest.raises(DataError, match=r"aerodynamics\.cpss_alone_yaw_plane"):
        System.from_reference(ref)
