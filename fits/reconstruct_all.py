"""Reconstruct all seven flights with the staged gradient fit and tabulate them beside Table 2.

Usage::

    .venv/bin/python fits/reconstruct_all.py [--line massless|lumped] [--max-iter N]
        [--flights CDT33,CDT39] [--out fits/results]

Writes ``<out>/table2.md``, ``<out>/table2.csv`` and one ``<out>/<TEST>.json`` (the fit.json
content) per flight. Uses only the public API (``import cpasjax as cj``, ``from cpasjax import
fit``). Flights of one configuration share one compiled residual + Jacobian function.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import cpasjax as cj
from cpasjax import fit

ROOT = Path(__file__).resolve().parent.parent
ORDER = ("CDT33", "CDT35", "CDT37", "CDT39", "CDT310", "CDT311", "CDT315")
#: Table columns: (header, parameter, Table 2 key in cj.reference()["tests"][id], digits).
COLUMNS = (
    ("Mated_cmq_wake", "cmq_wake", "table2_mated_cmq_wake_nd", 3),
    ("Mated_cmq", "cmq", "table2_mated_cmq_nd", 3),
    ("D (in)", "wake_distance_in", "table2_wake_distance_in", 4),
    ("KCm_ptv", "kcm_ptv", "table2_kcm_ptv_nd", 3),
    ("CdS (ft^2)", "cds_ft2", None, 4),
    ("n", "n_fill", None, 3),
    ("expopen", "expopen", None, 3),
    ("Ck", "ck", None, 3),
    ("t_inflation (s)", "t_inflation_s", None, 4),
)


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _pm(value, sigma, digits):
    if sigma is None:
        return f"{value:.{digits}g} (fixed)"
    return f"{value:.{digits}g} ± {sigma:.2g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--line", choices=("massless", "lumped"), default="massless")
    ap.add_argument("--max-iter", type=int, default=25)
    ap.add_argument("--flights", default=",".join(ORDER))
    ap.add_argument("--out", default=str(ROOT / "fits" / "results"))
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    ref = cj.reference()["tests"]
    opt = fit.FitOptions(line=args.line, max_iter=args.max_iter, verbose=not args.quiet)
    rows = []
    t_all = time.perf_counter()
    for test_id in [s.strip() for s in args.flights.split(",") if s.strip()]:
        flight = cj.load_flight(ROOT / "flights" / test_id)
        print(f"=== {test_id} ({flight.configuration}, {args.line} line)", flush=True)
        res = fit.fit(flight, options=opt)
        doc = res.to_dict() | {"line": args.line}
        _write_atomic(out / f"{test_id}.json", json.dumps(_clean(doc), indent=2) + "\n")
        rows.append((test_id, flight.configuration, res))
        print(f"=== {test_id}: {res.message}; {res.wall_s:.1f} s", flush=True)
    wall = time.perf_counter() - t_all

    # CSV: one row per flight, value / sigma / Table 2 per parameter
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    head = ["test_id", "configuration", "line"]
    for _, p, key, _ in COLUMNS:
        head += [p, f"{p}_sigma"] + ([f"{p}_table2"] if key else [])
    head += [
        "rms_pitch_deg",
        "rms_q_dps",
        "rms_ax_g",
        "rms_az_g",
        "rms_line_load_lbf",
        "converged",
        "iterations",
        "evaluations",
        "wall_s",
        "undetermined",
        "message",
    ]
    w.writerow(head)
    for test_id, config, res in rows:
        row = [test_id, config, args.line]
        for _, p, key, _ in COLUMNS:
            s = res.sigmas[p]
            row += [f"{res.values[p]:.6g}", "" if s is None else f"{s:.3g}"]
            if key:
                row.append(ref.get(test_id, {}).get(key, ""))
        row += [
            f"{res.rms.get(c, float('nan')):.4g}" for c in ("pitch_deg", "q_dps", "ax_g", "az_g")
        ]
        ll = res.rms.get("line_load_lbf")
        row += [
            "" if ll is None else f"{ll:.4g}",
            res.converged,
            res.iterations,
            res.evaluations,
            f"{res.wall_s:.1f}",
            ";".join(res.undetermined),
            res.message,
        ]
        w.writerow(row)
    _write_atomic(out / "table2.csv", buf.getvalue())

    # Markdown
    md = [
        "# Table 2 reconstructed by the staged gradient fit",
        "",
        f"Line model: **{args.line}**; staged Levenberg-Marquardt (cpasjax.fit defaults, "
        f"max {args.max_iter} iterations per stage); values ± 1-sigma (Gauss-Newton covariance, "
        "standardized-residual variance). Paper Table 2 values in brackets (the paper gives no "
        "inflation parameters). Total wall time "
        f"{wall:.0f} s.",
        "",
        "| test | "
        + " | ".join(h for h, _, _, _ in COLUMNS)
        + " | RMS pitch (deg) | RMS q (deg/s) | converged |",
        "|---" * (len(COLUMNS) + 4) + "|",
    ]
    for test_id, _, res in rows:
        cells = []
        for _, p, key, dig in COLUMNS:
            c = _pm(res.values[p], res.sigmas[p], dig)
            if key and key in ref.get(test_id, {}):
                c += f" [{ref[test_id][key]:g}]"
            cells.append(c)
        star = "*" if rows and res.target.configuration == "backstop_reposition" else ""
        md.append(
            f"| {test_id}{star} | "
            + " | ".join(cells)
            + f" | {res.rms['pitch_deg']:.3f} | {res.rms['q_dps']:.3f} | {res.converged} |"
        )
    md += [
        "",
        "\\* backstop reposition.",
        "",
        "## Fit details",
        "",
        "| test | iterations | evaluations | wall s | s^2 | RMS ax (g) | RMS az (g) | "
        "RMS line load (lbf) | event errors (ms) | undetermined | message |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for test_id, _, res in rows:
        ev = ", ".join(
            f"{k.removesuffix('_s')} {1e3 * v:+.0f}" for k, v in res.event_time_errors_s.items()
        )
        ll = res.rms.get("line_load_lbf")
        und = "; ".join(f"{k} ({', '.join(v)})" for k, v in res.undetermined.items()) or "-"
        md.append(
            f"| {test_id} | {res.iterations} | {res.evaluations} | {res.wall_s:.1f} | "
            f"{res.s2:.3g} | {res.rms['ax_g']:.4f} | {res.rms['az_g']:.4f} | "
            f"{'-' if ll is None else f'{ll:.0f}'} | {ev} | {und} | {res.message} |"
        )
    _write_atomic(out / "table2.md", "\n".join(md) + "\n")
    print(f"wrote {out / 'table2.md'} and {out / 'table2.csv'} ({wall:.0f} s)")
    return 0 if all(r.converged for _, _, r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
