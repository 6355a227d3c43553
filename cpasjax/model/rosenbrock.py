"""A linearly implicit (Rosenbrock) solver for the stiff contact and line modes (a diffrax solver).

The declared model's penalty contacts (k = 1e6 lbf/in) ring at ~3,500 rad/s with ~2 % damping and
the lumped lines at ~1,200 rad/s: an explicit method must keep h |lambda| inside its stability
region (Tsit5: ~0.4-0.7 ms steps through the deck roll, docs/performance.md), whatever the
accuracy asked for. A Rosenbrock method solves one linear system with W = I / (h gamma) - J per
stage instead, is L-stable, and its stiffly accurate error estimate does not see the stiff modes,
so the step follows the accuracy of the motion that matters. Measured on the declared model
(docs/performance.md): 3-4x fewer steps than Tsit5, each ~3x dearer on CPU (Jacobian and LU),
and 5x slower under forward-mode differentiation (second derivatives): an option, not the
default.

:class:`Rodas4` is Hairer & Wanner's RODAS (order 4, embedded order 3, six stages, stiffly
accurate, L-stable; "Solving ODEs II", Sec. IV.7, coefficients of their Fortran code ``rodas.f``)
with its order-3 dense output. The Jacobian df/dy and the time derivative df/dt come from one
``jax.linearize`` of the right-hand side at the step's start, vectorised over the n + 1 unit
tangents; the linear systems share one LU factorisation. Everything is traced (no Python loop,
no host call), so the solver runs under ``jit``, ``vmap`` and forward-mode differentiation like
diffrax's own; the state may be any pytree of float arrays (it is flattened for the algebra).
"""

from __future__ import annotations

from typing import ClassVar

import diffrax
import jax
import jax.flatten_util
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

__all__ = ["Rodas4", "RodasInterpolation"]

# Hairer & Wanner's RODAS coefficients (transformed form, ``rodas.f`` SUBROUTINE RODAS4 / CDRPAR)
_GAMMA = 0.25
_A = np.array(
    [
        [0.0, 0.0, 0.0, 0.0],
        [1.544, 0.0, 0.0, 0.0],
        [0.9466785280815826, 0.2557011698983284, 0.0, 0.0],
        [3.314825187068521, 2.896124015972201, 0.9986419139977817, 0.0],
        [1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895],
    ]
)
_C = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0],
        [-5.6688, 0.0, 0.0, 0.0, 0.0],
        [-2.430093356833875, -0.2063599157091915, 0.0, 0.0, 0.0],
        [-0.1073529058151375, -9.594562251023355, -20.47028614809616, 0.0, 0.0],
        [7.496443313967647, -10.24680431464352, -33.99990352819905, 11.7089089320616, 0.0],
        [8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136,
         -6.058818238834054],
    ]
)  # fmt: skip
_CT = np.array([0.0, 0.386, 0.21, 0.63, 1.0, 1.0])  # stage times / h
_D = np.array([0.25, -0.1043, 0.1035, -0.0362, 0.0, 0.0])  # df/dt weights of the stages
# dense output: u(s) = (1 - s) y0 + s (y1 + (1 - s) (K1 + s K2)), K = H @ k[:5]
_H = np.array(
    [
        [10.12623508344586, -7.487995877610167, -34.80091861555747, -7.992771707568823,
         1.025137723295662],
        [-0.6762803392801253, 6.087714651680015, 16.43084320892478, 24.76722511418386,
         -6.594389125716872],
    ]
)  # fmt: skip


class RodasInterpolation(diffrax.AbstractLocalInterpolation):
    """Rodas4's continuous extension on one step (order 3), for ``SaveAt(ts=...)`` and events."""

    t0: jax.Array
    t1: jax.Array
    y0: object  # state pytree at t0
    y1: object  # state pytree at t1
    k_dense: object  # state pytree, each leaf with a leading axis of 2: the two corrections

    def evaluate(self, t0, t1=None, left=True):
        """The dense-output state at ``t0``, or its increment from ``t0`` to ``t1``.

        Arguments:
            t0: time inside the step [self.t0, self.t1] (the ODE's time unit).
            t1: None, or a second time: the increment y(t1) - y(t0) is returned.
            left: ignored (the interpolant is continuous inside the step).

        Returns:
            A state pytree like ``y0``.
        """
        del left
        if t1 is not None:
            return jax.tree_util.tree_map(lambda a, b: a - b, self.evaluate(t1), self.evaluate(t0))
        s = (t0 - self.t0) / jnp.where(self.t1 == self.t0, 1.0, self.t1 - self.t0)
        return jax.tree_util.tree_map(
            lambda y0, y1, k: (1 - s) * y0 + s * (y1 + (1 - s) * (k[0] + s * k[1])),
            self.y0,
            self.y1,
            self.k_dense,
        )


