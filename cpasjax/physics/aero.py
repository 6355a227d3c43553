"""Aerodynamic coefficient tables and body-axis forces/moments (paper Eqs. 1-2, 8; MODEL.md Sec. 5).

Tables are linear in alpha (deg), periodic over -180..180. Body axes: x forward along the platform,
z down; force = qbar S (-CA, -CN); moment about the MRC = qbar S L Cm (nose-up positive).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp


def wrap_deg(angle_deg):
    """Wrap to [-180, 180).

    Arguments:
        angle_deg: angle(s), deg, scalar or array.

    Returns:
        The same angle(s) wrapped into [-180, 180), deg, of the shape of ``angle_deg``.
    """
    return jnp.mod(angle_deg + 180.0, 360.0) - 180.0


class AeroTable(eqx.Module):
    """CA, CN, Cm vs alpha (deg); ``cm_scale`` multiplies Cm (KCm_ptv for the PTV alone)."""

    alpha_deg: jnp.ndarray
    ca_nd: jnp.ndarray
    cn_nd: jnp.ndarray
    cm_nd: jnp.ndarray

    def coefficients(self, alpha_deg):
        """CA, CN and Cm at the angle of attack ``alpha_deg`` (deg, wrapped to [-180, 180)).

        Linear interpolation in the table; Cm is the table's (``cm_scale`` is applied by the caller,
        :func:`body_aero`).

        Arguments:
            alpha_deg: angle of attack, deg, scalar or array (wrapped to [-180, 180) first).

        Returns:
            (CA, CN, Cm), nondimensional, each of the shape of ``alpha_deg``.
        """
        a = wrap_deg(alpha_deg)
        return (
            jnp.interp(a, self.alpha_deg, self.ca_nd),
            jnp.interp(a, self.alpha_deg, self.cn_nd),
            jnp.interp(a, self.alpha_deg, self.cm_nd),
        )


def wake_blend(d_ft, wake_distance_ft):
    """QD: smooth cubic 0 -> 1 over 0.8 D .. 1.2 D of distance behind the ramp edge (MODEL.md 5).

    Arguments:
        d_ft: distance of the point (the MRC) aft of the ramp edge, ft, scalar or array.
        wake_distance_ft: wake distance D, ft (the parameter ``wake_distance_in`` / 12).

    Returns:
        QD, nondimensional, 0 up to 0.8 D, 1 from 1.2 D on (C1 smoothstep between), of the
        broadcast shape of the arguments.
    """
    u = jnp.clip((d_ft / wake_distance_ft - 0.8) / 0.4, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def effective_cmq(qd, cmq_wake, cmq):
    """Pitch-damping derivative blended by the wake factor: (1 - QD) Cmq_wake + QD Cmq.

    The Cmq of Eq. 8 near the aircraft (MODEL.md Sec. 5): QD (:func:`wake_blend`) is 0 within
    0.8 D of the ramp edge and 1 beyond 1.2 D.

    Arguments:
        qd: wake blend QD, 0..1 (nondimensional).
        cmq_wake: Cmq inside the aircraft wake, nondimensional.
        cmq: Cmq in free stream, nondimensional.

    Returns:
        The effective Cmq, nondimensional.
    """
    return (1.0 - qd) * cmq_wake + qd * cmq


def body_aero(
    table: AeroTable,
    v_air_body_fps,
    rho_slug_per_ft3,
    sref_ft2,
    lref_ft,
    q_rps=0.0,
    cmq=0.0,
    cm_scale=1.0,
):
    """Body-axis aero force (Fx, Fz) [lbf] at the MRC and pitch moment [lbf ft] about the MRC.

    ``v_air_body_fps`` = (u, w) air-relative velocity of the MRC in body axes.

    Arguments:
        table: the body's :class:`AeroTable`.
        v_air_body_fps: (2,) air-relative velocity (u, w) of the MRC, body axes (x forward,
            z down), ft/s.
        rho_slug_per_ft3: air density, slug/ft^3.
        sref_ft2: reference area S, ft^2.
        lref_ft: reference length L, ft.
        q_rps: body pitch rate q, rad/s (default 0).
        cmq: pitch-damping derivative Cmq, nondimensional (Eq. 8; default 0: no damping).
        cm_scale: multiplies the table's Cm (KCm_ptv for the PTV alone; default 1).

    Returns:
        (force_body_lbf, moment_lbf_ft, alpha_deg, qbar_lbf_per_ft2): the (2,) force [Fx, Fz]
        in body axes, lbf; the pitch moment about the MRC, lbf ft (nose-up positive); the angle
        of attack atan2(w, u), deg (-180..180); the dynamic pressure, lbf/ft^2.
    """
    u, w = v_air_body_fps[0], v_air_body_fps[1]
    v2 = u * u + w * w
    v = jnp.sqrt(v2 + 1e-12)
    alpha_deg = jnp.degrees(jnp.arctan2(w, u))
    ca, cn, cm = table.coefficients(alpha_deg)
    qbar = 0.5 * rho_slug_per_ft3 * v2
    fx = -qbar * sref_ft2 * ca  # Eq. 1
    fz = -qbar * sref_ft2 * cn  # Eq. 2
    m = qbar * sref_ft2 * lref_ft * (cm_scale * cm + cmq * q_rps * lref_ft / (2.0 * v))  # Eq. 8
    return jnp.stack([fx, fz]), m, alpha_deg, qbar
