"""Monte Carlo dispersion runs, separation-window tuning and their scale-out (GitHub issue 6).

Pipeline: a dispersion file (:data:`DEFAULT_DISPERSIONS`, format in that file) -> per-case draws
that depend only on ``(seed, case index)`` -> batched Params/Conditions -> ``jit(vmap(sim))`` over
fixed-width lane groups -> chunk files (resumable) -> ``cases.csv``, ``summary.json``, plots.

Determinism. XLA's CPU code generator picks the order of its reductions (sums, small matrix
products) from the *shape* of the batch, so one case solved in a vmap of width 4 and of width 8
differs in the last bits, and the adaptive step controller amplifies that (measured: 1e-7 s in
event times, tens of solver steps). Results are therefore bit-identical for a fixed **lane
width** (``lanes``: the compiled vmap width, part of the run fingerprint), whatever the chunk size
(``batch``: cases per task and per chunk file), the number of workers or the chunk order: every
lane group of a chunk is padded to the full lane width with copies of its last case, and the
padding is dropped.

Scale-out: chunks are independent tasks (no communication): in process (``workers == 1``), Ray
tasks (``workers > 1`` starts a local Ray; ``address`` joins a cluster) or, without Ray, a
``ProcessPoolExecutor`` with the ``spawn`` start method. Ray and spawn start fresh interpreters,
never ``fork`` after JAX started; each worker compiles its own ``jit(vmap(sim))`` once and keeps it
for all its tasks. Tasks carry plain numpy arrays (no files are read on the workers); the driver
writes every chunk file (atomically) as its result arrives.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import sys
import time
import zlib
from collections.abc import Callable, Iterable, Iterator
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from . import log as _log
from .atomic import atomic_savefig, atomic_write, atomic_write_json, atomic_write_text
from .errors import CpasError, DataError
from .inference.stats import wilson_interval
from .inputs import check_out_dir, loads_json, param_bounds, read_json_file, short
from .outputs import EVENT_NAMES  # one definition (events.json's order)
from .provenance import flight_inputs, provenance

FORMAT = "cpasjax-dispersions/1"
RUN_FORMAT = "cpasjax-montecarlo/1"
DEFAULT_DISPERSIONS = "data/dispersions_default.json"
DEFAULT_LANES = 64
DEFAULT_BATCH = 64
TRAJECTORY_CASES = 64
"""Cases with an index below this keep their pitch / rate histories (plots)."""
GRID_RATE_HZ = 100.0
GRID_END_S = 7.0

PARAM_VARS = (
    "cds_ft2",
    "n_fill",
    "expopen",
    "ck",
    "t_inflation_s",
    "cmq_wake",
    "cmq",
    "wake_distance_in",
    "kcm_ptv",
)
COND_VARS = (
    "ramp_angle_deg",
    "velocity_fps",
    "mated_mass_lbm",
    "mated_iyy_lbm_in2",
    "separation_lag_s",
)
OTHER_VARS = ("ac_rate_factor", "cpss_cg_dx_in", "cpss_cg_dz_in")
VARIABLES = PARAM_VARS + COND_VARS + OTHER_VARS
MODES = ("absolute", "scale", "offset")
ANCHORS = ("nominal_simulated_first_motion", "observed_first_motion")

OUTPUT_NAMES = (
    "window_entry_pitch_deg",
    "window_entry_q_dps",
    "handover_alpha_deg",
    "handover_pitch_deg",
    "handover_q_dps",
    "min_pitch_deg",
    "max_q_dps",
    "peak_line_load_lbf",
    "peak_reposition_line_lbf",
    "peak_sling_lbf",
)
HANDOVER_CLASSES = ("apex_forward", "heat_shield_forward", "over_rotating")
OK = "ok"
WINDOW_NOT_ENTERED = "window never entered (command at window close)"
"""An outcome, not a failure: the solver completed, the separation command came at window close
(counted in summary ``counts.window_not_entered`` and ``outcomes``, not in ``failed``)."""
NON_FINITE_OUTPUT = "non-finite output"
#: Bounds of the dispersed values that are not one of the nine parameters (whose bounds are
#: cpasjax.fit.BOUNDS): (lo, hi, unit). mated_mass_lbm's lower bound is the PTV mass (reference).
OTHER_BOUNDS = {
    "ramp_angle_deg": (-10.0, 20.0, "deg"),
    "velocity_fps": (1.0, 2000.0, "ft/s"),
    "mated_mass_lbm": (None, 200_000.0, "lbm"),
    "mated_iyy_lbm_in2": (1.0, 1.0e11, "lbm in^2"),
    "separation_lag_s": (0.0, 1.0, "s"),
    "ac_rate_factor": (0.0, 5.0, "nd"),
    "cpss_cg_dx_in": (-50.0, 50.0, "in"),
    "cpss_cg_dz_in": (-50.0, 50.0, "in"),
}


class ChunksFailed(CpasError, RuntimeError):
    """Some chunks of a run raised (the completed ones are kept; rerunning resumes): exit 1."""


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------------
# Dispersion file
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Variable:
    """One dispersed variable: its ``distribution`` turns a U(0, 1) draw into the drawn value d
    (uniform on [low, high]; normal(mean, sigma); normal(mean, sigma) truncated to [low, high]),
    its ``mode`` turns d into the input (absolute: d; scale: nominal x d; offset: nominal + d).
    ``low`` / ``high``: the uniform / truncation range; for an untruncated normal the extreme
    values a float64 uniform can give (mean -+ 8.2 sigma), so the bounds check covers every
    draw."""

    name: str
    mode: str
    low: float
    high: float
    distribution: str = "uniform"
    mean: float = math.nan
    sigma: float = math.nan

    def drawn(self, u: np.ndarray) -> np.ndarray:
        """The drawn value d of uniforms ``u`` (inverse CDF: monotone in u)."""
        u = np.asarray(u, dtype=float)
        if self.distribution == "uniform":
            return self.low + (self.high - self.low) * u
        from jax.scipy.special import ndtr, ndtri

        uu = np.clip(u, U_MIN, 1.0 - U_MIN)
        if self.distribution == "normal":
            return self.mean + self.sigma * np.asarray(ndtri(uu))
        a = float(ndtr((self.low - self.mean) / self.sigma))
        b = float(ndtr((self.high - self.mean) / self.sigma))
        z = np.asarray(ndtri(np.clip(a + (b - a) * uu, U_MIN, 1.0 - U_MIN)))
        return np.clip(self.mean + self.sigma * z, self.low, self.high)

    def value(self, u: np.ndarray, nominal: float) -> np.ndarray:
        d = self.drawn(u)
        if self.mode == "scale":
            return nominal * d
        if self.mode == "offset":
            return nominal + d
        return d

    def to_dict(self) -> dict:
        out = {"mode": self.mode, "distribution": self.distribution, "range": [self.low, self.high]}
        if self.distribution != "uniform":
            out |= {"mean": self.mean, "sigma": self.sigma}
        return out


#: Smallest uniform the inverse normal CDF is given (2^-53: the spacing of float64 below 1).
U_MIN = 2.0**-53
#: |z| of the inverse normal CDF at U_MIN: an untruncated normal's draws lie within mean -+ this.
Z_MAX = 8.2095361516013874
DISTRIBUTIONS = ("uniform", "normal", "truncated_normal")


@dataclasses.dataclass(frozen=True)
class Dispersions:
    """A dispersion file resolved for one flight altitude."""

    source: str
    variables: tuple[Variable, ...]
    anchor: str
    document: dict
    correlation: np.ndarray | None = None
    """Correlation matrix of the variables' normal scores (Gaussian copula; None:
    independent), in the order of ``variables``."""

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.variables)


def default_dispersions_text() -> str:
    return resources.files("cpasjax").joinpath(DEFAULT_DISPERSIONS).read_text()


def load_dispersions(path: str | Path | None, altitude_ft: float) -> Dispersions:
    """Read and validate a dispersion file (default: the package's), ranges for ``altitude_ft``
    (the values' bounds are checked by :func:`check_dispersion_bounds` once the nominals are
    known)."""
    if path is None:
        name = "cpasjax/" + DEFAULT_DISPERSIONS
        doc = loads_json(default_dispersions_text(), name, "a dispersion JSON file")
    else:
        name = str(path)
        doc = read_json_file(path, "a dispersion JSON file")
    return parse_dispersions(doc, altitude_ft, name)


def parse_dispersions(doc: Any, altitude_ft: float, name: str = "dispersions") -> Dispersions:
    if not isinstance(doc, dict):
        raise DataError(name, None, "not a JSON object", f"an object with format {FORMAT!r}")
    if doc.get("format") != FORMAT:
        raise DataError(name, "format", f"{doc.get('format')!r}", repr(FORMAT))
    anchor = ANCHORS[0]
    ac = doc.get("aircraft_rate", {})
    if not isinstance(ac, dict):
        raise DataError(name, "aircraft_rate", "not an object", "an object with 'anchor'")
    anchor = ac.get("anchor", anchor)
    if anchor not in ANCHORS:
        raise DataError(name, "aircraft_rate.anchor", f"{anchor!r}", " or ".join(ANCHORS))
    variables = doc.get("variables")
    if not isinstance(variables, dict):
        raise DataError(name, "variables", "missing or not an object", "name -> specification")
    out = []
    for vname, spec in variables.items():
        where = f"variables.{vname}"
        if vname not in VARIABLES:
            raise DataError(name, where, "unknown variable", "one of " + ", ".join(VARIABLES))
        if not isinstance(spec, dict):
            raise DataError(name, where, "not an object", "mode, distribution, range")
        mode = spec.get("mode", "absolute")
        if mode not in MODES:
            raise DataError(name, where + ".mode", f"{mode!r}", " or ".join(MODES))
        dist = spec.get("distribution", "uniform")
        if dist not in DISTRIBUTIONS:
            raise DataError(
                name, where + ".distribution", f"{short(dist)}", " or ".join(DISTRIBUTIONS)
            )
        out.append(_variable(vname, mode, dist, spec, altitude_ft, name, where))
    order = {v: i for i, v in enumerate(VARIABLES)}
    out.sort(key=lambda v: order[v.name])
    corr = _correlation(doc.get("correlations"), [v.name for v in out], name)
    return Dispersions(name, tuple(out), anchor, doc, corr)


def _finite_number(x, name, where, what) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise DataError(name, where, f"is {short(x)}", what)
    return float(x)


def _variable(vname, mode, dist, spec, altitude_ft, name, where) -> Variable:
    if dist == "uniform":
        lo, hi = _range_for_altitude(spec, altitude_ft, name, where)
        return Variable(vname, mode, lo, hi)
    mean = _finite_number(spec.get("mean"), name, where + ".mean", "a finite number (the mean)")
    sigma = _finite_number(spec.get("sigma"), name, where + ".sigma", "a number > 0")
    if sigma <= 0:
        raise DataError(name, where + ".sigma", f"is {sigma:g}", "a number > 0")
    if dist == "normal":
        if "range" in spec or "by_altitude" in spec:
            raise DataError(
                name, where + ".range", "given for an untruncated normal", "truncated_normal"
            )
        return Variable(vname, mode, mean - Z_MAX * sigma, mean + Z_MAX * sigma, dist, mean, sigma)
    lo, hi = _range_for_altitude(spec, altitude_ft, name, where)
    if not lo < hi:
        raise DataError(name, where + ".range", f"is {[lo, hi]}", "[low, high] with low < high")
    return Variable(vname, mode, lo, hi, dist, mean, sigma)


def _correlation(spec, names: list[str], name: str) -> np.ndarray | None:
    """Correlation matrix of the normal scores from ``correlations``: a list of
    {"variables": [a, b], "rho": r}, |r| < 1, each pair once; positive definite."""
    if spec is None:
        return None
    if not isinstance(spec, list):
        raise DataError(name, "correlations", f"is {short(spec)}", 'a list of {"variables", "rho"}')
    R = np.eye(len(names))
    seen = set()
    for i, c in enumerate(spec):
        where = f"correlations[{i}]"
        if not isinstance(c, dict):
            raise DataError(name, where, f"is {short(c)}", '{"variables": [a, b], "rho": r}')
        pair = c.get("variables")
        if (
            not isinstance(pair, list)
            or len(pair) != 2
            or not all(isinstance(x, str) for x in pair)
            or pair[0] == pair[1]
        ):
            raise DataError(name, where + ".variables", f"is {short(pair)}", "two variable names")
        for x in pair:
            if x not in names:
                raise DataError(
                    name,
                    where + ".variables",
                    f"{x!r} is not dispersed",
                    "one of " + ", ".join(names),
                )
        key = frozenset(pair)
        if key in seen:
            raise DataError(name, where, f"pair {pair} given twice", "each pair once")
        seen.add(key)
        rho = _finite_number(c.get("rho"), name, where + ".rho", "-1 < rho < 1")
        if not -1.0 < rho < 1.0:
            raise DataError(name, where + ".rho", f"is {rho:g}", "-1 < rho < 1")
        a, b = names.index(pair[0]), names.index(pair[1])
        R[a, b] = R[b, a] = rho
    try:
        np.linalg.cholesky(R)
    except np.linalg.LinAlgError:
        raise DataError(
            name,
            "correlations",
            "the pairs give a correlation matrix that is not positive definite",
            "consistent correlations (e.g. a-b 0.9 and b-c 0.9 need a-c > 0.62)",
        ) from None
    return R


def _range_for_altitude(spec, altitude_ft, name, where):
    if "by_altitude" in spec:
        bands = spec["by_altitude"]
        if not isinstance(bands, list) or not bands:
            raise DataError(
                name,
                where + ".by_altitude",
                f"is {short(bands)}",
                'a list of bands {"up_to_altitude_ft": ft, "range": [low, high]}',
            )
        for i, band in enumerate(bands):
            key = f"{where}.by_altitude[{i}]"
            if not isinstance(band, dict):
                raise DataError(
                    name, key, f"is {short(band)}", '{"up_to_altitude_ft": ft, "range": [lo, hi]}'
                )
            top = band.get("up_to_altitude_ft")
            if top is not None and (
                isinstance(top, bool) or not isinstance(top, (int, float)) or not math.isfinite(top)
            ):
                raise DataError(
                    name,
                    key + ".up_to_altitude_ft",
                    f"is {short(top)}",
                    "a finite altitude in ft, or no key (the last band)",
                )
            if top is None or altitude_ft <= float(top):
                return _check_range(band.get("range"), name, f"{key}.range")
        raise DataError(
            name,
            where + ".by_altitude",
            f"no band covers altitude {altitude_ft:g} ft",
            "a last band without up_to_altitude_ft",
        )
    return _check_range(spec.get("range"), name, where + ".range")


def _check_range(r, name, where):
    ok = (
        isinstance(r, list)
        and len(r) == 2
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in r)
        and all(math.isfinite(x) for x in r)
        and r[0] <= r[1]
    )
    if not ok:
        raise DataError(name, where, short(r), "[low, high] with low <= high (finite numbers)")
    return float(r[0]), float(r[1])


def check_dispersion_bounds(disp: Dispersions, nominal: dict, bag_strip_s: float, ref: dict):
    """Every dispersed variable's extreme values (``range`` through its ``mode`` and the
    nominal) within its bounds: :data:`cpasjax.fit.BOUNDS` for the nine parameters
    (t_inflation_s around the observed bag strip), :data:`OTHER_BOUNDS` for the others. DataError
    naming the variable otherwise (before anything is compiled)."""
    from .config import PARAM_UNITS

    pb = param_bounds(bag_strip_s)
    for v in disp.variables:
        if v.name in pb:
            (lo, hi), unit = pb[v.name], PARAM_UNITS[v.name]
            lo_open = False
        else:
            lo, hi, unit = OTHER_BOUNDS[v.name]
            lo_open = lo is None
            if lo is None:  # above the PTV mass: the CPSS gets the rest
                lo = float(ref["mass_properties"]["ptv_mass_lbm"])
        a, b = (float(x) for x in v.value(np.array([0.0, 1.0]), nominal[v.name]))
        a, b = min(a, b), max(a, b)
        bad = (a <= lo if lo_open else a < lo) or b > hi or not (math.isfinite(a + b))
        if bad:
            rel = "<" if lo_open else "<="
            raise DataError(
                disp.source,
                f"variables.{v.name}",
                f"{v.mode} range {[v.low, v.high]} gives {v.name} {a:.6g} .. {b:.6g} {unit}",
                f"{lo:g} {rel} {v.name} <= {hi:g} {unit}",
            )


# ---------------------------------------------------------------------------------------------
# Draws and batched inputs
# ---------------------------------------------------------------------------------------------


def _tag(name: str) -> int:
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


@functools.lru_cache(maxsize=1)
def _uniform_fn():
    import jax
    import jax.numpy as jnp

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
    import jax
    import jax.numpy as jnp

    names = tuple(names)
    idx = np.asarray(case_index, dtype=np.int64)
    if not names or idx.size == 0:
        return np.zeros((idx.size, len(names)))
    tags = jnp.asarray([_tag(n) for n in names], dtype=jnp.uint32)
    key = jax.random.PRNGKey(int(seed))
    return np.asarray(_uniform_fn()(key, jnp.asarray(idx, dtype=jnp.uint32), tags))


def nominal_values(params, cond) -> dict[str, float]:
    out = {k: float(getattr(params, k)) for k in PARAM_VARS}
    out.update({k: float(getattr(cond, k)) for k in COND_VARS})
    out.update(ac_rate_factor=1.0, cpss_cg_dx_in=0.0, cpss_cg_dz_in=0.0)
    return out


def correlated_uniforms(u: np.ndarray, corr: np.ndarray | None) -> np.ndarray:
    """Gaussian copula: independent U(0, 1) draws (cases, variables) -> uniforms whose normal
    scores have the correlation matrix ``corr`` (None: unchanged). Row by row, so a case's
    draws still depend on (seed, case, variable) only. For normal marginals the values then
    have correlation rho exactly; for uniform ones (6 / pi) asin(rho / 2)."""
    if corr is None:
        return u
    from jax.scipy.special import ndtr, ndtri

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
    from .config import Conditions

    return tuple(f.name for f in dataclasses.fields(Conditions) if f.name != "configuration")


def param_fields():
    from .config import PARAM_NAMES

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
    t_rate, q_rate = aircraft_rate_table(
        ref,
        float(base_cond.altitude_ft),
        rate_anchor_s,
        np.broadcast_to(np.asarray(inputs.get("ac_rate_factor", 1.0), dtype=float), (n,)),
    )
    c["ac_rate_t_rc_s"] = np.broadcast_to(t_rate, (n, t_rate.size)).copy()
    c["ac_rate_dps"] = q_rate
    return p, c


def with_window(cond_arrays: dict, pitch_box, rate_box, window_s) -> dict:
    c = dict(cond_arrays)
    n = len(c["pitch_box_deg"])
    c["pitch_box_deg"] = np.tile(np.asarray(pitch_box, dtype=float), (n, 1))
    c["rate_box_dps"] = np.tile(np.asarray(rate_box, dtype=float), (n, 1))
    c["window_s"] = np.tile(np.asarray(window_s, dtype=float), (n, 1))
    return c


# ---------------------------------------------------------------------------------------------
# Solving (runs on the workers too: everything here takes and returns plain numpy)
# ---------------------------------------------------------------------------------------------


def mc_options(line: str, **kw):
    """Simulator options of the Monte Carlo: the deck phase at the common tolerance (its tight
    default only serves forward sensitivities, which the Monte Carlo does not need)."""
    from . import api

    kw.setdefault("deck_rtol", 1e-6)
    return api.sim_options(line, **kw)


def options_dict(options) -> dict:
    return {f.name: getattr(options, f.name) for f in dataclasses.fields(options)}


def make_grid(t_start_s: float, rate_hz: float = GRID_RATE_HZ, t_end_s: float = GRID_END_S):
    """Output grid of the runs: 100 Hz frames from just before the inflation start to 7 s t-RC
    (min pitch, max rate and peak loads are taken on it)."""
    from . import api

    t0 = math.floor((t_start_s - 0.02) * rate_hz) / rate_hz
    return api.default_grid(t0, t_end_s, rate_hz)


def _lanes(sim, ts, P, C):
    """The vmapped per-case function: per-case scalars and the pitch / rate histories."""
    import jax

    def one(p, c):
        sol = sim(p, c, ts)
        return {
            "events": sol.events,
            "outputs": sol.outputs,
            "status": sol.status,
            "window_entered": sol.window_entered,
            "steps": sol.steps,
            "pitch_deg": sol.channels["pitch_deg"],
            "q_dps": sol.channels["q_dps"],
        }

    return jax.vmap(one)(P, C)


@functools.lru_cache(maxsize=1)
def _lanes_jit():
    from .exported import cached_jit

    return cached_jit(_lanes, name="montecarlo-lanes")


@functools.lru_cache(maxsize=8)
def lane_solver(configuration: str, options_items: tuple, grid_spec: tuple):
    """``jit(vmap(sim))`` of (params, conditions) batches (:func:`_lanes`), one per process and
    (configuration, options, grid); compiled once per lane width, the traced program kept on
    disk (:mod:`cpasjax.exported`)."""
    import jax.numpy as jnp

    from . import api
    from .model.simulate import SimOptions

    sim = api.make_simulator(configuration, SimOptions(**dict(options_items)))
    ts = jnp.asarray(api.default_grid(*grid_spec), dtype=float)
    return functools.partial(_lanes_jit(), sim, ts)


def _to_pytrees(configuration, p: dict, c: dict, sel):
    import jax.numpy as jnp

    from .config import Conditions, Params

    P = Params(**{k: jnp.asarray(v[sel]) for k, v in p.items()})
    C = Conditions(**{k: jnp.asarray(v[sel]) for k, v in c.items()}, configuration=configuration)
    return P, C


def solve_chunk(task: dict) -> dict:
    """Solve one chunk (a task). ``task``: configuration, options (items), grid (start, end,
    rate), lanes, case_index, params / conditions (name -> numpy array, leading axis = case),
    keep_trajectory (bool per case). Returns numpy arrays, one row per case."""
    import jax

    fn = lane_solver(task["configuration"], task["options"], task["grid"])
    lanes = int(task["lanes"])
    n = len(task["case_index"])
    parts = []
    t_start = time.perf_counter()
    for start in range(0, n, lanes):
        idx = np.arange(start, min(start + lanes, n))
        sel = np.concatenate([idx, np.full(lanes - idx.size, idx[-1])])
        P, C = _to_pytrees(task["configuration"], task["params"], task["conditions"], sel)
        out = jax.device_get(fn(P, C))
        parts.append(jax.tree_util.tree_map(lambda x, m=idx.size: np.asarray(x)[:m], out))
    out = jax.tree_util.tree_map(lambda *x: np.concatenate(x), *parts)
    res = {"case_index": np.asarray(task["case_index"], dtype=np.int64)}
    for k in EVENT_NAMES:
        res["ev_" + k] = np.asarray(out["events"][k], dtype=float)
    for k in OUTPUT_NAMES:
        res["out_" + k] = np.asarray(out["outputs"][k], dtype=float)
    res["status"] = np.asarray(out["status"], dtype=np.int64)
    res["window_entered"] = np.asarray(out["window_entered"], dtype=bool)
    res["steps"] = np.asarray(out["steps"], dtype=np.int64)
    keep = np.asarray(task.get("keep_trajectory", np.zeros(n, bool)), dtype=bool)
    res["traj_case"] = res["case_index"][keep]
    res["traj_pitch_deg"] = np.asarray(out["pitch_deg"])[keep].astype(np.float32)
    res["traj_q_dps"] = np.asarray(out["q_dps"])[keep].astype(np.float32)
    res["wall_s"] = np.asarray(time.perf_counter() - t_start)
    res["pid"] = np.asarray(os.getpid())
    return res


# ---------------------------------------------------------------------------------------------
# Executors: in process, Ray, process pool (spawn)
# ---------------------------------------------------------------------------------------------


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except Exception:  # noqa: BLE001 - any import failure means "no Ray"
        return False
    return True


class Executor:
    """Runs tasks (``solve_chunk``) and yields ``(key, result, error)`` as they complete."""

    kind = "inline"
    parallelism = 1

    def run(self, tasks: dict) -> Iterator[tuple[Any, dict | None, BaseException | None]]:
        for key, task in tasks.items():
            try:
                yield key, solve_chunk(task), None
            except Exception as e:  # noqa: BLE001 - reported per chunk, run goes on
                yield key, None, e

    def close(self) -> None:
        pass


class RayExecutor(Executor):
    kind = "ray"

    def __init__(self, workers: int, address: str | None):
        import logging

        import ray

        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            kw = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR)
            if address:
                ray.init(address=address, **kw)
            else:
                ray.init(num_cpus=max(1, workers), **kw)
            self._started = True
        cpus = int(ray.cluster_resources().get("CPU", 1)) if address else workers
        self.parallelism = max(1, cpus)
        self._remote = ray.remote(num_cpus=1, max_retries=0)(solve_chunk)

    def run(self, tasks):
        ray = self._ray
        pending = {self._remote.remote(task): key for key, task in tasks.items()}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                key = pending.pop(ref)
                try:
                    yield key, ray.get(ref), None
                except Exception as e:  # noqa: BLE001
                    yield key, None, e

    def close(self):
        if self._started:
            self._ray.shutdown()


class ProcessExecutor(Executor):
    kind = "process"

    def __init__(self, workers: int):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.parallelism = max(1, workers)
        self._pool = ProcessPoolExecutor(
            max_workers=max(1, workers), mp_context=multiprocessing.get_context("spawn")
        )

    def run(self, tasks):
        from concurrent.futures import as_completed

        futs = {self._pool.submit(solve_chunk, task): key for key, task in tasks.items()}
        for f in as_completed(futs):
            key = futs[f]
            try:
                yield key, f.result(), None
            except Exception as e:  # noqa: BLE001
                yield key, None, e

    def close(self):
        self._pool.shutdown(wait=True, cancel_futures=True)


def make_executor(workers: int = 1, address: str | None = None, backend: str = "auto") -> Executor:
    """``workers == 1`` and no address: in process. Otherwise Ray (local with ``workers`` CPUs,
    or the cluster at ``address``), or without Ray a spawn process pool."""
    if backend == "inline" or (backend == "auto" and workers <= 1 and not address):
        return Executor()
    if backend in ("auto", "ray") and ray_available():
        return RayExecutor(workers, address)
    if backend == "ray" or address:
        raise DataError("--backend", "ray", "Ray is not installed", "pip install 'ray>=2.60'")
    return ProcessExecutor(workers)


# ---------------------------------------------------------------------------------------------
# Chunks on disk
# ---------------------------------------------------------------------------------------------


def chunk_path(out_dir: Path, k: int) -> Path:
    return Path(out_dir) / "chunks" / f"chunk_{k:05d}.npz"


def write_npz_atomic(path: Path, arrays: dict) -> None:
    def w(tmp: str) -> None:
        with open(tmp, "wb") as fh:  # a handle: np.savez would append ".npz" to a name
            np.savez(fh, **arrays)

    atomic_write(path, w)


def read_chunk(path: Path, fingerprint: str, case_index: np.ndarray) -> dict | None:
    """A complete chunk of this run, or None (missing, unreadable or other cases)."""
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:  # closed on failure
            d = {k: z[k] for k in z.files}
    except FileNotFoundError:
        return None
    except Exception as e:  # noqa: BLE001 - damaged file: recompute it
        log(f"[montecarlo] {path.name}: unreadable ({type(e).__name__}); recomputing it")
        return None
    if str(d.get("fingerprint")) != fingerprint:
        raise DataError(
            str(path),
            "fingerprint",
            f"{d.get('fingerprint')!s} is another run's chunk",
            f"chunks of run {fingerprint} only (use a new --out)",
        )
    if not np.array_equal(d.get("case_index"), case_index):
        return None
    return d


# ---------------------------------------------------------------------------------------------
# Run setup shared by montecarlo and window-tune
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Setup:
    flight: Any
    ref: dict
    disp: Dispersions
    base_params: Any
    base_cond: Any
    nominal: dict
    configuration: str
    options: Any
    grid_spec: tuple
    lanes: int
    seed: int

    def task(self, case_index, p, c, keep=None) -> dict:
        n = len(case_index)
        return {
            "configuration": self.configuration,
            "options": tuple(sorted(options_dict(self.options).items())),
            "grid": self.grid_spec,
            "lanes": self.lanes,
            "case_index": np.asarray(case_index, dtype=np.int64),
            "params": p,
            "conditions": c,
            "keep_trajectory": np.zeros(n, bool) if keep is None else keep,
        }

    def case_task(self, case_index, anchor_s, window=None) -> dict:
        idx = np.asarray(case_index, dtype=np.int64)
        inputs = draw_inputs(self.disp, self.seed, idx, self.nominal)
        p, c = build_batch(self.base_params, self.base_cond, inputs, idx.size, anchor_s, self.ref)
        if window is not None:
            c = with_window(c, *window)
        task = self.task(idx, p, c, idx < TRAJECTORY_CASES)
        task["inputs"] = inputs
        return task

    def nominal_task(self, anchor_s) -> dict:
        p, c = build_batch(self.base_params, self.base_cond, {}, 1, anchor_s, self.ref)
        return self.task(np.array([-1]), p, c, np.array([True]))


def run_provenance(s: Setup) -> dict:
    """The provenance block of a Monte Carlo / window-tune output: the flight folder's files and
    a dispersion file (when one was given) hashed."""
    inputs = flight_inputs(s.flight.path)
    if s.disp.source and Path(s.disp.source).is_file():
        inputs["dispersions"] = s.disp.source
    return provenance(inputs)


def setup(
    flight_dir,
    dispersions=None,
    *,
    seed=0,
    line="auto",
    lanes=DEFAULT_LANES,
    rate_hz=GRID_RATE_HZ,
    options=None,
) -> Setup:
    from . import api

    fl = api.as_flight(flight_dir)
    line = api.resolve_line(line, fl.configuration)
    ref = api.reference()
    alt = fl.table1.altitude_ft
    disp = (
        dispersions if isinstance(dispersions, Dispersions) else load_dispersions(dispersions, alt)
    )
    if lanes < 1:
        raise DataError("--lanes", None, f"{lanes}", "a positive integer")
    from .inputs import check_flight_model

    check_flight_model(fl)
    p0 = api.nominal_params_for(fl)
    c0 = api.conditions_from_flight(fl)
    nominal = nominal_values(p0, c0)
    check_dispersion_bounds(disp, nominal, fl.events["bag_strip_s"], ref)
    t0 = float(p0.t_inflation_s)
    g = make_grid(t0, rate_hz)
    grid_spec = (float(g[0]), float(g[-1]), float(rate_hz))
    return Setup(
        flight=fl,
        ref=ref,
        disp=disp,
        base_params=p0,
        base_cond=c0,
        nominal=nominal,
        configuration=fl.configuration,
        options=options or mc_options(line),
        grid_spec=grid_spec,
        lanes=int(lanes),
        seed=int(seed),
    )


def _flight_digest(fl) -> str:
    h = hashlib.sha256()
    h.update((Path(fl.path) / "meta.json").read_bytes())
    return h.hexdigest()[:16]


def run_arguments(s: Setup, batch: int) -> dict:
    """Everything that fixes a run's results (its fingerprint). Not in it: the number of cases
    (a run can be extended), workers, address, progress output."""
    import diffrax
    import jax

    from . import __version__

    return {
        "flight": s.flight.test_id,
        "flight_meta_sha256": _flight_digest(s.flight),
        "configuration": s.configuration,
        "dispersions": json.loads(json.dumps(s.disp.document, sort_keys=True)),
        "seed": s.seed,
        "sim_options": {k: v for k, v in sorted(options_dict(s.options).items())},
        "grid": list(s.grid_spec),
        "lanes": s.lanes,
        "batch": int(batch),
        "trajectory_cases": TRAJECTORY_CASES,
        "versions": {
            "cpasjax": __version__,
            "jax": jax.__version__,
            "diffrax": diffrax.__version__,
        },
    }


def read_run_manifest(path: Path) -> dict:
    """run.json of a previous run in ``--out``: a JSON object of format :data:`RUN_FORMAT`
    (DataError naming the file otherwise: a damaged or foreign file is never overwritten)."""
    doc = read_json_file(path, "a Monte Carlo run manifest (run.json)")
    if not isinstance(doc, dict):
        raise DataError(
            str(path),
            None,
            f"is not a JSON object ({short(doc)})",
            f'a run manifest {{"format": "{RUN_FORMAT}", ...}}, or a new --out',
        )
    if doc.get("format") != RUN_FORMAT:
        raise DataError(
            str(path), "format", f"is {short(doc.get('format'))}", f'"{RUN_FORMAT}", or a new --out'
        )
    if not isinstance(doc.get("arguments", {}), dict):
        raise DataError(str(path), "arguments", "is not a JSON object", "the run's arguments")
    a = doc.get("anchor_first_motion_s", 0.0)
    if isinstance(a, bool) or not isinstance(a, (int, float)) or not math.isfinite(a):
        raise DataError(
            str(path),
            "anchor_first_motion_s",
            f"is {short(a)}",
            "a finite time in s, or a new --out",
        )
    if not isinstance(doc.get("nominal_case", {}), dict):
        raise DataError(str(path), "nominal_case", "is not a JSON object", "the nominal case")
    return doc


def fingerprint_of(args: dict) -> str:
    return hashlib.sha256(json.dumps(args, sort_keys=True).encode()).hexdigest()[:16]


def _diff_keys(a: dict, b: dict) -> list[str]:
    keys = sorted(set(a) | set(b))
    out = []
    for k in keys:
        if a.get(k) != b.get(k):
            va, vb = a.get(k), b.get(k)
            if isinstance(va, (dict, list)) or isinstance(vb, (dict, list)):
                out.append(f"{k} differs")
            else:
                out.append(f"{k} {va!r} (on disk) vs {vb!r} (now)")
    return out


def _anchor_time(s: Setup, executor: Executor, manifest: dict | None) -> tuple[float, dict]:
    """First-motion anchor of the aircraft-rate profile (and the nominal case's result)."""
    if manifest and "anchor_first_motion_s" in manifest:
        return float(manifest["anchor_first_motion_s"]), manifest.get("nominal_case", {})
    observed = float(s.flight.events["first_motion_s"])
    if s.disp.anchor == "observed_first_motion":
        anchor = observed
    else:  # simulate the nominal case once; its first motion does not depend on the rate
        res = _run_one(executor, s.nominal_task(observed), warm_up=True)
        anchor = float(res["ev_first_motion_s"][0])
        if not math.isfinite(anchor):
            raise DataError(
                s.flight.test_id,
                "first_motion_s",
                f"the nominal case has no first motion ({status_text(int(res['status'][0]))})",
                "a nominal case that releases the lock",
            )
    warm = s.disp.anchor == "observed_first_motion"
    res = _run_one(executor, s.nominal_task(anchor), warm_up=warm)
    return anchor, case_record(res, 0)


def _run_one(executor: Executor, task: dict, warm_up: bool = False) -> dict:
    """Run one task; with ``warm_up``, copies of it on every other worker at the same time, so
    all workers compile in parallel before the chunks arrive (results of the copies dropped)."""
    copies = executor.parallelism if warm_up else 1
    result = None
    for key, res, err in executor.run({k: task for k in range(copies)}):
        if err is not None:
            raise err
        if key == 0:
            result = res
    if result is None:
        raise RuntimeError("executor returned nothing")
    return result


# ---------------------------------------------------------------------------------------------
# Case table and summary
# ---------------------------------------------------------------------------------------------


def status_text(code: int) -> str:
    from .model.simulate import STATUS

    return STATUS.get(int(code), f"unknown status {int(code)}")


def handover_classes(alpha_deg: np.ndarray) -> np.ndarray:
    """Vectorised ``model.simulate.handover_class`` ('n/a' where alpha is not finite)."""
    a = np.abs(np.asarray(alpha_deg, dtype=float))
    out = np.where(
        a < 90.0,
        HANDOVER_CLASSES[0],
        np.where(a <= 150.0, HANDOVER_CLASSES[1], HANDOVER_CLASSES[2]),
    )
    return np.where(np.isfinite(a), out, "n/a").astype(object)


def outcomes(res: dict) -> np.ndarray:
    """Per case: 'ok', WINDOW_NOT_ENTERED, NON_FINITE_OUTPUT or the solver STATUS text."""
    status = np.asarray(res["status"])
    key = [
        "ev_ramp_clear_s",
        "ev_physical_separation_s",
        "out_handover_alpha_deg",
        "out_min_pitch_deg",
        "out_max_q_dps",
    ]
    finite = np.all([np.isfinite(res[k]) for k in key], axis=0)
    out = np.empty(status.shape, dtype=object)
    for i, st in enumerate(status):
        if st != 0:
            out[i] = status_text(st)
        elif not finite[i]:
            out[i] = NON_FINITE_OUTPUT
        elif not res["window_entered"][i]:
            out[i] = WINDOW_NOT_ENTERED
        else:
            out[i] = OK
    return out


def case_record(res: dict, i: int) -> dict:
    """One case as a flat dict (events relative to the simulated ramp clear)."""
    rc = float(res["ev_ramp_clear_s"][i])
    rec: dict[str, Any] = {"case": int(res["case_index"][i])}
    rec["outcome"] = str(outcomes(res)[i])
    rec["status"] = status_text(int(res["status"][i]))
    for k in EVENT_NAMES:
        v = float(res["ev_" + k][i])
        rec[k] = rc if k == "ramp_clear_s" else v - rc
    rec["ramp_clear_flight_t_rc_s"] = rec.pop("ramp_clear_s")
    rec["window_entered"] = bool(res["window_entered"][i])
    for k in OUTPUT_NAMES:
        rec[k] = float(res["out_" + k][i])
    rec["handover_class"] = str(handover_classes(res["out_handover_alpha_deg"][i : i + 1])[0])
    rec["solver_steps"] = int(res["steps"][i])
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in rec.items()
    }


