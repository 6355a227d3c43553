"""The spline discrepancy (moment + normal force) and where its gain lies in time."""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import fit
from .analysis import rms, segments
from .candidates import _ridge_gn_start, spline_shape
from .coords import _SCALE, DISC_IDX, N_BASE, amplitude_indices, effect_indices, values_dict
from .options import Fitted, _chi2
from .refit import disc_prior, lm
from .residual import evaluate_ext
from .stats import _base_values


def chi2_gain(target: fit.Target, w: np.ndarray, ev_ref, ev_new) -> dict[str, Any]:
    """Where in time a model improves on a reference: per-frame chi^2 gain (all channels),
    smoothed over 0.2 s; its peak time (t-RC) and the share of the gain in each event segment.

    Arguments:
        target: the flight's fit target (frame times, :func:`segments`).
        w: (n_res,) weights of the residual.
        ev_ref: the reference evaluation (its residual ``e``).
        ev_new: the improved model's evaluation.

    Returns:
        A dict: "peak_time_s" (s t-RC, where the smoothed gain is largest), "total" (the summed
        gain, weighted chi^2; event residuals not counted), "segment_share" (segment name ->
        share of the total; 0 where the total is not positive), and the private "_t"
        (N_FRAMES_PAD,) frame times and "_gain" (N_FRAMES_PAD,) per-frame gain (unsmoothed).
    """
    C, N = len(fit.CHANNELS), target.t_s.size
    r0 = np.nan_to_num(w * ev_ref.e)[: C * N].reshape(C, N)
    r1 = np.nan_to_num(w * ev_new.e)[: C * N].reshape(C, N)
    g = np.sum(r0 * r0 - r1 * r1, axis=0)
    t = target.t_s
    k = max(1, int(round(0.2 / float(np.median(np.diff(t))))))
    gs = np.convolve(g, np.ones(k) / k, mode="same")
    tot = float(np.sum(g))
    share = {}
    for name, (a, b) in segments(target).items():
        m = (t >= a) & (t < b)
        share[name] = float(np.sum(g[m]) / tot) if tot > 0 else 0.0
    return {
        "peak_time_s": float(t[int(np.argmax(gs))]),
        "total": tot,
        "segment_share": share,
        "_t": t,
        "_gain": g,
    }


PROFILE_SHARE = 0.5
"""A time-localised library effect whose nested spline finds more structure is reported as
"profile differs from the library form" when at least this share of the nested spline's chi^2
gain lies inside the effect's own active window (:func:`active_window_s`)."""


def active_window_s(name: str, values: dict[str, Any], target: fit.Target):
    """Time window (s, t-RC) where a time-localised library effect acts: a pulse's centre +-3
    widths, the downdraft's deck phase (first motion to ramp clear); None for the effects that
    are not localised in time (offsets, sensor terms).

    Arguments:
        name: a library effect.
        values: its fitted values (field name -> value, :func:`values_dict`; the pulse's
            ``*_center_s`` and ``*_width_s``, s).
        target: the flight's fit target (observed phase times, for the downdraft).

    Returns:
        (start, end), s t-RC, or None.
    """
    if name == "tipoff_moment":
        c, w = values["tipoff_center_s"], values["tipoff_width_s"]
        return c - 3.0 * w, c + 3.0 * w
    if name == "chute_axial_force":
        c, w = values["chute_axial_center_s"], values["chute_axial_width_s"]
        return c - 3.0 * w, c + 3.0 * w
    if name == "chute_downdraft":
        pt = target.phase_times_s
        return float(pt["first_motion_s"]), float(pt["ramp_clear_s"])
    return None


def window_share(gain: dict[str, Any], window) -> float:
    """Share of a :func:`chi2_gain`'s total inside ``window`` (0 without one).

    Arguments:
        gain: a :func:`chi2_gain` result (its "total", "_t" and "_gain").
        window: (start, end), s t-RC, ends included; None: no window.

    Returns:
        The share (float; 0 when ``window`` is None or the total is not positive; per-frame
        gains may be negative, so it may lie outside [0, 1]).
    """
    if window is None or gain["total"] <= 0:
        return 0.0
    t, g = gain["_t"], gain["_gain"]
    m = (t >= window[0]) & (t <= window[1])
    return float(np.sum(g[m]) / gain["total"])


