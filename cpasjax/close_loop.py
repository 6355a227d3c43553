"""Close the loop (GitHub issue 5): residual -> missing effect -> add it -> error before and after.

Pieces:

* **Extended residual** (:func:`evaluate_ext`): the fit residual of :mod:`cpasjax.fit` (same
  :class:`fit.Target`, sigmas, masks, INVALID_PENALTY) as a function of an extended vector
  ``v`` = (9 base parameters in fit's unconstrained space, :data:`N_EFF` effect coordinates). An
  effect coordinate is the physical effect value divided by its scale (:data:`EFFECT_SCALES`).
  The Jacobian is ``jacfwd`` of ``c -> e(v0 + D c)`` with ``D`` a (N_ALL, :data:`K`) *data*
  argument selecting the free directions (unused columns zero), so ONE compiled function serves
  the baseline, every library candidate, the spline discrepancy, and synthetic truths (an
  all-zero :class:`Effects` pytree is always passed).
* **LM** (:func:`lm`): Marquardt-scaled Levenberg-Marquardt over any direction set, with optional
  ridge rows on the spline weights; effect values are clipped into the EFFECT_PARAMS bounds.
* **Residual analysis** (:func:`analyse`): per channel and time segment (locked, deck, tip-off
  window around ramp clear, free mated to separation command, to physical separation, separated)
  where the weighted residual concentrates; the dominant frequency of the q residual; for every
  library candidate the Gauss-Newton predicted chi^2 reduction of adding its amplitude columns to
  the base Jacobian (projection of the baseline residual), plus a BET time-offset diagnostic.
* **Discrepancy**: a 10-weight B-spline pitch moment and a 10-weight B-spline body-z normal force
  fitted jointly with the base, ridge priors ``w_k ~ N(0, SPLINE_PRIOR_LBF_FT^2)`` and
  ``N(0, FORCE_PRIOR_LBF^2)``; its effective dof is trace((A + R)^-1 A) over the spline columns.
  A second compiled function (:data:`K_DISC` tangents) serves it.
* **Model selection** (:func:`close_loop`, :func:`_decide`): every library candidate is refitted
  to the LM's convergence criteria (from the Gauss-Newton projection and, where the cost is flat
  at zero, from non-zero starts). BIC = chi^2_eff + k ln N_eff under the residuals' own noise
  model (:class:`NoiseModel`: per-channel integrated autocorrelation of what the discrepancy
  leaves, the estimator of the honest sigmas), not with every residual counted as independent.
  The best library effect is named when it lowers that BIC by more than BIC_MARGIN, is
  physically significant (amplitude >= SIGNIFICANCE_SIGMA honest sigmas from zero, and removes
  >= MIN_EXCESS_SHARE of the pitch-rate error in excess of the sensor noise) *and* is adequate:
  the discrepancy fitted on top of it (nested, fitted from both of its parts, the better kept) does
  not lower the BIC by more than BIC_MARGIN again, or, for a time-localised effect, when it is
  the larger part of what the nested fit gains (then qualified: its profile differs from the
  library form, or unattributed structure remains outside its window; :func:`_decide`).
  "unattributed" when the discrepancy (alone or on top of the best library effect) is supported
  and significant but no library effect is adequate; "none" otherwise.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import api, fit, inference, uncertainty
from .atomic import json_safe
from .config import PARAM_NAMES, Params
from .errors import DataError
from .exported import cached_jit
from .model.effects import (
    EFFECT_PARAMS,
    LIBRARY,
    N_SPLINE,
    SPECS,
    Effects,
    spline_centers_s,
    spline_support_s,
)

__all__ = [
    "BIC_MARGIN",
    "CloseLoopOptions",
    "CloseLoopResult",
    "EVIDENCE_EFFECT",
    "EffectFit",
    "EFFECT_SCALES",
    "FORCE_PRIOR_LBF",
    "MIN_EXCESS_SHARE",
    "NoiseModel",
    "SIGNIFICANCE_SIGMA",
    "SPLINE_PRIOR_LBF_FT",
    "amplitude_significance",
    "analyse",
    "bind_target",
    "close_loop",
    "effect_cost_profile",
    "effects_from_values",
    "evaluate_ext",
    "fit_with_effect",
    "lm",
    "make_ext_problem",
    "noise_model",
    "synthetic_with_effect",
]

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
#: Jacobian columns of the compiled function used by every fit with at most K free directions
#: (baseline, library candidates, the effect as a model option): 9 base + 10.
K = N_BASE + N_SPLINE
#: Jacobian columns of the second compiled function (the spline discrepancy): 9 base + the
#: moment and force spline weights + up to 3 coordinates of a library effect (nested test).
K_DISC = N_BASE + 2 * N_SPLINE + 3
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
    """Indices into v of a library effect's fitted fields (amplitudes first)."""
    fields = EFFECT_PARAMS[name][0]
    out = []
    for f in fields:
        comps = [c for ff, c, _ in _COORDS if ff == f]
        out += [_coord_index(f, c) for c in comps]
    return out


def amplitude_indices(name: str) -> list[int]:
    """Indices of the coordinates that size the effect (zero = off; EffectField.amplitude)."""
    out = []
    for f in SPECS[name].fields:
        if f.amplitude:
            out += [_coord_index(f.name, None if f.size == 1 else k) for k in range(f.size)]
    return out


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
    """Effects pytree from the N_EFF physical effect values (jnp or numpy)."""
    x = jnp.asarray(x_eff)
    kw: dict[str, Any] = {}
    for f in dict.fromkeys(ff for ff, _, _ in _COORDS):
        js = [j for j, (ff, _, _) in enumerate(_COORDS) if ff == f]
        kw[f] = x[js[0]] if _COORDS[js[0]][1] is None else x[js[0] : js[-1] + 1]
    return Effects(**kw)


def values_dict(v: np.ndarray, name: str) -> dict[str, Any]:
    """Physical fitted values of a library effect (vectors as lists)."""
    x = v[N_BASE:] * _SCALE
    out: dict[str, Any] = {}
    for f in EFFECT_PARAMS[name][0]:
        js = [j for j, (ff, _, _) in enumerate(_COORDS) if ff == f]
        vals = [float(x[j]) for j in js]
        out[f] = vals[0] if len(vals) == 1 else vals
    return out


# ---------------------------------------------------------------------------------------------
# The single compiled residual + Jacobian
# ---------------------------------------------------------------------------------------------

_TRACES = {"ext": 0}


def trace_count() -> int:
    return _TRACES["ext"]


def make_ext_problem(target: fit.Target, options: fit.FitOptions | None = None) -> fit.Problem:
    """fit.Problem of the target (the shared simulator of its configuration; default line:
    :func:`cpasjax.fit.default_line`)."""
    line = fit.default_line(target.configuration)
    return fit.make_problem(target, options or fit.FitOptions(line=line, verbose=False))


def bind_target(problem: fit.Problem, target: fit.Target) -> fit.Problem:
    """``problem`` (its simulator, so its compiled function) bound to ``target``'s data."""
    f = jnp.asarray
    return eqx.tree_at(
        lambda p: (
            p.conditions,
            p.t_s,
            p.values,
            p.inv_sigma,
            p.present,
            p.event_obs_s,
            p.event_inv_sigma,
            p.event_present,
            p.lo,
            p.hi,
        ),
        problem,
        (
            target.conditions,
            f(target.t_s),
            f(np.where(target.present, target.values, 0.0)),
            f(np.where(target.present, 1.0 / target.sigma, 0.0)),
            f(target.present),
            f(target.event_obs_s),
            f(np.where(target.event_present, 1.0 / target.event_sigma_s, 0.0)),
            f(target.event_present),
            f(target.bounds.lo),
            f(target.bounds.hi),
        ),
    )


def _residual_c(c, v0, D, problem: fit.Problem):
    v = v0 + D @ c
    x = fit.to_physical(v[:N_BASE], problem.bounds)
    eff = effects_from_values(v[N_BASE:] * jnp.asarray(_SCALE))
    sol = problem.simulator(fit.params_from_vector(x), problem.conditions, problem.t_s, effects=eff)
    return fit.residual_of_solution(sol, problem)


@cached_jit(name="close-loop-evaluate")
def _evaluate_ext(problem, v0, D):
    _TRACES["ext"] += 1
    c = jnp.zeros(D.shape[1])
    return fit.evaluation_from(*jax.jacfwd(_residual_c, has_aux=True)(c, v0, D, problem))


def evaluate_ext(problem: fit.Problem, v, cols: Sequence[int] = ()) -> fit.Evaluation:
    """Residual at v and its Jacobian along the unit directions ``cols`` (indices into v, at most
    K_DISC); jac is (n_res, len(cols)). Up to K directions use the first compiled function, more
    the second (K_DISC tangents)."""
    cols = list(cols)
    if len(cols) > K_DISC:
        raise ValueError(f"at most {K_DISC} free directions, got {len(cols)}")
    D = np.zeros((N_ALL, K if len(cols) <= K else K_DISC))
    for j, i in enumerate(cols):
        D[i, j] = 1.0
    out = _evaluate_ext(problem, jnp.asarray(v, dtype=float), jnp.asarray(D))
    out = jax.tree_util.tree_map(np.asarray, out)
    return eqx.tree_at(lambda o: o.jac, out, out.jac[:, : len(cols)])


def initial_v(u_base: np.ndarray) -> np.ndarray:
    v = np.zeros(N_ALL)
    v[:N_BASE] = u_base
    v[N_BASE:] = DEFAULT_EFFECT_VALUES / _SCALE
    return v


