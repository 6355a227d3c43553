"""The honest covariance of close-the-loop's fitted coordinates (base + effect) in physical units;
the noise model, BIC and excess share are in :mod:`cpasjax.inference.stats`."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .. import fit
from ..config import PARAM_NAMES
from .coords import _COORDS, N_BASE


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


def effect_covariance(
    ev: fit.Evaluation, w: np.ndarray, v: np.ndarray, cols, bounds, error_scale=None
) -> dict:
    """Covariance of the fitted coordinates ``cols`` of v in physical units, corrected for
    coloured residuals (:func:`cpasjax.inference.uncertainty.output_error_covariance`, as the
    reconstruction fit). Returns names, sigma (honest), sigma_white, corr, method, lags and
    identifiability (singular directions in these names). ``error_scale``: as in
    :func:`cpasjax.fit.covariance_of` (the model-form weights).

    Arguments:
        ev: the evaluation at ``v`` with its Jacobian along ``cols`` (jac (n_res, len(cols))).
        w: (n_res,) weights of the residual the fit minimised.
        v: (N_ALL,) the fitted extended vector.
        cols: indices into v of the fitted coordinates, in the Jacobian's column order.
        bounds: the base parameters' physical bounds (the reparametrisation's derivative).
        error_scale: (n_res,) >= 1, the residual's sd in sensor sigmas when ``w`` are the stage
            weights divided by it; None: sensor noise only.

    Returns:
        The :func:`cpasjax.fit.covariance_of` dict over the coordinates' names (base:
        :data:`cpasjax.config.PARAM_NAMES`; effects: field or ``field[i]``), physical units
        (:data:`cpasjax.config.PARAM_UNITS`, the effect fields' units): "names", "cov" /
        "sigma" (honest), "cov_white" / "sigma_white", "corr", "s2", "method", "lags",
        "identifiability".
    """
    names, dx = _coord_names_scales(v, cols, bounds)
    return fit.covariance_of((w[:, None] * ev.jac) / dx[None, :], w, ev.e, names, error_scale)


def _base_values(target, v):
    x = np.asarray(fit.to_physical(jnp.asarray(v[:N_BASE]), target.bounds))
    return {k: float(x[i]) for i, k in enumerate(PARAM_NAMES)}