def merge_chunks(chunks: list[dict]) -> dict:
    keys = [k for k in chunks[0] if k not in ("fingerprint", "wall_s", "pid")]
    return {k: np.concatenate([np.atleast_1d(c[k]) for c in chunks]) for k in keys}


def case_columns(res: dict, input_names: Iterable[str]) -> dict[str, np.ndarray]:
    """Columns of cases.csv: inputs, events (s from the simulated ramp clear), outputs."""
    rc = res["ev_ramp_clear_s"]
    cols: dict[str, np.ndarray] = {"case": res["case_index"]}
    cols["outcome"] = outcomes(res)
    cols["status"] = np.array([status_text(s) for s in res["status"]], dtype=object)
    for k in input_names:
        cols[k] = res["in_" + k]
    cols["ramp_clear_flight_t_rc_s"] = rc
    for k in EVENT_NAMES:
        if k != "ramp_clear_s":
            cols[k] = res["ev_" + k] - rc
    cols["window_entered"] = res["window_entered"]
    for k in OUTPUT_NAMES:
        cols[k] = res["out_" + k]
    cols["handover_class"] = handover_classes(res["out_handover_alpha_deg"])
    cols["solver_steps"] = res["steps"]
    return cols


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.10g}" if math.isfinite(v) else ""
    s = str(v)
    return f'"{s}"' if ("," in s or '"' in s) else s