def _clip_effects(v: np.ndarray) -> np.ndarray:
    v = v.copy()
    lo, hi = _BOUNDS[:, 0] / _SCALE, _BOUNDS[:, 1] / _SCALE
    v[N_BASE:] = np.clip(v[N_BASE:], lo, hi)
    return v


# ---------------------------------------------------------------------------------------------
# Levenberg-Marquardt over a direction set
# ---------------------------------------------------------------------------------------------


@dataclass
class LMResult:
    v: np.ndarray
    ev: fit.Evaluation
    cost: float
    """0.5 (||w e||^2 + ||penalty||^2)."""
    iterations: int
    evaluations: int
    message: str
    converged: bool = False
    criteria: dict = field(default_factory=dict)
    """scaled_gradient and gn_step_sigma at the end point (:mod:`cpasjax.inference.lm`)."""
    stopped_by: str = ""


def disc_prior(moment_lbf_ft: float = SPLINE_PRIOR_LBF_FT, force_lbf: float = FORCE_PRIOR_LBF):
    """Ridge prior sd of each DISC_IDX coordinate, physical units."""
    return np.array([moment_lbf_ft] * N_SPLINE + [force_lbf] * N_SPLINE)


def _ridge(v, cols, ridge_idx, prior):
    """Penalty rows and their Jacobian (over cols) for the ridge coordinates (prior: sd per
    coordinate, physical units, or one for all)."""
    if not ridge_idx:
        return np.zeros(0), np.zeros((0, len(cols)))
    scale = np.array([_SCALE[i - N_BASE] for i in ridge_idx]) / np.asarray(prior, dtype=float)
    p = v[ridge_idx] * scale
    Jp = np.zeros((len(ridge_idx), len(cols)))
    for r, i in enumerate(ridge_idx):
        if i in cols:
            Jp[r, cols.index(i)] = scale[r]
    return p, Jp


def lm(
    problem: fit.Problem,
    v0: np.ndarray,
    cols: Sequence[int],
    w: np.ndarray,
    *,
    max_iter: int = 15,
    ftol: float = 1e-4,
    ridge_idx: Sequence[int] = (),
    prior: float | np.ndarray = SPLINE_PRIOR_LBF_FT,
    start: fit.Evaluation | None = None,
    name: str = "lm",
    say: Callable[[str], None] | None = None,
    strict: bool = False,
) -> LMResult:
    """Minimise 0.5 ||w e(v)||^2 (+ ridge rows) over the unit directions ``cols`` of v with the
    project's one Levenberg-Marquardt (:func:`cpasjax.inference.minimize`: converged only when
    the scaled gradient and the remaining Gauss-Newton step are within tolerance). ``strict``:
    a small cost gain does not stop it (the reported fits of fit_with_effect); False (the
    selection refits of close_loop) stops at the first small gain, as a means to compare
    candidates."""
    cols, ridge_idx = list(cols), list(ridge_idx)
    v_full = np.asarray(v0, dtype=float).copy()
    if start is not None and start.jac.shape[1] != len(cols):
        start = None

    def embed(z):
        v = v_full.copy()
        v[cols] = z
        return v

    def bad(ev):
        if int(ev.status) != 0:
            return f"simulator status {int(ev.status)}"
        return None if ev.finite() else "non-finite residual or Jacobian"

    cap = np.array([2.0 if i < N_BASE else np.inf for i in cols])
    # close-loop's own start damping and scaling floor (its refits start from a Gauss-Newton
    # projection): the values its LM had before the unification
    tol = dataclasses.replace(
        fit.FitOptions(ftol=ftol).tolerances(), lambda0=1e-2, damping_floor=1e-9
    )
    out = inference.minimize(
        lambda z: evaluate_ext(problem, embed(z), cols),
        v_full[cols],
        w,
        bad=bad,
        prior=(lambda z: _ridge(embed(z), cols, ridge_idx, prior)) if ridge_idx else None,
        project=lambda z: _clip_effects(embed(z))[cols],
        step_cap=cap,
        cap_mode="scale",
        tol=tol,
        max_iter=max_iter,
        strict=strict,
        start=start,
        name=name,
        say=say,
        bar=name if isinstance(say, inference.Reporter) and say.bar else None,
        branch=fit.command_frame,
    )
    return LMResult(
        embed(out.z),
        out.ev,
        out.cost,
        out.iterations,
        out.evaluations,
        out.message,
        out.converged,
        out.criteria,
        out.stopped_by,
    )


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
    error), plus white noise at the target's sigmas (fit.add_noise). Same compiled function."""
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


# ---------------------------------------------------------------------------------------------
# Residual analysis
# ---------------------------------------------------------------------------------------------


def segments(target: fit.Target) -> dict[str, tuple[float, float]]:
    pt = target.phase_times_s
    rc = pt["ramp_clear_s"]
    j = fit.EVENTS.index("separation_command_s")
    cmd = target.event_obs_s[j] if target.event_present[j] else pt["physical_separation_s"]
    a, b = rc - TIPOFF_HALF_WINDOW_S[0], rc + TIPOFF_HALF_WINDOW_S[1]
    return {
        "locked": (-np.inf, pt["first_motion_s"]),
        "deck": (pt["first_motion_s"], a),
        "tipoff_window": (a, b),
        "free_mated": (b, cmd),
        "window_to_separation": (cmd, pt["physical_separation_s"]),
        "separated": (pt["physical_separation_s"], np.inf),
    }


rms = fit.rms


def _time_shift_column(target: fit.Target, ev: fit.Evaluation, w: np.ndarray) -> np.ndarray:
    """d(w e)/d(tau) for data time axis shifted by tau (sim(t + tau) - data): w dsim/dt / sigma."""
    sim = np.nan_to_num(np.asarray(ev.channels, dtype=float))
    ds = np.gradient(sim, target.t_s, axis=1)
    col = np.where(target.present, ds / target.sigma, 0.0).reshape(-1)
    ev_col = np.where(target.event_present, 1.0 / target.event_sigma_s, 0.0)
    return w * np.concatenate([col, ev_col])


def _gn_reduction(r, J0, Jc):
    """chi^2 reduction predicted by Gauss-Newton when the columns Jc are added to J0."""

    def proj(J):
        if J.shape[1] == 0:
            return 0.0
        s = np.linalg.norm(J, axis=0)
        s = np.where(s > 0, s, 1.0)
        (
            Q,
            R,
        ) = np.linalg.qr(J / s)[:2]
        keep = np.abs(np.diag(R)) > 1e-10 * max(float(np.abs(np.diag(R)).max()), 1e-300)
        Q = Q[:, keep]
        return float(np.sum((Q.T @ r) ** 2))

    J = np.hstack([J0, Jc])
    s = np.linalg.norm(J, axis=0)
    s = np.where(s > 0, s, 1.0)
    step = np.linalg.lstsq(J / s, -r, rcond=None)[0] / s
    return proj(J) - proj(J0), step[J0.shape[1] :]


def analyse(
    target: fit.Target, problem: fit.Problem, v: np.ndarray, w: np.ndarray, ev_lib=None
) -> dict[str, Any]:
    """Residual analysis at a baseline best fit ``v`` (base only, effects off)."""
    e = ev_lib.e if ev_lib is not None else evaluate_ext(problem, v, ()).e
    C, N = len(fit.CHANNELS), target.t_s.size
    we = (w * e)[: C * N].reshape(C, N)
    seg = segments(target)
    t = target.t_s
    per_channel: dict[str, Any] = {}
    for i, c in enumerate(fit.CHANNELS):
        if not target.present[i].any():
            continue
        tot = float(np.sum(we[i] ** 2))
        rows = {}
        for s, (a, b) in seg.items():
            m = (t >= a) & (t < b) & target.present[i]
            raw = np.where(m, np.nan_to_num(e[i * N : (i + 1) * N]), 0.0)
            rows[s] = {
                "share": float(np.sum(we[i][m] ** 2) / tot) if tot > 0 else 0.0,
                "rms_std": float(np.sqrt(np.sum(raw**2) / max(m.sum(), 1))),
                "mean_std": float(np.sum(raw) / max(m.sum(), 1)),
            }
        dens = {s: rows[s]["share"] / max(seg_len(seg[s], target), 1e-3) for s in rows}
        per_channel[c] = {
            "chi2": tot,
            "segments": rows,
            "concentrated_in": max(rows, key=lambda s: rows[s]["share"]),
            "densest": max(dens, key=dens.get),
        }
    # spectrum of the q residual after ramp clear
    iq = fit.CHANNELS.index("q_dps")
    m = target.present[iq] & (t >= target.phase_times_s["ramp_clear_s"])
    spec = {"dominant_hz": float("nan"), "amplitude_dps": float("nan")}
    if m.sum() > 16:
        rq = (e[iq * N : (iq + 1) * N] * target.sigma[iq])[m]
        rq = rq - rq.mean()
        dt = float(np.median(np.diff(t[m])))
        F = np.abs(np.fft.rfft(rq * np.hanning(rq.size)))
        f = np.fft.rfftfreq(rq.size, dt)
        k = 1 + int(np.argmax(F[1:]))
        spec = {"dominant_hz": float(f[k]), "amplitude_dps": float(2 * F[k] / rq.size * 2)}
    return {"per_channel": per_channel, "q_spectrum": spec, "segments_s": seg}


def seg_len(ab, target):
    a, b = ab
    a = max(a, float(target.t_s[0]))
    b = min(b, float(target.window_s[1]))
    return max(b - a, 0.0)


