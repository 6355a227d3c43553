"""Gradient-based reconstruction fitting of the nine per-flight parameters (GitHub issue 4).

Replaces the hand tuning of paper Sec. II.C / V.B by a staged Levenberg-Marquardt fit with
forward-mode Jacobians through the diffrax simulator, and Gauss-Newton error bars.

Pieces (all pure functions of their inputs; the only state is a trace counter):

* **Bounded reparametrisation** (:class:`Bounds`, :func:`to_physical`, :func:`to_unconstrained`):
  ``x = lo + (hi - lo) * sigmoid(u)`` per parameter, ``u`` unconstrained. Bounds
  (:data:`BOUNDS`): CdS 200-800 ft^2, n 1-12, expopen 0.5-3, Ck 1-2, t_inflation = observed bag
  strip +- 0.5 s, Mated_cmq_wake and Mated_cmq -15..15, D 300-3000 in, KCm_ptv 0.3-2. They bracket
  every nominal and every Table 2 value with a wide margin; Ck >= 1 and n, CdS, D > 0 are
  physical limits, the others are "no engineer would believe a value outside" limits.
* **Target** (:func:`target_from_flight`, :func:`synthetic_target`): BET channels on the flight's
  own 100 Hz grid (optionally every ``stride``-th frame), a fixed time window (first frame to
  ``end_of_data - window_end_margin_s``), per-frame sigmas from meta.json (line load: fraction x
  reading, floored at ``line_load_floor_lbf``), and the observed event times with sigma
  ``event_sigma_s`` (0.01 s = one 100 Hz avionics frame: the separation command is a 100 Hz frame
  and the BET event times are given on that resolution). Everything is padded to fixed sizes
  (:data:`N_FRAMES_PAD` frames; density / pitch-rate tables by prepending points where the
  simulator never looks) so that every flight of a configuration shares ONE compiled function.
* **Residual** (:func:`evaluate`): fixed-size vector ``e`` = (sim - data) / sigma per channel x
  frame (:data:`CHANNELS`), then per event (:data:`EVENTS`); zero where data are missing or
  outside the window, :data:`INVALID_PENALTY` where data exist but the simulation is not valid
  (ended early, NaN) so that losing frames never lowers the cost. No boolean indexing: masks are
  multiplications. Its Jacobian ``de/du`` is ``jax.jacfwd`` through the simulator with
  ``SimOptions(adjoint="forward")``; residual and Jacobian come from the same single compiled call
  (:func:`trace_count` counts its traces). The separation command is on its 100 Hz frame, with the
  exact derivative of the frame-quantised time (``FitOptions.quantize_command``).
* **Weights** (:func:`stage_weights`): per channel x phase x stage multipliers on ``e``; pitch and
  pitch rate are the primary objective (paper VI.G), tip-off pitch motion on the deck counts half;
  channels that jump at a switching event are not fitted within +-40 ms of it
  (:data:`JUMP_CHANNELS`).
* **Staged strategy** (:data:`DEFAULT_STAGES`, after paper II.C): (1) CdS, n, expopen, Ck,
  t_inflation against the on-ramp events, ax, vx and line load; then all nine jointly.
  :data:`PAPER_STAGES` adds the paper's middle step, Mated_cmq_wake, Mated_cmq, D, KCm_ptv
  against pitch / q (+ az) after ramp clear with the inflation held. Each order leads the joint
  stage into a local minimum on some flights (the paper's on CDT311, the other on synthetic
  flights), so both run from the start (:data:`ALTERNATIVE_STAGES`) and the lower end cost is
  kept. The free set is a mask over the full 9-vector: the compiled function never changes.
* **Levenberg-Marquardt** (:func:`levenberg_marquardt`): Marquardt-scaled damping, Nielsen's
  lambda update, a box trust region of +-2 in ``u`` per step, one line of progress per
  iteration; stops with a reason (ftol / xtol / gradient / no further decrease = converged; max
  iterations, non-finite residual, simulator status = not converged).
* **Uncertainty** (:func:`covariance`): ``s^2 (J^T J)^-1`` at the optimum (sandwich form
  ``s^2 A^-1 B A^-1`` for non-uniform weights, which reduces to it for 0/1 weights), ``s^2`` the
  standardized-residual variance, mapped to physical units through the reparametrisation;
  correlation matrix; undetermined parameters flagged.

Typical use::

    import cpasjax as cj
    from cpasjax import fit
    res = fit.fit(cj.load_flight("flights/CDT39"))
    res.values, res.sigmas, res.converged, res.message
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from . import api, inference
from . import params as _params
from .config import PARAM_NAMES, PARAM_UNITS, Params
from .errors import DataError
from .inference import problem as _problem
from .inference.covariance import (  # noqa: F401  (re-exported: fit's public names)
    AT_BOUND_FRACTION,
    CORR_MAX,
    REL_SIGMA_MAX,
    SV_FLAG,
    SV_RTOL,
    covariance,
    covariance_of,
)
from .inference.problem import (  # noqa: F401
    CHANNELS,
    EVENTS,
    INVALID_PENALTY,
    LATERAL_CHANNELS,
    N_FRAMES_PAD,
    Evaluation,
    Problem,
    Target,
    _line_load_sigma,
    add_noise,
    command_frames,
    evaluate,
    evaluation_from,
    residual,
    residual_blocks,
    residual_of_solution,
    restandardize,
    target_from_evaluation,
    target_from_flight,
    trace_count,
    with_lateral_channels,
)
from .inference.space import (  # noqa: F401
    BOUND_EPS,
    BOUNDS,
    PAPER_NAMES,
    Bounds,
    default_bounds,
    dphysical_du,
    params_from_vector,
    params_to_vector,
    to_physical,
    to_unconstrained,
)
from .inference.stats import cost as _cost  # noqa: F401
from .inference.stats import event_time_errors, rms  # noqa: F401
from .io.flight import Flight
from .model.simulate import FRAME_S, STATUS, Simulator

__all__ = [
    "BOUNDS",
    "JOINT_ONLY",
    "add_noise",
    "CHANNELS",
    "LATERAL_CHANNELS",
    "with_lateral_channels",
    "check_problem",
    "AERO_STAGE",
    "DEFAULT_STAGES",
    "INFLATION_STAGE",
    "JOINT_STAGE",
    "PAPER_STAGES",
    "ALTERNATIVE_STAGES",
    "PIPELINE_RTOL",
    "choose_sequence",
    "run_sequences",
    "sequences_to_run",
    "EVENTS",
    "Bounds",
    "Evaluation",
    "FitOptions",
    "FitResult",
    "FrameSearch",
    "Problem",
    "Stage",
    "StageResult",
    "Target",
    "command_frames",
    "cost_profile",
    "evaluation_from",
    "frame_consistent",
    "frame_search",
    "model_form_covariance",
    "model_form_terms",
    "model_form_error_scale",
    "form_residual_change",
    "profile_direction",
    "covariance",
    "default_bounds",
    "default_line",
    "evaluate",
    "fit",
    "levenberg_marquardt",
    "make_problem",
    "params_from_vector",
    "params_to_vector",
    "residual",
    "restandardize",
    "stage_weights",
    "synthetic_target",
    "target_from_flight",
    "to_physical",
    "to_unconstrained",
    "trace_count",
    "with_command_frame",
]

#: Largest believable |d e / d u| (standardized residual per unit of u). Sane fits stay below
#: ~1e5; the massless line on backstop flights gives tangents growing like exp(16 t) to 1e24.
JAC_MAX = 1e10

#: Channel weights (multiply the standardized residual): pitch and rate are primary (VI.G).
CHANNEL_WEIGHTS = {
    "pitch_deg": 1.0,
    "q_dps": 1.0,
    "ax_g": 0.5,
    "az_g": 0.3,
    "vx_fps": 0.3,
    "vz_fps": 0.3,
    "line_load_lbf": 0.5,
    # the lateral channels of a 6-DOF fit as their in-plane counterparts
    "roll_deg": 1.0,
    "yaw_deg": 1.0,
    "p_dps": 1.0,
    "r_dps": 1.0,
    "ay_g": 0.3,
    "vy_fps": 0.3,
}
#: Channels whose weight takes ATTITUDE_PHASE_WEIGHTS (attitudes and body rates).
ATTITUDE_CHANNELS = ("pitch_deg", "q_dps", "roll_deg", "yaw_deg", "p_dps", "r_dps")
#: Phase weights of pitch and pitch rate: tip-off motion on the deck is a lower priority (VI.G).
ATTITUDE_PHASE_WEIGHTS = {"locked": 0.5, "deck": 0.5, "mated": 1.0, "separated": 1.0}
#: Event weights: the command and the physical separation carry the same information (+60 ms).
EVENT_WEIGHTS = {
    "first_motion_s": 1.0,
    "aft_edge_off_s": 1.0,
    "cg_over_edge_s": 1.0,
    "ramp_clear_s": 1.0,
    "confluence_release_s": 1.0,
    "separation_command_s": math.sqrt(0.5),
    "physical_separation_s": math.sqrt(0.5),
}
RAMP_EVENTS = ("first_motion_s", "aft_edge_off_s", "cg_over_edge_s", "ramp_clear_s")
#: Channels that jump at a switching event (lock release; contact off / aero on / EPJD release;
#: mated CG -> PTV CG). Frames within JUMP_MASK_S of the observed event are not fitted in them:
#: the simulated jump moves with the simulated event, and a frame crossing it makes the cost
#: discontinuous (seen as cost jumps of ~2 % for 1e-4 steps on CDT310).
JUMP_CHANNELS = {
    "first_motion_s": ("ax_g", "az_g", "ay_g"),
    "ramp_clear_s": ("ax_g", "az_g", "ay_g", "line_load_lbf"),
    "physical_separation_s": ("ax_g", "az_g", "ay_g", "vx_fps", "vz_fps", "vy_fps"),
}
JUMP_MASK_S = 0.04


# ---------------------------------------------------------------------------------------------
# Parameters and bounds
# ---------------------------------------------------------------------------------------------


def default_line(configuration: str) -> str:
    """Line model the fit uses by default (:func:`cpasjax.api.default_line`, the one rule of
    every command's ``--line auto``: the declared lumped-mass lines).

    Arguments:
        configuration: the flight's configuration ("standard" or "backstop_reposition"); the rule
            is the same for both.

    Returns:
        str: the line model name, "lumped".
    """
    return api.default_line(configuration)


def make_problem(target: Target, options: FitOptions | None = None) -> Problem:
    """Bind a target to the shared simulator of its configuration with ``options``' simulator
    settings (:meth:`FitOptions.sim_options`; default FitOptions()).

    Arguments:
        target: the fit :class:`Target` (data, sigmas, masks, conditions, bounds).
        options: the fit options whose line model, dof, tolerances and command quantisation set up
            the simulator (None: ``FitOptions()``).

    Returns:
        :class:`Problem`: the simulator and the target's data as jax arrays (the argument of
        :func:`evaluate`).

    Raises:
        ValueError: the options' ``dof`` is not the target's, or their ``line`` is not "auto",
            "lumped" or "massless".
    """
    return _problem.make_problem(target, (options or FitOptions()).sim_options())


# ---------------------------------------------------------------------------------------------
# Target: data, sigmas, masks, events (numpy, fixed padded sizes)
# ---------------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------------
# Problem: the single compiled residual + Jacobian function
# ---------------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------------
# Weights and stages
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Stage:
    """One LM stage: its free parameters and the weighting it fits against."""

    name: str
    free: tuple[str, ...]
    weighting: str  # "ramp", "pitch" or "joint"
    ftol: float | None = None
    """Relative cost-reduction tolerance of this stage (None: FitOptions.ftol)."""
    iter_factor: float = 1.0
    """This stage may run iter_factor x FitOptions.max_iter iterations."""
    strict: bool = True
    """Must meet the convergence criteria (False: a preparatory stage that only makes a start)."""


INFLATION_STAGE = Stage(
    "1-inflation",
    ("cds_ft2", "n_fill", "expopen", "ck", "t_inflation_s"),
    "ramp",
    1e-3,
    strict=False,
)
"""Paper II.C's first step: the ramp performance (inflation parameters) against the on-ramp
events, ax, vx and line load; a preparatory stage that stops at the first small gain."""
AERO_STAGE = Stage(
    "2-aero", ("cmq_wake", "cmq", "wake_distance_in", "kcm_ptv"), "pitch", 1e-3, strict=False
)
"""Paper II.C's second step: the pitch-plane aero against pitch / q after ramp clear with the
inflation held. Not in :data:`DEFAULT_STAGES` (see there); in :data:`PAPER_STAGES`."""
# large-residual problem: Gauss-Newton converges only linearly in curved valleys (CDT311)
JOINT_STAGE = Stage("3-joint", PARAM_NAMES, "joint", None, 2.0)
"""All nine parameters against the joint weighting; must meet the convergence criteria."""

#: The inflation stage, then everything jointly. Paper II.C's middle step (the aero with the
#: inflation held, :data:`AERO_STAGE`) is left out: on CDT311 it leads to a local minimum (cost
#: 2,685.9, D 1,700 in) where inflation-then-joint converges at 1,624.6 (D 982 in); on CDT35 the
#: two-stage fit ends lower too (1,444.8 against 1,470.9) and on CDT33/37/39 at the same optimum
#: (docs/development_notes.md, "CDT311: two basins").
DEFAULT_STAGES = (INFLATION_STAGE, JOINT_STAGE)
#: Paper II.C's three steps: ramp performance, pitch motion, then everything together.
PAPER_STAGES = (INFLATION_STAGE, AERO_STAGE, JOINT_STAGE)
JOINT_ONLY = (dataclasses.replace(JOINT_STAGE, name="joint"),)
#: The stage sequences :func:`fit` runs by default after :attr:`FitOptions.stages`, from the same
#: start (sharing its leading stages), keeping the lowest-cost end point. Neither sequence finds
#: the better basin of the pitch-plane cost on every flight: on CDT311 the paper's order stops at
#: D 1,700 in (cost 2,685.9) where inflation-then-joint reaches D 982 in (1,624.6); on three of
#: 20 synthetic coverage flights inflation-then-joint stops at D 1,640-1,890 in (cost 2,900 on
#: case 18) where the paper's order reaches the truth's basin (667, every parameter within 1.8
#: sigma) (docs/development_notes.md, "Two stage sequences").
ALTERNATIVE_STAGES = (PAPER_STAGES,)
PIPELINE_RTOL = 1e-4
"""An alternative stage sequence replaces the first one only when its end cost is lower by more
than this fraction (the same optimum reached twice ends within ~1e-6)."""


@dataclass(frozen=True)
class _StageRun:
    """The state of :func:`fit` after a prefix of a stage sequence."""

    u: np.ndarray
    cur: Any
    stages: tuple = ()
    converged: bool = True
    message: str = "converged"
    notes: tuple[str, ...] = ()
    w: Any = None
    last_free: Any = None
    last_stage: Stage | None = None
    stopped: bool = False


def _run_cost(r: _StageRun, w_joint: np.ndarray) -> float:
    """Joint-weighted cost of a sequence's end point (inf where the simulation failed)."""
    if int(r.cur.status) != 0 or not r.cur.finite():
        return math.inf
    return _cost(r.cur.e, w_joint)


