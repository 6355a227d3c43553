"""Aerodynamics out of the pitch plane (issue 16): the pitch-plane tables in the plane of total
incidence, for the 6-DOF bodies.

Body axes x forward, y right, z down (the planar model's x-z plane with y added), ``v_air_body_fps``
= (u, v, w) the air-relative velocity of the MRC in body axes, ``omega_body_rps`` = (p, q, r).

Total angle of attack alpha_t = atan2(s, u), s = sqrt(v^2 + w^2), and the incidence-plane
direction e = (v, w) / s. Each coefficient C of a pitch-plane table (alpha in -180..180) is split
into its parts odd and even in alpha, C_odd(a) = (C(a) - C(-a)) / 2 and C_even(a) = (C(a) +
C(-a)) / 2, both taken at alpha_t:

- the odd parts act in the plane of total incidence (the axisymmetric treatment: side force and
  yaw moment come from the same CN and Cm curves at the total angle):
  crossflow force -qbar S CN_odd(alpha_t) e, moment qbar S L Cm_odd(alpha_t) (e_z, -e_y) about
  body (y, z), axial coefficient CA_odd(alpha_t) e_z;
- the even parts, the table's asymmetry between +alpha and -alpha (a trim offset of the PTV, a
  platform that is not a body of revolution), stay in the body's own x-z plane: normal force
  -qbar S CN_even(alpha_t) along body z, pitch moment qbar S L Cm_even(alpha_t), axial CA_even;
- damping: pitch qbar S L Cmq q L / (2 V), yaw the same with r (yaw damping equal to pitch
  damping, Eq. 8 in both planes); roll moment zero (the reference gives no roll data).

For a table that is odd in CN and Cm and even in CA this is the axisymmetric model exactly: the
CPSS table of the reference file is (to its printed digits); the mated table's CA and CN are and
its Cm nearly (|Cm(a) + Cm(-a)| <= 0.1); the PTV's is not (its trim offset). In the pitch plane
(v = 0) e = (0, sign w) and the formulas give the table at the signed alpha = atan2(w, u) for
every table: the planar :func:`cpasjax.physics.aero.body_aero` to rounding (tests/test_aero6.py).
Everything is smooth in (u, v, w) away from zero speed (s is regularised by 1e-12 ft^2/s^2, as
in the planar module).

Non-axisymmetric switch (``yaw_table``, where one is supplied: ``System.*_yaw_aero``): two planes
instead of the plane of total incidence. The pitch plane takes ``table`` at alpha = atan2(w, u)
(normal force along -z, pitch moment), the yaw plane ``yaw_table`` at the sideslip angle
beta_y = atan2(v, u) (its CN the side force along -y, its Cm the yaw moment with the sign of the
axisymmetric case: - qbar S L Cm about z), the axial force the pitch table's CA at the total
angle as above; damping as above. In the pitch plane (v = 0) this is the axisymmetric model
exactly, whatever the yaw table; in the yaw plane (w = 0) with a yaw table equal to an odd
pitch table too (tests/test_aero6.py)."""

from __future__ import annotations

import jax.numpy as jnp

from .aero import AeroTable

__all__ = ["body_aero6", "split_coefficients"]


def split_coefficients(table: AeroTable, alpha_t_deg):
    """The parts of CA, CN and Cm odd and even in alpha, at ``alpha_t_deg`` (deg, 0..180).

    Arguments:
        table: the pitch-plane :class:`~cpasjax.physics.aero.AeroTable`.
        alpha_t_deg: total angle of attack, deg (0..180), scalar or array.

    Returns:
        ((CA_odd, CA_even), (CN_odd, CN_even), (Cm_odd, Cm_even)), nondimensional, each of the
        shape of ``alpha_t_deg``.
    """
    plus = table.coefficients(alpha_t_deg)
    minus = table.coefficients(-alpha_t_deg)
    return tuple((0.5 * (a - b), 0.5 * (a + b)) for a, b in zip(plus, minus, strict=True))


def body_aero6(
    table: AeroTable,
    v_air_body_fps,
    rho_slug_per_ft3,
    sref_ft2,
    lref_ft,
    omega_body_rps=(0.0, 0.0, 0.0),
    cmq=0.0,
    cm_scale=1.0,
    yaw_table: AeroTable | None = None,
):
    """Body-axis aero force (lbf) at the MRC and moment (lbf ft) about the MRC, in 3-D.

    Arguments:
        table: the pitch-plane :class:`~cpasjax.physics.aero.AeroTable`.
        v_air_body_fps: (3,) air-relative velocity (u, v, w) of the MRC, body axes, ft/s.
        rho_slug_per_ft3: air density, slug/ft^3.
        sref_ft2, lref_ft: reference area (ft^2) and length (ft).
        omega_body_rps: (3,) body rates (p, q, r), rad/s (p enters nothing: no roll damping data).
        cmq: pitch (and yaw) damping derivative, nondimensional (Eq. 8).
        cm_scale: multiplies the static Cm (KCm_ptv for the PTV alone).
        yaw_table: None (axisymmetric: the plane of total incidence) or the yaw-plane table
            (two planes, the module's non-axisymmetric switch).

    Returns:
        (force_body_lbf (3,), moment_body_lbf_ft (3,), alpha_total_deg, qbar_lbf_per_ft2).
    """
    u, v, w = v_air_body_fps[0], v_air_body_fps[1], v_air_body_fps[2]
    s2 = v * v + w * w
    s = jnp.sqrt(s2 + 1e-12)
    v2 = u * u + s2
    speed = jnp.sqrt(v2 + 1e-12)
    alpha_t_deg = jnp.degrees(jnp.arctan2(s, u))
    (ca_o, ca_e), (cn_o, cn_e), (cm_o, cm_e) = split_coefficients(table, alpha_t_deg)
    ey, ez = v / s, w / s
    qbar = 0.5 * rho_slug_per_ft3 * v2
    qs = qbar * sref_ft2
    fx = -qs * (ca_e + ca_o * ez)  # Eq. 1 (axial, in the plane of total incidence)
    damp = cmq * lref_ft / (2.0 * speed)  # Eq. 8, pitch and yaw alike
    if yaw_table is None:
        fy = -qs * cn_o * ey  # Eq. 2 (the crossflow part along e)
        fz = -qs * (cn_o * ez + cn_e)  # Eq. 2
        cm_pitch, cm_yaw = cm_o * ez + cm_e, cm_o * ey
    else:  # two planes: the pitch table at alpha, the yaw table at beta_y
        _, cn_p, cm_p = table.coefficients(jnp.degrees(jnp.arctan2(w, u)))
        _, cn_y, cm_y = yaw_table.coefficients(jnp.degrees(jnp.arctan2(v, u)))
        fy = -qs * cn_y  # Eq. 2, yaw plane
        fz = -qs * cn_p  # Eq. 2
        cm_pitch, cm_yaw = cm_p, cm_y
    my = qs * lref_ft * (cm_scale * cm_pitch + damp * omega_body_rps[1])  # Eq. 8
    mz = qs * lref_ft * (-cm_scale * cm_yaw + damp * omega_body_rps[2])  # Eq. 8, yaw plane
    mx = jnp.zeros_like(my)
    return jnp.stack([fx, fy, fz]), jnp.stack([mx, my, mz]), alpha_t_deg, qbar
