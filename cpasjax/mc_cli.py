"""``cpasjax montecarlo`` and ``cpasjax window-tune`` (GitHub issue 6).

Registered in :mod:`cpasjax.cli` as::

    Subcommand(name="montecarlo", help=MONTECARLO_HELP,
               add_parser=lambda p: _lazy("mc_cli", "add_montecarlo_parser")(p),
               run=lambda a: _lazy("mc_cli", "cmd_montecarlo")(a)),
    Subcommand(name="window-tune", help=WINDOW_TUNE_HELP,
               add_parser=lambda p: _lazy("mc_cli", "add_window_tune_parser")(p),
               run=lambda a: _lazy("mc_cli", "cmd_window_tune")(a)),

Exit status: 0 success, 1 some chunks failed to run (completed chunks are kept: rerun the same
command), 2 bad input (DataError, raised to ``cli.main``), 3 internal error
(:data:`cpasjax.io.inputs.EXIT_TEXT`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .io.inputs import add_dof_argument, ascii_float, ascii_int

MONTECARLO_HELP = "dispersed Monte Carlo of a flight: cases.csv, summary.json, plots (resumable)"
WINDOW_TUNE_HELP = "tune the separation logic window for heat-shield-forward hand-overs"


#: Limits of the integer options (ASCII digits only): cases, cases per chunk, vmap lanes,
#: workers, solver steps; the seed is an int64 (``jax.random.PRNGKey``).
MAX_CASES = 10_000_000
MAX_BATCH = 1_000_000
MAX_LANES = 4096
MAX_WORKERS = 1024
MAX_SOLVER_STEPS = 10_000_000
SEED_RANGE = (-(2**63), 2**63 - 1)


def _positive_int(text: str, hi: int = MAX_BATCH) -> int:
    return ascii_int(1, hi, "a positive integer")(text)


def _cap(hi: int):
    return lambda text: _positive_int(text, hi)


def _common(p: argparse.ArgumentParser, *, n_default, line_default, lanes_default) -> None:
    from .montecarlo import DEFAULT_BATCH

    p.add_argument("flight_dir", metavar="FLIGHT_DIR", help="flight folder (meta.json, bet.csv)")
    p.add_argument(
        "--n",
        type=_cap(MAX_CASES),
        default=n_default,
        metavar="N",
        help=f"number of dispersed cases (default {n_default})",
    )
    p.add_argument(
        "--seed",
        type=ascii_int(*SEED_RANGE, "an integer seed"),
        default=0,
        metavar="S",
        help="random seed, -2^63 <= S < 2^63; case i draws from fold_in(PRNGKey(S), i) (default 0)",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--dispersions",
        metavar="FILE",
        help="dispersion JSON (default: cpasjax/data/dispersions_default.json)",
    )
    p.add_argument(
        "--line",
        choices=("auto", "lumped", "massless"),
        default=line_default,
        help="extraction-line model (default auto = the declared lumped-mass lines, as every "
        "command; massless is the paper's simple model: cheaper, biased, README 'Coverage')",
    )
    add_dof_argument(
        p,
        "needed by the out-of-plane dispersions crosswind_speed_fps, crosswind_from_deg, "
        "sideslip_deg, aircraft_roll_deg, cpss_cg_dy_in, attach_dy_in; cases.csv gains the "
        "hand-over roll, yaw, total angle and lateral miss",
    )
    p.add_argument(
        "--batch",
        type=_cap(MAX_BATCH),
        default=DEFAULT_BATCH,
        metavar="B",
        help=f"cases per chunk: one task, one resumable chunk file (default "
        f"{DEFAULT_BATCH}); results do not depend on it",
    )
    p.add_argument(
        "--lanes",
        type=_cap(MAX_LANES),
        default=lanes_default,
        metavar="L",
        help=f"compiled vmap width (default {lanes_default}); part of the run "
        "fingerprint: XLA's reduction order depends on it, so results are "
        "bit-identical only for equal lanes",
    )
    p.add_argument(
        "--workers",
        type=_cap(MAX_WORKERS),
        default=1,
        metavar="W",
        help="worker processes (default 1: in process; > 1: local Ray, or a spawn "
        "process pool without Ray)",
    )
    p.add_argument(
        "--address",
        metavar="ADDR",
        help="join the Ray cluster at ADDR (e.g. ray://head:10001 or auto)",
    )
    p.add_argument(
        "--backend",
        choices=("auto", "ray", "process", "inline"),
        default="auto",
        help="worker backend (default auto: Ray when installed)",
    )


def add_montecarlo_parser(p: argparse.ArgumentParser) -> None:
    """Arguments of ``cpasjax montecarlo``.

    Arguments:
        p: the subcommand's parser; the options are added to it.
    """
    from .montecarlo import DEFAULT_LANES

    _common(p, n_default=100, line_default="auto", lanes_default=DEFAULT_LANES)
    p.add_argument(
        "--max-steps",
        type=_cap(MAX_SOLVER_STEPS),
        default=None,
        metavar="K",
        help="solver max_steps per phase (default 65536 lumped, 16384 massless)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip DIR/plots")


def cmd_montecarlo(args: argparse.Namespace) -> int:
    """``cpasjax montecarlo FLIGHT --n N --out DIR``: run :func:`cpasjax.montecarlo.run_montecarlo`
    and print its summary. Returns the exit status.

    Arguments:
        args: the parsed arguments (:func:`add_montecarlo_parser`).

    Returns:
        0, or 1 where some chunks failed (:class:`~cpasjax.montecarlo.ChunksFailed`, its
        message printed to stderr).

    Raises:
        DataError: bad input (from :func:`cpasjax.montecarlo.run_montecarlo`; ``cli.main``
            exits with 2).
    """
    from . import log
    from . import montecarlo as mc

    opts = None
    if args.max_steps is not None:
        from .api import resolve_line

        opts = mc.mc_options(resolve_line(args.line), max_steps=args.max_steps, dof=args.dof)
    try:
        summary = mc.run_montecarlo(
            args.flight_dir,
            args.out,
            n=args.n,
            seed=args.seed,
            dispersions=args.dispersions,
            line=args.line,
            batch=args.batch,
            lanes=args.lanes,
            workers=args.workers,
            address=args.address,
            backend=args.backend,
            options=opts,
            plots=not args.no_plots,
            progress=log.info,
            progress_bar=True,
            dof=args.dof,
        )
    except mc.ChunksFailed as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    c = summary["counts"]
    out = Path(args.out)
    print(
        f"[montecarlo] {summary['flight']}: {c['successful']}/{c['cases']} successful, "
        f"{c['window_not_entered']} window never entered (an outcome: command at window "
        f"close), {c['failed']} failed"
    )
    for reason, k in summary["failures_by_reason"].items():
        if k:
            print(f"  {k:6d} failed: {reason}")
    we = summary["window_entry_fraction"]["of_all_cases"]
    hs = summary["handover_class_fractions"]["heat_shield_forward"]
    print(f"  window entered {_pct(we)} of cases; heat-shield-forward {_pct(hs)} of successful")
    sep = summary["physical_separation_s"]
    if sep:
        print(
            f"  physical separation p5/p50/p95 {sep['p5']:.2f}/{sep['p50']:.2f}/"
            f"{sep['p95']:.2f} s after ramp clear"
        )
    print(
        f"  wrote {out / 'cases.csv'}, {out / 'summary.json'}"
        + ("" if args.no_plots else f", {out / 'plots'}/")
    )
    return 0


def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} %"


def add_window_tune_parser(p: argparse.ArgumentParser) -> None:
    """Arguments of ``cpasjax window-tune``.

    Arguments:
        p: the subcommand's parser; the options are added to it.
    """
    _common(p, n_default=24, line_default="auto", lanes_default=8)
    p.add_argument(
        "--rounds",
        type=ascii_int(1, 20),
        default=1,
        metavar="R",
        help="coordinate-search rounds (steps halve each round; default 1)",
    )
    p.add_argument(
        "--pitch-step",
        type=ascii_float(0.01, 90.0),
        default=3.0,
        metavar="DEG",
        help="pitch-box shift step, deg (default 3)",
    )
    p.add_argument(
        "--rate-step",
        type=ascii_float(0.01, 360.0),
        default=10.0,
        metavar="DPS",
        help="rate-box shift step, deg/s (default 10)",
    )
    p.add_argument(
        "--open-step",
        type=ascii_float(0.001, 10.0),
        default=0.25,
        metavar="S",
        help="window-open time step, s (default 0.25)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip DIR/plots")


def cmd_window_tune(args: argparse.Namespace) -> int:
    """``cpasjax window-tune FLIGHT --out DIR``: run :func:`cpasjax.montecarlo.tune_window` and
    print the tuned window. Returns the exit status.

    Arguments:
        args: the parsed arguments (:func:`add_window_tune_parser`).

    Returns:
        0.

    Raises:
        DataError: bad input (from :func:`cpasjax.montecarlo.tune_window`; ``cli.main`` exits
            with 2).
    """
    from . import log
    from . import montecarlo as mc

    res = mc.tune_window(
        args.flight_dir,
        args.out,
        n=args.n,
        seed=args.seed,
        dispersions=args.dispersions,
        line=args.line,
        batch=args.batch,
        lanes=args.lanes,
        workers=args.workers,
        address=args.address,
        backend=args.backend,
        rounds=args.rounds,
        steps=(args.pitch_step, args.rate_step, args.open_step),
        plots=not args.no_plots,
        progress=log.info,
        dof=args.dof,
    )
    b, a = res["reference_window"], res["best_window"]
    f = res["heat_shield_forward_fraction"]
    print(
        f"[window-tune] {res['flight']}: {res['search']['candidates_evaluated']} windows, "
        f"{res['n_cases']} cases"
    )
    print(
        f"  reference: pitch {b['pitch_box_deg']} deg, rate {b['rate_box_dps']} deg/s, "
        f"window {b['window_s']} s -> heat-shield-forward {_pct(f['before'])}"
    )
    print(
        f"  best:      pitch {a['pitch_box_deg']} deg, rate {a['rate_box_dps']} deg/s, "
        f"window {a['window_s']} s -> heat-shield-forward {_pct(f['after'])}"
    )
    print(f"  wrote {Path(args.out) / 'window_tune.json'}, candidates.csv, plots/")
    return 0
