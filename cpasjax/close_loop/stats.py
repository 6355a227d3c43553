"""Statistics that do not count correlated residuals as independent: the noise model, BIC,
excess share, the honest covariance of the fitted coordinates."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import jax.numpy as jnp
import numpy as np

from .. import fit, uncertainty
from ..config import PARAM_NAMES
from .coords import _COORDS, N_BASE

# ---------------------------------------------------------------------------------------------
# Statistics that do not count correlated residuals as independent
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NoiseModel:
    """Effective sample size of the weighted residual, per channel (issue 14).

    The same estimator as the honest uncertainties (:func:`cpasjax.uncertainty.
    autocorrelation_lag`): per channel the autocovariance of ``w e`` at the most flexible fit
    (the spline discrepancy: what is left once the structure is explained), truncated at its
    lag L with Bartlett weights; the integrated autocorrelation time
    ``tau = 1 + 2 sum_k (1 - k/(L+1)) rho(k)`` (>= 1, frames) says how many residuals carry one
    independent one. Every model is scored with the same noise model: chi^2_eff = sum over
    channels chi^2_c / tau_c (+ events), N_eff = sum N_c / tau_c (+ events), and
    BIC = chi^2_eff + k ln N_eff. White residuals give tau = 1: the plain BIC."""

    tau: dict[str, float]
    n_used: dict[str, int]
    source: str
    factor: np.ndarray = field(repr=False)
    """1 / tau of each residual entry (0 where unused)."""

    @property
    def n_eff(self) -> float:
        return float(sum(n / self.tau.get(c, 1.0) for c, n in self.n_used.items()))

    def chi2(self, ev, w) -> float:
        r = np.nan_to_num(w * ev.e, nan=0.0)
        return float(np.sum(self.factor * r * r))

    def bic(self, ev, w, k: float) -> tuple[float, float]:
        """(chi^2_eff, BIC) of a fit with ``k`` effective parameters."""
        c = self.chi2(ev, w)
        return c, c + k * math.log(max(self.n_eff, 2.0))

    def to_dict(self) -> dict[str, Any]:
        return {
            "tau_frames": self.tau,
            "n_used": self.n_used,
            "n_eff": self.n_eff,
            "source": self.source,
            "method": "integrated residual autocorrelation per channel (Bartlett window, the "
            "honest-sigma estimator); BIC = chi2/tau + k ln N_eff",
        }


def white_noise_model(w: np.ndarray, n_rows: int) -> NoiseModel:
    """The noise model that counts every weighted residual as independent (tau = 1 per channel):
    the BIC of the white-residual assumption, for comparison."""
    used = w > 0
    n = {name: int(used[a:b].sum()) for a, b, name in fit.residual_blocks(n_rows)}
    return NoiseModel({c: 1.0 for c in n}, n, "white", used.astype(float))


def noise_model(ev, w: np.ndarray, source: str) -> NoiseModel:
    """:class:`NoiseModel` from the residual of the fit ``ev``."""
    used = w > 0
    r = np.nan_to_num(w * ev.e, nan=0.0)
    factor = used.astype(float)
    tau, n_used = {}, {}
    for a, b, name in fit.residual_blocks(r.size):
        ub = used[a:b]
        n_used[name] = int(ub.sum())
        t = 1.0
        if name != "events" and ub.sum() >= 3:
            acov, lag = uncertainty.autocorrelation_lag(np.where(ub, r[a:b], 0.0), ub)
            if lag > 0 and acov[0] > 0:
                rho = acov[1:] / acov[0]
                k = np.arange(1, lag + 1)
                t = max(1.0, 1.0 + 2.0 * float(np.sum((1.0 - k / (lag + 1.0)) * rho)))
        tau[name] = t
        factor[a:b] = np.where(ub, 1.0 / t, 0.0)
    return NoiseModel(tau, n_used, source, factor)


def q_noise_dps(target: fit.Target) -> float:
    """Sensor-noise sd of the pitch-rate channel (meta.json), deg/s."""
    iq = fit.CHANNELS.index("q_dps")
    s = np.asarray(target.sigma[iq], dtype=float)
    m = np.asarray(target.present[iq]) & np.isfinite(s)
    return float(np.median(s[m])) if m.any() else float("nan")


def excess_share(rms_before: dict, rms_after: dict, sigma_q: float) -> float:
    """Share of the pitch-rate error in excess of the sensor noise that a model removes:
    1 - e_after / e_before, e = sqrt(max(rms_q^2 - sigma_q^2, 0)) (0 when nothing is in excess)."""

    def ex(r):
        return math.sqrt(max(r["q_dps"] ** 2 - sigma_q**2, 0.0))

    e0 = ex(rms_before)
    return 0.0 if e0 <= 0 else 1.0 - ex(rms_after) / e0


def _coord_names_scales(v: np.ndarray, cols, bounds) -> tuple[list[str], np.ndarray]:
    """Names of the coordinates ``cols`` of v and d(physical)/d(coordinate) for each."""
    dx = np.ones(len(cols))
    names = []
    Db = fit.dphysical_du(v[:N_BASE], bounds)
    for j, i in enumerate(cols):
        if i < N_BASE:
            dx[j] = Db[i]
            names.append(PARAM_NAMES[i])
        else:
            f, c, s = _COORDS[i - N_BASE]
            dx[j] = s
            names.append(f if c is None else f"{f}[{c}]")
    return names, dx


def effect_covariance(ev: fit.Evaluation, w: np.ndarray, v: np.ndarray, cols, bounds) -> dict:
    """Covariance of the fitted coordinates ``cols`` of v in physical units, corrected for
    coloured residuals (:func:`cpasjax.uncertainty.output_error_covariance`, as the
    reconstruction fit). Returns names, sigma (honest), sigma_white, corr, method, lags and
    identifiability (singular directions in these names)."""
    names, dx = _coord_names_scales(v, cols, bounds)
    return fit.covariance_of((w[:, None] * ev.jac) / dx[None, :], w, ev.e, names)


def _base_values(target, v):
    x = np.asarray(fit.to_physical(jnp.asarray(v[:N_BASE]), target.bounds))
    return {k: float(x[i]) for i, k in enumerate(PARAM_NAMES)}
