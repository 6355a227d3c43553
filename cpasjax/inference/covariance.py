"""The one covariance of fitted coordinates: the output-error bound corrected for coloured
residuals (:mod:`cpasjax.inference.uncertainty`) beside the plain s^2 (J^T J)^-1, with the flags
an analyst reads (at a bound, large relative sigma, strong correlation, tiny singular value)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np

from ..config import PARAM_NAMES
from . import uncertainty
from .problem import Evaluation, residual_blocks
from .space import Bounds, dphysical_du, to_physical

AT_BOUND_FRACTION = 1e-3


SV_RTOL = 1e-10


SV_FLAG = 1e-3


REL_SIGMA_MAX = 0.5


CORR_MAX = 0.95


def covariance(
    ev: Evaluation,
    w: np.ndarray,
    u: np.ndarray,
    free: np.ndarray,
    bounds: Bounds,
    error_scale: np.ndarray | None = None,
    channels: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Covariance of the free parameters at ``u``, in physical units.

    ``cov`` / ``sigma``: the output-error covariance corrected for coloured residuals
    (:func:`cpasjax.inference.uncertainty.output_error_covariance`, per-channel residual
    autocorrelation);
    ``cov_white`` / ``sigma_white``: the plain s^2 (J^T J)^-1 bound (for 0/1 weights; in general
    s^2 M^-1 G^T W^2 G M^-1), s^2 = sum of the squared standardized residuals over the used
    entries (w > 0) / (n - p), which assumes independent residuals and is too small when they
    are coloured. Also ``identifiability`` (singular directions), ``lags`` (autocorrelation
    truncation per channel, frames), flags of poorly determined parameters. ``error_scale``
    (n_res,): where the fit's weights are the stage weights divided by it (the model-form
    weights, :func:`cpasjax.fit.model_form_error_scale`), see :func:`covariance_of`.

    Arguments:
        ev: the :class:`~cpasjax.inference.problem.Evaluation` at ``u``: ``e`` (n_res,) the
            standardized residual, ``jac`` (n_res, 9) its Jacobian d e / d u.
        w: (n_res,) the fit's weights of ``e`` (0: entry not used).
        u: (9,) unconstrained coordinates of all nine parameters, PARAM_NAMES order.
        free: (9,) bool, the fitted parameters (the others are held and get no covariance).
        bounds: the physical bounds that map ``u`` to the parameters
            (:func:`~cpasjax.inference.space.to_physical`).
        error_scale: (n_res,) >= 1, or None (the weights are the stage weights).
        channels: the target's channel names (:attr:`~cpasjax.inference.problem.Target.channels`,
            the residual's blocks); None: the planar :data:`~cpasjax.inference.problem.CHANNELS`.

    Returns:
        dict: :func:`covariance_of`'s entries over the p free parameters (``names``, ``cov``
        and ``cov_white`` (p, p) in PARAM_UNITS products, ``sigma`` / ``sigma_white`` name ->
        float, ``corr`` (p, p), ``s2``, ``method``, ``lags``, ``identifiability``), plus
        ``singular_values`` (the column-scaled weighted Jacobian's, relative to the largest,
        descending) and ``flags``: name -> list of texts (at a bound, relative sigma above
        :data:`REL_SIGMA_MAX`, |corr| above :data:`CORR_MAX`, tiny singular value) for the
        flagged parameters only. With no free parameter: empty arrays and dicts, ``s2`` NaN,
        ``identifiability`` None.
    """
    idx = np.flatnonzero(free)
    p = idx.size
    x = np.asarray(to_physical(jnp.asarray(u), bounds))
    lo, hi = np.asarray(bounds.lo), np.asarray(bounds.hi)
    names = [PARAM_NAMES[i] for i in idx]
    out: dict[str, Any] = {"names": names, "flags": {}}
    if p == 0:
        out.update(
            cov=np.zeros((0, 0)),
            cov_white=np.zeros((0, 0)),
            sigma={},
            sigma_white={},
            method=uncertainty.METHOD,
            lags={},
            identifiability=None,
            corr=np.zeros((0, 0)),
            s2=float("nan"),
            singular_values=[],
        )
        return out
    D = dphysical_du(u, bounds)[idx]
    Jx = (w[:, None] * ev.jac[:, idx]) / D[None, :]  # d(w e)/dx
    core = covariance_of(Jx, w, ev.e, names, error_scale, channels)
    corr = core["corr"]
    sig = np.array([core["sigma"][k] for k in names])
    scale = np.linalg.norm(Jx, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    _, S, Vt = np.linalg.svd(Jx / scale, full_matrices=False)
    smax = float(S.max()) if S.size else 0.0
    flags: dict[str, list[str]] = {k: [] for k in names}
    for j, k in enumerate(names):
        i = idx[j]
        rng = hi[i] - lo[i]
        frac = (x[i] - lo[i]) / rng
        if frac < AT_BOUND_FRACTION or frac > 1.0 - AT_BOUND_FRACTION:
            flags[k].append("at a bound")
        # scale of "relative": |value|, but at least 5 % of the range (values near 0); a time
        # (t_inflation) is judged against 5 % of its range only
        ref = 0.05 * rng if k == "t_inflation_s" else max(abs(x[i]), 0.05 * rng)
        if sig[j] > REL_SIGMA_MAX * ref:
            flags[k].append(f"relative sigma {sig[j] / ref:.0%} > {REL_SIGMA_MAX:.0%}")
        for m in range(p):
            if m != j and abs(corr[j, m]) > CORR_MAX:
                flags[k].append(f"|corr| with {names[m]} = {abs(corr[j, m]):.3f} > {CORR_MAX}")
    for s_i, v in zip(S, Vt, strict=True):
        if s_i <= SV_FLAG * smax:
            for j in np.flatnonzero(np.abs(v) > 0.3):
                flags[names[j]].append(f"tiny singular value {s_i / smax:.1e} (relative)")
    out.update(
        core,
        singular_values=[float(s / smax) for s in S],
        flags={k: v for k, v in flags.items() if v},
    )
    return out


def covariance_of(
    Jx: np.ndarray,
    w: np.ndarray,
    e: np.ndarray,
    names: Sequence[str],
    error_scale: np.ndarray | None = None,
    channels: Sequence[str] | None = None,
) -> dict:
    """The one covariance of a fit's coordinates (reconstruction and close-the-loop alike).

    ``error_scale`` (n_res,) >= 1: the residual's standard deviation in sensor sigmas, entry by
    entry, when it is more than the sensor noise (the model-form output spread) and the fit's
    weights ``w`` are the stage weights divided by it. Cov(e) is then diag(a) R diag(a) with R
    the autocorrelation of the rescaled residual e / a, which is what is stationary: the
    output-error sum is taken over e / a with the weights w a.

    Arguments:
        Jx: (n_res, p) d(w e)/dx of the weighted standardized residual in the coordinates'
            physical units.
        w: (n_res,) the fit's weights (0: entry not used).
        e: (n_res,) the standardized residual at the optimum (frames channel-major, then the
            events: :func:`cpasjax.inference.problem.residual_blocks`).
        names: (p,) the coordinates' names, column order of ``Jx``.
        error_scale: (n_res,) ``a`` >= 1 as above, or None (the weights are the stage weights).
        channels: the residual's channel blocks, as :func:`covariance`.

    Returns:
        dict: ``names`` (list); ``cov`` (p, p) / ``sigma`` (name -> float): the output-error
        covariance corrected for the residuals' autocorrelation per channel
        (:func:`cpasjax.inference.uncertainty.output_error_covariance`, the honest one);
        ``cov_white`` / ``sigma_white``: the plain s^2 (J^T J)^-1; ``corr`` (p, p, from
        ``cov``; 0 where a sigma is 0); ``s2``, ``method``, ``lags`` as
        :func:`~cpasjax.inference.uncertainty.output_error_covariance`; and ``identifiability``
        (:func:`~cpasjax.inference.uncertainty.identifiability`, singular directions in these
        names). Units: products of the coordinates' physical units.
    """
    names = list(names)
    if error_scale is not None:
        a = np.asarray(error_scale, dtype=float)
        w, e = w * a, np.asarray(e, dtype=float) / a
    blocks = residual_blocks(e.size, channels)
    oe = uncertainty.output_error_covariance(Jx, w, e, blocks, len(names))
    cov, cov_white = oe["cov"], oe["cov_white"]
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    sig_white = np.sqrt(np.maximum(np.diag(cov_white), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sig, sig)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    return {
        "names": names,
        "cov": cov,
        "cov_white": cov_white,
        "sigma": {k: float(x) for k, x in zip(names, sig, strict=True)},
        "sigma_white": {k: float(x) for k, x in zip(names, sig_white, strict=True)},
        "corr": corr,
        "s2": oe["s2"],
        "method": oe["method"],
        "lags": oe["lags"],
        "identifiability": uncertainty.identifiability(Jx, names),
    }
