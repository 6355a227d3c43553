"""Per-case draws that depend only on (seed, case index), and the batched inputs."""

from __future__ import annotations

import dataclasses
import functools
import zlib
from collections.abc import Iterable

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtr, ndtri

from ..config import PARAM_NAMES, Conditions
from .common import COND_VARS, LATERAL_VARS, PARAM_VARS
from .dispersions import U_MIN, Dispersions

# ---------------------------------------------------------------------------------------------
# Draws and batched inputs
# ---------------------------------------------------------------------------------------------


def _tag(name: str) -> int:
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


@functools.lru_cache(maxsize=1)
def _uniform_fn():

    def one(seed_key, index, tags):
        k = jax.random.fold_in(seed_key, index)
        return jax.vmap(
            lambda t: jax.random.uniform(jax.random.fold_in(k, t), (), dtype=jnp.float64)
        )(tags)

    return jax.jit(jax.vmap(one, in_axes=(None, 0, None)))


def uniforms(seed: int, case_index: np.ndarray, names: Iterable[str]) -> np.ndarray:
    """U(0, 1) draws, shape (cases, variables). Case i's draw of variable v uses the key
    ``fold_in(fold_in(PRNGKey(seed), i), crc32(v))``: it depends on (seed, i, v) only (integer
    threefry arithmetic, so the same bits whatever the batch)."""

    names = tuple(names)
    idx = np.asarray(case_index, dtype=np.int64)
    if not names or idx.size == 0:
        return np.zeros((idx.size, len(names)))
    tags = jnp.asarray([_tag(n) for n in names], dtype=jnp.uint32)
    key = jax.random.PRNGKey(int(seed))
    return np.asarray(_uniform_fn()(key, jnp.asarray(idx, dtype=jnp.uint32), tags))


def nominal_values(params, cond) -> dict[str, float]:
    """Nominal value of every variable that can be dispersed (:data:`VARIABLES`).

    The nine parameters from ``params``, :data:`COND_VARS` from ``cond``, ``ac_rate_factor`` 1,
    the CPSS CG shifts ``cpss_cg_dx_in`` / ``cpss_cg_dz_in`` 0 in and the out-of-plane
    :data:`LATERAL_VARS` 0.

    Returns:
        dict name -> float, in each variable's unit (the unit in its name).
    """
    out = {k: float(getattr(params, k)) for k in PARAM_VARS}
    out.update({k: float(getattr(cond, k)) for k in COND_VARS})
    out.update(ac_rate_factor=1.0, cpss_cg_dx_in=0.0, cpss_cg_dz_in=0.0)
    out.update({k: 0.0 for k in LATERAL_VARS})
    return out


def correlated_uniforms(u: np.ndarray, corr: np.ndarray | None) -> np.ndarray:
    """Gaussian copula: independent U(0, 1) draws (cases, variables) -> uniforms whose normal
    scores have the correlation matrix ``corr`` (None: unchanged). Row by row, so a case's
    draws still depend on (seed, case, variable) only. For normal marginals the values then
    have correlation rho exactly; for uniform ones (6 / pi) asin(rho / 2)."""
    if corr is None:
        return u

    L = np.linalg.cholesky(corr)
    z = np.asarray(ndtri(np.clip(u, U_MIN, 1.0 - U_MIN)))
    return np.asarray(ndtr(z @ L.T))


def draw_inputs(disp: Dispersions, seed: int, case_index, nominal: dict) -> dict[str, np.ndarray]:
    """Per-case input values of the dispersed variables (name -> (cases,) array)."""
    u = correlated_uniforms(uniforms(seed, case_index, disp.names), disp.correlation)
    return {v.name: v.value(u[:, j], nominal[v.name]) for j, v in enumerate(disp.variables)}


def aircraft_rate_table(ref: dict, altitude_ft: float, first_motion_s: float, factor):
    """``config.mean_aircraft_rate`` with a fixed number of knots (so cases batch): the knots at
    or before first motion are moved past the end of the profile with q = 0 (the table is 0
    outside anyway). Returns ``t (K,)`` and ``q (cases, K)``."""
    prof = ref["aircraft"]["mean_pitch_rate_profile"]
    anchor = prof["first_motion_anchor_t_rc_s"]["35kft" if altitude_ft > 30000.0 else "25kft"]
    fm = float(first_motion_s)
    t = np.asarray(prof["t_rc_s"], dtype=float) - anchor + fm
    q = np.asarray(prof["q_dps"], dtype=float)
    keep = t > fm
    n_tail = int(np.sum(~keep))
    tt = np.concatenate([[fm - 1e-6, fm], t[keep], t[-1] + 1e-6 * np.arange(1, n_tail + 1)])
    qq = np.concatenate([[0.0, np.interp(fm, t, q)], q[keep], np.zeros(n_tail)])
    f = np.atleast_1d(np.asarray(factor, dtype=float))
    return tt, f[:, None] * qq[None, :]


def condition_fields():
    """Names of the array fields of :class:`~cpasjax.config.Conditions` (all but
    ``configuration``), in declaration order."""

    return tuple(f.name for f in dataclasses.fields(Conditions) if f.name != "configuration")