def project_candidates(
    target: fit.Target, problem: fit.Problem, v: np.ndarray, w: np.ndarray
) -> tuple[dict[str, dict[str, Any]], fit.Evaluation]:
    """Gauss-Newton predicted chi^2 reduction of each library candidate (amplitude columns,
    time fields at their defaults) augmented with the base Jacobian; plus the spline discrepancy
    (unregularised) and a BET time-offset diagnostic. Two evaluations of the compiled function."""
    lib_cols = sorted({i for n in LIBRARY for i in amplitude_indices(n)})
    base = list(range(N_BASE))
    ev_lib = evaluate_ext(problem, v, base + lib_cols)
    ev_spl = evaluate_ext(problem, v, base + DISC_IDX)
    r = w * ev_lib.e
    chi2 = float(r @ r)
    J0 = w[:, None] * ev_lib.jac[:, :N_BASE]
    out: dict[str, dict[str, Any]] = {}
    for n in LIBRARY:
        idx = [N_BASE + lib_cols.index(i) for i in amplitude_indices(n)]
        Jc = w[:, None] * ev_lib.jac[:, idx]
        red, step = _gn_reduction(r, J0, Jc)
        out[n] = {
            "predicted_chi2_reduction": red,
            "fraction": red / chi2 if chi2 > 0 else 0.0,
            "category": CATEGORY[n],
            "gn_step": {
                _COORDS[i - N_BASE][0]
                + ("" if _COORDS[i - N_BASE][1] is None else f"[{_COORDS[i - N_BASE][1]}]"): float(
                    s * _SCALE[i - N_BASE]
                )
                for i, s in zip(amplitude_indices(n), step, strict=True)
            },
            "_step": step,
        }
    Js = w[:, None] * ev_spl.jac[:, N_BASE:]
    red, _ = _gn_reduction(r, J0, Js)
    out["spline_discrepancy"] = {
        "predicted_chi2_reduction": red,
        "fraction": red / chi2,
        "category": CATEGORY["spline_discrepancy"],
    }
    for part, idx in (("moment", SPLINE_IDX), ("normal_force", FORCE_IDX)):
        cols_p = [N_BASE + DISC_IDX.index(i) for i in idx]
        out["spline_discrepancy"][f"{part}_only_chi2_reduction"] = _gn_reduction(
            r, J0, w[:, None] * ev_spl.jac[:, cols_p]
        )[0]
    tc = _time_shift_column(target, ev_lib, w)[:, None]
    red, step = _gn_reduction(r, J0, tc)
    out["bet_time_offset"] = {
        "predicted_chi2_reduction": red,
        "fraction": red / chi2,
        "category": CATEGORY["bet_time_offset"],
        "gn_step": {"offset_s": float(step[0])},
    }
    out["spline_discrepancy"]["_ev"] = ev_spl
    return out, ev_lib


def project_effect(problem: fit.Problem, v: np.ndarray, w: np.ndarray, name: str) -> np.ndarray:
    """The Gauss-Newton step of the library effect ``name``'s amplitude coordinates (with the base
    columns beside them), as :func:`project_candidates` gives it, from one evaluation of the
    first compiled function: no spline columns, so a fit with one effect never compiles the
    second (K_DISC) function."""
    amp = amplitude_indices(name)
    ev = evaluate_ext(problem, v, list(range(N_BASE)) + amp)
    r = w * ev.e
    J0 = w[:, None] * ev.jac[:, :N_BASE]
    return _gn_reduction(r, J0, w[:, None] * ev.jac[:, N_BASE:])[1]


# ---------------------------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CloseLoopOptions:
    line: str = "auto"
    """Extraction-line model: "auto" (:func:`cpasjax.fit.default_line`: the declared lumped-mass
    lines), "lumped" or "massless" (the paper's simple model: cheaper, biased)."""
    max_iter: int = 25
    """LM iterations per refit (baseline stages, candidates, discrepancy): a cap, not the
    stopping rule (``strict``)."""
    baseline_stages: bool = True
    """Baseline: fit.DEFAULT_STAGES weights/free sets (True) or one joint stage (False)."""
    n_candidates: int | None = None
    """How many library candidates, in the projection's order, are refitted (None: every one;
    the projection only orders them)."""
    strict: bool = True
    """Candidate, discrepancy and nested refits run to the LM's convergence criteria (scaled
    gradient and Gauss-Newton step; :mod:`cpasjax.inference.lm`), not to the first small gain."""
    refit_ftol: float = 1e-6
    """Strict refits: a step gaining less than this x cost counts as a stall (three in a row
    end the refit, not converged). 1e-4 stopped a synthetic tip-off refit 21 Gauss-Newton sigmas
    short of its minimum (its amplitude and width run along a curved valley)."""
    significance_sigma: float = SIGNIFICANCE_SIGMA
    min_excess_share: float = MIN_EXCESS_SHARE
    bic_margin: float = BIC_MARGIN
    spline_prior_lbf_ft: float = SPLINE_PRIOR_LBF_FT
    force_prior_lbf: float = FORCE_PRIOR_LBF
    start_search: bool = True
    """Without a given start: start from the lowest-cost Table 2 aero row
    (:func:`cpasjax.fit.search_start`)."""
    frame_search: int = 2
    """The command-frame search (:func:`fit.frame_search`, up to this many frames each way; 0:
    off) after the baseline fit, after the refits of the ``frame_search_candidates`` best
    library candidates, and after fit_with_effect's joint fit. The cost is piecewise smooth in
    the parameters (the command sits on a 100 Hz frame), so a refit started in the baseline's
    frame stalls at the frame boundary when the effect moves the command (a synthetic tip-off
    flight: "no decrease at lambda 3e8", 21 Gauss-Newton sigmas short)."""
    ladder: tuple[float, ...] = (2.0, 4.0)
    """Amplitude-ladder starts of every candidate refit, in units of the effect's coordinate
    scale (:class:`cpasjax.model.effects.EffectField`): besides the Gauss-Newton projection,
    starts at these amplitudes along the projected direction, both signs, each probed for
    ``ladder_probe_iter`` LM iterations, the cheapest probe continued when it beats the
    projected refit. () turns it off. A 2,000 lbf downdraft (4 scale units) leaves the
    projected refit stalled at 337 lbf, cost 3,321 vs 679 from a start at 2,000 lbf."""
    ladder_probe_iter: int = 3
    frame_search_candidates: int = 2
    """How many library candidates (the lowest BICs among those that beat the baseline by the
    margin) get the command-frame search; every other one that beats it and whose refit stalled
    at a command-frame boundary (``Fitted.stopped_by == "branch boundary"``) gets it too."""
    model_form: bool = False
    """fit_with_effect: add the model-form covariance (:func:`cpasjax.fit.model_form_terms`) to
    the sigmas (the CLI's ``fit --effect`` turns it on)."""
    verbose: bool = True
    progress_bar: bool = False
    """A progress bar over each refit's LM iterations on a terminal's stderr (the CLI's)."""
    log: Callable[[str], None] | None = None
    """Where progress goes (default print; the CLI: the ``cpasjax`` logger on stderr)."""
    log_detail: Callable[[str], None] | None = None
    """Where per-iteration lines go (default ``log``; the CLI: the logger's debug level, ``-v``)."""

    def line_for(self, configuration: str) -> str:
        return api.resolve_line(self.line, configuration)

    def say(self, msg: str) -> None:
        if self.verbose:
            if self.log is None:
                print(msg, flush=True)
            else:
                self.log(msg)

    def say_detail(self, msg: str) -> None:
        if self.verbose:
            (self.log_detail or self.say)(msg)


@dataclass
class Fitted:
    name: str
    v: np.ndarray
    ev: fit.Evaluation
    chi2: float
    k: float
    bic: float
    rms: dict[str, float]
    parameters: dict[str, Any]
    base_values: dict[str, float]
    message: str
    criteria: dict = field(default_factory=dict)
    """Convergence criteria at the end point (scaled_gradient, gn_step_sigma), when an LM run
    made this fit."""
    converged: bool | None = None
    """The LM's verdict (scaled gradient and Gauss-Newton step within tolerance); None: no LM."""
    chi2_eff: float | None = None
    """chi^2 / tau under the selection's :class:`NoiseModel` (None: not yet scored)."""
    bic_white: float | None = None
    """chi^2 + k ln N, every residual counted as independent (for comparison only)."""
    significance: dict = field(default_factory=dict)
    """Library effects: amplitude, honest sigma, z (Mahalanobis, honest) and the share of the
    excess pitch-rate error removed."""
    frame_search: dict | None = None
    """The command-frame search's outcome (:class:`cpasjax.fit.FrameSearch`; None: not run)."""
    stopped_by: str = ""
    """What ended the LM run that made this fit (``inference.Outcome.stopped_by``); "branch
    boundary": it stalled where a step onto the next command frame raises the cost."""

    def to_dict(self) -> dict[str, Any]:
        return json_safe(
            {
                "name": self.name,
                "rms": self.rms,
                "q_rms_dps": self.rms.get("q_dps"),
                "bic": self.bic,
                "bic_white": self.bic_white,
                "chi2": self.chi2,
                "chi2_eff": self.chi2_eff,
                "k": self.k,
                "parameters": self.parameters,
                "significance": self.significance,
                "converged": self.converged,
                "criteria": self.criteria,
                "message": self.message,
                "command_frame_search": self.frame_search,
            }
        )


def _score(f: Fitted, noise: NoiseModel, w: np.ndarray) -> Fitted:
    """``f`` with its BIC under ``noise`` (and the white one beside it)."""
    c, b = noise.bic(f.ev, w, f.k)
    _, b_white = white_noise_model(w, f.ev.e.size).bic(f.ev, w, f.k)
    return dataclasses.replace(f, chi2_eff=c, bic=b, bic_white=b_white)


