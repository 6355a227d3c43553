"""The case table and the summary: outcomes, hand-over classes, percentiles, CSV."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from ..inference.stats import wilson_interval
from ..io.outputs import EVENT_NAMES  # one definition (events.json's order)
from ..io.tables import csv_text
from ..model.simulate import STATUS
from .common import (
    HANDOVER_CLASSES,
    LATERAL_OUTPUT_NAMES,
    NON_FINITE_OUTPUT,
    OK,
    OUTPUT_NAMES,
    WINDOW_NOT_ENTERED,
)

# ---------------------------------------------------------------------------------------------
# Case table and summary
# ---------------------------------------------------------------------------------------------


def status_text(code: int) -> str:
    """Text of a solver status code (:data:`cpasjax.model.simulate.STATUS`), else
    "unknown status N".

    Arguments:
        code: the solver status code (an integer; 0 ok).

    Returns:
        The text, str.
    """

    return STATUS.get(int(code), f"unknown status {int(code)}")


def handover_classes(alpha_deg: np.ndarray) -> np.ndarray:
    """Vectorised ``model.simulate.handover_class`` ('n/a' where alpha is not finite).

    Arguments:
        alpha_deg: hand-over capsule angle of attack, deg, any shape (its magnitude is used).

    Returns:
        object array of the shape of ``alpha_deg``: "apex_forward" (|alpha| < 90),
        "heat_shield_forward" (90 to 150), "over_rotating" (> 150) or "n/a".
    """
    a = np.abs(np.asarray(alpha_deg, dtype=float))
    out = np.where(
        a < 90.0,
        HANDOVER_CLASSES[0],
        np.where(a <= 150.0, HANDOVER_CLASSES[1], HANDOVER_CLASSES[2]),
    )
    return np.where(np.isfinite(a), out, "n/a").astype(object)


def outcomes(res: dict) -> np.ndarray:
    """Per case: 'ok', WINDOW_NOT_ENTERED, NON_FINITE_OUTPUT or the solver STATUS text.

    In this order: a solver status other than 0 gives its text; a non-finite ramp clear,
    physical separation, hand-over alpha, min pitch or max rate :data:`NON_FINITE_OUTPUT`; a
    window never entered :data:`WINDOW_NOT_ENTERED`; else :data:`OK`.

    Arguments:
        res: case results (:func:`solve_chunk` or :func:`merge_chunks`), with ``status``,
            ``window_entered``, ``ev_ramp_clear_s``, ``ev_physical_separation_s``,
            ``out_handover_alpha_deg``, ``out_min_pitch_deg`` and ``out_max_q_dps`` (n,).

    Returns:
        (n,) object array of str.
    """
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
    """One case as a flat dict (events relative to the simulated ramp clear).

    Arguments:
        res: case results (:func:`solve_chunk` or :func:`merge_chunks`).
        i: the case's row in ``res``.

    Returns:
        dict (JSON-ready: non-finite floats as None): ``case``, ``outcome`` (:func:`outcomes`),
        ``status`` (text), the events of :data:`cpasjax.io.outputs.EVENT_NAMES` in s from the
        simulated ramp clear (the ramp clear itself as ``ramp_clear_flight_t_rc_s``, s t-RC),
        ``window_entered``, the outputs (:data:`OUTPUT_NAMES` and those of
        :func:`lateral_outputs`), ``handover_class`` and ``solver_steps``.
    """
    rc = float(res["ev_ramp_clear_s"][i])
    rec: dict[str, Any] = {"case": int(res["case_index"][i])}
    rec["outcome"] = str(outcomes(res)[i])
    rec["status"] = status_text(int(res["status"][i]))
    for k in EVENT_NAMES:
        v = float(res["ev_" + k][i])
        rec[k] = rc if k == "ramp_clear_s" else v - rc
    rec["ramp_clear_flight_t_rc_s"] = rec.pop("ramp_clear_s")
    rec["window_entered"] = bool(res["window_entered"][i])
    for k in OUTPUT_NAMES + lateral_outputs(res):
        rec[k] = float(res["out_" + k][i])
    rec["handover_class"] = str(handover_classes(res["out_handover_alpha_deg"][i : i + 1])[0])
    rec["solver_steps"] = int(res["steps"][i])
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in rec.items()
    }


def lateral_outputs(res: dict) -> tuple[str, ...]:
    """The 6-DOF hand-over outputs (:data:`LATERAL_OUTPUT_NAMES`) that ``res`` holds (none for a
    planar run).

    Arguments:
        res: case results (keys ``out_<name>``).

    Returns:
        tuple of the output names (without the ``out_`` prefix), in
        :data:`LATERAL_OUTPUT_NAMES` order.
    """
    return tuple(k for k in LATERAL_OUTPUT_NAMES if "out_" + k in res)


def merge_chunks(chunks: list[dict]) -> dict:
    """Concatenate chunk results (:func:`solve_chunk` dicts) along the case axis, in order.

    The keys are the first chunk's, less the per-chunk ``fingerprint``, ``wall_s`` and ``pid``.

    Arguments:
        chunks: the chunk results (dicts name -> numpy array, at least one), in case order.

    Returns:
        dict name -> the chunks' arrays concatenated along axis 0.
    """
    keys = [k for k in chunks[0] if k not in ("fingerprint", "wall_s", "pid")]
    return {k: np.concatenate([np.atleast_1d(c[k]) for c in chunks]) for k in keys}


def case_columns(res: dict, input_names: Iterable[str]) -> dict[str, np.ndarray]:
    """Columns of cases.csv: inputs, events (s from the simulated ramp clear), outputs (a 6-DOF
    run's with the hand-over roll, yaw, total angle of attack and lateral miss).

    Arguments:
        res: merged case results (:func:`merge_chunks`) with the drawn inputs as ``in_<name>``.
        input_names: the dispersed variables (their ``in_`` columns), in column order.

    Returns:
        dict column -> (n,) array, in the file's order: ``case``, ``outcome``, ``status``
        (text), the inputs, ``ramp_clear_flight_t_rc_s`` (s t-RC), the other events (s from the
        ramp clear), ``window_entered``, the outputs, ``handover_class`` and ``solver_steps``.
    """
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
    for k in OUTPUT_NAMES + lateral_outputs(res):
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
    return str(v)


def columns_csv(cols: dict[str, np.ndarray]) -> str:
    """CSV text of columns (name -> (n,) array), one row per case.

    Bools as 1 / 0, floats to 10 significant digits (empty where not finite), strings quoted
    where they hold a comma, a quote or a line break (:func:`cpasjax.io.tables.csv_text`).

    Arguments:
        cols: column name -> (n,) array (at least one column), in column order.

    Returns:
        The text: a header line, then n rows, ``\\n`` line ends.
    """
    names = list(cols)
    n = len(next(iter(cols.values())))
    return csv_text(names, ([_fmt(cols[k][i]) for k in names] for i in range(n)))


def percentiles(x) -> dict | None:
    """Statistics of the finite values of ``x``, in its unit.

    Arguments:
        x: the values, array-like of any shape (non-finite ones left out).

    Returns:
        dict with n, mean, std, min, p1, p5, p50, p95, p99 and max; None where no value is finite.
    """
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
    Failures (solver status, non-finite output) are counted by reason; neither is averaged in.
    A 6-DOF run adds ``lateral_handover``: the distributions of :data:`LATERAL_OUTPUT_NAMES`.

    Arguments:
        res: merged case results (:func:`merge_chunks`).

    Returns:
        dict (JSON-ready): ``statistics_over``; ``counts`` (cases, successful,
        window_not_entered, completed: solver ok and finite outputs, failed);
        ``outcomes`` and ``failures_by_reason`` (counts by text); ``window_entry_fraction``
        (of the completed cases, of all); ``handover_class_fractions`` (of the successful
        cases) and ``handover_class_fractions_all_cases`` (completed cases of that class over
        all); their Wilson 95 % intervals under ``confidence_intervals_95``; :func:`percentiles`
        of the successful cases' separation command and physical separation (s from ramp
        clear), window-entry pitch (deg) and rate (deg/s), min pitch, max rate, hand-over alpha
        and ``peak_loads_lbf``; ``solver_steps`` (:func:`percentiles` of all cases); and
        ``lateral_handover`` in a 6-DOF run. A fraction or interval over no cases is None.
    """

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

    lateral = {k: percentiles(sel(res["out_" + k])) for k in lateral_outputs(res)}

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
        # 6-DOF runs: hand-over roll, yaw, total angle of attack and lateral miss
        **({"lateral_handover": lateral} if lateral else {}),
    }
