"""Candidate refits: projected and ladder starts, command-frame search, physical significance."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import fit
from ..inference.stats import excess_share
from ..model.effects import (
    N_SPLINE,
    SPLINE_SPAN_S,
    cubic_bspline_basis,
    spline_centers_s,
    spline_support_s,
)
from .analysis import rms
from .coords import (
    _BOUNDS,
    _SCALE,
    DISC_IDX,
    FORCE_IDX,
    N_BASE,
    SPLINE_IDX,
    amplitude_indices,
    effect_indices,
    values_dict,
    width_indices,
)
from .options import CloseLoopOptions, Fitted, _chi2
from .refit import _ridge, lm
from .residual import _clip_effects
from .stats import _base_values, effect_covariance

if TYPE_CHECKING:
    from .refit import LMResult


def _ridge_gn_start(v, cols, ev, w, prior):
    """One regularised Gauss-Newton step from v (base steps capped at 2 in u)."""
    p, Jp = _ridge(v, cols, DISC_IDX, prior)
    J = np.vstack([w[:, None] * ev.jac, Jp])
    r = np.concatenate([w * ev.e, p])
    A = J.T @ J
    d = np.maximum(np.diag(A), 1e-12 * float(np.diag(A).max()))
    delta = np.linalg.solve(A + 1e-3 * np.diag(d), -(J.T @ r))
    big = float(np.max(np.abs(delta[:N_BASE])))
    if big > 2.0:
        delta = delta * (2.0 / big)
    out = v.copy()
    out[cols] += delta
    return _clip_effects(out)


def spline_shape(v: np.ndarray) -> dict[str, Any]:
    """Fitted discrepancy histories on t-RC: the pitch moment (lbf ft) and the body-z normal
    force (lbf), their weights and when each peaks.

    Arguments:
        v: (N_ALL,) extended vector (its :data:`SPLINE_IDX` and :data:`FORCE_IDX` coordinates).

    Returns:
        A dict of lists and floats: "weights_lbf_ft" and "force_weights_lbf" (N_SPLINE each),
        "knot_centers_s" (N_SPLINE basis centres, s t-RC), "t_s" (743 times over the splines'
        support, s t-RC) with "moment_lbf_ft" and "force_lbf" there, "peak_time_s" /
        "peak_lbf_ft" (time and signed value of the largest |moment|) and "force_peak_time_s" /
        "force_peak_lbf" (the same for the force).
    """

    wts = v[SPLINE_IDX] * _SCALE[SPLINE_IDX[0] - N_BASE]
    fw = v[FORCE_IDX] * _SCALE[FORCE_IDX[0] - N_BASE]
    ts = np.round(np.linspace(*spline_support_s(), 743), 6)
    B = np.stack([np.asarray(cubic_bspline_basis(t, *SPLINE_SPAN_S, N_SPLINE)) for t in ts])
    m, f = B @ wts, B @ fw
    k, kf = int(np.argmax(np.abs(m))), int(np.argmax(np.abs(f)))
    return {
        "weights_lbf_ft": [float(a) for a in wts],
        "force_weights_lbf": [float(a) for a in fw],
        "knot_centers_s": [float(a) for a in spline_centers_s()],
        "t_s": [float(a) for a in ts],
        "moment_lbf_ft": [float(a) for a in m],
        "force_lbf": [float(a) for a in f],
        "peak_time_s": float(ts[k]),
        "peak_lbf_ft": float(m[k]),
        "force_peak_time_s": float(ts[kf]),
        "force_peak_lbf": float(f[kf]),
    }


FLAT_STEP = 0.05
"""A projected amplitude step below this (coordinate units, i.e. a twentieth of the effect's
scale) counts as a cost flat at zero: the refit then also starts from +-FLAT_START."""
FLAT_START = 0.5


def _refit_with(
    problem,
    target,
    v_base,
    step,
    name,
    w,
    chi2_0,
    lnN,
    max_iter,
    lm_say,
    strict=False,
    ftol=1e-4,
    ladder: Sequence[float] = (),
    probe_iter: int = CloseLoopOptions.ladder_probe_iter,
    width_ladder: Sequence[float] = (),
):
    """LM over the base + ``name``'s coordinates from the projected start ``v_base + step``
    (restarting at the baseline when that start is worse); where the projection is flat at zero
    (an effect whose first-order signature vanishes there, e.g. a displaced line of action)
    also from non-zero amplitudes +-FLAT_START; then from the amplitude ``ladder``
    (:func:`ladder_starts`, probed for ``probe_iter`` iterations each); then, for a pulse, from
    the ``width_ladder`` (:func:`width_starts` of the best end point so far, probed alike); the
    cheapest end point. Returns (Fitted, evaluations, cols)."""
    amp = amplitude_indices(name)
    cols = list(range(N_BASE)) + effect_indices(name)

    def run(vs, label):
        return lm(
            problem,
            _clip_effects(vs),
            cols,
            w,
            max_iter=max_iter,
            name=label,
            say=lm_say,
            strict=strict,
            ftol=ftol,
        )

    def probe(vs, label, n):
        return lm(problem, _clip_effects(vs), cols, w, max_iter=n, name=label, say=lm_say)

    vc = v_base.copy()
    vc[amp] += step
    rc = run(vc, name)
    n_eval = rc.evaluations
    if _chi2(rc.ev, w) > chi2_0:  # the projected start was worse: restart at the baseline
        rc = run(v_base, name)
        n_eval += rc.evaluations
    if float(np.max(np.abs(step), initial=0.0)) < FLAT_STEP:
        for sign in (1.0, -1.0):
            vs = v_base.copy()
            vs[amp] += sign * FLAT_START
            r2 = run(vs, f"{name} (start {sign * FLAT_START:+g})")
            n_eval += r2.evaluations
            if _usable(r2) and r2.cost < rc.cost:
                rc = r2
    if ladder:
        rc, n = _ladder_refit(rc, v_base, step, amp, ladder, probe_iter, run, name, probe)
        n_eval += n
    if width_ladder and width_indices(name) and _usable(rc):
        rc, n = _width_refit(rc, name, width_ladder, probe_iter, run, probe)
        n_eval += n
    return _effect_fitted(name, rc, target, w, lnN), n_eval, cols


def _usable(r: LMResult) -> bool:
    return int(r.ev.status) == 0 and r.ev.finite()


def ladder_starts(step: np.ndarray, levels: Sequence[float]) -> list[np.ndarray]:
    """Amplitude starts (coordinate units) at the ``levels`` along the projected step's direction
    (the diagonal where the projection is flat), both signs, the projection's sign first; a start
    within 0.5 units of the projected one is left out.

    Arguments:
        step: (n_amp,) the Gauss-Newton step of the effect's amplitude coordinates (coordinate
            units, :func:`cpasjax.close_loop.project_effect`); a norm below :data:`FLAT_STEP`
            counts as flat.
        levels: the start amplitudes, coordinate units (the Euclidean norm of each start).

    Returns:
        The starts, (n_amp,) arrays of amplitude offsets (coordinate units), for each level
        +level then -level along the direction; those within 0.5 of ``step`` omitted.
    """
    step = np.asarray(step, dtype=float)
    nrm = float(np.linalg.norm(step))
    d = step / nrm if nrm >= FLAT_STEP else np.ones_like(step) / np.sqrt(step.size)
    out = []
    for a in levels:
        for s in (1.0, -1.0):
            x = s * a * d
            if np.linalg.norm(x - step) > 0.5:
                out.append(x)
    return out


def width_starts(v: np.ndarray, name: str, factors: Sequence[float]) -> list[np.ndarray]:
    """Starts of ``name``'s pulse at its width in ``v`` times each of ``factors`` (clipped to the
    width's bounds), every amplitude divided by the same ratio so that the pulse keeps its impulse
    (amplitude x width); a factor that the bounds bring back to the width in ``v`` is left out.
    [] for an effect without a width (:func:`width_indices`).

    Arguments:
        v: (N_ALL,) the end point whose pulse width and amplitude are rescaled.
        name: a library effect.
        factors: width multipliers (e.g. 0.5, 2.0).

    Returns:
        One (N_ALL,) start vector per factor kept: ``v`` with the width coordinates set to the
        clipped width and the amplitude coordinates divided by the width ratio.

    Raises:
        KeyError: ``name`` is not a library effect.
    """
    wi = np.asarray(width_indices(name), dtype=int)
    if wi.size == 0:
        return []
    v = np.asarray(v, dtype=float)
    amp = amplitude_indices(name)
    lo, hi = (_BOUNDS[wi - N_BASE] / _SCALE[wi - N_BASE, None]).T
    out = []
    for a in factors:
        w_new = np.clip(v[wi] * a, lo, hi)
        ratio = float(w_new[0] / v[wi[0]])
        if abs(ratio - 1.0) < 1e-6:
            continue
        vs = v.copy()
        vs[wi] = w_new
        vs[amp] = v[amp] / ratio
        out.append(vs)
    return out


def _probe_and_continue(rc, starts, probe_iter, run, probe, run_label):
    """Each of ``starts`` ((label, v) pairs) probed for ``probe_iter`` LM iterations; the
    cheapest usable probe, when it beats ``rc``, run on to convergence (``run_label``) and the
    cheaper of the two kept. Returns (the cheapest LMResult, evaluations)."""
    n_eval, best = 0, None
    for label, vs in starts:
        r = probe(vs, label, probe_iter)
        n_eval += r.evaluations
        if _usable(r) and (best is None or r.cost < best.cost):
            best = r
    if best is None or best.cost >= rc.cost:
        return rc, n_eval
    if not best.converged:
        r = run(best.v, run_label)
        n_eval += r.evaluations
        best = r if _usable(r) and r.cost <= best.cost else best
    return best, n_eval


def _width_refit(rc, name, factors, probe_iter, run, probe):
    """The pulse-width ladder (:attr:`CloseLoopOptions.width_ladder`): starts at the widths of
    :func:`width_starts` of ``rc``'s end point, each probed for ``probe_iter`` iterations, the
    cheapest probe that beats ``rc`` run on to convergence: the amplitude ladder moves the size
    along the projected direction only, and a pulse's cost has separate minima in its duration.
    Returns (the cheapest LMResult, evaluations)."""
    i0 = width_indices(name)[0]
    starts = [
        (f"{name} (width start x{float(vs[i0]) / float(rc.v[i0]):.3g})", vs)
        for vs in width_starts(rc.v, name, factors)
    ]
    return _probe_and_continue(rc, starts, probe_iter, run, probe, f"{name} (width)")


def _ladder_refit(rc, v_base, step, amp, levels, probe_iter, run, name, probe):
    """The amplitude ladder (:attr:`CloseLoopOptions.ladder`): each start probed for
    ``probe_iter`` iterations, the cheapest probe that beats ``rc`` run on to convergence.
    Returns (the cheapest LMResult, evaluations)."""
    starts = []
    for x in ladder_starts(step, levels):
        vs = v_base.copy()
        vs[amp] += x
        starts.append((f"{name} (ladder start {', '.join(f'{a:+.3g}' for a in x)})", vs))
    return _probe_and_continue(rc, starts, probe_iter, run, probe, f"{name} (ladder)")


def _frame_searched(
    problem, f: Fitted, cols, w, make_fitted, opt, lm_say, max_iter, label, ftol=None
):
    """``f`` after the command-frame search (:func:`fit.frame_search`): neighbouring frames
    refitted with the command held, a consistent (or observed) cheaper one taken. Returns
    (Fitted, search, evaluations)."""
    n_eval = 0
    if not opt.frame_search or int(f.ev.status) != 0 or not f.ev.finite():
        return f, None, 0
    observed_s = fit.observed_command_s(problem)

    def refit(transform, f_from):
        nonlocal n_eval
        rc = lm(
            transform(problem),
            f_from.v,
            cols,
            w,
            max_iter=max_iter,
            name=f"{label} held frame",
            say=lm_say,
            strict=opt.strict,
            ftol=ftol or (opt.refit_ftol if opt.strict else 1e-4),
        )
        n_eval += rc.evaluations
        f_new = make_fitted(rc)
        return f_new, f_new.ev, 0.5 * f_new.chi2, f_new.message

    opt.say(f"  {label}: command-frame search (up to {opt.frame_search} frames each way)")
    f_new, _, _, frames = fit.frame_search(
        refit,
        f,
        f.ev,
        0.5 * f.chi2,
        max_frames=opt.frame_search,
        say=opt.say,
        observed_s=observed_s,
    )
    f_new.frame_search = frames.to_dict()
    return f_new, frames, n_eval


def amplitude_significance(
    f: Fitted, target: fit.Target, w: np.ndarray, name: str, rms_ref: dict, sigma_q: float
) -> dict[str, Any]:
    """Is the fitted library effect ``name`` physically there? Its amplitude in honest sigmas
    (output-error covariance of the joint fit; the Mahalanobis norm over the amplitude
    components) and the share of the excess pitch-rate error it removes (:func:`excess_share`
    against ``rms_ref``).

    Arguments:
        f: the fit over the base + ``name``'s coordinates (its ``ev.jac`` along those columns).
        target: the flight's fit target (the parameter bounds).
        w: (n_res,) weights of the residual.
        name: the library effect.
        rms_ref: RMS per channel of the reference fit (the baseline), BET units.
        sigma_q: pitch-rate sensor-noise sd, deg/s (:func:`cpasjax.inference.stats.q_noise_dps`).

    Returns:
        A dict: "excess_q_share" (float); "z" (honest sigmas from zero); "amplitude"
        (coordinate name -> fitted amplitude, physical units), "sigma" and "sigma_white" of
        those amplitudes, "sigma_all" (the honest sigma of every fitted coordinate, base
        included). Only "excess_q_share" and "z" = NaN where ``f.ev`` has no Jacobian over
        exactly those columns or is not finite.

    Raises:
        KeyError: ``name`` is not a library effect.
    """
    cols = list(range(N_BASE)) + effect_indices(name)
    amp = amplitude_indices(name)
    out: dict[str, Any] = {"excess_q_share": excess_share(rms_ref, f.rms, sigma_q)}
    if f.ev.jac is None or f.ev.jac.shape[1] != len(cols) or not f.ev.finite():
        return out | {"z": float("nan")}
    unc = effect_covariance(f.ev, w, f.v, cols, target.bounds)
    pos = [cols.index(i) for i in amp]
    C = unc["cov"][np.ix_(pos, pos)]
    a = f.v[amp] * _SCALE[np.asarray(amp) - N_BASE]
    z = float(np.sqrt(max(float(a @ np.linalg.pinv(C) @ a), 0.0)))
    names = [unc["names"][j] for j in pos]
    return out | {
        "z": z,
        "amplitude": {k: float(x) for k, x in zip(names, a, strict=True)},
        "sigma": {k: unc["sigma"][k] for k in names},
        "sigma_white": {k: unc["sigma_white"][k] for k in names},
        "sigma_all": unc["sigma"],
    }


def is_supported(baseline: Fitted, f: Fitted, opt: CloseLoopOptions) -> bool:
    """A library fit that may be named: it lowers the BIC by more than the margin, its amplitude
    is ``opt.significance_sigma`` honest sigmas from zero, and it removes ``opt.min_excess_share``
    of the excess pitch-rate error.

    Arguments:
        baseline: the scored baseline fit.
        f: a scored library fit (with its :func:`amplitude_significance` in ``significance``).
        opt: the options giving the margin and the thresholds (``bic_margin``,
            ``significance_sigma``, ``min_excess_share``).

    Returns:
        True when all three hold (a missing "z" or "excess_q_share" counts as 0).
    """
    sig = f.significance
    return bool(
        baseline.bic - f.bic > opt.bic_margin
        and sig.get("z", 0.0) >= opt.significance_sigma
        and sig.get("excess_q_share", 0.0) >= opt.min_excess_share
    )


def _effect_fitted(name: str, rc: LMResult, target, w, lnN) -> Fitted:
    """Fitted of an LM run over the base + library effect ``name``'s coordinates."""
    chi2_c = _chi2(rc.ev, w)
    k = N_BASE + len(effect_indices(name))
    return Fitted(
        name,
        rc.v,
        rc.ev,
        chi2_c,
        k,
        chi2_c + k * lnN,
        rms(target, rc.ev),
        values_dict(rc.v, name),
        _base_values(target, rc.v),
        rc.message,
        rc.criteria,
        converged=bool(rc.converged),
        stopped_by=rc.stopped_by,
    )


def _fmt_shape(sh: dict[str, Any]) -> str:
    out = (
        f"moment peak {sh['peak_lbf_ft']:.0f} lbf ft at t-RC {sh['peak_time_s']:+.2f} s, normal "
        f"force peak {sh['force_peak_lbf']:.0f} lbf at t-RC {sh['force_peak_time_s']:+.2f} s; "
        f"it mostly fixes {sh['fixes_channel']}"
    )
    if "chi2_gain" in sh:
        g = sh["chi2_gain"]
        seg = max(g["segment_share"], key=g["segment_share"].get)
        out += (
            f", its chi2 gain peaks at t-RC {g['peak_time_s']:+.2f} s "
            f"({g['segment_share'][seg]:.0%} in {seg})"
        )
    return out