@dataclass
class CloseLoopResult:
    test_id: str
    n_residuals: int
    baseline: Fitted
    candidates: list[Fitted]
    discrepancy: Fitted
    nested: Fitted | None
    """Best library effect + the spline discrepancy (the adequacy test); None without one."""
    nested_shape: dict[str, Any] | None
    identified_effect: dict[str, Any]
    augmented: Fitted
    projection: dict[str, Any]
    analysis: dict[str, Any]
    discrepancy_shape: dict[str, Any]
    target: fit.Target = field(repr=False)
    wall_s: float = 0.0
    start_search: fit.StartSearch | None = None
    """The baseline's start search (None: a start was given or the search is off)."""
    noise: NoiseModel | None = None
    """The noise model every BIC of the selection uses."""
    line: str = "lumped"

    def to_dict(self) -> dict[str, Any]:
        def fd(f: Fitted) -> dict[str, Any]:
            return {"rms": f.rms, "parameters": f.base_values | f.parameters}

        proj = {
            k: {kk: vv for kk, vv in d.items() if not kk.startswith("_")}
            for k, d in self.projection.items()
        }
        return {
            "flight": self.test_id,
            "baseline": fd(self.baseline) | {"bic": self.baseline.bic, "chi2": self.baseline.chi2},
            "candidates": [
                c.to_dict()
                for c in self.candidates
                + [self.discrepancy]
                + ([self.nested] if self.nested is not None else [])
            ],
            "noise_model": None if self.noise is None else self.noise.to_dict(),
            "line": self.line,
            "identified_effect": self.identified_effect,
            "augmented": fd(self.augmented) | {"name": self.augmented.name},
            "n_residuals": self.n_residuals,
            "projection": proj,
            "analysis": json_safe(self.analysis),
            "discrepancy_shape": _public(self.discrepancy_shape),
            "nested_shape": _public(self.nested_shape),
            "wall_s": self.wall_s,
            "start_search": None if self.start_search is None else self.start_search.to_dict(),
        }


def _public(d):
    """``d`` without its private (underscore) entries, recursively (work arrays)."""
    if isinstance(d, dict):
        return {k: _public(v) for k, v in d.items() if not str(k).startswith("_")}
    return d


def _chi2(ev, w):
    r = w * ev.e
    return float(r @ r)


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


def _base_values(target, v):
    x = np.asarray(fit.to_physical(jnp.asarray(v[:N_BASE]), target.bounds))
    return {k: float(x[i]) for i, k in enumerate(PARAM_NAMES)}


def _ridge_gn_start(v, cols, ev, w, prior):
    """One regularised Gauss-Newton step from v (base steps capped at 2 in u)."""
    p, Jp = _ridge(v, cols, DISC_IDX, prior)
    J = np.vstack([w[:, None] * ev.jac, Jp])
    r = np.concatenate([w * ev.e, p])
    A = J.T @ J
    d = np.maximum(np.diag(A), 1e-12 * float(np.diag(A).max()))
    delta = np.linalg.solve(A + 1e-3 * np.diag(d), -(J.T @ r))
    big = float(np.max(np.abs(delta[:N_BASE])))
    if big > 2.0:
        delta = delta * (2.0 / big)
    out = v.copy()
    out[cols] += delta
    return _clip_effects(out)


def spline_shape(v: np.ndarray) -> dict[str, Any]:
    from .model.effects import SPLINE_SPAN_S, cubic_bspline_basis

    """Fitted discrepancy histories on t-RC: the pitch moment (lbf ft) and the body-z normal
    force (lbf), their weights and when each peaks."""
    wts = v[SPLINE_IDX] * _SCALE[SPLINE_IDX[0] - N_BASE]
    fw = v[FORCE_IDX] * _SCALE[FORCE_IDX[0] - N_BASE]
    ts = np.round(np.linspace(*spline_support_s(), 743), 6)
    B = np.stack([np.asarray(cubic_bspline_basis(t, *SPLINE_SPAN_S, N_SPLINE)) for t in ts])
    m, f = B @ wts, B @ fw
    k, kf = int(np.argmax(np.abs(m))), int(np.argmax(np.abs(f)))
    return {
        "weights_lbf_ft": [float(a) for a in wts],
        "force_weights_lbf": [float(a) for a in fw],
        "knot_centers_s": [float(a) for a in spline_centers_s()],
        "t_s": [float(a) for a in ts],
        "moment_lbf_ft": [float(a) for a in m],
        "force_lbf": [float(a) for a in f],
        "peak_time_s": float(ts[k]),
        "peak_lbf_ft": float(m[k]),
        "force_peak_time_s": float(ts[kf]),
        "force_peak_lbf": float(f[kf]),
    }


FLAT_STEP = 0.05
"""A projected amplitude step below this (coordinate units, i.e. a twentieth of the effect's
scale) counts as a cost flat at zero: the refit then also starts from +-FLAT_START."""
FLAT_START = 0.5


def _refit_with(
    problem,
    target,
    v_base,
    step,
    name,
    w,
    chi2_0,
    lnN,
    max_iter,
    lm_say,
    strict=False,
    ftol=1e-4,
    ladder: Sequence[float] = (),
    probe_iter: int = 3,
):
    """LM over the base + ``name``'s coordinates from the projected start ``v_base + step``
    (restarting at the baseline when that start is worse); where the projection is flat at zero
    (an effect whose first-order signature vanishes there, e.g. a displaced line of action)
    also from non-zero amplitudes +-FLAT_START; then from the amplitude ``ladder``
    (:func:`ladder_starts`, probed for ``probe_iter`` iterations each); the cheapest end point.
    Returns (Fitted, evaluations, cols)."""
    amp = amplitude_indices(name)
    cols = list(range(N_BASE)) + effect_indices(name)

    def run(vs, label):
        return lm(
            problem,
            _clip_effects(vs),
            cols,
            w,
            max_iter=max_iter,
            name=label,
            say=lm_say,
            strict=strict,
            ftol=ftol,
        )

    def probe(vs, label, n):
        return lm(problem, _clip_effects(vs), cols, w, max_iter=n, name=label, say=lm_say)

    vc = v_base.copy()
    vc[amp] += step
    rc = run(vc, name)
    n_eval = rc.evaluations
    if _chi2(rc.ev, w) > chi2_0:  # the projected start was worse: restart at the baseline
        rc = run(v_base, name)
        n_eval += rc.evaluations
    if float(np.max(np.abs(step), initial=0.0)) < FLAT_STEP:
        for sign in (1.0, -1.0):
            vs = v_base.copy()
            vs[amp] += sign * FLAT_START
            r2 = run(vs, f"{name} (start {sign * FLAT_START:+g})")
            n_eval += r2.evaluations
            if _usable(r2) and r2.cost < rc.cost:
                rc = r2
    if ladder:
        rc, n = _ladder_refit(rc, v_base, step, amp, ladder, probe_iter, run, name, probe)
        n_eval += n
    return _effect_fitted(name, rc, target, w, lnN), n_eval, cols


def _usable(r: LMResult) -> bool:
    return int(r.ev.status) == 0 and r.ev.finite()


def ladder_starts(step: np.ndarray, levels: Sequence[float]) -> list[np.ndarray]:
    """Amplitude starts (coordinate units) at the ``levels`` along the projected step's direction
    (the diagonal where the projection is flat), both signs, the projection's sign first; a start
    within 0.5 units of the projected one is left out."""
    step = np.asarray(step, dtype=float)
    nrm = float(np.linalg.norm(step))
    d = step / nrm if nrm >= FLAT_STEP else np.ones_like(step) / np.sqrt(step.size)
    out = []
    for a in levels:
        for s in (1.0, -1.0):
            x = s * a * d
            if np.linalg.norm(x - step) > 0.5:
                out.append(x)
    return out


def _ladder_refit(rc, v_base, step, amp, levels, probe_iter, run, name, probe):
    """The amplitude ladder (:attr:`CloseLoopOptions.ladder`): each start probed for
    ``probe_iter`` iterations, the cheapest probe that beats ``rc`` run on to convergence.
    Returns (the cheapest LMResult, evaluations)."""
    n_eval, best = 0, None
    for x in ladder_starts(step, levels):
        vs = v_base.copy()
        vs[amp] += x
        lab = f"{name} (ladder start {', '.join(f'{a:+.3g}' for a in x)})"
        r = probe(vs, lab, probe_iter)
        n_eval += r.evaluations
        if _usable(r) and (best is None or r.cost < best.cost):
            best = r
    if best is None or best.cost >= rc.cost:
        return rc, n_eval
    if not best.converged:
        r = run(best.v, f"{name} (ladder)")
        n_eval += r.evaluations
        best = r if _usable(r) and r.cost <= best.cost else best
    return (best if best.cost < rc.cost else rc), n_eval


def _frame_searched(
    problem, f: Fitted, cols, w, make_fitted, opt, lm_say, max_iter, label, ftol=None
):
    """``f`` after the command-frame search (:func:`fit.frame_search`): neighbouring frames
    refitted with the command held, a consistent (or observed) cheaper one taken. Returns
    (Fitted, search, evaluations)."""
    n_eval = 0
    if not opt.frame_search or int(f.ev.status) != 0 or not f.ev.finite():
        return f, None, 0
    observed_s = fit.observed_command_s(problem)

    def refit(transform, f_from):
        nonlocal n_eval
        rc = lm(
            transform(problem),
            f_from.v,
            cols,
            w,
            max_iter=max_iter,
            name=f"{label} held frame",
            say=lm_say,
            strict=opt.strict,
            ftol=ftol or (opt.refit_ftol if opt.strict else 1e-4),
        )
        n_eval += rc.evaluations
        f_new = make_fitted(rc)
        return f_new, f_new.ev, 0.5 * f_new.chi2, f_new.message

    opt.say(f"  {label}: command-frame search (up to {opt.frame_search} frames each way)")
    f_new, _, _, frames = fit.frame_search(
        refit,
        f,
        f.ev,
        0.5 * f.chi2,
        max_frames=opt.frame_search,
        say=opt.say,
        observed_s=observed_s,
    )
    f_new.frame_search = frames.to_dict()
    return f_new, frames, n_eval


