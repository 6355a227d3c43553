"""Command-line interface: ``cpasjax <subcommand> ...``.

Subcommands are registered in :data:`SUBCOMMANDS`. To add one, write ``_add_<name>_parser`` (adds
its arguments to a new subparser) and ``_cmd_<name>(args) -> int`` (runs it, returns the exit
status), and append a :class:`Subcommand` to the tuple.

Exit status (:data:`cpasjax.io.inputs.EXIT_TEXT`, in every ``--help``): 0 success; 1 the
subcommand's own "did not finish" (fit not converged, Monte Carlo chunks failed, simulation
failed); 2 bad input or unusable path (one line naming the file, field/column, row and what was
expected); 3 internal error (one line; the traceback too with ``--debug``); 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from cpasjax import __version__
from cpasjax.errors import DataError
from cpasjax.io.flight import BET_FILE, LOADS_FILE, Channels, Flight, load_flight
from cpasjax.io.inputs import (
    EXIT_BAD_INPUT,
    EXIT_INTERNAL,
    EXIT_OK,
    EXIT_TEXT,
    check_flight_model,
    os_error_text,
    print_error,
    run_guarded,
)

__all__ = ["EXIT_BAD_INPUT", "EXIT_INTERNAL", "EXIT_OK", "SUBCOMMANDS", "build_parser", "main"]

#: Human-readable unit of each column suffix.
_UNITS = {
    "s": "s",
    "deg": "deg",
    "dps": "deg/s",
    "g": "g",
    "fps": "ft/s",
    "ft": "ft",
    "lbf": "lbf",
}


@dataclass(frozen=True)
class Subcommand:
    """Registration of one subcommand."""

    name: str
    help: str
    add_parser: Callable[[argparse.ArgumentParser], None]
    """Adds the subcommand's arguments to its (already created) parser."""
    run: Callable[[argparse.Namespace], int]
    """Runs the subcommand; returns the exit status."""
    exit_one: str = "not used"
    """What exit status 1 means for this subcommand (the ``--help`` epilog)."""
    example: str = ""
    """One example command line (the ``--help`` epilog)."""


# ---------------------------------------------------------------------------------------------
# check
# ---------------------------------------------------------------------------------------------


