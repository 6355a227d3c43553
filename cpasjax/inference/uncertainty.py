"""Parameter uncertainty of an output-error fit, honest for coloured residuals.

Both the reconstruction fit (:func:`cpasjax.fit.covariance`) and the close-the-loop effect fits
use :func:`output_error_covariance`. Notation: ``G`` = d(w e)/dx, the weighted Jacobian in
physical parameter units (rows = residual entries, columns = parameters); ``r`` = w e, the
weighted standardized residual; rows come in blocks: one block per measured channel (its frames in
time order) and one block of event-time residuals.

- ``white``: cov = s^2 M^-1 B M^-1, M = G^T G, B = G^T W^2 G ... for 0/1 weights s^2 M^-1: the
  Cramer-Rao bound with the residual variance s^2 pooled over every entry. It assumes the
  residuals are independent. They are not: model error makes them coloured (correlated over
  tenths of a second), and then this bound is too small, often by several times.
- ``output-error`` (Morelli & Klein, "Aircraft System Identification", Sec. 6.5; the correction
  for coloured residuals): cov = M^-1 (sum_c sum_i sum_j G_ci^T R_c(i - j) G_cj) M^-1, with the
  residual autocorrelation R_c(k) estimated per channel c from the fit's own residuals. The lag
  sum is truncated at L_c = 2 x the first lag where the normalised autocorrelation falls below
  ``RHO_CUT`` (capped at ``MAX_LAG_FRAMES`` and a third of the block), with Bartlett weights
  (1 - k / (L_c + 1)) so the estimate stays positive semi-definite. With white residuals it
  equals the white bound (R_c(k) = 0 for k > 0) up to the per-channel variances. Event-time
  residuals are single entries: treated as independent with their own pooled variance.

``sigma`` is the output-error value everywhere in the product; ``sigma_white`` is kept beside it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

METHOD = (
    "output-error covariance corrected for coloured residuals (Morelli & Klein): per-channel "
    "residual autocorrelation, Bartlett window"
)
RHO_CUT = 0.05
MAX_LAG_FRAMES = 300
SV_RTOL = 1e-10


def _pinv_sym(M: np.ndarray) -> np.ndarray:
    """Pseudo-inverse of a symmetric PSD matrix after column scaling (drops directions below
    SV_RTOL of the largest)."""
    d = np.sqrt(np.maximum(np.diag(M), 0.0))
    d = np.where(d > 0, d, 1.0)
    Ms = M / np.outer(d, d)
    w, V = np.linalg.eigh(Ms)
    keep = w > SV_RTOL * max(float(w.max(initial=0.0)), 1e-300)
    winv = np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)
    return (V * winv) @ V.T / np.outer(d, d)


def autocorrelation_lag(r: np.ndarray, used: np.ndarray) -> tuple[np.ndarray, int]:
    """Biased autocovariance R(k), k = 0..L, of the residual entries ``r`` (zero where not
    ``used``) and the truncation lag L (see module doc).

    R(k) = sum_t x_t x_(t+k) / n_used, x = ``r`` with the unused entries zeroed. L is twice the
    first lag where R(k) / R(0) < :data:`RHO_CUT`, at most k_max = min(:data:`MAX_LAG_FRAMES`,
    max(n_used // 3, 1), n - 1) (k_max where it never falls below).

    Arguments:
        r: (n,) one block's residual entries in time order (frames).
        used: (n,) bool, the entries that count.

    Returns:
        (acov, L): ``acov`` (L + 1,) numpy array R(0..L), in the squared unit of ``r``; ``L``
        int, frames. With fewer than 3 used entries ``([sum(r^2) / max(n_used, 1)], 0)`` (over
        every entry of ``r``), and ``(R(0:1), 0)`` where R(0) <= 0.
    """
    n_used = int(used.sum())
    n = r.size
    if n_used < 3:
        return np.array([float(np.sum(r * r)) / max(n_used, 1)]), 0
    x = np.where(used, r, 0.0)
    k_max = int(min(MAX_LAG_FRAMES, max(n_used // 3, 1), n - 1))
    # biased estimator over the block (unused entries are zeros, so they add nothing)
    f = np.fft.rfft(x, 2 * n)
    acov = np.fft.irfft(f * np.conj(f), 2 * n)[: k_max + 1] / n_used
    if acov[0] <= 0:
        return acov[:1], 0
    rho = acov / acov[0]
    below = np.flatnonzero(rho[1:] < RHO_CUT)
    first = int(below[0]) + 1 if below.size else k_max
    lag = int(min(2 * first, k_max))
    return acov[: lag + 1], lag


def _lagged_cross(G: np.ndarray, k: int) -> np.ndarray:
    """sum_t G[t]^T G[t + k] (p x p)."""
    if k == 0:
        return G.T @ G
    return G[:-k].T @ G[k:]


def output_error_covariance(
    G: np.ndarray,
    w: np.ndarray,
    e: np.ndarray,
    blocks: Sequence[tuple[int, int, str]],
    n_params: int,
) -> dict:
    """Covariances of the parameters of a weighted least-squares output-error fit.

    The fit minimises 0.5 ||w e||^2; at the optimum a residual perturbation moves the estimate by
    M^-1 H^T e with M = G^T G and H = w G, so cov = M^-1 H^T Cov(e) H M^-1. ``white`` takes
    Cov(e) = s^2 I (s^2 pooled from e over the used entries); the output-error value
    takes Cov(e) block-Toeplitz per channel, from the autocorrelation of the standardized residual
    e over the channel's used frames (module doc).

    Arguments:
        G: (n, p) weighted Jacobian d(w e)/dx in physical units.
        w: (n,) weights (0 = entry not used).
        e: (n,) standardized residual at the optimum.
        blocks: (start, stop, name) row ranges; the name ``"events"`` marks the block of
            independent scalar residuals, every other block is a channel's frames in time order.
        n_params: number of fitted parameters (degrees of freedom of s^2).

    Returns:
        dict with ``cov`` (output-error), ``cov_white``, ``s2`` (pooled variance of e),
        ``lags`` (truncation lag per channel, frames) and ``method``.
    """
    used = w > 0
    n = int(used.sum())
    s2 = float(np.sum(e[used] ** 2) / max(n - n_params, 1))
    M = G.T @ G
    Minv = _pinv_sym(M)
    H = np.where(used[:, None], w[:, None] * G, 0.0)
    cov_white = s2 * Minv @ (H.T @ H) @ Minv
    p = G.shape[1]
    B = np.zeros((p, p))
    lags: dict[str, int] = {}
    dof = max(n, 1) / max(n - n_params, 1)  # the small-sample factor of s^2
    for start, stop, name in blocks:
        Hb, eb, ub = H[start:stop], np.where(used[start:stop], e[start:stop], 0.0), used[start:stop]
        if not ub.any():
            continue
        if name == "events":
            B += dof * float(np.sum(eb[ub] ** 2) / ub.sum()) * (Hb.T @ Hb)
            continue
        acov, lag = autocorrelation_lag(eb, ub)
        acov = dof * acov
        lags[name] = lag
        B += acov[0] * (Hb.T @ Hb)
        for k in range(1, lag + 1):
            c = _lagged_cross(Hb, k)
            B += (1.0 - k / (lag + 1.0)) * acov[k] * (c + c.T)
    cov = Minv @ B @ Minv
    cov = 0.5 * (cov + cov.T)
    return {
        "cov": cov,
        "cov_white": 0.5 * (cov_white + cov_white.T),
        "s2": s2,
        "lags": lags,
        "method": METHOD,
    }


def identifiability(G: np.ndarray, names: Sequence[str], n_worst: int = 3) -> dict:
    """Which parameter combinations the data determine: singular values of the column-scaled
    weighted Jacobian and the worst-determined directions in parameter names.

    Columns are scaled to unit norm, so a singular value is the sensitivity of the residual to a
    unit relative move along that direction; the ratio to the largest one (``relative``) is what
    the table shows. ``combination`` lists the direction's components above 0.2 in magnitude
    (the direction is in scaled units: a component says how much of that parameter, relative
    to its own scale ``column_scale``, the direction moves).

    Arguments:
        G: (n, p) weighted Jacobian d(w e)/dx in physical units.
        names: (p,) the parameters' names, column order of ``G``.
        n_worst: how many of the smallest singular values' directions to list.

    Returns:
        dict: ``names`` (list); ``relative_singular_values`` (descending, relative to the
        largest); ``condition_number`` (largest / smallest singular value; 1 with no column);
        ``column_scale`` (p,) the column norms (1 for a zero column); ``worst_directions``: up
        to ``n_worst`` dicts, smallest singular value first, with ``relative_singular_value``,
        ``combination`` (name -> component, |component| > 0.2, largest first) and
        ``direction`` (the (p,) unit right singular vector, its largest component positive).
    """
    scale = np.linalg.norm(G, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    _, S, Vt = np.linalg.svd(G / scale, full_matrices=False)
    smax = float(S.max()) if S.size else 1.0
    worst = []
    for j in np.argsort(S)[: min(n_worst, S.size)]:
        v = Vt[j] * np.sign(Vt[j][np.argmax(np.abs(Vt[j]))])
        comb = {names[i]: float(v[i]) for i in np.argsort(-np.abs(v)) if abs(v[i]) > 0.2}
        worst.append(
            {
                "relative_singular_value": float(S[j] / smax),
                "combination": comb,
                "direction": [float(x) for x in v],
            }
        )
    return {
        "names": list(names),
        "relative_singular_values": [float(s / smax) for s in S],
        "condition_number": float(smax / max(float(S.min()), 1e-300)) if S.size else 1.0,
        "column_scale": [float(s) for s in scale],
        "worst_directions": worst,
    }
