"""Reconstruct all seven flights with the staged gradient fit and tabulate them beside Table 2.

Usage::

    .venv/bin/python fits/reconstruct_all.py [--line auto|massless|lumped] [--max-iter N]
        [--flights CDT33,CDT39] [--out fits/results] [--reuse] [--effect tipoff_moment]

``--line auto`` (default): ``fit.default_line``, the declared lumped-mass lines on every
configuration (``--line massless`` is the paper's simple model: cheaper, biased, and unstable in
its forward sensitivities on backstop_reposition flights). Each fit starts from the cheapest of
the nominal and the Table 2 aero rows (``fit.search_start``). ``--reuse`` keeps an existing
``<out>/<TEST>.json`` fitted with the same line and only fits the others.

``--effect NAME``: the same flights fitted with a close-the-loop library effect switched on
(``close_loop.fit_with_effect``), tabulated beside the declared-model fit in
``<out>/table2_<NAME>.md/.csv`` (per flight ``<out>/<TEST>_<NAME>.json``).

Writes ``<out>/table2.md``, ``<out>/table2.csv`` and one ``<out>/<TEST>.json`` (the fit.json
content) per flight. Uses only the public API (``import cpasjax as cj``, ``from cpasjax import
fit``). Flights of one configuration and line share one compiled residual + Jacobian function.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import time
from pathlib import Path

import cpasjax as cj
from cpasjax import fit
from cpasjax.io.atomic import atomic_write_text, json_safe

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


def _pm(value, sigma, digits):
    if sigma is None:
        return f"{value:.{digits}g} (fixed)"
    return f"{value:.{digits}g} ± {sigma:.2g}"


def _num(v, fmt):
    return "" if v is None else format(v, fmt)


def fit_flight(test_id: str, line: str, max_iter: int, quiet: bool) -> dict:
    flight = cj.load_flight(ROOT / "flights" / test_id)
    if line == "auto":
        line = fit.default_line(flight.configuration)
    print(f"=== {test_id} ({flight.configuration}, {line} line)", flush=True)
    opt = fit.FitOptions(line=line, max_iter=max_iter, verbose=not quiet)
    res = fit.fit(flight, options=opt)
    print(f"=== {test_id}: {res.message}; {res.wall_s:.1f} s", flush=True)
    return res.to_dict() | {"line": line, "configuration": flight.configuration}


def fit_flight_effect(test_id: str, effect: str, line: str, max_iter: int, quiet: bool) -> dict:
    from cpasjax import close_loop

    flight = cj.load_flight(ROOT / "flights" / test_id)
    if line == "auto":
        line = fit.default_line(flight.configuration)
    print(f"=== {test_id} ({flight.configuration}, {line} line) + {effect}", flush=True)
    opt = close_loop.CloseLoopOptions(line=line, max_iter=max_iter, verbose=not quiet)
    res = close_loop.fit_with_effect(flight, effect, options=opt)
    print(f"=== {test_id}: {res.message}; {res.wall_s:.1f} s", flush=True)
    return res.to_dict() | {"line": line, "configuration": flight.configuration}


def effect_table(docs: list[dict], effect: str, out: Path) -> None:
    """Markdown + CSV: Table 2 parameters with the effect on beside the declared-model fit."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    fields = list(docs[0]["effect"]["parameters"]) if docs else []
    head = ["test_id", "line"] + fields + [f"{f}_sigma" for f in fields]
    for _, p, _, _ in COLUMNS:
        head += [f"{p}_declared", p, f"{p}_sigma"]
    head += [
        "rms_q_dps_declared",
        "rms_q_dps",
        "rms_pitch_deg_declared",
        "rms_pitch_deg",
        "delta_bic",
        "converged",
    ]
    w.writerow(head)
    md = [
        f"# Table 2 with `{effect}` switched on (cpasjax fit --effect {effect})",
        "",
        "Each cell: declared-model fit -> fit with the effect (± 1-sigma of the latter). The "
        "declared-model column is the same staged fit as table2.md, rerun inside the effect fit.",
        "",
        "| test | line | "
        + " | ".join(fields)
        + " | "
        + " | ".join(h for h, _, _, _ in COLUMNS)
        + " | RMS pitch (deg) | RMS q (deg/s) | ΔBIC | converged |",
        "|---" * (len(fields) + len(COLUMNS) + 6) + "|",
    ]
    for d in docs:
        eff, par, dm = d["effect"]["parameters"], d["parameters"], d["declared_model"]
        row = [d["flight"], d["line"]]
        row += [json.dumps(eff[f]["value"]) for f in fields]
        row += [json.dumps(eff[f]["sigma"]) for f in fields]
        cells = [f"{d['flight']}", d["line"]]
        for f in fields:
            v, sg = eff[f]["value"], eff[f]["sigma"]
            cells.append(f"{v:.4g} ± {sg:.2g}" if isinstance(v, float) else f"{v}")
        for _, p, _, dig in COLUMNS:
            a, b, sg = dm["parameters"][p], par[p]["value"], par[p]["sigma"]
            row += [f"{a:.6g}", f"{b:.6g}", _num(sg, ".3g")]
            cells.append(f"{a:.{dig}g} -> {_pm(b, sg, dig)}")
        row += [
            f"{dm['rms']['q_dps']:.4g}",
            f"{d['rms']['q_dps']:.4g}",
            f"{dm['rms']['pitch_deg']:.4g}",
            f"{d['rms']['pitch_deg']:.4g}",
            f"{dm['bic'] - d['bic']:.1f}",
            d["converged"],
        ]
        cells += [
            f"{dm['rms']['pitch_deg']:.3f} -> {d['rms']['pitch_deg']:.3f}",
            f"{dm['rms']['q_dps']:.3f} -> {d['rms']['q_dps']:.3f}",
            f"{dm['bic'] - d['bic']:.0f}",
            str(d["converged"]),
        ]
        w.writerow(row)
        md.append("| " + " | ".join(cells) + " |")
    atomic_write_text(out / f"table2_{effect}.csv", buf.getvalue())
    atomic_write_text(out / f"table2_{effect}.md", "\n".join(md) + "\n")
    print(f"wrote {out / f'table2_{effect}.md'} and .csv")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--line", choices=("auto", "massless", "lumped"), default="auto")
    ap.add_argument("--max-iter", type=int, default=25)
    ap.add_argument("--flights", default=",".join(ORDER))
    ap.add_argument("--out", default=str(ROOT / "fits" / "results"))
    ap.add_argument("--reuse", action="store_true", help="keep existing fits with the same line")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument(
        "--summary-only",
        action="store_true",
        help="tabulate the existing <out>/<TEST>.json files as they are (whatever line), fit none",
    )
    ap.add_argument(
        "--effect",
        default="none",
        help="fit with a library effect switched on (e.g. tipoff_moment): writes "
        "<TEST>_<effect>.json and table2_<effect>.md/.csv instead",
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    ref = cj.reference()["tests"]
    if args.effect != "none":
        docs = []
        for test_id in [s.strip() for s in args.flights.split(",") if s.strip()]:
            path = out / f"{test_id}_{args.effect}.json"
            if args.reuse and path.exists():
                print(f"=== {test_id}: reusing {path}", flush=True)
                docs.append(json.loads(path.read_text()))
                continue
            doc = fit_flight_effect(test_id, args.effect, args.line, args.max_iter, args.quiet)
            atomic_write_text(path, json.dumps(json_safe(doc), indent=2) + "\n")
            docs.append(doc)
        effect_table(docs, args.effect, out)
        return 0 if all(d["converged"] for d in docs) else 1
    docs = []
    t_all = time.perf_counter()
    for test_id in [s.strip() for s in args.flights.split(",") if s.strip()]:
        path = out / f"{test_id}.json"
        if args.summary_only:
            if path.exists():
                doc = json.loads(path.read_text())
                cfg = (
                    doc.get("configuration")
                    or cj.load_flight(ROOT / "flights" / test_id).configuration
                )
                docs.append(doc | {"configuration": cfg})
            continue
        if args.reuse and path.exists():
            doc = json.loads(path.read_text())
            cfg = (
                doc.get("configuration") or cj.load_flight(ROOT / "flights" / test_id).configuration
            )
            want = fit.default_line(cfg) if args.line == "auto" else args.line
            if doc.get("line") == want:
                print(f"=== {test_id}: reusing {path} ({want} line)", flush=True)
                docs.append(doc | {"configuration": cfg})
                continue
        doc = fit_flight(test_id, args.line, args.max_iter, args.quiet)
        atomic_write_text(path, json.dumps(json_safe(doc), indent=2) + "\n")
        docs.append(doc)
    wall = time.perf_counter() - t_all

    # CSV: one row per flight, value / sigma / Table 2 per parameter
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    head = ["test_id", "configuration", "line"]
    for _, p, key, _ in COLUMNS:
        head += [p, f"{p}_sigma", f"{p}_sigma_white"] + ([f"{p}_table2"] if key else [])
    head += [
        "rms_pitch_deg",
        "rms_q_dps",
        "rms_ax_g",
        "rms_az_g",
        "rms_line_load_lbf",
        "converged",
        "scaled_gradient",
        "gn_step_sigma",
        "start",
        "iterations",
        "evaluations",
        "wall_s",
        "undetermined",
        "message",
    ]
    w.writerow(head)
    for d in docs:
        tid, par, rms = d["flight"], d["parameters"], d["rms"]
        row = [tid, d["configuration"], d["line"]]
        for _, p, key, _ in COLUMNS:
            row += [
                f"{par[p]['value']:.6g}",
                _num(par[p]["sigma"], ".3g"),
                _num(par[p].get("sigma_white"), ".3g"),
            ]
            if key:
                row.append(ref.get(tid, {}).get(key, ""))
        row += [_num(rms.get(c), ".4g") for c in ("pitch_deg", "q_dps", "ax_g", "az_g")]
        crit = (d.get("convergence") or {}).get("criteria", {})
        row += [
            _num(rms.get("line_load_lbf"), ".4g"),
            d["converged"],
            _num((crit.get("scaled_gradient") or {}).get("value"), ".3g"),
            _num((crit.get("gn_step_sigma") or {}).get("value"), ".3g"),
            (d.get("start_search") or {}).get("chosen", "given"),
            d["iterations"],
            d["evaluations"],
            f"{d['wall_s']:.1f}",
            ";".join(u["name"] for u in d["undetermined"]),
            d["message"],
        ]
        w.writerow(row)
    atomic_write_text(out / "table2.csv", buf.getvalue())

    # Markdown
    lines = sorted({d["line"] for d in docs})
    md = [
        "# Table 2 reconstructed by the staged gradient fit",
        "",
        f"Line model: {', '.join(f'**{x}**' for x in lines)} (per flight below); staged "
        "Levenberg-Marquardt (cpasjax.fit defaults: the inflation stage, then all nine jointly, "
        "and beside it the paper's three stages, the lower end cost kept (rows whose fit.json has "
        "no stage_sequences ran one sequence: see the stages column; a row whose stages end in "
        "'(model-form weights)' was refitted with FitOptions.model_form_weights, off by default: "
        "README 'Model-form weights'); "
        f"max {args.max_iter} iterations per stage, "
        "start from the cheapest Table 2 aero row); values ± 1-sigma, the honest one: the "
        "output-error covariance corrected for the residuals' autocorrelation per channel "
        "(Morelli & Klein) plus the model-form terms (contact constants, line discretisation); "
        "the plain s^2 (J^T W J)^-1 bound is `<param>_sigma_white` in table2.csv. Paper Table 2 "
        "values in brackets (the paper gives no inflation parameters). Converged means the "
        "scaled gradient and the remaining Gauss-Newton step are within tolerance (details "
        "below). Sum of the per-flight fit wall times (compile included): "
        f"{sum(d['wall_s'] for d in docs):.0f} s.",
        "",
        "| test | line | "
        + " | ".join(h for h, _, _, _ in COLUMNS)
        + " | RMS pitch (deg) | RMS q (deg/s) | converged |",
        "|---" * (len(COLUMNS) + 5) + "|",
    ]
    for d in docs:
        tid, par = d["flight"], d["parameters"]
        cells = []
        for _, p, key, dig in COLUMNS:
            c = _pm(par[p]["value"], par[p]["sigma"], dig)
            if key and key in ref.get(tid, {}):
                c += f" [{ref[tid][key]:g}]"
            cells.append(c)
        star = "*" if d["configuration"] == "backstop_reposition" else ""
        star += "" if "start_search" in d else "†"
        md.append(
            f"| {tid}{star} | {d['line']} | "
            + " | ".join(cells)
            + f" | {_num(d['rms'].get('pitch_deg'), '.3f')} | {_num(d['rms'].get('q_dps'), '.3f')}"
            f" | {d['converged']} |"
        )
    md += [
        "",
        "\\* backstop reposition."
        + (
            " † an older fit, kept (before the start search, the honest sigma and the "
            "convergence criteria: its ± is the white Gauss-Newton sigma)."
            if any("start_search" not in d for d in docs)
            else ""
        ),
        "",
        "## Fit details",
        "",
        "| test | start | stages | cost | iterations | evaluations | wall s | s^2 | RMS ax (g) | "
        "RMS az (g) | RMS line load (lbf) | event errors (ms) | worst-determined direction "
        "(relative singular value) | undetermined | message |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d in docs:
        ev = ", ".join(
            f"{k.removesuffix('_s')} {1e3 * v:+.0f}" for k, v in d["event_time_errors_s"].items()
        )
        und = "; ".join(f"{u['name']} ({', '.join(u['reasons'])})" for u in d["undetermined"])
        rms = d["rms"]
        worst = ((d.get("identifiability") or {}).get("worst_directions") or [None])[0]
        wd = (
            "-"
            if worst is None
            else ", ".join(f"{v:+.2f} {k}" for k, v in worst["combination"].items())
            + f" ({worst['relative_singular_value']:.1e})"
        )
        start = (d.get("start_search") or {}).get("chosen", "given")
        stages = ", ".join(dict.fromkeys(s["name"] for s in d.get("stages", []))) or "-"
        md.append(
            f"| {d['flight']} | {start} | {stages} | {_num(d.get('cost'), '.1f')} | "
            f"{d['iterations']} | {d['evaluations']} | "
            f"{d['wall_s']:.1f} | "
            f"{d['residual_variance_s2']:.3g} | {_num(rms.get('ax_g'), '.4f')} | "
            f"{_num(rms.get('az_g'), '.4f')} | {_num(rms.get('line_load_lbf'), '.0f')} | {ev} | "
            f"{wd} | {und or '-'} | {d['message']} |"
        )
    atomic_write_text(out / "table2.md", "\n".join(md) + "\n")
    print(f"wrote {out / 'table2.md'} and {out / 'table2.csv'} ({wall:.0f} s)")
    return 0 if all(d["converged"] for d in docs) else 1


if __name__ == "__main__":
    sys.exit(main())
