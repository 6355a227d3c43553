"""One Target (a flight's data on the fit's frame grid), one Problem (the target bound to a
simulator, a pytree), one standardized residual and its forward-mode Jacobian (Evaluation):
what the reconstruction fit and close-the-loop both minimise."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import api
from ..config import Conditions, Params
from ..errors import DataError
from ..exported import cached_jit
from ..io.flight import BET_LATERAL_COLUMNS, LATERAL_SIGMA_LIKE, Flight
from ..model.simulate import FRAME_S, SimOptions, Simulator
from .space import (
    Bounds,
    default_bounds,
    params_from_vector,
    to_physical,
)

#: Fitted BET channels, in residual order (the planar fit's; a 6-DOF target appends the lateral
#: columns its BET has: :data:`LATERAL_CHANNELS`, :attr:`Target.channels`).
CHANNELS = ("pitch_deg", "q_dps", "ax_g", "az_g", "vx_fps", "vz_fps", "line_load_lbf")

#: The optional lateral BET columns a 6-DOF fit uses where the flight has them, in residual
#: order after :data:`CHANNELS` (io.flight.BET_LATERAL_COLUMNS).
LATERAL_CHANNELS = BET_LATERAL_COLUMNS


#: Fitted event times (meta.json names), in residual order. ramp_clear_s is 0 by definition.
EVENTS = (
    "first_motion_s",
    "aft_edge_off_s",
    "cg_over_edge_s",
    "ramp_clear_s",
    "confluence_release_s",
    "separation_command_s",
    "physical_separation_s",
)


#: Fixed padded sizes shared by every flight (one compiled function per configuration).
N_FRAMES_PAD = 768


#: Standardized residual given to a data frame / event the simulation does not reach.
INVALID_PENALTY = 30.0


_TRACES = {"evaluate": 0}


def trace_count() -> int:
    """How many times the residual + Jacobian function has been traced (compiled) so far.

    Returns:
        int: the trace count of :func:`evaluate`'s compiled function in this process.
    """
    return _TRACES["evaluate"]


@dataclass(frozen=True, eq=False)
class Target:
    """What a fit matches: BET-like channels on a fixed padded grid plus event times.

    Arrays are ``(len(channels), N_FRAMES_PAD)`` / ``(len(EVENTS),)``; ``present`` is False where
    a value is missing, outside the window, in the padding, or a channel is not fitted.
    ``channels`` is :data:`CHANNELS` (then, for a 6-DOF target, the lateral columns of its BET).
    """

    test_id: str
    configuration: str
    """"standard" or "backstop_reposition"."""
    line_load_instrumented: bool
    """The flight has a measured extraction-line load (loads.csv)."""
    t_s: np.ndarray
    """(N_FRAMES_PAD,) frame times, s on the flight's t-RC axis (padding continues the frame
    spacing past the last real frame)."""
    n_frames: int
    """Real (unpadded) frames at the start of the grid."""
    values: np.ndarray
    """(C, N_FRAMES_PAD) measured channels in BET units (pitch_deg, q_dps, ax_g, az_g, vx_fps,
    vz_fps earth frame x forward / z down, line_load_lbf), channel order :data:`CHANNELS`."""
    sigma: np.ndarray
    """(C, N_FRAMES_PAD) 1-sigma noise of each value, same units (meta.json; line load: a
    fraction of the reading with a floor)."""
    present: np.ndarray
    """(C, N_FRAMES_PAD) bool: the value enters the fit."""
    event_obs_s: np.ndarray
    """(E,) observed event times, s t-RC, order :data:`EVENTS` (NaN where not observed)."""
    event_sigma_s: np.ndarray
    """(E,) their 1-sigma, s."""
    event_present: np.ndarray
    """(E,) bool: the event time enters the fit."""
    phase_times_s: Mapping[str, float]
    """Observed first_motion_s, ramp_clear_s, physical_separation_s (phase weights)."""
    window_s: tuple[float, float]
    """Fitted time window (s, t-RC)."""
    conditions: Conditions
    """The flight's conditions (Table 1, day-of-flight tables, logic window)."""
    nominal: Params
    """The reference nominal parameters for this flight."""
    bounds: Bounds
    """Physical bounds of the nine parameters (t_inflation_s around the observed bag strip)."""
    synthetic: bool = False
    """Made by :func:`target_from_evaluation` / :func:`synthetic_target` (not measured)."""
    channels: tuple[str, ...] = CHANNELS
    """Channel names of the rows of ``values`` / ``sigma`` / ``present``: :data:`CHANNELS`,
    then on a 6-DOF target the lateral ones (:data:`LATERAL_CHANNELS`) its BET has."""
    dof: int = 3
    """The model the target is for: 3 (planar) or 6 (its conditions carry the aircraft's roll
    and yaw rates; its channels may include lateral ones)."""

    def channel(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(time, values, present) of a channel on the real (unpadded) frames.

        Arguments:
            name: a channel of :attr:`channels`.

        Returns:
            (t_s (n,), values (n,), present (n,)), on the target's real frames.

        Raises:
            ValueError: ``name`` is not one of the target's channels.
        """
        i = self.channels.index(name)
        n = self.n_frames
        return self.t_s[:n], self.values[i, :n], self.present[i, :n]


def _line_load_sigma(reading, fraction, floor_lbf):
    return np.maximum(fraction * np.abs(np.nan_to_num(reading)), floor_lbf)


def target_from_flight(
    flight: Flight | str,
    *,
    stride: int = 1,
    t_range_s: tuple[float, float] | None = None,
    window_end_margin_s: float = 0.2,
    line_load_floor_lbf: float = 100.0,
    event_sigma_s: float = 0.01,
    dof: int = 3,
) -> Target:
    """The fit target of a flight folder: BET channels, meta.json sigmas, observed events.

    ``stride``: every stride-th BET frame; ``t_range_s`` (A, B): only frames with A <= t <= B
    (s, t-RC; the observed event times stay in the target, the simulation still starts at
    first motion). A BET of more than :data:`N_FRAMES_PAD` frames needs one of them.
    ``dof`` 6: the target of a 6-DOF fit: the conditions with the aircraft's roll and yaw rates
    (:func:`cpasjax.api.conditions_from_flight`) and, after :data:`CHANNELS`, the lateral
    columns the BET has (their sigma ``sensors.<column>.sigma``, or the in-plane one of
    :data:`cpasjax.io.flight.LATERAL_SIGMA_LIKE`).

    Arguments:
        flight: a :class:`Flight` or its folder.
        stride: keep every ``stride``-th BET frame (integer >= 1; default 1, all).
        t_range_s: (A, B), s t-RC, A < B: keep only the frames with A <= t <= B; None
            (default): all.
        window_end_margin_s: the fitted window ends this long (s) before meta.json's
            ``end_of_data_s`` (default 0.2); frames after it are not present.
        line_load_floor_lbf: floor of the line-load 1-sigma, lbf (the sigma is meta.json's
            fraction of the reading, at least this).
        event_sigma_s: 1-sigma of every observed event time, s (default 0.01).
        dof: 3 (planar) or 6.

    Returns:
        The :class:`Target` on the :data:`N_FRAMES_PAD` grid (the line load present only on an
        instrumented flight; each event of :data:`EVENTS` present where meta.json gives it).

    Raises:
        DataError: ``dof`` not 3 or 6, ``stride`` < 1, a ``t_range_s`` that is not finite with
            A < B, fewer than 2 or more than :data:`N_FRAMES_PAD` frames selected; or a
            problem in the flight's files (:func:`cpasjax.api.as_flight`).
        FileNotFoundError, NotADirectoryError: as :func:`cpasjax.api.as_flight`.
    """
    if dof not in (3, 6):
        raise DataError("--dof", None, f"is {dof!r}", "3 (planar) or 6")
    fl = api.as_flight(flight)
    bet = fl.bet
    if int(stride) < 1:
        raise DataError("--stride", None, f"is {stride}", "an integer >= 1")
    t_all = np.asarray(bet.time_s, dtype=float)
    keep = np.zeros(t_all.size, dtype=bool)
    keep[:: int(stride)] = True
    if t_range_s is not None:
        a, b = (float(x) for x in t_range_s)
        if not (math.isfinite(a) and math.isfinite(b) and a < b):
            raise DataError("--t-range", None, f"is {a:g},{b:g}", "A,B with A < B (s, t-RC)")
        keep &= (t_all >= a - 1e-9) & (t_all <= b + 1e-9)
    sel = np.flatnonzero(keep)
    t = t_all[sel]
    n = t.size
    if n < 2:
        raise DataError(
            str(fl.path / "bet.csv"),
            "time_s",
            f"{n} frame{'' if n == 1 else 's'} selected (stride {stride}, t-range {t_range_s})",
            "at least 2 frames: a wider --t-range or a smaller --stride",
        )
    if n > N_FRAMES_PAD:
        raise DataError(
            str(fl.path / "bet.csv"),
            "time_s",
            f"{n} frames selected (stride {stride})",
            f"at most {N_FRAMES_PAD} frames: fit every K-th frame (--stride K, "
            f"K >= {-(-t_all.size // N_FRAMES_PAD)}) or a time window (--t-range=A,B)",
        )
    dt = (t[1] - t[0]) if n > 1 else 0.01
    t_pad = np.concatenate([t, t[-1] + dt * np.arange(1, N_FRAMES_PAD - n + 1)])
    ev = fl.events
    t_hi = ev["end_of_data_s"] - window_end_margin_s
    if t_range_s is not None:
        t_hi = min(t_hi, float(t_range_s[1]))
    window = (float(t[0]), float(t_hi))
    in_win = np.zeros(N_FRAMES_PAD, dtype=bool)
    in_win[:n] = t <= t_hi + 1e-9
    channels = CHANNELS
    if dof == 6:
        channels = CHANNELS + tuple(c for c in LATERAL_CHANNELS if c in bet.columns)
    C = len(channels)
    values = np.full((C, N_FRAMES_PAD), np.nan)
    sigma = np.ones((C, N_FRAMES_PAD))
    present = np.zeros((C, N_FRAMES_PAD), dtype=bool)
    for i, name in enumerate(channels):
        v = np.asarray(bet.values[name], dtype=float)[sel]
        m = np.asarray(bet.mask[name], dtype=bool)[sel]
        if name == "line_load_lbf":
            if not fl.line_load_instrumented:
                continue
            frac = float(fl.sensors.get("line_load_lbf_sigma_fraction", 0.01))
            s = _line_load_sigma(v, frac, line_load_floor_lbf)
        else:
            own = fl.sensors.get(name)
            s = np.full(n, float(fl.sensors[LATERAL_SIGMA_LIKE[name]] if own is None else own))
        values[i, :n] = v
        sigma[i, :n] = np.where(s > 0, s, 1.0)
        present[i, :n] = m & in_win[:n] & (s > 0)
    E = len(EVENTS)
    ev_obs = np.zeros(E)
    ev_present = np.zeros(E, dtype=bool)
    for j, name in enumerate(EVENTS):
        if name in ev and np.isfinite(ev[name]):
            ev_obs[j] = ev[name]
            ev_present[j] = True
    # fixed table lengths (config.DENSITY_ROWS, RATE_ROWS)
    cond = api.conditions_from_flight(fl, dof=dof)
    return Target(
        test_id=fl.test_id,
        configuration=fl.configuration,
        line_load_instrumented=bool(fl.line_load_instrumented),
        t_s=t_pad,
        n_frames=n,
        values=values,
        sigma=sigma,
        present=present,
        event_obs_s=ev_obs,
        event_sigma_s=np.full(E, float(event_sigma_s)),
        event_present=ev_present,
        phase_times_s={
            "first_motion_s": float(ev["first_motion_s"]),
            "ramp_clear_s": float(ev["ramp_clear_s"]),
            "physical_separation_s": float(ev["physical_separation_s"]),
        },
        window_s=window,
        conditions=cond,
        nominal=api.nominal_params_for(fl),
        bounds=default_bounds(float(ev["bag_strip_s"])),
        channels=channels,
        dof=dof,
    )


def with_lateral_channels(
    target: Target, channels: Sequence[str] | None = None, sigma: Mapping | None = None
) -> Target:
    """A 6-DOF target with lateral channels that the flight's BET does not have, as a template
    for a synthetic 6-DOF flight (:func:`cpasjax.fit.synthetic_target` fills in the data).

    Arguments:
        target: a target made with ``dof=6`` (:func:`target_from_flight`).
        channels: lateral channels to add (of :data:`LATERAL_CHANNELS`, not already there);
            None: every lateral channel the target lacks.
        sigma: channel -> 1-sigma noise in its unit; default the in-plane channel's of
            :data:`cpasjax.io.flight.LATERAL_SIGMA_LIKE` (frame by frame).

    Returns:
        The target with ``channels`` appended: no data (NaN), present on the frames where
        ``pitch_deg`` is.

    Raises:
        ValueError: a planar target, or a channel that is not lateral, is already there or is
            named twice.
    """
    if target.dof != 6:
        raise ValueError("lateral channels need a 6-DOF target: target_from_flight(..., dof=6)")
    sigma = dict(sigma or {})
    if channels is None:
        channels = [c for c in LATERAL_CHANNELS if c not in target.channels]
    add = list(channels)
    if len(set(add)) != len(add):
        raise ValueError(f"a channel named twice in {add}")
    for c in add:
        if c not in LATERAL_CHANNELS or c in target.channels:
            raise ValueError(
                f"{c!r} is not a lateral channel the target lacks ({', '.join(LATERAL_CHANNELS)})"
            )
    ip = target.channels.index("pitch_deg")
    rows_v, rows_s, rows_p = [], [], []
    for c in add:
        like = target.sigma[target.channels.index(LATERAL_SIGMA_LIKE[c])]
        rows_s.append(np.full_like(like, float(sigma[c])) if c in sigma else like.copy())
        rows_v.append(np.full(target.t_s.shape, np.nan))
        rows_p.append(target.present[ip].copy())
    return dataclasses.replace(
        target,
        channels=tuple(target.channels) + tuple(add),
        values=np.vstack([target.values, *rows_v]),
        sigma=np.vstack([target.sigma, *rows_s]),
        present=np.vstack([target.present, *rows_p]),
    )


class Problem(eqx.Module):
    """Everything the compiled residual reads: the simulator and a :class:`Target`'s data as
    jax arrays (a pytree: another flight of the same configuration and grid size reuses the
    compiled function, :func:`cpasjax.close_loop.bind_target`)."""

    simulator: Simulator
    conditions: Conditions
    t_s: Any
    """(N_FRAMES_PAD,) frame times, s t-RC."""
    values: Any
    """(C, N_FRAMES_PAD) data, BET units (0 where not present)."""
    inv_sigma: Any
    """(C, N_FRAMES_PAD) 1 / sigma, per BET unit (0 where not present)."""
    present: Any
    """(C, N_FRAMES_PAD) bool."""
    event_obs_s: Any
    """(E,) observed event times, s t-RC."""
    event_inv_sigma: Any
    """(E,) 1 / sigma_t, 1/s (0 where not present)."""
    event_present: Any
    """(E,) bool."""
    lo: Any
    """(9,) lower physical bounds of the parameters (PARAM_NAMES order, PARAM_UNITS)."""
    hi: Any
    """(9,) upper physical bounds."""
    channels: tuple[str, ...] = eqx.field(static=True, default=CHANNELS)
    """The target's channel names, residual order (:attr:`Target.channels`)."""

    @property
    def bounds(self) -> Bounds:
        """The parameters' physical bounds (``lo``, ``hi``) as a :class:`Bounds`.

        Returns:
            :class:`Bounds` of (9,) arrays, PARAM_NAMES order, PARAM_UNITS.
        """
        return Bounds(lo=self.lo, hi=self.hi)


def make_problem(target: Target, sim_options: SimOptions) -> Problem:
    """Bind a target to the shared simulator of its configuration (``sim_options``: the
    simulator's options; :func:`cpasjax.fit.make_problem` takes them from FitOptions).

    Arguments:
        target: the :class:`Target`.
        sim_options: the :class:`SimOptions` (its ``dof`` must be the target's).

    Returns:
        The :class:`Problem`: the simulator of :func:`cpasjax.api.make_simulator` for the
        target's configuration and the target's data as jax arrays (values and 1 / sigma 0
        where not present).

    Raises:
        ValueError: ``sim_options.dof`` differs from ``target.dof``.
    """
    if sim_options.dof != target.dof:
        raise ValueError(
            f"the target of {target.test_id} is for dof {target.dof}, the simulator options "
            f"for dof {sim_options.dof}: FitOptions(dof={target.dof}) for this target, or a "
            f"target made with target_from_flight(..., dof={sim_options.dof})"
        )
    sim = api.make_simulator(target.configuration, sim_options)
    f = lambda a: jnp.asarray(a)  # noqa: E731
    return Problem(
        simulator=sim,
        conditions=target.conditions,
        t_s=f(target.t_s),
        values=f(np.where(target.present, target.values, 0.0)),
        inv_sigma=f(np.where(target.present, 1.0 / target.sigma, 0.0)),
        present=f(target.present),
        event_obs_s=f(target.event_obs_s),
        event_inv_sigma=f(np.where(target.event_present, 1.0 / target.event_sigma_s, 0.0)),
        event_present=f(target.event_present),
        lo=f(target.bounds.lo),
        hi=f(target.bounds.hi),
        channels=tuple(target.channels),
    )


class Evaluation(eqx.Module):
    """One residual + Jacobian evaluation (numpy after :func:`evaluate`).

    n_res = C * N_FRAMES_PAD + E: the standardized frame residuals channel-major (channel i,
    frame k at i * N_FRAMES_PAD + k), then the E event residuals (:func:`residual_of_solution`);
    C = len(target.channels) (:data:`CHANNELS`, plus a 6-DOF target's lateral channels).
    """

    e: Any
    """(n_res,) standardized residual (sim - data) / sigma, dimensionless: frames then events
    (INVALID_PENALTY where data exist but the simulation does not reach them; 0 where no data)."""
    jac: Any
    """(n_res, 9) d e / d u, u the unconstrained parameters (:mod:`cpasjax.inference.space`),
    PARAM_NAMES column order."""
    channels: Any
    """(C, N_FRAMES_PAD) simulated channels in BET units (pitch deg, rates deg/s, specific
    forces g in body axes, velocities ft/s in the earth frame x forward / z down, loads lbf),
    the target's channel order; NaN where not valid."""
    valid: Any
    """(N_FRAMES_PAD,) bool: the simulation covers the frame."""
    events: Any
    """(E,) simulated event times, s t-RC, :data:`EVENTS` order (NaN: did not happen)."""
    status: Any
    """() int: 0, or the simulator's failure code (:data:`cpasjax.model.simulate.STATUS`)."""
    steps: Any
    """() int: solver steps taken (accepted and rejected), all phases."""
    frames: Any = None
    """(2,) separation command and window entry, 100 Hz avionics frames after ramp clear
    (:func:`command_frames`; NaN entry: a held command frame came first)."""

    def finite(self) -> bool:
        """Whether the residual and the Jacobian are finite everywhere.

        Returns:
            bool: every entry of ``e`` and ``jac`` is finite (False where either is None: a
            simulation-only evaluation, e.g. :meth:`cpasjax.synthetic.FinerModel.simulate`).
        """
        if self.e is None or self.jac is None:
            return False
        return bool(np.all(np.isfinite(self.e)) and np.all(np.isfinite(self.jac)))


def _residual(u, problem: Problem):
    x = to_physical(u, problem.bounds)
    sol = problem.simulator(params_from_vector(x), problem.conditions, problem.t_s)
    return residual_of_solution(sol, problem)


def residual_of_solution(sol, problem: Problem):
    """The standardized residual of a simulation against ``problem``'s data, and the aux tuple
    of :func:`evaluation_from`. Frames (channel-major, (C * N,)) where the data are present:
    (sim - data) / sigma, INVALID_PENALTY where the simulation is not valid there; then the
    observed events: (t_sim - t_obs) / sigma_t [s / s]. Used by the reconstruction fit and by
    close-the-loop's extended residual alike.

    Arguments:
        sol: the :class:`~cpasjax.model.simulate.Solution` of ``problem.simulator`` on
            ``problem.t_s`` (N = :data:`N_FRAMES_PAD` frames; traced values allowed).
        problem: the :class:`Problem` (data, 1 / sigma, present masks, channel names).

    Returns:
        (res, aux): ``res`` (C * N + E,) the standardized residual (dimensionless; 0 where a
        value or event is not present, INVALID_PENALTY where it is present but the simulation
        has no finite valid value for it); ``aux`` the tuple (res, channels (C, N) simulated,
        valid (N,), events (E,) simulated times s t-RC, status, steps, :func:`command_frames`
        (2,)) that :func:`evaluation_from` takes.
    """
    sim = jnp.stack([sol.channels[c] for c in problem.channels])
    ok = problem.present & sol.valid[None, :] & jnp.isfinite(sim)
    sim0 = jnp.where(ok, sim, 0.0)
    e = jnp.where(
        ok,
        (sim0 - problem.values) * problem.inv_sigma,
        jnp.where(problem.present, INVALID_PENALTY, 0.0),
    )
    ev = jnp.stack([jnp.asarray(sol.events[k], dtype=float) for k in EVENTS])
    ok_ev = problem.event_present & jnp.isfinite(ev)
    ev0 = jnp.where(ok_ev, ev, 0.0)
    e_ev = jnp.where(
        ok_ev,
        (ev0 - problem.event_obs_s) * problem.event_inv_sigma,
        jnp.where(problem.event_present, INVALID_PENALTY, 0.0),
    )
    res = jnp.concatenate([e.reshape(-1), e_ev])
    return res, (res, sim, sol.valid, ev, sol.status, sol.steps, command_frames(sol))


def command_frames(sol):
    """(separation command, window entry) in avionics frames after ramp clear (NaN entry: a
    held command frame came first).

    Arguments:
        sol: a :class:`~cpasjax.model.simulate.Solution` (its ``events``).

    Returns:
        (2,) array: (t_command - t_rc, t_entry - t_rc) / FRAME_S (0.01 s frames; the entry is
        not a whole number in general), gradient stopped.
    """
    rc = sol.events["ramp_clear_s"]
    f = jnp.stack([sol.events["separation_command_s"] - rc, sol.events["window_entry_s"] - rc])
    return jax.lax.stop_gradient(f / FRAME_S)


def evaluation_from(jac, aux) -> Evaluation:
    """An Evaluation from a Jacobian and the aux tuple of a residual function (this module's
    and close-the-loop's: res, channels, valid, events, status, steps, command frames).

    Arguments:
        jac: (n_res, 9) Jacobian of the residual in the unconstrained parameters u.
        aux: the aux tuple (res, channels, valid, events, status, steps, frames), as
            :func:`residual_of_solution` returns it.

    Returns:
        The :class:`Evaluation` (arrays as given: jax arrays inside a transformation).
    """
    res, sim, valid, ev, status, steps, frames = aux
    return Evaluation(
        e=res,
        jac=jac,
        channels=sim,
        valid=valid,
        events=ev,
        status=status,
        steps=steps,
        frames=frames,
    )


@cached_jit(name="fit-evaluate")
def _evaluate(problem: Problem, u):
    _TRACES["evaluate"] += 1
    return evaluation_from(*jax.jacfwd(_residual, has_aux=True)(u, problem))


@cached_jit(name="fit-residual")
def _residual_only(problem: Problem, u):
    return _residual(u, problem)[0]


def residual(problem: Problem, u) -> np.ndarray:
    """The standardized residual alone (primal simulation only; a separate compiled function,
    for derivative-free comparisons).

    Arguments:
        problem: the :class:`Problem`.
        u: (9,) unconstrained parameters, PARAM_NAMES order (physical values
            :func:`~cpasjax.inference.space.to_physical` of them within ``problem.bounds``).

    Returns:
        numpy array (C * N_FRAMES_PAD + E,): the residual of :func:`residual_of_solution`.
    """
    return np.asarray(_residual_only(problem, jnp.asarray(u, dtype=float)))


def evaluate(problem: Problem, u) -> Evaluation:
    """Standardized residual, its Jacobian in ``u`` and the simulation, as numpy (one call).

    Arguments:
        problem: the :class:`Problem`.
        u: (9,) unconstrained parameters, as :func:`residual`.

    Returns:
        The :class:`Evaluation` with numpy arrays (Jacobian by forward mode, (n_res, 9)).
    """
    out = _evaluate(problem, jnp.asarray(u, dtype=float))
    return jax.tree_util.tree_map(np.asarray, out)


def residual_blocks(
    n_rows: int, channels: Sequence[str] | None = None
) -> list[tuple[int, int, str]]:
    """Row blocks of a residual vector: each channel's frames (time order), then the events.

    Arguments:
        n_rows: length of the residual vector (frames channel-major, then :data:`EVENTS`).
        channels: the target's channel names (:attr:`Target.channels`); None: :data:`CHANNELS`.

    Returns:
        list of (start, stop, name): one block per channel, then ``"events"``.

    Raises:
        ValueError: ``n_rows`` is not a whole number of frames per channel plus the events.
    """
    channels = tuple(CHANNELS if channels is None else channels)
    n_ev = len(EVENTS)
    n_t, rest = divmod(n_rows - n_ev, len(channels))
    if rest or n_t < 1:
        raise ValueError(
            f"a residual of {n_rows} rows is not {len(channels)} channels of equal length plus "
            f"{n_ev} events: pass the target's channels ({', '.join(channels)} given)"
        )
    blocks = [(i * n_t, (i + 1) * n_t, c) for i, c in enumerate(channels)]
    return blocks + [(n_rows - n_ev, n_rows, "events")]


def target_from_evaluation(
    target: Target,
    ev: Evaluation,
    *,
    seed: int = 0,
    noise: bool = True,
    line_load_fraction: float = 0.01,
    line_load_floor_lbf: float = 100.0,
) -> Target:
    """``target`` with the simulated channels and events of ``ev`` as its data (the synthetic
    flight of :func:`synthetic_target` and of close_loop.synthetic_with_effect), its phase times
    those of the simulated events.

    Arguments:
        target: the template :class:`Target` (its grid, sigmas and present masks).
        ev: an :class:`Evaluation` (numpy, :func:`evaluate`) of a problem made from ``target``.
        seed: seed of the noise (:func:`add_noise`).
        noise: add Gaussian noise at the sigmas (default True); False: the exact simulation.
        line_load_fraction: line-load 1-sigma as a fraction of the simulated load.
        line_load_floor_lbf: floor of the line-load 1-sigma, lbf.

    Returns:
        The synthetic :class:`Target` (``synthetic`` True): values present where the template's
        are and the simulation is valid and finite (NaN elsewhere, sigma 1 there), events
        present where the template's are and the simulated time is finite.
    """
    sim = np.asarray(ev.channels, dtype=float)
    sigma = target.sigma.copy()
    il = CHANNELS.index("line_load_lbf")
    sigma[il] = _line_load_sigma(sim[il], line_load_fraction, line_load_floor_lbf)
    ok = target.present & np.isfinite(sim) & ev.valid[None, :]
    ev_t = np.asarray(ev.events, dtype=float)
    ev_ok = target.event_present & np.isfinite(ev_t)
    # the phase times (stage weights, JUMP_CHANNELS masks) are those of the synthetic flight:
    # the template's would leave a jump channel unmasked on the synthetic event's frame, a cost
    # discontinuity (measured: ax 0.04 -> 29 sigma at first motion for a 0.002 step in u)
    phase = dict(target.phase_times_s)
    for k in phase:
        if k in EVENTS and np.isfinite(ev_t[EVENTS.index(k)]):
            phase[k] = float(ev_t[EVENTS.index(k)])
    clean = dataclasses.replace(
        target,
        values=np.where(ok, sim, np.nan),
        sigma=np.where(ok, sigma, 1.0),
        present=ok,
        event_obs_s=np.where(ev_ok, ev_t, 0.0),
        event_present=ev_ok,
        phase_times_s=phase,
        synthetic=True,
    )
    return add_noise(clean, seed) if noise else clean


def add_noise(target: Target, seed: int, correlation_s: float = 0.0) -> Target:
    """Gaussian noise at the target's own sigmas on every present value and event.

    ``correlation_s`` > 0: coloured frame noise, a first-order Gauss-Markov process per channel
    (autocorrelation exp(-|dt| / correlation_s), same marginal sigma), the kind of residual that
    model error leaves; 0: white.

    Arguments:
        target: the :class:`Target` (its values, sigmas, present masks and frame times).
        seed: seed of numpy's default random generator.
        correlation_s: correlation time of the frame noise, s (default 0: white).

    Returns:
        A new :class:`Target` with the noisy values (NaN where not present) and event times
        (0 where not present); sigmas and masks unchanged.
    """
    rng = np.random.default_rng(seed)
    z = rng.standard_normal(target.values.shape)
    if correlation_s > 0.0:
        dt = np.diff(target.t_s, prepend=target.t_s[0])
        phi = np.exp(-np.abs(dt) / correlation_s)
        for k in range(1, z.shape[1]):
            z[:, k] = phi[k] * z[:, k - 1] + np.sqrt(1.0 - phi[k] ** 2) * z[:, k]
    vals = target.values + z * target.sigma
    ev = target.event_obs_s + rng.standard_normal(target.event_obs_s.shape) * target.event_sigma_s
    return dataclasses.replace(
        target,
        values=np.where(target.present, vals, np.nan),
        event_obs_s=np.where(target.event_present, ev, 0.0),
    )


def restandardize(ev: Evaluation, old: Target, new: Target) -> Evaluation:
    """``ev`` (an evaluation against ``old``) re-expressed against ``new`` without simulating.

    Only the data may differ (e.g. two :func:`add_noise` realisations): the sigmas and the
    present masks must be the same, so the Jacobian is unchanged. Same formula as the compiled
    residual (penalty where data exist but the simulation is not valid).

    Arguments:
        ev: an :class:`Evaluation` (numpy) against ``old``.
        old: the target ``ev`` was computed against.
        new: the target to re-express it against.

    Returns:
        ``ev`` with ``e`` recomputed against ``new`` (numpy; the Jacobian and the simulation
        unchanged).

    Raises:
        ValueError: the two targets' sigmas or present masks (frames or events) differ.
    """
    same = (
        np.array_equal(old.sigma, new.sigma)
        and np.array_equal(old.present, new.present)
        and np.array_equal(old.event_present, new.event_present)
        and np.array_equal(old.event_sigma_s, new.event_sigma_s)
    )
    if not same:
        raise ValueError("restandardize needs targets with the same sigmas and masks")
    sim = np.asarray(ev.channels, dtype=float)
    ok = new.present & np.asarray(ev.valid, dtype=bool)[None, :] & np.isfinite(sim)
    e = np.where(
        ok,
        (np.where(ok, sim, 0.0) - np.where(new.present, new.values, 0.0)) / new.sigma,
        np.where(new.present, INVALID_PENALTY, 0.0),
    )
    t = np.asarray(ev.events, dtype=float)
    ok_ev = new.event_present & np.isfinite(t)
    e_ev = np.where(
        ok_ev,
        (np.where(ok_ev, t, 0.0) - new.event_obs_s) / new.event_sigma_s,
        np.where(new.event_present, INVALID_PENALTY, 0.0),
    )
    return eqx.tree_at(lambda v: v.e, ev, np.concatenate([e.reshape(-1), e_ev]))
