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
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..config import Conditions, Params, System, mass_split
from ..exported import cached_jit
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

STATUS = {
    0: "ok",
    1: "max_steps reached",
    2: "non-finite state (NaN/inf)",
    3: "lock release never reached (line tension below 0.5 x weight)",
    4: "ramp clear never reached",
    5: "confluence release not reached before the window opened",
    6: "solver failure",
}
WINDOW_NOT_ENTERED = 1  # flag bit in ``window_flag``: command at window close
FRAME_S = 0.01
CHANNELS = (
    "pitch_deg",
    "q_dps",
    "ax_g",
    "az_g",
    "vx_fps",
    "vz_fps",
    "x_ft",
    "alt_ft",
    "line_load_lbf",
)


class SimOptions(eqx.Module):
    """Options of a simulator: one compiled function per distinct value of every field except
    the tolerances ``rtol``, ``atol`` and ``deck_rtol``, which the simulator passes as data (a
    convergence study or a tight reference run reuses the compiled function)."""

    line: str = eqx.field(static=True, default="lumped")
    solver: str = eqx.field(static=True, default="tsit5")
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


class Solution(eqx.Module):
    """Simulation output. Times on the flight t-RC axis (s); channels in BET units.

    ``channels``: the bet.csv columns (state of the mated CG before physical separation, of the
    PTV after), plus ``reposition_line_lbf``, ``sling_lbf`` (per leg), ``alpha_deg`` and
    ``alpha_capsule_deg``, ``cds_ft2``, ``qd`` (wake blend), and the tension of every line segment
    ``ext_segments_lbf`` / ``kev_segments_lbf`` / ``sling_segments_lbf`` (frame x segment, chute or
    EPJD end first); NaN where ``valid`` is False. ``loads``: the three line loads on the optional
    loads grid. ``events``: event times (s, t-RC axis). ``outputs``: derived scalars. ``status``:
    0 or a code of ``STATUS``.
    """

    t_s: Any
    valid: Any
    channels: dict
    loads_t_s: Any
    loads: dict
    events: dict
    outputs: dict
    status: Any
    window_entered: Any
    steps: Any

    def status_message(self) -> str:
        return STATUS.get(int(self.status), "unknown")

    def to_xarray(self):
        """The channels as an xarray Dataset over time_s (and case, for a vmapped batch; segment
        tensions get a segment axis), NaN where not valid, units as attributes; the events,
        outputs and status as attributes (a single run) or case variables (a batch)."""
        from ..results import _need, unit_of_channel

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
        """Drop padding frames appended to the output grids (see ``api.pad_grid``)."""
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
    if name == "kencarp4":
        return diffrax.Kvaerno4()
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


def _backstop_layout(net_old, net_new, y, system, cond):
    """At ramp clear: EPJD at the EFTC, slack Kevlar and sling masses on straight lines."""
    ms = mass_split(system, cond)
    cg = ms.mated_cg_ft[None]

    def pt(p):
        r, v, _ = body_point(y, cg, 0, p)
        return r, v

    r_e, v_e = pt(system.eftc_ft)
    new = {"epjd": (r_e, v_e)}
    kev = [n for n in net_new.node_names if n.startswith("kev")]
    sl = [n for n in net_new.node_names if n.startswith("sling")]
    for names, a, b in (
        (kev, system.eftc_ft, system.confluence_stowed_ft),
        (sl, system.confluence_stowed_ft, system.backstop_attach_ft),
    ):
        for j, name in enumerate(names):
            frac = (j + 1) / (len(names) + 1)
            new[name] = pt(a + frac * (b - a))
    return _remap_nodes(net_old, y, net_new, new)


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
    p = jnp.concatenate([y.node_pos_ft, r_att], 0)
    v = jnp.concatenate([y.node_vel_fps, v_att], 0)
    row = jnp.asarray(net.incidence[seg])
    d = row @ p
    dv = row @ v
    length = jnp.sqrt(jnp.sum(d * d) + 1e-12)
    return length - net.seg_l0_ft[seg], jnp.dot(dv, d) / length


