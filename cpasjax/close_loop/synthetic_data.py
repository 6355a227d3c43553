"""Synthetic data with an undeclared effect (same-model flights for the fast tests)."""

from __future__ import annotations

from typing import Any

import equinox as eqx
import numpy as np

from .. import fit
from ..config import Params
from .coords import _COORDS, _SCALE, N_BASE, _coord_index
from .residual import evaluate_ext, initial_v

# ---------------------------------------------------------------------------------------------
# Synthetic data with an undeclared effect
# ---------------------------------------------------------------------------------------------


def synthetic_with_effect(
    target: fit.Target,
    problem: fit.Problem,
    truth: Params,
    effects: dict[str, Any] | None = None,
    *,
    conditions=None,
    seed: int = 0,
    noise: bool = True,
) -> fit.Target:
    """A copy of ``target`` whose data are the simulator's output at ``truth`` with the given
    effect values (Effects field -> value) and optionally other Conditions (e.g. a mass-property
    error), plus white noise at the target's sigmas (fit.add_noise). Same compiled function.

    Arguments:
        target: the template flight (grid, sigmas, masks, events; the truth's bounds).
        problem: the extended problem bound to ``target`` (its simulator, data grid and bounds
            make the truth's simulation).
        truth: the true base parameters (physical).
        effects: Effects field -> physical value (a float, or a sequence for a 2-component
            field; fields with a coordinate only, e.g. ``gust_vz_fps`` but not its centre);
            None: no effect.
        conditions: Conditions to simulate with instead of the problem's; None: the problem's.
        seed: seed of the noise.
        noise: False: the noiseless simulation as the data.

    Returns:
        The synthetic :class:`cpasjax.fit.Target` (:func:`cpasjax.fit.target_from_evaluation`:
        ``synthetic`` True, phase times those of the simulated events).

    Raises:
        ValueError: the truth's simulation fails (non-zero solver status), or a value has not
            as many components as its field's coordinates (zip strict: a field without a
            coordinate has none).
    """
    v = initial_v(fit.to_unconstrained(fit.params_to_vector(truth), target.bounds))
    for f, val in (effects or {}).items():
        a = np.atleast_1d(np.asarray(val, dtype=float))
        comps = [c for ff, c, _ in _COORDS if ff == f]
        for c, x in zip(comps, a, strict=True):
            i = _coord_index(f, c)
            v[i] = x / _SCALE[i - N_BASE]
    prob = (
        problem if conditions is None else eqx.tree_at(lambda p: p.conditions, problem, conditions)
    )
    ev = evaluate_ext(prob, v, ())
    if int(ev.status) != 0:
        raise ValueError(f"truth simulation failed: status {int(ev.status)}")
    return fit.target_from_evaluation(target, ev, seed=seed, noise=noise)
