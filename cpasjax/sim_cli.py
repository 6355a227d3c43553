"""``cpasjax simulate``."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .io.inputs import add_dof_argument


def add_simulate_parser(p: argparse.ArgumentParser) -> None:
    """The arguments of ``cpasjax simulate``.

    Arguments:
        p: the ``argparse`` parser that gets FLIGHT_DIR, ``--out``, ``--params``, ``--line``,
            ``--dof``, ``--wind-fps``, ``--gust-fps``, ``--gust-start-s``, ``--gust-length-s`` and
            ``--aircraft-roll-deg``.
    """
    p.add_argument("flight_dir", metavar="FLIGHT_DIR")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--params",
        metavar="PARAMS.json",
        help="parameter values (name -> value) or a fit.json (its effect, if any, is switched on)",
    )
    p.add_argument(
        "--line",
        choices=("auto", "lumped", "massless"),
        default="auto",
        help="extraction-line model (default auto: the line of a --params fit.json, so the run "
        "reproduces the fit; otherwise the declared lumped-mass lines, as every command)",
    )
    add_dof_argument(
        p, "trajectory.csv gains roll_deg, yaw_deg, p_dps, r_dps, ay_g, vy_fps; no effects yet"
    )
    _add_wind_arguments(p)


def _vector3(text: str):
    """argparse type: three comma-separated finite ASCII numbers X,Y,Z (ft/s)."""
    from .io.inputs import ascii_float

    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r} is not three numbers X,Y,Z")
    num = ascii_float(-1000.0, 1000.0, "a number of ft/s")
    return tuple(num(x) for x in parts)


def _add_wind_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--wind-fps",
        type=_vector3,
        default=None,
        metavar="X,Y,Z",
        help="steady wind (air-mass velocity over the ground), ft/s, aircraft-carried axes: x "
        "forward, y right, z down (default none; a lateral y needs --dof 6)",
    )
    p.add_argument(
        "--gust-fps",
        type=_vector3,
        default=None,
        metavar="X,Y,Z",
        help="peak of a 1-cosine gust, ft/s, same axes (with --gust-start-s, --gust-length-s)",
    )
    p.add_argument(
        "--gust-start-s",
        type=_float_s,
        default=None,
        metavar="T",
        help="gust start, s t-RC (default 0)",
    )
    p.add_argument(
        "--gust-length-s",
        type=_length_s,
        default=None,
        metavar="L",
        help="gust duration, s (default 0: no gust)",
    )
    p.add_argument(
        "--aircraft-roll-deg",
        type=_roll_deg,
        default=0.0,
        metavar="PHI",
        help="aircraft roll (bank) at release, deg, + right wing down (default 0; needs --dof 6)",
    )


def _float_s(text):
    from .io.inputs import ascii_float

    return ascii_float(-100.0, 100.0, "a time in s")(text)


def _roll_deg(text):
    from .io.inputs import ascii_float

    return ascii_float(-60.0, 60.0, "an angle in deg")(text)


def _length_s(text):
    from .io.inputs import ascii_float

    return ascii_float(0.0, 100.0, "a duration in s")(text)


def cmd_simulate(args: argparse.Namespace) -> int:
    """``cpasjax simulate FLIGHT --out DIR``: one simulation (nominal or ``--params``) written as
    trajectory.csv, events.json and plots. Returns the exit status (1: the solve failed, with
    why).

    Arguments:
        args: the parsed command line (:func:`add_simulate_parser`).

    Returns:
        int: 0 written; 1 the simulation failed (a line on stderr naming the solver status,
        nothing written).

    Raises:
        DataError: ``--out`` not writable, the flight's data, ``--params``, an effect with
            ``--dof 6``, ``--gust-fps`` without ``--gust-length-s``, or an aircraft roll or a
            lateral wind / gust component with ``--dof 3``.
        FileNotFoundError: FLIGHT_DIR does not exist (NotADirectoryError: not a folder).
        OSError: an output cannot be written.
    """
    from . import api
    from .errors import DataError
    from .io.inputs import check_flight_model, check_out_dir, read_params_file
    from .io.outputs import write_simulation
    from .model.simulate import STATUS

    check_out_dir(args.out)
    fl = api.as_flight(args.flight_dir)
    check_flight_model(fl)
    params = api.nominal_params_for(fl)
    effects = None
    line = args.line
    if args.params:
        pf = read_params_file(args.params, params, fl.events["bag_strip_s"])
        params, effects = pf.params, pf.effects
        if line == "auto":
            line = pf.line or "auto"
    line = api.resolve_line(line, fl.configuration)
    dof = getattr(args, "dof", 3)
    if dof == 6 and effects is not None:
        raise DataError(
            args.params,
            "effect",
            "an effect cannot be simulated with --dof 6 (planar only)",
            "a parameter file without an effect, or --dof 3",
        )
    wind = {
        k: getattr(args, k, None) for k in ("wind_fps", "gust_fps", "gust_start_s", "gust_length_s")
    }
    if wind["gust_fps"] is not None and wind["gust_length_s"] is None:
        raise DataError("--gust-fps", None, "given without --gust-length-s", "--gust-length-s L")
    roll = float(getattr(args, "aircraft_roll_deg", 0.0) or 0.0)
    if dof == 3 and roll != 0.0:
        raise DataError(
            "--aircraft-roll-deg",
            None,
            f"aircraft roll {roll:g} deg with the planar model",
            "--dof 6, or a roll of 0",
        )
    if dof == 3:
        for k in ("wind_fps", "gust_fps"):
            if wind[k] is not None and wind[k][1] != 0.0:
                raise DataError(
                    "--" + k.replace("_", "-"),
                    None,
                    f"lateral component {wind[k][1]:g} ft/s with the planar model",
                    "--dof 6, or a lateral component of 0",
                )
    extra = "" if effects is None else " + the fit's effect"
    from . import log

    log.info(
        f"[simulate] {fl.test_id}: {line} lines, {dof}-DOF{extra}, compiling (first use of these "
        "options; cached afterwards) + solving ..."
    )
    t0 = time.perf_counter()
    sol = api.simulate(
        fl,
        params,
        line=line,
        loads=fl.loads is not None,
        effects=effects,
        dof=dof,
        aircraft_roll_deg=roll,
        **wind,
    )
    status = int(sol.status)
    wall = time.perf_counter() - t0
    if status != 0:
        print(f"error: simulation of {fl.test_id} failed: {STATUS.get(status)}", file=sys.stderr)
        return 1
    ev = write_simulation(
        sol, Path(args.out), fl, params.to_dict(), {"params": args.params} if args.params else None
    )
    print(f"[simulate] done in {wall:.1f} s ({int(sol.steps)} solver steps)")
    for k in ("first_motion_s", "ramp_clear_s", "separation_command_s", "physical_separation_s"):
        obs = fl.events.get(k)
        print(
            f"  {k:28s} sim {ev[k]:8.3f}" + (f"   observed {obs:8.3f}" if obs is not None else "")
        )
    print(
        f"  min pitch {ev['min_pitch_deg']:.2f} deg, max q {ev['max_q_dps']:.2f} deg/s, "
        f"hand-over {ev['handover_class']} (alpha {ev['handover_alpha_deg']:.1f} deg)"
    )
    print(f"  wrote {Path(args.out) / 'trajectory.csv'}, events.json, plots/")
    return 0