def columns_csv(cols: dict[str, np.ndarray]) -> str:
    names = list(cols)
    n = len(next(iter(cols.values())))
    lines = [",".join(names)]
    for i in range(n):
        lines.append(",".join(_fmt(cols[k][i]) for k in names))
    return "\n".join(lines) + "\n"


def percentiles(x) -> dict | None:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return None
    q = np.percentile(x, [1, 5, 50, 95, 99])
    return {
        "n": int(x.size),
        "mean": float(np.mean(x)),
        "std": float(np.std(x)),
        "min": float(np.min(x)),
        "p1": float(q[0]),
        "p5": float(q[1]),
        "p50": float(q[2]),
        "p95": float(q[3]),
        "p99": float(q[4]),
        "max": float(np.max(x)),
    }


def summarize(res: dict) -> dict:
    """Statistics over the successful cases (solver ok, window entered, finite outputs). A case
    whose window was never entered is an outcome (the solver completed; the command came at
    window close): counted in ``counts.window_not_entered`` and ``outcomes``, not a failure.
    Failures (solver status, non-finite output) are counted by reason; neither is averaged in."""
    from .model.simulate import STATUS

    n = len(res["case_index"])
    oc = outcomes(res)
    ok = oc == OK
    not_entered = oc == WINDOW_NOT_ENTERED
    completed = (res["status"] == 0) & (oc != NON_FINITE_OUTPUT)
    reasons = {NON_FINITE_OUTPUT: 0}
    reasons.update({t: 0 for c, t in STATUS.items() if c != 0})
    for r in oc[~ok & ~not_entered]:
        reasons[r] = reasons.get(r, 0) + 1
    outcome_counts = {OK: int(np.sum(ok)), WINDOW_NOT_ENTERED: int(np.sum(not_entered))}
    outcome_counts.update({k: v for k, v in reasons.items() if v})
    cls = handover_classes(res["out_handover_alpha_deg"])
    rc = res["ev_ramp_clear_s"]

    def frac(mask, of):
        k = int(np.sum(of))
        return None if k == 0 else float(np.sum(mask & of)) / k

    def ci(mask, of):
        iv = wilson_interval(int(np.sum(mask & of)), int(np.sum(of)))
        return None if iv is None else list(iv)

    entered = res["window_entered"].astype(bool)
    everything = np.ones(n, dtype=bool)

    def sel(x):
        return np.asarray(x)[ok]

    return {
        "statistics_over": "successful cases: solver status ok, window entered, finite outputs "
        "(cases whose window was never entered are an outcome counted in "
        "counts.window_not_entered; failed cases are counted in failures_by_reason; neither is "
        "averaged in); event times in s from each case's simulated ramp clear",
        "counts": {
            "cases": n,
            "successful": int(np.sum(ok)),
            "window_not_entered": int(np.sum(not_entered)),
            "completed": int(np.sum(completed)),
            "failed": int(n - np.sum(ok) - np.sum(not_entered)),
        },
        "outcomes": outcome_counts,
        "failures_by_reason": reasons,
        "window_entry_fraction": {
            "of_completed_cases": frac(entered, completed),
            "of_all_cases": float(np.mean(res["window_entered"] & completed)) if n else None,
        },
        "handover_class_fractions": {c: frac(cls == c, ok) for c in HANDOVER_CLASSES},
        "handover_class_fractions_all_cases": {
            c: (float(np.mean((cls == c) & completed)) if n else None) for c in HANDOVER_CLASSES
        },
        "confidence_intervals_95": {
            "method": "Wilson score interval, 95 % (binomial; cases independent draws)",
            "window_entry_fraction": {
                "of_completed_cases": ci(entered, completed),
                "of_all_cases": ci(entered & completed, everything),
            },
            "handover_class_fractions": {c: ci(cls == c, ok) for c in HANDOVER_CLASSES},
            "handover_class_fractions_all_cases": {
                c: ci((cls == c) & completed, everything) for c in HANDOVER_CLASSES
            },
        },
        "separation_command_s": percentiles(sel(res["ev_separation_command_s"] - rc)),
        "physical_separation_s": percentiles(sel(res["ev_physical_separation_s"] - rc)),
        "window_entry_pitch_deg": percentiles(sel(res["out_window_entry_pitch_deg"])),
        "window_entry_q_dps": percentiles(sel(res["out_window_entry_q_dps"])),
        "min_pitch_deg": percentiles(sel(res["out_min_pitch_deg"])),
        "max_q_dps": percentiles(sel(res["out_max_q_dps"])),
        "handover_alpha_deg": percentiles(sel(res["out_handover_alpha_deg"])),
        "peak_loads_lbf": {
            "extraction_line": percentiles(sel(res["out_peak_line_load_lbf"])),
            "reposition_line": percentiles(sel(res["out_peak_reposition_line_lbf"])),
            "sling_per_leg": percentiles(sel(res["out_peak_sling_lbf"])),
        },
        "solver_steps": percentiles(res["steps"]),
    }


