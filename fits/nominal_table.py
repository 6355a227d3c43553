"""Simulate the seven shipped flights with paper Table 2 aero values and nominal inflation values
(no fitting) and tabulate events, extremes and the RMS difference to the BET.

    python fits/nominal_table.py [--line lumped|massless]   ->  fits/results/nominal_<line>.md
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import cpasjax as cj

ROOT = Path(__file__).resolve().parent.parent
FLIGHTS = ("CDT33", "CDT35", "CDT37", "CDT39", "CDT310", "CDT311", "CDT315")
PAPER = (
    "Paper ranges: bag strip -2.5 s-RC, first motion -2.2, aft edge off -0.4 (Sec. V.B.2); "
    "min pitch -30..-45 deg (VI.E); max pitch rate 30..60 deg/s about 1 s after the gravity turn "
    "(VI.A); "
    "window entry pitch -5..-11 deg (VI.E), window 1.0-4.0 s-RC."
)


def bet_stats(fl, key, t_lo=0.0, t_hi=None, fn=np.nanmin):
    t = fl.bet.time_s
    v = np.where(fl.bet.mask[key], fl.bet.values[key], np.nan)
    sep = fl.events["physical_separation_s"] if t_hi is None else t_hi
    m = (t >= t_lo) & (t < sep)
    return float(fn(v[m]))


def rms(sol, fl, key):
    v = np.asarray(sol.valid) & fl.bet.mask[key]
    d = np.asarray(sol.channels[key])[v] - fl.bet.values[key][v]
    return float(np.sqrt(np.mean(d**2)))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--line", default="lumped", choices=("lumped", "massless"))
    args = ap.parse_args(argv)
    rows = []
    for fid in FLIGHTS:
        fl = cj.load_flight(ROOT / "flights" / fid)
        t0 = time.perf_counter()
        sol = cj.simulate(fl, line=args.line)
        ev = {k: float(v) for k, v in sol.events.items()}
        out = {k: float(v) for k, v in sol.outputs.items()}
        print(
            f"[{fid}] {time.perf_counter() - t0:.1f} s, status {sol.status_message()}", flush=True
        )
        obs = fl.events
        rows.append(
            [
                fid,
                f"{ev['bag_strip_s']:.3f} / {obs['bag_strip_s']:.3f}",
                f"{ev['first_motion_s']:.3f} / {obs['first_motion_s']:.3f}",
                f"{ev['aft_edge_off_s']:.3f} / {obs['aft_edge_off_s']:.3f}",
                f"{ev['ramp_clear_s']:.3f} / 0",
                f"{out['min_pitch_deg']:.1f} / {bet_stats(fl, 'pitch_deg'):.1f}",
                f"{out['max_q_dps']:.1f} / {bet_stats(fl, 'q_dps', fn=np.nanmax):.1f}",
                f"{out['window_entry_pitch_deg']:.1f}, {out['window_entry_q_dps']:.1f}",
                f"{ev['separation_command_s'] - ev['ramp_clear_s']:.2f} / "
                f"{obs['separation_command_s']:.2f}",
                f"{rms(sol, fl, 'pitch_deg'):.2f}",
                f"{rms(sol, fl, 'q_dps'):.2f}",
            ]
        )
    head = [
        "flight",
        "bag strip s (sim/obs)",
        "first motion s",
        "aft edge off s",
        "ramp clear s",
        "min pitch deg",
        "max q deg/s",
        "window entry pitch, q (sim)",
        "sep. command s-RC",
        "RMS pitch deg",
        "RMS q deg/s",
    ]
    md = [
        f"# Nominal simulation of the shipped flights ({args.line} lines, Table 2 aero, nominal "
        "inflation)",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    md += ["| " + " | ".join(r) + " |" for r in rows]
    md += [
        "",
        PAPER,
        "",
        "sim / observed (BET); RMS over the valid BET frames, before any fitting.",
    ]
    out = ROOT / "fits" / "results" / f"nominal_{args.line}.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
