"""Levenberg-Marquardt over a direction set of v (the project's one LM, inference.minimize)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .. import fit, inference
from ..model.effects import (
    N_SPLINE,
)
from .coords import _SCALE, FORCE_PRIOR_LBF, N_BASE, SPLINE_PRIOR_LBF_FT
from .residual import _clip_effects, evaluate_ext

# ---------------------------------------------------------------------------------------------
# Levenberg-Marquardt over a direction set
# ---------------------------------------------------------------------------------------------


@dataclass
class LMResult:
    """Outcome of :func:`lm`: the end point v, its evaluation and cost, iterations and evaluations,
    the stop message, convergence and its criteria, what stopped it."""

    v: np.ndarray
    ev: fit.Evaluation
    cost: float
    """0.5 (||w e||^2 + ||penalty||^2)."""
    iterations: int
    evaluations: int
    message: str
    converged: bool = False
    criteria: dict = field(default_factory=dict)
    """scaled_gradient and gn_step_sigma at the end point (:mod:`cpasjax.inference.lm`)."""
    stopped_by: str = ""


def disc_prior(moment_lbf_ft: float = SPLINE_PRIOR_LBF_FT, force_lbf: float = FORCE_PRIOR_LBF):
    """Ridge prior sd of each DISC_IDX coordinate, physical units.

    Arguments:
        moment_lbf_ft: prior sd of each moment-spline weight, lbf ft (default
            :data:`SPLINE_PRIOR_LBF_FT`).
        force_lbf: prior sd of each normal-force-spline weight, lbf (default
            :data:`FORCE_PRIOR_LBF`).

    Returns:
        (2 N_SPLINE,) array in :data:`DISC_IDX` order: ``moment_lbf_ft`` for the N_SPLINE moment
        weights, then ``force_lbf`` for the N_SPLINE force weights.
    """
    return np.array([moment_lbf_ft] * N_SPLINE + [force_lbf] * N_SPLINE)


def _ridge(v, cols, ridge_idx, prior):
    """Penalty rows and their Jacobian (over cols) for the ridge coordinates (prior: sd per
    coordinate, physical units, or one for all)."""
    if not ridge_idx:
        return np.zeros(0), np.zeros((0, len(cols)))
    scale = np.array([_SCALE[i - N_BASE] for i in ridge_idx]) / np.asarray(prior, dtype=float)
    p = v[ridge_idx] * scale
    Jp = np.zeros((len(ridge_idx), len(cols)))
    for r, i in enumerate(ridge_idx):
        if i in cols:
            Jp[r, cols.index(i)] = scale[r]
    return p, Jp


def lm(
    problem: fit.Problem,
    v0: np.ndarray,
    cols: Sequence[int],
    w: np.ndarray,
    *,
    max_iter: int = 15,
    ftol: float = 1e-4,
    ridge_idx: Sequence[int] = (),
    prior: float | np.ndarray = SPLINE_PRIOR_LBF_FT,
    start: fit.Evaluation | None = None,
    name: str = "lm",
    say: Callable[[str], None] | None = None,
    strict: bool = False,
) -> LMResult:
    """Minimise 0.5 ||w e(v)||^2 (+ ridge rows) over the unit directions ``cols`` of v with the
    project's one Levenberg-Marquardt (:func:`cpasjax.inference.minimize`: converged only when
    the scaled gradient and the remaining Gauss-Newton step are within tolerance). ``strict``:
    a small cost gain does not stop it (fit_with_effect's fits, and close_loop's refits with
    :attr:`CloseLoopOptions.strict`, the default); False (the ladder probes, the preparatory
    baseline stages, close_loop with ``strict`` off) stops at the first small gain, as a means
    to compare candidates.

    Effect coordinates are clipped into their bounds after every step; a step is scaled down
    (direction kept) so that no base coordinate moves more than 2 in u.

    Arguments:
        problem: the extended problem (:func:`evaluate_ext`).
        v0: (N_ALL,) start vector; the coordinates outside ``cols`` stay at their values.
        cols: indices into v of the free coordinates.
        w: (n_res,) weights multiplying the standardized residual (e.g.
            :func:`cpasjax.fit.stage_weights`).
        max_iter: iteration cap.
        ftol: a step gaining less than ``ftol`` x cost counts as a stall (strict: three in a row
            end the run, not converged; otherwise the first one ends it).
        ridge_idx: indices into v (a subset of ``cols``, e.g. :data:`DISC_IDX`) that get a ridge
            row ``physical value / prior`` each (default (): none).
        prior: ridge prior sd, physical units: one for all ``ridge_idx`` or one per entry
            (:func:`disc_prior`).
        start: the evaluation at ``v0`` along ``cols``, to save the first one (ignored unless its
            Jacobian has len(cols) columns).
        name: label of the progress lines and bar.
        say: where the per-iteration lines go (an :class:`cpasjax.inference.Reporter` with
            ``bar`` also draws a progress bar); None: nowhere.
        strict: see above.

    Returns:
        The :class:`LMResult`: end point v (N_ALL,), its evaluation along ``cols``, cost
        0.5 (||w e||^2 + ||ridge rows||^2), iterations, evaluations, message, converged,
        criteria and stopped_by ("branch boundary": stalled at a command-frame boundary).
    """
    cols, ridge_idx = list(cols), list(ridge_idx)
    v_full = np.asarray(v0, dtype=float).copy()
    if start is not None and start.jac.shape[1] != len(cols):
        start = None

    def embed(z):
        v = v_full.copy()
        v[cols] = z
        return v

    def bad(ev):
        if int(ev.status) != 0:
            return f"simulator status {int(ev.status)}"
        return None if ev.finite() else "non-finite residual or Jacobian"

    cap = np.array([2.0 if i < N_BASE else np.inf for i in cols])
    # close-loop's own start damping and scaling floor (its refits start from a Gauss-Newton
    # projection): the values its LM had before the unification
    tol = dataclasses.replace(
        fit.FitOptions(ftol=ftol).tolerances(), lambda0=1e-2, damping_floor=1e-9
    )
    out = inference.minimize(
        lambda z: evaluate_ext(problem, embed(z), cols),
        v_full[cols],
        w,
        bad=bad,
        prior=(lambda z: _ridge(embed(z), cols, ridge_idx, prior)) if ridge_idx else None,
        project=lambda z: _clip_effects(embed(z))[cols],
        step_cap=cap,
        cap_mode="scale",
        tol=tol,
        max_iter=max_iter,
        strict=strict,
        start=start,
        name=name,
        say=say,
        bar=name if isinstance(say, inference.Reporter) and say.bar else None,
        branch=fit.command_frame,
    )
    return LMResult(
        embed(out.z),
        out.ev,
        out.cost,
        out.iterations,
        out.evaluations,
        out.message,
        out.converged,
        out.criteria,
        out.stopped_by,
    )
