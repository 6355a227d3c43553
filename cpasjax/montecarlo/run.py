"""The Monte Carlo run: chunks over an executor, resumable, then cases.csv, summary.json, plots."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import log as _log
from ..errors import DataError
from ..io.atomic import atomic_write_json, atomic_write_text
from ..io.inputs import check_out_dir
from .common import DEFAULT_BATCH, DEFAULT_LANES, OK, RUN_FORMAT, ChunksFailed, log
from .executors import Executor, make_executor
from .plots import plot_montecarlo
from .prepare import (
    _anchor_time,
    _diff_keys,
    fingerprint_of,
    read_run_manifest,
    run_arguments,
    run_provenance,
    setup,
)
from .store import chunk_path, read_chunk, write_npz_atomic
from .summary import case_columns, columns_csv, merge_chunks, outcomes, summarize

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
    dof: int = 3,
) -> dict:
    """Run (or resume) a Monte Carlo; returns the summary. See the module docstring.
    ``progress_bar``: a bar over the chunks on a terminal's stderr (the CLI's), in place of the
    per-chunk lines. ``dof``: the body model, 3 planar or 6 (the out-of-plane dispersions and
    the lateral hand-over outputs need 6); a given ``options`` carries its own.

    Writes ``out_dir/run.json`` (the manifest), ``chunks/chunk_NNNNN.npz`` (one per ``batch``
    cases; those already there for this run are reused), ``cases.csv``, ``summary.json``,
    ``timing.json`` and, with ``plots``, ``plots/`` (:func:`plot_montecarlo`).

    Arguments:
        flight_dir: flight folder or :class:`~cpasjax.io.flight.Flight`.
        out_dir: output folder (created if missing; a previous run of the same arguments there
            is resumed or extended).
        n: number of dispersed cases (case indices 0 to n - 1), >= 1.
        seed: seed of the draws.
        dispersions: dispersion file path, a :class:`Dispersions`, or None (the package's).
        line: line model ("auto", "lumped" or "massless").
        batch: cases per chunk (one task, one chunk file), >= 1.
        lanes: compiled vmap width (part of the fingerprint: results are bit-identical only
            for equal lanes).
        workers, address, backend: the executor (:func:`make_executor`).
        options: SimOptions (default :func:`mc_options` of ``line`` and ``dof``).
        plots: write the plots.
        progress: called with each progress message (default :func:`log`: stderr).
        progress_bar: a bar over the chunks on a terminal's stderr in place of the per-chunk
            lines.
        dof: body model, 3 planar or 6; ignored where ``options`` is given.

    Returns:
        The summary dict written to summary.json: the run's flight, configuration, n_cases,
        seed, line, dof, lanes, fingerprint, dispersions, aircraft-rate anchor and logic window,
        the statistics of :func:`summarize`, the nominal case (:func:`case_record`) and the
        provenance.

    Raises:
        DataError: ``n`` or ``batch`` < 1, an unusable ``out_dir``, no Ray where it is needed
            (:func:`make_executor`), a bad set-up (:func:`setup`), a run.json in ``out_dir``
            that is damaged, foreign or of other arguments, ``n`` fewer than that run's cases,
            a chunk file of another run, or a nominal case without first motion.
        ValueError: an unknown line model.
        FileNotFoundError, NotADirectoryError: no flight folder at ``flight_dir``.
        ChunksFailed: some chunks raised (the completed ones are kept; rerunning resumes).
    """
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
            dof=dof,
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
    dof: int = 3,
) -> dict:

    out = Path(out_dir)
    s = setup(flight_dir, dispersions, seed=seed, line=line, lanes=lanes, options=options, dof=dof)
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
        f"{line} lines, {s.options.dof}-DOF, {n_chunks} chunks of {batch} ({len(chunks)} on "
        f"disk, {len(todo)} to run), {lanes} lanes, "
        f"{executor.kind} x{workers if not address else '?'}"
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
        "dof": s.options.dof,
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
