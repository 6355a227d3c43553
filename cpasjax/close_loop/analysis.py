"""Residual analysis: per channel and segment, and the Gauss-Newton projection onto the library."""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import fit
from ..model.effects import (
    LIBRARY,
)
from .coords import (
    _COORDS,
    _SCALE,
    CATEGORY,
    DISC_IDX,
    FORCE_IDX,
    N_BASE,
    SPLINE_IDX,
    TIPOFF_HALF_WINDOW_S,
    amplitude_indices,
)
from .residual import evaluate_ext

# ---------------------------------------------------------------------------------------------
# Residual analysis
# ---------------------------------------------------------------------------------------------


def segments(target: fit.Target) -> dict[str, tuple[float, float]]:
    """The residual-analysis segments of a flight (s, t-RC): locked, deck, the tip-off window
    around ramp clear, free mated to the (observed) separation command, to physical separation,
    separated; name -> (start, end).

    The tip-off window is ramp clear - 0.2 s to ramp clear + 0.3 s
    (:data:`TIPOFF_HALF_WINDOW_S`); without an observed separation command the physical
    separation stands in for it.

    Arguments:
        target: the flight's fit target (its phase times and observed events).

    Returns:
        Segment name ("locked", "deck", "tipoff_window", "free_mated",
        "window_to_separation", "separated") -> (start, end), s t-RC, in time order; the first
        starts at -inf, the last ends at +inf.
    """
    pt = target.phase_times_s
    rc = pt["ramp_clear_s"]
    j = fit.EVENTS.index("separation_command_s")
    cmd = target.event_obs_s[j] if target.event_present[j] else pt["physical_separation_s"]
    a, b = rc - TIPOFF_HALF_WINDOW_S[0], rc + TIPOFF_HALF_WINDOW_S[1]
    return {
        "locked": (-np.inf, pt["first_motion_s"]),
        "deck": (pt["first_motion_s"], a),
        "tipoff_window": (a, b),
        "free_mated": (b, cmd),
        "window_to_separation": (cmd, pt["physical_separation_s"]),
        "separated": (pt["physical_separation_s"], np.inf),
    }


rms = fit.rms


def _time_shift_column(target: fit.Target, ev: fit.Evaluation, w: np.ndarray) -> np.ndarray:
    """d(w e)/d(tau) for data time axis shifted by tau (sim(t + tau) - data): w dsim/dt / sigma."""
    sim = np.nan_to_num(np.asarray(ev.channels, dtype=float))
    ds = np.gradient(sim, target.t_s, axis=1)
    col = np.where(target.present, ds / target.sigma, 0.0).reshape(-1)
    ev_col = np.where(target.event_present, 1.0 / target.event_sigma_s, 0.0)
    return w * np.concatenate([col, ev_col])


def _gn_reduction(r, J0, Jc):
    """chi^2 reduction predicted by Gauss-Newton when the columns Jc are added to J0."""

    def proj(J):
        if J.shape[1] == 0:
            return 0.0
        s = np.linalg.norm(J, axis=0)
        s = np.where(s > 0, s, 1.0)
        (
            Q,
            R,
        ) = np.linalg.qr(J / s)[:2]
        keep = np.abs(np.diag(R)) > 1e-10 * max(float(np.abs(np.diag(R)).max()), 1e-300)
        Q = Q[:, keep]
        return float(np.sum((Q.T @ r) ** 2))

    J = np.hstack([J0, Jc])
    s = np.linalg.norm(J, axis=0)
    s = np.where(s > 0, s, 1.0)
    step = np.linalg.lstsq(J / s, -r, rcond=None)[0] / s
    return proj(J) - proj(J0), step[J0.shape[1] :]


