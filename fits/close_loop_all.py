"""Close the loop on the shipped flights: residual -> missing effect -> add it (issue 5).

Usage: python fits/close_loop_all.py [--flights CDT39,CDT311,...] [--stride K] [--max-iter N]

Writes fits/results/close_loop.md and .csv (rewritten after every flight, atomically): per flight
the pitch and pitch-rate RMS before and after, the effect found and its fitted size, plus each
flight's report.json under fits/results/close_loop/<flight>/. Massless line throughout.
"""

from __future__ import annotations

import argparse
import csv
import io
import time
from pathlib import Path

import cpasjax as cj
from cpasjax import close_loop as cl
from cpasjax import close_loop_cli, fit
from cpasjax.atomic import atomic_write_text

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
    "top_projection",
    "wall_s",
]


def _size(res: cl.CloseLoopResult) -> str:
    ie = res.identified_effect
    if ie["name"] == "none":
        return ""
    if ie["name"] == "unattributed":
        sh = res.discrepancy_shape
        return f"peak {sh['peak_lbf_ft']:.0f} lbf ft at t-RC {sh['peak_time_s']:+.2f} s"
    return "; ".join(
        f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={[round(x, 3) for x in v]}"
        for k, v in ie["parameters"].items()
    )


def row(res: cl.CloseLoopResult) -> dict:
    b, a = res.baseline.rms, res.augmented.rms
    lib = {k: v for k, v in res.projection.items() if k in cl.LIBRARY}
    top = max(lib, key=lambda k: lib[k]["predicted_chi2_reduction"])
    best = min(res.candidates, key=lambda c: c.bic).name if res.candidates else ""
    return {
        "flight": res.test_id,
        "pitch_rms_before_deg": f"{b['pitch_deg']:.4f}",
        "pitch_rms_after_deg": f"{a['pitch_deg']:.4f}",
        "q_rms_before_dps": f"{b['q_dps']:.4f}",
        "q_rms_after_dps": f"{a['q_dps']:.4f}",
        "effect": res.identified_effect["name"],
        "size": _size(res),
        "delta_bic": f"{res.identified_effect.get('delta_bic', 0.0):.1f}",
        "best_library": best,
        "top_projection": f"{top} ({lib[top]['fraction']:.1%})",
        "wall_s": f"{res.wall_s:.0f}",
    }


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
    ap.add_argument("--max-iter", type=int, default=10)
    ap.add_argument("--candidates", type=int, default=2)
    ap.add_argument("--keep", action="store_true", help="keep rows of other flights in the csv")
    a = ap.parse_args(argv)
    opt = cl.CloseLoopOptions(max_iter=a.max_iter, n_candidates=a.candidates)
    note = (
        f"Massless line, every {a.stride}. BET frame, LM max {a.max_iter} iterations per refit, "
        f"top {a.candidates} projected candidates refitted; BIC margin {cl.BIC_MARGIN}. "
        "RMS of sim - BET over the fit window; 'after' = the selected (augmented) model."
    )
    rows: list[dict] = []
    names = a.flights.split(",")
    old = OUT / "close_loop.csv"
    if a.keep and old.exists():  # rows of flights not rerun now
        with open(old, encoding="utf-8") as fh:
            rows = [r for r in csv.DictReader(fh) if r["flight"] not in names]
    for name in names:
        t0 = time.perf_counter()
        target = fit.target_from_flight(cj.load_flight(ROOT / "flights" / name), stride=a.stride)
        problem = cl.make_ext_problem(target)  # shared simulator: one compile per config
        res = cl.close_loop(target, options=opt, problem=problem)
        close_loop_cli.write_json(OUT / "close_loop" / name / "report.json", res.to_dict())
        rows.append(row(res))
        write_tables(rows, note)
        print(f"== {name}: {rows[-1]} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
