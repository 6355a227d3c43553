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
    separated; name -> (start, end)."""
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
    """Residual analysis at a baseline best fit ``v`` (base only, effects off)."""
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
    """Length (s) of the segment ``ab`` inside the target's grid and fit window (0 if outside)."""
    a, b = ab
    a = max(a, float(target.t_s[0]))
    b = min(b, float(target.window_s[1]))
    return max(b - a, 0.0)


def project_candidates(
    target: fit.Target, problem: fit.Problem, v: np.ndarray, w: np.ndarray
) -> tuple[dict[str, dict[str, Any]], fit.Evaluation]:
    """Gauss-Newton predicted chi^2 reduction of each library candidate (amplitude columns,
    time fields at their defaults) augmented with the base Jacobian; plus the spline discrepancy
    (unregularised) and a BET time-offset diagnostic. Two evaluations of the compiled function."""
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
    :data:`K` columns: one call of the compiled function)."""
    amp = amplitude_indices(name)
    ev = evaluate_ext(problem, v, list(range(N_BASE)) + amp)
    r = w * ev.e
    J0 = w[:, None] * ev.jac[:, :N_BASE]
    return _gn_reduction(r, J0, w[:, None] * ev.jac[:, N_BASE:])[1]
