"""Solving a chunk of cases: the jit(vmap) lane solver (runs on the workers; numpy in and out)."""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import api
from ..config import Conditions, Params
from ..exported import cached_jit
from ..io.outputs import EVENT_NAMES  # one definition (events.json's order)
from ..model.simulate import SimOptions
from .common import GRID_END_S, GRID_RATE_HZ, LATERAL_OUTPUT_NAMES, OUTPUT_NAMES

# ---------------------------------------------------------------------------------------------
# Solving (runs on the workers too: everything here takes and returns plain numpy)
# ---------------------------------------------------------------------------------------------


def mc_options(line: str, **kw):
    """Simulator options of the Monte Carlo: the deck phase at the common tolerance (its tight
    default only serves forward sensitivities, which the Monte Carlo does not need).

    Arguments:
        line: line model ("auto", "lumped" or "massless").
        **kw: further :class:`~cpasjax.model.simulate.SimOptions` fields (e.g. ``dof``,
            ``max_steps``), forwarded to :func:`cpasjax.api.sim_options`; ``deck_rtol``
            defaults to 1e-6.

    Returns:
        The :class:`~cpasjax.model.simulate.SimOptions`.

    Raises:
        ValueError: an unknown line model (:func:`cpasjax.api.resolve_line`).
    """

    kw.setdefault("deck_rtol", 1e-6)
    return api.sim_options(line, **kw)


def options_dict(options) -> dict:
    """The fields of a :class:`~cpasjax.model.simulate.SimOptions` as a dict (name -> value).

    Arguments:
        options: the :class:`~cpasjax.model.simulate.SimOptions`.

    Returns:
        dict field name -> value, in declaration order.
    """
    return {f.name: getattr(options, f.name) for f in dataclasses.fields(options)}


def make_grid(t_start_s: float, rate_hz: float = GRID_RATE_HZ, t_end_s: float = GRID_END_S):
    """Output grid of the runs: 100 Hz frames from just before the inflation start to 7 s t-RC
    (min pitch, max rate and peak loads are taken on it).

    Arguments:
        t_start_s: the inflation start, s t-RC.
        rate_hz: frame rate, Hz (default :data:`GRID_RATE_HZ`, 100).
        t_end_s: end of the grid, s t-RC (default :data:`GRID_END_S`, 7).

    Returns:
        numpy array (n,) of times, s t-RC (:func:`cpasjax.api.default_grid`), from the last
        multiple of 1 / ``rate_hz`` at or before ``t_start_s`` - 0.02 s to ``t_end_s``.
    """

    t0 = math.floor((t_start_s - 0.02) * rate_hz) / rate_hz
    return api.default_grid(t0, t_end_s, rate_hz)


def _lanes(sim, ts, P, C):
    """The vmapped per-case function: per-case scalars and the pitch / rate histories."""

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

    return cached_jit(_lanes, name="montecarlo-lanes")


@functools.lru_cache(maxsize=8)
def lane_solver(configuration: str, options_items: tuple, grid_spec: tuple):
    """``jit(vmap(sim))`` of (params, conditions) batches (:func:`_lanes`), one per process and
    (configuration, options, grid); compiled once per lane width, the traced program kept on
    disk (:mod:`cpasjax.exported`).

    Arguments:
        configuration: the flight configuration (``Conditions.configuration``).
        options_items: the SimOptions fields as sorted (name, value) pairs (hashable: the
            task's ``"options"``).
        grid_spec: output grid (start s t-RC, end s t-RC, rate Hz), the arguments of
            :func:`cpasjax.api.default_grid`.

    Returns:
        A function ``(P, C) -> dict`` of Params and Conditions pytrees with a leading lane axis:
        ``events`` (name -> (lanes,) time, s t-RC), ``outputs`` (name -> (lanes,)),
        ``status``, ``window_entered``, ``steps`` (lanes,) and the ``pitch_deg`` / ``q_dps``
        histories (lanes, grid points) on the grid.
    """

    sim = api.make_simulator(configuration, SimOptions(**dict(options_items)))
    ts = jnp.asarray(api.default_grid(*grid_spec), dtype=float)
    return functools.partial(_lanes_jit(), sim, ts)


def _to_pytrees(configuration, p: dict, c: dict, sel):

    P = Params(**{k: jnp.asarray(v[sel]) for k, v in p.items()})
    C = Conditions(**{k: jnp.asarray(v[sel]) for k, v in c.items()}, configuration=configuration)
    return P, C


def solve_chunk(task: dict) -> dict:
    """Solve one chunk (a task). ``task``: configuration, options (items), grid (start, end,
    rate), lanes, case_index, params / conditions (name -> numpy array, leading axis = case),
    keep_trajectory (bool per case). Returns numpy arrays, one row per case.

    The cases are solved in groups of ``lanes``, the last group padded with copies of its last
    case (the padding dropped), so the results do not depend on the chunk size.

    Arguments:
        task: the task dict (:meth:`Setup.task`): ``configuration``; ``options`` (the sorted
            SimOptions items); ``grid`` (start s t-RC, end s t-RC, rate Hz); ``lanes`` (the
            compiled vmap width); ``case_index`` (n,); ``params`` / ``conditions`` (name ->
            numpy array, leading axis = case); ``keep_trajectory`` ((n,) bool, optional:
            default none kept).

    Returns:
        dict of numpy arrays: ``case_index`` (n,) int64; ``ev_<event>`` (n,) s t-RC for each
        of :data:`cpasjax.io.outputs.EVENT_NAMES`; ``out_<output>`` (n,) for each of
        :data:`OUTPUT_NAMES` (and :data:`LATERAL_OUTPUT_NAMES` in a 6-DOF run); ``status``
        (n,) int64 solver status codes; ``window_entered`` (n,) bool; ``steps`` (n,) int64
        solver steps; ``traj_case`` (k,) int64, ``traj_pitch_deg`` (k, grid points) deg and
        ``traj_q_dps`` (k, grid points) deg/s, float32, of the k kept cases; ``wall_s`` (the
        solve's wall time, s) and ``pid`` (the worker's process id), 0-d.
    """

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
    for k in OUTPUT_NAMES + LATERAL_OUTPUT_NAMES:
        if k in out["outputs"]:  # the lateral ones: 6-DOF runs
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
