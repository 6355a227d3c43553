"""The close-the-loop orchestrator: baseline, analysis, discrepancy, candidates, selection."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np

from .. import fit, inference
from ..config import Params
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
from .stats import _base_values, excess_share, noise_model, q_noise_dps

if TYPE_CHECKING:
    from .options import CloseLoopResult


def close_loop(
    flight_or_target,
    *,
    start: Params | None = None,
    options: CloseLoopOptions | None = None,
    problem: fit.Problem | None = None,
) -> CloseLoopResult:
    """Baseline fit, residual analysis and projection, discrepancy, every library candidate
    refitted, selection under the residuals' own noise model (:class:`NoiseModel`) with
    physical significance, and the augmented model of a flight (or a fit.Target)."""
    t0 = time.perf_counter()
    opt = options or CloseLoopOptions()
    say = opt.say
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
    line = problem.simulator.static_options.line
    w = fit.stage_weights(target, "joint")
    N = int(np.sum(w > 0))
    lnN = math.log(N)
    sigma_q = q_noise_dps(target)
    v, search = _start_v(problem, target, start, w, opt.start_search, say)
    lm_say = inference.Reporter(opt.say_detail, bar=opt.progress_bar) if opt.verbose else None

    # 1. baseline
    say(f"[close-loop {target.test_id}] stage 1/5: baseline fit (9 parameters, {line} line)")
    v, cur, res, _ = _baseline_fit(problem, target, v, opt, lm_say, strict=opt.strict)

    def baseline_fitted(rc) -> Fitted:
        c2 = _chi2(rc.ev, w)
        return Fitted(
            "baseline",
            rc.v.copy(),
            rc.ev,
            c2,
            N_BASE,
            c2 + N_BASE * lnN,
            rms(target, rc.ev),
            {},
            _base_values(target, rc.v),
            rc.message,
            rc.criteria,
            converged=bool(rc.converged),
        )

    baseline, _, _ = _frame_searched(
        problem,
        baseline_fitted(res),
        list(range(N_BASE)),
        w,
        baseline_fitted,
        opt,
        lm_say,
        opt.max_iter,
        "baseline",
    )
    v_base, chi2_0 = baseline.v.copy(), baseline.chi2
    say(f"  baseline chi2 {chi2_0:.1f} (N {N}), rms " + _fmt_rms(baseline.rms))

    # 2. analysis + projection
    say("stage 2/5: residual analysis and projection onto the candidate library")
    proj, ev_lib = project_candidates(target, problem, v_base, w)
    analysis = analyse(target, problem, v_base, w, ev_lib)
    ranked = sorted(LIBRARY, key=lambda n: -proj[n]["predicted_chi2_reduction"])
    for n in ranked + ["spline_discrepancy", "bet_time_offset"]:
        say(
            f"  {n:24s} predicted chi2 reduction {proj[n]['predicted_chi2_reduction']:10.1f} "
            f"({proj[n]['fraction']:.1%})"
        )

    # 3. discrepancy, and the noise model from what it leaves
    say("stage 3/5: ridge-regularised spline pitch moment + normal force (joint with the base)")
    ev_s = proj["spline_discrepancy"].pop("_ev")
    disc, shape = _fit_discrepancy(
        problem,
        target,
        v_base,
        "",
        w,
        lnN,
        opt,
        lm_say,
        chi2_0,
        baseline.rms,
        start=ev_s,
        ev_ref=baseline.ev,
    )
    noise = noise_model(disc.ev, w, "spline_discrepancy residual")
    baseline, disc = _score(baseline, noise, w), _score(disc, noise, w)
    disc.significance = {"excess_q_share": excess_share(baseline.rms, disc.rms, sigma_q)}
    say(
        "  noise model: tau "
        + ", ".join(f"{c} {t:.2f}" for c, t in noise.tau.items())
        + f" frames; N_eff {noise.n_eff:.0f} of {N}"
    )
    say(f"  discrepancy chi2 {disc.chi2:.1f} (edf {disc.k:.2f}), " + _fmt_shape(shape))
    say("  rms " + _fmt_rms(disc.rms))

    # 4. candidates: every library effect (the projection only orders them)
    n_c = len(ranked) if opt.n_candidates is None else opt.n_candidates
    say(f"stage 4/5: nonlinear refits of {n_c} library candidates")
    cands: list[Fitted] = []
    for n in ranked[:n_c]:
        f, _, _ = _refit_with(
            problem,
            target,
            v_base,
            proj[n]["_step"],
            n,
            w,
            chi2_0,
            lnN,
            opt.max_iter,
            lm_say,
            strict=opt.strict,
            ftol=opt.refit_ftol if opt.strict else 1e-4,
            ladder=opt.ladder,
            probe_iter=opt.ladder_probe_iter,
        )
        f = _score(f, noise, w)
        f.significance = amplitude_significance(f, target, w, n, baseline.rms, sigma_q)
        cands.append(f)
        say(
            f"  {n}: BIC {f.bic:.1f} (baseline {baseline.bic:.1f}), z {f.significance['z']:.1f}, "
            f"excess q share {f.significance['excess_q_share']:.0%}, q rms {f.rms['q_dps']:.3f}, "
            f"{'converged' if f.converged else 'NOT converged'}; "
            + ", ".join(f"{a}={b}" for a, b in f.parameters.items())
        )
    beat = sorted((c for c in cands if baseline.bic - c.bic > opt.bic_margin), key=lambda c: c.bic)
    # the best few, and every refit that stalled at a command-frame boundary (its LM cannot
    # cross it: the next frame's cost is another smooth piece)
    contenders = beat[: opt.frame_search_candidates] + [
        c for c in beat[opt.frame_search_candidates :] if c.stopped_by == "branch boundary"
    ]
    for c in contenders:
        i = cands.index(c)
        cols = list(range(N_BASE)) + effect_indices(c.name)
        f, _, _ = _frame_searched(
            problem,
            c,
            cols,
            w,
            lambda rc, n=c.name: _effect_fitted(n, rc, target, w, lnN),
            opt,
            lm_say,
            opt.max_iter,
            c.name,
        )
        if f is not c:
            f = _score(f, noise, w)
            f.significance = amplitude_significance(f, target, w, c.name, baseline.rms, sigma_q)
            cands[i] = f
            say(
                f"  {c.name} after the frame search: BIC {f.bic:.1f}, z "
                f"{f.significance['z']:.1f}, excess q share "
                f"{f.significance['excess_q_share']:.0%}, q rms {f.rms['q_dps']:.3f}"
            )
    return _select(
        target,
        problem,
        opt,
        w,
        lnN,
        noise,
        sigma_q,
        baseline,
        disc,
        shape,
        cands,
        lm_say,
        dict(
            projection=proj,
            analysis=analysis,
            start_search=search,
            line=line,
            t0=t0,
        ),
    )
