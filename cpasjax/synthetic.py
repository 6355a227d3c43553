"""Synthetic flights made with a model finer than the fitting one (the way reality differs).

The coverage study (fits/coverage.py) and the close-the-loop tests on unseen flights
(tests/test_close_loop_unseen.py, fits/close_loop_unseen.py) judge a fit by whether it recovers
parameters and effects it was not told about, on data from a model that is *not* the fitting
model: every line with twice its lumped masses, ramp contact stiffness x0.5 and damping x2, the
lumped-line simulator at tolerances 1e-9 (deck phase 1e-10), plus the white sensor noise of
meta.json. Undeclared effects enter as a :class:`cpasjax.model.effects.Effects` pytree.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

from . import api, fit
from .config import Params
from .model.effects import Effects
from .params import TABLE2_KEYS

__all__ = [
    "FINER_MODEL",
    "FINER_TOLERANCES",
    "UNSEEN_CASES",
    "FinerModel",
    "UnseenCase",
    "table2_truth",
]

FINER_MODEL = {
    "line_nodes_factor": 2,
    "contact_stiffness_factor": 0.5,
    "contact_damping_factor": 2.0,
}
"""How the truth model differs from the declared one (:func:`cpasjax.variant_system`)."""
FINER_TOLERANCES = {"rtol": 1e-9, "atol": 1e-9, "deck_rtol": 1e-10}


def table2_truth(flight) -> Params:
    """A flight's nominal parameters with its own Table 2 aero row (the truth of the unseen-flight
    table).

    Arguments:
        flight: the :class:`~cpasjax.io.flight.Flight` (its ``test_id`` must be a test of the
            reference file).

    Returns:
        The :class:`~cpasjax.config.Params` of :func:`cpasjax.api.nominal_params_for` with the
        parameters of :data:`cpasjax.params.TABLE2_KEYS` that the test's row gives set to them.
    """
    row = api.reference()["tests"][flight.test_id]
    nom = api.nominal_params_for(flight)
    return nom.replace(**{k: float(row[key]) for k, key in TABLE2_KEYS.items() if key in row})


class FinerModel:
    """The finer truth model, one compiled simulator per configuration (built on first use)."""

    def __init__(self, model: dict | None = None, tolerances: dict | None = None):
        self.model = dict(FINER_MODEL if model is None else model)
        self.tolerances = dict(FINER_TOLERANCES if tolerances is None else tolerances)
        self.system = api.variant_system(**self.model)
        self._sims: dict[str, Any] = {}

    def simulator(self, configuration: str):
        """The finer model's lumped-line simulator of one configuration (max_steps 400,000, this
        model's ``tolerances``), built on first use and cached.

        Arguments:
            configuration: "standard" or "backstop_reposition".

        Returns:
            The :class:`cpasjax.model.simulate.Simulator` (the same object on every later call).
        """
        if configuration not in self._sims:
            opts = api.sim_options("lumped", max_steps=400_000, **self.tolerances)
            self._sims[configuration] = api.Simulator(self.system, configuration, opts)
        return self._sims[configuration]

    def simulate(self, target: fit.Target, truth: Params, effects: Effects | None = None):
        """(Solution, fit.Evaluation without residual) of ``truth`` on ``target``'s grid.

        Arguments:
            target: the fit target whose configuration, conditions and frame times are used.
            truth: the parameters to simulate.
            effects: None (the declared model) or the undeclared effects to add.

        Returns:
            (sol, ev): the simulator's Solution and a ``fit.Evaluation`` with ``e`` and ``jac``
            None, ``channels`` (C, N) in ``target.channels`` order, ``valid`` (N,), ``events``
            (E,) s t-RC in ``fit.EVENTS`` order, ``status`` and ``steps`` (ints).
        """
        sim = self.simulator(target.configuration)
        sol = jax.block_until_ready(sim(truth, target.conditions, target.t_s, effects=effects))
        channels = np.stack([np.asarray(sol.channels[c], dtype=float) for c in target.channels])
        events = np.array([float(sol.events[k]) for k in fit.EVENTS])
        return sol, fit.Evaluation(
            e=None,
            jac=None,
            channels=channels,
            valid=np.asarray(sol.valid),
            events=events,
            status=int(sol.status),
            steps=int(sol.steps),
        )

    def flight(
        self,
        target: fit.Target,
        truth: Params,
        effects: Effects | None = None,
        *,
        seed: int = 0,
        test_id: str | None = None,
    ) -> fit.Target:
        """A synthetic flight: the finer model's output at ``truth`` (and ``effects``) plus the
        sensor noise of ``target``'s meta.json sigmas. Raises ValueError naming the solver
        status when the truth simulation fails.

        Arguments:
            target: the template fit target (grid, conditions, sigmas, what is present).
            truth: the parameters to simulate.
            effects: None (the declared model) or the undeclared effects to add.
            seed: seed of the noise draw (default 0).
            test_id: the new target's ``test_id`` (default: the template's).

        Returns:
            The synthetic ``fit.Target`` (:func:`cpasjax.fit.target_from_evaluation`; the line-load
            sigmas re-derived from the simulated load).

        Raises:
            ValueError: the truth simulation's status is not 0.
        """
        sol, ev = self.simulate(target, truth, effects)
        if int(sol.status) != 0:
            raise ValueError(f"truth simulation failed: {sol.status_message()}")
        out = fit.target_from_evaluation(target, ev, seed=seed)
        return out if test_id is None else dataclasses.replace(out, test_id=test_id)


@dataclasses.dataclass(frozen=True)
class UnseenCase:
    """A synthetic flight for the close-the-loop test on flights the fitting model has not seen:
    the undeclared effect (Effects field -> value; empty = a control flight), and the verdict a
    correct close-the-loop gives ("none", a library effect's name, or "unattributed")."""

    effects: dict
    expect: str
    note: str = ""

    def effects_pytree(self) -> Effects:
        """The case's undeclared effect as an :class:`Effects` pytree: the given fields as float
        arrays, the others at their defaults (zero amplitudes; a control case: the declared
        model).

        Returns:
            The :class:`~cpasjax.model.effects.Effects`.
        """
        return Effects(**{k: np.asarray(v, dtype=float) for k, v in self.effects.items()})


#: The table of issue 14: a control flight, each library effect at two sizes with a time profile
#: other than the library default where it has one, and one effect outside the library.
#: Sizes as found in the shipped flights (CDT39's tip-off moment ~3.4e4 lbf ft) or sized so that
#: the declared model's best fit misses the pitch rate by well above the 0.3 deg/s noise.
UNSEEN_CASES: dict[str, UnseenCase] = {
    "control": UnseenCase({}, "none", "the declared model only"),
    "tipoff_moment": UnseenCase(
        {"tipoff_moment_lbf_ft": 4.0e4, "tipoff_center_s": -0.05, "tipoff_width_s": 0.12},
        "tipoff_moment",
        "narrower than the library's a-priori 0.2 s, centred before ramp clear",
    ),
    "tipoff_moment_small": UnseenCase(
        {"tipoff_moment_lbf_ft": 2.0e4, "tipoff_center_s": 0.05, "tipoff_width_s": 0.3},
        "tipoff_moment",
        "half the size, wider",
    ),
    "chute_axial_force": UnseenCase(
        {"chute_axial_force_lbf": 4000.0, "chute_axial_center_s": 1.2, "chute_axial_width_s": 0.25},
        "chute_axial_force",
        "narrower (0.25 s) than the library's 0.4 s",
    ),
    "chute_axial_force_small": UnseenCase(
        {"chute_axial_force_lbf": 2000.0, "chute_axial_center_s": 1.8, "chute_axial_width_s": 0.6},
        "chute_axial_force",
        "half the size, wider (0.6 s)",
    ),
    "chute_downdraft": UnseenCase({"chute_downdraft_lbf": 2000.0}, "chute_downdraft"),
    "chute_downdraft_small": UnseenCase({"chute_downdraft_lbf": 1000.0}, "chute_downdraft"),
    "line_of_action_offset": UnseenCase({"line_offset_in": [0.0, 6.0]}, "line_of_action_offset"),
    "line_of_action_offset_small": UnseenCase(
        {"line_offset_in": [2.0, 3.0]}, "line_of_action_offset"
    ),
    "cg_offset": UnseenCase({"cg_offset_in": [0.0, 2.0]}, "cg_offset"),
    "cg_offset_small": UnseenCase({"cg_offset_in": [1.0, 1.0]}, "cg_offset"),
    "rate_gyro_bias": UnseenCase({"rate_gyro_bias_dps": 1.0}, "rate_gyro_bias"),
    "rate_gyro_bias_small": UnseenCase({"rate_gyro_bias_dps": 0.4}, "rate_gyro_bias"),
    "rate_gyro_lag": UnseenCase({"rate_gyro_lag_s": 0.06}, "rate_gyro_lag"),
    "rate_gyro_lag_small": UnseenCase({"rate_gyro_lag_s": 0.03}, "rate_gyro_lag"),
    "gust": UnseenCase(
        {"gust_vz_fps": 30.0, "gust_center_s": 1.5, "gust_width_s": 0.4},
        "unattributed",
        "a vertical gust pulse: outside the library",
    ),
}
