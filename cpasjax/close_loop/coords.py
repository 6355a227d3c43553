"""The extended parameter vector v: the 9 base coordinates (fit's unconstrained space), then
the effect coordinates (physical value / scale)."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from ..config import PARAM_NAMES
from ..model.effects import (
    EFFECT_PARAMS,
    N_SPLINE,
    SPECS,
    Effects,
)

#: Effect coordinates (field, component or None), physical scale of one unit of the coordinate:
#: the library's fields (model.effects.SPECS), then the spline discrepancy's weights.
_COORDS: list[tuple[str, int | None, float]] = [
    (f.name, None if f.size == 1 else k, f.scale)
    for spec in SPECS.values()
    for f in spec.fields
    for k in range(f.size)
] + [("moment_spline_lbf_ft", k, 1.0e4) for k in range(N_SPLINE)]
_COORDS += [("force_spline_lbf", k, 1.0e3) for k in range(N_SPLINE)]
# outside the library, never fitted: lets synthetic flights carry an undeclared gust
_COORDS.append(("gust_vz_fps", None, 10.0))
N_BASE = len(PARAM_NAMES)
N_EFF = len(_COORDS)
N_ALL = N_BASE + N_EFF
#: Jacobian columns of the one compiled function (9 base + 10): a fit with at most K free
#: directions (baseline, library candidates, the effect as a model option) is one call per
#: evaluation, a wider one (the discrepancy) K columns per call (residual.evaluate_ext).
K = N_BASE + N_SPLINE
EFFECT_SCALES = {f"{f}" + ("" if c is None else f"[{c}]"): s for f, c, s in _COORDS}
_SCALE = np.array([s for _, _, s in _COORDS])
_DEFAULT_EFF = Effects()
SPLINE_PRIOR_LBF_FT = 3.0e4
"""Ridge prior sd of each moment-spline weight (lbf ft): penalty rows w_k / SPLINE_PRIOR_LBF_FT."""
FORCE_PRIOR_LBF = 3.0e3
"""Ridge prior sd of each normal-force-spline weight (lbf): 3e3 lbf on the ~21,000 lbm mated
vehicle is 0.14 g, i.e. 7x the 0.02 g accelerometer sigma; at the ~5 ft lever of the line attach
point relative to the CG it is the same order as the moment prior's 3e4 lbf ft / 10 ft."""
#: The effect the shipped flights' evidence selects, by configuration (fits/results/close_loop.md:
#: tipoff_moment is the best library effect by BIC on all seven flights and adequate on CDT33,
#: CDT35, CDT37, CDT39 and both backstop-reposition flights). ``cpasjax fit --effect auto``
#: switches it on.
EVIDENCE_EFFECT = {"standard": "tipoff_moment", "backstop_reposition": "tipoff_moment"}
BIC_MARGIN = 10.0
SIGNIFICANCE_SIGMA = 3.0
"""A named effect's amplitude must lie this many honest (output-error) sigmas from zero
(Mahalanobis norm over its amplitude components)."""
MIN_EXCESS_SHARE = 0.3
"""... and remove at least this share of the pitch-rate error in excess of the sensor noise,
sqrt(rms_q^2 - sigma_q^2)."""
TIPOFF_HALF_WINDOW_S = (0.2, 0.3)
"""Tip-off window: ramp clear - 0.2 s to ramp clear + 0.3 s."""
CATEGORY = {n: e.category for n, e in SPECS.items()} | {
    "spline_discrepancy": "moment and normal force (generic)",
    "bet_time_offset": "timing (diagnostic)",
}


def _coord_index(name: str, comp: int | None = None) -> int:
    for j, (f, c, _) in enumerate(_COORDS):
        if f == name and c == comp:
            return N_BASE + j
    raise KeyError(name)


def effect_indices(name: str) -> list[int]:
    """Indices into v of a library effect's fitted fields (amplitudes first).

    Arguments:
        name: a library effect (:data:`cpasjax.model.effects.LIBRARY`).

    Returns:
        The indices (``N_BASE`` and up) of every component of every field of
        ``EFFECT_PARAMS[name]``, in field order (the amplitude field is the first of each effect).

    Raises:
        KeyError: ``name`` is not a library effect.
    """
    fields = EFFECT_PARAMS[name][0]
    out = []
    for f in fields:
        comps = [c for ff, c, _ in _COORDS if ff == f]
        out += [_coord_index(f, c) for c in comps]
    return out