def analyse(
    target: fit.Target, problem: fit.Problem, v: np.ndarray, w: np.ndarray, ev_lib=None
) -> dict[str, Any]:
    """Residual analysis at a baseline best fit ``v`` (base only, effects off).

    Arguments:
        target: the flight's fit target.
        problem: the extended problem bound to ``target``.
        v: (N_ALL,) the baseline's extended vector.
        w: (n_res,) weights of the residual (the joint stage weights).
        ev_lib: an evaluation at ``v`` to take the residual from (:func:`project_candidates`'
            second value); None: one evaluation here.

    Returns:
        A dict: "per_channel": for every channel with data, "chi2" (its weighted chi^2), per
        :func:`segments` segment its "share" of that chi^2 and the "rms_std" / "mean_std" of the
        standardized (unweighted) residual there, in sigmas; "concentrated_in" (the segment of
        the largest share) and "densest" (the largest share per second of :func:`seg_len`).
        "q_spectrum": "dominant_hz" (Hz), the frequency of the largest non-DC peak of the
        pitch-rate residual's spectrum after ramp clear (mean removed, Hann window), and
        "amplitude_dps" (deg/s), its sinusoid amplitude; NaN with 16 frames or fewer.
        "segments_s": the :func:`segments` of the flight.
    """
    e = ev_lib.e if ev_lib is not None else evaluate_ext(problem, v, ()).e
    C, N = len(fit.CHANNELS), target.t_s.size
    we = (w * e)[: C * N].reshape(C, N)
    seg = segments(target)
    t = target.t_s
    per_channel: dict[str, Any] = {}
    for i, c in enumerate(fit.CHANNELS):
        if not target.present[i].any():
            continue
        tot = float(np.sum(we[i] ** 2))
        rows = {}
        for s, (a, b) in seg.items():
            m = (t >= a) & (t < b) & target.present[i]
            raw = np.where(m, np.nan_to_num(e[i * N : (i + 1) * N]), 0.0)
            rows[s] = {
                "share": float(np.sum(we[i][m] ** 2) / tot) if tot > 0 else 0.0,
                "rms_std": float(np.sqrt(np.sum(raw**2) / max(m.sum(), 1))),
                "mean_std": float(np.sum(raw) / max(m.sum(), 1)),
            }
        dens = {s: rows[s]["share"] / max(seg_len(seg[s], target), 1e-3) for s in rows}
        per_channel[c] = {
            "chi2": tot,
            "segments": rows,
            "concentrated_in": max(rows, key=lambda s: rows[s]["share"]),
            "densest": max(dens, key=dens.get),
        }
    # spectrum of the q residual after ramp clear
    iq = fit.CHANNELS.index("q_dps")
    m = target.present[iq] & (t >= target.phase_times_s["ramp_clear_s"])
    spec = {"dominant_hz": float("nan"), "amplitude_dps": float("nan")}
    if m.sum() > 16:
        rq = (e[iq * N : (iq + 1) * N] * target.sigma[iq])[m]
        rq = rq - rq.mean()
        dt = float(np.median(np.diff(t[m])))
        F = np.abs(np.fft.rfft(rq * np.hanning(rq.size)))
        f = np.fft.rfftfreq(rq.size, dt)
        k = 1 + int(np.argmax(F[1:]))
        spec = {"dominant_hz": float(f[k]), "amplitude_dps": float(2 * F[k] / rq.size * 2)}
    return {"per_channel": per_channel, "q_spectrum": spec, "segments_s": seg}


def seg_len(ab, target):
    """Length (s) of the segment ``ab`` inside the target's grid and fit window (0 if outside).

    Arguments:
        ab: (start, end), s t-RC (a :func:`segments` value; infinite ends allowed).
        target: the flight's fit target (first frame time, fit window).

    Returns:
        The length, s (float, >= 0), of ``ab`` clipped to [first frame, end of the fit window].
    """
    a, b = ab
    a = max(a, float(target.t_s[0]))
    b = min(b, float(target.window_s[1]))
    return max(b - a, 0.0)


