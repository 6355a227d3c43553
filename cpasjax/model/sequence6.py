"""The phase sequence in 3-D (issue 16, step 5): what the simulator's phase runner needs of a body
model, for the 6-DOF state (:mod:`cpasjax.model.dynamics6`).

The planar model's counterparts live in :mod:`cpasjax.model.simulate` (``PLANAR``); the runner
(``simulate._PhaseRunner``) calls only these: the initial state, the right-hand side, the event
conditions (lock release, ramp clear, confluence release, logic window), the layouts at the
network changes (backstop hardware at ramp clear, confluence release, PTV/CPSS separation), the
per-frame outputs and the pitch and pitch rate of the lead body. In 3-D the events are defined as in
the plane, on the 3-D state: ramp clear when the forward bottom corner on the centreline passes the
ramp edge along the deck; the window on the pitch (below) and the body pitch rate q. The outputs are
the planar channels (pitch = the pitch angle of the body x axis in the vertical x-z plane,
atan2(-R_zx, R_xx): the 3-2-1 Euler pitch at zero yaw, and like the planar angle continuous through
+-90 deg; ax / az the specific force along body x / z, alpha the pitch-plane angle of attack
atan2(w, u)) and the lateral ones (roll_deg, yaw_deg, p_dps, r_dps, ay_g, vy_fps, y_ft, beta_deg,
alpha_total_deg), attitudes, positions and velocities in the level carried frame when the aircraft
is rolled at release (``Conditions.aircraft_roll_deg``; the state lives in the rolled frame,
:mod:`dynamics6`). Effects (planar) are not taken in 3-D.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from . import rigid6 as r6
from .dynamics6 import (
    State6,
    System6,
    _xz,
    aircraft6,
    attach_points6,
    body_cgs6,
    evaluate6,
    gravity_fps2,
    level_z_ft,
    lift,
    to_level,
)
from .simulate import (
    _loads_fn,
    _lock_cond,
    _release_cond,
    _remap_nodes,
    backstop_nodes,
    frame_common,
    line_loads,
    segment_loads,
    segment_stretch,
    window_margin,
)

__all__ = ["MODEL6", "Model6"]


def _no_effects(effects):
    if effects is not None:
        raise ValueError("effects are planar: the 6-DOF model (dof=6) takes none yet")


def _cgs(system, cond, n_bodies):
    return body_cgs6(n_bodies, system, cond)


def _point(y: State6, cg, body, point_body_ft):
    """Earth position, velocity and offset from the CG of body-frame point(s) on ``body``."""
    R = r6.dcm(y.body_quat[body])
    rel = jnp.einsum("...ij,...j->...i", R, point_body_ft - cg[body])
    w_e = jnp.einsum("...ij,...j->...i", R, y.body_omega_rps[body])
    return y.body_pos_ft[body] + rel, y.body_vel_fps[body] + jnp.cross(w_e, rel), rel


def _edge(t, y, cond, system, ctx):
    """Ramp edge (3,) and deck direction e_deck (3,), carried frame (:func:`aircraft6`)."""
    R_deck, _, edge, _, _ = aircraft6(t, y, cond, system, True)
    return edge, R_deck[:, 0]


def _segment_delta(net, seg, y, system, cond, n_bodies):
    cg = _cgs(system, cond, n_bodies)
    r_att, v_att, _ = _point(y, cg, jnp.asarray(net.attach_body), attach_points6(net, cond))
    return segment_stretch(net, seg, y.node_pos_ft, y.node_vel_fps, r_att, v_att)


def _pitch_rad(quat):
    R = r6.dcm(quat)
    return jnp.arctan2(-R[..., 2, 0], R[..., 0, 0])


class Model6:
    """The 6-DOF body model of the phase runner (the interface of ``simulate.PLANAR``)."""

    dof = 6

    @staticmethod
    def system6(system) -> System6:
        """The 3-D additions to ``system`` at their defaults (:meth:`System6.from_system`).

        Arguments:
            system: the reference-file constants.

        Returns:
            The :class:`System6`.
        """
        return System6.from_system(system)

    @staticmethod
    def evaluate(spec, t, y, params, cond, system, ctx, effects):
        """Time derivative of the 3-D state and auxiliary outputs (:func:`evaluate6`, with the
        default :meth:`system6`).

        Arguments:
            spec: the phase (kind, line network, number of bodies).
            t: time, s (flight t-RC axis).
            y: the :class:`State6` (rolled carried frame).
            params, cond, system, ctx: as :func:`cpasjax.model.dynamics.evaluate`.
            effects: must be None (effects are planar).

        Returns:
            (dy, aux) as :func:`evaluate6`.

        Raises:
            ValueError: ``effects`` is not None.
        """
        _no_effects(effects)
        return evaluate6(spec, t, y, params, cond, system, Model6.system6(system), ctx)

    @staticmethod
    def initial_state(net, system, cond, t0):
        """The planar initial layout (locked on the deck, extraction line straight aft along it)
        lifted to 3-D, the platform centred on the rails (the CG at its lateral body offset).

        Arguments:
            net: the locked phase's line network.
            system: the reference-file constants.
            cond: the flight's conditions.
            t0: simulation start (inflation start), s t-RC.

        Returns:
            (y, ctx): the :class:`State6` and the run's :class:`Context`.
        """
        from .simulate import _initial_state

        y, ctx = _initial_state(net, system, cond, t0)
        y6 = lift(y)
        # the platform centred on the rails: the CG sits at its lateral body offset
        y_cg = _cgs(system, cond, 1)[:, 1]
        return eqx.tree_at(lambda s: s.body_pos_ft, y6, y6.body_pos_ft.at[:, 1].set(y_cg)), ctx

    @staticmethod
    def pitch_rad(y: State6, cond):
        """Lead body's pitch relative to the level frame, rad (the aircraft roll undone): the
        angle of its x axis in the vertical x-z plane (the 3-2-1 pitch at zero yaw).

        Arguments:
            y: the 3-D state (rolled carried frame).
            cond: the flight's conditions (``aircraft_roll_deg``).

        Returns:
            () pitch, rad, atan2(-R_zx, R_xx) of the level-frame attitude (continuous through
            +-90 deg).
        """
        return _pitch_rad(to_level(y, cond).body_quat[0])

    @staticmethod
    def handover_outputs(y_end: State6, aux_end, cond):
        """The PTV at hand-over out of the plane: 3-2-1 roll and yaw (deg, level frame), total
        angle of attack (deg, 0..180), lateral position y (ft, level carried frame, + right:
        the lateral miss), the body x axis' angle out of the vertical pitch plane and the body y
        axis' angle from the horizontal (deg; asin of the level components, defined at every
        attitude).

        Arguments:
            y_end: the 3-D state at hand-over (PTV = body 0).
            aux_end: the aux dict of :func:`evaluate6` at that state (its ``alpha_total_deg``).
            cond: the flight's conditions (``aircraft_roll_deg``).

        Returns:
            dict of () values: handover_roll_deg, handover_yaw_deg, handover_alpha_total_deg,
            handover_y_ft, handover_x_axis_out_of_plane_deg, handover_y_axis_bank_deg.
        """
        lv = to_level(y_end, cond)
        euler = r6.euler_deg(lv.body_quat[0])
        R = r6.dcm(lv.body_quat[0])  # body -> level: column 0 the body x axis, 1 the y axis

        def asin_deg(x):
            return jnp.degrees(jnp.arcsin(jnp.clip(x, -1.0, 1.0)))

        return {  # the names of cpasjax.io.outputs.HANDOVER_LATERAL
            "handover_roll_deg": euler[0],
            "handover_yaw_deg": euler[2],
            "handover_alpha_total_deg": aux_end["alpha_total_deg"][0],
            "handover_y_ft": lv.body_pos_ft[0, 1],
            # defined at every attitude (the Euler roll and yaw are not near 90 deg pitch)
            "handover_x_axis_out_of_plane_deg": asin_deg(R[1, 0]),
            "handover_y_axis_bank_deg": asin_deg(R[2, 1]),
        }

    @staticmethod
    def q_rps(y: State6):
        """Lead body's pitch rate q (body y axis), rad/s.

        Arguments:
            y: the 3-D state.

        Returns:
            () q, rad/s.
        """
        return y.body_omega_rps[0, 1]

    @staticmethod
    def edge(t, y, cond, system, ctx):
        """Ramp edge position (3,), ft, in the rolled carried frame of the state ([x, 0, z] unless
        the aircraft rolls or yaws).

        Arguments:
            t: time, s t-RC.
            y: the 3-D state (only its aircraft attitude is read).
            cond, system, ctx: the flight's conditions, the constants and the run's context.

        Returns:
            (3,) edge position, ft.
        """
        return _edge(t, y, cond, system, ctx)[0]

    # --- events (rising through zero) ---------------------------------------------------------
    @staticmethod
    def lock_cond(spec):
        """The lock-release event function: rises through zero when the EFTC segment tension
        reaches the release fraction of the weight.

        Arguments:
            spec: the locked phase.

        Returns:
            ``cond_fn(t, y, args, **kw)`` on the 3-D state.
        """
        return _lock_cond(spec, _segment_delta)

    @staticmethod
    def ramp_clear_cond(t, y, args, **kw):
        """The ramp-clear event function: minus the distance (ft, along the deck) of the forward
        bottom corner on the centreline past the ramp edge; rises through zero as it passes.

        Arguments:
            t: time, s t-RC.
            y: the 3-D state.
            args: (params, cond, system, ctx, _), the solver's arguments.
            kw: ignored (diffrax's event keywords).

        Returns:
            () value, ft.
        """
        params, cond, system, ctx, _ = args
        edge, e_deck = _edge(t, y, cond, system, ctx)
        r, _, _ = _point(y, _cgs(system, cond, 1), 0, _xz(system.fwd_corner_ft))
        return -jnp.dot(r - edge, e_deck)

    @staticmethod
    def release_cond(spec):
        """The confluence-release event function: rises through zero when the last Kevlar
        segment goes taut, or at the window opening, whichever comes first.

        Arguments:
            spec: the backstop phase on the stowed network.

        Returns:
            ``cond_fn(t, y, args, **kw)`` on the 3-D state.
        """
        return _release_cond(spec, _segment_delta)

    @staticmethod
    def window_cond(t, y, args, **kw):
        """The logic-window event function (:func:`window_margin`) of the lead body's pitch
        (:meth:`pitch_rad`) and pitch rate q (:meth:`q_rps`): rises through zero on entry into
        the open pitch/rate box, or at window close.

        Arguments:
            t: time, s t-RC.
            y: the 3-D state.
            args: (params, cond, system, ctx, _), the solver's arguments.
            kw: ignored (diffrax's event keywords).

        Returns:
            () value (:func:`window_margin`).
        """
        params, cond, system, ctx, _ = args
        th = jnp.degrees(Model6.pitch_rad(y, cond))
        return window_margin(t, th, jnp.degrees(Model6.q_rps(y)), cond, ctx)

    # --- network changes ----------------------------------------------------------------------
    @staticmethod
    def backstop_layout(net_old, net_new, y, system, cond):
        """The state on the backstop network at ramp clear: the EPJD at the EFTC, the slack
        Kevlar and sling nodes on straight lines between their ends on the mated body.

        Arguments:
            net_old: the deck phase's network.
            net_new: the stowed (backstop) network.
            y: the 3-D state at ramp clear.
            system, cond: the constants and the flight's conditions.

        Returns:
            The :class:`State6` with its nodes on ``net_new`` (existing ones carried by name).
        """
        cg = _cgs(system, cond, 1)

        def pt(p):
            r, v, _ = _point(y, cg, 0, _xz(p))
            return r, v

        return _remap_nodes(net_old, y, net_new, backstop_nodes(net_new, system, pt))

    @staticmethod
    def release_confluence(net_old, net_new, y, system, cond):
        """The state on the released network at confluence release: the new confluence node at
        the mated body's stowed confluence point, with that point's velocity.

        Arguments:
            net_old: the stowed network.
            net_new: the released network.
            y: the 3-D state at confluence release.
            system, cond: the constants and the flight's conditions.

        Returns:
            The :class:`State6` with its nodes on ``net_new`` (existing ones carried by name).
        """
        r, v, _ = _point(y, _cgs(system, cond, 1), 0, _xz(system.confluence_stowed_ft))
        return _remap_nodes(net_old, y, net_new, {"confluence": (r, v)})

    @staticmethod
    def separate(y: State6, system, cond):
        """PTV and CPSS keep the mated rigid-body velocity field and attitude.

        Arguments:
            y: the 3-D state of the mated body at physical separation.
            system, cond: the constants and the flight's conditions (the body CGs,
                :func:`body_cgs6`).

        Returns:
            The :class:`State6` with two bodies, the PTV (0) and the CPSS (1): each at its CG
            with the mated body's velocity there, the mated attitude and body rates; the nodes
            unchanged.
        """
        pts = _cgs(system, cond, 2)
        r, v, _ = _point(y, _cgs(system, cond, 1), jnp.array([0, 0]), pts)
        return eqx.tree_at(
            lambda s: (s.body_pos_ft, s.body_quat, s.body_vel_fps, s.body_omega_rps),
            y,
            (
                r,
                jnp.repeat(y.body_quat, 2, axis=0),
                v,
                jnp.repeat(y.body_omega_rps, 2, axis=0),
            ),
        )

    # --- outputs ------------------------------------------------------------------------------
    @staticmethod
    def frame_fn(spec, effects, line_sizes: dict):
        """The per-frame output function of a phase: the planar channels (pitch as
        :meth:`pitch_rad`, ax / az the body-axis specific force in g) and the lateral ones;
        attitudes, positions and velocities in the level carried frame.

        Arguments:
            spec: the phase.
            effects: must be None (effects are planar; :meth:`evaluate` raises otherwise when
                the function is called).
            line_sizes: line name -> number of segments (the ``<line>_segments_lbf`` sizes).

        Returns:
            ``fn(t, y, args)`` -> dict of channel name -> value at one frame.
        """
        net = spec.network

        def fn(t, y, args):
            params, cond, system, ctx, _ = args
            dy, aux = Model6.evaluate(spec, t, y, params, cond, system, ctx, effects)
            g = system.g_fps2
            R = r6.dcm(y.body_quat[0])
            # specific force (acceleration less gravity), body axes; zero acceleration (carried
            # by the aircraft) while locked, as in the plane
            sf_b = R.T @ (dy.body_vel_fps[0] - gravity_fps2(cond, g))
            lv = to_level(y, cond)  # attitudes, positions and velocities: the level frame
            tension = aux["tension_lbf"]
            loads = line_loads(net, tension)
            segs = segment_loads(net, tension, line_sizes)
            edge, e_deck = _edge(t, y, cond, system, ctx)
            r_aft = _point(y, _cgs(system, cond, 1), 0, _xz(system.aft_corner_ft))[0]
            v_b = aux["v_air_body_fps"][0]
            euler = r6.euler_deg(lv.body_quat[0])
            common = frame_common(
                t, spec, y, aux, cond, ctx, loads, segs, edge, e_deck, r_aft, x=0, z=2
            )
            common["alt_ft"] = -(level_z_ft(cond, y.body_pos_ft[0]) + ctx.ac_z_ft)
            return {
                "pitch_deg": jnp.degrees(_pitch_rad(lv.body_quat[0])),
                "q_dps": jnp.degrees(Model6.q_rps(y)),
                "ax_g": sf_b[0] / g,
                "az_g": sf_b[2] / g,
                "vz_fps": lv.body_vel_fps[0, 2],
                **common,
                # out of the plane
                "roll_deg": euler[0],
                "yaw_deg": euler[2],
                "p_dps": jnp.degrees(y.body_omega_rps[0, 0]),
                "r_dps": jnp.degrees(y.body_omega_rps[0, 2]),
                "ay_g": sf_b[1] / g,
                "vy_fps": lv.body_vel_fps[0, 1],
                "y_ft": lv.body_pos_ft[0, 1],
                "beta_deg": jnp.degrees(jnp.arctan2(v_b[1], jnp.sqrt(v_b[0] ** 2 + v_b[2] ** 2))),
                "alpha_total_deg": aux["alpha_total_deg"][0],
            }

        return fn

    @staticmethod
    def loads_fn(spec, effects):
        """The loads-grid output function of a phase: the probed line loads, lbf.

        Arguments:
            spec: the phase.
            effects: must be None (as :meth:`evaluate`).

        Returns:
            ``fn(t, y, args)`` -> dict of load name -> value (:func:`line_loads`).
        """
        return _loads_fn(spec, effects, Model6.evaluate)


MODEL6 = Model6()