def amplitude_significance(
    f: Fitted, target: fit.Target, w: np.ndarray, name: str, rms_ref: dict, sigma_q: float
) -> dict[str, Any]:
    """Is the fitted library effect ``name`` physically there? Its amplitude in honest sigmas
    (output-error covariance of the joint fit; the Mahalanobis norm over the amplitude
    components) and the share of the excess pitch-rate error it removes (:func:`excess_share`
    against ``rms_ref``)."""
    cols = list(range(N_BASE)) + effect_indices(name)
    amp = amplitude_indices(name)
    out: dict[str, Any] = {"excess_q_share": excess_share(rms_ref, f.rms, sigma_q)}
    if f.ev.jac is None or f.ev.jac.shape[1] != len(cols) or not f.ev.finite():
        return out | {"z": float("nan")}
    unc = effect_covariance(f.ev, w, f.v, cols, target.bounds)
    pos = [cols.index(i) for i in amp]
    C = unc["cov"][np.ix_(pos, pos)]
    a = f.v[amp] * _SCALE[np.asarray(amp) - N_BASE]
    z = float(np.sqrt(max(float(a @ np.linalg.pinv(C) @ a), 0.0)))
    names = [unc["names"][j] for j in pos]
    return out | {
        "z": z,
        "amplitude": {k: float(x) for k, x in zip(names, a, strict=True)},
        "sigma": {k: unc["sigma"][k] for k in names},
        "sigma_white": {k: unc["sigma_white"][k] for k in names},
        "sigma_all": unc["sigma"],
    }


def is_supported(baseline: Fitted, f: Fitted, opt: CloseLoopOptions) -> bool:
    """A library fit that may be named: it lowers the BIC by more than the margin, its amplitude
    is ``opt.significance_sigma`` honest sigmas from zero, and it removes ``opt.min_excess_share``
    of the excess pitch-rate error."""
    sig = f.significance
    return bool(
        baseline.bic - f.bic > opt.bic_margin
        and sig.get("z", 0.0) >= opt.significance_sigma
        and sig.get("excess_q_share", 0.0) >= opt.min_excess_share
    )


def _effect_fitted(name: str, rc: LMResult, target, w, lnN) -> Fitted:
    """Fitted of an LM run over the base + library effect ``name``'s coordinates."""
    chi2_c = _chi2(rc.ev, w)
    k = N_BASE + len(effect_indices(name))
    return Fitted(
        name,
        rc.v,
        rc.ev,
        chi2_c,
        k,
        chi2_c + k * lnN,
        rms(target, rc.ev),
        values_dict(rc.v, name),
        _base_values(target, rc.v),
        rc.message,
        rc.criteria,
        converged=bool(rc.converged),
        stopped_by=rc.stopped_by,
    )


def _fmt_shape(sh: dict[str, Any]) -> str:
    out = (
        f"moment peak {sh['peak_lbf_ft']:.0f} lbf ft at t-RC {sh['peak_time_s']:+.2f} s, normal "
        f"force peak {sh['force_peak_lbf']:.0f} lbf at t-RC {sh['force_peak_time_s']:+.2f} s; "
        f"it mostly fixes {sh['fixes_channel']}"
    )
    if "chi2_gain" in sh:
        g = sh["chi2_gain"]
        seg = max(g["segment_share"], key=g["segment_share"].get)
        out += (
            f", its chi2 gain peaks at t-RC {g['peak_time_s']:+.2f} s "
            f"({g['segment_share'][seg]:.0%} in {seg})"
        )
    return out


def chi2_gain(target: fit.Target, w: np.ndarray, ev_ref, ev_new) -> dict[str, Any]:
    """Where in time a model improves on a reference: per-frame chi^2 gain (all channels),
    smoothed over 0.2 s; its peak time (t-RC) and the share of the gain in each event segment."""
    C, N = len(fit.CHANNELS), target.t_s.size
    r0 = np.nan_to_num(w * ev_ref.e)[: C * N].reshape(C, N)
    r1 = np.nan_to_num(w * ev_new.e)[: C * N].reshape(C, N)
    g = np.sum(r0 * r0 - r1 * r1, axis=0)
    t = target.t_s
    k = max(1, int(round(0.2 / float(np.median(np.diff(t))))))
    gs = np.convolve(g, np.ones(k) / k, mode="same")
    tot = float(np.sum(g))
    share = {}
    for name, (a, b) in segments(target).items():
        m = (t >= a) & (t < b)
        share[name] = float(np.sum(g[m]) / tot) if tot > 0 else 0.0
    return {
        "peak_time_s": float(t[int(np.argmax(gs))]),
        "total": tot,
        "segment_share": share,
        "_t": t,
        "_gain": g,
    }


PROFILE_SHARE = 0.5
"""A time-localised library effect whose nested spline finds more structure is reported as
"profile differs from the library form" when at least this share of the nested spline's chi^2
gain lies inside the effect's own active window (:func:`active_window_s`)."""


def active_window_s(name: str, values: dict[str, Any], target: fit.Target):
    """Time window (s, t-RC) where a time-localised library effect acts: a pulse's centre +-3
    widths, the downdraft's deck phase (first motion to ramp clear); None for the effects that
    are not localised in time (offsets, sensor terms)."""
    if name == "tipoff_moment":
        c, w = values["tipoff_center_s"], values["tipoff_width_s"]
        return c - 3.0 * w, c + 3.0 * w
    if name == "chute_axial_force":
        c, w = values["chute_axial_center_s"], values["chute_axial_width_s"]
        return c - 3.0 * w, c + 3.0 * w
    if name == "chute_downdraft":
        pt = target.phase_times_s
        return float(pt["first_motion_s"]), float(pt["ramp_clear_s"])
    return None


def window_share(gain: dict[str, Any], window) -> float:
    """Share of a :func:`chi2_gain`'s total inside ``window`` (0 without one)."""
    if window is None or gain["total"] <= 0:
        return 0.0
    t, g = gain["_t"], gain["_gain"]
    m = (t >= window[0]) & (t <= window[1])
    return float(np.sum(g[m]) / gain["total"])


def _fit_discrepancy(
    problem,
    target,
    v0,
    effect,
    w,
    lnN,
    opt,
    lm_say,
    chi2_ref,
    rms_ref,
    start=None,
    ev_ref=None,
    alt=None,
) -> tuple[Fitted, dict[str, Any]]:
    """Ridge-regularised spline moment + normal force fitted jointly with the base (and with the
    library ``effect``'s coordinates when given: the nested adequacy test) from ``v0``; the
    spline dof counted as trace((A + R)^-1 A) over the spline columns. ``alt``: (v, objective)
    of another feasible start (the discrepancy alone, for the nested fit): the fit is run from
    both and the end point with the lower objective chi^2 + ridge kept, so the nested fit ends
    no worse than either of its parts."""
    lib = effect_indices(effect) if effect else []
    cols = list(range(N_BASE)) + lib + DISC_IDX
    n0 = N_BASE + len(lib)
    prior = disc_prior(opt.spline_prior_lbf_ft, opt.force_prior_lbf)
    kw = dict(
        max_iter=opt.max_iter,
        ridge_idx=DISC_IDX,
        prior=prior,
        name="discrepancy",
        strict=opt.strict,
        ftol=opt.refit_ftol if opt.strict else 1e-4,
    )
    started_from = "given"
    if start is not None:  # GN step from the evaluation at v0 along cols
        v_gn = _ridge_gn_start(v0, cols, start, w, prior)
        rd = lm(problem, v_gn, cols, w, say=lm_say, **kw)
        if rd.cost > 0.5 * chi2_ref:  # the GN start was worse than v0: restart there
            rd = lm(problem, v0, cols, w, say=lm_say, start=start, **kw)
    else:
        rd = lm(problem, v0, cols, w, say=lm_say, **kw)
    if alt is not None:
        # also from the other part (the discrepancy alone, library amplitude zero): the end
        # point with the lower objective, so the nested fit ends no worse than either part
        v_alt = np.asarray(alt[0], dtype=float).copy()
        times = [i for i in lib if i not in amplitude_indices(effect)]
        v_alt[times] = v0[times]  # the library effect's times; its amplitude stays at zero
        r2 = lm(problem, v_alt, cols, w, say=lm_say, **kw)
        if int(r2.ev.status) == 0 and r2.ev.finite() and r2.cost < rd.cost:
            rd, started_from = r2, "discrepancy"
    ev_d = rd.ev if rd.ev.jac.shape[1] == len(cols) else evaluate_ext(problem, rd.v, cols)
    Jw = w[:, None] * ev_d.jac
    A = Jw.T @ Jw
    Rr = np.zeros_like(A)
    for j, i in enumerate(DISC_IDX):
        Rr[n0 + j, n0 + j] = (_SCALE[i - N_BASE] / prior[j]) ** 2
    M = np.linalg.solve(A + Rr, A)
    edf_spline = float(np.trace(M[n0:, n0:]))
    k = n0 + edf_spline
    chi2_d = _chi2(ev_d, w)
    shape = spline_shape(rd.v)
    shape["objective"] = 2.0 * rd.cost
    shape["started_from"] = started_from
    shape["effective_dof"] = edf_spline
    shape["prior_sd_lbf_ft"] = opt.spline_prior_lbf_ft
    shape["force_prior_sd_lbf"] = opt.force_prior_lbf
    rms_d = rms(target, ev_d)
    rel = {c: (rms_ref[c] - rms_d[c]) / rms_ref[c] for c in rms_d if rms_ref.get(c, 0) > 0}
    shape["fixes_channel"] = max(rel, key=rel.get) if rel else None
    if ev_ref is not None:
        shape["chi2_gain"] = chi2_gain(target, w, ev_ref, ev_d)
    params = values_dict(rd.v, effect) if effect else {}
    params |= {
        "moment_spline_lbf_ft": shape["weights_lbf_ft"],
        "force_spline_lbf": shape["force_weights_lbf"],
        "peak_time_s": shape["peak_time_s"],
        "peak_lbf_ft": shape["peak_lbf_ft"],
        "force_peak_time_s": shape["force_peak_time_s"],
        "force_peak_lbf": shape["force_peak_lbf"],
        "effective_dof": edf_spline,
    }
    if ev_ref is not None:
        params["gain_peak_time_s"] = shape["chi2_gain"]["peak_time_s"]
    name = f"{effect}+spline_discrepancy" if effect else "spline_discrepancy"
    fitted = Fitted(
        name,
        rd.v,
        ev_d,
        chi2_d,
        k,
        chi2_d + k * lnN,
        rms_d,
        params,
        _base_values(target, rd.v),
        rd.message,
        rd.criteria,
        converged=bool(rd.converged),
    )
    return fitted, shape


