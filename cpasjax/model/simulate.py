"""The extraction-separation sequence (MODEL.md Sec. 4) as a chain of diffrax solves.

Each phase is one ``diffeqsolve``; phase switches (lock release, ramp clear, confluence release,
window entry) are terminating ``diffrax.Event`` s with real-valued conditions root-found by Newton
on the dense output, so event times and the states after them are differentiable in every parameter.
Recorded (non-switching) events (aft edge off, CG over edge, programmer line stretch) are zero
crossings of smooth signals located by linear interpolation between 100 Hz output frames.

Time axis: the flight's t-RC axis. The simulation starts at the inflation start ``t_inflation_s``;
the simulated ramp clear is an output (``events["ramp_clear_s"]``), and window timing is relative to
it, as the avionics time it from the physical ramp clear.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..config import Conditions, Params, System, mass_split
from ..exported import cached_jit
from ..io.flight import BET_COLUMNS
from .dynamics import (
    Context,
    Effects,
    PhaseSpec,
    State,
    aircraft,
    body_axes,
    body_point,
    effective_conditions,
    evaluate,
    rot,
)
from .network import build_network
from .rosenbrock import Rodas4


class Status(enum.IntEnum):
    """``Solution.status``: 0 = ok, else why the run failed (the first failure of the run)."""

    OK = 0
    MAX_STEPS = 1
    NON_FINITE = 2
    LOCK_NOT_RELEASED = 3
    RAMP_CLEAR_NOT_REACHED = 4
    CONFLUENCE_NOT_RELEASED = 5
    SOLVER_FAILURE = 6


_STATUS_TEXT = {
    Status.OK: "ok",
    Status.MAX_STEPS: "max_steps reached",
    Status.NON_FINITE: "non-finite state (NaN/inf)",
    Status.LOCK_NOT_RELEASED: "lock release never reached (line tension below 0.5 x weight)",
    Status.RAMP_CLEAR_NOT_REACHED: "ramp clear never reached",
    Status.CONFLUENCE_NOT_RELEASED: "confluence release not reached before the window opened",
    Status.SOLVER_FAILURE: "solver failure",
}
#: status code -> text (every :class:`Status`).
STATUS = {int(k): v for k, v in _STATUS_TEXT.items()}
WINDOW_NOT_ENTERED = 1  # flag bit in ``window_flag``: command at window close
FRAME_S = 0.01
#: Solution channels: the bet.csv columns after time_s (one definition, the flight format's).
CHANNELS = BET_COLUMNS[1:]


class SimOptions(eqx.Module):
    """Options of a simulator: one compiled function per distinct value of every field except
    the tolerances ``rtol``, ``atol`` and ``deck_rtol``, which the simulator passes as data (a
    convergence study or a tight reference run reuses the compiled function)."""

    line: str = eqx.field(static=True, default="lumped")
    solver: str = eqx.field(static=True, default="tsit5")
    """"tsit5" (default), "dopri5", "kvaerno5", "kvaerno4" (diffrax) or "rodas4" (the Rosenbrock
    method of :mod:`cpasjax.model.rosenbrock`: 3-4x fewer steps on the lumped lines, each ~3x
    dearer on CPU; 5x slower under forward-mode differentiation, docs/performance.md)."""
    rtol: float = eqx.field(static=True, default=1e-6)
    atol: float = eqx.field(static=True, default=1e-6)
    max_steps: int = eqx.field(static=True, default=16384)
    quantize_command: bool = eqx.field(static=True, default=True)
    command_derivative: str = eqx.field(static=True, default="straight_through")
    """Derivative of the quantised separation command: "straight_through" (that of the continuous
    window-entry time) or "frame" (exact: the frame index held, so that of the ramp-clear time
    the frames count from)."""
    adjoint: str = eqx.field(static=True, default="recursive")
    # Tolerance of the deck / tip-off phase (stiff penalty contacts): its sensitivities (forward
    # tangents, which the step controller does not see) need it tighter than the rest.
    deck_rtol: float = eqx.field(static=True, default=1e-9)
    dof: int = eqx.field(static=True, default=3)
    """Body model: 3 the planar pitch-plane model, 6 the 6-DOF one (:mod:`cpasjax.model.
    sequence6`; its planar reduction is exact, tests/test_sequence6.py; no effects yet)."""

    def __post_init__(self):
        if self.dof not in (3, 6):
            raise ValueError(f"dof must be 3 (planar) or 6, got {self.dof!r}")


class Solution(eqx.Module):
    """Simulation output. Times on the flight t-RC axis (s); channels in BET units.

    ``channels``: the bet.csv columns (state of the mated CG before physical separation, of the
    PTV after), plus ``reposition_line_lbf``, ``sling_lbf`` (per leg), ``alpha_deg`` and
    ``alpha_capsule_deg``, ``cds_ft2``, ``qd`` (wake blend), and the tension of every line segment
    ``ext_segments_lbf`` / ``kev_segments_lbf`` / ``sling_segments_lbf`` (frame x segment, chute or
    EPJD end first); a 6-DOF run (``SimOptions(dof=6)``) adds ``roll_deg``, ``yaw_deg`` (3-2-1 Euler
    angles; pitch_deg is the angle of the body x axis in the vertical x-z plane, the Euler pitch at
    zero yaw and continuous through +-90 deg as in the plane), ``p_dps``, ``r_dps``, ``ay_g``,
    ``vy_fps``, ``y_ft``, ``beta_deg`` and ``alpha_total_deg``; NaN where ``valid`` is False.
    ``loads``: the three line loads on the optional loads grid. ``events``: event times (s, t-RC
    axis). ``outputs``: derived scalars. ``status``: 0 or a code of ``STATUS``.
    """

    t_s: Any
    """(N,) output grid, s t-RC (as given)."""
    valid: Any
    """(N,) bool: the frame lies at or before the end of the simulation (the hand-over); frames
    before the inflation start are valid too and hold the initial (locked) state."""
    channels: dict
    """name -> (N,) or (N, n_segments): pitch_deg, q_dps (measured rate where a sensor effect
    is on), ax_g / az_g (body-axis specific force, g), vx_fps / vz_fps (earth frame, x forward,
    z down), x_ft (from the ramp edge at ramp clear), alt_ft, line loads (lbf) and the rest
    named above."""
    loads_t_s: Any
    """(M,) the loads grid, s t-RC (None without one)."""
    loads: dict
    """name -> (M,) line loads, lbf, on the loads grid."""
    events: dict
    """name -> () event time, s t-RC (NaN where it did not happen): bag_strip_s ... end_s."""
    outputs: dict
    """name -> () derived scalars: min_pitch_deg, max_q_dps, window_entry_pitch_deg / _q_dps,
    handover_alpha_deg / _pitch_deg / _q_dps, peak_*_lbf; a 6-DOF run adds handover_roll_deg,
    handover_yaw_deg, handover_alpha_total_deg, handover_y_ft (the lateral miss: the PTV's
    lateral position in the carried frame, + right), handover_x_axis_out_of_plane_deg and
    handover_y_axis_bank_deg (:meth:`cpasjax.model.sequence6.Model6.handover_outputs`)."""
    status: Any
    """() int: :class:`Status` (0 ok)."""
    window_entered: Any
    """() bool: the logic window was entered before it closed."""
    steps: Any
    """() int: solver steps (accepted + rejected) over all phases."""

    def status_message(self):
        """The text of ``status`` (:data:`STATUS`; "unknown" for a code it lacks).

        Returns:
            str for a single run, e.g. "ok" or "max_steps reached"; for a vmapped batch a list
            of them, one per case.
        """
        codes = np.asarray(self.status)
        if codes.ndim:
            return [STATUS.get(int(c), "unknown") for c in codes.reshape(-1)]
        return STATUS.get(int(codes), "unknown")

    def to_xarray(self):
        """The channels as an xarray Dataset over time_s (and case, for a vmapped batch; segment
        tensions get a segment axis), NaN where not valid, units as attributes; the events,
        outputs and status as attributes (a single run) or case variables (a batch).

        Returns:
            ``xarray.Dataset`` with coordinate ``time_s`` (s t-RC; and ``case`` for a batch).

        Raises:
            ImportError: xarray is not installed.
        """
        from ..io.results import _need, unit_of_channel

        xr = _need("xarray")
        t = np.asarray(self.t_s)
        batched = t.ndim == 2
        lead = ("case", "time_s") if batched else ("time_s",)
        valid = np.asarray(self.valid, dtype=bool)
        data = {}
        for k, v in self.channels.items():
            a = np.asarray(v, dtype=float)
            extra = a.ndim - len(lead)
            m = valid.reshape(valid.shape + (1,) * extra)
            dims = lead + tuple(f"{k.removesuffix('_lbf')}_index" for _ in range(extra))
            data[k] = (dims, np.where(m, a, np.nan), {"units": unit_of_channel(k)})
        coords = {"time_s": ("time_s", t[0] if batched else t, {"units": "s (t - RC)"})}
        scalars = {
            **{f"event_{k}": v for k, v in self.events.items()},
            **{f"output_{k}": v for k, v in self.outputs.items()},
            "status": self.status,
            "window_entered": self.window_entered,
            "solver_steps": self.steps,
        }
        attrs = {}
        if batched:
            for k, v in scalars.items():
                data[k] = (("case",), np.asarray(v), {"units": unit_of_channel(k)})
            coords["case"] = np.arange(t.shape[0])
        else:
            attrs = {k: np.asarray(v).item() for k, v in scalars.items()}
            attrs["status_message"] = self.status_message()
        return xr.Dataset(data, coords=coords, attrs=attrs)

    def trim(self, n_frames: int, n_loads: int | None = None) -> Solution:
        """Drop padding frames appended to the output grids (see ``api.pad_grid``).

        Arguments:
            n_frames: number of real frames at the start of the output grid (kept).
            n_loads: the same for the loads grid; None: keep all of it.

        Returns:
            A new :class:`Solution` with ``t_s``, ``valid``, ``channels``, ``loads_t_s`` and
            ``loads`` cut along the time axis (axis 1 of a vmapped batch); events, outputs and
            status unchanged.
        """
        ax = jnp.ndim(self.t_s) - 1  # time axis (0, or 1 for a vmapped batch)

        def cut(d, n):
            return {k: v[(slice(None),) * ax + (slice(0, n),)] for k, v in d.items()}

        return eqx.tree_at(
            lambda s: (s.t_s, s.valid, s.channels, s.loads_t_s, s.loads),
            self,
            (
                self.t_s[..., :n_frames],
                self.valid[..., :n_frames],
                cut(self.channels, n_frames),
                None if self.loads_t_s is None else self.loads_t_s[..., :n_loads],
                cut(self.loads, n_loads) if self.loads else self.loads,
            ),
            is_leaf=lambda x: x is None,
        )


def _solver(name):
    if name == "tsit5":
        return diffrax.Tsit5()
    if name == "dopri5":
        return diffrax.Dopri5()
    if name == "kvaerno5":
        return diffrax.Kvaerno5()
    if name == "rodas4":
        return Rodas4()
    if name == "kvaerno4":
        return diffrax.Kvaerno4()
    if name == "kencarp4":
        raise ValueError(
            'solver "kencarp4" is now "kvaerno4" (it always was diffrax.Kvaerno4, not KenCarp4)'
        )
    raise ValueError(f"unknown solver {name!r}")


def _adjoint(name):
    if name == "forward":
        return diffrax.ForwardMode()
    return diffrax.RecursiveCheckpointAdjoint()


# ---------------------------------------------------------------------------------------------
# Initial layout and phase transitions
# ---------------------------------------------------------------------------------------------


def _initial_state(net, system: System, cond: Conditions, t0):
    """Locked vehicle on the deck, extraction line straight aft along the deck (MODEL.md 4, 6)."""
    th0 = jnp.radians(cond.ramp_angle_deg)
    off0 = rot(th0) @ system.ramp_edge_from_ac_cg_ft
    ac_z = -cond.altitude_ft - off0[1]  # CG altitude = Table 1 altitude + (-sin x_e + cos z_e)
    ac_x0 = jnp.zeros(())
    edge = off0  # carried frame: origin at the aircraft CG
    e_deck = jnp.stack([jnp.cos(th0), -jnp.sin(th0)])
    n_deck = jnp.stack([jnp.sin(th0), jnp.cos(th0)])
    ms = mass_split(system, cond)
    # Rest on the rollers at the static (lever-rule) penetrations of the penalty contacts, so the
    # deck phase starts in equilibrium instead of dropping onto the springs at first motion.
    w_n = ms.mated_mass_slug * system.g_fps2 * jnp.cos(th0)
    x_cg = ms.mated_cg_ft[0] - system.aft_corner_ft[0]
    span = system.fwd_corner_ft[0] - system.aft_corner_ft[0]
    p_fwd = w_n * x_cg / span / system.contact_k_lbf_per_ft
    p_aft = w_n * (span - x_cg) / span / system.contact_k_lbf_per_ft
    th_body = th0 - (p_fwd - p_aft) / span  # ~1e-7 rad
    r_o = edge + system.cpss_origin_from_edge_ft * e_deck + p_aft * n_deck
    R = rot(th_body)
    cg = r_o + R @ ms.mated_cg_ft
    v0 = jnp.zeros(2)  # at the aircraft velocity
    r_eftc = r_o + R @ system.eftc_ft
    # nodes: distance aft of the EFTC along the chain (chute farthest)
    names = net.node_names
    spec = system.extraction_line
    n = sum(1 for x in names if x.startswith("ext"))
    l0 = spec.length_ft / (n + 1)
    dist = []
    for name in names:
        if name == "chute":
            dist.append(spec.length_ft + system.chute_cp_from_confluence_ft)
        else:
            i = int(name[3:])
            dist.append((n + 1 - i) * l0)
    dist = jnp.asarray(np.array(dist))
    pos = r_eftc[None] - dist[:, None] * e_deck[None]
    vel = jnp.broadcast_to(v0, pos.shape)
    y0 = State(
        body_pos_ft=cg[None],
        body_theta_rad=th_body[None],
        body_vel_fps=v0[None],
        body_q_rps=jnp.zeros(1),
        node_pos_ft=pos,
        node_vel_fps=vel,
        theta_ac_rad=th0,
    )
    ctx = Context(t_start_s=t0, t_rc_s=jnp.asarray(jnp.nan), ac_x0_ft=ac_x0, ac_z_ft=ac_z)
    return y0, ctx


def _remap_nodes(old_net, y: State, new_net, new_nodes: dict):
    """Carry node states by name; ``new_nodes`` gives (pos, vel) of nodes that appear."""
    pos, vel = [], []
    for name in new_net.node_names:
        if name in old_net.node_names:
            i = old_net.node(name)
            pos.append(y.node_pos_ft[i])
            vel.append(y.node_vel_fps[i])
        else:
            p, v = new_nodes[name]
            pos.append(p)
            vel.append(v)
    return eqx.tree_at(
        lambda s: (s.node_pos_ft, s.node_vel_fps), y, (jnp.stack(pos), jnp.stack(vel))
    )


def backstop_nodes(net_new, system, pt) -> dict:
    """The nodes that appear at ramp clear on a backstop flight: the EPJD at the EFTC, slack
    Kevlar and sling masses on straight lines between their ends; ``pt(body-frame point [x, z]
    ft)`` -> (position, velocity) of the point on the mated body (planar or 3-D).

    Arguments:
        net_new: the stowed (backstop) network (its ``kev*`` and ``sling*`` node names).
        system: the reference-file constants (EFTC, stowed confluence, backstop attach points).
        pt: function of a body-frame point [x, z] ft (2,) -> (position ft, velocity ft/s) of
            that point of the mated body, carried frame.

    Returns:
        dict: node name -> (position, velocity) for "epjd" (at the EFTC), the Kevlar nodes
        evenly spaced from the EFTC to the stowed confluence and the sling nodes from the stowed
        confluence to the backstop attach.
    """
    new = {"epjd": pt(system.eftc_ft)}
    kev = [n for n in net_new.node_names if n.startswith("kev")]
    sl = [n for n in net_new.node_names if n.startswith("sling")]
    for names, a, b in (
        (kev, system.eftc_ft, system.confluence_stowed_ft),
        (sl, system.confluence_stowed_ft, system.backstop_attach_ft),
    ):
        for j, name in enumerate(names):
            frac = (j + 1) / (len(names) + 1)
            new[name] = pt(a + frac * (b - a))
    return new


def _backstop_layout(net_old, net_new, y, system, cond):
    """At ramp clear: EPJD at the EFTC, slack Kevlar and sling masses on straight lines."""
    ms = mass_split(system, cond)
    cg = ms.mated_cg_ft[None]

    def pt(p):
        r, v, _ = body_point(y, cg, 0, p)
        return r, v

    return _remap_nodes(net_old, y, net_new, backstop_nodes(net_new, system, pt))


def _release_confluence(net_old, net_new, y, system, cond):
    ms = mass_split(system, cond)
    r, v, _ = body_point(y, ms.mated_cg_ft[None], 0, system.confluence_stowed_ft)
    return _remap_nodes(net_old, y, net_new, {"confluence": (r, v)})


def _separate(y: State, system, cond):
    """Physical separation: PTV and CPSS keep the mated rigid-body velocity field."""
    ms = mass_split(system, cond)
    pts = jnp.stack([ms.ptv_cg_ft, ms.cpss_cg_ft])
    r, v, _ = body_point(y, ms.mated_cg_ft[None], jnp.array([0, 0]), pts)
    return eqx.tree_at(
        lambda s: (s.body_pos_ft, s.body_theta_rad, s.body_vel_fps, s.body_q_rps),
        y,
        (r, jnp.repeat(y.body_theta_rad, 2), v, jnp.repeat(y.body_q_rps, 2)),
    )


# ---------------------------------------------------------------------------------------------
# Event conditions (real-valued, rising through zero)
# ---------------------------------------------------------------------------------------------


def _segment_delta(net, seg, y, system, cond, n_bodies):
    ms = mass_split(system, cond)
    cg = ms.mated_cg_ft[None] if n_bodies == 1 else jnp.stack([ms.ptv_cg_ft, ms.cpss_cg_ft])
    r_att, v_att, _ = body_point(
        y, cg, jnp.asarray(net.attach_body), jnp.asarray(net.attach_point_ft)
    )
    return segment_stretch(net, seg, y.node_pos_ft, y.node_vel_fps, r_att, v_att)


def segment_stretch(net, seg, node_pos_ft, node_vel_fps, r_att_ft, v_att_fps):
    """(stretch ft, stretch rate ft/s) of segment ``seg``, any dimension (planar and 3-D).

    Arguments:
        net: the line network (``incidence`` columns: its nodes, then its attach points).
        seg: the segment index (row of ``net.incidence``).
        node_pos_ft, node_vel_fps: (n_nodes, d) node positions ft and velocities ft/s, carried
            frame (d = 2 or 3).
        r_att_ft, v_att_fps: (n_attach, d) attach-point positions and velocities, same frame.

    Returns:
        (stretch, rate): scalars, the segment length less its unstretched length
        ``net.seg_l0_ft[seg]`` (ft, < 0 slack) and its time derivative (ft/s).
    """
    p = jnp.concatenate([node_pos_ft, r_att_ft], 0)
    v = jnp.concatenate([node_vel_fps, v_att_fps], 0)
    row = jnp.asarray(net.incidence[seg])
    d = row @ p
    dv = row @ v
    length = jnp.sqrt(jnp.sum(d * d) + 1e-12)
    return length - net.seg_l0_ft[seg], jnp.dot(dv, d) / length


def _lock_cond(spec, segment_delta=None):
    """Lock release: the EFTC segment tension reaches the release fraction of the weight
    (``segment_delta``: the model's (stretch, rate) of one segment; default the planar one)."""
    net = spec.network
    seg = net.probes["extraction_line_lbf"][0]
    seg_delta = segment_delta or _segment_delta

    def cond_fn(t, y, args, **kw):
        params, cond, system, ctx, _ = args
        from ..physics.lines import segment_tension_lbf

        delta, rate = seg_delta(net, seg, y, system, cond, 1)
        tension = segment_tension_lbf(
            delta,
            rate,
            net.seg_a_lbf_per_ft2[seg],
            net.seg_b_lbf_per_ft[seg],
            net.seg_c_lbf_s_per_ft[seg],
        )
        return tension - system.release_fraction_of_weight * cond.mated_mass_lbm  # Eq. 32 text

    return cond_fn


def _ramp_clear_cond(t, y, args, **kw):
    params, cond, system, ctx, _ = args
    ms = mass_split(system, cond)
    _, edge, _, e_deck, _ = aircraft(t, y, cond, system, ctx, True)
    r, _, _ = body_point(y, ms.mated_cg_ft[None], 0, system.fwd_corner_ft)
    return -jnp.dot(r - edge, e_deck)


def _release_cond(spec, segment_delta=None):
    """Confluence release: the last Kevlar segment goes taut (or the window opens)."""
    net = spec.network
    seg = net.segments_of("kev")[-1]
    seg_delta = segment_delta or _segment_delta

    def cond_fn(t, y, args, **kw):
        params, cond, system, ctx, _ = args
        delta, _ = seg_delta(net, seg, y, system, cond, 1)
        return jnp.maximum(delta, t - (ctx.t_rc_s + cond.window_s[0]))

    return cond_fn


def _window_cond(t, y, args, **kw):
    params, cond, system, ctx, _ = args
    return window_margin(
        t, jnp.degrees(y.body_theta_rad[0]), jnp.degrees(y.body_q_rps[0]), cond, ctx
    )


def window_margin(t, th, q, cond, ctx):
    """The logic window's event function of pitch ``th`` (deg) and rate ``q`` (deg/s): rises
    through zero on entry into the open pitch/rate box, or at window close.

    Arguments:
        t: time, s t-RC.
        th: lead body pitch, deg.
        q: lead body pitch rate, deg/s.
        cond: the conditions (``window_s`` relative to ramp clear, ``pitch_box_deg``,
            ``rate_box_dps``).
        ctx: the run's context (``t_rc_s``, the simulated ramp clear).

    Returns:
        () value: max(min(t - t_open, th - pitch_lo, pitch_hi - th, q - rate_lo, rate_hi - q),
        t - t_close), mixed units (only its sign and zero crossing matter).
    """
    inside = jnp.minimum(
        jnp.minimum(
            t - (ctx.t_rc_s + cond.window_s[0]),
            jnp.minimum(th - cond.pitch_box_deg[0], cond.pitch_box_deg[1] - th),
        ),
        jnp.minimum(q - cond.rate_box_dps[0], cond.rate_box_dps[1] - q),
    )
    return jnp.maximum(inside, t - (ctx.t_rc_s + cond.window_s[1]))


# ---------------------------------------------------------------------------------------------
# Per-frame outputs
# ---------------------------------------------------------------------------------------------


def _frame_fn(spec: PhaseSpec, effects, line_sizes: dict):
    net = spec.network

    def fn(t, y, args):
        params, cond, system, ctx, _ = args
        _, aux = evaluate(spec, t, y, params, cond, system, ctx, effects)
        g = system.g_fps2
        ex, ez = body_axes(y.body_theta_rad[0])
        sf = aux["a_body_fps2"][0] - jnp.array([0.0, g])
        tension = aux["tension_lbf"]
        loads = line_loads(net, tension)
        segs = segment_loads(net, tension, line_sizes)
        ms = mass_split(system, cond)
        edge, e_deck = aux["edge_ft"], aux["e_deck"]
        r_aft = body_point(y, ms.mated_cg_ft[None], 0, system.aft_corner_ft)[0]
        return {
            "pitch_deg": jnp.degrees(y.body_theta_rad[0]),
            "q_dps": jnp.degrees(y.body_q_rps[0]),
            "ax_g": jnp.dot(sf, ex) / g,
            "az_g": jnp.dot(sf, ez) / g,
            "vz_fps": y.body_vel_fps[0, 1],
            **frame_common(t, spec, y, aux, cond, ctx, loads, segs, edge, e_deck, r_aft, x=0, z=1),
        }

    return fn


def frame_common(t, spec, y, aux, cond, ctx, loads, segs, edge, e_deck, r_aft, x, z) -> dict:
    """The frame outputs the planar and the 3-D model compute alike, from the lead body's state
    (component indices ``x``, ``z`` of its vectors), the line loads, the ramp edge and deck
    direction and the aft bottom corner ``r_aft`` (used while mated): vx, x (raw), altitude,
    loads, alpha, CdS, QD, deck progress (aft corner and CG past the edge; PTV-CPSS distance
    after separation) and the edge's earth x.

    Arguments:
        t: time, s t-RC.
        spec: the phase (its ``n_bodies``: 1 mated, 2 separated).
        y: the state (planar or 3-D; its ``body_pos_ft``, ``body_vel_fps``).
        aux: the right-hand side's aux dict (``alpha_deg``, ``cds_ft2``, ``qd``).
        cond: the conditions (``velocity_fps``).
        ctx: the run's context (``t_start_s``, ``ac_x0_ft``, ``ac_z_ft``).
        loads: :func:`line_loads` of the frame.
        segs: :func:`segment_loads` of the frame (merged into the result).
        edge: ramp-edge position, carried frame, ft (d,).
        e_deck: unit vector along the deck, same frame (d,).
        r_aft: position of the aft bottom corner on the centreline, ft (d,).
        x, z: indices of the forward and down components in the state's vectors (0, 1 planar;
            0, 2 in 3-D).

    Returns:
        dict of () values: vx_fps (earth, lead body), x_raw_ft (earth x, ft), alt_ft,
        line_load_lbf, reposition_line_lbf, sling_lbf, alpha_deg (lead body), cds_ft2, qd,
        s_aft_ft and s_cg_ft (past the edge along the deck, ft; 0 when separated), sep_dist_ft
        (PTV-CPSS CG distance, ft; 0 while mated), edge_x_ft, and ``segs``.
    """
    if spec.n_bodies == 1:
        s_aft = jnp.dot(r_aft - edge, e_deck)
        s_cg = jnp.dot(y.body_pos_ft[0] - edge, e_deck)
        prog = jnp.zeros(())
    else:
        s_aft = s_cg = jnp.zeros(())
        dd = y.body_pos_ft[0] - y.body_pos_ft[1]
        prog = jnp.sqrt(jnp.sum(dd * dd))
    carried_s = t - ctx.t_start_s
    return {
        "vx_fps": y.body_vel_fps[0, x] + cond.velocity_fps,
        "x_raw_ft": y.body_pos_ft[0, x] + ctx.ac_x0_ft + cond.velocity_fps * carried_s,
        "alt_ft": -(y.body_pos_ft[0, z] + ctx.ac_z_ft),
        "line_load_lbf": loads["extraction_line_lbf"],
        "reposition_line_lbf": loads["reposition_line_lbf"],
        "sling_lbf": loads["sling_lbf"],
        "alpha_deg": aux["alpha_deg"][0],
        "cds_ft2": aux["cds_ft2"],
        "qd": aux["qd"],
        "s_aft_ft": s_aft,
        "s_cg_ft": s_cg,
        "sep_dist_ft": prog,
        "edge_x_ft": edge[0] + ctx.ac_x0_ft + cond.velocity_fps * carried_s,
        **segs,
    }


def line_loads(net, tension) -> dict:
    """The probed line loads (lbf) from the segment tensions; zero where a network has none.

    Arguments:
        net: the line network (``probes``: load name -> (segment index, divisor)).
        tension: (S,) segment tensions, lbf.

    Returns:
        dict: load name -> () lbf, the probed segment's tension / divisor (``sling_lbf`` per
        leg); at least extraction_line_lbf, reposition_line_lbf and sling_lbf.
    """
    loads = {name: tension[seg] / div for name, (seg, div) in net.probes.items()}
    for name in ("extraction_line_lbf", "reposition_line_lbf", "sling_lbf"):
        loads.setdefault(name, jnp.zeros(()))
    return loads


def segment_loads(net, tension, line_sizes: dict) -> dict:
    """Every segment's tension per line (``<line>_segments_lbf``), zeros where absent.

    Arguments:
        net: the line network.
        tension: (S,) segment tensions, lbf.
        line_sizes: line name ("ext", "kev", "sling") -> its number of segments.

    Returns:
        dict: ``<line>_segments_lbf`` -> (n,) tensions, lbf, in the line's segment order
        (:meth:`~cpasjax.model.network.Network.segments_of`); zeros (n,) where ``net`` has
        none of that line.
    """
    segs = {}
    for line, size in line_sizes.items():
        idx = net.segments_of(line)
        segs[f"{line}_segments_lbf"] = tension[np.asarray(idx)] if idx else jnp.zeros(size)
    return segs


def _loads_fn(spec, effects, evaluate_fn=None):
    net = spec.network
    ev_fn = evaluate_fn or evaluate

    def fn(t, y, args):
        params, cond, system, ctx, _ = args
        _, aux = ev_fn(spec, t, y, params, cond, system, ctx, effects)
        return line_loads(net, aux["tension_lbf"])

    return fn


def _after_solve(fn, ts, ys, t_end, y_end, args):
    """``fn(t, y, args)`` on every saved time of a phase, vectorised. The times after the
    phase's end (its event came first: diffrax leaves inf there) take the end state, so every
    evaluation is finite (those frames are not the phase's: :meth:`_PhaseRunner.assemble`
    drops them) and no derivative passes through an inf."""
    reached = ts <= t_end
    ys = jax.tree_util.tree_map(
        lambda a, e: jnp.where(reached.reshape(reached.shape + (1,) * e.ndim), a, e), ys, y_end
    )
    return jax.vmap(lambda t, y: fn(t, y, args))(ts, ys)


def _crossing(ts, g, valid):
    """First rising zero crossing of frames ``g`` (linear interpolation); nan if none."""
    ok = valid[:-1] & valid[1:] & (g[:-1] < 0.0) & (g[1:] >= 0.0)
    k = jnp.argmax(ok)
    g0 = jnp.where(ok[k], g[k], -1.0)
    g1 = jnp.where(ok[k], g[k + 1], 1.0)
    t = ts[k] + (ts[k + 1] - ts[k]) * (-g0) / (g1 - g0)
    return jnp.where(jnp.any(ok), t, jnp.nan)


def _safe(x):
    return jnp.where(jnp.isfinite(x), x, 0.0)


class _Planar:
    """The planar body model of the phase runner (:mod:`cpasjax.model.sequence6` has the 6-DOF
    one with the same interface)."""

    dof = 3
    evaluate = staticmethod(evaluate)
    initial_state = staticmethod(_initial_state)
    lock_cond = staticmethod(_lock_cond)
    ramp_clear_cond = staticmethod(_ramp_clear_cond)
    release_cond = staticmethod(_release_cond)
    window_cond = staticmethod(_window_cond)
    backstop_layout = staticmethod(_backstop_layout)
    release_confluence = staticmethod(_release_confluence)
    separate = staticmethod(_separate)
    frame_fn = staticmethod(_frame_fn)
    loads_fn = staticmethod(_loads_fn)

    @staticmethod
    def pitch_rad(y, cond):
        """Lead body's pitch attitude, rad (``cond``: the 6-DOF model's frame needs it)."""
        return y.body_theta_rad[0]

    @staticmethod
    def handover_outputs(y_end, aux_end, cond):
        """Model-specific hand-over outputs (the planar model has none)."""
        return {}

    @staticmethod
    def q_rps(y):
        return y.body_q_rps[0]

    @staticmethod
    def edge(t, y, cond, system, ctx):
        return aircraft(t, y, cond, system, ctx, True)[1]


PLANAR = _Planar()


def body_model(dof: int):
    """The phase runner's body model for ``dof`` (3: planar, 6: :data:`sequence6.MODEL6`).

    Arguments:
        dof: 6 for the 6-DOF model; any other value gives the planar one (:class:`SimOptions`
            validates 3 or 6).

    Returns:
        ``sequence6.MODEL6`` or ``PLANAR``.
    """
    if dof == 6:
        from .sequence6 import MODEL6

        return MODEL6
    return PLANAR


class Simulator(eqx.Module):
    """Extraction-separation simulator (planar, or 6-DOF with ``SimOptions(dof=6)``) for one
    configuration and option set.

    ``sim = Simulator(system, "standard", SimOptions())``; ``sol = sim(params, cond, ts)``.
    The call is jit-compiled once per (configuration, options, len(ts), len(loads_ts)).
    """

    system: System
    configuration: str = eqx.field(static=True)
    static_options: SimOptions = eqx.field(static=True)
    """The options with the tolerances zeroed (the compiled function's key)."""
    tolerances: Any
    """(3,) rtol, atol, deck_rtol: data, not part of the compiled function's key."""
    _phases: tuple = eqx.field(static=True)

    def __init__(
        self, system: System, configuration: str = "standard", options: SimOptions | None = None
    ):
        """Build the phase specs of ``configuration`` (nothing is compiled yet).

        Arguments:
            system: the reference-file constants.
            configuration: "standard" or "backstop_reposition" (any other value builds the
                backstop phases).
            options: the :class:`SimOptions`; None (default): ``SimOptions()``.
        """
        opt = SimOptions() if options is None else options
        self.system = system
        self.configuration = configuration
        self.static_options = dataclasses.replace(opt, rtol=0.0, atol=0.0, deck_rtol=0.0)
        self.tolerances = jnp.asarray([opt.rtol, opt.atol, opt.deck_rtol], dtype=float)
        self._phases = self._build_phases()

    @property
    def options(self) -> SimOptions:
        """The options this simulator was made with (outside a transformation).

        Returns:
            The :class:`SimOptions`, tolerances included.
        """
        r, a, d = (float(x) for x in np.asarray(self.tolerances))
        return dataclasses.replace(self.static_options, rtol=r, atol=a, deck_rtol=d)

    def phases(self):
        """The phase specs of the configuration: (phases before the window, the window phase,
        the separated phase); before the window: locked, deck and the first free mated phase
        (the stowed network on a backstop flight, the window phase itself on a standard one).

        Returns:
            (pre, window, separated): a tuple of three :class:`PhaseSpec`, the window phase's
            spec and the separated phase's spec.
        """
        return self._phases

    def _build_phases(self):
        line = self.static_options.line
        carried = build_network(self.system, "carried", line, body=0)
        specs = [PhaseSpec("locked", carried, 1), PhaseSpec("deck", carried, 1)]
        if self.configuration == "standard":
            free = PhaseSpec("free_mated", carried, 1)
            sep = PhaseSpec("separated", build_network(self.system, "carried", line, body=1), 2)
            return (tuple(specs + [free]), free, sep)
        stowed = PhaseSpec("free_mated", build_network(self.system, "stowed", line, body=0), 1)
        released = PhaseSpec("free_mated", build_network(self.system, "released", line, body=0), 1)
        sep = PhaseSpec("separated", build_network(self.system, "released", line, body=1), 2)
        return (tuple(specs + [stowed]), released, sep)

    def __call__(
        self, params: Params, cond: Conditions, ts, loads_ts=None, effects: Effects | None = None
    ) -> Solution:
        """Run the sequence (jit-compiled: :func:`cpasjax.exported.cached_jit`).

        Arguments:
            params: the :class:`~cpasjax.config.Params`.
            cond: the flight's :class:`~cpasjax.config.Conditions` (its configuration this
                simulator's).
            ts: (N,) output times, s t-RC, increasing.
            loads_ts: (M,) loads-grid times, s t-RC; None (default): no loads grid.
            effects: None (default, the declared model) or the
                :class:`~cpasjax.model.effects.Effects` switched on (planar model only).

        Returns:
            The :class:`Solution`.

        Raises:
            ValueError: ``cond.configuration`` is not the simulator's, or ``effects`` with the
                6-DOF model.
        """
        return _simulate(self, params, cond, ts, loads_ts, effects)

    def _run(self, params, cond, ts, loads_ts, effects):
        if cond.configuration != self.configuration:
            raise ValueError(
                f"conditions are {cond.configuration!r}, simulator is {self.configuration!r}"
            )
        cond = effective_conditions(cond, effects, self.system)
        pre, window_spec, sep_spec = self.phases()
        run = _PhaseRunner(self, params, cond, ts, loads_ts, effects)
        y, ctx = run.m.initial_state(pre[0].network, self.system, cond, params.t_inflation_s)
        y, t_fm = run.locked(pre[0], y, ctx)
        y, t_rc, ctx, edge_rc = run.deck(pre[1], y, ctx, t_fm)
        if self.configuration == "backstop_reposition":
            y, t_release = run.reposition(pre[1], pre[2], window_spec, y, ctx, t_rc)
            t_a = t_release
        else:
            t_release, t_a = jnp.nan, t_rc
        y, win = run.mated_to_window(window_spec, y, ctx, t_rc, t_a)
        y, t_sep = run.to_separation(window_spec, y, ctx, win)
        y_end, t_end = run.separated(sep_spec, y, ctx, t_sep)
        return run.solution(sep_spec, ctx, y_end, edge_rc, t_fm, t_rc, t_release, win, t_sep, t_end)


@dataclasses.dataclass
class _Window:
    """Window entry and the separation command of one run (traced values)."""

    t_in: Any  # window entry, or window close / the held frame when it was not entered
    hit: Any  # the window condition fired (before the held frame, where one is held)
    forced: Any  # a held command frame (Conditions.command_frame) is set
    entered: Any  # the window was entered (Solution.window_entered)
    pitch_in_deg: Any
    q_in_dps: Any
    t_cmd: Any  # separation command


class _PhaseRunner:
    """One run of the sequence (MODEL.md Sec. 4), phase by phase: each phase method solves its
    phase, appends its output frames and time span, and folds its :class:`Status` into the
    run's (the first failure wins). Lives inside one trace of :meth:`Simulator._run`."""

    def __init__(self, sim: Simulator, params, cond, ts, loads_ts, effects):
        system, opt = sim.system, sim.static_options
        self.sim, self.params, self.cond, self.system = sim, params, cond, system
        self.ts, self.loads_ts, self.effects = ts, loads_ts, effects
        self.rtol, self.atol, self.deck_rtol = (sim.tolerances[i] for i in range(3))
        lumped = opt.line == "lumped"
        self.line_sizes = {
            "ext": system.extraction_line.n_lumped + 1 if lumped else 1,
            "kev": system.kevlar_line.n_lumped + 1 if lumped else 1,
            "sling": system.sling_line.n_lumped + 1 if lumped else 1,
        }
        self.solver = _solver(opt.solver)
        self.adjoint = _adjoint(opt.adjoint)
        self.root = optx.Newton(rtol=1e-9, atol=1e-9)
        self.t0 = params.t_inflation_s
        self.m = body_model(opt.dof)
        self.frames, self.loadframes, self.bounds = [], [], []
        self.status = jnp.zeros((), dtype=int)  # Status.OK
        self.steps = jnp.zeros((), dtype=int)

    def fail(self, failed, code: Status) -> None:
        """Record ``code`` where ``failed`` (traced bool) and nothing failed before."""
        self.status = jnp.where((self.status == 0) & failed, int(code), self.status)

    def solve(self, spec: PhaseSpec, y, ctx, ta, tb, event_fn):
        """One phase's diffeqsolve from ``ta`` (state ``y``) to its event or ``tb``; its frames
        and span recorded. Returns (t_end, y_end, triggered)."""
        opt = self.sim.static_options
        deck = spec.kind == "deck"
        ctrl = diffrax.PIDController(
            rtol=self.deck_rtol if deck else self.rtol, atol=self.deck_rtol if deck else self.atol
        )
        args = (self.params, self.cond, self.system, ctx, None)
        # the solve saves the state only; the frame outputs (a right-hand side each) are
        # evaluated after it, vectorised over the frames (inside the step loop they were one
        # frame at a time: lumped Monte Carlo 167 -> 95 ms/case, docs/performance.md)
        frame_ts = jnp.clip(self.ts, ta, tb)
        subs = [diffrax.SubSaveAt(ts=frame_ts), diffrax.SubSaveAt(t1=True)]
        if self.loads_ts is not None:
            loads_ts = jnp.clip(self.loads_ts, ta, tb)
            subs.append(diffrax.SubSaveAt(ts=loads_ts))
        event = (
            diffrax.Event(event_fn, root_finder=self.root, direction=True)
            if event_fn is not None
            else None
        )
        effects, model = self.effects, self.m
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(lambda t, y, a: model.evaluate(spec, t, y, *a[:4], effects)[0]),
            self.solver,
            ta,
            tb,
            None,
            y,
            args,
            saveat=diffrax.SaveAt(subs=subs),
            stepsize_controller=ctrl,
            adjoint=self.adjoint,
            event=event,
            max_steps=opt.max_steps,
            throw=False,
        )
        res = sol.result
        code = jnp.where(
            res == diffrax.RESULTS.successful,
            int(Status.OK),
            jnp.where(
                res == diffrax.RESULTS.max_steps_reached,
                int(Status.MAX_STEPS),
                int(Status.SOLVER_FAILURE),
            ),
        )
        if event_fn is not None:
            code = jnp.where(res == diffrax.RESULTS.event_occurred, int(Status.OK), code)
        self.status = jnp.where(self.status == 0, code, self.status)
        self.steps = self.steps + sol.stats["num_steps"]
        t_end = sol.ts[1][-1]
        y_end = jax.tree_util.tree_map(lambda x: x[-1], sol.ys[1])
        triggered = (
            jnp.any(jnp.asarray(jax.tree_util.tree_leaves(sol.event_mask)))
            if event_fn is not None
            else jnp.asarray(True)
        )
        frame_fn = self.m.frame_fn(spec, self.effects, self.line_sizes)
        self.frames.append(_after_solve(frame_fn, frame_ts, sol.ys[0], t_end, y_end, args))
        self.loadframes.append(
            _after_solve(
                self.m.loads_fn(spec, self.effects), loads_ts, sol.ys[2], t_end, y_end, args
            )
            if self.loads_ts is not None
            else None
        )
        self.bounds.append((ta, t_end if event_fn is not None else tb))
        return t_end, y_end, triggered

    def locked(self, spec, y, ctx):
        """Locked on the ramp until the EFTC segment tension reaches half the weight."""
        t_fm, y, ok = self.solve(spec, y, ctx, self.t0, self.t0 + 4.0, self.m.lock_cond(spec))
        self.fail(~ok, Status.LOCK_NOT_RELEASED)
        return y, t_fm

    def deck(self, spec, y, ctx, t_fm):
        """Deck roll and tip-off until ramp clear. Returns (y, t_rc, ctx with t_rc, ramp edge at
        ramp clear)."""
        t_rc, y, ok = self.solve(spec, y, ctx, t_fm, t_fm + 8.0, self.m.ramp_clear_cond)
        self.fail(~ok, Status.RAMP_CLEAR_NOT_REACHED)
        ctx = eqx.tree_at(lambda c: c.t_rc_s, ctx, t_rc)
        edge_rc = self.m.edge(t_rc, y, self.cond, self.system, ctx)
        return y, t_rc, ctx, edge_rc

    def reposition(self, deck_spec, stowed_spec, window_spec, y, ctx, t_rc):
        """Backstop: the Kevlar reposition line until the confluence release (before the window
        opens). Returns (y on the released network, t_release)."""
        cond, system = self.cond, self.system
        y = self.m.backstop_layout(deck_spec.network, stowed_spec.network, y, system, cond)
        t_release, y, ok = self.solve(
            stowed_spec,
            y,
            ctx,
            t_rc,
            t_rc + cond.window_s[0] + 0.01,
            self.m.release_cond(stowed_spec),
        )
        self.fail(~ok, Status.CONFLUENCE_NOT_RELEASED)
        y = self.m.release_confluence(stowed_spec.network, window_spec.network, y, system, cond)
        return y, t_release

    def mated_to_window(self, spec, y, ctx, t_rc, t_a):
        """Free mated flight from ``t_a`` until window entry (or window close; or a held command
        frame, Conditions.command_frame, if that comes first); the separation command on its
        avionics frame. Returns (y, _Window)."""
        cond, opt = self.cond, self.sim.static_options
        forced = jnp.isfinite(cond.command_frame)
        n_forced = jnp.where(forced, cond.command_frame, 0.0)
        t_forced = t_rc + n_forced * FRAME_S
        t_close = t_rc + cond.window_s[1] + 0.01
        t_stop = jnp.where(forced, jnp.maximum(jnp.minimum(t_close, t_forced), t_a), t_close)
        t_in, y, hit = self.solve(spec, y, ctx, t_a, t_stop, self.m.window_cond)
        entered = jnp.where(forced, hit, t_in < t_rc + cond.window_s[1] - 1e-9)
        rel = (t_in - t_rc) / FRAME_S
        if opt.quantize_command:
            n_frames = jnp.ceil(jax.lax.stop_gradient(rel) - 1e-7)
            if opt.command_derivative == "frame":
                # the command is the first avionics frame (counted from ramp clear) at or after
                # window entry: exactly t_rc + n F, whose derivative (n fixed) is that of t_rc
                t_cmd = t_rc + n_frames * FRAME_S
            else:
                t_cmd = t_in + jax.lax.stop_gradient(t_rc + n_frames * FRAME_S - t_in)
        else:
            t_cmd = t_in
        # a held frame: the command at exactly that frame (its derivative: that of t_rc)
        t_cmd = jnp.where(forced, jnp.maximum(t_forced, t_in), t_cmd)
        win = _Window(
            t_in=t_in,
            hit=hit,
            forced=forced,
            entered=entered,
            pitch_in_deg=jnp.degrees(self.m.pitch_rad(y, self.cond)),
            q_in_dps=jnp.degrees(self.m.q_rps(y)),
            t_cmd=t_cmd,
        )
        return y, win

    def to_separation(self, spec, y, ctx, win: _Window):
        """Mated from window entry to physical separation (command + lag). Returns (y, t_sep)."""
        t_sep = win.t_cmd + self.cond.separation_lag_s
        _, y, _ = self.solve(spec, y, ctx, win.t_in, t_sep, None)
        return y, t_sep

    def separated(self, spec, y, ctx, t_sep):
        """PTV and CPSS apart, to the hand-over. Returns (y_end, t_end)."""
        y = self.m.separate(y, self.system, self.cond)
        t_end = t_sep + self.system.handover_duration_s
        _, y_end, _ = self.solve(spec, y, ctx, t_sep, t_end, None)
        return y_end, t_end

    def assemble(self, frame_list, grid):
        """Each phase's frames on the output ``grid`` (a frame belongs to the phase whose span
        holds it; frames before the start to the first phase). Returns (channels, valid)."""
        bounds = self.bounds
        out = {}
        owner = jnp.full(grid.shape, -1)
        for i, (a, b) in enumerate(bounds):
            inside = (grid >= a) & (grid < b)
            if i == len(bounds) - 1:
                inside = (grid >= a) & (grid <= b)
            owner = jnp.where(inside, i, owner)
        owner = jnp.where(grid < bounds[0][0], 0, owner)
        for key in frame_list[0].keys():
            extra = frame_list[0][key].shape[1:]
            own = owner.reshape(owner.shape + (1,) * len(extra))
            acc = jnp.zeros(grid.shape + extra)
            for i, fl in enumerate(frame_list):
                acc = acc + jnp.where(own == i, _safe(fl[key]), 0.0)
            out[key] = jnp.where(own >= 0, acc, jnp.nan)
        return out, owner >= 0

    def solution(self, sep_spec, ctx, y_end, edge_rc, t_fm, t_rc, t_release, win, t_sep, t_end):
        """Channels on the grid, recorded events and derived outputs: the :class:`Solution`."""
        ts, loads_ts, cond, system, t0 = self.ts, self.loads_ts, self.cond, self.system, self.t0
        ch, valid = self.assemble(self.frames, ts)
        pre_mask = ts < t0
        ch["x_raw_ft"] = jnp.where(
            pre_mask, ch["x_raw_ft"] + cond.velocity_fps * (ts - t0), ch["x_raw_ft"]
        )
        edge_rc_x = edge_rc[0] + ctx.ac_x0_ft + cond.velocity_fps * (t_rc - t0)
        ch["x_ft"] = ch.pop("x_raw_ft") - edge_rc_x
        if loads_ts is not None:
            ld, _ = self.assemble(self.loadframes, jnp.asarray(loads_ts, dtype=float))
            loads_t = jnp.asarray(loads_ts, dtype=float)
        else:
            ld, loads_t = {}, None

        # recorded events: zero crossings between frames
        in_deck = valid & (ts >= t_fm) & (ts < t_rc)
        t_aft = _crossing(ts, -jnp.where(in_deck, ch["s_aft_ft"], 1.0), in_deck)
        t_cg = _crossing(ts, -jnp.where(in_deck, ch["s_cg_ft"], 1.0), in_deck)
        in_sep = valid & (ts >= t_sep)
        ms = mass_split(system, cond)
        d0 = jnp.sqrt(jnp.sum((ms.ptv_cg_ft - ms.cpss_cg_ft) ** 2))
        t_prog = _crossing(
            ts,
            jnp.where(in_sep, ch["sep_dist_ft"] - d0 - system.programmer_distance_ft, -1.0),
            in_sep,
        )
        mated_after = valid & (ts >= t_rc) & (ts < t_sep)
        min_pitch = jnp.min(jnp.where(mated_after, ch["pitch_deg"], jnp.inf))
        max_q = jnp.max(jnp.where(mated_after, ch["q_dps"], -jnp.inf))
        alpha_cap = jnp.mod(ch["alpha_deg"] + 90.0 + 180.0, 360.0) - 180.0
        # hand-over: PTV state at the end of the simulation
        _, aux_end = self.m.evaluate(
            sep_spec, t_end, y_end, self.params, cond, system, ctx, self.effects
        )
        alpha_end = aux_end["alpha_deg"][0]
        handover_alpha = jnp.abs(jnp.mod(alpha_end + 90.0 + 180.0, 360.0) - 180.0)
        peak = {}
        for name in ("line_load_lbf", "reposition_line_lbf", "sling_lbf"):
            p = jnp.max(jnp.where(valid, ch[name], -jnp.inf))
            if loads_ts is not None and name in ld:  # standard networks probe no line_load_lbf
                p = jnp.maximum(p, jnp.max(jnp.where(jnp.isfinite(ld[name]), ld[name], -jnp.inf)))
            peak["peak_" + name] = p
        finite = jnp.all(jnp.isfinite(jnp.where(valid, ch["pitch_deg"], 0.0)))
        self.fail(~finite, Status.NON_FINITE)
        events = {
            "bag_strip_s": t0,
            "first_motion_s": t_fm,
            "aft_edge_off_s": t_aft,
            "cg_over_edge_s": t_cg,
            "ramp_clear_s": t_rc,
            "confluence_release_s": jnp.asarray(t_release),
            # NaN where a held command frame came before the window was entered
            "window_entry_s": jnp.where(win.forced & ~win.hit, jnp.nan, win.t_in),
            "separation_command_s": win.t_cmd,
            "physical_separation_s": t_sep,
            "programmer_line_stretch_s": t_prog,
            "end_s": t_end,
        }
        outputs = {
            "min_pitch_deg": min_pitch,
            "max_q_dps": max_q,
            "window_entry_pitch_deg": win.pitch_in_deg,
            "window_entry_q_dps": win.q_in_dps,
            "handover_alpha_deg": handover_alpha,
            "handover_pitch_deg": jnp.degrees(self.m.pitch_rad(y_end, self.cond)),
            "handover_q_dps": jnp.degrees(self.m.q_rps(y_end)),
            **peak,
            **self.m.handover_outputs(y_end, aux_end, self.cond),
        }
        ch["alpha_capsule_deg"] = alpha_cap
        if self.effects is not None:  # sensor effects: measured rate = lagged true rate + bias
            q_ok = jnp.where(valid, ch["q_dps"], 0.0)
            ch["q_dps"] = jnp.where(valid, self.effects.measured_q_dps(ts, q_ok), ch["q_dps"])
        return Solution(
            t_s=ts,
            valid=valid,
            channels=ch,
            loads_t_s=loads_t,
            loads=ld,
            events=events,
            outputs=outputs,
            status=self.status,
            window_entered=win.entered,
            steps=self.steps,
        )


def handover_class(alpha_capsule_deg: float) -> str:
    """Paper Sec. VI.A: apex forward (< 90), heat shield forward (90-150), over-rotating (> 150).

    Arguments:
        alpha_capsule_deg: the capsule angle of attack at hand-over, deg (its magnitude is
            classified).

    Returns:
        "apex_forward" (< 90 deg), "heat_shield_forward" (90 to 150 deg) or "over_rotating".
    """
    a = abs(float(alpha_capsule_deg))
    if a < 90.0:
        return "apex_forward"
    if a <= 150.0:
        return "heat_shield_forward"
    return "over_rotating"


@cached_jit(name="simulate")
def _simulate(sim: Simulator, params, cond, ts, loads_ts, effects) -> Solution:
    return sim._run(params, cond, jnp.asarray(ts, dtype=float), loads_ts, effects)