def _lock_cond(spec):
    net = spec.network
    seg = net.probes["extraction_line_lbf"][0]

    def cond_fn(t, y, args, **kw):
        params, cond, system, ctx, _ = args
        from ..physics.lines import segment_tension_lbf

        delta, rate = _segment_delta(net, seg, y, system, cond, 1)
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


def _release_cond(spec):
    net = spec.network
    seg = net.segments_of("kev")[-1]

    def cond_fn(t, y, args, **kw):
        params, cond, system, ctx, _ = args
        delta, _ = _segment_delta(net, seg, y, system, cond, 1)
        return jnp.maximum(delta, t - (ctx.t_rc_s + cond.window_s[0]))

    return cond_fn


def _window_cond(t, y, args, **kw):
    params, cond, system, ctx, _ = args
    th = jnp.degrees(y.body_theta_rad[0])
    q = jnp.degrees(y.body_q_rps[0])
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
        loads = {name: tension[seg] / div for name, (seg, div) in net.probes.items()}
        for name in ("extraction_line_lbf", "reposition_line_lbf", "sling_lbf"):
            loads.setdefault(name, jnp.zeros(()))
        segs = {}
        for line, size in line_sizes.items():
            idx = net.segments_of(line)
            segs[f"{line}_segments_lbf"] = tension[np.asarray(idx)] if idx else jnp.zeros(size)
        ms = mass_split(system, cond)
        edge, e_deck = aux["edge_ft"], aux["e_deck"]
        if spec.n_bodies == 1:
            cg = ms.mated_cg_ft[None]
            r_aft, _, _ = body_point(y, cg, 0, system.aft_corner_ft)
            s_aft = jnp.dot(r_aft - edge, e_deck)
            s_cg = jnp.dot(y.body_pos_ft[0] - edge, e_deck)
            prog = jnp.zeros(())
        else:
            s_aft = s_cg = jnp.zeros(())
            dd = y.body_pos_ft[0] - y.body_pos_ft[1]
            prog = jnp.sqrt(jnp.sum(dd * dd))
        out = {
            "pitch_deg": jnp.degrees(y.body_theta_rad[0]),
            "q_dps": jnp.degrees(y.body_q_rps[0]),
            "ax_g": jnp.dot(sf, ex) / g,
            "az_g": jnp.dot(sf, ez) / g,
            "vx_fps": y.body_vel_fps[0, 0] + cond.velocity_fps,
            "vz_fps": y.body_vel_fps[0, 1],
            "x_raw_ft": y.body_pos_ft[0, 0]
            + ctx.ac_x0_ft
            + cond.velocity_fps * (t - ctx.t_start_s),
            "alt_ft": -(y.body_pos_ft[0, 1] + ctx.ac_z_ft),
            "line_load_lbf": loads["extraction_line_lbf"],
            "reposition_line_lbf": loads["reposition_line_lbf"],
            "sling_lbf": loads["sling_lbf"],
            "alpha_deg": aux["alpha_deg"][0],
            "cds_ft2": aux["cds_ft2"],
            "qd": aux["qd"],
            "s_aft_ft": s_aft,
            "s_cg_ft": s_cg,
            "sep_dist_ft": prog,
            "edge_x_ft": edge[0] + ctx.ac_x0_ft + cond.velocity_fps * (t - ctx.t_start_s),
            **segs,
        }
        return out

    return fn


def _loads_fn(spec, effects):
    net = spec.network

    def fn(t, y, args):
        params, cond, system, ctx, _ = args
        _, aux = evaluate(spec, t, y, params, cond, system, ctx, effects)
        tension = aux["tension_lbf"]
        loads = {name: tension[seg] / div for name, (seg, div) in net.probes.items()}
        for name in ("extraction_line_lbf", "reposition_line_lbf", "sling_lbf"):
            loads.setdefault(name, jnp.zeros(()))
        return loads

    return fn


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


