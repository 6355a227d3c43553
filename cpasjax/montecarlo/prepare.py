"""Run setup shared by montecarlo and window-tune: flight, dispersions, manifest, fingerprint."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path
from typing import Any

import diffrax
import jax
import numpy as np

from .. import __version__, api
from ..errors import DataError
from ..io.inputs import check_flight_model, read_json_file, short
from ..provenance import flight_inputs, provenance
from .common import DEFAULT_LANES, GRID_RATE_HZ, LATERAL_VARS, RUN_FORMAT, TRAJECTORY_CASES
from .dispersions import Dispersions, check_dispersion_bounds, load_dispersions
from .draws import build_batch, draw_inputs, nominal_values, with_window
from .executors import Executor
from .solve import make_grid, mc_options, options_dict
from .summary import case_record, status_text

# ---------------------------------------------------------------------------------------------
# Run setup shared by montecarlo and window-tune
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Setup:
    """Everything a Monte Carlo or window-tune run fixes before it solves (made by :func:`setup`).

    ``flight``: the :class:`~cpasjax.io.flight.Flight`; ``ref``: the reference dict; ``disp``: the
    dispersions; ``base_params`` / ``base_cond``: the flight's nominal Params and Conditions;
    ``nominal``: nominal value of every variable (:func:`nominal_values`); ``options``: the
    SimOptions; ``grid_spec``: output grid (start s t-RC, end s t-RC, rate Hz); ``lanes``: the
    compiled vmap width; ``seed``: the seed of the draws.
    """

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
        """The task of :func:`solve_chunk` for the cases ``case_index`` (n,).

        Arguments:
            case_index: case indices, (n,).
            p: Params leaves, name -> (n,) numpy arrays (:func:`build_batch`).
            c: Conditions leaves, name -> (n, ...) numpy arrays.
            keep: (n,) bool, the cases whose pitch / rate histories are kept (default none).

        Returns:
            dict: ``configuration``, ``options`` (the SimOptions as sorted (name, value)
            items), ``grid`` (:attr:`grid_spec`), ``lanes``, ``case_index`` ((n,) int64),
            ``params``, ``conditions`` and ``keep_trajectory``.
        """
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
        """The task of dispersed cases: their draws (:func:`draw_inputs`) in a batch.

        Arguments:
            case_index: case indices, (n,).
            anchor_s: first motion the aircraft-rate profile is anchored at, s t-RC.
            window: logic window (pitch box deg, rate box deg/s, window s after ramp clear) as
                :meth:`Window.as_tuple` gives it; None: the flight's.

        Returns:
            The task (:meth:`task`; histories kept for the cases below
            :data:`TRAJECTORY_CASES`) with the drawn inputs under ``"inputs"``.
        """
        idx = np.asarray(case_index, dtype=np.int64)
        inputs = draw_inputs(self.disp, self.seed, idx, self.nominal)
        p, c = build_batch(self.base_params, self.base_cond, inputs, idx.size, anchor_s, self.ref)
        if window is not None:
            c = with_window(c, *window)
        task = self.task(idx, p, c, idx < TRAJECTORY_CASES)
        task["inputs"] = inputs
        return task

    def nominal_task(self, anchor_s) -> dict:
        """The task of the undispersed nominal case (case index -1, history kept), the aircraft-rate
        profile anchored at first motion ``anchor_s`` (s, t-RC).

        Arguments:
            anchor_s: first motion the aircraft-rate profile is anchored at, s t-RC.

        Returns:
            The task (:meth:`task`) of one case, the flight's logic window.
        """
        p, c = build_batch(self.base_params, self.base_cond, {}, 1, anchor_s, self.ref)
        return self.task(np.array([-1]), p, c, np.array([True]))


def run_provenance(s: Setup) -> dict:
    """The provenance block of a Monte Carlo / window-tune output: the flight folder's files and
    a dispersion file (when one was given) hashed.

    Arguments:
        s: the run's :class:`Setup`.

    Returns:
        dict (:func:`cpasjax.provenance.provenance`).
    """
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
    dof=3,
) -> Setup:
    """Set up a Monte Carlo or window-tune run of one flight.

    Reads the flight and the dispersions (ranges for the flight's altitude), checks that the model
    takes the flight and that every dispersed value stays within its bounds, and fixes the nominal
    parameters and conditions, the simulator options and the output grid (``rate_hz`` from just
    before the nominal inflation start to 7 s t-RC, :func:`make_grid`).

    Arguments:
        flight_dir: flight folder or :class:`~cpasjax.io.flight.Flight`.
        dispersions: dispersion file path, a :class:`Dispersions`, or None (the package's).
        seed: seed of the draws.
        line: line model ("auto", "lumped" or "massless").
        lanes: compiled vmap width (>= 1).
        rate_hz: output grid rate, Hz.
        options: SimOptions (default :func:`mc_options` of ``line`` and ``dof``).
        dof: body model, 3 planar or 6 (:class:`~cpasjax.model.simulate.SimOptions`); ignored
            where ``options`` is given (its own ``dof``).

    Returns:
        The :class:`Setup`.

    Raises:
        DataError: ``lanes`` < 1, a bad flight folder or dispersion file, a dispersed value out
            of bounds, an out-of-plane dispersion (:data:`LATERAL_VARS`) with the planar model,
            or mass properties the model cannot represent
            (:func:`cpasjax.io.inputs.check_flight_model`).
        ValueError: an unknown line model.
        FileNotFoundError, NotADirectoryError: no flight folder at ``flight_dir``
            (:func:`cpasjax.api.as_flight`).
    """

    fl = api.as_flight(flight_dir)
    line = api.resolve_line(line, fl.configuration)
    ref = api.reference()
    alt = fl.table1.altitude_ft
    disp = (
        dispersions if isinstance(dispersions, Dispersions) else load_dispersions(dispersions, alt)
    )
    if lanes < 1:
        raise DataError("--lanes", None, f"{lanes}", "a positive integer")

    options = options or mc_options(line, dof=dof)
    lateral = [v.name for v in disp.variables if v.name in LATERAL_VARS]
    if options.dof == 3 and lateral:
        raise DataError(
            disp.source,
            f"variables.{lateral[0]}",
            "an out-of-plane dispersion, which the planar model (dof 3) cannot represent",
            "--dof 6 (the 6-DOF model), or a dispersion file without " + ", ".join(LATERAL_VARS),
        )
    check_flight_model(fl)
    p0 = api.nominal_params_for(fl)
    # planar conditions in either dof: every case's pitch rate is the reference profile
    # re-anchored at its first motion, and a flight's measured roll / yaw rate tables would not
    # follow it (lateral inputs come from the dispersions)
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
        options=options,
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
    (a run can be extended), workers, address, progress output.

    Arguments:
        s: the run's :class:`Setup`.
        batch: cases per chunk.

    Returns:
        JSON-ready dict: ``flight`` (test id), ``flight_meta_sha256`` (first 16 hex digits of
        the SHA-256 of the flight's meta.json), ``configuration``, ``dispersions`` (the
        dispersion document), ``seed``, ``sim_options``, ``grid``, ``lanes``, ``batch``,
        ``trajectory_cases`` and ``versions`` (cpasjax, jax, diffrax).
    """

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
    (DataError naming the file otherwise: a damaged or foreign file is never overwritten).

    Arguments:
        path: the run.json file.

    Returns:
        The manifest dict as on disk (a run writes ``format``, ``fingerprint``, ``arguments``,
        ``anchor_first_motion_s``, ``nominal_case``, ``n_cases`` and ``provenance``).

    Raises:
        DataError: the file cannot be read or is not JSON, is not an object, has another
            ``format``, or its ``arguments`` / ``nominal_case`` is not an object or its
            ``anchor_first_motion_s`` not a finite number.
    """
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
    """Run fingerprint: the first 16 hex digits of the SHA-256 of ``args`` (:func:`run_arguments`)
    as JSON with sorted keys.

    Arguments:
        args: the run's arguments (:func:`run_arguments`; JSON-serialisable).

    Returns:
        str of 16 lowercase hex digits.
    """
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