def _fit_discrepancy(
    problem,
    target,
    v0,
    effect,
    w,
    lnN,
    opt,
    lm_say,
    chi2_ref,
    rms_ref,
    start=None,
    ev_ref=None,
    alt=None,
) -> tuple[Fitted, dict[str, Any]]:
    """Ridge-regularised spline moment + normal force fitted jointly with the base (and with the
    library ``effect``'s coordinates when given: the nested adequacy test) from ``v0``; the
    spline dof counted as trace((A + R)^-1 A) over the spline columns. ``alt``: (v, objective)
    of another feasible start (the discrepancy alone, for the nested fit): the fit is run from
    both and the end point with the lower objective chi^2 + ridge kept, so the nested fit ends
    no worse than either of its parts."""
    lib = effect_indices(effect) if effect else []
    cols = list(range(N_BASE)) + lib + DISC_IDX
    n0 = N_BASE + len(lib)
    prior = disc_prior(opt.spline_prior_lbf_ft, opt.force_prior_lbf)
    kw = dict(
        max_iter=opt.max_iter,
        ridge_idx=DISC_IDX,
        prior=prior,
        name="discrepancy",
        strict=opt.strict,
        ftol=opt.refit_ftol if opt.strict else 1e-4,
    )
    started_from = "given"
    if start is not None:  # GN step from the evaluation at v0 along cols
        v_gn = _ridge_gn_start(v0, cols, start, w, prior)
        rd = lm(problem, v_gn, cols, w, say=lm_say, **kw)
        if rd.cost > 0.5 * chi2_ref:  # the GN start was worse than v0: restart there
            rd = lm(problem, v0, cols, w, say=lm_say, start=start, **kw)
    else:
        rd = lm(problem, v0, cols, w, say=lm_say, **kw)
    if alt is not None:
        # also from the other part (the discrepancy alone, library amplitude zero): the end
        # point with the lower objective, so the nested fit ends no worse than either part
        v_alt = np.asarray(alt[0], dtype=float).copy()
        times = [i for i in lib if i not in amplitude_indices(effect)]
        v_alt[times] = v0[times]  # the library effect's times; its amplitude stays at zero
        r2 = lm(problem, v_alt, cols, w, say=lm_say, **kw)
        if int(r2.ev.status) == 0 and r2.ev.finite() and r2.cost < rd.cost:
            rd, started_from = r2, "discrepancy"
    ev_d = rd.ev if rd.ev.jac.shape[1] == len(cols) else evaluate_ext(problem, rd.v, cols)
    Jw = w[:, None] * ev_d.jac
    A = Jw.T @ Jw
    Rr = np.zeros_like(A)
    for j, i in enumerate(DISC_IDX):
        Rr[n0 + j, n0 + j] = (_SCALE[i - N_BASE] / prior[j]) ** 2
    M = np.linalg.solve(A + Rr, A)
    edf_spline = float(np.trace(M[n0:, n0:]))
    k = n0 + edf_spline
    chi2_d = _chi2(ev_d, w)
    shape = spline_shape(rd.v)
    shape["objective"] = 2.0 * rd.cost
    shape["started_from"] = started_from
    shape["effective_dof"] = edf_spline
    shape["prior_sd_lbf_ft"] = opt.spline_prior_lbf_ft
    shape["force_prior_sd_lbf"] = opt.force_prior_lbf
    rms_d = rms(target, ev_d)
    rel = {c: (rms_ref[c] - rms_d[c]) / rms_ref[c] for c in rms_d if rms_ref.get(c, 0) > 0}
    shape["fixes_channel"] = max(rel, key=rel.get) if rel else None
    if ev_ref is not None:
        shape["chi2_gain"] = chi2_gain(target, w, ev_ref, ev_d)
    params = values_dict(rd.v, effect) if effect else {}
    params |= {
        "moment_spline_lbf_ft": shape["weights_lbf_ft"],
        "force_spline_lbf": shape["force_weights_lbf"],
        "peak_time_s": shape["peak_time_s"],
        "peak_lbf_ft": shape["peak_lbf_ft"],
        "force_peak_time_s": shape["force_peak_time_s"],
        "force_peak_lbf": shape["force_peak_lbf"],
        "effective_dof": edf_spline,
    }
    if ev_ref is not None:
        params["gain_peak_time_s"] = shape["chi2_gain"]["peak_time_s"]
    name = f"{effect}+spline_discrepancy" if effect else "spline_discrepancy"
    fitted = Fitted(
        name,
        rd.v,
        ev_d,
        chi2_d,
        k,
        chi2_d + k * lnN,
        rms_d,
        params,
        _base_values(target, rd.v),
        rd.message,
        rd.criteria,
        converged=bool(rd.converged),
    )
    return fitted, shape