def close_loop(
    flight_or_target,
    *,
    start: Params | None = None,
    options: CloseLoopOptions | None = None,
    problem: fit.Problem | None = None,
) -> CloseLoopResult:
    """Baseline fit, residual analysis and projection, discrepancy, every library candidate
    refitted, selection under the residuals' own noise model (:class:`NoiseModel`) with
    physical significance, and the augmented model of a flight (or a fit.Target)."""
    t0 = time.perf_counter()
    opt = options or CloseLoopOptions()
    say = opt.say
    target = (
        flight_or_target
        if isinstance(flight_or_target, fit.Target)
        else fit.target_from_flight(flight_or_target)
    )
    if problem is None:
        problem = make_ext_problem(
            target, fit.FitOptions(line=opt.line_for(target.configuration), verbose=False)
        )
    else:  # reuse its simulator (and compiled function) with this target's data
        problem = bind_target(problem, target)
    line = problem.simulator.static_options.line
    w = fit.stage_weights(target, "joint")
    N = int(np.sum(w > 0))
    lnN = math.log(N)
    sigma_q = q_noise_dps(target)
    v, search = _start_v(problem, target, start, w, opt.start_search, say)
    lm_say = inference.Reporter(opt.say_detail, bar=opt.progress_bar) if opt.verbose else None

    # 1. baseline
    say(f"[close-loop {target.test_id}] stage 1/5: baseline fit (9 parameters, {line} line)")
    v, cur, res, _ = _baseline_fit(problem, target, v, opt, lm_say, strict=opt.strict)

    def baseline_fitted(rc) -> Fitted:
        c2 = _chi2(rc.ev, w)
        return Fitted(
            "baseline",
            rc.v.copy(),
            rc.ev,
            c2,
            N_BASE,
            c2 + N_BASE * lnN,
            rms(target, rc.ev),
            {},
            _base_values(target, rc.v),
            rc.message,
            rc.criteria,
            converged=bool(rc.converged),
        )

    baseline, _, _ = _frame_searched(
        problem,
        baseline_fitted(res),
        list(range(N_BASE)),
        w,
        baseline_fitted,
        opt,
        lm_say,
        opt.max_iter,
        "baseline",
    )
    v_base, chi2_0 = baseline.v.copy(), baseline.chi2
    say(f"  baseline chi2 {chi2_0:.1f} (N {N}), rms " + _fmt_rms(baseline.rms))

    # 2. analysis + projection
    say("stage 2/5: residual analysis and projection onto the candidate library")
    proj, ev_lib = project_candidates(target, problem, v_base, w)
    analysis = analyse(target, problem, v_base, w, ev_lib)
    ranked = sorted(LIBRARY, key=lambda n: -proj[n]["predicted_chi2_reduction"])
    for n in ranked + ["spline_discrepancy", "bet_time_offset"]:
        say(
            f"  {n:24s} predicted chi2 reduction {proj[n]['predicted_chi2_reduction']:10.1f} "
            f"({proj[n]['fraction']:.1%})"
        )

    # 3. discrepancy, and the noise model from what it leaves
    say("stage 3/5: ridge-regularised spline pitch moment + normal force (joint with the base)")
    ev_s = proj["spline_discrepancy"].pop("_ev")
    disc, shape = _fit_discrepancy(
        problem,
        target,
        v_base,
        "",
        w,
        lnN,
        opt,
        lm_say,
        chi2_0,
        baseline.rms,
        start=ev_s,
        ev_ref=baseline.ev,
    )
    noise = noise_model(disc.ev, w, "spline_discrepancy residual")
    baseline, disc = _score(baseline, noise, w), _score(disc, noise, w)
    disc.significance = {"excess_q_share": excess_share(baseline.rms, disc.rms, sigma_q)}
    say(
        "  noise model: tau "
        + ", ".join(f"{c} {t:.2f}" for c, t in noise.tau.items())
        + f" frames; N_eff {noise.n_eff:.0f} of {N}"
    )
    say(f"  discrepancy chi2 {disc.chi2:.1f} (edf {disc.k:.2f}), " + _fmt_shape(shape))
    say("  rms " + _fmt_rms(disc.rms))

    # 4. candidates: every library effect (the projection only orders them)
    n_c = len(ranked) if opt.n_candidates is None else opt.n_candidates
    say(f"stage 4/5: nonlinear refits of {n_c} library candidates")
    cands: list[Fitted] = []
    for n in ranked[:n_c]:
        f, _, _ = _refit_with(
            problem,
            target,
            v_base,
            proj[n]["_step"],
            n,
            w,
            chi2_0,
            lnN,
            opt.max_iter,
            lm_say,
            strict=opt.strict,
            ftol=opt.refit_ftol if opt.strict else 1e-4,
            ladder=opt.ladder,
            probe_iter=opt.ladder_probe_iter,
        )
        f = _score(f, noise, w)
        f.significance = amplitude_significance(f, target, w, n, baseline.rms, sigma_q)
        cands.append(f)
        say(
            f"  {n}: BIC {f.bic:.1f} (baseline {baseline.bic:.1f}), z {f.significance['z']:.1f}, "
            f"excess q share {f.significance['excess_q_share']:.0%}, q rms {f.rms['q_dps']:.3f}, "
            f"{'converged' if f.converged else 'NOT converged'}; "
            + ", ".join(f"{a}={b}" for a, b in f.parameters.items())
        )
    beat = sorted((c for c in cands if baseline.bic - c.bic > opt.bic_margin), key=lambda c: c.bic)
    # the best few, and every refit that stalled at a command-frame boundary (its LM cannot
    # cross it: the next frame's cost is another smooth piece)
    contenders = beat[: opt.frame_search_candidates] + [
        c for c in beat[opt.frame_search_candidates :] if c.stopped_by == "branch boundary"
    ]
    for c in contenders:
        i = cands.index(c)
        cols = list(range(N_BASE)) + effect_indices(c.name)
        f, _, _ = _frame_searched(
            problem,
            c,
            cols,
            w,
            lambda rc, n=c.name: _effect_fitted(n, rc, target, w, lnN),
            opt,
            lm_say,
            opt.max_iter,
            c.name,
        )
        if f is not c:
            f = _score(f, noise, w)
            f.significance = amplitude_significance(f, target, w, c.name, baseline.rms, sigma_q)
            cands[i] = f
            say(
                f"  {c.name} after the frame search: BIC {f.bic:.1f}, z "
                f"{f.significance['z']:.1f}, excess q share "
                f"{f.significance['excess_q_share']:.0%}, q rms {f.rms['q_dps']:.3f}"
            )
    return _select(
        target,
        problem,
        opt,
        w,
        lnN,
        noise,
        sigma_q,
        baseline,
        disc,
        shape,
        cands,
        lm_say,
        dict(
            projection=proj,
            analysis=analysis,
            start_search=search,
            line=line,
            t0=t0,
        ),
    )


def _decide(
    baseline: Fitted,
    disc: Fitted,
    best: Fitted | None,
    nested: Fitted | None,
    opt: CloseLoopOptions,
    profile_share: float = 0.0,
    localised: bool = False,
) -> str:
    """The verdict as a pure function of the scored fits: "library" (``best`` is named),
    "library_profile" (``best`` is named, but its time profile differs from the library form:
    the nested spline finds supported structure, >= PROFILE_SHARE of its gain, ``profile_share``,
    inside the effect's own active window), "library_remainder" (``best``, a time-localised
    effect, is named, and the nested spline finds further structure mostly outside the effect's
    window, which no library effect explains), "unattributed" (structure is there, no library
    effect explains it) or "none".

    A library effect is named when it lowers the BIC by more than the margin, is physically
    significant (:func:`is_supported`), and is adequate: the discrepancy fitted on top of it
    (``nested``) does not lower the BIC by more than the margin again. The discrepancy alone
    counts as structure when it lowers the BIC by more than the margin and removes the stated
    share of the excess pitch-rate error. Where the nested spline does lower the BIC again, a
    time-localised effect (``localised``: it has an active window) is still named when it is
    the larger part (its own BIC gain over the baseline exceeds the nested spline's further
    gain): inside its window the remainder is its profile, outside it a separate, unattributed
    finding. An effect that acts over the whole flight (offsets, sensor terms) leaves no such
    split: the verdict stays "unattributed"."""
    lib_ok = best is not None and is_supported(baseline, best, opt)
    disc_ok = (
        baseline.bic - disc.bic > opt.bic_margin
        and disc.significance.get("excess_q_share", 0.0) >= opt.min_excess_share
    )
    if lib_ok and nested is not None and best.bic - nested.bic <= opt.bic_margin:
        return "library"
    if lib_ok and nested is not None and profile_share >= PROFILE_SHARE:
        return "library_profile"
    if (
        lib_ok
        and nested is not None
        and localised
        and baseline.bic - best.bic > best.bic - nested.bic
    ):
        return "library_remainder"
    if disc_ok or lib_ok:
        return "unattributed"
    return "none"


