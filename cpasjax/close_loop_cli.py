"""``cpasjax close-loop FLIGHT_DIR --out DIR``: residual -> missing effect -> add it (issue 5).

Writes ``DIR/report.json`` ({"flight", "baseline": {"rms", "parameters"}, "candidates": [{"name",
"rms", "bic", "parameters"}], "identified_effect": {"name", "parameters", "description"},
"augmented": {"rms", "parameters"}} plus the projection / analysis details) and ``DIR/report.md``
with PNG plots (pitch and pitch rate before / after, residuals vs time with event markers, the
fitted discrepancy moment). Every file is written atomically (temporary file, then os.replace).

Registration (cli.py ``Subcommand`` pattern)::

    Subcommand(name="close-loop", help=CLOSE_LOOP_HELP, add_parser=add_close_loop_parser,
               run=cmd_close_loop)

Exit status: 0 done, 2 bad input (data error, missing folder, bad --params, --out not writable),
3 internal error (:data:`cpasjax.io.inputs.EXIT_TEXT`, from ``cli.main``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .fit_cli import _LABELS
from .io.atomic import atomic_write, atomic_write_json, atomic_write_text
from .io.inputs import (
    EXIT_BAD_INPUT,
    EXIT_OK,
    ascii_int,
    check_flight_model,
    check_out_dir,
    os_error_text,
)

CLOSE_LOOP_HELP = (
    "find the effect the model lacks from a flight's fit residual, add it, and report the error "
    "before and after"
)


def add_close_loop_parser(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cpasjax close-loop`` (the cli.py Subcommand ``add_parser`` hook).

    Arguments:
        parser: the subcommand's (already created) parser; gets FLIGHT_DIR, ``--out``,
            ``--line``, ``--params``, ``--max-iter``, ``--candidates``, ``--stride``,
            ``--t-range`` and ``-q/--quiet``.
    """
    parser.add_argument("flight_dir", metavar="FLIGHT_DIR", help="flight folder")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    parser.add_argument(
        "--line",
        choices=("auto", "massless", "lumped"),
        default="auto",
        help="extraction-line model (default auto: the declared lumped-mass lines; massless is "
        "the paper's simple model: cheaper, but biased by many sigmas on synthetic flights made "
        "with the declared model, README 'Coverage')",
    )
    parser.add_argument(
        "--params",
        metavar="START.json",
        help="baseline start parameters ({name: value} or a fit.json)",
    )
    parser.add_argument(
        "--max-iter",
        type=ascii_int(0, 10_000),
        default=25,
        metavar="N",
        help="LM iteration cap per refit (25; each refit stops at its convergence criteria)",
    )
    parser.add_argument(
        "--candidates",
        type=ascii_int(1, 16),
        default=None,
        metavar="N",
        help="refit only the N library candidates the projection ranks first (default: every "
        "library effect)",
    )
    from .fit_cli import add_data_selection_arguments

    add_data_selection_arguments(parser)
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")


