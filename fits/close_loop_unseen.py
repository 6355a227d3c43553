"""Close the loop on flights nobody has seen: the synthetic table of issue 14.

Usage::

    .venv/bin/python fits/close_loop_unseen.py [--cases control,tipoff_moment,...]
        [--out fits/results/close_loop_unseen] [--template CDT39] [--stride 1] [--summary-only]

Each case of ``cpasjax.synthetic.UNSEEN_CASES`` (a control flight, each library effect at two
sizes with a non-default time profile, one effect outside the library) is made with the finer
model (``cpasjax.synthetic.FinerModel``: twice the lumped line nodes, ramp contacts x0.5 / x2,
tolerances 1e-9, the sensor noise of meta.json) on the template flight's grid with its Table 2
aero row, then run through ``close_loop.close_loop`` with its defaults (what ``cpasjax
close-loop FLIGHT`` does: declared lumped line, every library effect refitted, selection under
the residuals' noise model). Writes ``<out>/cases.jsonl`` (appended per case; a rerun skips
done cases) and ``<out>/table.md``: verdict, expected, right?, the named effect's size, q RMS
before/after, the share of the excess pitch-rate error removed, wall time. Public API only.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import cpasjax as cj
from cpasjax import close_loop as cl
from cpasjax import fit, synthetic
from cpasjax.io.atomic import atomic_write_text, json_safe

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "fits" / "results" / "close_loop_unseen"


def run_case(name, case, template, truth, finer, problem, seed) -> dict:
    t0 = time.perf_counter()
    syn = finer.flight(template, truth, case.effects_pytree(), seed=seed, test_id=f"unseen-{name}")
    t_truth = time.perf_counter() - t0
    res = cl.close_loop(syn, options=cl.CloseLoopOptions(), problem=problem)
    ie = res.identified_effect
    sigma_q = cl.q_noise_dps(syn)
    aug = res.augmented
    return {
        "case": name,
        "effects": case.effects,
        "expect": case.expect,
        "note": case.note,
        "verdict": ie["name"],
        "qualifier": ie.get("profile") or ie.get("remainder"),
        "right": ie["name"] == case.expect,
        "parameters": {
            k: v
            for k, v in (ie.get("parameters") or {}).items()
            if k not in ("moment_spline_lbf_ft", "force_spline_lbf")
        },
        "significance": ie.get("significance"),
        "q_rms_before_dps": res.baseline.rms["q_dps"],
        "q_rms_after_dps": aug.rms["q_dps"],
        "q_noise_dps": sigma_q,
        "excess_q_share": cl.excess_share(res.baseline.rms, aug.rms, sigma_q),
        "noise_tau_frames": res.noise.tau if res.noise else None,
        "nested_delta_bic": ie.get("nested_discrepancy_delta_bic"),
        "gain_share_in_active_window": (res.nested_shape or {}).get("gain_share_in_active_window"),
        "candidates": [
            {
                "name": c.name,
                "delta_bic": res.baseline.bic - c.bic,
                "z": c.significance.get("z"),
                "excess_q_share": c.significance.get("excess_q_share"),
                "converged": c.converged,
            }
            for c in res.candidates + [res.discrepancy]
        ],
        "line": res.line,
        "truth_wall_s": t_truth,
        "wall_s": res.wall_s,
    }


def _f(x, d=3):
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{d}g}"


def _tie(r: dict) -> str:
    """The two library candidates an "ambiguous" verdict could not tell apart, with their BIC
    gap (under the noise model)."""
    lib = [c for c in r.get("candidates", []) if c["name"] != "spline_discrepancy"]
    a, b = sorted(lib, key=lambda c: -c["delta_bic"])[:2]
    return f"{a['name']} vs {b['name']}: BIC {a['delta_bic'] - b['delta_bic']:.1f} apart"


def table(rows: list[dict]) -> str:
    L = [
        "# Close the loop on unseen synthetic flights",
        "",
        "Finer truth model (2x line nodes, contacts x0.5/x2, tol 1e-9, meta.json noise); "
        "close_loop defaults (lumped line, every library effect refitted, BIC under the "
        "residuals' noise model, significance gates). `python fits/close_loop_unseen.py`.",
        "",
        "| case | truth effect | expected | verdict | right | named size | z (honest) | "
        "q rms before -> after (deg/s) | excess q removed | wall s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        eff = ", ".join(f"{k}={v}" for k, v in r["effects"].items()) or "none"
        size = ", ".join(
            f"{k}={_f(v, 4) if isinstance(v, float) else v}" for k, v in r["parameters"].items()
        )
        z = (r.get("significance") or {}).get("z")
        verdict = r["verdict"] + (f" ({r['qualifier']})" if r.get("qualifier") else "")
        if r["verdict"] == "ambiguous":
            verdict += f" ({_tie(r)})"
        L.append(
            f"| {r['case']} | {eff} | {r['expect']} | {verdict} | "
            f"{'yes' if r['right'] else 'NO'} | {size} | {_f(z)} | "
            f"{r['q_rms_before_dps']:.3f} -> {r['q_rms_after_dps']:.3f} | "
            f"{r['excess_q_share']:.0%} | {r['wall_s']:.0f} |"
        )
    n_ok = sum(r["right"] for r in rows)
    L += ["", f"{n_ok} of {len(rows)} verdicts right."]
    return "\n".join(L) + "\n"


def read_rows(path: Path) -> dict[str, dict]:
    out = {}
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                out[r["case"]] = r
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default=",".join(synthetic.UNSEEN_CASES))
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--template", default="CDT39")
    ap.add_argument("--stride", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--summary-only", action="store_true")
    ap.add_argument(
        "--rerun", action="store_true", help="run the --cases again (their old rows replaced)"
    )
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "cases.jsonl"
    done = read_rows(log)
    names = [n.strip() for n in a.cases.split(",") if n.strip()]
    bad = [n for n in names if n not in synthetic.UNSEEN_CASES]
    if bad:
        print(f"error: unknown case(s) {bad}; known: {list(synthetic.UNSEEN_CASES)}")
        return 2
    if a.rerun and not a.summary_only:
        done = {k: v for k, v in done.items() if k not in names}
        text = "".join(json.dumps(json_safe(r)) + "\n" for r in done.values())
        atomic_write_text(log, text)
    if not a.summary_only:
        flight = cj.load_flight(ROOT / "flights" / a.template)
        template = fit.target_from_flight(flight, stride=a.stride)
        truth = synthetic.table2_truth(flight)
        finer = synthetic.FinerModel()
        problem = cl.make_ext_problem(template)
        for i, n in enumerate(names):
            if n in done:
                continue
            print(f"=== case {n} ({i + 1}/{len(names)})", flush=True)
            seed = a.seed + list(synthetic.UNSEEN_CASES).index(n)
            r = run_case(n, synthetic.UNSEEN_CASES[n], template, truth, finer, problem, seed)
            with log.open("a") as fh:
                fh.write(json.dumps(json_safe(r)) + "\n")
            done[n] = r
            print(
                f"  verdict {r['verdict']} (expected {r['expect']}), q {r['q_rms_before_dps']:.3f}"
                f" -> {r['q_rms_after_dps']:.3f}, {r['wall_s']:.0f} s",
                flush=True,
            )
    rows = [done[n] for n in synthetic.UNSEEN_CASES if n in done]
    atomic_write_text(out / "table.md", table(rows))
    print(f"wrote {out / 'table.md'} ({len(rows)} cases)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
