"""Close the loop on the shipped flights: residual -> missing effect -> add it (issue 5).

Usage: python fits/close_loop_all.py [--flights CDT39,CDT311,...] [--stride K] [--max-iter N]
       [--line auto|massless|lumped] [--start fits|nominal] [--tables-only]

Writes fits/results/close_loop.md and .csv (rebuilt after every flight, atomically, from every
flight's report.json present, so runs over different --flights in parallel combine): per flight
the pitch and pitch-rate RMS before and after, the effect found and its fitted size, plus each
flight's report.json and report.md (with plots) under fits/results/close_loop/<flight>/.
``--line auto`` (default): the fit's default line model (the declared lumped lines on every
configuration); every library effect is refitted unless ``--candidates N``; ``--start fits``
(default): the baseline starts at the declared-model reconstruction in
fits/results/<flight>.json (nominal where there is none).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import time
from pathlib import Path

import cpasjax as cj
from cpasjax import close_loop as cl
from cpasjax import close_loop_cli, fit
from cpasjax.io.atomic import atomic_write_text

ROOT = Path(__file__).resolve().parent.parent
FLIGHTS = ("CDT39", "CDT311", "CDT33", "CDT35", "CDT37", "CDT310", "CDT315")
OUT = ROOT / "fits" / "results"
COLS = [
    "flight",
    "pitch_rms_before_deg",
    "pitch_rms_after_deg",
    "q_rms_before_dps",
    "q_rms_after_dps",
    "effect",
    "size",
    "delta_bic",
    "best_library",
    "nested_dbic",
    "line",
    "top_projection",
    "wall_s",
]


def _size(d: dict) -> str:
    ie = d["identified_effect"]
    if ie["name"] == "none":
        return ""
    if ie["name"] == "ambiguous":
        return "tied: " + ", ".join(ie["candidates"])
    if ie["name"] == "unattributed":
        p = ie["parameters"]
        return (
            f"moment {p['peak_lbf_ft']:.0f} lbf ft at t-RC {p['peak_time_s']:+.2f} s, normal force "
            f"{p['force_peak_lbf']:.0f} lbf at {p['force_peak_time_s']:+.2f} s; chi2 gain peaks at "
            f"{p['gain_peak_time_s']:+.2f} s"
        )
    return "; ".join(
        f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={[round(x, 3) for x in v]}"
        for k, v in ie["parameters"].items()
    )


def row(d: dict) -> dict:
    """One table row from a report.json document."""
    b, a = d["baseline"]["rms"], d["augmented"]["rms"]
    ie = d["identified_effect"]
    lib = {k: v for k, v in d["projection"].items() if k in cl.LIBRARY}
    top = max(lib, key=lambda k: lib[k]["predicted_chi2_reduction"])
    cands = [c for c in d["candidates"] if c["name"] in cl.LIBRARY]
    best = min(cands, key=lambda c: c["bic"])["name"] if cands else ""
    nd = ie.get("nested_discrepancy_delta_bic")
    return {
        "flight": d["flight"],
        "pitch_rms_before_deg": f"{b['pitch_deg']:.4f}",
        "pitch_rms_after_deg": f"{a['pitch_deg']:.4f}",
        "q_rms_before_dps": f"{b['q_dps']:.4f}",
        "q_rms_after_dps": f"{a['q_dps']:.4f}",
        "effect": ie["name"],
        "size": _size(d),
        "delta_bic": f"{ie.get('delta_bic', 0.0):.1f}",
        "best_library": best,
        "nested_dbic": "" if nd is None else f"{nd:.1f}",
        "line": d.get("line", ""),
        "top_projection": f"{top} ({lib[top]['fraction']:.1%})",
        "wall_s": f"{d['wall_s']:.0f}",
    }


def collect_rows() -> list[dict]:
    """Rows of every flight with a report under fits/results/close_loop/, in FLIGHTS order."""
    rows = []
    for name in FLIGHTS:
        f = OUT / "close_loop" / name / "report.json"
        if f.exists():
            rows.append(row(json.loads(f.read_text(encoding="utf-8"))))
    return rows


def write_tables(rows: list[dict], note: str) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLS)
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(OUT / "close_loop.csv", buf.getvalue())
    md = [
        "# Close the loop on the shipped flights (issue 5)",
        "",
        note,
        "",
        "| " + " | ".join(COLS) + " |",
        "|" + "---|" * len(COLS),
    ]
    md += ["| " + " | ".join(str(r[c]) for c in COLS) + " |" for r in rows]
    atomic_write_text(OUT / "close_loop.md", "\n".join(md) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--flights", default=",".join(FLIGHTS))
    ap.add_argument("--stride", type=int, default=2)
    ap.add_argument("--max-iter", type=int, default=25)
    ap.add_argument("--candidates", type=int, default=None, help="default: every library effect")
    ap.add_argument("--line", choices=("auto", "massless", "lumped"), default="auto")
    ap.add_argument("--start", choices=("fits", "nominal"), default="fits")
    ap.add_argument("--tables-only", action="store_true", help="rebuild the tables only")
    a = ap.parse_args(argv)
    note = (
        f"This run: line model {a.line} (auto: the declared lumped lines), every {a.stride}. BET "
        "frame, baseline started at "
        + ("fits/results/<flight>.json" if a.start == "fits" else "the nominal parameters")
        + f", LM max {a.max_iter} iterations per refit, "
        + ("every library effect" if a.candidates is None else f"the top {a.candidates}")
        + f" refitted; BIC margin {cl.BIC_MARGIN}. A row from an earlier run keeps that run's "
        "settings (its line column; its report.json). RMS of sim - BET over the fit window; "
        "'after' = the selected (augmented) model; nested_dbic = BIC drop when the spline "
        "discrepancy is fitted on top of the best library effect (> margin: the effect is not "
        "adequate)."
    )
    names = [] if a.tables_only else a.flights.split(",")
    if a.tables_only:
        write_tables(collect_rows(), note)
    for name in names:
        t0 = time.perf_counter()
        flight = cj.load_flight(ROOT / "flights" / name)
        target = fit.target_from_flight(flight, stride=a.stride)
        line = fit.default_line(flight.configuration) if a.line == "auto" else a.line
        start = None
        if a.start == "fits" and (OUT / f"{name}.json").exists():
            start = cj.load_fit(OUT / f"{name}.json", flight=flight).params
        opt = cl.CloseLoopOptions(line=line, max_iter=a.max_iter, n_candidates=a.candidates)
        res = cl.close_loop(target, start=start, options=opt)
        d = OUT / "close_loop" / name
        d.mkdir(parents=True, exist_ok=True)
        doc = res.to_dict() | {"line": line, "stride": a.stride, "max_iter": a.max_iter}
        close_loop_cli.write_json(d / "report.json", doc)
        files = close_loop_cli.make_plots(res, d)
        close_loop_cli.write_text(
            d / "report.md", close_loop_cli.report_markdown(res, files, line=line)
        )
        write_tables(collect_rows(), note)  # every flight's latest report (others' runs too)
        print(f"== {name}: {row(doc)} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
