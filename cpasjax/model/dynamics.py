"""State equations of every phase (MODEL.md Secs. 3-8), pure ``f(t, y, args)``.

Earth frame x forward (flight direction), z down, ft. The state is carried in the inertial frame
that translates with the aircraft CG (constant velocity V0 along x, origin at the aircraft CG): this
keeps positions and velocities small, so relative tolerances mean the same everywhere (in earth
coordinates x reaches thousands of ft and the altitude 35,000 ft, and rtol x |x| would exceed the
contact penetration). Air-relative velocity = v + (V0, 0) - (W_x, W_z) (the wind,
``Conditions.wind_at``); altitude = -(z + z_ac). Body frame as
MODEL.md Sec. 1; body-to-earth rotation R(theta) = [[cos, sin], [-sin, cos]]. Planar moment of F
at r (relative to the CG):
M = r_z F_x - r_x F_z (nose-up positive).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..config import Conditions, Params, System, mass_split
from ..physics.aero import body_aero, effective_cmq, wake_blend
from ..physics.inflation import drag_area_ft2
from ..physics.lines import segment_tension_lbf, smooth_relu
from .effects import Effects
from .network import Network

PHASE_KINDS = ("locked", "deck", "free_mated", "separated")


class State(eqx.Module):
    """Bodies (leading axis = body), line nodes, aircraft pitch."""

    body_pos_ft: Any  # (nb, 2) CG position, aircraft-carried inertial frame
    body_theta_rad: Any  # (nb,)
    body_vel_fps: Any  # (nb, 2)
    body_q_rps: Any  # (nb,)
    node_pos_ft: Any  # (nn, 2), aircraft-carried frame
    node_vel_fps: Any  # (nn, 2), relative to the aircraft-carried frame
    theta_ac_rad: Any  # ()


class Context(eqx.Module):
    """Times and aircraft placement fixed at the start of the run (traced values)."""

    t_start_s: Any  # simulation start = inflation start, flight t-RC axis
    t_rc_s: Any  # simulated ramp clear (nan before it is known)
    ac_x0_ft: Any  # earth x of the aircraft CG (= carried-frame origin) at t_start
    ac_z_ft: Any  # earth z of the aircraft CG (constant): altitude = -(z + ac_z_ft)


#: The phase kinds of the sequence (MODEL.md Sec. 4), in order: locked on the ramp, deck roll and
#: tip-off, free mated flight (under the extraction chute, through the logic window), PTV and CPSS
#: separated. Forces, contacts and effect hooks switch on these names.
PHASE_KINDS = ("locked", "deck", "free_mated", "separated")


@dataclass(frozen=True)
class PhaseSpec:
    """One phase of the sequence: its kind (:data:`PHASE_KINDS`), line network and number of
    bodies (1 mated, 2 after separation)."""

    kind: str
    network: Network
    n_bodies: int

    def __post_init__(self):
        if self.kind not in PHASE_KINDS:
            raise ValueError(f"phase kind {self.kind!r} is not one of {PHASE_KINDS}")

    def __hash__(self):
        return hash((self.kind, id(self.network), self.n_bodies))


def rot(theta):
    """Body-to-earth rotation matrix R(theta) = [[cos, sin], [-sin, cos]] (module doc).

    Arguments:
        theta: pitch angle(s), rad, shape (...).

    Returns:
        R, shape (..., 2, 2): ``R @ v`` is the earth-frame [x, z] (x forward, z down) of the
        body-frame vector ``v``.
    """
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([jnp.stack([c, s], -1), jnp.stack([-s, c], -1)], -2)


def cross_q(q, r):
    """Velocity of offset r (earth) on a body pitching at q: q x r = q (r_z, -r_x).

    Arguments:
        q: pitch rate(s), rad/s, shape (...).
        r: offset(s) from the rotation centre, ft, earth frame [x, z] (x forward, z down),
            shape (..., 2).

    Returns:
        The velocity q x r, ft/s, same frame, shape (..., 2).
    """
    return q[..., None] * jnp.stack([r[..., 1], -r[..., 0]], -1)


def moment(r, f):
    """Planar moment M = r_z F_x - r_x F_z of the force F applied at offset r (nose-up positive).

    Arguments:
        r: offset(s) of the point of application from the moment centre, ft, earth frame [x, z]
            (x forward, z down), shape (..., 2).
        f: force(s), lbf, same frame, shape (..., 2).

    Returns:
        M, lbf ft, shape (...).
    """
    return r[..., 1] * f[..., 0] - r[..., 0] * f[..., 1]


def body_axes(theta):
    """Earth-frame unit vectors of the body x and z axes at pitch ``theta`` (columns of ``rot``).

    Arguments:
        theta: body pitch angle(s), rad, shape (...).

    Returns:
        (ex, ez), each shape (..., 2), earth frame [x, z] (x forward, z down).
    """
    c, s = jnp.cos(theta), jnp.sin(theta)
    ex = jnp.stack([c, -s], -1)
    ez = jnp.stack([s, c], -1)
    return ex, ez


def _gate(x, width):
    return 0.5 * (1.0 + jnp.tanh(x / width))


def aircraft(t, y: State, cond: Conditions, system: System, ctx: Context, rate_on: bool):
    """Aircraft pitch rate, ramp edge position/velocity (carried frame) and deck directions.

    Arguments:
        t: time, s (flight t-RC axis).
        y: the :class:`State` (its aircraft pitch ``theta_ac_rad``).
        cond: the flight's conditions (the aircraft pitch-rate table).
        system: the reference-file constants (the ramp edge offset from the aircraft CG,
            aircraft body frame [x, z] ft).
        ctx: the run's :class:`Context` (not used here).
        rate_on: False: the aircraft pitch rate is taken as zero (the locked phase).

    Returns:
        (q_ac_rps, edge_ft, v_edge_fps, e_deck, n_deck): the aircraft pitch rate, rad/s; the
        ramp edge's (2,) position, ft, and velocity, ft/s, in the carried frame [x, z] (origin
        the aircraft CG); the (2,) unit vectors along the deck (the aircraft x axis, forward)
        and normal to it (the aircraft z axis, down: into the deck), earth axes [x, z].
    """
    q_ac = cond.aircraft_rate_rps(t) if rate_on else jnp.zeros_like(t)
    off = rot(y.theta_ac_rad) @ system.ramp_edge_from_ac_cg_ft
    edge = off
    v_edge = cross_q(q_ac, off)
    e_deck = jnp.stack([jnp.cos(y.theta_ac_rad), -jnp.sin(y.theta_ac_rad)])
    n_deck = jnp.stack([jnp.sin(y.theta_ac_rad), jnp.cos(y.theta_ac_rad)])
    return q_ac, edge, v_edge, e_deck, n_deck


def attach_points(net: Network, effects: Effects | None):
    """Body-frame attach points (ft); the line-of-action effect moves the extraction attach.

    Arguments:
        net: the line network (its attach points and their names).
        effects: None (the declared model) or the :class:`~cpasjax.model.effects.Effects`
            whose ``line_offset_in`` moves the "eftc" and "backstop" attach points.

    Returns:
        (nA, 2) attach points, body-frame [x, z] ft from the CPSS origin.
    """
    pts = jnp.asarray(net.attach_point_ft)
    if effects is None:
        return pts
    movable = np.array([n in ("eftc", "backstop") for n in net.attach_names], dtype=float)
    return pts + movable[:, None] * effects.attach_offset_ft()[None, :]


def effective_conditions(cond: Conditions, effects: Effects | None, system: System) -> Conditions:
    """Conditions with the cg_offset effect applied (as the CPSS CG shift that moves the mated CG
    by the offset; the PTV is fixed).

    Arguments:
        cond: the flight's conditions.
        effects: None (``cond`` is returned as it is) or the
            :class:`~cpasjax.model.effects.Effects` whose ``cg_offset_in`` shifts the mated CG.
        system: the reference-file constants (the PTV mass).

    Returns:
        The :class:`~cpasjax.config.Conditions` with ``cpss_cg_offset_ft`` increased by
        offset x mated mass / CPSS mass (body frame [x, z] ft).
    """
    if effects is None:
        return cond
    m = cond.mated_mass_slug()
    shift = effects.cg_offset_ft() * m / (m - system.ptv_mass_slug)
    return eqx.tree_at(lambda c: c.cpss_cg_offset_ft, cond, cond.cpss_cg_offset_ft + shift)


def body_props(spec: PhaseSpec, system: System, cond: Conditions):
    """Mass, pitch inertia and CG of the bodies of a phase (:func:`cpasjax.config.mass_split`).

    Arguments:
        spec: the phase (its ``n_bodies``: 1 mated, 2 after separation).
        system: the reference-file constants.
        cond: the flight's conditions (mated mass and Iyy, CPSS CG offset).

    Returns:
        (mass, iyy, cg): mass (nb,) slug, Iyy (nb,) slug ft^2, CG (nb, 2) body-frame [x, z] ft
        from the CPSS origin; the mated body alone, or the PTV (index 0) and the CPSS (index 1).
    """
    ms = mass_split(system, cond)
    if spec.n_bodies == 1:
        mass = jnp.stack([ms.mated_mass_slug])
        iyy = jnp.stack([ms.mated_iyy_slug_ft2])
        cg = ms.mated_cg_ft[None]
    else:
        mass = jnp.stack([ms.ptv_mass_slug, ms.cpss_mass_slug])
        iyy = jnp.stack([ms.ptv_iyy_slug_ft2, ms.cpss_iyy_slug_ft2])
        cg = jnp.stack([ms.ptv_cg_ft, ms.cpss_cg_ft])
    return mass, iyy, cg


def body_point(y: State, cg_ft, body, point_ft):
    """Earth position and velocity of body-frame point(s) ``point_ft`` on body index ``body``.

    Arguments:
        y: the :class:`State`.
        cg_ft: (nb, 2) body CGs, body-frame [x, z] ft from the CPSS origin (:func:`body_props`).
        body: body index, an int or an int array of shape (...).
        point_ft: the point(s), body-frame [x, z] ft from the CPSS origin, shape (..., 2).

    Returns:
        (r_ft, v_fps, rel_ft), each shape (..., 2), earth axes [x, z]: the position in the
        carried frame, ft; the velocity relative to the carried frame, ft/s; the offset from the
        body's CG, ft.
    """
    R = rot(y.body_theta_rad[body])
    rel = jnp.einsum("...ij,...j->...i", R, point_ft - cg_ft[body])
    r = y.body_pos_ft[body] + rel
    v = y.body_vel_fps[body] + cross_q(y.body_q_rps[body], rel)
    return r, v, rel


def line_forces(net: Network, node_pos_ft, node_vel_fps, r_att_ft, v_att_fps):
    """Segment tensions and the forces they put on the nodes and attach points, in any
    dimension (the planar and the 6-DOF model alike).

    Arguments:
        net: the line network.
        node_pos_ft, node_vel_fps: (nn, D) node positions and velocities, carried frame.
        r_att_ft, v_att_fps: (nA, D) attach-point positions and velocities.

    Returns:
        (tension_lbf (S,), f_nodes_lbf (nn, D) with the lumped-mass damping, f_att_lbf (nA, D)).
    """
    p_aug = jnp.concatenate([node_pos_ft, r_att_ft], 0)
    v_aug = jnp.concatenate([node_vel_fps, v_att_fps], 0)
    inc = jnp.asarray(net.incidence)
    d = inc @ p_aug
    dv = inc @ v_aug
    length = jnp.sqrt(jnp.sum(d * d, -1) + 1e-12)
    u = d / length[:, None]
    delta = length - jnp.asarray(net.seg_l0_ft)
    delta_rate = jnp.sum(dv * u, -1)
    tension = segment_tension_lbf(
        delta,
        delta_rate,
        jnp.asarray(net.seg_a_lbf_per_ft2),
        jnp.asarray(net.seg_b_lbf_per_ft),
        jnp.asarray(net.seg_c_lbf_s_per_ft),
    )  # Eqs. 15, 21
    f_aug = -(inc.T @ (tension[:, None] * u))
    f_nodes = f_aug[: net.n_nodes] - jnp.asarray(net.damping) @ v_aug
    return tension, f_nodes, f_aug[net.n_nodes :]


def chute_drag_lbf(t, v_air_fps, rho_slug_per_ft3, params: Params, cond: Conditions, system):
    """Drag of the extraction parachute at its node (Eqs. 27-31), any dimension.

    Arguments:
        t: time, s (flight t-RC axis).
        v_air_fps: (D,) air-relative velocity of the chute node, ft/s.
        rho_slug_per_ft3: air density at the node.
        params, cond, system: the inflation parameters, the flight's V0, the chute constants.

    Returns:
        (drag_lbf (D,), CdS_ft2, speed_fps).
    """
    speed = jnp.sqrt(jnp.sum(v_air_fps * v_air_fps) + 1e-12)
    cds = drag_area_ft2(
        t - params.t_inflation_s,
        params.cds_ft2,
        params.n_fill,
        params.expopen,
        params.ck,
        system.chute_d0_ft,
        cond.velocity_fps,
        system.t_k_s,
    )
    return -0.5 * rho_slug_per_ft3 * speed * cds * v_air_fps, cds, speed


def evaluate(
    spec: PhaseSpec,
    t,
    y: State,
    params: Params,
    cond: Conditions,
    system: System,
    ctx: Context,
    effects: Effects | None = None,
):
    """Time derivative of ``y`` and auxiliary outputs (forces, tensions, signals).

    Arguments:
        spec: the phase (kind, line network, number of bodies nb).
        t: time, s (flight t-RC axis).
        y: the :class:`State` (carried frame).
        params: the reconstruction parameters (:class:`~cpasjax.config.Params`: inflation,
            pitch damping, wake distance, KCm_ptv).
        cond: the flight's conditions (:class:`~cpasjax.config.Conditions`: V0, mass
            properties, density and wind tables, aircraft pitch rate).
        system: the reference-file constants (:class:`~cpasjax.config.System`).
        ctx: the run's :class:`Context` (the aircraft CG's earth z for the altitude).
        effects: None (the declared model) or the candidate
            :class:`~cpasjax.model.effects.Effects` (its cg_offset is not applied here: pass
            ``cond`` through :func:`effective_conditions`).

    Returns:
        (dy, aux): ``dy`` the derivative as a :class:`State`; ``aux`` a dict of
        ``tension_lbf`` (S,), ``cds_ft2``, ``edge_ft`` (2,), ``v_edge_fps`` (2,), ``e_deck``
        (2,) and ``q_ac_rps`` (:func:`aircraft`), ``qd`` (the wake blend of the mated body in
        free flight, else 0), ``alpha_deg`` (nb,) (0 before free flight), ``a_body_fps2``
        (nb, 2) and ``dq_rps2`` (nb,).
    """
    net = spec.network
    g = system.g_fps2
    mass, iyy, cg = body_props(spec, system, cond)
    q_ac, edge, v_edge, e_deck, n_deck = aircraft(
        t, y, cond, system, ctx, rate_on=spec.kind != "locked"
    )

    # --- lines --------------------------------------------------------------------------------
    ab = jnp.asarray(net.attach_body)
    r_att, v_att, rel_att = body_point(y, cg, ab, attach_points(net, effects))
    tension, f_nodes, f_att = line_forces(net, y.node_pos_ft, y.node_vel_fps, r_att, v_att)

    # --- chute drag (Eqs. 27-31) ---------------------------------------------------------------
    k = net.drag_node
    # air-relative velocity = v + V0 e_x - W(t); the planar model takes W's x and z components
    # (zero wind changes no float: V0 - 0 and 0 - 0 are exact)
    w = cond.wind_at(t)
    v_wind = jnp.stack([cond.velocity_fps - w[0], 0.0 - w[2]])
    if effects is not None:
        v_wind = v_wind - effects.wind_fps(t)  # air moving with the gust
    v_c = y.node_vel_fps[k] + v_wind
    rho_c = cond.density(-(y.node_pos_ft[k, 1] + ctx.ac_z_ft))
    drag, cds, speed_c = chute_drag_lbf(t, v_c, rho_c, params, cond, system)
    if effects is not None:
        drag = drag + effects.chute_force(t, spec.kind, -v_c / speed_c)
    f_nodes = f_nodes + drag * (jnp.arange(net.n_nodes) == k)[:, None]
    node_mass = jnp.asarray(net.node_mass_slug)
    a_nodes = f_nodes / node_mass[:, None] + jnp.array([0.0, g])

    # --- bodies ---------------------------------------------------------------------------------
    nb = spec.n_bodies
    sel = (jnp.asarray(net.attach_body)[None, :] == jnp.arange(nb)[:, None]).astype(float)
    f_body = sel @ f_att
    m_body = sel @ moment(rel_att, f_att)
    aux = {
        "tension_lbf": tension,
        "cds_ft2": cds,
        "edge_ft": edge,
        "v_edge_fps": v_edge,
        "e_deck": e_deck,
        "q_ac_rps": q_ac,
        "qd": jnp.zeros(()),
        "alpha_deg": jnp.zeros(nb),
    }
    ex, ez = body_axes(y.body_theta_rad)

    if spec.kind == "deck":
        fc, mc = _ramp_contacts(y, system, cg, edge, v_edge, e_deck, n_deck, q_ac)
        f_body = f_body + fc
        m_body = m_body + mc
    if spec.kind in ("free_mated", "separated"):
        if nb == 1:
            mrc = system.mated_mrc_ft[None]
            tables = (system.mated_aero,)
            cm_scale = (1.0,)
        else:
            mrc = cg  # PTV and CPSS aero about their own CGs
            tables = (system.ptv_aero, system.cpss_aero)
            cm_scale = (params.kcm_ptv, 1.0)
        r_mrc, v_mrc, rel_mrc = body_point(y, cg, jnp.arange(nb), mrc)
        alphas = []
        for i in range(nb):
            v_air = v_mrc[i] + v_wind
            v_b = jnp.stack([jnp.dot(v_air, ex[i]), jnp.dot(v_air, ez[i])])
            rho = cond.density(-(r_mrc[i, 1] + ctx.ac_z_ft))
            if nb == 1:
                d_wake = edge[0] - r_mrc[i, 0]
                qd = wake_blend(d_wake, params.wake_distance_in / 12.0)
                cmq = effective_cmq(qd, params.cmq_wake, params.cmq)  # Eq. 8 blended (MODEL 5)
                aux["qd"] = qd
            else:
                cmq = 0.0
            f_b, m_mrc, alpha, _ = body_aero(
                tables[i],
                v_b,
                rho,
                system.sref_ft2,
                system.lref_ft,
                y.body_q_rps[i],
                cmq,
                cm_scale[i],
            )
            f_e = f_b[0] * ex[i] + f_b[1] * ez[i]
            f_body = f_body.at[i].add(f_e)
            m_body = m_body.at[i].add(m_mrc + moment(rel_mrc[i], f_e))
            alphas.append(alpha)
        aux["alpha_deg"] = jnp.stack(alphas)
    if effects is not None:
        m_body = m_body.at[0].add(effects.body_moment(t, spec.kind))
        f_body = f_body.at[0].add(effects.body_normal_force(t, spec.kind) * ez[0])

    if spec.kind == "locked":
        a_body = jnp.zeros((nb, 2))
        dq = jnp.zeros(nb)
        dtheta = jnp.zeros(nb)
    else:
        a_body = f_body / mass[:, None] + jnp.array([0.0, g])  # Eqs. 4-6
        dq = m_body / iyy  # Eq. 7
        dtheta = y.body_q_rps
    dy = State(
        body_pos_ft=y.body_vel_fps,
        body_theta_rad=dtheta,
        body_vel_fps=a_body,
        body_q_rps=dq,
        node_pos_ft=y.node_vel_fps,
        node_vel_fps=a_nodes,
        theta_ac_rad=q_ac,
    )
    aux["a_body_fps2"] = a_body
    aux["dq_rps2"] = dq
    return dy, aux


def _ramp_contacts(y, system, cg, edge, v_edge, e_deck, n_deck, q_ac):
    """Penalty contacts and roller friction on the mated body (MODEL.md Sec. 7)."""
    k, c, mu = system.contact_k_lbf_per_ft, system.contact_c_lbf_s_per_ft, system.friction_mu
    vref = system.friction_v_ref_fps
    w_p = 1e-5  # ft, smoothing of the penetration switch (static penetration ~1e-3 ft)
    w_s = 1e-3  # ft, smoothing of the "forward of the edge / between the corners" switches
    w_n = 1.0  # lbf, smoothing of N >= 0
    f_tot = jnp.zeros((1, 2))
    m_tot = jnp.zeros(1)
    ex, ez = body_axes(y.body_theta_rad[0])
    # (a) platform bottom corners against the deck, while forward of the ramp edge
    corners = jnp.stack([system.aft_corner_ft, system.fwd_corner_ft])
    r_c, v_c, rel_c = body_point(y, cg, jnp.array([0, 0]), corners)
    rel_e = r_c - edge
    along = rel_e @ e_deck
    p = rel_e @ n_deck
    v_deck = v_edge + cross_q(q_ac, rel_e)
    v_rel = v_c - v_deck
    p_dot = v_rel @ n_deck  # d p / dt: the corner's velocity relative to the deck point under it
    n_raw = k * smooth_relu(p, w_p) + c * p_dot * _gate(p, w_p)
    n_force = smooth_relu(n_raw, w_n) * _gate(along, w_s)
    slide = v_rel @ e_deck
    f_c = -n_force[:, None] * n_deck - (mu * n_force * jnp.tanh(slide / vref))[:, None] * e_deck
    f_tot = f_tot + jnp.sum(f_c, 0)[None]
    m_tot = m_tot + jnp.sum(moment(rel_c, f_c))
    # (b) ramp edge against the platform bottom, while between the corners (tip-off pivot)
    r_o, _, _ = body_point(y, cg, 0, system.aft_corner_ft)
    rel_o = edge - r_o
    s_b = rel_o @ ex
    p_b = -(rel_o @ ez)
    rel_cg = edge - y.body_pos_ft[0]
    v_bp = y.body_vel_fps[0] + cross_q(y.body_q_rps[0], rel_cg)
    p_b_dot = -((v_edge - v_bp) @ ez)
    n_raw_b = k * smooth_relu(p_b, w_p) + c * p_b_dot * _gate(p_b, w_p)
    inside = _gate(s_b, w_s) * _gate(system.platform_length_ft - s_b, w_s)
    n_b = smooth_relu(n_raw_b, w_n) * inside
    slide_b = (v_bp - v_edge) @ ex
    f_b = -n_b * ez - mu * n_b * jnp.tanh(slide_b / vref) * ex
    f_tot = f_tot + f_b[None]
    m_tot = m_tot + moment(rel_cg, f_b)
    return f_tot, m_tot