# ---------------------------------------------------------------------------------------------
# Monte Carlo run
# ---------------------------------------------------------------------------------------------


def run_montecarlo(
    flight_dir,
    out_dir,
    *,
    n: int,
    seed: int = 0,
    dispersions=None,
    line: str = "auto",
    batch: int = DEFAULT_BATCH,
    lanes: int = DEFAULT_LANES,
    workers: int = 1,
    address: str | None = None,
    backend: str = "auto",
    options=None,
    plots: bool = True,
    progress: Callable[[str], None] = log,
    progress_bar: bool = False,
) -> dict:
    """Run (or resume) a Monte Carlo; returns the summary. See the module docstring.
    ``progress_bar``: a bar over the chunks on a terminal's stderr (the CLI's), in place of the
    per-chunk lines."""
    if n < 1:
        raise DataError("--n", None, f"{n}", "a positive number of cases")
    if batch < 1:
        raise DataError("--batch", None, f"{batch}", "a positive number of cases per chunk")
    check_out_dir(out_dir)
    # The executor first: Ray starts its daemons with fork+exec, before JAX starts its threads.
    executor = make_executor(workers, address, backend)
    try:
        return _montecarlo(
            executor,
            flight_dir,
            out_dir,
            n=n,
            seed=seed,
            dispersions=dispersions,
            line=line,
            batch=batch,
            lanes=lanes,
            workers=workers,
            address=address,
            options=options,
            plots=plots,
            progress=progress,
            progress_bar=progress_bar,
        )
    finally:
        executor.close()