def choose_sequence(costs: Sequence[float]) -> int:
    """Index of the stage sequence to keep from their end costs (inf: failed): the lowest, a
    later one only where it beats the best so far by :data:`PIPELINE_RTOL` of its cost.

    Arguments:
        costs: the joint-weighted end cost of each stage sequence, in run order (inf: the
            sequence failed).

    Returns:
        int: the index into ``costs`` of the sequence kept (0 where no later one beats the first).
    """
    best = 0
    for i, c in enumerate(costs[1:], start=1):
        b = costs[best]
        if c < b * (1.0 - PIPELINE_RTOL) or (math.isinf(b) and c < b):
            best = i
    return best


def _choose_run(runs: Sequence[_StageRun], w_joint: np.ndarray) -> int:
    return choose_sequence([_run_cost(r, w_joint) for r in runs])


def sequences_to_run(
    first: Sequence[Stage], alternatives: Sequence[Sequence[Stage]]
) -> list[tuple[Stage, ...]]:
    """``first``, then each alternative sequence not already in the list.

    Arguments:
        first: the main stage sequence (:attr:`FitOptions.stages`).
        alternatives: further stage sequences (:attr:`FitOptions.alternative_stages`).

    Returns:
        list of tuples of :class:`Stage`: ``first``, then each alternative that differs from every
        sequence before it, in the given order.
    """
    seqs = [tuple(first)]
    for seq in alternatives:
        if tuple(seq) not in seqs:
            seqs.append(tuple(seq))
    return seqs


def run_sequences(
    sequences: Sequence[tuple[Stage, ...]],
    start: Any,
    step: Callable[[Any, Stage], Any],
    say: Callable[[str], None] | None = None,
) -> list[Any]:
    """The end state of each stage sequence run from ``start`` by ``step(state, stage)``; a
    leading run of stages that several sequences share is stepped once.

    Arguments:
        sequences: the stage sequences (:func:`sequences_to_run`).
        start: the state every sequence starts from.
        step: ``step(state, stage)`` -> the state after running ``stage`` from ``state``.
        say: takes a line announcing each sequence, when there is more than one (None: silent).

    Returns:
        list: the end state of each sequence, in the order of ``sequences``.
    """
    memo: dict[tuple[Stage, ...], Any] = {}
    ends = []
    for k, seq in enumerate(sequences):
        if say is not None and len(sequences) > 1:
            say(f"stage sequence {k + 1} of {len(sequences)}: {', '.join(s.name for s in seq)}")
        state = start
        for j, st in enumerate(seq):
            key = seq[: j + 1]
            if key not in memo:
                memo[key] = step(state, st)
            state = memo[key]
        ends.append(state)
    return ends


def _phase_of(target: Target) -> np.ndarray:
    """Phase label per frame from the observed events (fixed, so the residual is fixed)."""
    t = target.t_s
    pt = target.phase_times_s
    ph = np.full(t.shape, "mated", dtype=object)
    ph[t < pt["ramp_clear_s"]] = "deck"
    ph[t < pt["first_motion_s"]] = "locked"
    ph[t >= pt["physical_separation_s"]] = "separated"
    return ph


def stage_weights(target: Target, weighting: str = "joint") -> np.ndarray:
    """Weights multiplying the standardized residual (frames then events) for a stage.

    "joint": :data:`CHANNEL_WEIGHTS` per channel (attitudes and body rates times the
    :data:`ATTITUDE_PHASE_WEIGHTS` of each frame's phase) and :data:`EVENT_WEIGHTS`; "ramp": ax
    (1), vx (0.5) and line load (1) before the observed ramp clear, and the on-ramp events
    (:data:`RAMP_EVENTS`); "pitch": pitch and q (1) and az (its channel weight) from the observed
    ramp clear on, and the confluence release, separation command and physical separation. In
    every weighting the :data:`JUMP_CHANNELS` frames within :data:`JUMP_MASK_S` of their observed
    event and the entries not present get 0.

    Arguments:
        target: the fit :class:`Target` (its channels, frame times, phase times, present masks).
        weighting: "joint", "ramp" or "pitch" (:attr:`Stage.weighting`).

    Returns:
        numpy array (len(target.channels) * N_FRAMES_PAD + len(EVENTS),): the weights in residual
        order (frames channel-major, then the events; :class:`Evaluation`).

    Raises:
        ValueError: ``weighting`` is not "ramp", "pitch" or "joint".
    """
    C, N, E = len(target.channels), t_len(target), len(EVENTS)
    ph = _phase_of(target)
    w = np.zeros((C, N))
    we = np.zeros(E)
    after_rc = target.t_s >= target.phase_times_s["ramp_clear_s"]
    on_ramp = ~after_rc
    ci = {c: i for i, c in enumerate(target.channels)}
    if weighting == "joint":
        for c, i in ci.items():
            w[i] = CHANNEL_WEIGHTS[c]
        att = np.array([ATTITUDE_PHASE_WEIGHTS[p] for p in ph])
        for c in ATTITUDE_CHANNELS:
            if c in ci:
                w[ci[c]] *= att
        we[:] = [EVENT_WEIGHTS[k] for k in EVENTS]
    elif weighting == "ramp":
        w[ci["ax_g"]] = np.where(on_ramp, 1.0, 0.0)
        w[ci["vx_fps"]] = np.where(on_ramp, 0.5, 0.0)
        w[ci["line_load_lbf"]] = np.where(on_ramp, 1.0, 0.0)
        for k in RAMP_EVENTS:
            we[EVENTS.index(k)] = EVENT_WEIGHTS[k]
    elif weighting == "pitch":
        w[ci["pitch_deg"]] = np.where(after_rc, 1.0, 0.0)
        w[ci["q_dps"]] = np.where(after_rc, 1.0, 0.0)
        w[ci["az_g"]] = np.where(after_rc, CHANNEL_WEIGHTS["az_g"], 0.0)
        for k in ("confluence_release_s", "separation_command_s", "physical_separation_s"):
            we[EVENTS.index(k)] = EVENT_WEIGHTS[k]
    else:
        raise ValueError(f"unknown weighting {weighting!r}; expected ramp, pitch or joint")
    for event, channels in JUMP_CHANNELS.items():
        near = np.abs(target.t_s - target.phase_times_s[event]) <= JUMP_MASK_S + 1e-9
        for c in channels:
            if c in ci:
                w[ci[c], near] = 0.0
    w = np.where(target.present, w, 0.0)
    we = np.where(target.event_present, we, 0.0)
    return np.concatenate([w.reshape(-1), we])


def t_len(target: Target) -> int:
    """Number of frames of the target's (padded) grid.

    Arguments:
        target: the fit :class:`Target`.

    Returns:
        int: the length of ``target.t_s`` (:data:`N_FRAMES_PAD` for a target of
        :func:`target_from_flight`).
    """
    return int(target.t_s.shape[0])


