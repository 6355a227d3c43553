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
    threefry arithmetic, so the same bits whatever the batch).

    Arguments:
        seed: seed of the run (an integer; ``jax.random.PRNGKey``).
        case_index: case indices, (cases,) non-negative integers (folded in as uint32).
        names: the variables' names, one column each, in this order.

    Returns:
        numpy float64 array (cases, variables) of draws in [0, 1); zeros of that shape where
        there are no names or no cases.
    """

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

    Arguments:
        params: the flight's nominal :class:`~cpasjax.config.Params`.
        cond: the flight's :class:`~cpasjax.config.Conditions`.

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
    have correlation rho exactly; for uniform ones (6 / pi) asin(rho / 2).

    Arguments:
        u: independent U(0, 1) draws, (cases, variables).
        corr: correlation matrix of the normal scores, (variables, variables), positive
            definite, in the column order of ``u``; None: independent.

    Returns:
        numpy array (cases, variables) of U(0, 1) draws (``u`` itself where ``corr`` is None).
    """
    if corr is None:
        return u

    L = np.linalg.cholesky(corr)
    z = np.asarray(ndtri(np.clip(u, U_MIN, 1.0 - U_MIN)))
    return np.asarray(ndtr(z @ L.T))


def draw_inputs(disp: Dispersions, seed: int, case_index, nominal: dict) -> dict[str, np.ndarray]:
    """Per-case input values of the dispersed variables (name -> (cases,) array).

    Arguments:
        disp: the dispersions (variables and their correlation).
        seed: seed of the draws (:func:`uniforms`).
        case_index: case indices, (cases,).
        nominal: nominal value of every variable, name -> float in its unit
            (:func:`nominal_values`).

    Returns:
        dict name -> (cases,) float array in the variable's unit, for each variable of ``disp``:
        :meth:`Variable.value` of its (correlated, :func:`correlated_uniforms`) draws.
    """
    u = correlated_uniforms(uniforms(seed, case_index, disp.names), disp.correlation)
    return {v.name: v.value(u[:, j], nominal[v.name]) for j, v in enumerate(disp.variables)}


def aircraft_rate_table(ref: dict, altitude_ft: float, first_motion_s: float, factor):
    """``config.mean_aircraft_rate`` with a fixed number of knots (so cases batch): the knots at
    or before first motion are moved past the end of the profile with q = 0 (the table is 0
    outside anyway). Returns ``t (K,)`` and ``q (cases, K)``.

    The profile is shifted so that its first-motion anchor (the 35 kft one above 30000 ft, else
    the 25 kft one) falls at ``first_motion_s``; two knots at first motion (q 0 just before it,
    the profile's value at it) start the table, so K is the profile's number of knots + 2.

    Arguments:
        ref: the reference dict (``aircraft.mean_pitch_rate_profile``: ``t_rc_s``, ``q_dps``
            and ``first_motion_anchor_t_rc_s``).
        altitude_ft: flight altitude, ft (picks the anchor).
        first_motion_s: first motion the profile is anchored at, s t-RC.
        factor: aircraft-rate factor (``ac_rate_factor``), scalar or (cases,): scales q.

    Returns:
        (t, q): knot times (K,), s t-RC, and aircraft pitch rates (cases, K), deg/s (a scalar
        ``factor`` gives one case).
    """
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
    ``configuration``), in declaration order.

    Returns:
        tuple of str.
    """

    return tuple(f.name for f in dataclasses.fields(Conditions) if f.name != "configuration")


def param_fields():
    """Names of the fitted parameters (:data:`cpasjax.config.PARAM_NAMES`), in order.

    Returns:
        tuple of str.
    """

    return tuple(PARAM_NAMES)


def build_batch(base_params, base_cond, inputs: dict, n: int, rate_anchor_s: float, ref: dict):
    """numpy leaves (cases, ...) of Params and Conditions for ``n`` cases with ``inputs``.

    Arguments:
        base_params: the flight's nominal Params (the undispersed parameters).
        base_cond: the flight's Conditions (the undispersed fields; its ``altitude_ft`` picks
            the aircraft-rate anchor).
        inputs: drawn values, name -> (n,) array in the variable's unit (:func:`draw_inputs`);
            a variable left out keeps its nominal (``ac_rate_factor`` 1, the CG shifts 0 in).
        n: number of cases.
        rate_anchor_s: first motion the aircraft-rate profile is anchored at, s t-RC
            (:func:`aircraft_rate_table`).
        ref: the reference dict.

    Returns:
        (p, c): the Params leaves, name -> (n,) float arrays (:func:`param_fields`), and the
        Conditions leaves, name -> (n, ...) float arrays (:func:`condition_fields`):
        ``cpss_cg_offset_ft`` (n, 2) shifted by (cpss_cg_dx_in, cpss_cg_dz_in) / 12, the
        out-of-plane fields of :func:`lateral_fields` where a lateral variable is dispersed,
        ``ac_rate_t_rc_s`` (n, K) s t-RC and ``ac_rate_dps`` (n, K) deg/s the cases'
        aircraft-rate tables.
    """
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
    ``sideslip_deg`` at ``velocity_fps``: S sin(psi) + V0 tan(beta) (arrays broadcast).

    Arguments:
        speed_fps: crosswind speed S, ft/s.
        from_deg: direction psi the crosswind blows from, deg from the aircraft heading
            (+ clockwise seen from above: 90 from the right).
        velocity_fps: aircraft velocity V0, ft/s.
        sideslip_deg: aircraft sideslip beta, deg (+ the relative wind from the right).

    Returns:
        numpy array of the broadcast shape, ft/s; the steady wind's y component (+ right) is its
        negative (:func:`lateral_fields`).
    """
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
        c: the batch's condition arrays (name -> (n, ...)), with ``velocity_fps``,
            ``wind_fps``, ``cpss_cg_y_ft``, ``attach_y_ft`` and ``aircraft_roll_deg``.
        inputs: drawn values (name -> (n,)); a lateral variable left out is 0.
        n: number of cases.

    Returns:
        A new dict with ``wind_fps`` (n, 3) ft/s, ``cpss_cg_y_ft`` (n,) ft, ``attach_y_ft``
        (n,) ft and ``aircraft_roll_deg`` (n,) deg (``c`` is not changed).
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
