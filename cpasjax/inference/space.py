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
        """Parameter name -> (lo, hi) in physical units (PARAM_UNITS), as floats.

        Returns:
            dict: name -> (lo, hi) for the nine :data:`PARAM_NAMES` (t_inflation_s in s t-RC
            when made by :func:`default_bounds`).
        """
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        return {k: (float(lo[i]), float(hi[i])) for i, k in enumerate(PARAM_NAMES)}


def default_bounds(bag_strip_s: float) -> Bounds:
    """:data:`BOUNDS` with t_inflation_s around the observed bag strip.

    Arguments:
        bag_strip_s: the flight's observed bag strip time, s t-RC.

    Returns:
        :class:`Bounds`: ``lo`` and ``hi`` as (9,) jnp arrays in PARAM_NAMES order, physical
        units (PARAM_UNITS); t_inflation_s's relative bounds plus ``bag_strip_s`` (s t-RC).
    """
    lo = np.array([BOUNDS[k][0] for k in PARAM_NAMES], dtype=float)
    hi = np.array([BOUNDS[k][1] for k in PARAM_NAMES], dtype=float)
    i = PARAM_NAMES.index("t_inflation_s")
    lo[i] += bag_strip_s
    hi[i] += bag_strip_s
    return Bounds(lo=jnp.asarray(lo), hi=jnp.asarray(hi))


def params_to_vector(p: Params) -> np.ndarray:
    """The nine parameters as a (9,) vector in PARAM_NAMES order (physical units, PARAM_UNITS).

    Arguments:
        p: the :class:`~cpasjax.config.Params` (scalar, concrete values: not traced or batched).

    Returns:
        numpy float array (9,).
    """
    return np.array([float(getattr(p, k)) for k in PARAM_NAMES], dtype=float)


def params_from_vector(x) -> Params:
    """Params from a (9,) vector in PARAM_NAMES order (physical units; traced values allowed).

    Arguments:
        x: (9,) numpy or jnp array (or sequence), PARAM_NAMES order, physical units
            (PARAM_UNITS).

    Returns:
        :class:`~cpasjax.config.Params` whose fields are the entries ``x[i]`` as they are.
    """
    return Params(**{k: x[i] for i, k in enumerate(PARAM_NAMES)})


def to_physical(u, bounds: Bounds):
    """x = lo + (hi - lo) sigmoid(u) (jnp or numpy).

    Arguments:
        u: (9,) unconstrained coordinates, PARAM_NAMES order (jnp or numpy; traced allowed).
        bounds: the physical bounds.

    Returns:
        jnp array (9,): the physical parameters (PARAM_UNITS), within [lo, hi].
    """
    lo, hi = jnp.asarray(bounds.lo), jnp.asarray(bounds.hi)
    return lo + (hi - lo) * jax.nn.sigmoid(u)


def dphysical_du(u, bounds: Bounds) -> np.ndarray:
    """d x / d u of the bounded map x = lo + (hi - lo) sigmoid(u), per parameter, (9,) (physical
    unit per unit of the unconstrained coordinate).

    Arguments:
        u: (9,) unconstrained coordinates, PARAM_NAMES order (concrete values).
        bounds: the physical bounds.

    Returns:
        numpy array (9,): (hi - lo) sigmoid(u) (1 - sigmoid(u)).
    """
    lo, hi = np.asarray(bounds.lo), np.asarray(bounds.hi)
    s = 0.5 * (1.0 + np.tanh(0.5 * np.asarray(u, dtype=float)))  # sigmoid, no overflow
    return (hi - lo) * s * (1.0 - s)


def to_unconstrained(x, bounds: Bounds) -> np.ndarray:
    """Inverse of :func:`to_physical`; values at or beyond a bound are pulled BOUND_EPS inside.

    Every value is first clipped to [lo + BOUND_EPS (hi - lo), hi - BOUND_EPS (hi - lo)], so
    one within that fraction of the range from a bound moves there too.

    Arguments:
        x: (9,) physical parameters, PARAM_NAMES order, PARAM_UNITS (concrete values).
        bounds: the physical bounds.

    Returns:
        numpy array (9,): the unconstrained coordinates u = logit((x - lo) / (hi - lo)).
    """
    lo, hi = np.asarray(bounds.lo), np.asarray(bounds.hi)
    f = np.clip((np.asarray(x, dtype=float) - lo) / (hi - lo), BOUND_EPS, 1.0 - BOUND_EPS)
    return np.log(f / (1.0 - f))