# ---------------------------------------------------------------------------------------------
# Levenberg-Marquardt
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FitOptions:
    """Options of :func:`fit` (plain data; the simulator options derive from them)."""

    line: str = "lumped"
    dof: int = 3
    """The body model: 3 the planar one (the default for pitch-plane BETs), 6 the 6-DOF one
    (its target has the lateral BET columns where the flight has them; no effects)."""
    max_iter: int = 25
    """Maximum LM iterations per stage (times the stage's iter_factor: 2 for the joint stage)."""
    ftol: float = 1e-5
    """A step that lowers the cost by less than ftol x cost is a stall (preparatory stages stop
    at the first; the final stage after ``stall_iters`` in a row, not converged)."""
    gradient_sigma: float = 0.1
    """Converged needs max_i |g_i| / (sqrt(A_ii) s) <= this (:mod:`cpasjax.inference.lm`)."""
    step_sigma: float = 0.25
    """Converged needs the remaining Gauss-Newton step <= this many white sigmas (see
    :class:`cpasjax.inference.Tolerances`)."""
    stall_iters: int = 3
    lambda0: float = 0.1
    max_step_u: float = 2.0
    """Largest change of any unconstrained parameter in one step (the linear model of the
    sigmoid reparametrisation is poor beyond that; matters from starts near a bound)."""
    lambda_max: float = 1e8
    rtol: float | None = None
    atol: float | None = None
    """Solver tolerances (None: the SimOptions defaults, 1e-6, with the deck phase at its
    deck_rtol 1e-9). Forward tangents are not error-controlled: the stiff ramp contact needs the
    tight deck tolerance for sensitivities that match finite differences (checked on CDT39:
    <= 1 % on pitch, q, ax, line load and the event times); tighter global tolerances gain
    nothing measurable."""
    quantize_command: bool = True
    """The separation command on its 100 Hz avionics frame, as the declared model has it, with
    the exact derivative (``SimOptions.command_derivative="frame"``: the frame index held, so the
    command moves with the ramp-clear time the frames count from). The continuous command (False)
    was the default before: it shifts the separation by 0-10 ms, and on a synthetic CDT39 made
    with the quantised command that alone biased Mated_cmq by -12 and KCm_ptv by -6 of their
    sigmas (linearised model-error cost 1421 -> 157 with the quantised command). The
    straight-through derivative (the continuous window-entry time's) is wrong while the command
    stays on its frame (~20 % on CDT39 for cmq_wake, cmq, D); it is not used."""
    frame_search: int = 2
    """After the last stage, refit with the separation command held at up to this many frames
    before and after the converged one (:func:`frame_search`); 0 turns the search off. The cost
    is piecewise smooth in the parameters (the command is the first frame at or after window
    entry), so a fit stays in its start's frame: on a synthetic CDT39 + tip-off flight it
    converged one frame early, 43 chi2 above the truth's cost, KCm_ptv at -5 sigma."""
    stages: tuple[Stage, ...] = DEFAULT_STAGES
    alternative_stages: tuple[tuple[Stage, ...], ...] = ALTERNATIVE_STAGES
    """Further stage sequences run from the same start after ``stages`` (each stage prefix they
    share is run once); the end point with the lowest joint-weighted cost is the result (an
    alternative must be lower by :data:`PIPELINE_RTOL` of the cost), the others are reported
    in ``FitResult.stage_sequences``. ``()``: ``stages`` only."""
    start_search: bool = True
    """Without a given start: start from the lowest-cost of the reference nominal and the
    nominal with each Table 2 aero row (:func:`search_start`; one evaluation each)."""
    model_form: bool = True
    """Add the model-form covariance (:func:`model_form_covariance`: the declared model's
    modelling choices the data cannot fix, propagated into the parameters) to ``sigma``."""
    model_form_weights: bool = False
    """With ``model_form``: after the stage sequences, weight every residual entry by 1 / a,
    a = sqrt(1 + the model-form terms' output spread^2) at the end point
    (:func:`model_form_error_scale`), refit the last stage from there, and take the
    uncertainty with that noise model. Off by default: on the coverage study's seed-0 flights
    it took the 35k-ft template from 81 % to 89 % of |z| <= 2 (the contact ringing after first
    motion no longer pulls the inflation parameters), but it shrinks the 35k-ft inflation
    sigmas 3-10x, and on three fresh seed-1 flights it gave 59 % against 81 % and more |z|
    above 4 (README "Model-form weights")."""
    verbose: bool = True
    progress_bar: bool = False
    """A progress bar over each stage's LM iterations on a terminal's stderr (the CLI's)."""
    log: Callable[[str], None] | None = None
    """Where progress goes (default print; the CLI: the ``cpasjax`` logger on stderr)."""
    log_detail: Callable[[str], None] | None = None
    """Where per-iteration lines go (default ``log``; the CLI: the logger's debug level, ``-v``)."""

    def sim_options(self):
        """The simulator options of the fit: ``line``, forward-mode sensitivities, the quantised
        command with its exact ("frame") derivative, and ``rtol`` / ``atol`` where set.

        Raises:
            ValueError: ``line`` is not "auto", "lumped" or "massless".
        """
        tol = {k: v for k, v in (("rtol", self.rtol), ("atol", self.atol)) if v is not None}
        return api.sim_options(
            self.line,
            dof=self.dof,
            adjoint="forward",
            quantize_command=self.quantize_command,
            command_derivative="frame",
            **tol,
        )

    def say(self, msg: str) -> None:
        """Report a progress line to ``log`` (default print), when ``verbose``.

        Arguments:
            msg: the line.
        """
        if self.verbose:
            (self.log or print)(msg)

    def say_detail(self, msg: str) -> None:
        """Report a per-iteration line to ``log_detail`` (default ``log``, then print), when
        ``verbose``.

        Arguments:
            msg: the line.
        """
        if self.verbose:
            (self.log_detail or self.log or print)(msg)

    def tolerances(self, ftol: float | None = None) -> inference.Tolerances:
        """The LM's stopping and convergence tolerances from these options.

        Arguments:
            ftol: the stall threshold (relative cost decrease) to use instead of ``self.ftol``.

        Returns:
            :class:`cpasjax.inference.Tolerances` with gradient_sigma, step_sigma, ftol,
            stall_iters, lambda0 and lambda_max (its other fields at their defaults).
        """
        return inference.Tolerances(
            gradient_sigma=self.gradient_sigma,
            step_sigma=self.step_sigma,
            ftol=self.ftol if ftol is None else ftol,
            stall_iters=self.stall_iters,
            lambda0=self.lambda0,
            lambda_max=self.lambda_max,
        )


@dataclass
class StageResult:
    """One LM stage of the staged fit: its free parameters, iterations and evaluations, cost at
    start and end, convergence (scaled gradient, Gauss-Newton step in sigma) and what stopped it."""

    name: str
    free: tuple[str, ...]
    iterations: int
    evaluations: int
    cost_start: float
    cost_end: float
    converged: bool
    message: str
    wall_s: float
    gn_step_sigma: float | None = None
    """Size of the remaining Gauss-Newton step at the end point, max over the free parameters of
    |step| / sigma_white (u-space): how far from the least-squares optimum the stage stopped, in
    units of the parameters' own (white, i.e. smallest) uncertainty. None if not computable."""
    scaled_gradient: float | None = None
    """max_i |g_i| / (sqrt(A_ii) s) at the end point (see :mod:`cpasjax.inference.lm`)."""
    stopped_by: str = ""
    """What ended the stage: criteria, stall, no decrease, max iterations, failure."""
    strict: bool = True
    """Whether the stage had to meet the convergence criteria (False: a preparatory stage)."""
    tolerances: dict = field(default_factory=dict)
    """gradient_sigma and step_sigma the criteria were held to."""

    def to_dict(self) -> dict:
        """Every field as a plain dict (``free`` as a list), for fit.json."""
        return dataclasses.asdict(self) | {"free": list(self.free)}


def levenberg_marquardt(
    fun: Callable[[np.ndarray], Evaluation],
    u0: np.ndarray,
    free: np.ndarray,
    w: np.ndarray,
    options: FitOptions,
    *,
    name: str = "lm",
    start: Evaluation | None = None,
    ftol: float | None = None,
    max_iter: int | None = None,
    strict: bool = True,
) -> tuple[np.ndarray, Evaluation, StageResult]:
    """Minimise 0.5 ||w * e(u)||^2 over the ``free`` (bool mask) entries of ``u`` with the
    project's one Levenberg-Marquardt (:func:`cpasjax.inference.minimize`; ``strict``: converged
    only when the scaled gradient and the remaining Gauss-Newton step are below
    ``options.gradient_sigma`` / ``options.step_sigma``).

    ``fun(u)`` returns residual and Jacobian together. Each step is capped at
    ``options.max_step_u`` per coordinate. An evaluation with a simulator status other than 0, a
    non-finite residual or Jacobian, or a Jacobian entry above :data:`JAC_MAX` is unusable: a
    trial there is rejected, a start there ends the stage.

    Arguments:
        fun: ``fun(u)`` -> the :class:`Evaluation` at the (9,) unconstrained parameters ``u``,
            PARAM_NAMES order (e.g. :func:`evaluate` of a problem).
        u0: (9,) the start, unconstrained coordinates of all nine parameters.
        free: (9,) bool, the parameters moved (the others stay at ``u0``).
        w: (n_res,) weights of the standardized residual (:func:`stage_weights`).
        options: the fit options (tolerances, step cap, lambda, progress output).
        name: the stage's label in the progress lines and the StageResult.
        start: the evaluation already made at ``u0`` (None: ``fun(u0)`` is called).
        ftol: the stall threshold, relative cost decrease (None: ``options.ftol``).
        max_iter: most iterations (None: ``options.max_iter``).
        strict: hold the end point to the convergence criteria (False: a preparatory stage that
            stops at the first stall).

    Returns:
        (u, ev, sr): ``u`` (9,) the end point, unconstrained (the fixed entries as in ``u0``);
        ``ev`` the :class:`Evaluation` at ``u``; ``sr`` the :class:`StageResult` (costs,
        iterations, evaluations, convergence, what stopped it).
    """
    ftol = options.ftol if ftol is None else ftol
    max_iter = options.max_iter if max_iter is None else max_iter
    idx = np.flatnonzero(free)
    u_full = np.asarray(u0, dtype=float).copy()

    def embed(z):
        u = u_full.copy()
        u[idx] = z
        return u

    def bad(ev: Evaluation) -> str | None:
        if int(ev.status) != 0:
            return f"simulator status {int(ev.status)}: {STATUS.get(int(ev.status), 'unknown')}"
        if not ev.finite():
            return "non-finite residual or Jacobian"
        jmax = float(np.max(np.abs(ev.jac)))
        if jmax > JAC_MAX:
            return (
                f"Jacobian blow-up (max |de/du| = {jmax:.1e} > {JAC_MAX:.0e}): unstable forward "
                "sensitivities"
                + (
                    " (massless line on a backstop flight: use the lumped line)"
                    if options.line == "massless"
                    else ""
                )
            )
        return None

    out = inference.minimize(
        lambda z: fun(embed(z)),
        u_full[idx],
        w,
        jac_of=lambda ev: ev.jac[:, idx],
        bad=bad,
        step_cap=options.max_step_u,
        tol=options.tolerances(ftol),
        max_iter=max_iter,
        strict=strict,
        start=start,
        name=name,
        say=options.say_detail if options.verbose else None,
        bar=f"  stage {name}" if options.progress_bar and options.verbose else None,
    )
    sr = StageResult(
        name,
        tuple(PARAM_NAMES[i] for i in idx),
        out.iterations,
        out.evaluations,
        out.cost_start,
        out.cost,
        out.converged,
        out.message,
        out.wall_s,
        out.criteria.get("gn_step_sigma"),
        out.criteria.get("scaled_gradient"),
        out.stopped_by,
        strict,
        {"gradient_sigma": options.gradient_sigma, "step_sigma": options.step_sigma},
    )
    return embed(out.z), out.ev, sr


# ---------------------------------------------------------------------------------------------
# Uncertainty
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelForm:
    """A modelling choice of the declared model that the flight data cannot fix, and its
    1-sigma alternatives (``cj.variant_system`` keyword arguments, ``line`` for the line model).

    ``central``: two alternatives at -1 and +1 sigma, the sensitivity their half difference;
    ``one_sided``: one alternative whose difference to the model is taken as 1 sigma."""

    name: str
    description: str
    alternatives: tuple[dict, ...]
    kind: str = "central"


