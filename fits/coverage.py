"""Coverage study: do the fit's stated sigmas cover the truth on synthetic flights?

Usage::

    .venv/bin/python fits/coverage.py [--n 20] [--out fits/results/coverage]
        [--configurations standard,backstop_reposition] [--line auto|massless|lumped]
        [--effect auto|none|NAME] [--seed 0] [--shard K/N] [--cases I,J,...]

Each case: parameters drawn across the paper's Table 2 (the aero values of one of the seven
tests, each moved by up to AERO_JITTER) and across the ranges of the inflation parameters
(INFLATION_RANGES); a template flight per configuration and altitude (its time grid, sensor
sigmas from meta.json and data coverage: CDT39 / CDT311 standard at 25k / 35k ft, CDT310 /
CDT315 backstop); the synthetic flight made with a model that differs from the fitting model the
way reality does (``cj.variant_system``: twice the lumped line nodes, ramp contact stiffness x0.5
and damping x2, lumped lines, tolerances 1e-9 with the deck phase at 1e-10) plus the white sensor
noise of meta.json; then fitted with the CLI's defaults (``--line auto --effect auto``, i.e. what
``cpasjax fit FLIGHT`` does). Per parameter: z = (fit - truth) / sigma for the honest
(output-error) sigma and, for declared-model fits, the white one.

Writes ``<out>/cases.jsonl`` (one line per case, appended as each finishes: a rerun skips done
cases) and ``<out>/coverage.md`` / ``coverage.json`` (z distribution per parameter, fraction with
|z| <= 2, cases with |z| > 4). Uses only the public API.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

import cpasjax as cj
from cpasjax import close_loop as CL
from cpasjax import fit, synthetic
from cpasjax.io.atomic import atomic_write_text

ROOT = Path(__file__).resolve().parent.parent
TEMPLATES = {
    ("standard", 25): "CDT39",
    ("standard", 35): "CDT311",
    ("backstop_reposition", 25): "CDT310",
    ("backstop_reposition", 35): "CDT315",
}
#: Draws. Aero: one of the paper's Table 2 tests at random, each value moved uniformly by up to
#: AERO_JITTER (Table 2's values come in pairs: Mated_cmq_wake and Mated_cmq differ by 3.7-13.4
#: in every test, and where they are equal D is not defined by the flight at all); inflation:
#: +-15 % about the altitude band's CdS, n 3.5-6, expopen 0.9-1.6, Ck 1.1-1.4 (the reference's
#: nominal 4.5 / 1.2 / 1.2 inside), inflation start within +-50 ms of the observed bag strip.
AERO_KEYS = cj.TABLE2_KEYS
AERO_JITTER = {"cmq_wake": 1.0, "cmq": 1.0, "wake_distance_in": 150.0, "kcm_ptv": 0.1}
INFLATION_RANGES = {"n_fill": (3.5, 6.0), "expopen": (0.9, 1.6), "ck": (1.1, 1.4)}
CDS_FACTOR = (0.85, 1.15)
T_INFLATION_HALF_S = 0.05
TRUTH_MODEL = synthetic.FINER_MODEL
TRUTH_TOL = synthetic.FINER_TOLERANCES


def draw_truth(rng, nominal: cj.Params) -> tuple[cj.Params, str]:
    tests = {k: t for k, t in cj.reference()["tests"].items() if AERO_KEYS["cmq"] in t}
    src = sorted(tests)[int(rng.integers(len(tests)))]
    d = nominal.to_dict()
    for k, key in AERO_KEYS.items():
        d[k] = float(tests[src][key]) + float(rng.uniform(-AERO_JITTER[k], AERO_JITTER[k]))
    for k, (a, b) in INFLATION_RANGES.items():
        d[k] = float(rng.uniform(a, b))
    d["cds_ft2"] = float(nominal.cds_ft2) * float(rng.uniform(*CDS_FACTOR))
    d["t_inflation_s"] = float(nominal.t_inflation_s) + float(
        rng.uniform(-T_INFLATION_HALF_S, T_INFLATION_HALF_S)
    )
    return nominal.replace(**d), src


def make_truth_model() -> synthetic.FinerModel:
    """The finer model (one compiled simulator per configuration)."""
    return synthetic.FinerModel(TRUTH_MODEL, TRUTH_TOL)


def case_plan(n: int, configurations: list[str]) -> list[tuple[str, int]]:
    keys = [k for k in TEMPLATES if k[0] in configurations]
    return [keys[i % len(keys)] for i in range(n)]


def run_case(i, key, args, truth_model, templates, problems, say):
    cfg, alt = key
    fid = TEMPLATES[key]
    flight = templates[fid]
    rng = np.random.default_rng([args.seed, i])
    template = fit.target_from_flight(flight)
    line = fit.default_line(cfg) if args.line == "auto" else args.line
    effect = CL.EVIDENCE_EFFECT.get(cfg, "none") if args.effect == "auto" else args.effect
    say(f"  truth model ({TRUTH_MODEL}) ...")
    for attempt in range(10):
        truth, aero_source = draw_truth(rng, cj.nominal_params_for(flight))
        t0 = time.perf_counter()
        sol, ev = truth_model.simulate(template, truth)
        if int(sol.status) == 0 and bool(sol.window_entered):
            break
        say(
            f"  case {i}: truth draw {attempt} rejected ({sol.status_message()}, window entered "
            f"{bool(sol.window_entered)})"
        )
    else:
        raise RuntimeError(f"case {i}: no valid truth draw in 10 attempts")
    t_truth = time.perf_counter() - t0
    say(f"  truth: {int(sol.steps)} steps, {t_truth:.0f} s; fitting (line {line}, effect {effect})")
    target = fit.target_from_evaluation(template, ev, seed=int(rng.integers(2**31)))
    target = dataclasses.replace(target, test_id=f"synthetic-{i:03d}-{fid}")
    pkey = (cfg, line, effect)
    t0 = time.perf_counter()
    if effect == "none":
        opt = fit.FitOptions(
            line=line, verbose=False, model_form_weights=bool(args.model_form_weights)
        )
        if pkey not in problems:
            problems[pkey] = fit.make_problem(target, opt)
        res = fit.fit(target, options=opt, problem=CL.bind_target(problems[pkey], target))
        values, sigma, white = res.values, res.sigmas, res.sigmas_white
        data_only = res.uncertainty.get("sigma_output_error") or {}
        converged, message = res.converged, res.message
        start_search = None if res.start_search is None else res.start_search.to_dict()
        stages = [st.name for st in res.stages]
        sequences = res.stage_sequences
    else:
        opt = CL.CloseLoopOptions(line=line, verbose=False)
        if pkey not in problems:
            problems[pkey] = CL.make_ext_problem(target, fit.FitOptions(line=line, verbose=False))
        res = CL.fit_with_effect(target, effect, options=opt, problem=problems[pkey])
        values, sigma, white = res.fitted.base_values, res.sigmas, {}
        data_only = {}
        converged, message = res.converged, res.message
        start_search = None
        stages = sequences = None
    wall = time.perf_counter() - t0
    tv = truth.to_dict()
    if getattr(args, "dump", None) and effect == "none":
        dump_end_point(Path(args.dump) / f"case_{i:03d}.npz", res, tv)
    rows = {}
    for k in cj.PARAM_NAMES:
        s, sw, so = sigma.get(k), white.get(k), data_only.get(k)
        err = float(values[k]) - float(tv[k])
        rows[k] = {
            "truth": float(tv[k]),
            "fit": float(values[k]),
            "sigma": s,
            "sigma_output_error": so,
            "sigma_white": sw,
            "z": err / s if s else None,
            "z_output_error": err / so if so else None,
            "z_white": err / sw if sw else None,
        }
    return {
        "case": i,
        "template": fid,
        "aero_from_table2_of": aero_source,
        "configuration": cfg,
        "altitude_kft": alt,
        "line": line,
        "effect": effect,
        "converged": bool(converged),
        "message": message,
        "truth_steps": int(sol.steps),
        "truth_wall_s": t_truth,
        "fit_wall_s": wall,
        "command_frame_search": None if res.frames is None else res.frames.to_dict(),
        "start_search": start_search,
        "stages": stages,
        "stage_sequences": sequences,
        "parameters": rows,
    }


def dump_end_point(path: Path, res, truth: dict) -> None:
    """The fit's end point as arrays, for studying covariance estimators without refitting:
    ``G`` = d(w e)/dx of the free parameters (physical units), ``w``, ``e``, the parameter
    ``names``, ``err`` = fit - truth, and each model-form term's shift at 1 sigma
    (``mf_<name>``)."""
    ev, target = res.final_eval, res.target
    names = list(res.free)
    idx = [cj.PARAM_NAMES.index(k) for k in names]
    x = np.array([res.values[k] for k in cj.PARAM_NAMES])
    u = fit.to_unconstrained(x, target.bounds)
    D = np.asarray(fit.dphysical_du(u, target.bounds))[idx]
    w = res.weights if res.weights is not None else np.asarray(fit.stage_weights(target, "joint"))
    G = (w[:, None] * np.asarray(ev.jac)[:, idx]) / D[None, :]
    mf = {
        f"mf_{k}": np.array([t["shift_at_1_sigma"][n] for n in names])
        for k, t in (res.uncertainty.get("model_form") or {}).items()
        if "shift_at_1_sigma" in t
    }
    err = np.array([res.values[k] - truth[k] for k in names])
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, G=G, w=w, e=np.asarray(ev.e), names=np.array(names), err=err, **mf)


def summarise(cases: list[dict]) -> dict:
    out = {"n_cases": len(cases), "parameters": {}}
    allz, allzw, allzo = [], [], []
    for k in cj.PARAM_NAMES:
        z = np.array(
            [c["parameters"][k]["z"] for c in cases if c["parameters"][k]["z"] is not None]
        )
        zw = np.array(
            [
                c["parameters"][k]["z_white"]
                for c in cases
                if c["parameters"][k]["z_white"] is not None
            ]
        )
        zo = np.array(
            [
                c["parameters"][k].get("z_output_error")
                for c in cases
                if c["parameters"][k].get("z_output_error") is not None
            ]
        )
        allzo += list(zo)
        allz += list(z)
        allzw += list(zw)
        out["parameters"][k] = {
            "n": int(z.size),
            "mean_z": float(np.mean(z)) if z.size else None,
            "sd_z": float(np.std(z, ddof=1)) if z.size > 1 else None,
            "max_abs_z": float(np.max(np.abs(z))) if z.size else None,
            "frac_abs_z_le_2": float(np.mean(np.abs(z) <= 2)) if z.size else None,
            "frac_abs_z_white_le_2": float(np.mean(np.abs(zw) <= 2)) if zw.size else None,
            "frac_abs_z_output_error_le_2": float(np.mean(np.abs(zo) <= 2)) if zo.size else None,
        }
    allz, allzw, allzo = np.array(allz), np.array(allzw), np.array(allzo)
    out["all"] = {
        "n": int(allz.size),
        "frac_abs_z_le_2": float(np.mean(np.abs(allz) <= 2)) if allz.size else None,
        "n_abs_z_gt_4": int(np.sum(np.abs(allz) > 4)),
        "frac_abs_z_white_le_2": float(np.mean(np.abs(allzw) <= 2)) if allzw.size else None,
        "frac_abs_z_output_error_le_2": float(np.mean(np.abs(allzo) <= 2)) if allzo.size else None,
        "n_abs_z_output_error_gt_4": int(np.sum(np.abs(allzo) > 4)),
        "target": ">= 90 % of |z| <= 2 and none above 4 (honest sigma)",
    }
    out["all"]["meets_target"] = bool(
        allz.size and out["all"]["frac_abs_z_le_2"] >= 0.9 and out["all"]["n_abs_z_gt_4"] == 0
    )
    out["converged"] = int(sum(c["converged"] for c in cases))
    return out


def fmt(x, d=2):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{d}f}"


def markdown(summary: dict, cases: list[dict], args) -> str:
    lines_used = sorted({c["line"] for c in cases})
    effects = sorted({c["effect"] for c in cases})
    md = [
        "# Coverage of the fit's sigmas on synthetic flights",
        "",
        f"`python fits/coverage.py --n {args.n} --line {args.line} --effect {args.effect} "
        f"--configurations {args.configurations} --seed {args.seed}"
        + (" --model-form-weights" if getattr(args, "model_form_weights", False) else "")
        + "`",
        "",
        f"- {summary['n_cases']} synthetic flights (templates: "
        + ", ".join(sorted({c["template"] for c in cases}))
        + f"); fitted with line {', '.join(lines_used)}, effect {', '.join(effects)}; "
        f"{summary['converged']} of {summary['n_cases']} converged",
        f"- truth model: lumped lines with {TRUTH_MODEL['line_nodes_factor']}x the nodes, contact "
        f"stiffness x{TRUTH_MODEL['contact_stiffness_factor']}, damping "
        f"x{TRUTH_MODEL['contact_damping_factor']}, tolerances {TRUTH_TOL}; white sensor noise "
        "at the meta.json sigmas",
        f"- all parameters: |z| <= 2 in **{fmt(100 * summary['all']['frac_abs_z_le_2'], 0)} %** "
        f"of {summary['all']['n']} (target >= 90 %), |z| > 4: "
        f"**{summary['all']['n_abs_z_gt_4']}** (target 0); white sigma: "
        + (
            f"{fmt(100 * summary['all']['frac_abs_z_white_le_2'], 0)} %"
            if summary["all"]["frac_abs_z_white_le_2"] is not None
            else "not computed on effect fits"
        ),
        f"- target met: **{summary['all']['meets_target']}**",
        f"- fitted with the start search (`fit.search_start`): "
        f"{sum(1 for c in cases if c.get('start_search'))} of {len(cases)} cases"
        + (
            "; the others were fitted from the template's nominal before the search existed"
            if any(not c.get("start_search") for c in cases)
            else ""
        ),
        "",
        "| parameter | n | mean z | sd z | max abs z | abs z <= 2 | abs z <= 2, data-only sigma "
        "| abs z <= 2, white sigma |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k, r in summary["parameters"].items():
        md.append(
            f"| {k} | {r['n']} | {fmt(r['mean_z'])} | {fmt(r['sd_z'])} | {fmt(r['max_abs_z'])} | "
            f"{fmt(None if r['frac_abs_z_le_2'] is None else 100 * r['frac_abs_z_le_2'], 0)} % | "
            + (
                f"{fmt(100 * r['frac_abs_z_output_error_le_2'], 0)} % | "
                if r.get("frac_abs_z_output_error_le_2") is not None
                else "- | "
            )
            + (
                f"{fmt(100 * r['frac_abs_z_white_le_2'], 0)} % |"
                if r["frac_abs_z_white_le_2"] is not None
                else "- |"
            )
        )
    md += [
        "",
        "| case | template | start | stages | converged | fit s | worst parameter | z |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in cases:
        zs = {k: v["z"] for k, v in c["parameters"].items() if v["z"] is not None}
        worst = max(zs, key=lambda k: abs(zs[k])) if zs else None
        ss = c.get("start_search")
        start = ss["chosen"] if ss else "nominal (no start search)"
        if "stages" not in c:
            stages = "three-stage (before af1dac8)"
        else:
            stages = ", ".join(c["stages"]) if c["stages"] else "-"
        md.append(
            f"| {c['case']} | {c['template']} | {start} | {stages} | {c['converged']} | "
            f"{c['fit_wall_s']:.0f} | "
            f"{worst} | {fmt(zs.get(worst))} |"
        )
    return "\n".join(md) + "\n"


def read_cases(path: Path) -> dict[int, dict]:
    """Case index -> record of ``cases.jsonl`` (empty if there is none yet)."""
    if not path.exists():
        return {}
    cases = [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]
    return {c["case"]: c for c in cases}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--out", default=str(ROOT / "fits" / "results" / "coverage"))
    ap.add_argument("--configurations", default="standard,backstop_reposition")
    ap.add_argument("--line", default="auto", choices=("auto", "massless", "lumped"))
    ap.add_argument("--effect", default="auto")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--dump",
        default=None,
        help="folder: also write each declared-model case's end point (weighted Jacobian, "
        "residual, weights, model-form shifts) as case_NNN.npz",
    )
    ap.add_argument(
        "--model-form-weights",
        action="store_true",
        help="declared-model fits with the model-form weights (FitOptions.model_form_weights, "
        "off in the CLI's defaults; for comparison)",
    )
    ap.add_argument(
        "--no-model-form-weights",
        action="store_true",
        help="the default (kept so that earlier runs' commands still work)",
    )
    ap.add_argument("--summary-only", action="store_true", help="tabulate cases.jsonl only")
    ap.add_argument(
        "--shard",
        default="0/1",
        help="K/N: run only the cases with index %% N == K (N processes share one --out; each "
        "case's draws depend only on --seed and its index)",
    )
    ap.add_argument(
        "--cases",
        default=None,
        help="comma-separated case indices: run only these (with --shard, those of the shard)",
    )
    args = ap.parse_args(argv)
    only = None if args.cases is None else {int(v) for v in args.cases.split(",") if v.strip()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "cases.jsonl"
    done = read_cases(path)

    def say(msg):
        print(msg, file=sys.stderr, flush=True)

    try:
        shard_k, shard_n = (int(v) for v in args.shard.split("/"))
        if not 0 <= shard_k < shard_n:
            raise ValueError
    except ValueError:
        ap.error(f"--shard: expected K/N with 0 <= K < N, got {args.shard!r}")
    configs = [c.strip() for c in args.configurations.split(",") if c.strip()]
    plan = case_plan(args.n, configs)
    if not args.summary_only:
        truth_model = make_truth_model()
        templates = {
            TEMPLATES[k]: cj.load_flight(ROOT / "flights" / TEMPLATES[k]) for k in set(plan)
        }
        problems = {}
        for i, key in enumerate(plan):
            if i in done or i % shard_n != shard_k or (only is not None and i not in only):
                continue
            t0 = time.perf_counter()
            say(f"case {i + 1}/{len(plan)}: {key[0]} {key[1]}k ft ({TEMPLATES[key]} template)")
            c = run_case(i, key, args, truth_model, templates, problems, say)
            done[i] = c
            with path.open("a") as f:
                f.write(json.dumps(c) + "\n")
            zs = {k: v["z"] for k, v in c["parameters"].items() if v["z"] is not None}
            say(
                f"  converged {c['converged']}; fit {c['fit_wall_s']:.0f} s, case "
                f"{time.perf_counter() - t0:.0f} s; z: "
                + ", ".join(f"{k} {v:+.1f}" for k, v in zs.items())
            )
    done = {**read_cases(path), **done}  # other shards may have appended meanwhile
    cases = [done[i] for i in sorted(done) if i < len(plan)]
    summary = summarise(cases)
    atomic_write_text(out / "coverage.json", json.dumps(summary, indent=1) + "\n")
    text = markdown(summary, cases, args)
    atomic_write_text(out / "coverage.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
