"""``cpasjax fit FLIGHT_DIR --out DIR``: staged gradient-based reconstruction of one flight.

Writes ``DIR/fit.json`` (parameters with sigmas, correlation, RMS, event-time errors, convergence,
stages) and ``DIR/report.md`` with PNG plots (BET vs fit vs start for pitch, pitch rate,
accelerations and line load; pitch vs pitch rate with the separation-logic box; standardized
residuals vs time with the observed events). Every file is written atomically (temporary file in
the same folder, then ``os.replace``).

Registration (cli.py ``Subcommand`` pattern)::

    Subcommand(name="fit", help=FIT_HELP, add_parser=add_fit_arguments, run=cmd_fit)

``add_fit_parser(subparsers)`` does the same on an ``argparse`` sub-parsers object.

Exit status: 0 converged, 1 fit finished without converging (outputs still written, the reason in
fit.json ``message``), 2 bad input (data error, missing folder, bad --params / --free / --effect,
--out not writable), 3 internal error (:data:`cpasjax.io.inputs.EXIT_TEXT`).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from .io.atomic import atomic_savefig, atomic_write_json, atomic_write_text
from .io.inputs import (
    EXIT_BAD_INPUT,
    EXIT_OK,
    EXIT_TEXT,
    add_dof_argument,
    ascii_int,
    run_guarded,
    short,
)
from .io.inputs import EXIT_FAILED as EXIT_NOT_CONVERGED  # 1: a result that did not converge
from .sim_cli import _roll_deg, _vector3

FIT_HELP = "fit the nine reconstruction parameters of a flight (staged Levenberg-Marquardt)"


def add_fit_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cpasjax fit`` (the cli.py Subcommand ``add_parser`` hook).

    Arguments:
        parser: the ``argparse`` parser that gets FLIGHT_DIR, ``--out``, ``--params``, ``--free``,
            ``--line``, ``--dof``, ``--wind-fps``, ``--aircraft-roll-deg``, ``--max-iter``,
            ``--starts``, ``--seed``, ``--effect``, ``--no-model-form``, ``--frame-search``,
            ``--stride``, ``--t-range`` and ``-q`` / ``--quiet``.
    """
    parser.add_argument(
        "flight_dir", metavar="FLIGHT_DIR", help="flight folder (meta.json, bet.csv)"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    parser.add_argument(
        "--params",
        metavar="START.json",
        help='start parameters: {"name": value, ...} or a fit.json (default: reference nominals)',
    )
    parser.add_argument(
        "--free",
        metavar="NAMES",
        help="comma-separated parameters to fit (default: all nine)",
    )
    parser.add_argument(
        "--line",
        choices=("auto", "massless", "lumped"),
        default="auto",
        help="line model (default auto = lumped: the declared lumped-mass lines; massless, "
        "the paper's simple model, is 2-3x cheaper on standard flights but biased by many "
        "sigma (README 'Coverage') and unstable on backstop_reposition flights)",
    )
    add_dof_argument(
        parser,
        "the nine parameters fitted to the pitch-plane channels and the lateral columns the "
        "BET has (roll_deg, yaw_deg, p_dps, r_dps, ay_g, vy_fps), with meta.json's aircraft roll "
        "and yaw rates and the environment of --wind-fps / --aircraft-roll-deg held; the "
        "declared model only: --effect none",
    )
    parser.add_argument(
        "--wind-fps",
        type=_vector3,
        default=None,
        metavar="X,Y,Z",
        help="known steady wind (air-mass velocity over the ground), ft/s, aircraft-carried "
        "axes x forward, y right, z down, held in the fit (default none; a lateral y needs "
        "--dof 6)",
    )
    parser.add_argument(
        "--aircraft-roll-deg",
        type=_roll_deg,
        default=0.0,
        metavar="PHI",
        help="known aircraft roll at release, deg, + right wing down (default 0; needs --dof 6)",
    )
    parser.add_argument(
        "--max-iter",
        type=ascii_int(0, 10_000),
        default=25,
        metavar="N",
        help="LM iterations per stage (25; the joint stage gets 2N)",
    )
    parser.add_argument(
        "--starts",
        type=ascii_int(1, 1000),
        default=1,
        metavar="N",
        help="multi-start check (with --effect none): the staged fit from N starts (the nominal "
        "and N-1 drawn uniformly inside the bounds, --seed), the best one reported, and the "
        "fraction of starts reaching its cost (1e-3 relative) with every parameter within 0.5 "
        "sigma of it (fit.json 'multistart')",
    )
    parser.add_argument(
        "--seed",
        type=ascii_int(0, 2**63 - 1),
        default=0,
        metavar="S",
        help="seed of the --starts draws (0)",
    )
    parser.add_argument(
        "--effect",
        default="auto",
        metavar="NAME",
        help="a close-the-loop library effect to switch on and fit with the nine parameters: "
        "auto (default) = the effect the shipped flights' evidence selects for the flight's "
        "configuration (close_loop.EVIDENCE_EFFECT: tipoff_moment on both configurations; "
        "none when --free is given), none = the declared model, or "
        "a library name",
    )
    parser.add_argument(
        "--no-model-form",
        action="store_true",
        help="sigma from the data only (output-error), without the model-form terms (contact "
        "constants, line discretisation / line model; README 'Uncertainties')",
    )
    parser.add_argument(
        "--frame-search",
        type=int,
        default=2,
        metavar="N",
        help="after the last stage, refit with the separation command held up to N frames "
        "earlier / later (further, up to 10, while each frame is cheaper) and keep a consistent "
        "cheaper one (the cost is piecewise smooth in the 100 Hz command frame; README "
        "'Convergence'); 0 = off (default 2)",
    )
    add_data_selection_arguments(parser)
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")


def parse_t_range(text: str) -> tuple[float, float]:
    """``--t-range A,B`` (s, t-RC) as (A, B), A < B (argparse type).

    Arguments:
        text: the option's value, "A,B" (two numbers of seconds, t-RC).

    Returns:
        (A, B): two finite floats, s t-RC, A < B.

    Raises:
        argparse.ArgumentTypeError: not two numbers, or not finite with A < B.
    """
    parts = [x.strip() for x in str(text).split(",")]
    try:
        a, b = (float(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{short(text)}: expected A,B (two numbers of seconds, t-RC, A < B)"
        ) from None
    if not (math.isfinite(a) and math.isfinite(b) and a < b):
        raise argparse.ArgumentTypeError(f"{short(text)}: expected A,B with finite A < B")
    return a, b


def add_data_selection_arguments(parser: argparse.ArgumentParser) -> None:
    """``--stride`` and ``--t-range`` (fit and close-loop).

    Arguments:
        parser: the command's ``argparse`` parser.
    """
    parser.add_argument(
        "--stride",
        type=ascii_int(1, 1000),
        default=1,
        metavar="K",
        help="fit every K-th BET frame (default 1: every frame; a BET of more than 768 "
        "frames needs K >= frames / 768 or --t-range)",
    )
    parser.add_argument(
        "--t-range",
        type=parse_t_range,
        default=None,
        metavar="A,B",
        help="fit only the BET frames with A <= t <= B (s, t-RC; a negative A needs the = form: "
        "--t-range=-3,6); the observed event times stay in the fit and the simulation still "
        "starts at first motion",
    )


def target_of(args: argparse.Namespace, flight):
    """The fit target of ``flight`` under ``--stride`` / ``--t-range`` and, with ``--dof``,
    ``--wind-fps`` / ``--aircraft-roll-deg`` (the known environment, held in the fit).

    Arguments:
        args: the parsed command line.
        flight: the loaded :class:`~cpasjax.io.flight.Flight`.

    Returns:
        The :class:`~cpasjax.inference.problem.Target`.

    Raises:
        DataError: a lateral wind or an aircraft roll with ``--dof 3``, naming the option.
    """
    import dataclasses

    import equinox as eqx
    import jax.numpy as jnp

    from cpasjax import config
    from cpasjax import fit as F
    from cpasjax.errors import DataError

    dof = int(getattr(args, "dof", 3) or 3)
    target = F.target_from_flight(
        flight,
        stride=int(getattr(args, "stride", 1) or 1),
        t_range_s=getattr(args, "t_range", None),
        dof=dof,
    )
    wind = getattr(args, "wind_fps", None)
    roll = float(getattr(args, "aircraft_roll_deg", 0.0) or 0.0)
    if wind is None and not roll:
        return target
    cond = config.with_wind(target.conditions, wind_fps=wind)
    if roll:
        cond = eqx.tree_at(lambda c: c.aircraft_roll_deg, cond, jnp.asarray(roll))
    if dof == 3:
        try:
            config.check_planar(cond)
        except ValueError as exc:
            opt = "--aircraft-roll-deg" if "roll" in str(exc) else "--wind-fps"
            raise DataError(opt, None, str(exc), "--dof 6, or no lateral input") from None
    return dataclasses.replace(target, conditions=cond)


def environment_doc(args: argparse.Namespace, target) -> dict:
    """fit.json's record of the model's dof and channels and, where given, the environment held
    in the fit (wind, aircraft roll, the aircraft's measured roll / yaw rate tables).

    Arguments:
        args: the parsed command line (``--wind-fps``, ``--aircraft-roll-deg``).
        target: the fitted target (its ``dof``, ``channels`` and ``conditions``).

    Returns:
        dict: ``dof``, ``channels`` and, with ``--dof 6`` or a wind / roll given,
        ``environment`` {wind_fps (3,) ft/s, aircraft_roll_deg, aircraft_roll_rate,
        aircraft_yaw_rate (bool: a non-zero table was used)}.
    """
    out = {"dof": int(target.dof), "channels": list(target.channels)}
    c = target.conditions
    if target.dof == 6 or getattr(args, "wind_fps", None) or getattr(args, "aircraft_roll_deg", 0):
        out["environment"] = {
            "wind_fps": [float(v) for v in np.asarray(c.wind_fps)],
            "aircraft_roll_deg": float(c.aircraft_roll_deg),
            "aircraft_roll_rate": bool(np.any(np.asarray(c.ac_roll_rate_dps) != 0.0)),
            "aircraft_yaw_rate": bool(np.any(np.asarray(c.ac_yaw_rate_dps) != 0.0)),
        }
    return out


def data_selection(args: argparse.Namespace, target) -> dict:
    """fit.json's record of the frames fitted.

    Arguments:
        args: the parsed command line (``stride``, ``t_range``; missing: 1 / None).
        target: the fit :class:`~cpasjax.inference.problem.Target`.

    Returns:
        dict: ``stride``, ``t_range_s`` ([A, B], s t-RC, or None), ``frames`` (the real frames),
        ``first_frame_s`` and ``last_frame_s`` (s t-RC).
    """
    return {
        "stride": int(getattr(args, "stride", 1) or 1),
        "t_range_s": list(args.t_range) if getattr(args, "t_range", None) else None,
        "frames": int(target.n_frames),
        "first_frame_s": float(target.t_s[0]),
        "last_frame_s": float(target.t_s[target.n_frames - 1]),
    }


def add_fit_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``fit`` subcommand to ``subparsers`` (from ``add_subparsers``); also accepts an
    already created parser, to which it adds the arguments.

    Arguments:
        subparsers: the object ``ArgumentParser.add_subparsers()`` returns, or a parser.

    Returns:
        argparse.ArgumentParser: the ``fit`` parser, its default ``run`` :func:`cmd_fit`.
    """
    if hasattr(subparsers, "add_parser"):
        parser = subparsers.add_parser("fit", help=FIT_HELP, description=FIT_HELP)
    else:
        parser = subparsers
    add_fit_arguments(parser)
    parser.set_defaults(run=cmd_fit)
    return parser


def _error(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)


# ---------------------------------------------------------------------------------------------
# atomic writes
# ---------------------------------------------------------------------------------------------


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically.

    Arguments:
        path: the file (parent folders created if missing).
        text: the whole content, written as UTF-8.

    Raises:
        OSError: the file cannot be written (``path`` is left as it was).
    """
    atomic_write_text(path, text)


# ---------------------------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------------------------


def read_start_params(path: str, base, bag_strip_s: float | None = None):
    """Start parameters from ``{"name": value}`` or a fit.json (``parameters.name.value``), each
    checked against its bounds (t_inflation_s around ``bag_strip_s``, default
    ``base.t_inflation_s``: the observed bag strip for nominal parameters).

    Arguments:
        path: the JSON file (``--params``).
        base: the :class:`~cpasjax.config.Params` whose values the parameters the file lacks
            keep.
        bag_strip_s: the observed bag strip, s t-RC (None: ``base.t_inflation_s``).

    Returns:
        :class:`~cpasjax.config.Params`: the start parameters (an ``effect`` in the file is not
        read).

    Raises:
        DataError: the file cannot be read or is not JSON, is not of either form, or a value is
            unknown or out of bounds (:func:`cpasjax.io.inputs.read_params_file`).
    """
    from cpasjax.io.inputs import read_params_file

    strip = float(base.t_inflation_s) if bag_strip_s is None else bag_strip_s
    return read_params_file(path, base, strip, with_effect=False).params


def fit_provenance(args: argparse.Namespace) -> dict:
    """The provenance block of a command's output JSON: the flight folder's files and the
    ``--params`` file hashed (:func:`cpasjax.provenance.provenance`).

    Arguments:
        args: the parsed command line (``flight_dir``; ``params`` where given).

    Returns:
        dict: the provenance block.
    """
    from cpasjax.provenance import flight_inputs, provenance

    inputs = flight_inputs(args.flight_dir)
    if getattr(args, "params", None):
        inputs["params"] = str(args.params)
    return provenance(inputs)


def parse_free(text: str | None):
    """``--free a,b,...`` as a list of parameter names (None: all nine); DataError naming an
    unknown name.

    Arguments:
        text: the ``--free`` value (None: the option was not given).

    Returns:
        list of str (the names, in the given order) or None.

    Raises:
        DataError: naming ``--free``: no names, or a name not in PARAM_NAMES.
    """
    from cpasjax.config import PARAM_NAMES
    from cpasjax.errors import DataError

    if text is None:
        return None
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise DataError("--free", None, "no parameter names", "a comma-separated list")
    for k in names:
        if k not in PARAM_NAMES:
            raise DataError(
                "--free", k, "unknown parameter name", "one of " + ", ".join(PARAM_NAMES)
            )
    return names


# ---------------------------------------------------------------------------------------------
# plots and report
# ---------------------------------------------------------------------------------------------

_LABELS = {
    "pitch_deg": "pitch, deg",
    "q_dps": "pitch rate, deg/s",
    "ax_g": "ax, g",
    "az_g": "az, g",
    "vx_fps": "vx, ft/s",
    "vz_fps": "vz, ft/s",
    "line_load_lbf": "line load, lbf",
    "roll_deg": "roll, deg",
    "yaw_deg": "yaw, deg",
    "p_dps": "roll rate, deg/s",
    "r_dps": "yaw rate, deg/s",
    "ay_g": "ay, g",
    "vy_fps": "vy, ft/s",
}
_EVENT_SHORT = {
    "first_motion_s": "FM",
    "aft_edge_off_s": "AEO",
    "cg_over_edge_s": "CG",
    "ramp_clear_s": "RC",
    "confluence_release_s": "CR",
    "separation_command_s": "cmd",
    "physical_separation_s": "sep",
}


def _savefig(fig, path: Path) -> None:
    atomic_savefig(fig, path, close=False)


def mark_events(ax, target, label: bool = False) -> None:
    """Dashed lines at the observed events of ``target``; with ``label`` their short names
    above the axes, staggered on two rows where neighbours are closer than 4 % of the axis.

    Arguments:
        ax: the matplotlib Axes (x: t-RC, s).
        target: the :class:`~cpasjax.inference.problem.Target` whose observed events
            (``event_obs_s`` where ``event_present``) are drawn.
        label: also write the events' short names (FM, AEO, CG, RC, CR, cmd, sep).
    """
    from cpasjax import fit as F

    t0, t1 = float(target.t_s[0]), float(target.t_s[target.n_frames - 1])
    last, row = -np.inf, 0
    for j, k in enumerate(F.EVENTS):
        if not target.event_present[j]:
            continue
        te = float(target.event_obs_s[j])
        ax.axvline(te, color="green", lw=0.6, ls="--", alpha=0.8)
        if label:
            row = 1 - row if te - last < 0.04 * (t1 - t0) else 0
            last = te
            ax.annotate(
                _EVENT_SHORT[k],
                (te, 1.0 + 0.09 * row),
                xycoords=("data", "axes fraction"),
                fontsize=7,
                ha="center",
                va="bottom",
                color="green",
                annotation_clip=False,
            )


def make_plots(
    result, out: Path, start_label: str = "start", fit_label: str = "fit"
) -> list[tuple[str, str]]:
    """Write the PNGs of a FitResult (or anything with ``target``, ``final_eval`` and
    ``start_eval``) into ``out``; returns [(title, file name)].

    The PNGs: timeseries.png (BET, fit and start per channel, the residual in channel units
    under each), phase.png (pitch vs pitch rate with the separation logic window) and
    residuals.png (standardized residuals of the fit, zero-weight frames grey).

    Arguments:
        result: the :class:`cpasjax.fit.FitResult`, or an object with ``target``, ``final_eval``
            and ``start_eval`` (None: no start curves).
        out: the output folder.
        start_label: the legend label of the start curves.
        fit_label: the legend label of the fit curves.

    Returns:
        list of (title, file name), one per PNG.

    Raises:
        OSError: a PNG cannot be written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cpasjax import api
    from cpasjax import fit as F

    tg = result.target
    n = tg.n_frames
    t = tg.t_s[:n]
    fin, st = result.final_eval, result.start_eval
    files = []
    chans = ["pitch_deg", "q_dps", "ax_g", "az_g"]
    if tg.line_load_instrumented:
        chans.append("line_load_lbf")
    chans += [c for c in tg.channels if c in F.LATERAL_CHANNELS]
    # an overlay per channel with its residual (model - BET, channel units) in a panel under it
    fig, axes = plt.subplots(
        2 * len(chans),
        1,
        figsize=(9, 2.9 * len(chans)),
        sharex=True,
        gridspec_kw={"height_ratios": [2.2, 1.0] * len(chans)},
    )
    for k, c in enumerate(chans):
        ax, rax = axes[2 * k], axes[2 * k + 1]
        i = tg.channels.index(c)
        m = tg.present[i, :n]
        ax.plot(t[m], tg.values[i, :n][m], ".", ms=2, color="0.3", label="BET")
        if st is not None:
            ax.plot(
                t, st.channels[i, :n], "-", lw=1, color="tab:blue", alpha=0.7, label=start_label
            )
        ax.plot(t, fin.channels[i, :n], "-", lw=1.3, color="tab:red", label=fit_label)
        ax.set_ylabel(_LABELS[c])
        for ev, cl in ((st, "tab:blue"), (fin, "tab:red")):
            if ev is None:
                continue
            rm = m & ev.valid[:n]
            rax.plot(t[rm], (ev.channels[i, :n] - tg.values[i, :n])[rm], "-", lw=0.7, color=cl)
        rax.axhline(0.0, color="0.5", lw=0.5)
        rax.set_ylabel("model - BET", fontsize=7)
        rax.tick_params(labelsize=7)
        for a in (ax, rax):
            a.grid(alpha=0.3)
            mark_events(a, tg, label=(k == 0 and a is ax))
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(f"{tg.test_id}: BET vs {fit_label} vs {start_label}", pad=24)
    axes[-1].set_xlabel("t - RC, s (dashed: observed events)")
    fig.tight_layout()
    _savefig(fig, out / "timeseries.png")
    plt.close(fig)
    files.append(("BET vs fit (and vs start)", "timeseries.png"))

    sysm = api.system()
    pb = np.asarray(sysm.pitch_box_deg, dtype=float)
    rb = np.asarray(sysm.rate_box_dps, dtype=float)
    ip, iq = tg.channels.index("pitch_deg"), tg.channels.index("q_dps")
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    m = tg.present[ip, :n] & tg.present[iq, :n]
    ax.plot(tg.values[ip, :n][m], tg.values[iq, :n][m], ".", ms=2, color="0.3", label="BET")
    if st is not None:
        ax.plot(
            st.channels[ip, :n],
            st.channels[iq, :n],
            "-",
            lw=1,
            color="tab:blue",
            alpha=0.7,
            label=start_label,
        )
    ax.plot(
        fin.channels[ip, :n], fin.channels[iq, :n], "-", lw=1.3, color="tab:red", label=fit_label
    )
    ax.add_patch(
        matplotlib.patches.Rectangle(
            (pb[0], rb[0]),
            pb[1] - pb[0],
            rb[1] - rb[0],
            fill=False,
            ec="green",
            lw=1.5,
            label="logic window",
        )
    )
    ax.set_xlabel("pitch, deg")
    ax.set_ylabel("pitch rate, deg/s")
    ax.set_title(f"{tg.test_id}: pitch - pitch rate")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    _savefig(fig, out / "phase.png")
    plt.close(fig)
    files.append(("Pitch vs pitch rate with the separation logic window", "phase.png"))

    fit_chans = [c for c in tg.channels if c != "line_load_lbf" or tg.line_load_instrumented]
    n_ch = len(tg.channels)
    wj = F.stage_weights(tg, "joint")[: n_ch * len(tg.t_s)].reshape(n_ch, -1)
    fig, axes = plt.subplots(len(fit_chans), 1, figsize=(9, 1.7 * len(fit_chans)), sharex=True)
    for ax, c in zip(axes, fit_chans, strict=True):
        i = tg.channels.index(c)
        m = tg.present[i, :n] & fin.valid[:n]
        r = (fin.channels[i, :n] - tg.values[i, :n]) / tg.sigma[i, :n]
        used = m & (wj[i, :n] > 0)
        ax.plot(t[m], np.where(used[m], r[m], np.nan), "-", lw=0.8, color="tab:red")
        ax.plot(t[m & ~used], r[m & ~used], ".", ms=2, color="0.6")
        ax.axhline(0.0, color="0.5", lw=0.5)
        mark_events(ax, tg, label=c == fit_chans[0])
        ax.set_ylabel(c + "\n(fit-BET)/sigma", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{tg.test_id}: standardized residuals of the fit", pad=24)
    axes[-1].set_xlabel("t - RC, s (dashed: observed events; grey: frames with zero weight)")
    fig.tight_layout()
    _savefig(fig, out / "residuals.png")
    plt.close(fig)
    files.append(
        (
            "Standardized residuals vs time (observed events dashed, unweighted frames grey)",
            "residuals.png",
        )
    )
    return files


def profile_plot(profile: dict, out: Path, name: str = "profile.png") -> tuple[str, str]:
    """Cost along the worst-determined direction vs the white parabola (one PNG).

    Arguments:
        profile: the cost profile (:func:`cpasjax.fit.profile_direction`).
        out: the output folder.
        name: the PNG's file name.

    Returns:
        (title, file name).

    Raises:
        OSError: the PNG cannot be written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = [p for p in profile["points"] if p["delta_cost_s2"] is not None]
    a = np.array([0.0] + [p["alpha_sigma"] for p in pts])
    c = np.array([0.0] + [p["delta_cost_s2"] for p in pts])
    o = np.argsort(a)
    aa = np.linspace(min(a.min(), -2), max(a.max(), 2), 101)
    r = profile["honest_over_white"] or 1.0
    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    ax.plot(aa, 0.5 * (aa * r) ** 2, "--", color="0.5", label="linearised (white) parabola")
    ax.plot(aa, 0.5 * aa**2, ":", color="0.3", label="parabola if the honest sigma were white")
    ax.plot(a[o], c[o], "o-", color="C0", label="cost, re-simulated")
    comb = ", ".join(f"{v:+.2f} {k}" for k, v in profile["combination"].items())
    ax.set_title(f"Cost along the worst-determined direction\n{comb}", fontsize=9)
    ax.set_xlabel("displacement along the direction (honest sigma)")
    ax.set_ylabel("cost increase (units of s^2)")
    ax.set_ylim(bottom=min(0.0, float(c.min()) * 1.1))
    ax.set_ylim(top=max(float(c.max()), 2.0) * 1.15)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _savefig(fig, out / name)
    plt.close(fig)
    return ("Cost profile along the worst-determined direction", name)


def identifiability_markdown(ident: dict | None, profile: dict | None) -> list[str]:
    """report.md lines: the worst-determined combinations, then the cost profile.

    Arguments:
        ident: the identifiability dict (its ``worst_directions``), or None.
        profile: the cost profile (:func:`cpasjax.fit.profile_direction`), or None.

    Returns:
        list of str: the lines (none where neither is given).
    """
    md: list[str] = []
    if ident and ident.get("worst_directions"):
        md += ["", "Worst-determined parameter combinations (scaled units):", ""]
        for wd in ident["worst_directions"]:
            comb = ", ".join(f"{v:+.2f} {k}" for k, v in wd["combination"].items())
            md.append(f"- relative singular value {wd['relative_singular_value']:.2e}: {comb}")
    if profile is not None:
        md += profile_markdown(profile)
    return md


def profile_markdown(profile: dict) -> list[str]:
    """report.md lines of the cost profile along the worst-determined direction.

    Arguments:
        profile: the cost profile (:func:`cpasjax.fit.profile_direction`).

    Returns:
        list of str: a heading, a paragraph and a table row per point.
    """
    comb = ", ".join(f"{v:+.2f} {k}" for k, v in profile["combination"].items())
    ratio = profile.get("honest_over_white")
    ratio_text = "undefined (white sigma 0)" if ratio is None else f"{ratio:.2f}"
    md = [
        "",
        "## Cost along the worst-determined direction",
        "",
        f"Direction {comb} (relative singular value "
        f"{profile['relative_singular_value']:.2e}); its honest sigma is "
        f"{ratio_text} x its white sigma. Cost increase in units of s^2 "
        f"(s^2 = {profile['s2']:.4g}) at displacements in honest sigma; the white parabola is what "
        "the linearised, independent-residual model predicts.",
        "",
        "| displacement (honest sigma) | cost increase / s^2 | white parabola / s^2 |",
        "|---|---|---|",
    ]
    for p in profile["points"]:
        md.append(
            f"| {p['alpha_sigma']:+.1f} | {_fmt(p['delta_cost_s2'], 3)} | "
            f"{p['quadratic_white_s2']:.3g} |"
        )
    return md


def _fmt(v, digits=4):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}"


def table2_reference(test_id: str) -> dict[str, float | None]:
    """The paper's Table 2 values of a flight (reference file), by parameter name.

    Arguments:
        test_id: the flight's test id (e.g. "CDT39").

    Returns:
        dict: parameter name -> value (nondimensional, or in for D) for the four Table 2 aero
        parameters; None where the reference file has no value (or no such test).
    """
    from cpasjax import api
    from cpasjax.params import table2_values

    return table2_values(api.reference()["tests"].get(test_id, {}))


def frame_search_text(fs) -> str:
    """One line on the command-frame search (fit.FrameSearch or None).

    Arguments:
        fs: the :class:`cpasjax.fit.FrameSearch`, or None.

    Returns:
        str: "not searched" (None, or no frame), else the frame after ramp clear and every frame
        tried with its cost.
    """
    if fs is None or fs.frame is None:
        return "not searched"
    tried = ", ".join(
        f"{h['frame']}: cost {h['cost']:.2f}" + ("" if h["consistent"] else " (inconsistent)")
        for h in sorted(fs.history, key=lambda h: h["frame"])
    )
    return f"{fs.frame} after ramp clear (tried {tried})"


def start_search_text(ss) -> str:
    """One line on the start search (fit.StartSearch or None).

    Arguments:
        ss: the :class:`cpasjax.fit.StartSearch`, or None (a given start).

    Returns:
        str: the chosen candidate and every candidate's cost.
    """
    if ss is None:
        return "given start (no search)"
    tried = ", ".join(
        f"{lab}: {c:.5g}" if np.isfinite(c) else f"{lab}: failed"
        for lab, c in zip(ss.labels, ss.costs, strict=True)
    )
    return f"{ss.labels[ss.chosen]}, the cheapest of {len(ss.labels)} (cost {tried})"


def report_markdown(result, files, *, line: str, command: str = "", profile=None) -> str:
    """report.md of a reconstruction fit: the Table 2 form with honest and white sigmas, the
    convergence criteria, the start and command-frame searches, identifiability and the figures.

    Arguments:
        result: the :class:`cpasjax.fit.FitResult`.
        files: the figures, (title, file name) pairs (:func:`make_plots`).
        line: the line model, shown in the header.
        command: the command line shown (empty: none).
        profile: the cost profile (:func:`cpasjax.fit.cost_profile`), or None.

    Returns:
        str: the Markdown text, ending with a newline.
    """
    from cpasjax import fit as F
    from cpasjax.config import PARAM_NAMES, PARAM_UNITS

    tg = result.target
    t2 = table2_reference(tg.test_id)
    b = tg.bounds.as_dict()
    start = result.start.to_dict()
    out = [
        f"# Reconstruction fit: {tg.test_id}",
        "",
        f"- configuration: {tg.configuration}; line model: {line}",
        f"- converged: **{result.converged}** ({result.message})",
        f"- simulator status at the result: {result.status}",
        f"- separation command frame: {frame_search_text(result.frames)}",
        f"- start: {start_search_text(result.start_search)}",
        f"- iterations: {result.iterations}; evaluations (residual + Jacobian): "
        f"{result.evaluations}; wall time {result.wall_s:.1f} s (compile included)",
        f"- final cost 0.5 sum (w e)^2 = {result.cost:.6g}; standardized residual variance "
        f"s^2 = {result.s2:.4g}",
    ]
    if command:
        out.append(f"- command: `{command}`")
    out += [
        "",
        "## Parameters",
        "",
        "| parameter | paper name | unit | start | fit | 1-sigma | 1-sigma (white) | bounds "
        "| Table 2 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for k in PARAM_NAMES:
        s = result.sigmas[k]
        sw = result.sigmas_white.get(k)
        out.append(
            f"| {k} | {F.PAPER_NAMES[k]} | {PARAM_UNITS[k]} | {_fmt(start[k])} | "
            f"{_fmt(result.values[k], 5)} | {_fmt(s, 2) if s is not None else 'fixed'} | "
            f"{_fmt(sw, 2) if sw is not None else ''} | "
            f"{_fmt(b[k][0])} .. {_fmt(b[k][1])} | {_fmt(t2.get(k))} |"
        )
    out += [
        "",
        "1-sigma: the output-error bound corrected for coloured residuals (residual "
        "autocorrelation per channel, Morelli & Klein); 1-sigma (white): s^2 (J^T J)^-1, which "
        "assumes independent residuals and is too small when they are coloured.",
    ]
    out += identifiability_markdown(result.uncertainty.get("identifiability"), profile)
    if result.undetermined:
        out += ["", "Not determined by the data:", ""]
        for k, v in result.undetermined.items():
            out.append(f"- {k}: {'; '.join(v)}")
    out += [
        "",
        "## RMS of fit - BET (valid frames in the window)",
        "",
        "| channel | RMS |",
        "|---|---|",
    ]
    out += [f"| {k} | {_fmt(v)} |" for k, v in result.rms.items()]
    out += ["", "## Event times, fit - observed (s)", "", "| event | error |", "|---|---|"]
    out += [f"| {k} | {v:+.4f} |" for k, v in result.event_time_errors_s.items()]
    out += [
        "",
        "## Stages",
        "",
        "| stage | free | iterations | evaluations | cost start | cost end | result | wall s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in result.stages:
        out.append(
            f"| {s.name} | {', '.join(s.free)} | {s.iterations} | {s.evaluations} | "
            f"{s.cost_start:.6g} | {s.cost_end:.6g} | {s.message} | {s.wall_s:.1f} |"
        )
    if result.stage_sequences:
        out += [
            "",
            "Stage sequences run from the start (the lowest end cost is the result):",
            "",
            "| stages run | end cost | converged | taken |",
            "|---|---|---|---|",
        ]
        out += [
            f"| {', '.join(p['ran']) or '-'} | {p['cost']:.6g} | {p['converged']} | "
            f"{'yes' if p['chosen'] else ''} |"
            for p in result.stage_sequences
        ]
    names = result.correlation_names
    if names:
        out += [
            "",
            "## Correlation",
            "",
            "| | " + " | ".join(names) + " |",
            "|---" * (len(names) + 1) + "|",
        ]
        for i, k in enumerate(names):
            out.append(f"| {k} | " + " | ".join(f"{v:+.2f}" for v in result.correlation[i]) + " |")
    out += ["", "## Plots", ""]
    for title, f in files:
        out += [f"### {title}", "", f"![{title}]({f})", ""]
    return "\n".join(out) + "\n"


def table2_text(result, line: str) -> str:
    """The fit as a terminal table in the form of paper Table 2 (+ inflation parameters).

    Arguments:
        result: the :class:`cpasjax.fit.FitResult`.
        line: the line model, shown in the title.

    Returns:
        str: the table and summary lines (RMS, event-time errors, iterations), joined by newlines.
    """
    from cpasjax import fit as F
    from cpasjax.config import PARAM_NAMES, PARAM_UNITS

    tg = result.target
    t2 = table2_reference(tg.test_id)
    head = (
        f"{'parameter':18s} {'paper name':16s} {'unit':8s} {'fit':>11s} {'1-sigma':>9s} "
        f"{'(white)':>9s} {'Table 2':>8s}"
    )
    rows = [
        f"{tg.test_id} reconstruction ({tg.configuration}, {line} line), paper Table 2 form:",
        head,
        "-" * len(head),
    ]
    for k in PARAM_NAMES:
        s = result.sigmas[k]
        sw = result.sigmas_white.get(k)
        ref_v = t2.get(k)
        rows.append(
            f"{k:18s} {F.PAPER_NAMES[k]:16s} {PARAM_UNITS[k]:8s} {result.values[k]:11.5g} "
            f"{('fixed' if s is None else format(s, '.2g')):>9s} "
            f"{('' if sw is None else format(sw, '.2g')):>9s} "
            f"{('' if ref_v is None else format(ref_v, 'g')):>8s}"
        )
    rows.append(
        "1-sigma: output-error bound corrected for coloured residuals (Morelli & Klein); "
        "(white): s^2 (J^T J)^-1, residuals assumed independent"
    )
    worst = (result.uncertainty.get("identifiability") or {}).get("worst_directions") or []
    if worst:
        w0 = worst[0]
        comb = " ".join(f"{v:+.2f} {k}" for k, v in w0["combination"].items())
        rows.append(
            f"worst-determined direction (relative singular value "
            f"{w0['relative_singular_value']:.1e}): {comb}"
        )
    rms = ", ".join(f"{k} {v:.3g}" for k, v in result.rms.items())
    rows.append(f"RMS fit - BET: {rms}")
    ev = ", ".join(
        f"{k.removesuffix('_s')} {1e3 * v:+.0f} ms" for k, v in result.event_time_errors_s.items()
    )
    rows.append(f"event time errors: {ev}")
    rows.append(
        f"{result.iterations} iterations, {result.evaluations} evaluations, "
        f"{result.wall_s:.1f} s wall (compile included)"
    )
    return "\n".join(rows)


# ---------------------------------------------------------------------------------------------
# command
# ---------------------------------------------------------------------------------------------


def run_fit(args: argparse.Namespace) -> int:
    """The work of ``cpasjax fit`` (errors propagate).

    Writes fit.json, report.md and the plots into ``--out`` and prints the Table 2 form; with a
    library effect (``--effect``) it runs :func:`run_effect_fit` instead.

    Arguments:
        args: the parsed command line (:func:`add_fit_arguments`).

    Returns:
        int: EXIT_OK (0) where the fit converged, EXIT_NOT_CONVERGED (1) otherwise.

    Raises:
        DataError: bad input: ``--out`` not writable, the flight's data, ``--params``,
            ``--free``, ``--max-iter`` < 0, ``--effect`` (not a library effect, or with
            ``--dof 6``, ``--starts`` > 1 or ``--free``), a lateral wind or roll with ``--dof 3``.
        FileNotFoundError: FLIGHT_DIR does not exist (NotADirectoryError: not a folder).
        OSError: an output cannot be written.
    """
    import cpasjax as cj
    from cpasjax import fit as F
    from cpasjax.io.inputs import check_flight_model, check_out_dir
    from cpasjax.model.effects import EFFECT_PARAMS

    check_out_dir(args.out)
    flight = cj.load_flight(args.flight_dir)
    check_flight_model(flight)
    target = target_of(args, flight)
    start = None
    if args.params:
        start = read_start_params(
            args.params, cj.nominal_params_for(flight), flight.events["bag_strip_s"]
        )
    free = parse_free(args.free)
    if args.max_iter < 0:
        raise cj.DataError("--max-iter", None, f"is {args.max_iter}", "an integer >= 0")
    line = cj.api.resolve_line(args.line, flight.configuration)
    effect = args.effect
    dof = int(getattr(args, "dof", 3) or 3)
    if dof == 6 and effect not in ("auto", "none"):
        raise cj.DataError(
            "--effect", None, f"{short(effect)} with --dof 6 (effects are planar)", "--effect none"
        )
    if dof == 6:
        effect = "none"
    if effect == "auto":
        from cpasjax.close_loop import EVIDENCE_EFFECT

        effect = "none" if free is not None else EVIDENCE_EFFECT.get(flight.configuration, "none")
    if effect != "none" and effect not in EFFECT_PARAMS:
        raise cj.DataError(
            "--effect",
            None,
            f"{short(effect)} is not a library effect",
            "auto, none or one of " + ", ".join(EFFECT_PARAMS),
        )
    starts = getattr(args, "starts", 1)
    if effect != "none" and starts > 1:
        raise cj.DataError(
            "--starts", None, "works on the declared model only", "--effect none with --starts"
        )
    if effect != "none":
        args.effect = effect
        if free is not None:
            raise cj.DataError("--free", None, "cannot be combined with --effect", "one of them")
        return run_effect_fit(args, target, start, line)
    opt = F.FitOptions(**_option_kwargs(args, line), dof=dof)
    multi = None
    if starts > 1:
        multi = F.multistart(
            target, starts, seed=getattr(args, "seed", 0), start=start, free=free, options=opt
        )
        result = multi.results[multi.best]
    else:
        result = F.fit(target, start=start, free=free, options=opt)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = result.to_dict() | {"line": line, "data_selection": data_selection(args, target)}
    doc |= environment_doc(args, target)
    if multi is not None:
        doc["multistart"] = multi.to_dict()
    profile = None
    if result.free and result.final_eval is not None and int(result.status) == 0:
        opt.say("cost profile along the worst-determined direction")
        profile = F.cost_profile(result, options=opt)
        doc["identifiability"]["profile"] = profile
    doc["provenance"] = fit_provenance(args)
    atomic_write_json(out / "fit.json", doc)
    files = make_plots(result, out)
    if profile is not None:
        files.append(profile_plot(profile, out))
    cmd = "cpasjax fit " + " ".join(
        str(a)
        for a in (
            [args.flight_dir, "--out", args.out]
            + (["--params", args.params] if args.params else [])
            + (["--free", args.free] if args.free else [])
            + ["--line", args.line, "--max-iter", args.max_iter]
            + (["--dof", dof] if dof != 3 else [])
            + (["--wind-fps", ",".join(f"{v:g}" for v in args.wind_fps)] if args.wind_fps else [])
            + (["--aircraft-roll-deg", args.aircraft_roll_deg] if args.aircraft_roll_deg else [])
            + ["--effect", "none"]
            + (["--starts", starts, "--seed", getattr(args, "seed", 0)] if starts > 1 else [])
            + (["--stride", args.stride] if int(getattr(args, "stride", 1) or 1) != 1 else [])
            + (
                ["--t-range=" + ",".join(f"{v:g}" for v in args.t_range)]
                if getattr(args, "t_range", None)
                else []
            )
            + (
                ["--frame-search", args.frame_search]
                if getattr(args, "frame_search", 2) != 2
                else []
            )
            + (["--no-model-form"] if getattr(args, "no_model_form", False) else [])
        )
    )
    write_text_atomic(
        out / "report.md",
        report_markdown(result, files, line=line, command=cmd, profile=profile),
    )
    print(table2_text(result, line))
    if multi is not None:
        print(
            f"multi-start: {round(multi.fraction * starts)} of {starts} starts reach the best "
            f"optimum ({multi.fraction:.0%}; cost within 1e-3, "
            "parameters within 0.5 sigma)"
        )
    state = "" if result.converged else "NOT CONVERGED: "
    print(
        f"{result.test_id}: {state}{result.message}; wrote {out / 'fit.json'}, {out / 'report.md'}"
    )
    return EXIT_OK if result.converged else EXIT_NOT_CONVERGED


def effect_table2_text(res, doc: dict, line: str) -> str:
    """An effect fit as a terminal table in the form of paper Table 2, the declared-model fit and
    the effect's fields beside it.

    Arguments:
        res: the :func:`cpasjax.close_loop.fit_with_effect` result.
        doc: its fit.json document (``res.to_dict()``; ``effect.parameters``: field -> value,
            sigma, unit).
        line: the line model, shown in the title.

    Returns:
        str: the table and summary lines (RMS, BIC, event-time errors), joined by newlines.
    """
    from cpasjax import fit as F
    from cpasjax.config import PARAM_NAMES, PARAM_UNITS

    t2 = table2_reference(res.test_id)
    head = (
        f"{'parameter':22s} {'paper name':16s} {'unit':8s} {'declared':>10s} {'with effect':>12s}"
        f" {'1-sigma':>9s} {'Table 2':>8s}"
    )
    rows = [
        f"{res.test_id} reconstruction with {res.effect} ({res.target.configuration}, {line} "
        "line), paper Table 2 form:",
        head,
        "-" * len(head),
    ]
    for k in PARAM_NAMES:
        ref_v = t2.get(k)
        rows.append(
            f"{k:22s} {F.PAPER_NAMES[k]:16s} {PARAM_UNITS[k]:8s} "
            f"{res.baseline.base_values[k]:10.5g} {res.fitted.base_values[k]:12.5g} "
            f"{_fmt(res.sigmas.get(k), 2):>9s} {('' if ref_v is None else format(ref_v, 'g')):>8s}"
        )
    for f, d in doc["effect"]["parameters"].items():
        vals = d["value"] if isinstance(d["value"], list) else [d["value"]]
        sigs = d["sigma"] if isinstance(d["sigma"], list) else [d["sigma"]]
        for i, (v, sg) in enumerate(zip(vals, sigs, strict=True)):
            name = f if len(vals) == 1 else f"{f}[{i}]"
            rows.append(
                f"{name:22s} {'(effect)':16s} {d['unit']:8s} {0.0:10.5g} {v:12.5g} "
                f"{_fmt(sg, 2):>9s}"
            )
    b, a = res.baseline.rms, res.fitted.rms
    rows.append(
        "RMS fit - BET, declared -> with effect: "
        + ", ".join(f"{c} {b[c]:.3g} -> {a[c]:.3g}" for c in a)
    )
    rows.append(f"BIC {res.baseline.bic:.1f} -> {res.fitted.bic:.1f}")
    ev = ", ".join(
        f"{k.removesuffix('_s')} {1e3 * v:+.0f} ms" for k, v in res.event_time_errors_s.items()
    )
    rows.append(f"event time errors: {ev}")
    rows.append(f"{res.evaluations} evaluations, {res.wall_s:.1f} s wall (compile included)")
    return "\n".join(rows)


def _option_kwargs(args, line: str) -> dict:
    """The options ``cpasjax fit`` gives FitOptions and, with ``--effect``, CloseLoopOptions."""
    from cpasjax import log

    return dict(
        line=line,
        max_iter=args.max_iter,
        verbose=not args.quiet,
        log=log.info,
        log_detail=log.debug,
        progress_bar=True,
        model_form=not getattr(args, "no_model_form", False),
        frame_search=getattr(args, "frame_search", 2),
    )


def run_effect_fit(args: argparse.Namespace, target, start, line: str) -> int:
    """``cpasjax fit --effect NAME``: the declared-model fit, then the nine parameters and the
    effect's fields jointly (:func:`cpasjax.close_loop.fit_with_effect`); fit.json gains
    "effect" and "declared_model". Returns the exit status (0 converged, 1 not).

    Arguments:
        args: the parsed command line (``effect``: a library effect name; ``out`` and the
            options of :func:`add_fit_arguments`).
        target: the fit :class:`~cpasjax.inference.problem.Target`.
        start: the start :class:`~cpasjax.config.Params` of the declared-model fit (None: the
            options' start search, else the target's nominal parameters).
        line: the line model ("lumped" or "massless").

    Returns:
        int: EXIT_OK (0) converged, EXIT_NOT_CONVERGED (1) not.

    Raises:
        DataError: ``args.effect`` is not a library effect.
        OSError: an output cannot be written.
    """
    from cpasjax import close_loop as CL

    opt = CL.CloseLoopOptions(**_option_kwargs(args, line))
    res = CL.fit_with_effect(target, args.effect, start=start, options=opt)
    return write_effect_fit(res, opt, args, line)


def write_effect_fit(res, opt, args: argparse.Namespace, line: str) -> int:
    """The outputs of ``cpasjax fit --effect`` for the result ``res`` of
    :func:`cpasjax.close_loop.fit_with_effect` (run with ``opt``): fit.json, report.md with the
    cost profile along the worst-determined direction, the plots, and the Table-2 terminal table,
    in ``args.out``. Returns the exit status (0 converged, 1 not).

    Arguments:
        res: the :func:`cpasjax.close_loop.fit_with_effect` result.
        opt: the :class:`cpasjax.close_loop.CloseLoopOptions` it ran with (its progress output).
        args: the parsed command line (``out``, ``flight_dir``, ``params``, ``stride``,
            ``t_range``).
        line: the line model, recorded in fit.json and the report.

    Returns:
        int: EXIT_OK (0) converged, EXIT_NOT_CONVERGED (1) not.

    Raises:
        OSError: an output cannot be written.
    """
    from types import SimpleNamespace

    from cpasjax import close_loop as CL
    from cpasjax.config import PARAM_NAMES, PARAM_UNITS

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = res.to_dict() | {"line": line, "data_selection": data_selection(args, res.target)}
    doc |= environment_doc(args, res.target)
    profile = None
    if int(res.fitted.ev.status) == 0 and doc.get("identifiability"):
        opt.say("cost profile along the worst-determined direction")
        profile = CL.effect_cost_profile(res)
        doc["identifiability"]["profile"] = profile
    doc["provenance"] = fit_provenance(args)
    atomic_write_json(out / "fit.json", doc)
    files = make_plots(
        SimpleNamespace(target=res.target, final_eval=res.fitted.ev, start_eval=res.baseline.ev),
        out,
        start_label="declared model",
        fit_label=f"with {res.effect}",
    )
    if profile is not None:
        files.append(profile_plot(profile, out))
    md = [
        f"# Reconstruction fit with `{res.effect}`: {res.test_id}",
        "",
        f"- line model: {line}; converged: **{res.converged}** ({res.message}); "
        f"{res.evaluations} evaluations; {res.wall_s:.1f} s wall (compile included)",
        f"- effect: {doc['effect']['description']}",
        f"- BIC {res.fitted.bic:.1f} (declared model {res.baseline.bic:.1f})",
        f"- separation command frame: {frame_search_text(res.frames)}",
        "",
        "| parameter | unit | declared model | with effect | 1-sigma |",
        "|---|---|---|---|---|",
    ]
    for k in PARAM_NAMES:
        md.append(
            f"| {k} | {PARAM_UNITS[k]} | {_fmt(res.baseline.base_values[k], 5)} | "
            f"{_fmt(res.fitted.base_values[k], 5)} | {_fmt(res.sigmas.get(k), 2)} |"
        )
    for f, d in doc["effect"]["parameters"].items():
        md.append(f"| {f} | {d['unit']} | 0 | {d['value']} | {d['sigma']} |")
    md += [
        "",
        "1-sigma: the output-error bound corrected for coloured residuals (Morelli & Klein); "
        "fit.json also gives sigma_white, the independent-residual bound.",
    ]
    md += identifiability_markdown(doc.get("identifiability"), profile)
    md += ["", "| RMS | declared model | with effect |", "|---|---|---|"]
    for c, v in res.fitted.rms.items():
        md.append(f"| {c} | {_fmt(res.baseline.rms.get(c))} | {_fmt(v)} |")
    md += ["", "## Plots", ""]
    for title, f in files:
        md += [f"### {title}", "", f"![{title}]({f})", ""]
    write_text_atomic(out / "report.md", "\n".join(md) + "\n")
    print(effect_table2_text(res, doc, line))
    state = "" if res.converged else "NOT CONVERGED: "
    print(f"{res.test_id}: {state}{res.message}; wrote {out / 'fit.json'}, {out / 'report.md'}")
    return EXIT_OK if res.converged else EXIT_NOT_CONVERGED


def cmd_fit(args: argparse.Namespace) -> int:
    """``cpasjax fit``: returns the exit status (:data:`cpasjax.io.inputs.EXIT_TEXT`): data errors
    and unusable paths -> one line on stderr, 2; an internal error -> one line, 3.

    Arguments:
        args: the parsed command line (:func:`add_fit_arguments`; ``debug``: the traceback of an
            internal error).

    Returns:
        int: 0 converged, 1 not converged, 2 bad input, 3 internal error, 130 interrupted.
    """
    return run_guarded(lambda: run_fit(args), debug=bool(getattr(args, "debug", False)))


def main(argv=None) -> int:
    """Stand-alone entry (``python -m cpasjax.fit_cli ...``) until cli.py registers ``fit``.

    Arguments:
        argv: the command-line arguments (None: ``sys.argv[1:]``).

    Returns:
        int: :func:`cmd_fit`'s exit status, or argparse's where it exits while parsing (0 for
        ``--help``, 2 for a usage error).
    """
    parser = argparse.ArgumentParser(
        prog="cpasjax fit",
        description=FIT_HELP,
        epilog=EXIT_TEXT.format(one="the fit finished without converging (outputs written)"),
    )
    add_fit_arguments(parser)
    parser.add_argument("--debug", action="store_true", help="traceback of an internal error")
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else EXIT_BAD_INPUT
    return cmd_fit(args)


if __name__ == "__main__":
    sys.exit(main())