def _select(
    target, problem, opt, w, lnN, noise, sigma_q, baseline, disc, shape, cands, lm_say, extra
) -> CloseLoopResult:
    say = opt.say
    say("stage 5/5: model selection (BIC under the noise model), significance, adequacy")
    signif = [c for c in cands if is_supported(baseline, c, opt)]
    best_any = min(cands, key=lambda c: c.bic) if cands else None
    best = min(signif, key=lambda c: c.bic) if signif else best_any
    d_disc = baseline.chi2 - disc.chi2
    frac = (baseline.chi2 - best.chi2) / d_disc if (best is not None and d_disc > 0) else 0.0
    nested, nested_shape = None, None
    if signif:
        # nested test: does the discrepancy still find supported structure once the best library
        # effect is in? (a library effect that mimics an outside one leaves its time signature).
        # It is fitted from both of its parts and the better end point kept.
        nested, nested_shape = _fit_discrepancy(
            problem,
            target,
            best.v,
            best.name,
            w,
            lnN,
            opt,
            lm_say,
            best.chi2,
            best.rms,
            ev_ref=best.ev,
            alt=(disc.v, shape["objective"]),
        )
        nested = _score(nested, noise, w)
        nested.significance = {
            "excess_q_share": excess_share(baseline.rms, nested.rms, sigma_q),
            "excess_q_share_over_library": excess_share(best.rms, nested.rms, sigma_q),
        }
        say(
            f"  {nested.name} (started from {nested_shape['started_from']}): chi2 "
            f"{nested.chi2:.1f} (edf {nested.k:.2f}), BIC {nested.bic:.1f} vs {best.name} "
            f"{best.bic:.1f}; " + _fmt_shape(nested_shape)
        )
    prof, win = 0.0, None
    if nested is not None:
        win = active_window_s(best.name, best.parameters, target)
        prof = window_share(nested_shape["chi2_gain"], win)
        nested_shape["active_window_s"] = win
        nested_shape["gain_share_in_active_window"] = prof
    verdict = _decide(
        baseline, disc, best if signif else None, nested, opt, prof, localised=win is not None
    )
    if verdict in ("library_profile", "library_remainder"):
        d_nested = best.bic - nested.bic
        if verdict == "library_profile":
            qualifier = {"profile": "differs from the library form"}
            why = (
                f"; its time profile differs from the library form: the spline on top of it "
                f"lowers the BIC by {d_nested:.0f} with {prof:.0%} of its gain inside the "
                "effect's window; recovered profile = library form + spline "
            )
        else:
            qualifier = {"remainder": "unattributed structure outside the effect's window"}
            why = (
                f"; beside it, structure no library effect explains: the spline on top of it "
                f"lowers the BIC by {d_nested:.0f} (the effect itself by "
                f"{baseline.bic - best.bic:.0f}), {1.0 - prof:.0%} of that gain outside the "
                f"effect's window {win[0]:+.2f}..{win[1]:+.2f} s t-RC; spline "
            )
        ident = {
            "name": best.name,
            **qualifier,
            "parameters": best.parameters,
            "description": EFFECT_PARAMS[best.name][3] + why + _fmt_shape(nested_shape),
            "category": CATEGORY[best.name],
            "delta_bic": baseline.bic - nested.bic,
            "significance": best.significance,
            "fraction_of_discrepancy": frac,
            "nested_discrepancy_delta_bic": d_nested,
            "gain_share_in_active_window": prof,
            "augmented_model": nested.name,
        }
        aug = nested
    elif verdict == "library":
        ident = {
            "name": best.name,
            "parameters": best.parameters,
            "description": EFFECT_PARAMS[best.name][3],
            "category": CATEGORY[best.name],
            "delta_bic": baseline.bic - best.bic,
            "significance": best.significance,
            "fraction_of_discrepancy": frac,
            "nested_discrepancy_delta_bic": best.bic - nested.bic,
        }
        aug = best
    elif verdict == "unattributed":
        pool = [m for m in (disc, nested) if m is not None]
        aug = min(pool, key=lambda m: m.bic)
        sh = shape if aug is disc else nested_shape
        why = ""
        if signif:
            why = (
                f" ({best.name} takes {frac:.0%} of the discrepancy's chi2 reduction but leaves "
                f"structure the spline still fits: BIC -{best.bic - nested.bic:.0f})"
            )
        elif best_any is not None and baseline.bic - best_any.bic > opt.bic_margin:
            why = (
                f" ({best_any.name} lowers the BIC but is not significant: "
                f"z {best_any.significance.get('z', float('nan')):.1f}, excess q share "
                f"{best_any.significance.get('excess_q_share', 0.0):.0%})"
            )
        ident = {
            "name": "unattributed",
            "parameters": aug.parameters,
            "description": "no library effect explains the residual"
            + why
            + "; generic spline "
            + _fmt_shape(sh),
            "category": CATEGORY["spline_discrepancy"],
            "delta_bic": baseline.bic - aug.bic,
            "fraction_of_discrepancy": frac,
            "best_library": best.name if best else None,
            "augmented_model": aug.name,
        }
        if nested is not None:
            ident["nested_discrepancy_delta_bic"] = best.bic - nested.bic
    else:
        ident = {
            "name": "none",
            "parameters": {},
            "description": "no effect is both supported (BIC under the residuals' noise model) "
            "and physically significant: the declared model suffices",
            "category": None,
            "delta_bic": 0.0,
        }
        aug = baseline
    say(f"  identified effect: {ident['name']}; augmented rms " + _fmt_rms(aug.rms))
    return CloseLoopResult(
        test_id=target.test_id,
        n_residuals=int(np.sum(w > 0)),
        baseline=baseline,
        candidates=cands,
        discrepancy=disc,
        nested=nested,
        nested_shape=nested_shape,
        identified_effect=json_safe(ident),
        augmented=aug,
        projection=extra["projection"],
        analysis=extra["analysis"],
        discrepancy_shape=shape,
        target=target,
        wall_s=time.perf_counter() - extra["t0"],
        start_search=extra["start_search"],
        noise=noise,
        line=extra["line"],
    )


def _fmt_rms(r: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.4g}" for k, v in r.items())


# ---------------------------------------------------------------------------------------------
# A reconstruction with a library effect switched on (the effect as a model option)
# ---------------------------------------------------------------------------------------------


@dataclass
class EffectFit:
    """Staged fit of the 9 base parameters, then a joint fit with one library effect."""

    test_id: str
    effect: str
    baseline: Fitted
    fitted: Fitted
    sigmas: dict[str, float]
    """1-sigma of every fitted coordinate (base names; effect fields, vectors as name[i])."""
    correlation_names: list[str]
    correlation: np.ndarray
    event_time_errors_s: dict[str, float]
    converged: bool
    message: str
    evaluations: int
    wall_s: float
    target: fit.Target = field(repr=False)
    sigmas_white: dict[str, float] = field(default_factory=dict)
    """The plain s^2 (J^T W J)^-1 bound (independent residuals assumed): a lower bound."""
    uncertainty: dict = field(default_factory=dict)
    """Method, residual-autocorrelation lags per channel, identifiability."""
    line: str = "massless"
    frames: fit.FrameSearch | None = None
    """The command-frame search after the joint fit (None: not run)."""
    start_search: fit.StartSearch | None = None
    """The start search before the declared-model fit (None: a start was given or it is off)."""

    def to_dict(self) -> dict[str, Any]:
        """fit.json layout (+ "effect" and the declared-model baseline for comparison)."""
        from .config import PARAM_UNITS

        params = {
            k: {
                "value": self.fitted.base_values[k],
                "sigma": self.sigmas.get(k),
                "sigma_white": self.sigmas_white.get(k),
                "unit": PARAM_UNITS[k],
                "free": True,
            }
            for k in PARAM_NAMES
        }
        fields, units, _, desc = EFFECT_PARAMS[self.effect]
        eff = {}
        for f, u in zip(fields, units, strict=True):
            val = self.fitted.parameters[f]
            if isinstance(val, list):
                sig = [self.sigmas.get(f"{f}[{i}]") for i in range(len(val))]
                sw = [self.sigmas_white.get(f"{f}[{i}]") for i in range(len(val))]
            else:
                sig, sw = self.sigmas.get(f), self.sigmas_white.get(f)
            eff[f] = {"value": val, "sigma": sig, "sigma_white": sw, "unit": u}
        return {
            "flight": self.test_id,
            "parameters": params,
            "effect": {"name": self.effect, "description": desc, "parameters": eff},
            "correlation": {
                "names": self.correlation_names,
                "matrix": np.asarray(self.correlation).tolist(),
            },
            "rms": self.fitted.rms,
            "event_time_errors_s": self.event_time_errors_s,
            "converged": self.converged,
            "message": self.message,
            "iterations": None,
            "evaluations": self.evaluations,
            "wall_s": self.wall_s,
            "bic": self.fitted.bic,
            "declared_model": {
                "rms": self.baseline.rms,
                "parameters": self.baseline.base_values,
                "bic": self.baseline.bic,
            },
            "uncertainty": fit.uncertainty_doc(self.uncertainty),
            "identifiability": self.uncertainty.get("identifiability"),
            "convergence": {
                "stopped_by": "criteria" if self.converged else "see message",
                "criteria": {
                    "scaled_gradient": {
                        "value": self.fitted.criteria.get("scaled_gradient"),
                        "tol": fit.FitOptions().gradient_sigma,
                    },
                    "gn_step_sigma": {
                        "value": self.fitted.criteria.get("gn_step_sigma"),
                        "tol": fit.FitOptions().step_sigma,
                    },
                },
            },
            "command_frame_search": None if self.frames is None else self.frames.to_dict(),
            "start_search": None if self.start_search is None else self.start_search.to_dict(),
        }