class Simulator(eqx.Module):
    """Planar extraction-separation simulator for one configuration and option set.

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
        opt = SimOptions() if options is None else options
        self.system = system
        self.configuration = configuration
        self.static_options = dataclasses.replace(opt, rtol=0.0, atol=0.0, deck_rtol=0.0)
        self.tolerances = jnp.asarray([opt.rtol, opt.atol, opt.deck_rtol], dtype=float)
        self._phases = self._build_phases()

    @property
    def options(self) -> SimOptions:
        """The options this simulator was made with (outside a transformation)."""
        r, a, d = (float(x) for x in np.asarray(self.tolerances))
        return dataclasses.replace(self.static_options, rtol=r, atol=a, deck_rtol=d)

    def phases(self):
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
        return _simulate(self, params, cond, ts, loads_ts, effects)

    def _run(self, params, cond, ts, loads_ts, effects):
        system, opt = self.system, self.static_options
        rtol, atol, deck_rtol = self.tolerances[0], self.tolerances[1], self.tolerances[2]
        if cond.configuration != self.configuration:
            raise ValueError(
                f"conditions are {cond.configuration!r}, simulator is {self.configuration!r}"
            )
        cond = effective_conditions(cond, effects, system)
        pre, window_spec, sep_spec = self.phases()
        lumped = opt.line == "lumped"
        line_sizes = {
            "ext": system.extraction_line.n_lumped + 1 if lumped else 1,
            "kev": system.kevlar_line.n_lumped + 1 if lumped else 1,
            "sling": system.sling_line.n_lumped + 1 if lumped else 1,
        }
        solver = _solver(opt.solver)
        controller = diffrax.PIDController(rtol=rtol, atol=atol)
        adjoint = _adjoint(opt.adjoint)
        root = optx.Newton(rtol=1e-9, atol=1e-9)
        t0 = params.t_inflation_s
        y, ctx = _initial_state(pre[0].network, system, cond, t0)

        frames, loadframes, bounds = [], [], []
        status = jnp.zeros((), dtype=int)
        steps = jnp.zeros((), dtype=int)

        def solve(spec, y, ctx, ta, tb, event_fn):
            nonlocal status, steps
            ctrl = (
                diffrax.PIDController(rtol=deck_rtol, atol=deck_rtol)
                if spec.kind == "deck"
                else controller
            )
            args = (params, cond, system, ctx, None)
            subs = [
                diffrax.SubSaveAt(ts=jnp.clip(ts, ta, tb), fn=_frame_fn(spec, effects, line_sizes)),
                diffrax.SubSaveAt(t1=True),
            ]
            if loads_ts is not None:
                subs.append(
                    diffrax.SubSaveAt(ts=jnp.clip(loads_ts, ta, tb), fn=_loads_fn(spec, effects))
                )
            event = (
                diffrax.Event(event_fn, root_finder=root, direction=True)
                if event_fn is not None
                else None
            )
            sol = diffrax.diffeqsolve(
                diffrax.ODETerm(lambda t, y, a: evaluate(spec, t, y, *a[:4], effects)[0]),
                solver,
                ta,
                tb,
                None,
                y,
                args,
                saveat=diffrax.SaveAt(subs=subs),
                stepsize_controller=ctrl,
                adjoint=adjoint,
                event=event,
                max_steps=opt.max_steps,
                throw=False,
            )
            res = sol.result
            code = jnp.where(
                res == diffrax.RESULTS.successful,
                0,
                jnp.where(res == diffrax.RESULTS.max_steps_reached, 1, 6),
            )
            if event_fn is not None:
                code = jnp.where(res == diffrax.RESULTS.event_occurred, 0, code)
            status = jnp.where(status == 0, code, status)
            steps = steps + sol.stats["num_steps"]
            t_end = sol.ts[1][-1]
            y_end = jax.tree_util.tree_map(lambda x: x[-1], sol.ys[1])
            triggered = (
                jnp.any(jnp.asarray(jax.tree_util.tree_leaves(sol.event_mask)))
                if event_fn is not None
                else jnp.asarray(True)
            )
            return sol.ys[0], (sol.ys[2] if loads_ts is not None else None), t_end, y_end, triggered

        # phase 0: locked until the EFTC segment tension reaches half the weight
        fr, lf, t_fm, y, ok = solve(pre[0], y, ctx, t0, t0 + 4.0, _lock_cond(pre[0]))
        status = jnp.where((status == 0) & ~ok, 3, status)
        frames.append(fr), loadframes.append(lf), bounds.append((t0, t_fm))
        # phase 1: deck and tip-off until ramp clear
        fr, lf, t_rc, y, ok = solve(pre[1], y, ctx, t_fm, t_fm + 8.0, _ramp_clear_cond)
        status = jnp.where((status == 0) & ~ok, 4, status)
        frames.append(fr), loadframes.append(lf), bounds.append((t_fm, t_rc))
        ctx = eqx.tree_at(lambda c: c.t_rc_s, ctx, t_rc)
        _, edge_rc, _, _, _ = aircraft(t_rc, y, cond, system, ctx, True)
        t_release = jnp.nan
        if self.configuration == "backstop_reposition":
            y = _backstop_layout(pre[1].network, pre[2].network, y, system, cond)
            fr, lf, t_release, y, ok = solve(
                pre[2], y, ctx, t_rc, t_rc + cond.window_s[0] + 0.01, _release_cond(pre[2])
            )
            status = jnp.where((status == 0) & ~ok, 5, status)
            frames.append(fr), loadframes.append(lf), bounds.append((t_rc, t_release))
            y = _release_confluence(pre[2].network, window_spec.network, y, system, cond)
            t_a = t_release
        else:
            t_a = t_rc
        # phase 2: free mated flight until window entry (or window close; or a held command
        # frame, Conditions.command_frame, if that comes first)
        forced = jnp.isfinite(cond.command_frame)
        n_forced = jnp.where(forced, cond.command_frame, 0.0)
        t_forced = t_rc + n_forced * FRAME_S
        t_close = t_rc + cond.window_s[1] + 0.01
        t_stop = jnp.where(forced, jnp.maximum(jnp.minimum(t_close, t_forced), t_a), t_close)
        fr, lf, t_in, y, hit = solve(window_spec, y, ctx, t_a, t_stop, _window_cond)
        frames.append(fr), loadframes.append(lf), bounds.append((t_a, t_in))
        entered = jnp.where(forced, hit, t_in < t_rc + cond.window_s[1] - 1e-9)
        th_in = jnp.degrees(y.body_theta_rad[0])
        q_in = jnp.degrees(y.body_q_rps[0])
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
        t_sep = t_cmd + cond.separation_lag_s
        fr, lf, _, y, _ = solve(window_spec, y, ctx, t_in, t_sep, None)
        frames.append(fr), loadframes.append(lf), bounds.append((t_in, t_sep))
        # phase 3: PTV and CPSS
        y = _separate(y, system, cond)
        t_end = t_sep + system.handover_duration_s
        fr, lf, _, y_end, _ = solve(sep_spec, y, ctx, t_sep, t_end, None)
        frames.append(fr), loadframes.append(lf), bounds.append((t_sep, t_end))

        # ---- assemble frames on the output grid ------------------------------------------------
        def assemble(frame_list, grid, first_pre):
            keys = frame_list[0].keys()
            out = {}
            owner = jnp.full(grid.shape, -1)
            for i, (a, b) in enumerate(bounds):
                inside = (grid >= a) & (grid < b)
                if i == len(bounds) - 1:
                    inside = (grid >= a) & (grid <= b)
                owner = jnp.where(inside, i, owner)
            if first_pre:
                owner = jnp.where(grid < bounds[0][0], 0, owner)
            for key in keys:
                extra = frame_list[0][key].shape[1:]
                own = owner.reshape(owner.shape + (1,) * len(extra))
                acc = jnp.zeros(grid.shape + extra)
                for i, fl in enumerate(frame_list):
                    acc = acc + jnp.where(own == i, _safe(fl[key]), 0.0)
                out[key] = jnp.where(own >= 0, acc, jnp.nan)
            return out, owner >= 0

        ch, valid = assemble(frames, ts, True)
        pre_mask = ts < t0
        ch["x_raw_ft"] = jnp.where(
            pre_mask, ch["x_raw_ft"] + cond.velocity_fps * (ts - t0), ch["x_raw_ft"]
        )
        edge_rc_x = edge_rc[0] + ctx.ac_x0_ft + cond.velocity_fps * (t_rc - t0)
        ch["x_ft"] = ch.pop("x_raw_ft") - edge_rc_x
        if loads_ts is not None:
            ld, _ = assemble(loadframes, jnp.asarray(loads_ts, dtype=float), True)
            loads_t = jnp.asarray(loads_ts, dtype=float)
        else:
            ld, loads_t = {}, None

        # ---- events and derived outputs ---------------------------------------------------------
        in_deck = valid & (ts >= t_fm) & (ts < t_rc)
        t_aft = _crossing(ts, -jnp.where(in_deck, ch["s_aft_ft"], 1.0), in_deck)
        t_cg = _crossing(ts, -jnp.where(in_deck, ch["s_cg_ft"], 1.0), in_deck)
        in_sep = valid & (ts >= t_sep)
        d0 = jnp.sqrt(
            jnp.sum((mass_split(system, cond).ptv_cg_ft - mass_split(system, cond).cpss_cg_ft) ** 2)
        )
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
        ms = mass_split(system, cond)
        _, aux_end = evaluate(sep_spec, t_end, y_end, params, cond, system, ctx, effects)
        alpha_end = aux_end["alpha_deg"][0]
        handover_alpha = jnp.abs(jnp.mod(alpha_end + 90.0 + 180.0, 360.0) - 180.0)
        del ms
        peak = {}
        for name in ("line_load_lbf", "reposition_line_lbf", "sling_lbf"):
            p = jnp.max(jnp.where(valid, ch[name], -jnp.inf))
            if loads_ts is not None and name in ld:  # standard networks probe no line_load_lbf
                p = jnp.maximum(p, jnp.max(jnp.where(jnp.isfinite(ld[name]), ld[name], -jnp.inf)))
            peak["peak_" + name] = p
        finite = jnp.all(jnp.isfinite(jnp.where(valid, ch["pitch_deg"], 0.0)))
        status = jnp.where((status == 0) & ~finite, 2, status)
        events = {
            "bag_strip_s": t0,
            "first_motion_s": t_fm,
            "aft_edge_off_s": t_aft,
            "cg_over_edge_s": t_cg,
            "ramp_clear_s": t_rc,
            "confluence_release_s": jnp.asarray(t_release),
            # NaN where a held command frame came before the window was entered
            "window_entry_s": jnp.where(forced & ~hit, jnp.nan, t_in),
            "separation_command_s": t_cmd,
            "physical_separation_s": t_sep,
            "programmer_line_stretch_s": t_prog,
            "end_s": t_end,
        }
        outputs = {
            "min_pitch_deg": min_pitch,
            "max_q_dps": max_q,
            "window_entry_pitch_deg": th_in,
            "window_entry_q_dps": q_in,
            "handover_alpha_deg": handover_alpha,
            "handover_pitch_deg": jnp.degrees(y_end.body_theta_rad[0]),
            "handover_q_dps": jnp.degrees(y_end.body_q_rps[0]),
            **peak,
        }
        ch["alpha_capsule_deg"] = alpha_cap
        if effects is not None:  # sensor effects: measured rate = lagged true rate + bias
            q_ok = jnp.where(valid, ch["q_dps"], 0.0)
            ch["q_dps"] = jnp.where(valid, effects.measured_q_dps(ts, q_ok), ch["q_dps"])
        return Solution(
            t_s=ts,
            valid=valid,
            channels=ch,
            loads_t_s=loads_t,
            loads=ld,
            events=events,
            outputs=outputs,
            status=status,
            window_entered=entered,
            steps=steps,
        )


def handover_class(alpha_capsule_deg: float) -> str:
    """Paper Sec. VI.A: apex forward (< 90), heat shield forward (90-150), over-rotating (> 150)."""
    a = abs(float(alpha_capsule_deg))
    if a < 90.0:
        return "apex_forward"
    if a <= 150.0:
        return "heat_shield_forward"
    return "over_rotating"


@cached_jit(name="simulate")
def _simulate(sim: Simulator, params, cond, ts, loads_ts, effects) -> Solution:
    return sim._run(params, cond, jnp.asarray(ts, dtype=float), loads_ts, effects)
