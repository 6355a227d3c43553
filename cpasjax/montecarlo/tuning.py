"""Separation-window tuning (paper Sec. VI.A)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..inference.stats import wilson_interval
from ..io.atomic import atomic_write_json, atomic_write_text
from ..io.inputs import check_out_dir
from .common import DEFAULT_BATCH, HANDOVER_CLASSES, NON_FINITE_OUTPUT, OK, log
from .draws import build_batch, draw_inputs, with_window
from .executors import make_executor
from .plots import _box, _save, class_scatter
from .prepare import _anchor_time, run_provenance, setup
from .summary import case_columns, columns_csv, handover_classes, merge_chunks, outcomes

# ---------------------------------------------------------------------------------------------
# Window tuning (paper Sec. VI.A)
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Window:
    """A candidate logic window: pitch box (lo, hi) deg, pitch-rate box (lo, hi) deg/s and window
    (open, close) s after ramp clear.
    """

    pitch_box_deg: tuple[float, float]
    rate_box_dps: tuple[float, float]
    window_s: tuple[float, float]

    def as_tuple(self):
        """(pitch_box_deg, rate_box_dps, window_s): the arguments of :func:`with_window`.

        Returns:
            tuple of the three (lo, hi) / (open, close) pairs: deg, deg/s, s after ramp clear.
        """
        return (self.pitch_box_deg, self.rate_box_dps, self.window_s)

    def to_dict(self):
        """The window as a JSON-ready dict of lists.

        Returns:
            dict ``pitch_box_deg``, ``rate_box_dps`` and ``window_s`` -> two-element lists.
        """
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
    dof: int = 3,
) -> dict:
    """Coordinate search over pitch-box shift, rate-box shift and window-open time maximising the
    fraction of heat-shield-forward hand-overs of ``n`` dispersed cases (failed or timed-out cases
    count as not heat-shield-forward). Each coordinate tries ``offsets`` x its step around the
    current best; the steps halve after each round. Ties: higher window-entry fraction, then the
    smaller move from the reference window. ``dof``: the body model (3 planar, 6 the 6-DOF one,
    which the out-of-plane dispersions need).

    A candidate's window-open time is kept within [0, close - 0.25 s]; the close time is the
    reference's. Writes ``out_dir/window_tune.json`` (the result), ``candidates.csv`` (every
    window evaluated), ``cases_before.csv`` / ``cases_after.csv`` (the cases with the reference
    and the chosen windows) and, with ``plots``, ``plots/`` (:func:`plot_window_tune`).
    Nothing is resumable: an exception of any task is raised as it is.

    Arguments:
        flight_dir: flight folder or :class:`~cpasjax.io.flight.Flight`.
        out_dir: output folder (created if missing).
        n: number of dispersed cases (indices 0 to n - 1, the same for every candidate), >= 1.
        seed: seed of the draws.
        dispersions: dispersion file path, a :class:`Dispersions`, or None (the package's).
        line: line model ("auto", "lumped" or "massless").
        batch: cases per task.
        lanes: compiled vmap width.
        workers, address, backend: the executor (:func:`make_executor`).
        rounds: coordinate-search rounds (<= 0: only the reference window is evaluated).
        steps: the first round's steps: pitch-box shift (deg), rate-box shift (deg/s) and
            window-open time (s); also the scales of the move in the tie-break.
        offsets: the multiples of a coordinate's step tried around the current best.
        plots: write the plots.
        progress: called with each progress message (default :func:`log`: stderr).
        dof: body model, 3 planar or 6.

    Returns:
        The result dict written to window_tune.json: ``reference_window`` and ``best_window``
        (:meth:`Window.to_dict`), ``heat_shield_forward_fraction`` and
        ``window_entry_fraction`` (``before`` / ``after``, fractions of all ``n`` cases, with
        Wilson 95 % intervals), ``handover_class_fractions`` (before / after), ``search``,
        ``aircraft_rate_anchor``, the run's flight, n_cases, seed, line, dof, lanes, wall
        time and provenance.

    Raises:
        DataError: ``n`` < 1, an unusable ``out_dir``, no Ray where it is needed
            (:func:`make_executor`), a bad set-up (:func:`setup`) or a nominal case without
            first motion.
        ValueError: an unknown line model.
        FileNotFoundError, NotADirectoryError: no flight folder at ``flight_dir``.
    """

    if n < 1:
        raise DataError("--n", None, f"{n}", "a positive number of cases")
    out = Path(out_dir)
    check_out_dir(out)
    t_start = time.perf_counter()
    executor = make_executor(workers, address, backend)  # before JAX starts (see run_montecarlo)
    cache: dict[Window, dict] = {}
    try:
        s = setup(flight_dir, dispersions, seed=seed, line=line, lanes=lanes, dof=dof)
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
        "dof": s.options.dof,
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
    """Plots of a window tuning as PNG files in ``plot_dir``.

    ``fraction_vs_candidate.png``: heat-shield-forward and window-entry fractions of every
    candidate (the chosen one in red); ``window_entry_before_after.png``: window-entry pitch (deg)
    and rate (deg/s) of the successful cases by hand-over class, reference and chosen windows.

    Arguments:
        table: the evaluated candidates in evaluation order (dicts with ``window``,
            ``hsf_fraction``, ``entry_fraction`` and ``res``).
        before: the reference window's entry.
        after: the chosen entry (one of ``table``).
        plot_dir: output folder.
        title: title prefix (the flight id).

    Returns:
        The paths of the two files.
    """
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
        class_scatter(ax, res, okm, cls, interval=False)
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
