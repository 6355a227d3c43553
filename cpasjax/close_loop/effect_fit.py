"""A reconstruction with a library effect switched on (the effect as a model option)."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import jax.numpy as jnp
import numpy as np

from .. import fit, inference
from ..config import PARAM_NAMES, PARAM_UNITS, Params
from ..errors import DataError
from ..model.effects import (
    EFFECT_PARAMS,
    LIBRARY,
)
from .analysis import project_effect, rms
from .candidates import _effect_fitted, _frame_searched, _refit_with
from .coords import N_BASE, effect_indices
from .options import CloseLoopOptions, Fitted, _chi2
from .refit import lm
from .residual import _clip_effects, bind_target, evaluate_ext, initial_v, make_ext_problem
from .selection import _fmt_rms
from .stats import _base_values, _coord_names_scales, effect_covariance

# ---------------------------------------------------------------------------------------------
# A reconstruction with a library effect switched on (the effect as a model option)
# ---------------------------------------------------------------------------------------------


@dataclass
class EffectFit:
    """Staged fit of the 9 base parameters, then a joint fit with one library effect."""

    test_id: str
    effect: str
    baseline: Fitted
    fitted: Fitted
    sigmas: dict[str, float]
    """1-sigma of every fitted coordinate (base names; effect fields, vectors as name[i])."""
    correlation_names: list[str]
    correlation: np.ndarray
    event_time_errors_s: dict[str, float]
    converged: bool
    message: str
    evaluations: int
    wall_s: float
    target: fit.Target = field(repr=False)
    sigmas_white: dict[str, float] = field(default_factory=dict)
    """The plain s^2 (J^T W J)^-1 bound (independent residuals assumed): a lower bound."""
    uncertainty: dict = field(default_factory=dict)
    """Method, residual-autocorrelation lags per channel, identifiability."""
    line: str = "massless"
    frames: fit.FrameSearch | None = None
    """The command-frame search after the joint fit (None: not run)."""
    start_search: fit.StartSearch | None = None
    """The start search before the declared-model fit (None: a start was given or it is off)."""
    weights: np.ndarray | None = field(default=None, repr=False)
    """(n_res,) the weights of the baseline and effect fits, their costs and the uncertainty:
    the joint stage weights divided by the model-form error scale at the baseline's end point
    (:func:`cpasjax.fit.model_form_error_scale`; None: the plain joint stage weights)."""

    def to_dict(self) -> dict[str, Any]:
        """fit.json layout (+ "effect" and the declared-model baseline for comparison).

        Returns:
            A dict: "flight", "parameters" (per base parameter value, sigma, sigma_white, unit,
            free), "effect" (name, description, per field value, sigma, sigma_white, unit;
            vectors as lists), "correlation" (names, matrix), "rms", "event_time_errors_s",
            "converged", "message", "iterations" (None), "evaluations", "wall_s", "bic",
            "declared_model" (rms, parameters, bic), "uncertainty", "identifiability",
            "convergence", "command_frame_search" and "start_search".
        """

        params = {
            k: {
                "value": self.fitted.base_values[k],
                "sigma": self.sigmas.get(k),
                "sigma_white": self.sigmas_white.get(k),
                "unit": PARAM_UNITS[k],
                "free": True,
            }
            for k in PARAM_NAMES
        }
        fields, units, _, desc = EFFECT_PARAMS[self.effect]
        eff = {}
        for f, u in zip(fields, units, strict=True):
            val = self.fitted.parameters[f]
            if isinstance(val, list):
                sig = [self.sigmas.get(f"{f}[{i}]") for i in range(len(val))]
                sw = [self.sigmas_white.get(f"{f}[{i}]") for i in range(len(val))]
            else:
                sig, sw = self.sigmas.get(f), self.sigmas_white.get(f)
            eff[f] = {"value": val, "sigma": sig, "sigma_white": sw, "unit": u}
        return {
            "flight": self.test_id,
            "parameters": params,
            "effect": {"name": self.effect, "description": desc, "parameters": eff},
            "correlation": {
                "names": self.correlation_names,
                "matrix": np.asarray(self.correlation).tolist(),
            },
            "rms": self.fitted.rms,
            "event_time_errors_s": self.event_time_errors_s,
            "converged": self.converged,
            "message": self.message,
            "iterations": None,
            "evaluations": self.evaluations,
            "wall_s": self.wall_s,
            "bic": self.fitted.bic,
            "declared_model": {
                "rms": self.baseline.rms,
                "parameters": self.baseline.base_values,
                "bic": self.baseline.bic,
            },
            "uncertainty": fit.uncertainty_doc(self.uncertainty),
            "identifiability": self.uncertainty.get("identifiability"),
            "convergence": {
                "stopped_by": "criteria" if self.converged else "see message",
                "criteria": {
                    "scaled_gradient": {
                        "value": self.fitted.criteria.get("scaled_gradient"),
                        "tol": fit.FitOptions().gradient_sigma,
                    },
                    "gn_step_sigma": {
                        "value": self.fitted.criteria.get("gn_step_sigma"),
                        "tol": fit.FitOptions().step_sigma,
                    },
                },
            },
            "command_frame_search": None if self.frames is None else self.frames.to_dict(),
            "start_search": None if self.start_search is None else self.start_search.to_dict(),
        }


def _start_v(problem, target, start, w, search_on: bool, say):
    """Extended start vector (effects at their defaults) and the start search
    (:func:`cpasjax.fit.search_start`, when no start is given and the search is on)."""
    search = None
    if start is None and search_on:

        def cost_of(p):
            v = initial_v(fit.to_unconstrained(fit.params_to_vector(p), target.bounds))
            ev = evaluate_ext(problem, v)
            return 0.5 * _chi2(ev, w) if int(ev.status) == 0 else math.inf

        say("start search (Table 2 aero rows)")
        search = fit.search_start(cost_of, target.nominal, target.bounds, say=say)
        say(f"  start from {search.labels[search.chosen]}")
        start = search.start
    start = target.nominal if start is None else start
    return initial_v(fit.to_unconstrained(fit.params_to_vector(start), target.bounds)), search


def _baseline_fit(problem, target, v, opt: CloseLoopOptions, lm_say, strict=False):
    """The declared-model baseline: :data:`cpasjax.fit.DEFAULT_STAGES` and each of
    :data:`cpasjax.fit.ALTERNATIVE_STAGES` from ``v`` (their shared leading stages run once),
    the lowest joint-weighted end cost kept, as :func:`cpasjax.fit.fit` does; one joint stage
    with ``opt.baseline_stages`` off. Returns (v, evaluation, last LM result, evaluations)."""
    n_eval = 0
    seqs = [fit.JOINT_ONLY]
    if opt.baseline_stages:
        seqs = fit.sequences_to_run(fit.DEFAULT_STAGES, fit.ALTERNATIVE_STAGES)
    w_joint = fit.stage_weights(target, "joint")

    def step(state, st):
        nonlocal n_eval
        res = lm(
            problem,
            state[0],
            [PARAM_NAMES.index(k) for k in st.free],
            fit.stage_weights(target, st.weighting),
            max_iter=int(round(opt.max_iter * st.iter_factor)),
            name=f"baseline {st.name}",
            say=lm_say,
            ftol=st.ftol or 1e-4,
            strict=st.strict and strict,
        )
        n_eval += res.evaluations
        return res.v, res.ev, res

    ends = fit.run_sequences(seqs, (v, None, None), step)
    costs = [
        0.5 * _chi2(ev, w_joint) if int(ev.status) == 0 and ev.finite() else math.inf
        for _, ev, _ in ends
    ]
    best = fit.choose_sequence(costs)
    if len(seqs) > 1:
        opt.say(
            "  baseline stage sequences: "
            + "; ".join(
                f"{', '.join(s.name for s in seq)} cost {c:.6e}" + (" (taken)" if i == best else "")
                for i, (seq, c) in enumerate(zip(seqs, costs, strict=True))
            )
        )
    v, cur, res = ends[best]
    return v, cur, res, n_eval


def effect_cost_profile(
    res: EffectFit, problem: fit.Problem | None = None, *, direction: int = 0, points=None
) -> dict:
    """:func:`cpasjax.fit.profile_direction` of a :func:`fit_with_effect` result: the cost along
    its worst-determined direction (base parameters and effect fields together).

    Arguments:
        res: the :func:`fit_with_effect` result (its end point, Jacobian, weights, sigmas,
            correlation and identifiability).
        problem: an extended problem to reuse (bound here to ``res.target``); None: a new one
            with ``res.line``.
        direction: which worst-determined direction (0: the worst).
        points: displacements along it, in honest sigmas of the combination; None:
            :data:`cpasjax.fit.PROFILE_POINTS`.

    Returns:
        The :func:`cpasjax.fit.profile_direction` dict: the combination, its honest and white
        sigmas (scaled units), s2, and per point the cost change in units of s^2 beside the
        white quadratic model and the physical displacement (None cost where the simulation
        fails); one evaluation per point.

    Raises:
        ValueError: the fit has no worst-determined direction number ``direction``.
    """
    target = res.target
    problem = (
        make_ext_problem(target, fit.FitOptions(line=res.line, verbose=False))
        if problem is None
        else bind_target(problem, target)
    )
    w = res.weights if res.weights is not None else fit.stage_weights(target, "joint")
    v0 = res.fitted.v
    cols = list(range(N_BASE)) + effect_indices(res.effect)
    names, dxs = _coord_names_scales(v0, cols, target.bounds)
    Jx = (w[:, None] * res.fitted.ev.jac) / dxs[None, :]
    cost0 = fit._cost(res.fitted.ev.e, w)
    s2 = 2.0 * cost0 / max(int(np.sum(w > 0)) - len(names), 1)
    x0 = np.asarray(fit.to_physical(jnp.asarray(v0[:N_BASE]), target.bounds))
    lo, hi = np.asarray(target.bounds.lo), np.asarray(target.bounds.hi)

    def cost_at(dx):
        v = v0.copy()
        x = x0.copy()
        for j, (k, i) in enumerate(zip(names, cols, strict=True)):
            if i < N_BASE:
                x[i] += dx[k]
            else:
                v[i] += dx[k] / dxs[j]
        x = np.clip(x, lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))
        v[:N_BASE] = fit.to_unconstrained(x, target.bounds)
        ev = evaluate_ext(problem, _clip_effects(v), ())
        return fit._cost(ev.e, w) if ev.finite() and int(ev.status) == 0 else None

    kw = {} if points is None else {"points": points}
    return fit.profile_direction(
        res.uncertainty.get("identifiability") or {},
        res.sigmas,
        res.correlation_names,
        res.correlation,
        Jx,
        s2,
        cost0,
        cost_at,
        direction=direction,
        **kw,
    )


def fit_with_effect(
    flight_or_target,
    effect: str,
    *,
    start: Params | None = None,
    options: CloseLoopOptions | None = None,
    problem: fit.Problem | None = None,
) -> EffectFit:
    """Reconstruction with the library ``effect`` on: the declared model's staged fit, then the 9
    parameters and the effect's fields jointly (starting from the Gauss-Newton projection of the
    residual onto the effect). Same compiled function as :func:`close_loop`.

    The joint fit starts from the projection (and from the amplitude ladder,
    :attr:`CloseLoopOptions.ladder`), runs to the convergence criteria, and is followed by the
    command-frame search; with ``options.model_form`` the model-form covariance is added to the
    sigmas.

    Arguments:
        flight_or_target: a :class:`~cpasjax.io.flight.Flight`, a flight folder path, or a
            :class:`cpasjax.fit.Target`.
        effect: the library effect (:data:`cpasjax.model.effects.LIBRARY`).
        start: parameters to start the declared-model fit from (None: the options' start
            search, else the target's nominal parameters).
        options: :class:`CloseLoopOptions` (None: the defaults).
        problem: an extended problem to reuse (its simulator and compiled function) with this
            target's data; None: a new one with the options' line model.

    Returns:
        An :class:`EffectFit`: the declared-model baseline, the joint fit, honest and white
        sigmas, correlation, event time errors, convergence and the command-frame search.

    Raises:
        DataError: ``effect`` is not a library effect, or the flight gives no fit target
            (:func:`cpasjax.fit.target_from_flight`).
        OSError: a flight folder path that cannot be read (:func:`cpasjax.load_flight`).
        ValueError: ``options.line`` is not "auto", "lumped" or "massless" (no ``problem``).
    """
    if effect not in EFFECT_PARAMS:
        raise DataError(
            "--effect", None, f"{effect!r} is not a library effect", "one of " + ", ".join(LIBRARY)
        )
    t0 = time.perf_counter()
    opt = options or CloseLoopOptions()
    target = (
        flight_or_target
        if isinstance(flight_or_target, fit.Target)
        else fit.target_from_flight(flight_or_target)
    )
    problem = (
        make_ext_problem(target, fit.FitOptions(line=opt.line_for(target.configuration)))
        if problem is None
        else bind_target(problem, target)
    )
    line = problem.simulator.static_options.line
    w = fit.stage_weights(target, "joint")
    lnN = math.log(int(np.sum(w > 0)))
    v, search = _start_v(problem, target, start, w, opt.start_search, opt.say)
    lm_say = inference.Reporter(opt.say_detail, bar=opt.progress_bar) if opt.verbose else None
    opt.say(f"[fit {target.test_id} + {effect}] 1/3: declared-model staged fit")
    v_base, ev0, res0, n_eval = _baseline_fit(problem, target, v, opt, lm_say, strict=True)
    err_scale, mf_weights = None, None
    if opt.model_form and opt.model_form_weights and int(ev0.status) == 0 and ev0.finite():
        # the fit's noise model: the declared model's output spread under its model-form terms
        # (fit.FitOptions.model_form_weights), fixed at the baseline's end point
        forms = fit.model_forms_for(line)
        opt.say("  model-form weights: " + ", ".join(f.name for f in forms))

        def residual_with(alt, v=v_base):
            return np.asarray(evaluate_ext(fit.variant_problem(problem, alt)[0], v, ()).e)

        err_scale, mf_weights = fit.model_form_error_scale(residual_with, np.asarray(ev0.e), forms)
        n_eval += sum(len(f.alternatives) for f in forms)
        w = w / err_scale
        res0 = lm(
            problem,
            v_base,
            list(range(N_BASE)),
            w,
            max_iter=opt.max_iter,
            name="baseline 3-joint (model-form weights)",
            say=lm_say,
            ftol=1e-4,
            strict=True,
        )
        n_eval += res0.evaluations
        v_base, ev0 = res0.v, res0.ev
    chi2_0 = _chi2(ev0, w)
    baseline = Fitted(
        "baseline",
        v_base,
        ev0,
        chi2_0,
        N_BASE,
        chi2_0 + N_BASE * lnN,
        rms(target, ev0),
        {},
        _base_values(target, v_base),
        res0.message,
    )
    opt.say(f"  declared model: rms {_fmt_rms(baseline.rms)}")
    opt.say(f"2/3: Gauss-Newton projection of the residual onto {effect}")
    step = project_effect(problem, v_base, w, effect)
    fitted, n_fit, cols = _refit_with(
        problem,
        target,
        v_base,
        step,
        effect,
        w,
        chi2_0,
        lnN,
        2 * opt.max_iter,
        lm_say,
        strict=True,
        ladder=opt.ladder,
        probe_iter=opt.ladder_probe_iter,
    )
    n_eval += n_fit
    # a consistent held frame is the declared logic's trajectory too
    fitted, frames, n_fs = _frame_searched(
        problem,
        fitted,
        cols,
        w,
        lambda rc: _effect_fitted(effect, rc, target, w, lnN),
        dataclasses.replace(opt, strict=True),
        lm_say,
        2 * opt.max_iter,
        effect,
        ftol=1e-4,
    )
    n_eval += n_fs
    n_eval += 1  # the projection (project_effect)
    unc = effect_covariance(fitted.ev, w, fitted.v, cols, target.bounds, err_scale)
    mf = None
    if opt.model_form and int(fitted.ev.status) == 0 and fitted.ev.finite():
        forms = fit.model_forms_for(line)
        opt.say("model-form terms: " + ", ".join(f.name for f in forms))
        _, dxs = _coord_names_scales(fitted.v, cols, target.bounds)
        mf = fit.model_form_terms(
            lambda alt: evaluate_ext(fit.variant_problem(problem, alt)[0], fitted.v, ()).e,
            np.asarray(fitted.ev.e),
            w[:, None] * np.asarray(fitted.ev.jac),
            w,
            dxs,
            unc["names"],
            forms,
        )
        unc = fit.with_model_form(unc, mf)
    names, sig, corr = unc["names"], unc["sigma"], unc["corr"]
    ev_err = fit.event_time_errors(target, fitted.ev)
    converged = fitted.message.startswith("converged") and int(fitted.ev.status) == 0
    opt.say(
        f"  {effect}: {', '.join(f'{a}={b}' for a, b in fitted.parameters.items())}; "
        f"rms {_fmt_rms(fitted.rms)}; BIC {fitted.bic:.1f} (declared {baseline.bic:.1f})"
    )
    return EffectFit(
        test_id=target.test_id,
        effect=effect,
        baseline=baseline,
        fitted=fitted,
        sigmas=sig,
        correlation_names=names,
        correlation=corr,
        event_time_errors_s=ev_err,
        converged=converged,
        message=fitted.message,
        evaluations=n_eval,
        wall_s=time.perf_counter() - t0,
        target=target,
        sigmas_white=unc["sigma_white"],
        uncertainty={k: unc[k] for k in ("method", "lags", "identifiability")}
        | {
            "sigma_output_error": unc.get("sigma_output_error"),
            "model_form": None if mf is None else mf["terms"],
            "model_form_weights": mf_weights,
        },
        line=line,
        frames=frames,
        start_search=search,
        weights=None if err_scale is None else w,
    )