def _error(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically.

    Arguments:
        path: the file (its folder is created if missing).
        text: the content (UTF-8).

    Raises:
        OSError: the file cannot be written.
    """
    atomic_write_text(path, text)


def write_json(path: Path, obj) -> None:
    """Write ``obj`` as JSON (non-finite numbers as null) to ``path`` atomically.

    Arguments:
        path: the file (its folder is created if missing).
        obj: the content (through :func:`cpasjax.io.atomic.json_safe`).

    Raises:
        OSError: the file cannot be written.
    """
    atomic_write_json(path, obj)


def report_dict(result) -> dict:
    """report.json content (schema of the issue, plus details).

    Arguments:
        result: the :class:`cpasjax.close_loop.CloseLoopResult`.

    Returns:
        Its :meth:`~cpasjax.close_loop.CloseLoopResult.to_dict`.
    """
    return result.to_dict()


def make_plots(result, out: Path) -> list[tuple[str, str]]:
    """The close-the-loop figures of ``result`` in ``out`` (pitch before / after, residuals,
    discrepancy), as PNG files written atomically.

    Arguments:
        result: the :class:`cpasjax.close_loop.CloseLoopResult`.
        out: the output folder.

    Returns:
        (file name, caption) per figure: pitch_before_after.png, residuals.png and
        discrepancy.png.

    Raises:
        OSError: a figure cannot be written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import fit

    tg = result.target
    n = tg.n_frames
    t = tg.t_s[:n]
    files = []

    from .fit_cli import mark_events

    first = {}

    def marks(ax):  # event lines; their names above the first axes of each figure
        fig = ax.figure
        mark_events(ax, tg, label=fig not in first)
        first[fig] = True

    def save(fig, name, title):
        path = out / name
        fig.axes[0].set_title(f"{tg.test_id}: {title}", pad=24, fontsize=10)
        fig.tight_layout()
        atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
        plt.close(fig)
        files.append((name, title))

    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, c in zip(axs, ("pitch_deg", "q_dps"), strict=True):
        i = fit.CHANNELS.index(c)
        m = tg.present[i, :n]
        ax.plot(t[m], tg.values[i, :n][m], "k.", ms=2, label="data")
        ax.plot(t, result.baseline.ev.channels[i, :n], "C0", lw=1, label="baseline")
        ax.plot(
            t,
            result.augmented.ev.channels[i, :n],
            "C3",
            lw=1,
            label=f"augmented ({result.augmented.name})",
        )
        ax.set_ylabel(_LABELS[c])
        ax.legend(fontsize=7)
        marks(ax)
    axs[-1].set_xlabel("t - ramp clear, s (dashed: observed events)")
    save(fig, "pitch_before_after.png", "pitch and pitch rate, before / after")

    chans = [c for c in fit.CHANNELS if tg.present[fit.CHANNELS.index(c)].any()]
    fig, axs = plt.subplots(len(chans), 1, figsize=(9, 1.6 * len(chans)), sharex=True)
    for ax, c in zip(np.atleast_1d(axs), chans, strict=True):
        i = fit.CHANNELS.index(c)
        m = tg.present[i, :n]
        for f, col in ((result.baseline, "C0"), (result.augmented, "C3")):
            ax.plot(t[m], (f.ev.channels[i, :n] - tg.values[i, :n])[m], col, lw=0.8, label=f.name)
        ax.axhline(0, color="k", lw=0.5)
        q, _, unit = _LABELS[c].partition(", ")
        ax.set_ylabel(f"{q} (sim - data)\n{unit}", fontsize=8)
        marks(ax)
    np.atleast_1d(axs)[0].legend(fontsize=7)
    np.atleast_1d(axs)[-1].set_xlabel("t - ramp clear, s")
    save(fig, "residuals.png", "residual (sim - data) vs time, baseline and augmented")

    shapes = [("spline discrepancy", result.discrepancy_shape, "C2")]
    if result.nested is not None:
        shapes.append((result.nested.name, result.nested_shape, "C4"))
    fig, axs = plt.subplots(2, 1, figsize=(8, 4.6), sharex=True)
    for label, sh, col in shapes:
        for ax, key, wkey, scale in (
            (axs[0], "moment_lbf_ft", "weights_lbf_ft", 1e3),
            (axs[1], "force_lbf", "force_weights_lbf", 1.0),
        ):
            ax.plot(sh["t_s"], np.asarray(sh[key]) / scale, col, label=label)
            ax.plot(sh["knot_centers_s"], np.asarray(sh[wkey]) / scale, col + "o", ms=3)
    ie = result.identified_effect
    if ie.get("profile") and ie["name"] == "tipoff_moment" and result.nested is not None:
        # the recovered profile: the library Gaussian of the nested fit + its spline moment
        sh, p = result.nested_shape, result.nested.parameters
        t = np.asarray(sh["t_s"])
        z = (t - p["tipoff_center_s"]) / p["tipoff_width_s"]
        m = p["tipoff_moment_lbf_ft"] * np.exp(-0.5 * z * z) + np.asarray(sh["moment_lbf_ft"])
        axs[0].plot(t, m / 1e3, "k", lw=1.4, label="recovered tip-off moment (library + spline)")
    for ax in axs:
        ax.axhline(0, color="k", lw=0.5)
        marks(ax)
    axs[0].set_ylabel("pitch moment, 1000 lbf ft", fontsize=8)
    axs[1].set_ylabel("normal force (body z), lbf", fontsize=8)
    axs[1].set_xlabel("t - ramp clear, s")
    axs[0].legend(fontsize=7)
    save(fig, "discrepancy.png", "fitted discrepancy: spline pitch moment and normal force")
    return files


def _f(v, d=4):
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{d}g}"


def _yn(x) -> str:
    return "" if x is None else ("yes" if x else "no")