def project_candidates(
    target: fit.Target, problem: fit.Problem, v: np.ndarray, w: np.ndarray
) -> tuple[dict[str, dict[str, Any]], fit.Evaluation]:
    """Gauss-Newton predicted chi^2 reduction of each library candidate (amplitude columns,
    time fields at their defaults) augmented with the base Jacobian; plus the spline discrepancy
    (unregularised) and a BET time-offset diagnostic. Two evaluations of the compiled function.

    Arguments:
        target: the flight's fit target.
        problem: the extended problem bound to ``target``.
        v: (N_ALL,) the baseline's extended vector (effects off).
        w: (n_res,) weights of the residual (the joint stage weights).

    Returns:
        (projection, ev_lib). ``projection``: for each library effect "predicted_chi2_reduction"
        (weighted chi^2), "fraction" (of the baseline chi^2), "category", "gn_step" (coordinate
        name -> Gauss-Newton step of its amplitude, physical units) and "_step" (the same step,
        coordinate units, as :func:`amplitude_indices` orders it); "spline_discrepancy": the
        reduction, fraction and category, "moment_only_chi2_reduction" and
        "normal_force_only_chi2_reduction", and "_ev" (the evaluation along base +
        :data:`DISC_IDX`); "bet_time_offset": the reduction, fraction, category and "gn_step"
        {"offset_s": s} of shifting the data's time axis. ``ev_lib``: the evaluation at ``v``
        along the base and every library amplitude column.
    """
    lib_cols = sorted({i for n in LIBRARY for i in amplitude_indices(n)})
    base = list(range(N_BASE))
    ev_lib = evaluate_ext(problem, v, base + lib_cols)
    ev_spl = evaluate_ext(problem, v, base + DISC_IDX)
    r = w * ev_lib.e
    chi2 = float(r @ r)
    J0 = w[:, None] * ev_lib.jac[:, :N_BASE]
    out: dict[str, dict[str, Any]] = {}
    for n in LIBRARY:
        idx = [N_BASE + lib_cols.index(i) for i in amplitude_indices(n)]
        Jc = w[:, None] * ev_lib.jac[:, idx]
        red, step = _gn_reduction(r, J0, Jc)
        out[n] = {
            "predicted_chi2_reduction": red,
            "fraction": red / chi2 if chi2 > 0 else 0.0,
            "category": CATEGORY[n],
            "gn_step": {
                _COORDS[i - N_BASE][0]
                + ("" if _COORDS[i - N_BASE][1] is None else f"[{_COORDS[i - N_BASE][1]}]"): float(
                    s * _SCALE[i - N_BASE]
                )
                for i, s in zip(amplitude_indices(n), step, strict=True)
            },
            "_step": step,
        }
    Js = w[:, None] * ev_spl.jac[:, N_BASE:]
    red, _ = _gn_reduction(r, J0, Js)
    out["spline_discrepancy"] = {
        "predicted_chi2_reduction": red,
        "fraction": red / chi2,
        "category": CATEGORY["spline_discrepancy"],
    }
    for part, idx in (("moment", SPLINE_IDX), ("normal_force", FORCE_IDX)):
        cols_p = [N_BASE + DISC_IDX.index(i) for i in idx]
        out["spline_discrepancy"][f"{part}_only_chi2_reduction"] = _gn_reduction(
            r, J0, w[:, None] * ev_spl.jac[:, cols_p]
        )[0]
    tc = _time_shift_column(target, ev_lib, w)[:, None]
    red, step = _gn_reduction(r, J0, tc)
    out["bet_time_offset"] = {
        "predicted_chi2_reduction": red,
        "fraction": red / chi2,
        "category": CATEGORY["bet_time_offset"],
        "gn_step": {"offset_s": float(step[0])},
    }
    out["spline_discrepancy"]["_ev"] = ev_spl
    return out, ev_lib


def project_effect(problem: fit.Problem, v: np.ndarray, w: np.ndarray, name: str) -> np.ndarray:
    """The Gauss-Newton step of the library effect ``name``'s amplitude coordinates (with the base
    columns beside them), as :func:`project_candidates` gives it, from one evaluation (at most
    :data:`K` columns: one call of the compiled function).

    Arguments:
        problem: the extended problem.
        v: (N_ALL,) the baseline's extended vector.
        w: (n_res,) weights of the residual.
        name: a library effect.

    Returns:
        (len(amplitude_indices(name)),) the step of the effect's amplitude coordinates,
        coordinate units (physical / scale), in :func:`amplitude_indices` order.

    Raises:
        KeyError: ``name`` is not a library effect.
    """
    amp = amplitude_indices(name)
    ev = evaluate_ext(problem, v, list(range(N_BASE)) + amp)
    r = w * ev.e
    J0 = w[:, None] * ev.jac[:, :N_BASE]
    return _gn_reduction(r, J0, w[:, None] * ev.jac[:, N_BASE:])[1]