def amplitude_indices(name: str) -> list[int]:
    """Indices of the coordinates that size the effect (zero = off; EffectField.amplitude).

    Arguments:
        name: a library effect (:data:`cpasjax.model.effects.SPECS`).

    Returns:
        The indices into v of every component of the effect's amplitude fields (e.g. one for
        tipoff_moment, two for line_of_action_offset's dx, dz).

    Raises:
        KeyError: ``name`` is not a library effect.
    """
    out = []
    for f in SPECS[name].fields:
        if f.amplitude:
            out += [_coord_index(f.name, None if f.size == 1 else k) for k in range(f.size)]
    return out


def width_indices(name: str) -> list[int]:
    """Indices of the coordinates that set the duration of the effect's pulse (the fields named
    ``*_width_s``: tipoff_moment, chute_axial_force); [] for the others.

    Arguments:
        name: a library effect (:data:`cpasjax.model.effects.SPECS`).

    Returns:
        The indices into v of the width coordinates ([] without one).

    Raises:
        KeyError: ``name`` is not a library effect.
    """
    return [
        _coord_index(f.name, None if f.size == 1 else k)
        for f in SPECS[name].fields
        if f.name.endswith("_width_s")
        for k in range(f.size)
    ]


SPLINE_IDX = [_coord_index("moment_spline_lbf_ft", k) for k in range(N_SPLINE)]
FORCE_IDX = [_coord_index("force_spline_lbf", k) for k in range(N_SPLINE)]
DISC_IDX = SPLINE_IDX + FORCE_IDX
_FIELD_BOUNDS = {f.name: f.bounds for e in SPECS.values() for f in e.fields}
_BOUNDS = np.array([_FIELD_BOUNDS.get(f, (-np.inf, np.inf)) for f, _, _ in _COORDS], dtype=float)


def _default_eff_values() -> np.ndarray:
    out = np.zeros(N_EFF)
    for j, (f, c, _) in enumerate(_COORDS):
        a = np.asarray(getattr(_DEFAULT_EFF, f), dtype=float)
        out[j] = float(a if c is None else a[c])
    return out


DEFAULT_EFFECT_VALUES = _default_eff_values()


def effects_from_values(x_eff) -> Effects:
    """Effects pytree from the N_EFF physical effect values (jnp or numpy).

    Arguments:
        x_eff: (N_EFF,) physical effect values in coordinate order (the library's fields, the 10
            moment-spline weights in lbf ft, the 10 normal-force-spline weights in lbf, then
            gust_vz_fps), i.e. ``v[N_BASE:] * scale``, not the coordinates themselves.

    Returns:
        The :class:`cpasjax.model.effects.Effects` with those values (jax arrays; 2-component
        and spline fields as vectors); its fields without a coordinate (the gust's centre and
        width) keep their defaults.
    """
    x = jnp.asarray(x_eff)
    kw: dict[str, Any] = {}
    for f in dict.fromkeys(ff for ff, _, _ in _COORDS):
        js = [j for j, (ff, _, _) in enumerate(_COORDS) if ff == f]
        kw[f] = x[js[0]] if _COORDS[js[0]][1] is None else x[js[0] : js[-1] + 1]
    return Effects(**kw)


def values_dict(v: np.ndarray, name: str) -> dict[str, Any]:
    """Physical fitted values of a library effect (vectors as lists).

    Arguments:
        v: (N_ALL,) extended vector (base coordinates, then effect coordinates = physical
            value / scale).
        name: a library effect.

    Returns:
        Field name -> value in the field's unit (:data:`cpasjax.model.effects.EFFECT_PARAMS`:
        e.g. lbf ft, s t-RC, in): a float, or a list of floats for a 2-component field.

    Raises:
        KeyError: ``name`` is not a library effect.
    """
    x = v[N_BASE:] * _SCALE
    out: dict[str, Any] = {}
    for f in EFFECT_PARAMS[name][0]:
        js = [j for j, (ff, _, _) in enumerate(_COORDS) if ff == f]
        vals = [float(x[j]) for j in js]
        out[f] = vals[0] if len(vals) == 1 else vals
    return out