def _start_v(problem, target, start, w, search_on: bool, say):
    """Extended start vector (effects at their defaults) and the start search
    (:func:`cpasjax.fit.search_start`, when no start is given and the search is on)."""
    search = None
    if start is None and search_on:

        def cost_of(p):
            v = initial_v(fit.to_unconstrained(fit.params_to_vector(p), target.bounds))
            ev = evaluate_ext(problem, v)
            return 0.5 * _chi2(ev, w) if int(ev.status) == 0 else math.inf

        say("start search (Table 2 aero rows)")
        search = fit.search_start(cost_of, target.nominal, target.bounds, say=say)
        say(f"  start from {search.labels[search.chosen]}")
        start = search.start
    start = target.nominal if start is None else start
    return initial_v(fit.to_unconstrained(fit.params_to_vector(start), target.bounds)), search


def _baseline_fit(problem, target, v, opt: CloseLoopOptions, lm_say, strict=False):
    cur, res, n_eval = None, None, 0
    stages = fit.DEFAULT_STAGES if opt.baseline_stages else fit.JOINT_ONLY
    for st in stages:
        cols = [PARAM_NAMES.index(k) for k in st.free]
        res = lm(
            problem,
            v,
            cols,
            fit.stage_weights(target, st.weighting),
            max_iter=int(round(opt.max_iter * st.iter_factor)),
            name=f"baseline {st.name}",
            say=lm_say,
            ftol=st.ftol or 1e-4,
            strict=st.strict and strict,
        )
        v, cur = res.v, res.ev
        n_eval += res.evaluations
    return v, cur, res, n_eval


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


def effect_cost_profile(
    res: EffectFit, problem: fit.Problem | None = None, *, direction: int = 0, points=None
) -> dict:
    """:func:`cpasjax.fit.profile_direction` of a :func:`fit_with_effect` result: the cost along
    its worst-determined direction (base parameters and effect fields together)."""
    target = res.target
    problem = (
        make_ext_problem(target, fit.FitOptions(line=res.line, verbose=False))
        if problem is None
        else bind_target(problem, target)
    )
    w = fit.stage_weights(target, "joint")
    v0 = res.fitted.v
    cols = list(range(N_BASE)) + effect_indices(res.effect)
    names, dxs = _coord_names_scales(v0, cols, target.bounds)
    Jx = (w[:, None] * res.fitted.ev.jac) / dxs[None, :]
    cost0 = fit._cost(res.fitted.ev.e, w)
    s2 = 2.0 * cost0 / max(int(np.sum(w > 0)) - len(names), 1)
    x0 = np.asarray(fit.to_physical(jnp.asarray(v0[:N_BASE]), target.bounds))
    lo, hi = np.asarray(target.bounds.lo), np.asarray(target.bounds.hi)

    def cost_at(dx):
        v = v0.copy()
        x = x0.copy()
        for j, (k, i) in enumerate(zip(names, cols, strict=True)):
            if i < N_BASE:
                x[i] += dx[k]
            else:
                v[i] += dx[k] / dxs[j]
        x = np.clip(x, lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))
        v[:N_BASE] = fit.to_unconstrained(x, target.bounds)
        ev = evaluate_ext(problem, _clip_effects(v), ())
        return fit._cost(ev.e, w) if ev.finite() and int(ev.status) == 0 else None

    kw = {} if points is None else {"points": points}
    return fit.profile_direction(
        res.uncertainty.get("identifiability") or {},
        res.sigmas,
        res.correlation_names,
        res.correlation,
        Jx,
        s2,
        cost0,
        cost_at,
        direction=direction,
        **kw,
    )


def effect_covariance(ev: fit.Evaluation, w: np.ndarray, v: np.ndarray, cols, bounds) -> dict:
    """Covariance of the fitted coordinates ``cols`` of v in physical units, corrected for
    coloured residuals (:func:`cpasjax.uncertainty.output_error_covariance`, as the
    reconstruction fit). Returns names, sigma (honest), sigma_white, corr, method, lags and
    identifiability (singular directions in these names)."""
    names, dx = _coord_names_scales(v, cols, bounds)
    return fit.covariance_of((w[:, None] * ev.jac) / dx[None, :], w, ev.e, names)


def fit_with_effect(
    flight_or_target,
    effect: str,
    *,
    start: Params | None = None,
    options: CloseLoopOptions | None = None,
    problem: fit.Problem | None = None,
) -> EffectFit:
    """Reconstruction with the library ``effect`` on: the declared model's staged fit, then the 9
    parameters and the effect's fields jointly (starting from the Gauss-Newton projection of the
    residual onto the effect). Same compiled function as :func:`close_loop`."""
    if effect not in EFFECT_PARAMS:
        raise DataError(
            "--effect", None, f"{effect!r} is not a library effect", "one of " + ", ".join(LIBRARY)
        )
    t0 = time.perf_counter()
    opt = options or CloseLoopOptions()
    target = (
        flight_or_target
        if isinstance(flight_or_target, fit.Target)
        else fit.target_from_flight(flight_or_target)
    )
    problem = (
        make_ext_problem(target, fit.FitOptions(line=opt.line_for(target.configuration)))
        if problem is None
        else bind_target(problem, target)
    )
    line = problem.simulator.static_options.line
    w = fit.stage_weights(target, "joint")
    lnN = math.log(int(np.sum(w > 0)))
    v, search = _start_v(problem, target, start, w, opt.start_search, opt.say)
    lm_say = inference.Reporter(opt.say_detail, bar=opt.progress_bar) if opt.verbose else None
    opt.say(f"[fit {target.test_id} + {effect}] 1/3: declared-model staged fit")
    v_base, ev0, res0, n_eval = _baseline_fit(problem, target, v, opt, lm_say, strict=True)
    chi2_0 = _chi2(ev0, w)
    baseline = Fitted(
        "baseline",
        v_base,
        ev0,
        chi2_0,
        N_BASE,
        chi2_0 + N_BASE * lnN,
        rms(target, ev0),
        {},
        _base_values(target, v_base),
        res0.message,
    )
    opt.say(f"  declared model: rms {_fmt_rms(baseline.rms)}")
    opt.say(f"2/3: Gauss-Newton projection of the residual onto {effect}")
    step = project_effect(problem, v_base, w, effect)
    fitted, n_fit, cols = _refit_with(
        problem,
        target,
        v_base,
        step,
        effect,
        w,
        chi2_0,
        lnN,
        2 * opt.max_iter,
        lm_say,
        strict=True,
        ladder=opt.ladder,
        probe_iter=opt.ladder_probe_iter,
    )
    n_eval += n_fit
    # a consistent held frame is the declared logic's trajectory too
    fitted, frames, n_fs = _frame_searched(
        problem,
        fitted,
        cols,
        w,
        lambda rc: _effect_fitted(effect, rc, target, w, lnN),
        dataclasses.replace(opt, strict=True),
        lm_say,
        2 * opt.max_iter,
        effect,
        ftol=1e-4,
    )
    n_eval += n_fs
    n_eval += 1  # the projection (project_effect)
    unc = effect_covariance(fitted.ev, w, fitted.v, cols, target.bounds)
    mf = None
    if opt.model_form and int(fitted.ev.status) == 0 and fitted.ev.finite():
        forms = fit.model_forms_for(line)
        opt.say("model-form terms: " + ", ".join(f.name for f in forms))
        _, dxs = _coord_names_scales(fitted.v, cols, target.bounds)
        mf = fit.model_form_terms(
            lambda alt: evaluate_ext(fit.variant_problem(problem, alt)[0], fitted.v, ()).e,
            np.asarray(fitted.ev.e),
            w[:, None] * np.asarray(fitted.ev.jac),
            w,
            dxs,
            unc["names"],
            forms,
        )
        unc = fit.with_model_form(unc, mf)
    names, sig, corr = unc["names"], unc["sigma"], unc["corr"]
    ev_err = fit.event_time_errors(target, fitted.ev)
    converged = fitted.message.startswith("converged") and int(fitted.ev.status) == 0
    opt.say(
        f"  {effect}: {', '.join(f'{a}={b}' for a, b in fitted.parameters.items())}; "
        f"rms {_fmt_rms(fitted.rms)}; BIC {fitted.bic:.1f} (declared {baseline.bic:.1f})"
    )
    return EffectFit(
        test_id=target.test_id,
        effect=effect,
        baseline=baseline,
        fitted=fitted,
        sigmas=sig,
        correlation_names=names,
        correlation=corr,
        event_time_errors_s=ev_err,
        converged=converged,
        message=fitted.message,
        evaluations=n_eval,
        wall_s=time.perf_counter() - t0,
        target=target,
        sigmas_white=unc["sigma_white"],
        uncertainty={k: unc[k] for k in ("method", "lags", "identifiability")}
        | {
            "sigma_output_error": unc.get("sigma_output_error"),
            "model_form": None if mf is None else mf["terms"],
        },
        line=line,
        frames=frames,
        start_search=search,
    )