#: The penalty-contact constants are numerical choices (MODEL.md gives one value, no data), held
#: to a factor 2 at 1 sigma; the line discretisation's error is taken as the difference to twice
#: the lumped masses (the error of n masses is about the n -> 2n difference for a first-order
#: convergent discretisation); a massless-line fit carries the difference to the declared
#: lumped line.
MODEL_FORMS = (
    ModelForm(
        "contact_stiffness",
        "ramp contact stiffness, known to a factor 2 (1 sigma)",
        ({"contact_stiffness_factor": 0.5}, {"contact_stiffness_factor": 2.0}),
    ),
    ModelForm(
        "contact_damping",
        "ramp contact damping, known to a factor 2 (1 sigma)",
        ({"contact_damping_factor": 0.5}, {"contact_damping_factor": 2.0}),
    ),
    ModelForm(
        "line_discretisation",
        "lumped masses per line: the change with twice as many taken as 1 sigma",
        ({"line_nodes_factor": 2},),
        "one_sided",
    ),
)
MASSLESS_FORM = ModelForm(
    "line_model",
    "massless single-link line vs the declared lumped-mass line, the difference as 1 sigma",
    ({"line": "lumped"},),
    "one_sided",
)


def model_forms_for(line: str) -> tuple[ModelForm, ...]:
    """The model-form terms of a fit with this line model.

    Arguments:
        line: the fit's line model, "lumped" or "massless".

    Returns:
        tuple of :class:`ModelForm`: :data:`MODEL_FORMS` for "lumped"; for any other value the two
        contact terms and :data:`MASSLESS_FORM` (the difference to the lumped line).
    """
    if line == "lumped":
        return MODEL_FORMS
    return (MODEL_FORMS[0], MODEL_FORMS[1], MASSLESS_FORM)


def variant_problem(problem: Problem, alt: dict) -> tuple[Problem, bool]:
    """``problem`` with its simulator's model replaced by the alternative ``alt`` (a
    :class:`ModelForm` alternative); also whether the state layout (so the compiled function) is
    unchanged.

    Arguments:
        problem: the fit's :class:`Problem`.
        alt: one alternative of a :class:`ModelForm`: :func:`cpasjax.api.variant_system` keyword
            arguments (``line_nodes_factor``, ``contact_stiffness_factor``,
            ``contact_damping_factor``) and/or ``line`` (a line model name).

    Returns:
        (problem, same_layout): the problem with a new simulator of the alternative model (a
        changed line model gets at least 65,536 solver steps), and True where neither ``line``
        changes nor ``line_nodes_factor`` is given (the fit's compiled function serves it).

    Raises:
        ValueError: a factor out of range (:func:`cpasjax.api.variant_system`).
    """
    alt = dict(alt)
    base = problem.simulator
    line = alt.pop("line", base.options.line)
    system = api.variant_system(base.system, **alt) if alt else base.system
    same_layout = line == base.options.line and "line_nodes_factor" not in alt
    opts = base.options
    if line != opts.line:
        opts = dataclasses.replace(opts, line=line, max_steps=max(opts.max_steps, 65536))
    sim = Simulator(system, base.configuration, opts)
    return eqx.tree_at(lambda p: p.simulator, problem, sim), same_layout


def _variant_residual(problem: Problem, alt: dict, u) -> np.ndarray:
    """Standardized residual at ``u`` of the model with the alternative ``alt``: the fit's own
    compiled function when the state layout is unchanged, else the residual-only one."""
    pv, same_layout = variant_problem(problem, alt)
    if same_layout:
        return np.asarray(evaluate(pv, u).e)
    return residual(pv, u)


def form_residual_change(
    form: ModelForm, residual_with: Callable[[dict], np.ndarray], e0: np.ndarray
) -> np.ndarray:
    """The standardized residual's change when ``form`` is moved by 1 sigma (half the
    difference of a central pair; the one alternative minus the model for a one-sided term).

    Arguments:
        form: the model-form term.
        residual_with: the standardized residual of the model with an alternative, at the point.
        e0: the model's standardized residual at the same point.

    Returns:
        (n_res,) the change, in sensor sigmas (NaN where an alternative did not solve).
    """
    es = [np.asarray(residual_with(a)) for a in form.alternatives]
    return 0.5 * (es[1] - es[0]) if form.kind == "central" else es[0] - e0


