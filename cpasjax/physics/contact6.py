"""Ramp contact in 3-D (issue 16): the platform on the C-17 ramp with roller friction and the
lateral guide rails that keep it centred until it leaves the ramp.

Frames as :mod:`cpasjax.model.rigid6`: earth (aircraft-carried) x forward, y right, z down, ft;
the body's attitude a rotation matrix ``R`` (body -> earth). The deck's attitude is a rotation
matrix too, ``R_deck`` (deck axes -> earth: :func:`cpasjax.model.dynamics6.deck_dcm`), turning at
``omega_deck_rps``; its columns are ``e_deck`` (forward along the deck; (cos, 0, -sin) of the
deck angle when the aircraft only pitches), ``e_y`` (the lateral axis, along the ramp edge and
normal to the rails) and ``n_deck`` (into the deck; (sin, 0, cos)).

The contacts are MODEL.md Sec. 7's, widened to the platform's two lateral sides:

(a) each of the four platform bottom corners (aft/forward x left/right) against the deck while
    forward of the ramp edge;
(b) the ramp edge line against the platform bottom, at each lateral side of the platform (the
    point of the edge line in the side's vertical plane), while between the corners (the tip-off
    pivot);
(c) the lateral guide rails: each corner against the rail on its side, penetration
    ``|y| - (half width + gap)`` outward, while forward of the ramp edge.

Each normal force is the declared law N = k p + c dp/dt >= 0, smoothed as in the planar module;
for (a) and (b) each side carries half of the law evaluated at its own penetration (so a
symmetric platform carries the planar forces exactly), the rails the full law at each corner,
multiplied by the penetration switch so that a clear rail carries exactly nothing (model
choices, docs/model.md). Roller friction mu N opposes the slip velocity in the contact
plane, isotropic, with the declared tanh regularisation: -mu N tanh(|v_t| / v_ref) v_t / |v_t|,
which is the planar mu N tanh(v / v_ref) when the slip lies along one axis. With zero lateral
offset, roll and yaw, the rails carry exactly zero force (their penetration is -gap, where the
smoothed switch is 0 in float64) and every force lies in the x-z plane: the planar contacts.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .lines import smooth_relu

__all__ = ["RampContact6", "ramp_contacts6"]

W_PEN_FT = 1e-5
"""Smoothing of the penetration switch, ft (the planar module's; static penetration ~1e-3 ft)."""
W_SWITCH_FT = 1e-3
"""Smoothing of the "forward of the edge / between the corners" switches, ft."""
W_N_LBF = 1.0
"""Smoothing of N >= 0, lbf."""


class RampContact6(eqx.Module):
    """Contact constants and platform geometry (body frame: x forward, y right, z down, ft)."""

    k_lbf_per_ft: float
    """Declared contact stiffness (both sides together), lbf/ft."""
    c_lbf_s_per_ft: float
    """Declared contact damping (both sides together), lbf s/ft."""
    mu: float
    """Roller friction coefficient."""
    v_ref_fps: float
    """Friction regularisation speed, ft/s."""
    aft_corner_ft: jnp.ndarray
    """(3,) aft bottom corner on the centreline, body frame (the CPSS origin O)."""
    length_ft: float
    """Platform length, ft."""
    half_width_ft: float
    """Half the platform width, ft (a model choice: docs/model.md)."""
    rail_gap_ft: float
    """Lateral clearance between a platform side and its guide rail, ft."""

    def corners(self) -> jnp.ndarray:
        """(4, 3) bottom corners, body frame: aft-left, aft-right, forward-left, forward-right.

        Returns:
            (4, 3) array, ft: the aft corner +-half width in y, and those moved forward by the
            platform length.
        """
        a = self.aft_corner_ft
        hw = self.half_width_ft
        return jnp.stack(
            [
                a + jnp.array([0.0, -hw, 0.0]),
                a + jnp.array([0.0, hw, 0.0]),
                a + jnp.array([self.length_ft, -hw, 0.0]),
                a + jnp.array([self.length_ft, hw, 0.0]),
            ]
        )


def _gate(x, width):
    return 0.5 * (1.0 + jnp.tanh(x / width))


def _normal(k, c, p, p_dot):
    n_raw = k * smooth_relu(p, W_PEN_FT) + c * p_dot * _gate(p, W_PEN_FT)
    return smooth_relu(n_raw, W_N_LBF)


def _friction(n_lbf, v_slip, mu, v_ref):
    """-mu N tanh(|v| / v_ref) v / |v| for slip velocities (..., 3) in the contact plane."""
    s = jnp.sqrt(jnp.sum(v_slip * v_slip, -1) + 1e-30)
    return -(mu * n_lbf * jnp.tanh(s / v_ref) / s)[..., None] * v_slip


def ramp_contacts6(
    contact: RampContact6,
    pos_cg_ft,
    R_body_to_earth,
    vel_cg_fps,
    omega_earth_rps,
    cg_body_ft,
    edge_ft,
    v_edge_fps,
    R_deck,
    omega_deck_rps,
):
    """Total contact force (earth frame, lbf) and moment about the CG (earth frame, lbf ft).

    Arguments:
        contact: the :class:`RampContact6` constants and geometry.
        pos_cg_ft, vel_cg_fps: (3,) CG position and velocity, aircraft-carried earth frame.
        R_body_to_earth: (3, 3) attitude of the body.
        omega_earth_rps: (3,) body angular velocity in the earth frame, rad/s.
        cg_body_ft: (3,) CG in the body frame (the frame the corners are given in).
        edge_ft, v_edge_fps: (3,) ramp-edge point (on the aircraft centreline) and its velocity.
        R_deck: (3, 3) deck axes -> earth (columns e_deck, e_y, n_deck).
        omega_deck_rps: (3,) the aircraft's (deck's) angular velocity, earth frame, rad/s.

    Returns:
        (force_earth_lbf (3,), moment_earth_lbf_ft (3,)): sums of (a) corners, (b) edge, (c)
        rails; the moment of each force about the CG.
    """
    k, c, mu, vref = contact.k_lbf_per_ft, contact.c_lbf_s_per_ft, contact.mu, contact.v_ref_fps
    e_deck, e_y, n_deck = R_deck[:, 0], R_deck[:, 1], R_deck[:, 2]
    w_ac = omega_deck_rps
    ex_b, ey_b, ez_b = R_body_to_earth[:, 0], R_body_to_earth[:, 1], R_body_to_earth[:, 2]

    def at_body(points_body):
        rel = (points_body - cg_body_ft) @ R_body_to_earth.T
        return pos_cg_ft + rel, vel_cg_fps + jnp.cross(omega_earth_rps, rel), rel

    # (a) the four bottom corners against the deck, while forward of the ramp edge
    corners = contact.corners()
    r_c, v_c, rel_c = at_body(corners)
    rel_e = r_c - edge_ft
    along = rel_e @ e_deck
    p = rel_e @ n_deck
    v_deck = v_edge_fps + jnp.cross(w_ac, rel_e)
    v_rel = v_c - v_deck
    p_dot = v_rel @ n_deck  # d p / dt: the corner's velocity relative to the deck point under it
    on_ramp = _gate(along, W_SWITCH_FT)
    n_a = 0.5 * _normal(k, c, p, p_dot) * on_ramp  # the declared law, shared by the two sides
    slip = v_rel - (v_rel @ n_deck)[:, None] * n_deck
    f_a = -n_a[:, None] * n_deck + _friction(n_a, slip, mu, vref)

    # (c) the guide rails: each corner against the rail on its side (left corners y < 0)
    side = jnp.array([-1.0, 1.0, -1.0, 1.0])
    y_lat = rel_e @ e_y
    p_r = side * y_lat - (contact.half_width_ft + contact.rail_gap_ft)
    p_r_dot = side * (v_rel @ e_y)
    # gated by the penetration switch itself: exactly 0 when clear (no smoothing floor of N)
    n_r = _normal(k, c, p_r, p_r_dot) * _gate(p_r, W_PEN_FT) * on_ramp
    slip_r = v_rel - (v_rel @ e_y)[:, None] * e_y
    f_r = -(side * n_r)[:, None] * e_y + _friction(n_r, slip_r, mu, vref)

    # (b) the ramp edge line against the platform bottom, at each lateral side, between the
    # corners: the point of the edge line in the side's vertical plane (y_body = +-half width)
    r_o, _, _ = at_body(corners[:2])
    u = ((r_o - edge_ft) @ ey_b) / jnp.dot(e_y, ey_b)
    edge_pts = edge_ft + u[:, None] * e_y
    rel_o = edge_pts - r_o
    s_b = rel_o @ ex_b
    p_b = -(rel_o @ ez_b)
    rel_cg = edge_pts - pos_cg_ft
    v_bp = vel_cg_fps + jnp.cross(omega_earth_rps, rel_cg)
    v_ep = v_edge_fps + jnp.cross(w_ac, edge_pts - edge_ft)
    p_b_dot = -((v_ep - v_bp) @ ez_b)
    inside = _gate(s_b, W_SWITCH_FT) * _gate(contact.length_ft - s_b, W_SWITCH_FT)
    n_b = 0.5 * _normal(k, c, p_b, p_b_dot) * inside
    slip_b = v_bp - v_ep
    slip_b = slip_b - (slip_b @ ez_b)[:, None] * ez_b
    f_b = -n_b[:, None] * ez_b + _friction(n_b, slip_b, mu, vref)

    force = jnp.sum(f_a, 0) + jnp.sum(f_r, 0) + jnp.sum(f_b, 0)
    moment = (
        jnp.sum(jnp.cross(rel_c, f_a), 0)
        + jnp.sum(jnp.cross(rel_c, f_r), 0)
        + jnp.sum(jnp.cross(rel_cg, f_b), 0)
    )
    return force, moment
