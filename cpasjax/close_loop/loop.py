"""The close-the-loop orchestrator: a short run of named stages over one context (baseline,
analysis, discrepancy with the noise model, candidates, frame search, selection), in the style of
brax's ``generalized/pipeline.py`` step."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import fit, inference
from ..config import Params
from ..inference.stats import excess_share, noise_model, q_noise_dps
from ..model.effects import (
    LIBRARY,
)
from .analysis import analyse, project_candidates, rms
from .candidates import (
    _effect_fitted,
    _fmt_shape,
    _frame_searched,
    _refit_with,
    amplitude_significance,
)
from .coords import N_BASE, effect_indices
from .discrepancy import _fit_discrepancy
from .effect_fit import _baseline_fit, _start_v
from .options import CloseLoopOptions, Fitted, _chi2, _score
from .residual import bind_target, make_ext_problem
from .selection import _fmt_rms, _select
from .stats import _base_values

if TYPE_CHECKING:
    from .options import CloseLoopResult


@dataclass(frozen=True)
class _Context:
    """What every stage reads: the flight's target, the bound problem, the options, the joint
    weights ``w`` (n_res,), N (fitted residuals), ln N, the pitch-rate noise sd (deg/s) and the
    progress sinks."""

    target: fit.Target
    problem: fit.Problem
    opt: CloseLoopOptions
    w: np.ndarray
    N: int
    lnN: float
    sigma_q: float
    say: Callable[[str], None]
    lm_say: Any

    @property
    def line(self) -> str:
        return self.problem.simulator.static_options.line


def _context(flight_or_target, options, problem) -> _Context:
    opt = options or CloseLoopOptions()
    target = (
        flight_or_target
        if isinstance(flight_or_target, fit.Target)
        else fit.target_from_flight(flight_or_target)
    )
    if problem is None:
        problem = make_ext_problem(
            target, fit.FitOptions(line=opt.line_for(target.configuration), verbose=False)
        )
    else:  # reuse its simulator (and compiled function) with this target's data
        problem = bind_target(problem, target)
    w = fit.stage_weights(target, "joint")
    N = int(np.sum(w > 0))
    lm_say = inference.Reporter(opt.say_detail, bar=opt.progress_bar) if opt.verbose else None
    return _Context(target, problem, opt, w, N, math.log(N), q_noise_dps(target), opt.say, lm_say)


def _baseline(c: _Context, v: np.ndarray) -> Fitted:
    """Stage 1: the nine base parameters fitted, then the command-frame search."""
    c.say(f"[close-loop {c.target.test_id}] stage 1/5: baseline fit (9 parameters, {c.line} line)")
    v, _, res, _ = _baseline_fit(c.problem, c.target, v, c.opt, c.lm_say, strict=c.opt.strict)

    def baseline_fitted(rc) -> Fitted:
        c2 = _chi2(rc.ev, c.w)
        return Fitted(
            "baseline",
            rc.v.copy(),
            rc.ev,
            c2,
            N_BASE,
            c2 + N_BASE * c.lnN,
            rms(c.target, rc.ev),
            {},
            _base_values(c.target, rc.v),
            rc.message,
            rc.criteria,
            converged=bool(rc.converged),
        )

    baseline, _, _ = _frame_searched(
        c.problem,
        baseline_fitted(res),
        list(range(N_BASE)),
        c.w,
        baseline_fitted,
        c.opt,
        c.lm_say,
        c.opt.max_iter,
        "baseline",
    )
    c.say(f"  baseline chi2 {baseline.chi2:.1f} (N {c.N}), rms " + _fmt_rms(baseline.rms))
    return baseline


def _analysis(c: _Context, baseline: Fitted) -> tuple[dict, dict, list[str]]:
    """Stage 2: the residual analysis and the Gauss-Newton projection onto every candidate;
    the library ranked by predicted chi^2 reduction (the projection only orders them)."""
    c.say("stage 2/5: residual analysis and projection onto the candidate library")
    proj, ev_lib = project_candidates(c.target, c.problem, baseline.v, c.w)
    analysis = analyse(c.target, c.problem, baseline.v, c.w, ev_lib)
    ranked = sorted(LIBRARY, key=lambda n: -proj[n]["predicted_chi2_reduction"])
    for n in ranked + ["spline_discrepancy", "bet_time_offset"]:
        c.say(
            f"  {n:24s} predicted chi2 reduction {proj[n]['predicted_chi2_reduction']:10.1f} "
            f"({proj[n]['fraction']:.1%})"
        )
    return proj, analysis, ranked


def _discrepancy(c: _Context, baseline: Fitted, proj: dict):
    """Stage 3: the ridge-regularised spline discrepancy, and the noise model from what it
    leaves; the baseline and the discrepancy scored with it."""
    c.say("stage 3/5: ridge-regularised spline pitch moment + normal force (joint with the base)")
    disc, shape = _fit_discrepancy(
        c.problem,
        c.target,
        baseline.v.copy(),
        "",
        c.w,
        c.lnN,
        c.opt,
        c.lm_say,
        baseline.chi2,
        baseline.rms,
        start=proj["spline_discrepancy"].pop("_ev"),
        ev_ref=baseline.ev,
    )
    noise = noise_model(disc.ev, c.w, "spline_discrepancy residual")
    baseline, disc = _score(baseline, noise, c.w), _score(disc, noise, c.w)
    disc.significance = {"excess_q_share": excess_share(baseline.rms, disc.rms, c.sigma_q)}
    c.say(
        "  noise model: tau "
        + ", ".join(f"{ch} {t:.2f}" for ch, t in noise.tau.items())
        + f" frames; N_eff {noise.n_eff:.0f} of {c.N}"
    )
    c.say(f"  discrepancy chi2 {disc.chi2:.1f} (edf {disc.k:.2f}), " + _fmt_shape(shape))
    c.say("  rms " + _fmt_rms(disc.rms))
    return baseline, disc, shape, noise


def _scored(c: _Context, f: Fitted, name: str, noise, baseline: Fitted) -> Fitted:
    f = _score(f, noise, c.w)
    f.significance = amplitude_significance(f, c.target, c.w, name, baseline.rms, c.sigma_q)
    return f


def _candidates(c: _Context, baseline: Fitted, proj: dict, ranked, noise) -> list[Fitted]:
    """Stage 4: every library effect refitted (base + effect) from its projection and the
    amplitude ladder, scored under the noise model with its physical significance."""
    n_c = len(ranked) if c.opt.n_candidates is None else c.opt.n_candidates
    c.say(f"stage 4/5: nonlinear refits of {n_c} library candidates")
    cands: list[Fitted] = []
    for n in ranked[:n_c]:
        f, _, _ = _refit_with(
            c.problem,
            c.target,
            baseline.v.copy(),
            proj[n]["_step"],
            n,
            c.w,
            baseline.chi2,
            c.lnN,
            c.opt.max_iter,
            c.lm_say,
            strict=c.opt.strict,
            ftol=c.opt.refit_ftol if c.opt.strict else 1e-4,
            ladder=c.opt.ladder,
            probe_iter=c.opt.ladder_probe_iter,
            width_ladder=c.opt.width_ladder,
        )
        f = _scored(c, f, n, noise, baseline)
        cands.append(f)
        c.say(
            f"  {n}: BIC {f.bic:.1f} (baseline {baseline.bic:.1f}), z {f.significance['z']:.1f}, "
            f"excess q share {f.significance['excess_q_share']:.0%}, q rms {f.rms['q_dps']:.3f}, "
            f"{'converged' if f.converged else 'NOT converged'}; "
            + ", ".join(f"{a}={b}" for a, b in f.parameters.items())
        )
    return cands


def _frame_search(c: _Context, baseline: Fitted, cands: list[Fitted], noise) -> list[Fitted]:
    """The command-frame search of the best few candidates that beat the baseline, and of every
    refit that stalled at a command-frame boundary (its LM cannot cross it: the next frame's
    cost is another smooth piece)."""
    beat = sorted(
        (f for f in cands if baseline.bic - f.bic > c.opt.bic_margin), key=lambda f: f.bic
    )
    k = c.opt.frame_search_candidates
    contenders = beat[:k] + [f for f in beat[k:] if f.stopped_by == "branch boundary"]
    out = list(cands)
    for f0 in contenders:
        f, _, _ = _frame_searched(
            c.problem,
            f0,
            list(range(N_BASE)) + effect_indices(f0.name),
            c.w,
            lambda rc, n=f0.name: _effect_fitted(n, rc, c.target, c.w, c.lnN),
            c.opt,
            c.lm_say,
            c.opt.max_iter,
            f0.name,
        )
        if f is not f0:
            f = _scored(c, f, f0.name, noise, baseline)
            out[cands.index(f0)] = f
            c.say(
                f"  {f0.name} after the frame search: BIC {f.bic:.1f}, z "
                f"{f.significance['z']:.1f}, excess q share "
                f"{f.significance['excess_q_share']:.0%}, q rms {f.rms['q_dps']:.3f}"
            )
    return out


def close_loop(
    flight_or_target,
    *,
    start: Params | None = None,
    options: CloseLoopOptions | None = None,
    problem: fit.Problem | None = None,
) -> CloseLoopResult:
    """Close the loop on a flight: find the residual, trace it to an effect, report before/after.

    Arguments:
        flight_or_target: a :class:`~cpasjax.io.flight.Flight`, a flight folder path, or a
            :class:`cpasjax.fit.Target`.
        start: parameters to start the baseline from (None: the options' start search).
        options: :class:`CloseLoopOptions` (None: the defaults).
        problem: an extended problem to reuse (its simulator and compiled function) with this
            target's data.

    Returns:
        A :class:`CloseLoopResult`: the baseline, the discrepancy, every library candidate
        refitted, the selection under the residuals' own noise model (:class:`NoiseModel`) with
        physical significance, and the augmented model.

    Raises:
        DataError: the flight gives no fit target (:func:`cpasjax.fit.target_from_flight`).
        OSError: a flight folder path that cannot be read (:func:`cpasjax.load_flight`).
        ValueError: ``options.line`` is not "auto", "lumped" or "massless" (no ``problem``).
    """
    t0 = time.perf_counter()
    c = _context(flight_or_target, options, problem)
    v, search = _start_v(c.problem, c.target, start, c.w, c.opt.start_search, c.say)
    baseline = _baseline(c, v)
    proj, analysis, ranked = _analysis(c, baseline)
    baseline, disc, shape, noise = _discrepancy(c, baseline, proj)
    cands = _frame_search(c, baseline, _candidates(c, baseline, proj, ranked, noise), noise)
    extra = dict(projection=proj, analysis=analysis, start_search=search, line=c.line, t0=t0)
    return _select(
        c.target,
        c.problem,
        c.opt,
        c.w,
        c.lnN,
        noise,
        c.sigma_q,
        baseline,
        disc,
        shape,
        cands,
        c.lm_say,
        extra,
    )