def report_markdown(result, files, *, line: str) -> str:
    """report.md of a close-the-loop run: the verdict, RMS before and after, every candidate's BIC,
    size, honest sigma and convergence, the discrepancy, the figures.

    Arguments:
        result: the :class:`cpasjax.close_loop.CloseLoopResult`.
        files: (file name, caption) per figure (:func:`make_plots`), linked at the end.
        line: the line model named in the header ("lumped" or "massless").

    Returns:
        The Markdown text.
    """
    from . import close_loop as cl
    from .close_loop import _fmt_shape

    b, a = result.baseline, result.augmented
    ie = result.identified_effect
    L = [
        f"# Close the loop: {result.test_id}",
        "",
        f"Line model: {line}. N = {result.n_residuals} weighted residuals"
        + (
            ""
            if result.noise is None
            else f", N_eff = {result.noise.n_eff:.0f} under the residuals' noise model (tau "
            + ", ".join(f"{c} {t:.2f}" for c, t in result.noise.tau.items() if c != "events")
            + " frames)"
        )
        + "; BIC = chi^2/tau + k ln N_eff. A named effect also needs its amplitude >= "
        f"{cl.SIGNIFICANCE_SIGMA:g} honest sigmas from zero and >= {cl.MIN_EXCESS_SHARE:.0%} of "
        "the excess pitch-rate error removed.",
        "",
    ]
    title = ie["name"] + (f" (profile {ie['profile']})" if ie.get("profile") else "")
    if ie.get("remainder"):
        title += f" (+ {ie['remainder']})"
    L += ["## Identified effect", "", f"**{title}** — {ie['description']}", ""]
    if ie["name"] == "ambiguous":
        L += [
            f"- {n}: "
            + ", ".join(f"{k} = {_f(v) if isinstance(v, float) else v}" for k, v in p.items())
            for n, p in ie["parameters"].items()
        ]
        L.append("")
    elif ie.get("parameters"):
        L += [
            f"- {k}: {v if not isinstance(v, float) else _f(v)}"
            for k, v in ie["parameters"].items()
            if k not in ("moment_spline_lbf_ft", "force_spline_lbf")
        ]
        L.append("")
    L += [
        "## Error before and after",
        "",
        "| channel | baseline rms | augmented rms |",
        "|---|---|---|",
    ]
    L += [f"| {c} | {_f(b.rms[c])} | {_f(a.rms.get(c))} |" for c in b.rms]
    L += [
        "",
        "## Evidence",
        "",
        "Gauss-Newton projection of the baseline residual onto each "
        "candidate's sensitivity columns (augmented with the 9 base columns):",
        "",
        "| candidate | kind | predicted chi^2 reduction | fraction |",
        "|---|---|---|---|",
    ]
    pr = result.projection
    for k in sorted(pr, key=lambda k: -pr[k]["predicted_chi2_reduction"]):
        L.append(
            f"| {k} | {pr[k]['category']} | {pr[k]['predicted_chi2_reduction']:.1f} | "
            f"{pr[k]['fraction']:.1%} |"
        )
    L += [
        "",
        "Refits (nonlinear LM, base + effect parameters):",
        "",
        "| model | chi^2 | k | BIC | BIC (white) | z (honest) | excess q removed | q rms | "
        "pitch rms | converged |",
        "|---|---|---|---|---|---|---|---|---|---|",
        f"| baseline | {b.chi2:.1f} | {b.k} | {b.bic:.1f} | {_f(b.bic_white, 6)} | | | "
        f"{_f(b.rms['q_dps'])} | {_f(b.rms['pitch_deg'])} | {_yn(b.converged)} |",
    ]
    fits = result.candidates + [result.discrepancy]
    fits += [result.nested] if result.nested is not None else []
    for c in fits:
        sg = c.significance
        z = _f(sg.get("z"), 3) if "z" in sg else ""
        ex = f"{sg['excess_q_share']:.0%}" if "excess_q_share" in sg else ""
        L.append(
            f"| {c.name} | {c.chi2:.1f} | {c.k:.2f} | {c.bic:.1f} | {_f(c.bic_white, 6)} | {z} | "
            f"{ex} | {_f(c.rms['q_dps'])} | {_f(c.rms['pitch_deg'])} | {_yn(c.converged)} |"
        )
    an = result.analysis
    L += ["", "Where the residual concentrates (share of each channel's weighted chi^2):", ""]
    for c, d in an["per_channel"].items():
        L.append(
            f"- {c}: mostly in {d['concentrated_in']} "
            f"({d['segments'][d['concentrated_in']]['share']:.0%}), densest in "
            f"{d['densest']}"
        )
    sp = an["q_spectrum"]
    sh = result.discrepancy_shape
    L += [
        "",
        f"Dominant frequency of the pitch-rate residual after ramp clear: "
        f"{_f(sp['dominant_hz'], 3)} Hz (amplitude ~{_f(sp['amplitude_dps'], 2)} deg/s).",
        "",
        f"Discrepancy (ridge prior sd {sh['prior_sd_lbf_ft']:.0f} lbf ft / "
        f"{sh['force_prior_sd_lbf']:.0f} lbf per weight, effective dof "
        f"{sh['effective_dof']:.2f}): {_fmt_shape(sh)}.",
        "",
    ]
    if result.nested is not None:
        n = result.nested
        best = n.name.split("+")[0]
        bic_best = next(c.bic for c in result.candidates if c.name == best)
        # the verdict close_loop took (with its options' margin), not a re-derivation here
        ie_ = result.identified_effect
        ok = ie_["name"] == best and "profile" not in ie_ and "remainder" not in ie_
        verdict = "adequate" if ok else "not adequate: structure remains"
        if "profile" in ie_:
            verdict += (
                f" inside its own window ({result.nested_shape['gain_share_in_active_window']:.0%}"
                " of the spline's gain): its profile differs from the library form"
            )
        if "remainder" in ie_:
            verdict += (
                f", {1.0 - result.nested_shape['gain_share_in_active_window']:.0%} of the "
                "spline's gain outside the effect's window: a separate, unattributed finding"
            )
        L += [
            f"Adequacy of {best}: the discrepancy fitted on top of it gives BIC {n.bic:.1f} "
            f"against {bic_best:.1f} ({verdict}); "
            f"{_fmt_shape(result.nested_shape)}.",
            "",
        ]
    for name, title in files:
        L += [f"### {title}", "", f"![{title}]({name})", ""]
    return "\n".join(L)


