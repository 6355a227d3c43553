"""The fitted parameter space: the nine parameters' physical bounds and the unconstrained
coordinates u the optimiser moves in (x = lo + (hi - lo) sigmoid(u)), per
:data:`cpasjax.params.PARAM_SPECS`."""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import params as _params
from ..config import PARAM_NAMES, Params

#: Physical bounds (lo, hi; t_inflation_s relative to the observed bag strip) and the paper's
#: names: from the one parameter table, :data:`cpasjax.params.PARAM_SPECS`.
BOUNDS = _params.BOUNDS


PAPER_NAMES = _params.PAPER_NAMES


#: Fraction of the range from a bound under which a start is pulled in / a value is "at bound".
BOUND_EPS = 1e-4


class Bounds(eqx.Module):
    """Lower and upper physical bounds of the 9 parameters (PARAM_NAMES order)."""

    lo: Any
    hi: Any

    def as_dict(self) -> dict[str, tuple[float, float]]:
        """Parameter name -> (lo, hi) in physical units (PARAM_UNITS), as floats."""
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        return {k: (float(lo[i]), float(hi[i])) for i, k in enumerate(PARAM_NAMES)}


def default_bounds(bag_strip_s: float) -> Bounds:
    """:data:`BOUNDS` with t_inflation_s around the observed bag strip."""
    lo = np.array([BOUNDS[k][0] for k in PARAM_NAMES], dtype=float)
    hi = np.array([BOUNDS[k][1] for k in PARAM_NAMES], dtype=float)
    i = PARAM_NAMES.index("t_inflation_s")
    lo[i] += bag_strip_s
    hi[i] += bag_strip_s
    return Bounds(lo=jnp.asarray(lo), hi=jnp.asarray(hi))


def params_to_vector(p: Params) -> np.ndarray:
    """The nine parameters as a (9,) vector in PARAM_NAMES order (physical units, PARAM_UNITS)."""
    return np.array([float(getattr(p, k)) for k in PARAM_NAMES], dtype=float)


def params_from_vector(x) -> Params:
    """Params from a (9,) vector in PARAM_NAMES order (physical units; traced values allowed)."""
    return Params(**{k: x[i] for i, k in enumerate(PARAM_NAMES)})


def to_physical(u, bounds: Bounds):
    """x = lo + (hi - lo) sigmoid(u) (jnp or numpy)."""
    lo, hi = jnp.asarray(bounds.lo), jnp.asarray(bounds.hi)
    return lo + (hi - lo) * jax.nn.sigmoid(u)


def dphysical_du(u, bounds: Bounds) -> np.ndarray:
    """d x / d u of the bounded map x = lo + (hi - lo) sigmoid(u), per parameter, (9,) (physical
    unit per unit of the unconstrained coordinate)."""
    lo, hi = np.asarray(bounds.lo), np.asarray(bounds.hi)
    s = 0.5 * (1.0 + np.tanh(0.5 * np.asarray(u, dtype=float)))  # sigmoid, no overflow
    return (hi - lo) * s * (1.0 - s)


def to_unconstrained(x, bounds: Bounds) -> np.ndarray:
    """Inverse of :func:`to_physical`; values at or beyond a bound are pulled BOUND_EPS inside."""
    lo, hi = np.asarray(bounds.lo), np.asarray(bounds.hi)
    f = np.clip((np.asarray(x, dtype=float) - lo) / (hi - lo), BOUND_EPS, 1.0 - BOUND_EPS)
    return np.log(f / (1.0 - f))
