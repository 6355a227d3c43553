"""The one statistics module of the jobs: the weighted cost, RMS per channel, event-time errors,
the noise model that does not count correlated residuals as independent (chi^2, BIC, effective
sample size), the excess-error share, and binomial confidence intervals of Monte Carlo fractions."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import uncertainty
from .problem import CHANNELS, EVENTS, Evaluation, Target, residual_blocks

__all__ = [
    "NoiseModel",
    "Z_95",
    "cost",
    "event_time_errors",
    "excess_share",
    "noise_model",
    "q_noise_dps",
    "rms",
    "white_noise_model",
    "wilson_interval",
]

Z_95 = 1.959963984540054
"""Two-sided 95 % standard normal quantile."""


def wilson_interval(k: int, n: int, z: float = Z_95) -> tuple[float, float] | None:
    """Wilson score interval of a binomial proportion k / n (default 95 %; None for n = 0).

    Unlike the normal (Wald) interval it stays inside [0, 1] and keeps its coverage near
    k = 0 or k = n, which is where Monte Carlo failure and class fractions usually sit: 0 of
    100 gives [0, 0.037], not [0, 0].

    Arguments:
        k: number of successes (0 <= k <= n).
        n: number of trials.
        z: the standard normal quantile of the confidence level (default :data:`Z_95`).

    Returns:
        (lo, hi): the interval's ends as fractions in [0, 1] (lo is 0 for k = 0, hi 1 for
        k = n), or None for n <= 0.

    Raises:
        ValueError: ``k`` outside 0..n (for n > 0).
    """
    if n <= 0:
        return None
    if not 0 <= k <= n:
        raise ValueError(f"k = {k} outside 0..n = {n}")
    p = k / n
    z2 = z * z
    den = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / den
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def cost(e, w) -> float:
    """0.5 ||w e||^2 (the Levenberg-Marquardt cost).

    Arguments:
        e: (n,) standardized residual.
        w: (n,) its weights (or a scalar).

    Returns:
        float: the cost (a NaN entry of ``e`` makes it NaN, whatever its weight).
    """
    r = w * e
    return 0.5 * float(r @ r)


def rms(target: Target, ev: Evaluation) -> dict[str, float]:
    """RMS of sim - data per channel over the frames where both are present (the channels'
    units; the line load only where the flight has it).

    Arguments:
        target: the fitted data (``values`` and ``present``, (C, N_FRAMES_PAD)).
        ev: an evaluation on the same grid (``channels`` (C, N_FRAMES_PAD), ``valid``).

    Returns:
        dict: channel name (``target.channels``; ``line_load_lbf`` only where
        ``target.line_load_instrumented``) -> RMS in its unit over the frames where the data
        are present and the simulation is valid and finite (NaN where there is none).
    """
    out = {}
    for i, c in enumerate(target.channels):
        if c == "line_load_lbf" and not target.line_load_instrumented:
            continue
        ok = target.present[i] & ev.valid & np.isfinite(ev.channels[i])
        d = ev.channels[i][ok] - target.values[i][ok]
        out[c] = float(np.sqrt(np.mean(d * d))) if d.size else float("nan")
    return out


def event_time_errors(target: Target, ev: Evaluation) -> dict[str, float]:
    """Simulated - observed time (s) of every observed event (NaN where the simulation has none).

    Arguments:
        target: the fitted data (``event_obs_s``, ``event_present``, order :data:`EVENTS`).
        ev: an evaluation (``events`` (E,), simulated times, s t-RC).

    Returns:
        dict: event name -> simulated minus observed time, s, for the events with
        ``target.event_present``.
    """
    return {
        k: float(ev.events[j] - target.event_obs_s[j])
        for j, k in enumerate(EVENTS)
        if target.event_present[j]
    }


@dataclass(frozen=True)
class NoiseModel:
    """Effective sample size of the weighted residual, per channel (issue 14).

    The same estimator as the honest uncertainties (:func:`cpasjax.inference.uncertainty.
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
        """Effective sample size N_eff = sum over channels (and events) of N_c / tau_c.

        Returns:
            float: N_eff (a tau the model lacks counts as 1).
        """
        return float(sum(n / self.tau.get(c, 1.0) for c, n in self.n_used.items()))

    def chi2(self, ev, w) -> float:
        """chi^2_eff: the weighted squared residual, each entry divided by its channel's tau
        (entries unused by this noise model and NaNs count 0).

        Arguments:
            ev: the evaluation (its residual ``e``).
            w: the weights multiplying ``e``, same shape.

        Returns:
            float: chi^2_eff = sum of ``factor`` (w e)^2.
        """
        r = np.nan_to_num(w * ev.e, nan=0.0)
        return float(np.sum(self.factor * r * r))

    def bic(self, ev, w, k: float) -> tuple[float, float]:
        """(chi^2_eff, BIC) of a fit with ``k`` effective parameters.

        Arguments:
            ev: the evaluation (its residual ``e``), as :meth:`chi2`.
            w: the weights multiplying ``e``, same shape, as :meth:`chi2`.
            k: the number of effective parameters.

        Returns:
            (chi2, bic): :meth:`chi2` and chi2 + k ln N_eff (N_eff floored at 2).
        """
        c = self.chi2(ev, w)
        return c, c + k * math.log(max(self.n_eff, 2.0))

    def to_dict(self) -> dict[str, Any]:
        """The noise model for report.json: tau (frames) and residuals used per channel, N_eff,
        source and method.

        Returns:
            dict: ``tau_frames`` and ``n_used`` (block name -> value), ``n_eff``, ``source``
            and ``method`` (a text).
        """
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
    the BIC of the white-residual assumption, for comparison.

    Arguments:
        w: (n_rows,) the weights (w > 0: entry used).
        n_rows: length of the residual vector (its blocks: :func:`residual_blocks`).

    Returns:
        :class:`NoiseModel` with tau 1 for every block, source ``"white"``.
    """
    used = w > 0
    n = {name: int(used[a:b].sum()) for a, b, name in residual_blocks(n_rows)}
    return NoiseModel({c: 1.0 for c in n}, n, "white", used.astype(float))


def noise_model(ev, w: np.ndarray, source: str) -> NoiseModel:
    """:class:`NoiseModel` from the residual of the fit ``ev``.

    tau of each channel block with at least 3 used entries from the autocovariance of ``w e``
    (:func:`cpasjax.inference.uncertainty.autocorrelation_lag`), floored at 1; the events block
    and sparser channels get tau 1. NaNs of ``w e`` count 0.

    Arguments:
        ev: the evaluation whose residual ``e`` (n_res,) sets the noise model.
        w: (n_res,) the weights multiplying ``e`` (w > 0: entry used).
        source: what the residual is, recorded in the model (e.g. the fit it came from).

    Returns:
        :class:`NoiseModel`.
    """
    used = w > 0
    r = np.nan_to_num(w * ev.e, nan=0.0)
    factor = used.astype(float)
    tau, n_used = {}, {}
    for a, b, name in residual_blocks(r.size):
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


def q_noise_dps(target: Target) -> float:
    """Sensor-noise sd of the pitch-rate channel (meta.json), deg/s.

    Arguments:
        target: the fitted data (``sigma`` and ``present`` of ``q_dps``).

    Returns:
        float: the median of the q_dps sigma over its present frames, deg/s (NaN where none).
    """
    iq = CHANNELS.index("q_dps")
    s = np.asarray(target.sigma[iq], dtype=float)
    m = np.asarray(target.present[iq]) & np.isfinite(s)
    return float(np.median(s[m])) if m.any() else float("nan")


def excess_share(rms_before: dict, rms_after: dict, sigma_q: float) -> float:
    """Share of the pitch-rate error in excess of the sensor noise that a model removes:
    1 - e_after / e_before, e = sqrt(max(rms_q^2 - sigma_q^2, 0)) (0 when nothing is in excess).

    Arguments:
        rms_before: :func:`rms` of the reference fit (its ``q_dps``, deg/s, is used).
        rms_after: :func:`rms` of the model's fit (its ``q_dps``, deg/s).
        sigma_q: the pitch-rate sensor noise, deg/s (:func:`q_noise_dps`).

    Returns:
        float: the share (1: all the excess removed; negative where the model's excess is the
        larger; 0 where ``rms_before`` has none).
    """

    def ex(r):
        return math.sqrt(max(r["q_dps"] ** 2 - sigma_q**2, 0.0))

    e0 = ex(rms_before)
    return 0.0 if e0 <= 0 else 1.0 - ex(rms_after) / e0