def _add_check_parser(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cpasjax check``."""
    parser.add_argument(
        "flight_dirs",
        nargs="+",
        metavar="FLIGHT_DIR",
        help="flight folder(s) holding meta.json, bet.csv and optional loads.csv",
    )


def _cmd_check(args: argparse.Namespace) -> int:
    """Validate each flight folder and print its summary; 2 if any is invalid."""
    status = EXIT_OK
    for i, folder in enumerate(args.flight_dirs):
        try:
            flight = load_flight(folder)
            check_flight_model(flight)
        except DataError as e:
            _print_error(str(e))
            status = EXIT_BAD_INPUT
            continue
        except OSError as e:
            _print_error(_os_error_text(e))
            status = EXIT_BAD_INPUT
            continue
        if i:
            print()
        print(format_summary(flight))
    return status


def _span(t: np.ndarray) -> str:
    """``-3.44 .. 3.45`` (s) or ``-`` for no samples."""
    return f"{t[0]:7.3f} .. {t[-1]:6.3f}" if t.size else f"{'-':>7s}    {'-':>6s}"


def _unit(column: str) -> str:
    """Display unit of a column name."""
    suffix = column.rsplit("_", 1)[-1]
    return _UNITS.get(suffix, suffix)


def _channel_table(ch: Channels, sigmas: dict[str, str]) -> list[str]:
    """One line per channel: unit, present / missing counts, time span of present samples."""
    lines = [
        f"  {'channel':<20s} {'unit':<6s} {'present':>7s} {'missing':>7s}   "
        f"{'span (s t-RC)':<17s} sigma"
    ]
    for name in ch.columns:
        m = ch.mask[name]
        n = int(m.sum())
        lines.append(
            f"  {name:<20s} {_unit(name):<6s} {n:7d} {len(ch) - n:7d}   "
            f"{_span(ch.time_s[m]):<17s} {sigmas.get(name, '')}"
        )
    return lines


def format_summary(flight: Flight) -> str:
    """One-screen text summary of a validated flight.

    Arguments:
        flight: the loaded flight.

    Returns:
        The summary (lines joined by newlines, ending in "OK"): Table 1, the density and
        aircraft pitch-rate tables, the BET (and loads) channels with their sigmas and spans,
        and the events in time order (s t-RC).
    """
    t1 = flight.table1
    out = [
        f"{flight.test_id} (flight {flight.flight_id}): {flight.configuration}  [{flight.path}]",
        "Table 1",
        f"  altitude         {t1.altitude_ft:12.0f} ft",
        f"  velocity         {t1.velocity_fps:12.1f} ft/s",
        f"  ramp angle       {t1.ramp_angle_deg:12.2f} deg",
        f"  mated mass       {t1.mated_mass_lbm:12.0f} lbm",
        f"  mated Iyy        {t1.mated_iyy_lbm_in2:12.4g} lbm in^2",
    ]
    d = flight.density_table
    if d is None:
        out.append("Day-of-flight density: none (US 1976 standard atmosphere)")
    else:
        out.append(
            f"Day-of-flight density: {d.altitude_ft.size} points, "
            f"{d.altitude_ft[0]:.0f} .. {d.altitude_ft[-1]:.0f} ft, "
            f"{d.density_slug_per_ft3.min():.4e} .. {d.density_slug_per_ft3.max():.4e} slug/ft^3"
        )
    p = flight.aircraft_pitch_rate
    out.append(
        f"Aircraft pitch rate: {p.t_rc_s.size} samples, {p.t_rc_s[0]:.2f} .. {p.t_rc_s[-1]:.2f} "
        f"s t-RC, q {p.q_dps.min():.3f} .. {p.q_dps.max():.3f} deg/s"
    )

    s = flight.sensors
    sigmas = {k: f"{v:g} {_unit(k)}" for k, v in s.items() if not k.endswith("_fraction")}
    if "line_load_lbf_sigma_fraction" in s:
        sigmas["line_load_lbf"] = f"{100 * s['line_load_lbf_sigma_fraction']:g}% of reading"
    if not flight.line_load_instrumented:
        sigmas["line_load_lbf"] = "not instrumented"
    bet = flight.bet
    out.append(
        f"{BET_FILE}: {len(bet)} frames at {bet.rate_hz:g} Hz, "
        f"{bet.time_s[0]:.3f} .. {bet.time_s[-1]:.3f} s t-RC"
    )
    out += _channel_table(bet, sigmas)
    if flight.loads is not None:
        ld = flight.loads
        frac = s.get("loads_sigma_fraction")
        note = f"{100 * frac:g}% of reading" if frac is not None else ""
        out.append(
            f"{LOADS_FILE}: {len(ld)} frames at {ld.rate_hz:g} Hz, "
            f"{ld.time_s[0]:.3f} .. {ld.time_s[-1]:.3f} s t-RC"
        )
        out += _channel_table(ld, dict.fromkeys(ld.columns, note))
    else:
        out.append(f"{LOADS_FILE}: none")

    out.append("Events (s t-RC)")
    order = {name: i for i, name in enumerate(flight.events)}
    for name, t in sorted(flight.events.items(), key=lambda kv: (kv[1], order[kv[0]])):
        out.append(f"  {name:<27s} {t:8.3f}")
    out.append("OK")
    return "\n".join(out)


# ---------------------------------------------------------------------------------------------
# example
# ---------------------------------------------------------------------------------------------


def _add_example_parser(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cpasjax example``."""
    parser.add_argument(
        "flight", nargs="?", metavar="FLIGHT", help="a shipped flight (CDT39, ...; --list)"
    )
    parser.add_argument("dest", nargs="?", metavar="DIR", help="new folder to copy it into")
    parser.add_argument("--list", action="store_true", help="list the shipped flights")


def _cmd_example(args: argparse.Namespace) -> int:
    from cpasjax.examples import copy_example, example_flights, example_path

    def run() -> int:
        if args.list or args.flight is None:
            for name in example_flights():
                print(f"{name:8s} {example_path(name)}")
            return EXIT_OK
        if args.dest is None:
            raise DataError("DIR", None, "missing", "a new folder: cpasjax example FLIGHT DIR")
        dest = copy_example(args.flight, args.dest)
        print(
            f"copied {args.flight} to {dest} (cpasjax check {dest}; cpasjax fit {dest} --out ...)"
        )
        return EXIT_OK

    return run_guarded(run, getattr(args, "debug", False))


# ---------------------------------------------------------------------------------------------
# Registration and entry point
# ---------------------------------------------------------------------------------------------

#: Registered subcommands, in help order.
SUBCOMMANDS: tuple[Subcommand, ...] = (
    Subcommand(
        name="check",
        help="validate flight folder(s) and print a summary",
        add_parser=_add_check_parser,
        run=_cmd_check,
        example="cpasjax check flights/CDT39 flights/CDT310",
    ),
    Subcommand(
        name="simulate",
        help="simulate a flight with given parameters and write trajectory, events and plots",
        add_parser=lambda p: _lazy("sim_cli", "add_simulate_parser")(p),
        run=lambda a: _lazy("sim_cli", "cmd_simulate")(a),
        exit_one="the simulation did not complete (solver status)",
        example="cpasjax simulate flights/CDT39 --out out/sim --params out/CDT39/fit.json",
    ),
    Subcommand(
        name="fit",
        help="reconstruct a flight: staged gradient fit of the nine parameters with sigmas",
        add_parser=lambda p: _lazy("fit_cli", "add_fit_arguments")(p),
        run=lambda a: _lazy("fit_cli", "cmd_fit")(a),
        exit_one="the fit finished without converging (outputs written)",
        example="cpasjax fit flights/CDT39 --out out/CDT39 --t-range=-3,6",
    ),
    Subcommand(
        name="close-loop",
        help="residual analysis of a best fit, candidate effects, model selection, refit",
        add_parser=lambda p: _lazy("close_loop_cli", "add_close_loop_parser")(p),
        run=lambda a: _lazy("close_loop_cli", "cmd_close_loop")(a),
        exit_one="not used",
        example="cpasjax close-loop flights/CDT39 --out out/CDT39-loop",
    ),
    Subcommand(
        name="montecarlo",
        help="vectorised Monte Carlo dispersions of a flight's conditions",
        add_parser=lambda p: _lazy("mc_cli", "add_montecarlo_parser")(p),
        run=lambda a: _lazy("mc_cli", "cmd_montecarlo")(a),
        exit_one="some chunks failed (completed chunks kept: rerun to resume)",
        example="cpasjax montecarlo flights/CDT39 --n 1000 --out out/mc",
    ),
    Subcommand(
        name="example",
        help="copy a shipped flight folder out of the package (or --list them)",
        add_parser=_add_example_parser,
        run=_cmd_example,
        example="cpasjax example CDT39 my_flight",
    ),
    Subcommand(
        name="window-tune",
        help="tune the logic window for heat-shield-forward hand-overs under dispersions",
        add_parser=lambda p: _lazy("mc_cli", "add_window_tune_parser")(p),
        run=lambda a: _lazy("mc_cli", "cmd_window_tune")(a),
        exit_one="not used",
        example="cpasjax window-tune flights/CDT39 --n 64 --out out/tune",
    ),
)


def _lazy(module: str, name: str):
    """Import a subcommand's module only when it is used (keeps ``check`` light)."""
    import importlib

    return getattr(importlib.import_module(f"cpasjax.{module}"), name)


def _print_error(message: str) -> None:
    """``error: <message>`` on stderr."""
    print_error(message)


def _os_error_text(e: OSError) -> str:
    """``<what>: <path>`` from an OSError with a file name."""
    return os_error_text(e)


_NO_CACHE_HELP = (
    "do not use the persistent caches of compiled executables and traced programs (default: "
    "on, in ~/.cache/cpasjax/xla and .../exported or $CPASJAX_CACHE_DIR; CPASJAX_NO_CACHE=1 "
    "turns both off everywhere, CPASJAX_NO_EXPORT_CACHE=1 the traced programs alone)"
)


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every registered subcommand.

    Returns:
        The ``argparse.ArgumentParser`` (``--version``, ``--debug``, ``--no-cache``; each
        subcommand's parser with its arguments, ``--debug``, ``--no-cache``, ``-q/--quiet`` and
        ``-v/--verbose``, and its ``run`` hook as the ``run`` default).
    """
    parser = argparse.ArgumentParser(
        prog="cpasjax",
        description="CPAS extraction-separation simulator: flight data tools.",
    )
    parser.add_argument("--version", action="version", version=f"cpasjax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    parser.add_argument(
        "--debug", action="store_true", help="print the traceback of an internal error (exit 3)"
    )
    parser.add_argument("--no-cache", action="store_true", help=_NO_CACHE_HELP)
    for cmd in SUBCOMMANDS:
        p = sub.add_parser(
            cmd.name,
            help=cmd.help,
            description=cmd.help,
            epilog=textwrap.fill(EXIT_TEXT.format(one=cmd.exit_one), 88)
            + (f"\n\nexample:\n  {cmd.example}" if cmd.example else ""),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        cmd.add_parser(p)
        p.add_argument(
            "--debug",
            action="store_true",
            default=argparse.SUPPRESS,
            help="print the traceback of an internal error (exit 3)",
        )
        p.add_argument(
            "--no-cache", action="store_true", default=argparse.SUPPRESS, help=_NO_CACHE_HELP
        )
        if not any("--quiet" in a.option_strings for a in p._actions):
            p.add_argument(
                "-q", "--quiet", action="store_true", help="no progress on stderr (results only)"
            )
        p.add_argument(
            "-v",
            "--verbose",
            action="count",
            default=0,
            help="more progress on stderr (every Levenberg-Marquardt iteration)",
        )
        p.set_defaults(run=cmd.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cpasjax`` console script; returns the exit status.

    Arguments:
        argv: the command-line arguments without the program name (None: ``sys.argv[1:]``).

    Returns:
        The exit status (:data:`cpasjax.io.inputs.EXIT_TEXT`): argparse's for ``--help``,
        ``--version`` and usage errors (0, 2), else the subcommand's under
        :func:`cpasjax.io.inputs.run_guarded` (2 for a data or OS error, 3 internal, 130
        interrupted).
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, usage errors
        return e.code if isinstance(e.code, int) else EXIT_BAD_INPUT
    from cpasjax import log

    log.configure(-1 if getattr(args, "quiet", False) else int(getattr(args, "verbose", 0)))
    if getattr(args, "no_cache", False):
        from cpasjax.cache import disable_compilation_cache

        disable_compilation_cache()
    return run_guarded(lambda: args.run(args), debug=bool(getattr(args, "debug", False)))


if __name__ == "__main__":
    sys.exit(main())
