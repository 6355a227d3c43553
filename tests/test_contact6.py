"""Ramp contact in 3-D (cpasjax.physics.contact6, issue 16): with the platform centred and level
the four corners, the two-sided edge contact and the (clear) guide rails give exactly the
planar contact force and moment; the mirror image gives the mirrored loads; the rails push a
platform back towards the centreline once it has used its clearance and resist yaw; forward-mode
derivatives match central differences."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cpasjax as cj
from cpasjax.model import dynamics as dyn
from cpasjax.model import dynamics6 as d6
from cpasjax.model import rigid6 as r6
from cpasjax.physics.contact6 import RampContact6, ramp_contacts6

SYS = cj.system()
IN = 1.0 / 12.0
CONTACT = RampContact6(
    k_lbf_per_ft=float(SYS.contact_k_lbf_per_ft),
    c_lbf_s_per_ft=float(SYS.contact_c_lbf_s_per_ft),
    mu=float(SYS.friction_mu),
    v_ref_fps=float(SYS.friction_v_ref_fps),
    aft_corner_ft=jnp.array([SYS.aft_corner_ft[0], 0.0, SYS.aft_corner_ft[1]]),
    length_ft=float(SYS.platform_length_ft),
    half_width_ft=54.0 * IN,
    rail_gap_ft=0.5 * IN,
)
CG2 = np.array([130.0, -55.0]) * IN  # body frame (x, z), ft
CG3 = np.array([CG2[0], 0.0, CG2[1]])
THETA_AC = 0.06  # rad
Q_AC = 0.015  # rad/s


def _deck():
    e = np.array([np.cos(THETA_AC), -np.sin(THETA_AC)])
    n = np.array([np.sin(THETA_AC), np.cos(THETA_AC)])
    return e, n


def _state(along_aft_ft, pen_ft, dtheta, vel2, q):
    """A planar mated state: the aft corner ``along_aft_ft`` forward of the edge (negative:
    behind it, the tip-off) at penetration ``pen_ft`` below the deck, pitch THETA_AC + dtheta,
    CG velocity ``vel2`` (along the deck, into the deck), ft/s."""
    e, n = _deck()
    theta = THETA_AC + dtheta
    R = np.asarray(dyn.rot(theta))
    aft = np.asarray(SYS.aft_corner_ft)
    r_aft = along_aft_ft * e + pen_ft * n
    pos = r_aft - R @ (aft - CG2)
    return pos, theta, vel2[0] * e + vel2[1] * n, float(q)


def _planar(pos, theta, vel, q):
    y = dyn.State(
        body_pos_ft=jnp.asarray(pos)[None],
        body_theta_rad=jnp.asarray([theta]),
        body_vel_fps=jnp.asarray(vel)[None],
        body_q_rps=jnp.asarray([q]),
        node_pos_ft=jnp.zeros((0, 2)),
        node_vel_fps=jnp.zeros((0, 2)),
        theta_ac_rad=jnp.asarray(THETA_AC),
    )
    e, n = _deck()
    f, m = dyn._ramp_contacts(
        y,
        SYS,
        jnp.asarray(CG2)[None],
        jnp.zeros(2),
        jnp.zeros(2),
        jnp.asarray(e),
        jnp.asarray(n),
        jnp.asarray(Q_AC),
    )
    return np.asarray(f)[0], float(np.asarray(m)[0])


#: the deck at THETA_AC, turning at Q_AC about y (deck axes -> earth, earth angular velocity)
R_DECK = np.asarray(d6.deck_dcm(0.0, THETA_AC, 0.0))
W_DECK = np.array([0.0, Q_AC, 0.0])


@jax.jit
def _c6(pos3, quat, vel3, omega_earth, edge3, v_edge3):
    R = r6.dcm(quat)
    return ramp_contacts6(
        CONTACT, pos3, R, vel3, omega_earth, jnp.asarray(CG3), edge3, v_edge3, R_DECK, W_DECK
    )


def _lift(pos, theta, vel, q, dy=0.0, vy=0.0, yaw=0.0, roll=0.0, r=0.0):
    quat = r6.quat_from_euler(roll, theta, yaw)
    return (
        jnp.array([pos[0], dy, pos[1]]),
        quat,
        jnp.array([vel[0], vy, vel[1]]),
        jnp.array([0.0, q, r]),
        jnp.zeros(3),
        jnp.zeros(3),
    )


STATES = {
    "on the deck, both corners in contact": (12.0, 2e-3, 0.0, [-3.0, 0.2], 0.0),
    "rolling, aft corner lifting": (6.0, 1e-3, 2e-5, [-8.0, -0.05], 0.003),
    # the aft end out over the air, pitching nose-up about the edge (forward corners clear)
    "tip-off on the edge": (-4.0, 4 * 2e-3 + 5e-4, 2e-3, [-25.0, 0.6], 0.05),
    "tip-off, edge pressing hard": (-9.0, 9 * 4e-3 + 1e-3, 4e-3, [-40.0, 1.5], 0.2),
}


@pytest.mark.parametrize("name", sorted(STATES))
def test_centred_level_platform_is_the_planar_contact(name):
    pos, theta, vel, q = _state(*STATES[name])
    f2, m2 = _planar(pos, theta, vel, q)
    f3, m3 = (np.asarray(x) for x in _c6(*_lift(pos, theta, vel, q)))
    scale = max(np.abs(f2).max(), 1.0)
    assert scale > 100.0, "the state must load the contacts"
    np.testing.assert_allclose(f3[[0, 2]], f2, rtol=1e-9, atol=1e-9 * scale)
    np.testing.assert_allclose(m3[1], m2, rtol=1e-9, atol=1e-9 * scale * 30)
    assert f3[1] == 0.0 and abs(m3[0]) < 1e-9 * scale and abs(m3[2]) < 1e-9 * scale


@pytest.mark.parametrize("name", sorted(STATES))
def test_mirror_image_gives_mirrored_loads(name):
    """Lateral offset, lateral velocity, yaw, roll and yaw rate of one sign against the other:
    Fy, Mx, Mz change sign, Fx, Fz, My do not."""
    pos, theta, vel, q = _state(*STATES[name])
    kw = dict(dy=0.06, vy=0.4, yaw=0.004, roll=0.002, r=0.01)
    a = [np.asarray(x) for x in _c6(*_lift(pos, theta, vel, q, **kw))]
    b = [np.asarray(x) for x in _c6(*_lift(pos, theta, vel, q, **{k: -v for k, v in kw.items()}))]
    s = max(np.abs(a[0]).max(), 1.0)
    np.testing.assert_allclose(b[0], a[0] * [1, -1, 1], rtol=1e-9, atol=1e-9 * s)
    np.testing.assert_allclose(b[1], a[1] * [-1, 1, -1], rtol=1e-9, atol=1e-7 * s)


def test_rails_centre_the_platform_and_resist_yaw():
    pos, theta, vel, q = _state(*STATES["on the deck, both corners in contact"])
    gap = CONTACT.rail_gap_ft
    fy = {}
    for dy in (-2 * gap, -0.5 * gap, 0.5 * gap, 2 * gap):
        f, _ = _c6(*_lift(pos, theta, vel, q, dy=dy))
        fy[dy] = float(f[1])
    assert fy[0.5 * gap] == 0.0 and fy[-0.5 * gap] == 0.0  # inside the clearance: no rail force
    # past it: pushed back, by the declared stiffness on the penetration (two corners per side)
    assert fy[2 * gap] == pytest.approx(-2 * CONTACT.k_lbf_per_ft * gap, rel=1e-3)
    assert fy[-2 * gap] == pytest.approx(2 * CONTACT.k_lbf_per_ft * gap, rel=1e-3)
    # yawed nose-right by more than the clearance allows over the platform length: the forward
    # corners meet the right rail, the aft ones the left: a restoring (nose-left) yaw moment
    yaw = 3.0 * gap / CONTACT.length_ft
    _, m = _c6(*_lift(pos, theta, vel, q, yaw=yaw))
    _, m0 = _c6(*_lift(pos, theta, vel, q, yaw=0.5 * gap / CONTACT.length_ft))
    assert float(m[2]) < -1e5 and abs(float(m0[2])) < 1e-3 * abs(float(m[2]))


def test_derivatives_match_central_differences():
    """d(force, moment)/d(lateral offset, lateral velocity, yaw, yaw rate) at a state where a
    rail and the edge are both loaded."""
    pos, theta, vel, q = _state(*STATES["tip-off on the edge"])
    gap = CONTACT.rail_gap_ft

    def f(x):
        F, M = _c6(*_lift(pos, theta, vel, q, dy=x[0], vy=x[1], yaw=x[2], r=x[3]))
        return jnp.concatenate([F, M])

    x0 = np.array([1.3 * gap, 0.2, 0.3 * gap / CONTACT.length_ft, 0.01])
    J = np.asarray(jax.jacfwd(f)(jnp.asarray(x0)))
    for k, h in enumerate((1e-7, 1e-5, 1e-9, 1e-5)):
        d = np.zeros(4)
        d[k] = h
        fd = (np.asarray(f(jnp.asarray(x0 + d))) - np.asarray(f(jnp.asarray(x0 - d)))) / (2 * h)
        np.testing.assert_allclose(J[:, k], fd, rtol=1e-4, atol=1e-5 * np.abs(J[:, k]).max())


def test_a_platform_turning_with_the_deck_feels_no_damping():
    """The declared law's c dp/dt uses the penetration rate: a platform resting on the deck and
    turning with it (the aircraft pitching, rolling and yawing) has dp/dt = 0, so its contact
    force is the one without damping, in the planar model and in 3-D."""
    pen = 2e-3  # ft, both corners
    # planar: the body at the deck angle, moving with the deck (rotation about the origin)
    pos, theta, _, _ = _state(8.0, pen, 0.0, [0.0, 0.0], 0.0)
    vel = Q_AC * np.array([pos[1], -pos[0]])  # omega x r in the x-z plane
    y = dyn.State(
        body_pos_ft=jnp.asarray(pos)[None],
        body_theta_rad=jnp.asarray([theta]),
        body_vel_fps=jnp.asarray(vel)[None],
        body_q_rps=jnp.asarray([Q_AC]),
        node_pos_ft=jnp.zeros((0, 2)),
        node_vel_fps=jnp.zeros((0, 2)),
        theta_ac_rad=jnp.asarray(THETA_AC),
    )
    e, n = _deck()
    sys0 = eqx.tree_at(lambda s: s.contact_c_lbf_s_per_ft, SYS, 0.0)
    args = (jnp.asarray(CG2)[None], jnp.zeros(2), jnp.zeros(2), jnp.asarray(e), jnp.asarray(n))
    f_c, m_c = dyn._ramp_contacts(y, SYS, *args, jnp.asarray(Q_AC))
    f_0, m_0 = dyn._ramp_contacts(y, sys0, *args, jnp.asarray(Q_AC))
    assert float(np.linalg.norm(f_0)) > 1e3
    np.testing.assert_allclose(f_c, f_0, rtol=1e-12)
    np.testing.assert_allclose(m_c, m_0, rtol=1e-12)
    # 3-D: a rolled, yawed, pitched deck turning about all three axes
    R_deck = np.asarray(d6.deck_dcm(0.05, THETA_AC, -0.03))
    w = np.array([0.02, Q_AC, -0.01])  # earth frame, rad/s
    aft = np.asarray(CONTACT.aft_corner_ft)
    r_aft = R_deck @ np.array([8.0, 0.0, pen])  # edge at the origin
    pos3 = r_aft - R_deck @ (aft - CG3)
    vel3 = np.cross(w, pos3)
    R_body = jnp.asarray(R_deck)  # the platform aligned with the deck
    out = {}
    for name, con in (("c", CONTACT), ("0", eqx.tree_at(lambda c: c.c_lbf_s_per_ft, CONTACT, 0.0))):
        out[name] = ramp_contacts6(
            con, pos3, R_body, vel3, w, jnp.asarray(CG3), jnp.zeros(3), jnp.zeros(3), R_deck, w
        )
    assert float(np.linalg.norm(out["0"][0])) > 1e3
    np.testing.assert_allclose(out["c"][0], out["0"][0], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(out["c"][1], out["0"][1], rtol=1e-12, atol=1e-8)
