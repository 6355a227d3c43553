"""``cpasjax simulate``."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .errors import DataError


def add_simulate_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("flight_dir", metavar="FLIGHT_DIR")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--params",
        metavar="PARAMS.json",
        help="parameter values (name -> value) or a fit.json (its effect, if any, is switched on)",
    )
    p.add_argument("--line", choices=("lumped", "massless"), default="lumped")


def read_effects_json(path):
    """The ``effect`` of a fit.json written by ``cpasjax fit --effect`` as an Effects (None when
    the file has none); every field checked against its bounds."""
    from .inputs import _effect_of, read_json_file

    doc = read_json_file(path, "a JSON object or a fit.json")
    if not isinstance(doc, dict):
        raise DataError(str(path), None, "is not a JSON object", 'an object {"name": value}')
    return _effect_of(doc, str(path))


def cmd_simulate(args: argparse.Namespace) -> int:
    from . import api
    from .inputs import check_flight_model, check_out_dir, read_params_file
    from .model.simulate import STATUS
    from .outputs import write_simulation

    check_out_dir(args.out)
    fl = api.as_flight(args.flight_dir)
    check_flight_model(fl)
    params = api.nominal_params_for(fl)
    effects = None
    if args.params:
        params, effects = read_params_file(args.params, params, fl.events["bag_strip_s"])
    extra = "" if effects is None else " + the fit's effect"
    print(f"[simulate] {fl.test_id}: {args.line} lines{extra}, compiling + solving ...", flush=True)
    t0 = time.perf_counter()
    sol = api.simulate(fl, params, line=args.line, loads=fl.loads is not None, effects=effects)
    status = int(sol.status)
    wall = time.perf_counter() - t0
    if status != 0:
        print(f"error: simulation of {fl.test_id} failed: {STATUS.get(status)}", file=sys.stderr)
        return 1
    ev = write_simulation(sol, Path(args.out), fl, params.to_dict())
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