def param_fields():
    """Names of the fitted parameters (:data:`cpasjax.config.PARAM_NAMES`), in order."""

    return tuple(PARAM_NAMES)


def build_batch(base_params, base_cond, inputs: dict, n: int, rate_anchor_s: float, ref: dict):
    """numpy leaves (cases, ...) of Params and Conditions for ``n`` cases with ``inputs``."""
    p = {}
    for k in param_fields():
        p[k] = np.full(n, float(getattr(base_params, k)))
        if k in inputs:
            p[k] = np.asarray(inputs[k], dtype=float)
    c = {}
    for k in condition_fields():
        v = np.asarray(getattr(base_cond, k), dtype=float)
        c[k] = np.broadcast_to(v, (n,) + v.shape).copy()
    for k in COND_VARS:
        if k in inputs:
            c[k] = np.asarray(inputs[k], dtype=float)
    cg = np.zeros((n, 2))
    cg[:, 0] = np.asarray(inputs.get("cpss_cg_dx_in", 0.0)) / 12.0
    cg[:, 1] = np.asarray(inputs.get("cpss_cg_dz_in", 0.0)) / 12.0
    c["cpss_cg_offset_ft"] = c["cpss_cg_offset_ft"] + cg
    if any(k in inputs for k in LATERAL_VARS):
        c.update(lateral_fields(c, inputs, n))
    t_rate, q_rate = aircraft_rate_table(
        ref,
        float(base_cond.altitude_ft),
        rate_anchor_s,
        np.broadcast_to(np.asarray(inputs.get("ac_rate_factor", 1.0), dtype=float), (n,)),
    )
    c["ac_rate_t_rc_s"] = np.broadcast_to(t_rate, (n, t_rate.size)).copy()
    c["ac_rate_dps"] = q_rate
    return p, c


def lateral_air_velocity_fps(speed_fps, from_deg, velocity_fps, sideslip_deg):
    """The lateral air velocity from the right, ft/s, of a crosswind of ``speed_fps`` from
    ``from_deg`` (deg from the heading, + from the right) and an aircraft sideslip
    ``sideslip_deg`` at ``velocity_fps``: S sin(psi) + V0 tan(beta) (arrays broadcast)."""
    psi, beta = np.radians(from_deg), np.radians(sideslip_deg)
    return speed_fps * np.sin(psi) + velocity_fps * np.tan(beta)


def lateral_fields(c: dict, inputs: dict, n: int) -> dict:
    """The Conditions arrays of the out-of-plane dispersions (:data:`LATERAL_VARS`) of ``n``
    cases: the steady wind ``wind_fps`` (n, 3) = the flight's + the crosswind
    -S (cos psi, sin psi, 0) (speed S ft/s from direction psi, deg from the heading, + from the
    right) + the sideslip as the lateral air velocity (0, -V0 tan(beta), 0) (V0 the case's
    velocity); ``cpss_cg_y_ft`` and ``attach_y_ft`` (n,) the flight's + the lateral shifts
    (in / 12); ``aircraft_roll_deg`` (n,) the flight's + the drawn roll at release.

    Arguments:
        c: the batch's condition arrays (name -> (n, ...)), with ``velocity_fps``.
        inputs: drawn values (name -> (n,)); a lateral variable left out is 0.
        n: number of cases.
    """

    def get(k):
        return np.broadcast_to(np.asarray(inputs.get(k, 0.0), dtype=float), (n,))

    speed, psi = get("crosswind_speed_fps"), np.radians(get("crosswind_from_deg"))
    v0 = np.broadcast_to(np.asarray(c["velocity_fps"], dtype=float), (n,))
    w = np.zeros((n, 3))
    w[:, 0] = -speed * np.cos(psi)
    w[:, 1] = -lateral_air_velocity_fps(speed, get("crosswind_from_deg"), v0, get("sideslip_deg"))
    return {
        "wind_fps": c["wind_fps"] + w,
        "cpss_cg_y_ft": c["cpss_cg_y_ft"] + get("cpss_cg_dy_in") / 12.0,
        "attach_y_ft": c["attach_y_ft"] + get("attach_dy_in") / 12.0,
        "aircraft_roll_deg": c["aircraft_roll_deg"] + get("aircraft_roll_deg"),
    }


def with_window(cond_arrays: dict, pitch_box, rate_box, window_s) -> dict:
    """Batched condition arrays with one logic window set for every case.

    Arguments:
        cond_arrays: name -> (cases, ...) arrays (:func:`build_batch`).
        pitch_box: pitch box (lo, hi), deg.
        rate_box: pitch-rate box (lo, hi), deg/s.
        window_s: window (open, close), s after ramp clear.

    Returns:
        A new dict (the other arrays shared) with ``pitch_box_deg``, ``rate_box_dps`` and
        ``window_s`` replaced by (cases, 2) arrays.
    """
    c = dict(cond_arrays)
    n = len(c["pitch_box_deg"])
    c["pitch_box_deg"] = np.tile(np.asarray(pitch_box, dtype=float), (n, 1))
    c["rate_box_dps"] = np.tile(np.asarray(rate_box, dtype=float), (n, 1))
    c["window_s"] = np.tile(np.asarray(window_s, dtype=float), (n, 1))
    return c