def _montecarlo(
    executor: Executor,
    flight_dir,
    out_dir,
    *,
    n: int,
    seed: int = 0,
    dispersions=None,
    line: str = "auto",
    batch: int = DEFAULT_BATCH,
    lanes: int = DEFAULT_LANES,
    workers: int = 1,
    address: str | None = None,
    options=None,
    plots: bool = True,
    progress: Callable[[str], None] = log,
    progress_bar: bool = False,
) -> dict:

    out = Path(out_dir)
    s = setup(flight_dir, dispersions, seed=seed, line=line, lanes=lanes, options=options)
    args = run_arguments(s, batch)
    fp = fingerprint_of(args)
    manifest_path = out / "run.json"
    manifest = None
    if manifest_path.exists():
        manifest = read_run_manifest(manifest_path)
        if manifest.get("fingerprint") != fp:
            diff = _diff_keys(manifest.get("arguments", {}), args)
            raise DataError(
                str(manifest_path),
                "arguments",
                "the folder holds chunks of a run with other arguments ("
                + "; ".join(diff or ["fingerprint differs"])
                + ")",
                "the same arguments to resume it, or a new --out",
            )
    recorded = manifest.get("n_cases") if manifest else None
    if isinstance(recorded, int) and not isinstance(recorded, bool) and n < recorded:
        raise DataError(
            "--n",
            None,
            f"{n} is fewer than the {recorded} cases of the run in {out} (its last chunk would be "
            "recomputed with fewer cases)",
            f"--n {recorded} (or more) to resume or extend that run, or a new --out",
        )
    if lanes > batch:
        progress(
            f"[montecarlo] note: --lanes {lanes} > --batch {batch}: every chunk is padded "
            f"to {lanes} lanes"
        )
    t_start = time.perf_counter()
    # Temporary chunk files left by a run that was killed mid-write (an exception removes its own;
    # SIGKILL cannot): never read, removed here so a resumed folder holds only complete files.
    for stale in (out / "chunks").glob(".chunk_*.npz.*.tmp"):
        stale.unlink(missing_ok=True)
    chunks: dict[int, dict] = {}
    todo: dict[int, np.ndarray] = {}
    for k in range(-(-n // batch)):
        idx = np.arange(k * batch, min((k + 1) * batch, n), dtype=np.int64)
        d = read_chunk(chunk_path(out, k), fp, idx)
        if d is None:
            todo[k] = idx
        else:
            chunks[k] = d
    n_chunks = len(chunks) + len(todo)
    progress(
        f"[montecarlo] {s.flight.test_id} ({s.configuration}), {n} cases, seed {seed}, "
        f"{line} lines, {n_chunks} chunks of {batch} ({len(chunks)} on disk, {len(todo)} "
        f"to run), {lanes} lanes, {executor.kind} x{workers if not address else '?'}"
    )
    anchor, nominal_case = _anchor_time(s, executor, manifest)
    manifest = {
        "format": RUN_FORMAT,
        "fingerprint": fp,
        "arguments": args,
        "anchor_first_motion_s": anchor,
        "nominal_case": nominal_case,
        "n_cases": n,
        "provenance": run_provenance(s),
    }
    atomic_write_json(manifest_path, manifest)
    tasks = {k: s.case_task(idx, anchor) for k, idx in todo.items()}
    inputs = {k: t.pop("inputs") for k, t in tasks.items()}
    failed_chunks = {}
    done_cases = sum(len(c["case_index"]) for c in chunks.values())
    n_failed = sum(int(np.sum(outcomes(c) != OK)) for c in chunks.values())
    t_run = time.perf_counter()
    run_cases = 0
    bar = _log.Progress(len(tasks), "[montecarlo] chunks") if progress_bar and tasks else None
    for k, res, err in executor.run(tasks):
        if bar is not None:
            bar.update()
        if err is not None:
            failed_chunks[k] = err
            progress(f"[montecarlo] chunk {k:05d} FAILED: {type(err).__name__}: {err}")
            continue
        for name, v in inputs[k].items():
            res["in_" + name] = v
        res["fingerprint"] = np.asarray(fp)
        write_npz_atomic(chunk_path(out, k), res)
        chunks[k] = res
        done_cases += len(res["case_index"])
        run_cases += len(res["case_index"])
        n_failed += int(np.sum(outcomes(res) != OK))
        el = time.perf_counter() - t_run
        left = n - done_cases
        eta = el / run_cases * left if run_cases else float("nan")
        if bar is not None and bar.active:  # the bar carries it on a terminal
            continue
        progress(
            f"[montecarlo] chunk {len(chunks)}/{n_chunks} ({done_cases}/{n} cases, "
            f"{n_failed} not ok) {el:.1f} s, ETA {eta:.0f} s, "
            f"{1e3 * float(res['wall_s']) / len(res['case_index']):.0f} ms/case (worker "
            f"{int(res['pid'])})"
        )
    if bar is not None:
        bar.close()
    if failed_chunks:
        raise ChunksFailed(
            f"{len(failed_chunks)} chunk(s) failed ({', '.join(map(str, sorted(failed_chunks)))}):"
            f" {next(iter(failed_chunks.values()))!r}; completed chunks are kept, rerun the same "
            "command to retry the missing ones"
        )
    res = merge_chunks([chunks[k] for k in sorted(chunks)])
    names = s.disp.names
    cols = case_columns(res, names)
    atomic_write_text(out / "cases.csv", columns_csv(cols))
    summary = {
        "format": "cpasjax-montecarlo-summary/1",
        "flight": s.flight.test_id,
        "configuration": s.configuration,
        "n_cases": n,
        "seed": seed,
        "line": s.options.line,
        "lanes": lanes,
        "fingerprint": fp,
        "dispersions": {
            "source": s.disp.source,
            "variables": {v.name: v.to_dict() for v in s.disp.variables},
            "correlations": s.disp.document.get("correlations"),
        },
        "aircraft_rate_anchor": {"mode": s.disp.anchor, "first_motion_s": anchor},
        "window": {
            "pitch_box_deg": np.asarray(s.base_cond.pitch_box_deg).tolist(),
            "rate_box_dps": np.asarray(s.base_cond.rate_box_dps).tolist(),
            "window_s": np.asarray(s.base_cond.window_s).tolist(),
        },
        **summarize(res),
        "nominal_case": nominal_case,
        "provenance": manifest["provenance"],
    }
    atomic_write_json(out / "summary.json", summary)
    wall = time.perf_counter() - t_start
    atomic_write_json(
        out / "timing.json",
        {
            "wall_s": wall,
            "cases_run": int(sum(len(v) for v in todo.values())),
            "workers": workers,
            "executor": executor.kind,
            "provenance": manifest["provenance"],
        },
    )
    if plots:
        plot_montecarlo(res, s, out / "plots")
    return summary


# ---------------------------------------------------------------------------------------------
# Plots
# ---------------------------------------------------------------------------------------------


#: Colour of each hand-over class in every Monte Carlo figure (CLI plots and notebooks).
CLASS_COLOR = {
    "apex_forward": "tab:orange",
    "heat_shield_forward": "tab:green",
    "over_rotating": "tab:purple",
    "n/a": "0.5",
}


def _box(ax, pitch_box, rate_box, **kw):
    from matplotlib.patches import Rectangle

    p0, p1 = (float(x) for x in pitch_box)
    q0, q1 = (float(x) for x in rate_box)
    kw.setdefault("ec", "tab:red")
    ax.add_patch(Rectangle((p0, q0), p1 - p0, q1 - q0, fill=False, lw=1.5, **kw))


def _save(fig, path: Path):
    atomic_savefig(fig, path)


def plot_montecarlo(res: dict, s: Setup, plot_dir: Path, max_traj: int = 50) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import api

    plot_dir = Path(plot_dir)
    ts = api.default_grid(*s.grid_spec)
    oc = outcomes(res)
    cls = handover_classes(res["out_handover_alpha_deg"])
    row = {int(c): i for i, c in enumerate(res["case_index"])}
    paths = []

    fig, ax = plt.subplots(figsize=(7, 5.5))
    for j, c in enumerate(res["traj_case"][:max_traj]):
        i = row[int(c)]
        rc, sep = res["ev_ramp_clear_s"][i], res["ev_physical_separation_s"][i]
        m = (ts >= rc) & (ts <= sep)
        ax.plot(
            res["traj_pitch_deg"][j][m],
            res["traj_q_dps"][j][m],
            lw=0.7,
            color=CLASS_COLOR[cls[i]],
            alpha=0.7,
        )
    okm = oc == OK
    ax.plot(
        res["out_window_entry_pitch_deg"][okm],
        res["out_window_entry_q_dps"][okm],
        "k.",
        ms=3,
        label="window entry",
    )
    _box(ax, s.base_cond.pitch_box_deg, s.base_cond.rate_box_dps, label="logic window")
    for c in HANDOVER_CLASSES:
        ax.plot([], [], color=CLASS_COLOR[c], label=c.replace("_", " "))
    ax.set_xlabel("mated pitch, deg")
    ax.set_ylabel("mated pitch rate, deg/s")
    ax.set_title(
        f"{s.flight.test_id}: ramp clear to separation "
        f"({min(len(res['traj_case']), max_traj)} cases)"
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    paths.append(plot_dir / "trajectories_pitch_rate.png")
    _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(6.5, 5))
    for c in HANDOVER_CLASSES:
        m = okm & (cls == c)
        iv = wilson_interval(int(m.sum()), int(okm.sum())) or (math.nan, math.nan)
        ax.plot(
            res["out_window_entry_pitch_deg"][m],
            res["out_window_entry_q_dps"][m],
            "o",
            ms=4,
            color=CLASS_COLOR[c],
            label=f"{c.replace('_', ' ')} ({int(m.sum())}; 95 % {iv[0]:.1%}-{iv[1]:.1%})",
        )
    _box(ax, s.base_cond.pitch_box_deg, s.base_cond.rate_box_dps, label="logic window")
    ax.set_xlabel("window-entry pitch, deg")
    ax.set_ylabel("window-entry pitch rate, deg/s")
    ax.set_title(
        f"{s.flight.test_id}: window-entry state of {int(okm.sum())} successful cases "
        f"({s.options.line} lines)",
        fontsize=10,
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    paths.append(plot_dir / "window_entry_scatter.png")
    _save(fig, paths[-1])

    rc = res["ev_ramp_clear_s"]
    panels = (
        ("separation command, s from ramp clear", res["ev_separation_command_s"] - rc),
        ("min pitch, deg", res["out_min_pitch_deg"]),
        ("max pitch rate, deg/s", res["out_max_q_dps"]),
        ("peak extraction-line load, lbf", res["out_peak_line_load_lbf"]),
        ("hand-over |alpha capsule|, deg", res["out_handover_alpha_deg"]),
        ("solver steps", res["steps"].astype(float)),
    )
    fig, axs = plt.subplots(2, 3, figsize=(12, 6.5))
    for ax, (lab, x) in zip(axs.ravel(), panels, strict=True):
        x = np.asarray(x, dtype=float)[okm]
        x = x[np.isfinite(x)]
        if x.size:
            ax.hist(x, bins=max(5, min(40, x.size // 3)), color="tab:blue", alpha=0.8)
        ax.set_xlabel(lab)
        ax.grid(alpha=0.3)
    axs[0, 0].set_ylabel("cases")
    axs[1, 0].set_ylabel("cases")
    fig.suptitle(f"{s.flight.test_id}: {int(okm.sum())} successful of {len(okm)} cases")
    fig.tight_layout()
    paths.append(plot_dir / "histograms.png")
    _save(fig, paths[-1])
    return paths


# ---------------------------------------------------------------------------------------------
# Window tuning (paper Sec. VI.A)
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Window:
    pitch_box_deg: tuple[float, float]
    rate_box_dps: tuple[float, float]
    window_s: tuple[float, float]

    def as_tuple(self):
        return (self.pitch_box_deg, self.rate_box_dps, self.window_s)

    def to_dict(self):
        return {
            "pitch_box_deg": list(self.pitch_box_deg),
            "rate_box_dps": list(self.rate_box_dps),
            "window_s": list(self.window_s),
        }


def _shifted(base: Window, dp: float, dq: float, t_open: float) -> Window:
    r = lambda x: round(float(x), 6)  # noqa: E731
    return Window(
        (r(base.pitch_box_deg[0] + dp), r(base.pitch_box_deg[1] + dp)),
        (r(base.rate_box_dps[0] + dq), r(base.rate_box_dps[1] + dq)),
        (r(t_open), r(base.window_s[1])),
    )


def _wilson_of(fraction: float, n: int) -> list[float] | None:
    """Wilson 95 % interval of a fraction of ``n`` cases."""
    iv = wilson_interval(round(fraction * n), n)
    return None if iv is None else list(iv)


def tune_window(
    flight_dir,
    out_dir,
    *,
    n: int = 24,
    seed: int = 0,
    dispersions=None,
    line: str = "auto",
    batch: int = DEFAULT_BATCH,
    lanes: int = 8,
    workers: int = 1,
    address: str | None = None,
    backend: str = "auto",
    rounds: int = 1,
    steps: tuple[float, float, float] = (3.0, 10.0, 0.25),
    offsets: tuple[int, ...] = (-2, -1, 1, 2),
    plots: bool = True,
    progress: Callable[[str], None] = log,
) -> dict:
    """Coordinate search over pitch-box shift, rate-box shift and window-open time maximising the
    fraction of heat-shield-forward hand-overs of ``n`` dispersed cases (failed or timed-out cases
    count as not heat-shield-forward). Each coordinate tries ``offsets`` x its step around the
    current best; the steps halve after each round. Ties: higher window-entry fraction, then the
    smaller move from the reference window."""

    if n < 1:
        raise DataError("--n", None, f"{n}", "a positive number of cases")
    out = Path(out_dir)
    check_out_dir(out)
    t_start = time.perf_counter()
    executor = make_executor(workers, address, backend)  # before JAX starts (see run_montecarlo)
    cache: dict[Window, dict] = {}
    try:
        s = setup(flight_dir, dispersions, seed=seed, line=line, lanes=lanes)
        c0 = s.base_cond
        base = Window(
            tuple(np.asarray(c0.pitch_box_deg).tolist()),
            tuple(np.asarray(c0.rate_box_dps).tolist()),
            tuple(np.asarray(c0.window_s).tolist()),
        )
        anchor, _ = _anchor_time(s, executor, None)
        idx_all = np.arange(n, dtype=np.int64)
        inputs = draw_inputs(s.disp, s.seed, idx_all, s.nominal)
        p, c = build_batch(s.base_params, s.base_cond, inputs, n, anchor, s.ref)

        def evaluate(windows: list[Window]):
            todo = [w for w in dict.fromkeys(windows) if w not in cache]
            tasks = {}
            for wi, w in enumerate(todo):
                cw = with_window(c, *w.as_tuple())
                for k in range(-(-n // batch)):
                    sl = slice(k * batch, min((k + 1) * batch, n))
                    pk = {name: v[sl] for name, v in p.items()}
                    ck = {name: v[sl] for name, v in cw.items()}
                    tasks[(wi, k)] = s.task(idx_all[sl], pk, ck)
            parts: dict[int, dict[int, dict]] = {}
            for (wi, k), res, err in executor.run(tasks):
                if err is not None:
                    raise err
                parts.setdefault(wi, {})[k] = res
            for wi, w in enumerate(todo):
                res = merge_chunks([parts[wi][k] for k in sorted(parts[wi])])
                cls = handover_classes(res["out_handover_alpha_deg"])
                good = (outcomes(res) != NON_FINITE_OUTPUT) & (res["status"] == 0)
                cache[w] = {
                    "window": w,
                    "hsf_fraction": float(np.mean(good & (cls == "heat_shield_forward"))),
                    "entry_fraction": float(np.mean(good & res["window_entered"])),
                    "failed": int(np.sum(~good)),
                    "res": res,
                    "order": len(cache),
                }
            progress(
                f"[window-tune] {len(cache)} windows evaluated "
                f"({time.perf_counter() - t_start:.0f} s)"
            )
            return [cache[w] for w in windows]

        def score(e, scale):
            w = e["window"]
            move = (
                abs(w.pitch_box_deg[0] - base.pitch_box_deg[0]) / scale[0]
                + abs(w.rate_box_dps[0] - base.rate_box_dps[0]) / scale[1]
                + abs(w.window_s[0] - base.window_s[0]) / scale[2]
            )
            return (e["hsf_fraction"], e["entry_fraction"], -move)

        best = evaluate([base])[0]
        progress(
            f"[window-tune] reference window: heat-shield-forward fraction "
            f"{best['hsf_fraction']:.3f}"
        )
        step = list(steps)
        for _ in range(max(0, rounds)):
            for coord in range(3):
                w = best["window"]
                dp = w.pitch_box_deg[0] - base.pitch_box_deg[0]
                dq = w.rate_box_dps[0] - base.rate_box_dps[0]
                x = [dp, dq, w.window_s[0]]
                cands = []
                for o in offsets:
                    y = list(x)
                    y[coord] += o * step[coord]
                    if coord == 2 and not (0.0 <= y[2] <= base.window_s[1] - 0.25):
                        continue
                    cands.append(_shifted(base, *y))
                evals = evaluate(cands)
                best = max([best] + evals, key=lambda e: score(e, steps))
            step = [v / 2 for v in step]
    finally:
        executor.close()
    before = cache[base]
    after = best
    table = sorted(cache.values(), key=lambda e: e["order"])
    cols = {
        "candidate": np.arange(len(table)),
        "pitch_box_lo_deg": np.array([e["window"].pitch_box_deg[0] for e in table]),
        "pitch_box_hi_deg": np.array([e["window"].pitch_box_deg[1] for e in table]),
        "rate_box_lo_dps": np.array([e["window"].rate_box_dps[0] for e in table]),
        "rate_box_hi_dps": np.array([e["window"].rate_box_dps[1] for e in table]),
        "window_open_s": np.array([e["window"].window_s[0] for e in table]),
        "window_close_s": np.array([e["window"].window_s[1] for e in table]),
        "heat_shield_forward_fraction": np.array([e["hsf_fraction"] for e in table]),
        "window_entry_fraction": np.array([e["entry_fraction"] for e in table]),
        "failed_cases": np.array([e["failed"] for e in table]),
    }
    atomic_write_text(out / "candidates.csv", columns_csv(cols))
    for tag, e in (("before", before), ("after", after)):
        atomic_write_text(
            out / f"cases_{tag}.csv",
            columns_csv(
                case_columns(
                    {**e["res"], **{"in_" + k: v for k, v in inputs.items()}}, s.disp.names
                )
            ),
        )
    result = {
        "format": "cpasjax-window-tune/1",
        "flight": s.flight.test_id,
        "n_cases": n,
        "seed": seed,
        "line": s.options.line,
        "lanes": lanes,
        "objective": "fraction of all cases with a heat-shield-forward hand-over "
        "(|alpha_capsule| 90-150 deg at the end of the simulation); failed cases count as not",
        "search": {
            "rounds": rounds,
            "steps": {
                "pitch_shift_deg": steps[0],
                "rate_shift_dps": steps[1],
                "window_open_s": steps[2],
            },
            "offsets": list(offsets),
            "candidates_evaluated": len(cache),
        },
        "aircraft_rate_anchor": {"mode": s.disp.anchor, "first_motion_s": anchor},
        "reference_window": base.to_dict(),
        "best_window": after["window"].to_dict(),
        "heat_shield_forward_fraction": {
            "before": before["hsf_fraction"],
            "after": after["hsf_fraction"],
            "ci95_before": _wilson_of(before["hsf_fraction"], n),
            "ci95_after": _wilson_of(after["hsf_fraction"], n),
        },
        "window_entry_fraction": {
            "before": before["entry_fraction"],
            "after": after["entry_fraction"],
            "ci95_before": _wilson_of(before["entry_fraction"], n),
            "ci95_after": _wilson_of(after["entry_fraction"], n),
        },
        "confidence_interval_method": "Wilson score interval, 95 % (binomial over the n cases)",
        "handover_class_fractions": {
            tag: {
                cl: float(np.mean(handover_classes(e["res"]["out_handover_alpha_deg"]) == cl))
                for cl in HANDOVER_CLASSES
            }
            for tag, e in (("before", before), ("after", after))
        },
        "wall_s": time.perf_counter() - t_start,
        "provenance": run_provenance(s),
    }
    atomic_write_json(out / "window_tune.json", result)
    if plots:
        plot_window_tune(table, before, after, out / "plots", s.flight.test_id)
    return result


def plot_window_tune(table, before, after, plot_dir: Path, title: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, ax = plt.subplots(figsize=(max(6, 0.35 * len(table)), 4.5))
    x = np.arange(len(table))
    ax.bar(
        x,
        [e["hsf_fraction"] for e in table],
        color="tab:green",
        alpha=0.8,
        label="heat-shield-forward fraction",
    )
    ax.plot(x, [e["entry_fraction"] for e in table], "k.", label="window-entry fraction")
    labels = [
        f"{e['window'].pitch_box_deg[0]:g}/{e['window'].rate_box_dps[0]:g}/"
        f"{e['window'].window_s[0]:g}"
        for e in table
    ]
    ax.set_xticks(x, labels, rotation=90, fontsize=7)
    ax.set_xlabel("candidate: pitch-box low deg / rate-box low dps / window open s")
    ax.set_ylabel("fraction of cases")
    ax.set_ylim(0, 1.05)
    i_best = table.index(after)
    ax.bar([i_best], [after["hsf_fraction"]], color="tab:red", alpha=0.8, label="chosen")
    ax.set_title(f"{title}: window candidates")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    paths.append(Path(plot_dir) / "fraction_vs_candidate.png")
    _save(fig, paths[-1])

    fig, axs = plt.subplots(1, 2, figsize=(11, 4.8), sharex=True, sharey=True)
    for ax, (tag, e) in zip(axs, (("before", before), ("after", after)), strict=True):
        res = e["res"]
        cls = handover_classes(res["out_handover_alpha_deg"])
        okm = outcomes(res) == OK
        for c in HANDOVER_CLASSES:
            m = okm & (cls == c)
            ax.plot(
                res["out_window_entry_pitch_deg"][m],
                res["out_window_entry_q_dps"][m],
                "o",
                ms=4,
                color=CLASS_COLOR[c],
                label=f"{c.replace('_', ' ')} ({int(m.sum())})",
            )
        w = e["window"]
        _box(ax, w.pitch_box_deg, w.rate_box_dps)
        ax.set_title(
            f"{tag}: pitch {w.pitch_box_deg}, rate {w.rate_box_dps}, open "
            f"{w.window_s[0]:g} s\nheat-shield-forward {e['hsf_fraction']:.2f}",
            fontsize=9,
        )
        ax.set_xlabel("window-entry pitch, deg")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    axs[0].set_ylabel("window-entry pitch rate, deg/s")
    fig.tight_layout()
    paths.append(Path(plot_dir) / "window_entry_before_after.png")
    _save(fig, paths[-1])
    return paths
