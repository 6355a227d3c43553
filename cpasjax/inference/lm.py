"""The one Levenberg-Marquardt of the project (reconstruction fit and close-the-loop refits).

Minimises ``0.5 (||w e(z)||^2 + ||p(z)||^2)`` over a coordinate vector ``z`` (``p``: optional
prior / ridge rows), with Marquardt-scaled damping, Nielsen's lambda update and a per-component
step cap. ``fun(z)`` returns residual and Jacobian together (an accepted trial point's Jacobian
is reused; a rejected one costs one evaluation).

Convergence (``strict``) is a property of the end point, not of the last step:

* scaled gradient ``G = max_i |g_i| / (sqrt(A_ii) s)``: the first-order cost change of a
  one-sigma move of coordinate i, in units of ``s^2`` (``g = J^T r``, ``A = J^T J``,
  ``s^2 = ||w e||^2 / (N - p)``);
* relative step ``S = max_i |delta_i| / sigma_i``: the undamped Gauss-Newton step that is
  still to go, ``delta = -A^+ g``, in units of the coordinates' own (white, i.e. smallest)
  sigma ``sigma_i = s sqrt(A^+_ii)``.

A strict run is ``converged`` only when both are below their tolerances (:class:`Tolerances`);
a small cost reduction alone does not stop it (a flat valley is left along the Gauss-Newton
direction), but ``stall_iters`` accepted steps in a row that each gain less than ``ftol`` x cost
end it as not converged, with the criteria values in the message. A non-strict run (a
preparatory stage) stops at the first small cost reduction, as a means to a start point.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import log as _log


@dataclass(frozen=True)
class Reporter:
    """Where a chain of LM runs reports: ``say`` takes the per-iteration lines (None: nowhere);
    ``bar``: each run also draws a progress bar over its iterations (on a terminal)."""

    say: Callable[[str], None] | None = None
    bar: bool = False

    def __call__(self, msg: str) -> None:
        if self.say is not None:
            self.say(msg)


@dataclass(frozen=True)
class Tolerances:
    """Stopping and convergence tolerances of :func:`minimize`."""

    gradient_sigma: float = 0.1
    """Converged needs the scaled gradient G <= this (first-order cost change of a 1-sigma move,
    in s^2 units; 0.1 s^2 is a tenth of the second-order change of that move)."""
    step_sigma: float = 0.25
    """Converged needs the remaining Gauss-Newton step <= this many white sigmas. A quarter of
    the white (smallest) sigma is a tenth or less of the honest one where residuals are coloured
    (honest / white = 1.7-4.1 on CDT39), and it is above the cost noise of the simulator at its
    fit tolerances (CDT39: the fit stops, no decrease left, at 0.18 white sigma)."""
    ftol: float = 1e-5
    """A step that lowers the cost by less than ftol x cost counts as a stall (a non-strict run
    stops there)."""
    stall_iters: int = 3
    """A strict run stops, not converged, after this many stalls in a row."""
    lambda0: float = 0.1
    lambda_max: float = 1e8
    damping_floor: float = 1e-12
    """Marquardt scaling floor, relative to the largest diagonal entry of J^T J."""


@dataclass
class Outcome:
    """Result of :func:`minimize`."""

    z: np.ndarray
    ev: Any
    cost: float
    cost_start: float
    iterations: int
    evaluations: int
    converged: bool
    message: str
    stopped_by: str
    """"criteria", "stall", "no decrease", "branch boundary" (no decrease, and the last trial
    step, however small, lands on another branch: ``branch``), "max iterations", "failure" or
    "start"."""
    criteria: dict[str, float | None] = field(default_factory=dict)
    """scaled_gradient and gn_step_sigma at the end point (None where not computable)."""
    wall_s: float = 0.0


def criteria(J: np.ndarray, r: np.ndarray, n_data: int, p_rows: int = 0) -> dict[str, float]:
    """Scaled gradient G and Gauss-Newton step S (module docstring) of the weighted least-squares
    problem with Jacobian ``J`` and residual ``r`` (the last ``p_rows`` rows are prior rows: they
    enter g and A but not s^2).

    Columns of ``J`` that vanish (sum of squares <= 1e-200) are left out of both criteria.

    Arguments:
        J: (m, p) Jacobian of ``r`` in the coordinates z (the weighted data rows, then the prior
            rows).
        r: (m,) the residual: the weighted data rows ``w e``, then the ``p_rows`` prior rows.
        n_data: number of data entries used (w > 0): s^2 = ||r_data||^2 / (n_data - p).
        p_rows: number of prior rows at the end of ``r`` and ``J``.

    Returns:
        dict: ``scaled_gradient`` (G) and ``gn_step_sigma`` (S), floats; both 0 when there is
        no coordinate or every column vanishes.
    """
    p = J.shape[1]
    if p == 0:
        return {"scaled_gradient": 0.0, "gn_step_sigma": 0.0}
    rd = r[: r.size - p_rows] if p_rows else r
    s2 = float(rd @ rd) / max(n_data - p, 1)
    s = math.sqrt(max(s2, 1e-300))
    # a direction whose column vanishes (an effect's time while its amplitude is zero) neither
    # moves the residual nor has a step: left out, or its floored scale turns rounding into
    # steps of 1e290 sigma
    live = np.sum(J * J, axis=0) > 1e-200
    if not np.any(live):
        return {"scaled_gradient": 0.0, "gn_step_sigma": 0.0}
    J = J[:, live]
    A = J.T @ J
    g = J.T @ r
    d = np.sqrt(np.diag(A))
    Ainv = np.linalg.pinv(A / np.outer(d, d), rcond=1e-12) / np.outer(d, d)
    delta = -Ainv @ g
    sig = s * np.sqrt(np.maximum(np.diag(Ainv), 1e-300))
    return {
        "scaled_gradient": float(np.max(np.abs(g) / (d * s))),
        "gn_step_sigma": float(np.max(np.abs(delta) / sig)),
    }


def minimize(
    fun: Callable[[np.ndarray], Any],
    z0: np.ndarray,
    w: np.ndarray,
    *,
    jac_of: Callable[[Any], np.ndarray] = lambda ev: ev.jac,
    bad: Callable[[Any], str | None] | None = None,
    prior: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
    project: Callable[[np.ndarray], np.ndarray] | None = None,
    step_cap: np.ndarray | float = np.inf,
    cap_mode: str = "clip",
    tol: Tolerances = Tolerances(),
    max_iter: int = 25,
    strict: bool = True,
    start: Any = None,
    name: str = "lm",
    say: Callable[[str], None] | None = None,
    bar: str | None = None,
    branch: Callable[[Any], Any] | None = None,
) -> Outcome:
    """Levenberg-Marquardt on ``fun(z)`` (an object with ``.e``; ``jac_of(ev)`` its Jacobian in
    z). ``bad(ev)``: a reason the evaluation is unusable, or None (default: non-finite residual
    or Jacobian). ``prior(z)``: extra residual rows and their Jacobian. ``project(z)``: maps a
    trial point into the feasible set. ``step_cap``: per-component bound of one step, applied by
    ``cap_mode``: "clip" (each component on its own: a parameter coming off a bound does not
    freeze the others) or "scale" (the whole step shrunk, its direction kept). ``bar``: the label
    of a progress bar over the iterations (:class:`cpasjax.log.Progress`: drawn on a terminal's
    stderr only). ``branch(ev)``: a label of the piece of a piecewise-smooth cost the evaluation
    lies on (close-the-loop: the separation command's frame); a stop for no decrease whose last
    trial lies on another piece is reported as stopped_by "branch boundary".

    A trial is accepted when its cost reduction is more than 1e-4 of the predicted one; an
    unusable trial (``bad``) is rejected like a cost increase, and lambda grows until it passes
    ``tol.lambda_max`` (a "no decrease" stop). NaN entries of ``e`` count as 1e6 in the cost.

    Arguments:
        fun: z -> an evaluation object with ``.e``, the (n,) standardized residual.
        z0: (p,) start coordinates.
        w: (n,) weights of ``e`` (0: entry not used; the used count is s^2's N).
        jac_of: evaluation -> (n, p) Jacobian d e / d z (default its ``.jac``).
        bad: evaluation -> the reason it is unusable, or None (default: non-finite residual
            or Jacobian). An unusable start ends the run at once (stopped_by "failure").
        prior: z -> (rows (m,), Jacobian (m, p)), unweighted rows added to the cost (None:
            none).
        project: z -> z in the feasible set, applied to every trial point (the step becomes
            the projected difference; None: none).
        step_cap: bound of each step component |delta_i|, scalar or (p,) (default none).
        cap_mode: ``"clip"`` or ``"scale"``, as above.
        tol: the tolerances (:class:`Tolerances`).
        max_iter: most accepted steps (iterations).
        strict: the convergence test of the module docstring; False: a preparatory run that
            stops at the first stall.
        start: an evaluation already made at ``z0`` (saves one call of ``fun``; None: ``fun``
            is called).
        name: label of the run in the lines passed to ``say``.
        say: takes each per-iteration line and the final message (None: silent).
        bar: the progress bar's label (None: no bar).
        branch: evaluation -> the label of its piece of the cost, as above (None: not
            checked).

    Returns:
        :class:`Outcome`: the end point ``z`` and its evaluation, the cost
        0.5 (||w e||^2 + ||p||^2) there and at the start, iterations, evaluations of ``fun``,
        ``converged``, the message, ``stopped_by``, the end-point ``criteria`` and the wall
        time, s.

    Raises:
        ValueError: ``cap_mode`` is not ``"clip"`` or ``"scale"``.
    """
    if cap_mode not in ("clip", "scale"):
        raise ValueError(f"cap_mode: expected 'clip' or 'scale', got {cap_mode!r}")
    t0 = time.perf_counter()
    z = np.asarray(z0, dtype=float).copy()
    n_eval = 0
    cur = start
    if cur is None:
        cur = fun(z)
        n_eval += 1

    def why_bad(ev) -> str | None:
        if bad is not None:
            return bad(ev)
        ok = np.all(np.isfinite(ev.e)) and np.all(np.isfinite(jac_of(ev)))
        return None if ok else "non-finite residual or Jacobian"

    def system(ev, zz):
        r = w * np.nan_to_num(np.asarray(ev.e, dtype=float), nan=1e6)
        J = w[:, None] * jac_of(ev)
        if prior is None:
            return r, J, 0
        pr, Jp = prior(zz)
        return np.concatenate([r, pr]), np.vstack([J, Jp]), pr.size

    def cost_of(ev, zz):
        r, _, _ = system(ev, zz)
        return 0.5 * float(r @ r)

    n_data = int(np.sum(w > 0))

    def crit(ev, zz):
        r, J, npr = system(ev, zz)
        return criteria(J, r, n_data, npr)

    progress = _log.Progress(max_iter, bar, hide_at_debug=True) if bar else None

    def done(conv, msg, by, it, c0, c1, cr):
        if progress is not None:
            progress.close()
        if say:
            say(f"  [{name}] {msg}")
        return Outcome(z, cur, c1, c0, it, n_eval, conv, msg, by, cr, time.perf_counter() - t0)

    def crit_text(cr):
        return (
            f"scaled gradient {cr['scaled_gradient']:.2g} (tol {tol.gradient_sigma}), "
            f"Gauss-Newton step {cr['gn_step_sigma']:.2g} sigma (tol {tol.step_sigma})"
        )

    def meets(cr):
        return cr["scaled_gradient"] <= tol.gradient_sigma and cr["gn_step_sigma"] <= tol.step_sigma

    reason = why_bad(cur)
    if reason is not None:
        c = cost_of(cur, z) if np.all(np.isfinite(cur.e)) else math.inf
        return done(False, f"at the start point: {reason}", "failure", 0, c, c, {})
    cost = cost_of(cur, z)
    cost0 = cost
    if z.size == 0:
        return done(True, "no free parameters", "criteria", 0, cost, cost, {})
    cr = crit(cur, z)
    if say:
        say(f"  [{name}] iter   0  cost {cost:.6e}  {crit_text(cr)}")
    if meets(cr):
        return done(
            True, f"converged at the start point ({crit_text(cr)})", "criteria", 0, cost, cost, cr
        )
    cap = np.broadcast_to(np.asarray(step_cap, dtype=float), z.shape)
    lam, nu = tol.lambda0, 2.0
    stalls = 0
    for it in range(1, max_iter + 1):
        r, J, _ = system(cur, z)
        g = J.T @ r
        A = J.T @ J
        d = np.diag(A).copy()
        d = np.maximum(d, tol.damping_floor * max(float(d.max()), 1e-300))
        while True:
            try:
                delta = np.linalg.solve(A + lam * np.diag(d), -g)
            except np.linalg.LinAlgError:
                delta = np.linalg.lstsq(A + lam * np.diag(d), -g, rcond=None)[0]
            if cap_mode == "clip":
                delta = np.clip(delta, -cap, cap)
            else:
                over = float(np.max(np.abs(delta) / cap))
                if over > 1.0:
                    delta = delta / over
            z_try = z + delta
            if project is not None:
                z_try = project(z_try)
                delta = z_try - z
            pred = -(g @ delta + 0.5 * delta @ A @ delta)
            trial = fun(z_try)
            n_eval += 1
            reason = why_bad(trial)
            cost_try = cost_of(trial, z_try) if reason is None else math.inf
            rho = (cost - cost_try) / pred if pred > 0 else -math.inf
            if say:
                say(
                    f"  [{name}] iter {it:3d}  cost {min(cost_try, 9.99e99):.6e}  "
                    f"step {float(np.linalg.norm(delta)):.3e}  lambda {lam:.2e}  rho {rho:+.2f}"
                    + ("" if reason is None else f"  ({reason})")
                )
            if rho > 1e-4:
                reduction = cost - cost_try
                z, cur, cost = z_try, trial, cost_try
                if progress is not None:
                    progress.note = f"cost {cost:.4e}"
                    progress.update(1)
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                break
            lam *= nu
            nu *= 2.0
            if lam > tol.lambda_max:
                cr = crit(cur, z)
                if meets(cr):
                    return done(
                        True, f"converged ({crit_text(cr)})", "criteria", it, cost0, cost, cr
                    )
                msg = f"no decrease at lambda {lam:.1e}" + (
                    "" if reason is None else f" ({reason})"
                )
                by = "no decrease"
                if branch is not None and reason is None and branch(trial) != branch(cur):
                    by = "branch boundary"
                    msg += " (the last trial step crosses onto another branch)"
                if strict or pred > 10.0 * tol.ftol * cost:
                    msg += f"; not converged: {crit_text(cr)}"
                    return done(False, msg, by, it, cost0, cost, cr)
                return done(True, msg + " (nothing left to gain)", by, it, cost0, cost, cr)
        cr = crit(cur, z)
        stalls = stalls + 1 if reduction <= tol.ftol * cost else 0
        if meets(cr):
            return done(True, f"converged ({crit_text(cr)})", "criteria", it, cost0, cost, cr)
        if not strict and stalls:
            return done(True, "stopped (cost reduction < ftol)", "stall", it, cost0, cost, cr)
        if strict and stalls >= tol.stall_iters:
            msg = (
                f"stalled: {stalls} steps in a row gained < {tol.ftol:g} x cost; not converged: "
                + crit_text(cr)
            )
            return done(False, msg, "stall", it, cost0, cost, cr)
    cr = crit(cur, z)
    msg = f"max iterations ({max_iter}) reached; " + crit_text(cr)
    return done(False, msg, "max iterations", max_iter, cost0, cost, cr)