def run_close_loop(args: argparse.Namespace) -> int:
    """``cpasjax close-loop FLIGHT --out DIR``: run :func:`cpasjax.close_loop.close_loop` and write
    report.json, report.md and the figures. Returns the exit status.

    Arguments:
        args: the parsed ``close-loop`` arguments (:func:`add_close_loop_parser`).

    Returns:
        EXIT_OK (0) done, or EXIT_BAD_INPUT (2) after one ``error:`` line on stderr where the
        folder, the flight, ``--params`` or ``--out`` is unusable.

    Raises:
        OSError: writing the outputs fails (``cli.main`` turns it into exit 2).
    """
    import cpasjax as cj

    from . import close_loop as cl
    from .errors import DataError

    out = Path(args.out)
    try:
        check_out_dir(out)
        flight = cj.load_flight(args.flight_dir)
        check_flight_model(flight)
        from .fit_cli import target_of

        target = target_of(args, flight)
        start = None
        if getattr(args, "params", None):
            from .fit_cli import read_start_params

            start = read_start_params(args.params, target.nominal, flight.events["bag_strip_s"])
    except DataError as e:
        _error(str(e))
        return EXIT_BAD_INPUT
    except OSError as e:
        _error(os_error_text(e))
        return EXIT_BAD_INPUT
    from . import log

    opt = cl.CloseLoopOptions(
        line=args.line,
        max_iter=args.max_iter,
        n_candidates=args.candidates,
        verbose=not args.quiet,
        log=log.info,
        log_detail=log.debug,
        progress_bar=True,
    )
    line = opt.line_for(target.configuration)
    log.info(
        f"close-loop {target.test_id}: {line} line, {target.n_frames} frames (the first fit "
        "compiles the simulator and its forward-mode Jacobian: 30-60 s, cached afterwards)"
    )
    res = cl.close_loop(target, start=start, options=opt)
    out.mkdir(parents=True, exist_ok=True)
    log.info("writing report.json")
    from .fit_cli import fit_provenance

    write_json(out / "report.json", report_dict(res) | {"provenance": fit_provenance(args)})
    log.info("writing plots and report.md")
    files = make_plots(res, out)
    write_text(out / "report.md", report_markdown(res, files, line=res.line))
    print(
        f"identified effect: {res.identified_effect['name']}; wrote {out}/report.json, "
        f"report.md ({res.wall_s:.0f} s)",
        flush=True,
    )
    return EXIT_OK


def cmd_close_loop(args: argparse.Namespace) -> int:
    """Run ``cpasjax close-loop`` (the cli.py Subcommand ``run`` hook).

    Arguments:
        args: as :func:`run_close_loop`.

    Returns:
        The exit status (:func:`run_close_loop`).
    """
    return run_close_loop(args)