class Rodas4(diffrax.AbstractAdaptiveSolver):
    """Hairer & Wanner's RODAS: Rosenbrock, order 4(3), L-stable, stiffly accurate.

    Six right-hand-side evaluations, one Jacobian (n + 1 forward-mode tangents of one
    linearisation) and one LU factorisation of the n x n iteration matrix per step; the
    error estimate is the last stage (order 3). For an ``ODETerm`` whose state is a pytree of
    float arrays.
    """

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = RodasInterpolation

    def order(self, terms):
        """The method's order: 4 (its error estimate is the embedded order 3).

        Arguments:
            terms: ignored.
        """
        del terms
        return 4

    def init(self, terms, t0, t1, y0, args):
        """The solver state: None (nothing is carried between steps).

        Arguments:
            terms, t0, t1, y0, args: ignored.
        """
        del terms, t0, t1, y0, args
        return None

    def func(self, terms, t0, y0, args):
        """The vector field of ``terms`` at (``t0``, ``y0``) (diffrax uses it, e.g., to choose the
        initial step size).

        Arguments:
            terms: the ``ODETerm``.
            t0: time.
            y0: state pytree.
            args: the vector field's extra arguments.
        """
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        """One RODAS step from ``t0`` to ``t1``: the six stages with one Jacobian and one LU.

        Arguments:
            terms: the ``ODETerm``.
            t0, t1: the step's start and end times.
            y0: the state pytree at ``t0`` (float leaves; flattened for the algebra).
            args: the vector field's extra arguments.
            solver_state, made_jump: ignored (no state between steps; the Jacobian is fresh).

        Returns:
            (y1, y_error, dense_info, None, diffrax.RESULTS.successful): the state at ``t1``,
            the embedded error estimate (the last stage), the :class:`RodasInterpolation`
            fields ``y0``, ``y1``, ``k_dense``, and no solver state. A non-finite step is not
            flagged here: its non-finite error makes the step-size controller reject it.
        """
        del solver_state, made_jump
        y0_flat, unravel = jax.flatten_util.ravel_pytree(y0)
        dtype = y0_flat.dtype
        h = jnp.asarray(t1 - t0, dtype)

        def f(t, y_flat):
            return jax.flatten_util.ravel_pytree(terms.vf(t, unravel(y_flat), args))[0]

        t0_ = jnp.asarray(t0, dtype)
        f0, lin = jax.linearize(f, t0_, y0_flat)
        n = y0_flat.size
        # columns of df/dy, then df/dt: one vectorised pass over the n + 1 unit tangents
        basis = jnp.eye(n + 1, dtype=dtype)
        cols = jax.vmap(lambda e: lin(e[n], e[:n]))(basis)  # (n + 1, n)
        jac = cols[:n].T
        dfdt = cols[n]
        w = jnp.eye(n, dtype=dtype) / (h * _GAMMA) - jac
        # six stage solves with one matrix: the explicit inverse (one LU, n right-hand sides)
        # turns each into a matrix-vector product, cheaper on CPU than six triangular pairs
        w_inv = jsl.lu_solve(jsl.lu_factor(w), jnp.eye(n, dtype=dtype))

        ks = []
        u = y0_flat
        for i in range(6):
            if i == 0:
                fi = f0
            else:
                if i < 5:
                    u = y0_flat + sum(_A[i, j] * ks[j] for j in range(i))
                else:
                    u = u + ks[4]
                fi = f(t0_ + _CT[i] * h, u)
            rhs = fi + sum((_C[i, j] / h) * ks[j] for j in range(i))
            if _D[i] != 0.0:
                rhs = rhs + (h * _D[i]) * dfdt
            ks.append(w_inv @ rhs)
        y1_flat = u + ks[5]
        y_err = ks[5]
        k_stack = jnp.stack(ks[:5])
        k_dense = jnp.asarray(_H) @ k_stack
        y1 = unravel(y1_flat)
        k_tree = jax.tree_util.tree_map(
            lambda a, b: jnp.stack([a, b]), unravel(k_dense[0]), unravel(k_dense[1])
        )
        dense_info = dict(y0=y0, y1=y1, k_dense=k_tree)
        # a non-finite step has a non-finite error: the controller rejects it (as for Tsit5)
        return y1, unravel(y_err), dense_info, None, diffrax.RESULTS.successful
