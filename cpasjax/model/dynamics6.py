"""State equations of every phase in three dimensions (issue 16, step 4), pure ``f(t, y, args)``.

The same phases, line networks, force laws and switches as :mod:`cpasjax.model.dynamics`, with
the bodies as 6-DOF rigid bodies (:mod:`cpasjax.model.rigid6`), the line nodes and the chute node
in 3-D, the aerodynamics in the plane of total incidence (:mod:`cpasjax.physics.aero6`) and the
ramp contact at the platform's two sides with lateral guide rails
(:mod:`cpasjax.physics.contact6`). Frames: the aircraft-carried inertial frame of the planar
model (x forward, z down) with y to the right; body x forward, y right, z down; the aircraft
pitches about y (deck angle, pitch rate as in the planar model) and, where the flight gives them,
rolls and yaws with its roll and yaw rates (:func:`aircraft6`: the deck, its rails and the ramp
edge turn with it; zero rates are the planar aircraft exactly).

Exact reduction: with every out-of-plane quantity zero (lateral positions and velocities, roll,
yaw, p, r) the derivative of a lifted planar state is the lifted planar derivative
(:func:`lift`, :func:`project`; tests/test_dynamics6.py over every phase kind on states of a
planar run). Inertia: the reference file gives Iyy only; ``System6`` takes Ixx and Izz as
ratios to Iyy (default 1, products of inertia zero), which the reduction does not see.
Wind (``Conditions.wind_at``): the air-relative velocity is v + V0 e_x - W(t) at the chute node
and at the bodies' moment reference centres. Lateral offsets: ``Conditions.cpss_cg_y_ft``
(:func:`body_cgs6`) and ``attach_y_ft`` (:func:`attach_points6`).
Aircraft roll at release (``Conditions.aircraft_roll_deg``, phi): the state lives in the
aircraft's rolled carried frame (the level one rotated by phi about x through the aircraft CG, so
the deck, rails and lines are as at zero roll); gravity is g (0, sin phi, cos phi) there
(:func:`gravity_fps2`), the wind is rotated into it and altitudes come from the level z
(:func:`level_z_ft`); outputs go back to the level frame with :func:`roll_dcm` /
:func:`to_level`. A constant rotation of an inertial frame is inertial: nothing else changes.
Effects (:mod:`cpasjax.model.effects`) are planar and not yet taken here.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..config import Conditions, Params, System, mass_split
from ..physics.aero import effective_cmq, wake_blend
from ..physics.aero6 import body_aero6
from ..physics.contact6 import RampContact6, ramp_contacts6
from . import rigid6 as r6
from .dynamics import (
    Context,
    PhaseSpec,
    State,
    attach_points,
    body_props,
    chute_drag_lbf,
    line_forces,
)

__all__ = [
    "State6",
    "System6",
    "aircraft6",
    "attach_points6",
    "body_cgs6",
    "deck_dcm",
    "evaluate6",
    "gravity_fps2",
    "level_z_ft",
    "lift",
    "project",
    "roll_dcm",
    "to_level",
]

IN_PER_FT = 12.0


class State6(eqx.Module):
    """Bodies (leading axis = body), line nodes, aircraft pitch, in 3-D."""

    body_pos_ft: Any  # (nb, 3) CG position, aircraft-carried frame
    body_quat: Any  # (nb, 4) body-to-earth attitude (w, x, y, z)
    body_vel_fps: Any  # (nb, 3)
    body_omega_rps: Any  # (nb, 3) body rates (p, q, r), body axes
    node_pos_ft: Any  # (nn, 3), aircraft-carried frame
    node_vel_fps: Any  # (nn, 3), relative to the aircraft-carried frame
    theta_ac_rad: Any  # () deck angle (aircraft pitch), rad, nose-up +
    phi_ac_rad: Any  # () aircraft roll since release, rad, + right wing down (deck axes)
    psi_ac_rad: Any  # () aircraft yaw since release, rad, + nose right (deck axes)


class System6(eqx.Module):
    """What the 3-D model adds to :class:`~cpasjax.config.System` (model choices,
    docs/model.md): the ramp contact geometry and the inertia ratios."""

    contact: RampContact6
    ixx_over_iyy: float = 1.0
    izz_over_iyy: float = 1.0

    @staticmethod
    def from_system(
        system: System,
        platform_width_in: float = 108.0,
        rail_gap_in: float = 0.5,
        ixx_over_iyy: float = 1.0,
        izz_over_iyy: float = 1.0,
    ) -> System6:
        """The 3-D additions for ``system``: platform width (in, default the standard airdrop
        platform's 108 in), rail clearance a side (in), Ixx/Iyy and Izz/Iyy.

        Arguments:
            system: the reference-file constants (contact stiffness, damping and friction, aft
                bottom corner, platform length).
            platform_width_in: platform width, in (default 108).
            rail_gap_in: lateral clearance between each platform side and its guide rail, in
                (default 0.5).
            ixx_over_iyy: roll inertia as a ratio to the pitch inertia Iyy (default 1).
            izz_over_iyy: yaw inertia as a ratio to Iyy (default 1).

        Returns:
            The :class:`System6` (contact geometry in ft, the aft corner on the centreline).
        """
        a = jnp.asarray(system.aft_corner_ft)
        contact = RampContact6(
            k_lbf_per_ft=system.contact_k_lbf_per_ft,
            c_lbf_s_per_ft=system.contact_c_lbf_s_per_ft,
            mu=system.friction_mu,
            v_ref_fps=system.friction_v_ref_fps,
            aft_corner_ft=jnp.stack([a[0], 0.0 * a[0], a[1]]),
            length_ft=system.platform_length_ft,
            half_width_ft=0.5 * platform_width_in / IN_PER_FT,
            rail_gap_ft=rail_gap_in / IN_PER_FT,
        )
        return System6(contact, ixx_over_iyy, izz_over_iyy)


def _xz(v2):
    """Planar (..., 2) [x, z] -> (..., 3) [x, 0, z]."""
    return jnp.stack([v2[..., 0], 0.0 * v2[..., 0], v2[..., 1]], -1)


#: Attach points moved by ``Conditions.attach_y_ft`` (the extraction line's: EFTC, backstop).
LATERAL_ATTACH = ("eftc", "backstop")


def body_cgs6(n_bodies: int, system: System, cond: Conditions):
    """Body-frame CGs [x, y, z] (ft from the CPSS origin) of the bodies of a phase: the planar
    ones (:func:`cpasjax.model.dynamics.body_props`) with the lateral CPSS CG shift
    ``cond.cpss_cg_y_ft`` (the CPSS by all of it, the mated body by the CPSS mass fraction, the
    PTV not).

    Arguments:
        n_bodies: 1 (the mated body) or 2 (PTV and CPSS).
        system: the reference-file constants.
        cond: the flight's conditions (mass properties, ``cpss_cg_offset_ft``,
            ``cpss_cg_y_ft``).

    Returns:
        (nb, 3): the mated body, or the PTV (index 0) and the CPSS (index 1).
    """
    ms = mass_split(system, cond)
    dy = cond.cpss_cg_y_ft
    if n_bodies == 1:
        cg = _xz(ms.mated_cg_ft[None])
        y = jnp.stack([ms.cpss_mass_slug / ms.mated_mass_slug * dy])
    else:
        cg = _xz(jnp.stack([ms.ptv_cg_ft, ms.cpss_cg_ft]))
        y = jnp.stack([0.0 * dy, dy])
    return cg.at[:, 1].set(y)


def attach_points6(net, cond: Conditions):
    """Body-frame attach points [x, y, z] (ft) of ``net``: the planar ones, those of
    :data:`LATERAL_ATTACH` shifted laterally by ``cond.attach_y_ft``.

    Arguments:
        net: the line network (its attach points and their names).
        cond: the flight's conditions (``attach_y_ft``, ft, + right).

    Returns:
        (nA, 3) attach points, body frame, ft from the CPSS origin.
    """
    pts = _xz(attach_points(net, None))
    lateral = np.array([n in LATERAL_ATTACH for n in net.attach_names], dtype=float)
    return pts.at[:, 1].add(jnp.asarray(lateral) * cond.attach_y_ft)


def lift(y: State) -> State6:
    """The 6-DOF state of a planar one: y = 0, no roll or yaw, p = r = 0.

    Arguments:
        y: the planar :class:`~cpasjax.model.dynamics.State`.

    Returns:
        The :class:`State6`: positions and velocities [x, 0, z], the pitch as a quaternion
        about +y, body rates (0, q, 0), the aircraft's roll and yaw 0.
    """
    b = r6.from_planar(
        y.body_pos_ft[:, 0],
        y.body_pos_ft[:, 1],
        y.body_theta_rad,
        y.body_vel_fps[:, 0],
        y.body_vel_fps[:, 1],
        y.body_q_rps,
    )
    return State6(
        body_pos_ft=b.pos_ft,
        body_quat=b.quat,
        body_vel_fps=b.vel_fps,
        body_omega_rps=b.omega_rps,
        node_pos_ft=_xz(y.node_pos_ft),
        node_vel_fps=_xz(y.node_vel_fps),
        theta_ac_rad=y.theta_ac_rad,
        phi_ac_rad=jnp.zeros_like(y.theta_ac_rad),
        psi_ac_rad=jnp.zeros_like(y.theta_ac_rad),
    )


def deck_dcm(phi_rad, theta_rad, psi_rad):
    """(3, 3) rotation from the deck's axes (x forward along the deck, y right, z into the deck)
    to the rolled carried frame: 3-2-1 Euler angles, R = Rz(psi) Ry(theta) Rx(phi).

    Arguments:
        phi_rad: aircraft roll since release, rad (+ right wing down).
        theta_rad: deck angle, rad (nose-up +; the planar model's ``theta_ac_rad``).
        psi_rad: aircraft yaw since release, rad (+ nose right).

    Returns:
        (3, 3) array; at zero roll and yaw the planar deck: columns e_deck = (cos, 0, -sin),
        e_y, n_deck = (sin, 0, cos).
    """
    cf, sf = jnp.cos(phi_rad), jnp.sin(phi_rad)
    ct, st = jnp.cos(theta_rad), jnp.sin(theta_rad)
    cp, sp = jnp.cos(psi_rad), jnp.sin(psi_rad)
    return jnp.stack(
        [
            jnp.stack([ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp]),
            jnp.stack([ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp]),
            jnp.stack([-st, sf * ct, cf * ct]),
        ]
    )


def aircraft6(t, y: State6, cond: Conditions, system: System, rate_on: bool):
    """The aircraft's deck in 3-D: its attitude, angular velocity, ramp edge and the Euler-angle
    rates that the state integrates.

    The aircraft turns about its CG (the carried frame's origin) with the body rates (p, q, r)
    of :meth:`~cpasjax.config.Conditions.aircraft_rates_rps`, taken about the deck's axes (the
    ramp's incline relative to the fuselage is not separated: docs/model.md). With p = r = 0
    this is the planar model's aircraft (:func:`cpasjax.model.dynamics.aircraft`) exactly.

    Arguments:
        t: time, s t-RC.
        y: the 3-D state (its ``theta_ac_rad``, ``phi_ac_rad``, ``psi_ac_rad`` are read).
        cond: the flight's conditions (the aircraft rate tables).
        system: the reference-file constants (``ramp_edge_from_ac_cg_ft``).
        rate_on: False in the locked phase (the aircraft does not turn the state then).

    Returns:
        (R_deck (3, 3) deck axes -> rolled carried frame, omega_deck_rps (3,) the aircraft's
        angular velocity in the carried frame, edge_ft (3,) the ramp-edge point on the centreline,
        v_edge_fps (3,) its velocity, (dphi, dtheta, dpsi) the Euler-angle rates, rad/s).
    """
    pqr = cond.aircraft_rates_rps(t) if rate_on else jnp.zeros(3) * t
    R = deck_dcm(y.phi_ac_rad, y.theta_ac_rad, y.psi_ac_rad)
    w_e = R @ pqr
    edge = R @ _xz(system.ramp_edge_from_ac_cg_ft)
    v_edge = jnp.cross(w_e, edge)
    p, q, r = pqr[0], pqr[1], pqr[2]
    cf, sf = jnp.cos(y.phi_ac_rad), jnp.sin(y.phi_ac_rad)
    qr = q * sf + r * cf
    rates = (p + jnp.tan(y.theta_ac_rad) * qr, q * cf - r * sf, qr / jnp.cos(y.theta_ac_rad))
    return R, w_e, edge, v_edge, rates


def roll_dcm(cond: Conditions):
    """(3, 3) rotation from the aircraft's rolled carried frame to the level one: about x by the
    aircraft roll phi (``Conditions.aircraft_roll_deg``, + right wing down).

    Arguments:
        cond: the flight's conditions (``aircraft_roll_deg``, deg).

    Returns:
        (3, 3) array Rx(phi): v_level = R v_rolled (the identity at zero roll).
    """
    phi = jnp.radians(jnp.asarray(cond.aircraft_roll_deg, dtype=float))
    c, s, one, zero = jnp.cos(phi), jnp.sin(phi), jnp.ones_like(phi), jnp.zeros_like(phi)
    return jnp.stack(
        [jnp.stack([one, zero, zero]), jnp.stack([zero, c, -s]), jnp.stack([zero, s, c])]
    )


def gravity_fps2(cond: Conditions, g_fps2):
    """(3,) gravitational acceleration in the rolled carried frame, ft/s^2: R^T (0, 0, g).

    Arguments:
        cond: the flight's conditions (``aircraft_roll_deg``).
        g_fps2: gravitational acceleration, ft/s^2 (a scalar).

    Returns:
        (3,) array g (0, sin phi, cos phi), ft/s^2.
    """
    return g_fps2 * roll_dcm(cond)[2]


def level_z_ft(cond: Conditions, pos_ft):
    """Level-frame z (ft, down) of rolled-frame positions ``pos_ft`` (..., 3): (R pos)_z.

    Arguments:
        cond: the flight's conditions (``aircraft_roll_deg``).
        pos_ft: (..., 3) positions in the rolled carried frame, ft.

    Returns:
        (...) level-frame z, ft (down; relative to the aircraft CG, the carried frame's
        origin).
    """
    return jnp.einsum("j,...j->...", roll_dcm(cond)[2], pos_ft)


def to_level(y: State6, cond: Conditions) -> State6:
    """``y`` (rolled carried frame) in the level carried frame: positions, velocities and the
    attitude quaternions rotated by :func:`roll_dcm` (body rates, in body axes, unchanged).

    Arguments:
        y: the 3-D state, rolled carried frame.
        cond: the flight's conditions (``aircraft_roll_deg``).

    Returns:
        The :class:`State6` in the level carried frame (body and node positions and
        velocities, body attitudes; the aircraft angles as they are).
    """
    R = roll_dcm(cond)
    half = 0.5 * jnp.radians(jnp.asarray(cond.aircraft_roll_deg, dtype=float))
    q_roll = jnp.stack([jnp.cos(half), jnp.sin(half), 0.0 * half, 0.0 * half])
    rot = lambda v: jnp.einsum("ij,...j->...i", R, v)  # noqa: E731
    return eqx.tree_at(
        lambda s: (s.body_pos_ft, s.body_vel_fps, s.body_quat, s.node_pos_ft, s.node_vel_fps),
        y,
        (
            rot(y.body_pos_ft),
            rot(y.body_vel_fps),
            r6.quat_mul(q_roll, y.body_quat),
            rot(y.node_pos_ft),
            rot(y.node_vel_fps),
        ),
    )


def project(y6: State6) -> tuple[State, dict[str, Any]]:
    """The planar projection of a 6-DOF state and its out-of-plane residue (lateral node and body
    positions and velocities, roll, yaw, p, r), which a planar run keeps at zero.

    Arguments:
        y6: the 3-D state.

    Returns:
        (state, residue): ``state`` the planar :class:`~cpasjax.model.dynamics.State` (x and z
        components, the pitch :func:`cpasjax.model.rigid6.to_planar` takes, q); ``residue`` a
        dict of ``y_ft``, ``vy_fps``, ``p_rps``, ``r_rps``, ``roll_rad``, ``yaw_rad`` (nb,),
        ``phi_ac_rad``, ``psi_ac_rad`` () and ``node_y_ft``, ``node_vy_fps`` (nn,).
    """
    b = r6.to_planar(r6.Body6(y6.body_pos_ft, y6.body_vel_fps, y6.body_quat, y6.body_omega_rps))
    planar = State(
        body_pos_ft=jnp.stack([b["x_ft"], b["z_ft"]], -1),
        body_theta_rad=b["theta_rad"],
        body_vel_fps=jnp.stack([b["vx_fps"], b["vz_fps"]], -1),
        body_q_rps=b["q_rps"],
        node_pos_ft=y6.node_pos_ft[:, [0, 2]],
        node_vel_fps=y6.node_vel_fps[:, [0, 2]],
        theta_ac_rad=y6.theta_ac_rad,
    )
    residue = {k: b[k] for k in ("y_ft", "vy_fps", "p_rps", "r_rps", "roll_rad", "yaw_rad")}
    residue["phi_ac_rad"] = y6.phi_ac_rad
    residue["psi_ac_rad"] = y6.psi_ac_rad
    residue["node_y_ft"] = y6.node_pos_ft[:, 1]
    residue["node_vy_fps"] = y6.node_vel_fps[:, 1]
    return planar, residue


def evaluate6(
    spec: PhaseSpec,
    t,
    y: State6,
    params: Params,
    cond: Conditions,
    system: System,
    system6: System6,
    ctx: Context,
):
    """Time derivative of ``y`` (a :class:`State6`) and auxiliary outputs.

    Arguments:
        spec: the phase (kind, line network, number of bodies), as the planar model's.
        t: time, s (flight t-RC axis).
        y: the 3-D state.
        params, cond, system, ctx: as :func:`cpasjax.model.dynamics.evaluate`.
        system6: the 3-D additions (:class:`System6`).

    Returns:
        (dy, aux): the derivative as a :class:`State6`; aux with ``tension_lbf`` (S,),
        ``cds_ft2``, ``qd``, ``alpha_total_deg`` and ``alpha_deg`` (pitch-plane, atan2(w, u))
        (nb,), ``v_air_body_fps`` (nb, 3), ``force_earth_lbf`` (nb, 3) and
        ``moment_body_lbf_ft`` (nb, 3) on the bodies (gravity excluded).
    """
    net = spec.network
    g = gravity_fps2(cond, system.g_fps2)  # (3,), the rolled carried frame
    R_roll = roll_dcm(cond)
    mass, iyy, _ = body_props(spec, system, cond)
    nb = spec.n_bodies
    cg = body_cgs6(nb, system, cond)
    R = r6.dcm(y.body_quat)  # (nb, 3, 3)
    omega_e = jnp.einsum("bij,bj->bi", R, y.body_omega_rps)
    R_deck, w_deck, edge, v_edge, ac_rates = aircraft6(
        t, y, cond, system, rate_on=spec.kind != "locked"
    )

    def body_point(body, point_body_ft):
        rel = jnp.einsum("...ij,...j->...i", R[body], point_body_ft - cg[body])
        v = y.body_vel_fps[body] + jnp.cross(omega_e[body], rel)
        return y.body_pos_ft[body] + rel, v, rel

    # --- lines (Eqs. 15, 21): the planar network, node dimension 3 ------------------------
    ab = jnp.asarray(net.attach_body)
    r_att, v_att, rel_att = body_point(ab, attach_points6(net, cond))
    tension, f_nodes, f_att = line_forces(net, y.node_pos_ft, y.node_vel_fps, r_att, v_att)

    # --- chute drag (Eqs. 27-31): air-relative velocity v + V0 e_x - W(t) ------------------------
    k = net.drag_node
    zero = 0.0 * cond.velocity_fps
    v_wind = jnp.stack([cond.velocity_fps, zero, zero]) - R_roll.T @ cond.wind_at(t)
    v_c = y.node_vel_fps[k] + v_wind
    rho_c = cond.density(-(level_z_ft(cond, y.node_pos_ft[k]) + ctx.ac_z_ft))
    drag, cds, _ = chute_drag_lbf(t, v_c, rho_c, params, cond, system)
    f_nodes = f_nodes + drag * (jnp.arange(net.n_nodes) == k)[:, None]
    a_nodes = f_nodes / jnp.asarray(net.node_mass_slug)[:, None] + g

    # --- bodies ----------------------------------------------------------------------------------
    sel = (ab[None, :] == jnp.arange(nb)[:, None]).astype(float)
    f_body = sel @ f_att
    m_body_e = sel @ jnp.cross(rel_att, f_att)
    aux = {"tension_lbf": tension, "cds_ft2": cds, "qd": jnp.zeros(()), "alpha_total_deg": None}

    if spec.kind == "deck":
        fc, mc = ramp_contacts6(
            system6.contact,
            y.body_pos_ft[0],
            R[0],
            y.body_vel_fps[0],
            omega_e[0],
            cg[0],
            edge,
            v_edge,
            R_deck,
            w_deck,
        )
        f_body = f_body.at[0].add(fc)
        m_body_e = m_body_e.at[0].add(mc)
    alphas = jnp.zeros(nb)
    alpha_pp = jnp.zeros(nb)
    v_air_b = jnp.zeros((nb, 3))
    if spec.kind in ("free_mated", "separated"):
        if nb == 1:
            mrc = _xz(system.mated_mrc_ft)[None]
            tables = (system.mated_aero,)
            yaw_tables = (system.mated_yaw_aero,)
            cm_scale = (1.0,)
        else:
            mrc = cg
            tables = (system.ptv_aero, system.cpss_aero)
            yaw_tables = (system.ptv_yaw_aero, system.cpss_yaw_aero)
            cm_scale = (params.kcm_ptv, 1.0)
        r_mrc, v_mrc, rel_mrc = body_point(jnp.arange(nb), mrc)
        out = []
        for i in range(nb):
            v_body = R[i].T @ (v_mrc[i] + v_wind)
            rho = cond.density(-(level_z_ft(cond, r_mrc[i]) + ctx.ac_z_ft))
            if nb == 1:
                qd = wake_blend(edge[0] - r_mrc[i, 0], params.wake_distance_in / IN_PER_FT)
                cmq = effective_cmq(qd, params.cmq_wake, params.cmq)  # Eq. 8 blended (MODEL 5)
                aux["qd"] = qd
            else:
                cmq = 0.0
            f_b, m_b, alpha_t, _ = body_aero6(
                tables[i],
                v_body,
                rho,
                system.sref_ft2,
                system.lref_ft,
                y.body_omega_rps[i],
                cmq,
                cm_scale[i],
                yaw_table=yaw_tables[i],
            )
            f_e = R[i] @ f_b
            f_body = f_body.at[i].add(f_e)
            m_body_e = m_body_e.at[i].add(R[i] @ m_b + jnp.cross(rel_mrc[i], f_e))
            out.append((alpha_t, v_body))
        alphas = jnp.stack([a for a, _ in out])
        v_air_b = jnp.stack([v for _, v in out])
        alpha_pp = jnp.degrees(jnp.arctan2(v_air_b[:, 2], v_air_b[:, 0]))
    aux["alpha_total_deg"] = alphas
    aux["alpha_deg"] = alpha_pp  # the pitch-plane angle of attack atan2(w, u), as the planar
    aux["v_air_body_fps"] = v_air_b
    m_body_b = jnp.einsum("bji,bj->bi", R, m_body_e)  # R^T M: body axes
    aux["force_earth_lbf"] = f_body
    aux["moment_body_lbf_ft"] = m_body_b

    if spec.kind == "locked":
        d_pos = y.body_vel_fps
        d_vel = jnp.zeros((nb, 3))
        d_quat = jnp.zeros((nb, 4))
        d_omega = jnp.zeros((nb, 3))
    else:
        ratios = jnp.array([system6.ixx_over_iyy, 1.0, system6.izz_over_iyy])
        parts = []
        for i in range(nb):
            body = r6.RigidBody6(mass[i], jnp.diag(iyy[i] * ratios))
            parts.append(
                r6.rigid_body_rhs(
                    r6.Body6(
                        y.body_pos_ft[i], y.body_vel_fps[i], y.body_quat[i], y.body_omega_rps[i]
                    ),
                    body,
                    f_body[i],
                    m_body_b[i],
                    g,
                )
            )  # Eqs. 4-7 in 3-D
        d_pos = jnp.stack([p.pos_ft for p in parts])
        d_vel = jnp.stack([p.vel_fps for p in parts])
        d_quat = jnp.stack([p.quat for p in parts])
        d_omega = jnp.stack([p.omega_rps for p in parts])
    dy = State6(
        body_pos_ft=d_pos,
        body_quat=d_quat,
        body_vel_fps=d_vel,
        body_omega_rps=d_omega,
        node_pos_ft=y.node_vel_fps,
        node_vel_fps=a_nodes,
        theta_ac_rad=ac_rates[1],
        phi_ac_rad=ac_rates[0],
        psi_ac_rad=ac_rates[2],
    )
    return dy, aux