def model_form_error_scale(
    residual_with: Callable[[dict], np.ndarray],
    e0: np.ndarray,
    forms: Sequence[ModelForm],
    channels: Sequence[str] | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Per residual entry, how much larger than the sensor noise the residual's standard
    deviation is once the model-form terms' output spread is counted: a = sqrt(1 + sum_f de_f^2),
    de_f the standardized residual's change when term f moves by 1 sigma
    (:func:`form_residual_change`). A fit weighted by w / a ("model-form weights") no longer
    lets frames where the declared model's numerical choices (contact constants, line masses)
    decide the output by tens of sigmas - the contact ringing sampled just after first motion
    is the case in point - pull the parameters; with a 1-sigma change of the output there,
    such a frame counts as a frame with noise sqrt(2) sigma.

    Arguments:
        residual_with: the standardized residual of the model with an alternative, at the point.
        e0: (n_res,) the model's standardized residual at the point.
        forms: the model-form terms (:func:`model_forms_for`).
        channels: the target's channel names (the residual's blocks); None: :data:`CHANNELS`.

    Returns:
        (a, doc): ``a`` (n_res,) >= 1 (1 where an alternative did not solve); ``doc``: per
        term whether it solved, and per channel the mean and minimum of 1 / a over its entries.
    """
    spread2 = np.zeros(np.shape(e0))
    solved = {}
    for f in forms:
        de = form_residual_change(f, residual_with, e0)
        solved[f.name] = bool(np.all(np.isfinite(de[np.isfinite(e0)])))
        spread2 += np.nan_to_num(de, nan=0.0, posinf=0.0, neginf=0.0) ** 2
    a = np.sqrt(1.0 + spread2)
    per = {}
    for lo, hi, name in residual_blocks(a.size, channels):
        f = 1.0 / a[lo:hi]
        per[name] = {"mean_weight_factor": float(f.mean()), "min_weight_factor": float(f.min())}
    return a, {"terms_solved": solved, "channels": per}


def consider_shift(J: np.ndarray, dr: np.ndarray, Ainv: np.ndarray | None = None) -> np.ndarray:
    """First-order change of the least-squares estimate when the weighted residual changes by
    ``dr`` at fixed parameters (J: weighted Jacobian): -(J'J)^-1 J' dr.

    Arguments:
        J: (n, p) the weighted Jacobian of the residual in the fit's coordinates.
        dr: (n,) the change of the weighted residual.
        Ainv: (p, p) (J'J)^-1 where already computed (None: the pseudo-inverse, rcond 1e-12).

    Returns:
        numpy array (p,): the shift of the estimate, in the coordinates of ``J``'s columns.
    """
    if Ainv is None:
        Ainv = np.linalg.pinv(J.T @ J, rcond=1e-12)
    return -(Ainv @ (J.T @ dr))


def model_form_covariance(
    problem: Problem,
    ev: Evaluation,
    u: np.ndarray,
    free: np.ndarray,
    w: np.ndarray,
    bounds: Bounds,
    forms: Sequence[ModelForm],
) -> dict[str, Any]:
    """The parameter shift each model-form choice causes at 1 sigma, to first order (the
    least-squares projection of the residual change onto the Jacobian: dx = -(J'J)^-1 J' w de),
    and their sum of outer products, the covariance to add to the data's (a "consider"
    covariance). One evaluation per alternative at the fit's end point.

    Arguments:
        problem: the fit's :class:`Problem`.
        ev: the :class:`Evaluation` at ``u`` (``e`` (n_res,), ``jac`` (n_res, 9) d e / d u).
        u: (9,) the end point, unconstrained coordinates, PARAM_NAMES order.
        free: (9,) bool, the fitted parameters.
        w: (n_res,) the fit's weights of the residual.
        bounds: the physical bounds of the reparametrisation.
        forms: the model-form terms (:func:`model_forms_for`).

    Returns:
        dict as :func:`model_form_terms` over the free parameters: ``names``, ``cov`` (p, p) in
        physical units (PARAM_UNITS products) and ``terms``.
    """
    idx = np.flatnonzero(free)
    return model_form_terms(
        lambda alt: _variant_residual(problem, alt, u),
        np.asarray(ev.e),
        w[:, None] * np.asarray(ev.jac)[:, idx],
        w,
        dphysical_du(u, bounds)[idx],
        [PARAM_NAMES[i] for i in idx],
        forms,
    )


def model_form_terms(
    residual_with: Callable[[dict], np.ndarray],
    e0: np.ndarray,
    J: np.ndarray,
    w: np.ndarray,
    dx_dz: np.ndarray,
    names: Sequence[str],
    forms: Sequence[ModelForm],
) -> dict[str, Any]:
    """:func:`model_form_covariance` for any coordinates z of a fit: ``residual_with(alt)`` the
    standardized residual of the alternative model at the end point, ``J`` the weighted
    Jacobian in z, ``dx_dz`` the physical scale of each coordinate.

    Arguments:
        residual_with: ``residual_with(alt)`` -> (n_res,) the standardized residual of the model
            with the alternative ``alt`` at the end point.
        e0: (n_res,) the model's standardized residual at the end point.
        J: (n_res, p) the weighted Jacobian d(w e)/dz.
        w: (n_res,) the fit's weights of the residual.
        dx_dz: (p,) d x / d z of each coordinate (physical unit per unit of z).
        names: (p,) the coordinates' names.
        forms: the model-form terms.

    Returns:
        dict: ``names`` (list), ``cov`` (p, p) the sum of the outer products of the 1-sigma
        physical shifts, and ``terms``: per term its ``description`` and ``shift_at_1_sigma``
        (name -> float, physical units) or, where a residual change is not finite everywhere (an
        alternative did not solve), ``error`` (the term left out of ``cov``).
    """
    Ainv = np.linalg.pinv(J.T @ J, rcond=1e-12)
    cov = np.zeros((len(names), len(names)))
    terms = {}
    for f in forms:
        de = form_residual_change(f, residual_with, e0)
        if not np.all(np.isfinite(de)):
            terms[f.name] = {"description": f.description, "error": "alternative did not solve"}
            continue
        dx = consider_shift(J, w * de, Ainv) * dx_dz
        cov += np.outer(dx, dx)
        terms[f.name] = {
            "description": f.description,
            "shift_at_1_sigma": {k: float(dx[j]) for j, k in enumerate(names)},
        }
    return {"names": list(names), "cov": cov, "terms": terms}


def with_model_form(cov: dict[str, Any], mf: dict[str, Any]) -> dict[str, Any]:
    """``cov`` (from :func:`covariance`) with the model-form covariance added to ``cov`` /
    ``sigma`` / ``corr``; the data-only output-error sigma kept as ``sigma_output_error``.

    Arguments:
        cov: the :func:`covariance` dict (``names``, ``cov``, ``sigma``, ``method``, ...).
        mf: the :func:`model_form_covariance` dict, over the same names.

    Returns:
        dict: ``cov`` with ``cov`` the sum (p, p), ``sigma`` (name -> float) and ``corr`` (p, p;
        0 where not finite, diagonal 1) from it, ``sigma_output_error`` the input's ``sigma``, and
        ``method`` naming the model-form terms; its other entries unchanged.

    Raises:
        AssertionError: the names of ``mf`` are not those of ``cov``.
    """
    assert list(mf["names"]) == list(cov["names"])
    total = cov["cov"] + mf["cov"]
    sig = np.sqrt(np.maximum(np.diag(total), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = total / np.outer(sig, sig)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    return cov | {
        "cov": total,
        "sigma": {k: float(sig[j]) for j, k in enumerate(cov["names"])},
        "sigma_output_error": dict(cov["sigma"]),
        "corr": corr,
        "method": cov["method"]
        + " + model-form (consider) covariance of "
        + ", ".join(mf["terms"]),
    }


# ---------------------------------------------------------------------------------------------
# Synthetic targets
# ---------------------------------------------------------------------------------------------


def synthetic_target(
    target: Target,
    truth: Params,
    *,
    seed: int = 0,
    noise: bool = True,
    options: FitOptions | None = None,
    problem: Problem | None = None,
    line_load_fraction: float = 0.01,
    line_load_floor_lbf: float = 100.0,
) -> Target:
    """A copy of ``target`` whose data are the simulator's own output at ``truth`` (+ Gaussian
    noise at the target's sigmas, see :func:`add_noise`; line load sigma: fraction x true
    reading, floored as in the fit).

    Uses the fit's compiled function (no extra compile). Frames where the truth simulation is not
    valid become missing; events not simulated become absent. ``truth`` is taken through the
    target's bounds (:func:`to_unconstrained`: a value at or beyond a bound is pulled inside).

    Arguments:
        target: the template :class:`Target` (grid, sigmas, masks, conditions, bounds).
        truth: the :class:`Params` that make the data (physical units).
        seed: seed of the noise.
        noise: add the noise (False: the exact simulation).
        options: the fit options that set up the simulator where ``problem`` is None (None:
            ``FitOptions()``).
        problem: the problem of ``target`` to simulate with (None: :func:`make_problem`).
        line_load_fraction: line-load sigma as a fraction of the true reading.
        line_load_floor_lbf: smallest line-load sigma, lbf.

    Returns:
        :class:`Target`: the synthetic target (``synthetic`` True, its phase times those of the
        simulated events).

    Raises:
        ValueError: the simulation at ``truth`` fails (simulator status not 0), or the options do
            not fit the target (:func:`make_problem`).
    """
    problem = problem or make_problem(target, _default_options(options, target))
    ev = evaluate(problem, to_unconstrained(params_to_vector(truth), target.bounds))
    if int(ev.status) != 0:
        raise ValueError(f"truth simulation failed: {STATUS.get(int(ev.status), 'unknown')}")
    return target_from_evaluation(
        target,
        ev,
        seed=seed,
        noise=noise,
        line_load_fraction=line_load_fraction,
        line_load_floor_lbf=line_load_floor_lbf,
    )


# ---------------------------------------------------------------------------------------------
# Fit
# ---------------------------------------------------------------------------------------------


def uncertainty_doc(unc: Mapping[str, Any]) -> dict[str, Any]:
    """fit.json "uncertainty" of a fit's uncertainty record (method, lags, model form).

    Arguments:
        unc: :attr:`FitResult.uncertainty` (``method``, ``lags``, ``sigma_output_error``,
            ``model_form``, ``model_form_weights``; a missing key gives None, ``lags`` {}).

    Returns:
        dict: ``sigma`` (the method), ``sigma_white`` (its definition),
        ``residual_correlation_lag_frames``, ``sigma_output_error``, ``model_form`` and
        ``model_form_weights``.
    """
    return {
        "sigma": unc.get("method"),
        "sigma_white": "s^2 (J^T W J)^-1, residuals assumed independent (a lower bound)",
        "residual_correlation_lag_frames": unc.get("lags", {}),
        "sigma_output_error": unc.get("sigma_output_error"),
        "model_form": unc.get("model_form"),
        "model_form_weights": unc.get("model_form_weights"),
    }


@dataclass
class FitResult:
    """Outcome of :func:`fit` (physical units throughout)."""

    test_id: str
    params: Params
    values: dict[str, float]
    sigmas: dict[str, float | None]
    """1-sigma of the free parameters (output-error, corrected for coloured residuals: see
    :mod:`cpasjax.inference.uncertainty`); None for fixed ones."""
    free: tuple[str, ...]
    correlation_names: list[str]
    correlation: np.ndarray
    undetermined: dict[str, list[str]]
    rms: dict[str, float]
    event_time_errors_s: dict[str, float]
    converged: bool
    message: str
    status: int
    iterations: int
    evaluations: int
    cost: float
    s2: float
    wall_s: float
    stages: list[StageResult]
    start: Params
    target: Target = field(repr=False)
    start_eval: Evaluation | None = field(default=None, repr=False)
    final_eval: Evaluation | None = field(default=None, repr=False)
    sigmas_white: dict[str, float | None] = field(default_factory=dict)
    """The plain s^2 (J^T J)^-1 bound (independent residuals assumed): a lower bound."""
    uncertainty: dict = field(default_factory=dict)
    """Method, residual-autocorrelation lags per channel, identifiability."""
    weights: np.ndarray | None = field(default=None, repr=False)
    """(n_res,) the weights of ``cost`` and of the uncertainty: the joint stage weights divided
    by the model-form error scale (:func:`model_form_error_scale`) where the model-form weights
    were used (None: the plain joint stage weights)."""
    frames: FrameSearch | None = None
    """The command-frame search after the last stage (None: not run)."""
    start_search: StartSearch | None = None
    """The start search before the first stage (None: a start was given or the search is off)."""
    stage_sequences: list[dict] | None = None
    """Every stage sequence run (:attr:`FitOptions.alternative_stages`): its stages, end cost,
    convergence and whether it was taken (None: one sequence)."""

    def to_dict(self) -> dict:
        """The fit.json content."""
        return {
            "flight": self.test_id,
            "dof": int(self.target.dof) if self.target is not None else 3,
            "channels": list(self.target.channels) if self.target is not None else None,
            "parameters": {
                k: {
                    "value": self.values[k],
                    "sigma": self.sigmas[k],
                    "sigma_white": self.sigmas_white.get(k),
                    "unit": PARAM_UNITS[k],
                    "free": k in self.free,
                }
                for k in PARAM_NAMES
            },
            "correlation": {
                "names": list(self.correlation_names),
                "matrix": [[float(v) for v in row] for row in self.correlation],
            },
            "rms": dict(self.rms),
            "event_time_errors_s": dict(self.event_time_errors_s),
            "converged": bool(self.converged),
            "message": self.message,
            "simulator_status": {
                "code": int(self.status),
                "message": STATUS.get(int(self.status), "unknown"),
            },
            "iterations": int(self.iterations),
            "evaluations": int(self.evaluations),
            "cost": float(self.cost),
            "residual_variance_s2": float(self.s2),
            "wall_s": float(self.wall_s),
            "undetermined": [{"name": k, "reasons": v} for k, v in self.undetermined.items()],
            "stages": [s.to_dict() for s in self.stages],
            "start": self.start.to_dict(),
            "bounds": self.target.bounds.as_dict(),
            "uncertainty": uncertainty_doc(self.uncertainty),
            "identifiability": self.uncertainty.get("identifiability"),
            "convergence": self.convergence(),
            "command_frame_search": None if self.frames is None else self.frames.to_dict(),
            "start_search": None if self.start_search is None else self.start_search.to_dict(),
            "stage_sequences": self.stage_sequences,
        }

    def convergence(self) -> dict:
        """The final stage's convergence criteria at the end point, with their tolerances."""
        if not self.stages:
            return {"stopped_by": "no stages", "criteria": {}}
        st = self.stages[-1]
        tol = st.tolerances
        return {
            "stage": st.name,
            "stopped_by": st.stopped_by,
            "criteria": {
                "scaled_gradient": {"value": st.scaled_gradient, "tol": tol.get("gradient_sigma")},
                "gn_step_sigma": {"value": st.gn_step_sigma, "tol": tol.get("step_sigma")},
            },
            "definition": "scaled gradient max_i |g_i| / (sqrt(A_ii) s); Gauss-Newton step "
            "max_i |delta_i| / sigma_white_i; converged only when both are within tolerance",
        }


def _free_mask(names: Sequence[str]) -> np.ndarray:
    for k in names:
        if k not in PARAM_NAMES:
            raise DataError(
                "--free", k, "unknown parameter name", "one of " + ", ".join(PARAM_NAMES)
            )
    return np.array([k in names for k in PARAM_NAMES])


def _target_and_problem(flight_or_target, opt: FitOptions, problem: Problem | None):
    target = (
        flight_or_target
        if isinstance(flight_or_target, Target)
        else target_from_flight(flight_or_target, dof=opt.dof)
    )
    if problem is not None:
        check_problem(problem, target)
    return target, problem or make_problem(target, opt)


def check_problem(problem: Problem, target: Target) -> None:
    """Refuse a :class:`Problem` made for another model than ``target`` is for.

    Arguments:
        problem: the bound problem given to a fit.
        target: the fit's target.

    Raises:
        ValueError: the problem's simulator is for another dof, or its channels are not the
            target's (a problem of another target layout would fit other rows).
    """
    dof = problem.simulator.options.dof
    if dof != target.dof or tuple(problem.channels) != tuple(target.channels):
        raise ValueError(
            f"the problem (dof {dof}, channels {', '.join(problem.channels)}) was not made for "
            f"this target (dof {target.dof}, channels {', '.join(target.channels)}): "
            "fit.make_problem(target, options)"
        )


def _default_options(options: FitOptions | None, flight_or_target) -> FitOptions:
    """``options``, or FitOptions() with a target's dof."""
    if options is not None:
        return options
    return FitOptions(dof=getattr(flight_or_target, "dof", 3))


def frame_consistent(ev: Evaluation) -> bool:
    """Whether the command frame of ``ev`` is the logic's: its window entry falls in the frame
    before it (always, unless the frame was held).

    Arguments:
        ev: an :class:`Evaluation` (its ``frames``: (2,) the command and window-entry times in
            avionics frames after ramp clear).

    Returns:
        bool: True where the command frame is the first frame at or after the window entry, or
        where ``ev`` has no ``frames``; False where the entry is not finite or falls elsewhere.
    """
    if ev.frames is None:
        return True
    n_cmd, rel = (float(x) for x in np.asarray(ev.frames))
    return bool(np.isfinite(rel) and math.ceil(rel - 1e-7) == round(n_cmd))


def with_command_frame(problem, frame: float | None):
    """``problem`` (anything with ``.conditions``) with the separation command held at
    ``frame`` (frames after ramp clear; None: the logic's). Same compiled functions.

    Arguments:
        problem: a :class:`Problem` (or any pytree with ``conditions.command_frame``).
        frame: the held command frame, 100 Hz avionics frames after ramp clear (None: NaN, the
            separation logic's own frame).

    Returns:
        a copy of ``problem`` with ``conditions.command_frame`` set.
    """
    val = jnp.asarray(np.nan if frame is None else float(frame), dtype=float)
    return eqx.tree_at(lambda p: p.conditions.command_frame, problem, val)


@dataclass
class FrameSearch:
    """Outcome of :func:`frame_search`."""

    frame: int | None
    """The command frame of the result (frames after ramp clear)."""
    history: list[dict]
    """Every frame tried (the fit's own first): frame, cost, consistent, observed (the observed
    avionics command's frame), accepted, message."""

    def to_dict(self) -> dict:
        """The search for fit.json: the result's ``frame`` and every frame ``tried``."""
        return {"frame": self.frame, "tried": self.history}


def command_frame(ev: Evaluation) -> int | None:
    """The separation command's avionics frame after ramp clear of ``ev`` (None where unknown):
    the piece of the piecewise-smooth cost the evaluation lies on.

    Arguments:
        ev: an :class:`Evaluation`.

    Returns:
        int or None: ``ev.frames[0]`` rounded; None where ``ev`` has no ``frames`` or it is not
        finite.
    """
    if ev.frames is None or not np.isfinite(float(np.asarray(ev.frames)[0])):
        return None
    return int(round(float(np.asarray(ev.frames)[0])))


def observed_command_frame(ev: Evaluation, observed_command_s: float | None) -> int | None:
    """The avionics frame of the observed separation command (s t-RC) counted from the
    simulated ramp clear of ``ev`` (None where either is unknown).

    Arguments:
        ev: an :class:`Evaluation` (its simulated ``events``, :data:`EVENTS` order, s t-RC).
        observed_command_s: the observed separation command time, s t-RC (None: not observed).

    Returns:
        int or None: round((observed - simulated ramp clear) / FRAME_S); None where the observed
        time is None or not finite, ``ev`` has no events, or its ramp clear is not finite.
    """
    if observed_command_s is None or ev.events is None or not np.isfinite(observed_command_s):
        return None
    rc = float(np.asarray(ev.events)[EVENTS.index("ramp_clear_s")])
    return int(round((float(observed_command_s) - rc) / FRAME_S)) if np.isfinite(rc) else None


def observed_command_s(target) -> float | None:
    """The observed separation command time (s t-RC; None where not observed) of a Target or
    Problem (anything with ``event_obs_s`` / ``event_present``).

    Arguments:
        target: a :class:`Target` or :class:`Problem` (``event_obs_s``, s t-RC, and
            ``event_present``, (E,) in :data:`EVENTS` order).

    Returns:
        float or None: the time, s t-RC.
    """
    j = EVENTS.index("separation_command_s")
    return float(target.event_obs_s[j]) if bool(target.event_present[j]) else None


#: Farthest command frame from the fit's own that the frame search goes to while the cost still
#: falls, frames (0.1 s; the ``max_frames`` of :func:`frame_search` is where it stops otherwise).
FRAME_SEARCH_LIMIT = 10


def frame_search(
    refit,
    state,
    ev: Evaluation,
    cost: float,
    *,
    max_frames: int = 2,
    say=None,
    observed_s: float | None = None,
):
    """Discrete search over the separation command frame around a converged fit.

    The command is the first 100 Hz frame at or after window entry, so the cost is piecewise
    smooth in the parameters and a gradient fit stays in the frame it started in. From the fit
    at frame n, ``refit`` refits with the command held at n - 1 and at n + 1, then on in the
    better one's direction while the cost falls (up to ``max_frames`` frames away, and beyond,
    up to :data:`FRAME_SEARCH_LIMIT`, while each step still lowers the cost). A
    held-frame fit is taken only when it is cheaper and either consistent (its window entry
    falls in the frame before the held one, so the logic commands that frame too: a point of
    the declared model) or the frame of the observed avionics command (``observed_s``, s t-RC:
    the data say the avionics commanded there; a model that fits the flight better with the
    observed command than with its own logic's is reported, the entry frame beside it). The
    second case is what a finer truth gives: on a synthetic tip-off flight from the finer model
    the fitting model's logic, at its best fit, commands another frame than the truth's.
    The observed command's frame, where within ``max_frames`` and not tried on the way, is also
    tried.

    Arguments:
        refit: ``refit(transform, state) -> (state, ev, cost, message)``: the refit from
            ``state`` on ``transform(problem)``, the problem with the frame held.
        state: the converged fit's state (returned where no held frame is taken).
        ev: the converged fit's :class:`Evaluation` (its ``frames`` give n).
        cost: its cost.
        max_frames: the farthest frame from n tried unless the cost still falls there (0: no
            search).
        say: takes a line per frame tried (None: silent).
        observed_s: the observed separation command time, s t-RC (None: not observed).

    Returns:
        (state, ev, cost, FrameSearch): those of the frame taken (the inputs where none is);
        ``FrameSearch(None, [])`` with the inputs where ``ev`` has no finite ``frames`` or
        ``max_frames`` <= 0.
    """
    if ev.frames is None or max_frames <= 0 or not np.all(np.isfinite(np.asarray(ev.frames))):
        return state, ev, cost, FrameSearch(None, [])
    n0 = command_frame(ev)
    n_obs = observed_command_frame(ev, observed_s)
    hist = [
        {
            "frame": n0,
            "cost": cost,
            "consistent": frame_consistent(ev),
            "observed": n_obs == n0,
            "message": "the fit",
        }
    ]
    best = (state, ev, cost, n0)

    def attempt(n, from_state):
        st, e, c, msg = refit(lambda p: with_command_frame(p, n), from_state)
        ran = int(e.status) == 0
        consistent = ran and frame_consistent(e)
        observed = ran and observed_command_frame(e, observed_s) == n
        hist.append(
            {"frame": n, "cost": c, "consistent": consistent, "observed": observed, "message": msg}
        )
        if say:
            what = "consistent" if consistent else "inconsistent"
            say(f"  command frame {n}: cost {c:.6e}, {what}{', observed' if observed else ''}")
        return (st, e, c, n) if (consistent or observed) else None

    # both neighbours first, then on in the better one's direction while the cost falls
    tried = [r for r in (attempt(n0 - 1, state), attempt(n0 + 1, state)) if r is not None]
    tried = [r for r in tried if r[2] < best[2]]
    if tried:
        best = min(tried, key=lambda r: r[2])
        direction = best[3] - n0
        # on while the cost falls, past max_frames too (up to FRAME_SEARCH_LIMIT): a search that
        # stops where the cost still falls leaves a fit at the wrong frame, and the wrong frame
        # biases the aero parameters by many sigmas
        for k in range(2, max(max_frames, FRAME_SEARCH_LIMIT) + 1):
            r = attempt(n0 + direction * k, best[0])
            if r is None or r[2] >= best[2]:
                break
            best = r
    # the observed command's frame, when within reach and not tried on the way
    if n_obs is not None and 0 < abs(n_obs - n0) <= max_frames:
        if n_obs not in {h["frame"] for h in hist}:
            r = attempt(n_obs, state)
            if r is not None and r[2] < best[2]:
                best = r
    for h in hist:
        h["accepted"] = h["frame"] == best[3]
    return best[0], best[1], best[2], FrameSearch(best[3], hist)


def fit(
    flight_or_target: Flight | Target | str,
    *,
    start: Params | None = None,
    free: Sequence[str] | None = None,
    options: FitOptions | None = None,
    problem: Problem | None = None,
) -> FitResult:
    """Staged Levenberg-Marquardt reconstruction of a flight (or a synthetic target).

    ``start``: start parameters (default the reference nominals). ``free``: parameters to fit
    (default all nine); every stage fits its own parameters that are in ``free``, stages left
    empty are skipped. A failure (simulator status, non-finite residual, max iterations, no
    decrease) ends the fit with ``converged=False`` and the reason in ``message``.

    After the stage sequences (:attr:`FitOptions.stages`, :attr:`FitOptions.alternative_stages`),
    optionally the model-form-weighted refit, then the command-frame search (:func:`frame_search`),
    and the covariance (with the model-form terms where ``options.model_form``).

    Arguments:
        flight_or_target: a :class:`Flight`, a flight folder path, or a :class:`Target` (e.g. of
            :func:`synthetic_target`); a flight becomes :func:`target_from_flight` of it (every
            frame, ``options.dof``).
        start: the start parameters (None: where ``options.start_search`` and one of the four
            Table 2 aero parameters is free, the cheapest of :func:`search_start`'s candidates
            around the target's nominal; else the target's nominal).
        free: names of the parameters to fit (PARAM_NAMES; None: all nine).
        options: the fit options (None: ``FitOptions()``).
        problem: the target's :class:`Problem` to reuse (None: :func:`make_problem`).

    Returns:
        :class:`FitResult`: values and sigmas in physical units, correlation, RMS, event-time
        errors, stages, convergence and the searches.

    Raises:
        DataError: an unknown name in ``free``, or a flight that gives no fit target
            (:func:`target_from_flight`).
        FileNotFoundError: a flight path that does not exist (NotADirectoryError: not a folder).
        ValueError: options that do not fit the target (:func:`make_problem`).
    """
    t0 = time.perf_counter()
    opt = _default_options(options, flight_or_target)
    target, problem = _target_and_problem(flight_or_target, opt, problem)
    free_all = _free_mask(PARAM_NAMES if free is None else tuple(free))
    n_eval = 0

    def fun(u, prob=problem):
        nonlocal n_eval
        n_eval += 1
        return evaluate(prob, u)

    search = None
    free_names = PARAM_NAMES if free is None else tuple(free)
    if start is None and opt.start_search and set(free_names) & set(START_AERO_KEYS):
        w_joint = stage_weights(target, "joint")
        evals: list[tuple[np.ndarray, Evaluation]] = []  # one per candidate, in order

        def cost_of(p):
            uu = to_unconstrained(params_to_vector(p), target.bounds)
            ev = fun(uu)
            evals.append((uu, ev))
            return _cost(ev.e, w_joint) if int(ev.status) == 0 else math.inf

        opt.say("start search (Table 2 aero rows)")
        search = search_start(cost_of, target.nominal, target.bounds, say=opt.say, free=free)
        opt.say(f"  start from {search.labels[search.chosen]}")
        start = search.start
        u, cur = evals[search.chosen]
    else:
        start = target.nominal if start is None else start
        u = to_unconstrained(params_to_vector(start), target.bounds)
        cur = fun(u)
    start_eval = cur
    w_joint = stage_weights(target, "joint")

    def run_stage(r: _StageRun, st: Stage) -> _StageRun:
        mask = free_all & _free_mask(st.free)
        if r.stopped or not mask.any():
            return r
        w = stage_weights(target, st.weighting)
        opt.say(f"stage {st.name}: free {', '.join(PARAM_NAMES[i] for i in np.flatnonzero(mask))}")
        u, cur, sr = levenberg_marquardt(
            fun,
            r.u,
            mask,
            w,
            opt,
            name=st.name,
            start=r.cur,
            ftol=st.ftol,
            max_iter=int(round(st.iter_factor * opt.max_iter)),
            strict=st.strict,
        )
        xs = np.asarray(to_physical(jnp.asarray(u), target.bounds))
        opt.say(
            f"stage {st.name}: {sr.message}; cost {sr.cost_start:.6e} -> {sr.cost_end:.6e}"
            f" in {sr.iterations} iterations, {sr.wall_s:.1f} s"
        )
        opt.say("  " + ", ".join(f"{PARAM_NAMES[i]}={xs[i]:.5g}" for i in np.flatnonzero(mask)))
        # The result is that of the last stage; an earlier stage that stopped at max_iter is
        # only noted. A simulator failure or non-finite residual ends the sequence.
        message = f"stage {st.name}: {sr.message}"
        notes = r.notes + ((message,) if not sr.converged else ())
        return _StageRun(
            u=u,
            cur=cur,
            stages=r.stages + (sr,),
            converged=sr.converged,
            message=message,
            notes=notes,
            w=w,
            last_free=mask,
            last_stage=st,
            stopped=not sr.converged and (int(cur.status) != 0 or not cur.finite()),
        )

    sequences = sequences_to_run(opt.stages, opt.alternative_stages)
    runs = run_sequences(
        sequences, _StageRun(u=u, cur=cur, w=w_joint, last_free=free_all), run_stage, opt.say
    )
    chosen = _choose_run(runs, w_joint)
    sequence_docs = None
    if len(sequences) > 1:
        sequence_docs = [
            {
                "stages": [st.name for st in seq],
                "ran": [sr.name for sr in r.stages],
                "cost": _run_cost(r, w_joint),
                "converged": bool(r.converged and r.stages),
                "message": r.message,
                "chosen": i == chosen,
            }
            for i, (seq, r) in enumerate(zip(sequences, runs, strict=True))
        ]
        opt.say(
            "stage sequences: "
            + "; ".join(
                f"{', '.join(p['ran']) or '-'} cost {p['cost']:.6e}" + (" (taken)" * p["chosen"])
                for p in sequence_docs
            )
        )
    best = runs[chosen]
    u, cur, w, last_free, last_stage = best.u, best.cur, best.w, best.last_free, best.last_stage
    stages: list[StageResult] = list(best.stages)
    converged, message, notes = best.converged, best.message, list(best.notes)
    err_scale, mf_weights = None, None
    if (
        opt.model_form
        and opt.model_form_weights
        and stages
        and last_free.any()
        and int(cur.status) == 0
        and cur.finite()
    ):
        forms = model_forms_for(problem.simulator.options.line)
        opt.say("model-form weights: " + ", ".join(f.name for f in forms))
        err_scale, mf_weights = model_form_error_scale(
            lambda alt: _variant_residual(problem, alt, u),
            np.asarray(cur.e),
            forms,
            target.channels,
        )
        n_eval += sum(len(f.alternatives) for f in forms)
        w = w / err_scale
        u, cur, sr = levenberg_marquardt(
            fun,
            u,
            last_free,
            w,
            opt,
            name=f"{last_stage.name} (model-form weights)",
            start=cur,
            ftol=last_stage.ftol,
            max_iter=int(round(last_stage.iter_factor * opt.max_iter)),
            strict=last_stage.strict,
        )
        opt.say(
            f"stage {sr.name}: {sr.message}; cost {sr.cost_start:.6e} -> {sr.cost_end:.6e}"
            f" in {sr.iterations} iterations, {sr.wall_s:.1f} s"
        )
        stages.append(sr)
        converged, message = sr.converged, f"stage {sr.name}: {sr.message}"
        notes = [n for n in notes if not n.startswith(f"stage {last_stage.name}:")]
        if not sr.converged:
            notes.append(message)
    frames = None
    if opt.frame_search and stages and int(cur.status) == 0 and cur.finite():

        def refit(transform, state):
            p_n = transform(problem)
            u_n, ev_n, sr_n = levenberg_marquardt(
                lambda uu: fun(uu, p_n),
                state[0],
                last_free,
                w,
                opt,
                name=f"{last_stage.name} held frame",
                ftol=last_stage.ftol,
                max_iter=int(round(last_stage.iter_factor * opt.max_iter)),
                strict=last_stage.strict,
            )
            return (u_n, sr_n), ev_n, _cost(ev_n.e, w), sr_n.message

        opt.say(f"command-frame search (up to {opt.frame_search} frames each way)")
        (u_new, sr), ev_new, _, frames = frame_search(
            refit,
            (u, stages[-1]),
            cur,
            _cost(cur.e, w),
            max_frames=opt.frame_search,
            say=opt.say,
            observed_s=observed_command_s(target),
        )
        if ev_new is not cur:
            sr = dataclasses.replace(sr, name=f"{last_stage.name} (command frame {frames.frame})")
            stages.append(sr)
            u, cur = u_new, fun(u_new)  # the declared model's logic at the taken frame
            converged, message = sr.converged, f"stage {sr.name}: {sr.message}"
            if not frame_consistent(cur) or command_frame(cur) != frames.frame:
                notes.append(f"the logic's command frame at the result is not {frames.frame}")
            if not sr.converged:
                notes = [n for n in notes if not n.startswith(f"stage {last_stage.name}:")]
                notes.append(message)
    if not stages:
        converged, message = False, "no free parameters in any stage"
    elif converged:
        message = stages[-1].message
        if notes:
            message += " (earlier: " + "; ".join(notes) + ")"
    elif len(notes) > 1:
        message = "; ".join(notes)
    cov = covariance(cur, w, u, last_free, target.bounds, err_scale, target.channels)
    mf = None
    if opt.model_form and cov["names"] and cur.finite() and int(cur.status) == 0:
        # the line simulated ("auto" resolved), not the option as given
        forms = model_forms_for(problem.simulator.options.line)
        opt.say("model-form terms: " + ", ".join(f.name for f in forms))
        mf = model_form_covariance(problem, cur, u, last_free, w, target.bounds, forms)
        cov = with_model_form(cov, mf)
    x = np.asarray(to_physical(jnp.asarray(u), target.bounds))
    values = {k: float(x[i]) for i, k in enumerate(PARAM_NAMES)}
    sigmas = {k: cov["sigma"].get(k) for k in PARAM_NAMES}
    sigmas_white = {k: cov["sigma_white"].get(k) for k in PARAM_NAMES}
    if converged and cov["flags"]:
        message += "; undetermined: " + ", ".join(cov["flags"])
    res = FitResult(
        test_id=target.test_id,
        params=params_from_vector(jnp.asarray(x)),
        values=values,
        sigmas=sigmas,
        free=tuple(cov["names"]),
        correlation_names=list(cov["names"]),
        correlation=np.asarray(cov["corr"]),
        undetermined=cov["flags"],
        rms=rms(target, cur),
        event_time_errors_s=event_time_errors(target, cur),
        converged=converged,
        message=message,
        status=int(cur.status),
        iterations=sum(s.iterations for s in stages),
        evaluations=n_eval,
        cost=_cost(cur.e, w),
        s2=float(cov["s2"]),
        wall_s=time.perf_counter() - t0,
        stages=stages,
        start=start,
        target=target,
        start_eval=start_eval,
        final_eval=cur,
        sigmas_white=sigmas_white,
        uncertainty={
            "method": cov["method"],
            "lags": cov["lags"],
            "identifiability": cov["identifiability"],
            "sigma_output_error": cov.get("sigma_output_error"),
            "model_form": None if mf is None else mf["terms"],
            "model_form_weights": mf_weights,
        },
        frames=frames,
        start_search=search,
        stage_sequences=sequence_docs,
        weights=None if err_scale is None else w,
    )
    opt.say(
        f"fit {target.test_id}: {message}; {res.iterations} iterations, {n_eval} evaluations, "
        f"{res.wall_s:.1f} s"
    )
    return res


# ---------------------------------------------------------------------------------------------
# Start search
# ---------------------------------------------------------------------------------------------

#: The pitch-plane parameters a start candidate takes from a Table 2 row (paper Table 2), with
#: their reference-file keys.
START_AERO_KEYS = _params.TABLE2_KEYS


@dataclass
class StartSearch:
    """Outcome of :func:`search_start`: the candidates' costs and the one the fit starts from."""

    labels: list[str]
    starts: list[Params]
    costs: list[float]
    chosen: int

    @property
    def start(self) -> Params:
        """The chosen candidate's parameters (the fit's start)."""
        return self.starts[self.chosen]

    def to_dict(self) -> dict:
        """The search for fit.json: method, the chosen label and every candidate's label, cost
        (None where not finite) and Table 2 aero values."""
        return {
            "method": "lowest joint-weighted cost among the base start and the base with each "
            "distinct aero row of the paper's Table 2 (Mated_cmq_wake, Mated_cmq, D, KCm_ptv)",
            "chosen": self.labels[self.chosen],
            "candidates": [
                {
                    "label": lab,
                    "cost": c if math.isfinite(c) else None,
                    "aero": {k: float(getattr(p, k)) for k in START_AERO_KEYS},
                }
                for lab, p, c in zip(self.labels, self.starts, self.costs, strict=True)
            ],
        }


def start_candidates(
    base: Params, bounds: Bounds | None = None, free: Sequence[str] | None = None
) -> list[tuple[str, Params]]:
    """``base`` and, for each distinct aero row of the paper's Table 2, ``base`` with that row's
    Mated_cmq_wake, Mated_cmq, D and KCm_ptv (those of them in ``free``, default all; clipped
    into ``bounds``).

    Arguments:
        base: the base start :class:`Params` (physical units).
        bounds: the bounds to clip the Table 2 values into, 2 % of each range inside either bound
            (None: no clipping).
        free: names of the parameters the candidates may change (None: all four aero ones).

    Returns:
        list of (label, Params): ``("base", base)``, then ``("Table 2 <test id>", ...)`` per
        reference test with all four values, in test-id order; a row that equals ``base`` or an
        earlier row in the changed parameters is left out.
    """
    keys = [k for k in START_AERO_KEYS if free is None or k in free]
    out = [("base", base)]
    if not keys:
        return out
    seen = {tuple(float(getattr(base, k)) for k in keys)}
    lo = hi = None
    if bounds is not None:
        lo, hi = np.asarray(bounds.lo), np.asarray(bounds.hi)
    for test_id, row in sorted(api.reference()["tests"].items()):
        if not all(key in row for key in START_AERO_KEYS.values()):
            continue
        vals = {k: float(row[START_AERO_KEYS[k]]) for k in keys}
        if lo is not None:
            for k in vals:
                i = PARAM_NAMES.index(k)
                span = hi[i] - lo[i]
                vals[k] = float(np.clip(vals[k], lo[i] + 0.02 * span, hi[i] - 0.02 * span))
        key = tuple(vals[k] for k in keys)
        if key in seen:
            continue
        seen.add(key)
        out.append(
            (f"Table 2 {test_id}", base.replace(**{k: jnp.asarray(v) for k, v in vals.items()}))
        )
    return out


def search_start(
    cost_of: Callable[[Params], float],
    base: Params,
    bounds: Bounds | None = None,
    say=None,
    free: Sequence[str] | None = None,
) -> StartSearch:
    """The start with the lowest ``cost_of`` among :func:`start_candidates` (a non-finite cost
    ranks last; only ``free`` parameters are moved). The pitch-plane cost is multimodal where
    the wake and free-stream damping have opposite signs (Table 2's CDT33/CDT35 against the
    others): on a synthetic CDT311 made with CDT35-like aero the fit from the CDT311 row stopped
    in a local minimum (cost 7,203 against 4,461 at the truth, a ridge of 29,000 between), D +14
    sigma and Mated_cmq_wake +10.

    Arguments:
        cost_of: ``cost_of(params)`` -> the candidate's cost (non-finite: failed).
        base: the base start :class:`Params` (as :func:`start_candidates`).
        bounds: as :func:`start_candidates`.
        free: as :func:`start_candidates`.
        say: takes a line per candidate with its cost (None: silent).

    Returns:
        :class:`StartSearch`: the candidates' labels, starts and costs (non-finite as inf) and the
        index of the cheapest (the first of equal ones).
    """
    cands = start_candidates(base, bounds, free)
    costs = []
    for lab, p in cands:
        c = float(cost_of(p))
        costs.append(c if math.isfinite(c) else math.inf)
        if say:
            say(f"  start candidate {lab}: cost {c:.6g}")
    chosen = int(np.argmin(costs))
    return StartSearch([lab for lab, _ in cands], [p for _, p in cands], costs, chosen)


# ---------------------------------------------------------------------------------------------
# Multi-start check
# ---------------------------------------------------------------------------------------------


@dataclass
class MultiStart:
    """Outcome of :func:`multistart`: does the optimum depend on where the fit starts?"""

    results: list[FitResult]
    best: int
    """Index of the lowest-cost result."""
    same_cost: list[bool]
    """Cost within ``cost_rtol`` (relative) of the best."""
    same_params: list[bool]
    """Every free parameter within ``sigma_frac`` of its (best fit's) sigma from the best."""
    cost_rtol: float
    sigma_frac: float

    @property
    def fraction(self) -> float:
        """Fraction of starts that reach the best optimum (cost and parameters)."""
        ok = [a and b for a, b in zip(self.same_cost, self.same_params, strict=True)]
        return sum(ok) / len(ok)

    def to_dict(self) -> dict:
        """The check for fit.json's "multistart": number of starts, fraction reaching the best,
        the criterion, the best cost and each run's start, cost, convergence, verdicts and
        values."""
        best = self.results[self.best]
        return {
            "starts": len(self.results),
            "fraction_reaching_best": self.fraction,
            "criterion": (
                f"cost within {self.cost_rtol:g} (relative) of the best and every free parameter "
                f"within {self.sigma_frac:g} sigma of the best fit"
            ),
            "best_cost": best.cost,
            "runs": [
                {
                    "start": r.start.to_dict(),
                    "cost": r.cost,
                    "converged": r.converged,
                    "same_cost": c,
                    "same_params": p,
                    "values": r.values,
                }
                for r, c, p in zip(self.results, self.same_cost, self.same_params, strict=True)
            ],
        }


def random_starts(
    target: Target,
    n: int,
    seed: int,
    free: Sequence[str] | None = None,
    base: Params | None = None,
    margin: float = 0.1,
) -> list[Params]:
    """``n`` start points: ``base`` (default the target's nominal), then n - 1 with the ``free``
    parameters (default all nine) drawn uniformly inside their bounds (``margin`` of each range
    kept off either bound) and the others kept at ``base``.

    Arguments:
        target: the :class:`Target` (its nominal and bounds).
        n: the number of starts.
        seed: the seed of the draws (``numpy.random.default_rng``).
        free: names of the parameters drawn (None: all nine).
        base: the first start, and the values of the parameters not drawn (None: the target's
            nominal).
        margin: the fraction of each parameter's range kept off either bound.

    Returns:
        list of :class:`Params`: the ``n`` starts (none for ``n`` < 1).

    Raises:
        DataError: an unknown name in ``free``.
    """
    rng = np.random.default_rng(seed)
    base = target.nominal if base is None else base
    lo, hi = np.asarray(target.bounds.lo), np.asarray(target.bounds.hi)
    mask = _free_mask(PARAM_NAMES if free is None else tuple(free))
    x0 = np.asarray(params_to_vector(base))
    starts = [base]
    for _ in range(n - 1):
        x = lo + (hi - lo) * (margin + (1.0 - 2.0 * margin) * rng.random(lo.size))
        starts.append(params_from_vector(jnp.asarray(np.where(mask, x, x0))))
    return starts[:n]


def multistart(
    flight_or_target: Flight | Target | str,
    n: int,
    *,
    seed: int = 0,
    start: Params | None = None,
    free: Sequence[str] | None = None,
    options: FitOptions | None = None,
    problem: Problem | None = None,
    cost_rtol: float = 1e-3,
    sigma_frac: float = 0.5,
) -> MultiStart:
    """The staged fit from ``n`` starts (:func:`random_starts` around ``start``; one compiled
    function for all):
    which fraction reaches the best cost (within ``cost_rtol``) with parameters within
    ``sigma_frac`` of the best fit's sigma.

    Every run gets its start, so none runs the start search (:attr:`FitOptions.start_search`).

    Arguments:
        flight_or_target: a :class:`Flight`, a flight folder path, or a :class:`Target` (as
            :func:`fit`).
        n: the number of starts (>= 1).
        seed: the seed of :func:`random_starts`.
        start: the first start and the base of the others (None: the target's nominal).
        free: names of the parameters fitted and drawn (None: all nine).
        options: the fit options of every run (None: ``FitOptions()``).
        problem: the target's :class:`Problem` to reuse (None: :func:`make_problem`).
        cost_rtol: relative cost tolerance of "same cost".
        sigma_frac: tolerance of "same parameters", in the best fit's sigmas.

    Returns:
        :class:`MultiStart`: every run's :class:`FitResult`, the best one's index and the
        verdicts.

    Raises:
        DataError: ``n`` < 1 (naming ``--starts``), or as :func:`fit`.
        FileNotFoundError: as :func:`fit`.
        ValueError: as :func:`fit`.
    """
    if n < 1:
        raise DataError("--starts", None, f"is {n}", "an integer >= 1")
    opt = _default_options(options, flight_or_target)
    target, problem = _target_and_problem(flight_or_target, opt, problem)
    results = []
    for i, st in enumerate(random_starts(target, n, seed, free=free, base=start)):
        opt.say(f"start {i + 1}/{n}")
        results.append(fit(target, start=st, free=free, options=opt, problem=problem))
    costs = np.array([r.cost if np.isfinite(r.cost) else np.inf for r in results])
    best = int(np.argmin(costs))
    b = results[best]
    same_cost = [bool(c <= costs[best] * (1.0 + cost_rtol)) for c in costs]
    same_params = []
    for r in results:
        ok = True
        for k in b.free:
            s = b.sigmas.get(k)
            if s is None or not np.isfinite(s) or abs(r.values[k] - b.values[k]) > sigma_frac * s:
                ok = False
        same_params.append(ok)
    return MultiStart(results, best, same_cost, same_params, cost_rtol, sigma_frac)


# ---------------------------------------------------------------------------------------------
# Cost profile along the worst-determined direction
# ---------------------------------------------------------------------------------------------

PROFILE_POINTS = (-2.0, -1.0, -0.5, 0.5, 1.0, 2.0)
"""Displacements along the direction, in its honest (output-error) sigma."""


def profile_direction(
    ident: dict,
    sigmas: Mapping[str, float],
    correlation_names: Sequence[str],
    correlation: np.ndarray,
    Jx: np.ndarray,
    s2: float,
    cost0: float,
    cost_at: Callable[[dict[str, float]], float | None],
    *,
    direction: int = 0,
    points: Sequence[float] = PROFILE_POINTS,
) -> dict:
    """The cost along the ``direction``-th worst-determined direction of ``ident``
    (:func:`cpasjax.inference.uncertainty.identifiability` over the names of ``Jx`` = d(w e)/dx), at
    ``points`` honest sigmas of that combination, beside the white quadratic model.

    The displacement is the unit singular direction v in column-scaled units mapped to physical
    parameters (dx_i = t v_i / scale_i); its honest sigma is sqrt(v' C_y v) (C_y: the honest
    covariance in scaled units), its white sigma s / |G v| (G: the column-scaled Jx).
    ``cost_at(dx)`` re-simulates at the displaced point (None if that fails). A cost that rises
    slower than the white parabola is a flat valley.

    Arguments:
        ident: the identifiability dict (``names``, ``column_scale``, ``worst_directions``).
        sigmas: name -> the 1-sigma of each parameter of ``ident["names"]``, physical units.
        correlation_names: the names of ``correlation``'s rows and columns (``ident``'s among
            them).
        correlation: the parameters' correlation matrix.
        Jx: (n_res, p) d(w e)/dx in physical units, columns in ``ident["names"]`` order.
        s2: the standardized-residual variance s^2.
        cost0: the cost 0.5 ||w e||^2 at the fit.
        cost_at: ``cost_at(dx)`` -> the cost at the fit displaced by ``dx`` (name -> physical
            displacement), None where the simulation fails.
        direction: index into ``ident["worst_directions"]`` (0: the worst).
        points: the displacements, in honest sigmas of the combination.

    Returns:
        dict: ``direction_index``, ``combination``, ``relative_singular_value``,
        ``sigma_honest_scaled`` / ``sigma_white_scaled`` (the direction's sigmas in scaled units),
        ``honest_over_white`` (None where the white sigma is 0), ``s2``, ``points`` (per point
        ``alpha_sigma``, ``delta_cost_s2`` = (cost - cost0) / s2 or None, ``quadratic_white_s2``
        and ``dx``) and ``definition``.

    Raises:
        ValueError: ``direction`` is not below the number of worst directions.
    """
    worst = ident.get("worst_directions") or []
    if direction >= len(worst):
        raise ValueError(f"the fit has {len(worst)} worst directions, asked for {direction}")
    names = list(ident["names"])
    scale = np.asarray(ident["column_scale"], dtype=float)
    v = np.asarray(worst[direction]["direction"], dtype=float)
    sig = np.array([sigmas[k] for k in names], dtype=float)
    cidx = [list(correlation_names).index(k) for k in names]
    R = np.asarray(correlation, dtype=float)[np.ix_(cidx, cidx)]
    C_y = np.outer(sig * scale, sig * scale) * R
    sigma_h = float(np.sqrt(max(v @ C_y @ v, 0.0)))
    sigma_w = float(np.sqrt(s2)) / max(float(np.linalg.norm((Jx / scale) @ v)), 1e-300)
    rows = []
    for a in points:
        dx = {k: float(a * sigma_h * v[j] / scale[j]) for j, k in enumerate(names)}
        c = cost_at(dx)
        rows.append(
            {
                "alpha_sigma": float(a),
                "delta_cost_s2": None if c is None else (c - cost0) / s2,
                "quadratic_white_s2": 0.5 * (a * sigma_h / sigma_w) ** 2,
                "dx": dx,
            }
        )
    return {
        "direction_index": direction,
        "combination": worst[direction]["combination"],
        "relative_singular_value": worst[direction]["relative_singular_value"],
        "sigma_honest_scaled": sigma_h,
        "sigma_white_scaled": sigma_w,
        "honest_over_white": sigma_h / sigma_w if sigma_w > 0 else None,
        "s2": s2,
        "points": rows,
        "definition": "delta cost in units of s^2 (cost = 0.5 ||w e||^2) at alpha honest sigmas "
        "of the combination (dx: the physical displacement); quadratic_white = 0.5 (alpha "
        "sigma_honest / sigma_white)^2 is the linearised cost; with honest = white sigma it would "
        "be 0.5 alpha^2",
    }


def cost_profile(
    result: FitResult,
    *,
    direction: int = 0,
    points: Sequence[float] = PROFILE_POINTS,
    options: FitOptions | None = None,
    problem: Problem | None = None,
) -> dict:
    """:func:`profile_direction` of a :func:`fit` result (its compiled function; one evaluation
    per point).

    s^2 = 2 cost0 / (used residual entries - free parameters), with the result's weights (or
    the joint stage weights); displaced points are clipped to 1e-6 of each range inside the
    bounds.

    Arguments:
        result: the :class:`FitResult` (its identifiability, sigmas, correlation, weights, final
            evaluation and target).
        direction: index of the worst-determined direction (0: the worst).
        points: the displacements, in honest sigmas of the combination.
        options: the fit options of the problem made where ``problem`` is None (None:
            ``FitOptions(verbose=False)`` with the result's dof: the lumped line, whatever the
            result's own).
        problem: the target's :class:`Problem` to re-simulate with (None: :func:`make_problem`).

    Returns:
        dict: as :func:`profile_direction`.

    Raises:
        ValueError: ``direction`` out of range (:func:`profile_direction`; a result with no free
            parameter has none), or options that do not fit the target (:func:`make_problem`).
    """
    ident = result.uncertainty.get("identifiability") or {}
    names = list(ident.get("names", []))
    target = result.target
    w = result.weights if result.weights is not None else stage_weights(target, "joint")
    cost0 = _cost(result.final_eval.e, w)
    s2 = 2.0 * cost0 / max(int(np.sum(w > 0)) - len(names), 1)
    opt = options or FitOptions(verbose=False, dof=result.target.dof)
    problem = problem or make_problem(target, opt)
    x0 = np.array([result.values[k] for k in PARAM_NAMES], dtype=float)
    lo, hi = np.asarray(target.bounds.lo), np.asarray(target.bounds.hi)

    def cost_at(dx):
        x = x0.copy()
        for k, d in dx.items():
            x[PARAM_NAMES.index(k)] += d
        x = np.clip(x, lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))
        ev = evaluate(problem, to_unconstrained(x, target.bounds))
        return _cost(ev.e, w) if ev.finite() and int(ev.status) == 0 else None

    return profile_direction(
        ident,
        result.sigmas,
        result.correlation_names,
        result.correlation,
        _scaled_jacobian(result, names, w),
        s2,
        cost0,
        cost_at,
        direction=direction,
        points=points,
    )


def _scaled_jacobian(result: FitResult, names: Sequence[str], w: np.ndarray) -> np.ndarray:
    """d(w e)/dx over ``names`` at the fit's end point (physical units)."""
    ev = result.final_eval
    target = result.target
    x = np.array([result.values[k] for k in PARAM_NAMES], dtype=float)
    u = to_unconstrained(x, target.bounds)
    D = dphysical_du(u, target.bounds)
    idx = [PARAM_NAMES.index(k) for k in names]
    return (w[:, None] * ev.jac[:, idx]) / D[idx][None, :]
