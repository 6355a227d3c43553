"""Monte Carlo plots: phase plane with the logic window, scatter, trajectories."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..inference.stats import wilson_interval
from ..io.atomic import atomic_savefig
from .common import HANDOVER_CLASSES, OK
from .draws import lateral_air_velocity_fps
from .prepare import Setup
from .summary import handover_classes, lateral_outputs, outcomes

# ---------------------------------------------------------------------------------------------
# Plots
# ---------------------------------------------------------------------------------------------


#: Colour of each hand-over class in every Monte Carlo figure (CLI plots and notebooks).
CLASS_COLOR = {
    "apex_forward": "tab:orange",
    "heat_shield_forward": "tab:green",
    "over_rotating": "tab:purple",
    "n/a": "0.5",
}


def class_scatter(ax, res: dict, okm: np.ndarray, cls: np.ndarray, interval: bool) -> None:
    """Window-entry pitch (deg) vs pitch rate (deg/s) of the successful cases ``okm``, one colour
    per hand-over class ``cls``; the legend counts each class (and its 95 % Wilson interval of
    the fraction when ``interval``).

    Arguments:
        ax: the matplotlib Axes drawn on.
        res: case results with ``out_window_entry_pitch_deg`` and ``out_window_entry_q_dps``
            (n,).
        okm: (n,) bool, the successful cases.
        cls: (n,) hand-over class of each case (:func:`handover_classes`).
        interval: add each class's Wilson 95 % interval (of its fraction of the successful
            cases) to its legend label.
    """
    for c in HANDOVER_CLASSES:
        m = okm & (cls == c)
        label = f"{c.replace('_', ' ')} ({int(m.sum())}"
        if interval:
            iv = wilson_interval(int(m.sum()), int(okm.sum())) or (math.nan, math.nan)
            label += f"; 95 % {iv[0]:.1%}-{iv[1]:.1%}"
        ax.plot(
            res["out_window_entry_pitch_deg"][m],
            res["out_window_entry_q_dps"][m],
            "o",
            ms=4,
            color=CLASS_COLOR[c],
            label=label + ")",
        )


def _box(ax, pitch_box, rate_box, **kw):
    from matplotlib.patches import Rectangle

    p0, p1 = (float(x) for x in pitch_box)
    q0, q1 = (float(x) for x in rate_box)
    kw.setdefault("ec", "tab:red")
    ax.add_patch(Rectangle((p0, q0), p1 - p0, q1 - q0, fill=False, lw=1.5, **kw))


def _save(fig, path: Path):
    atomic_savefig(fig, path)


def plot_montecarlo(res: dict, s: Setup, plot_dir: Path, max_traj: int = 50) -> list[Path]:
    """Plots of a Monte Carlo run as PNG files in ``plot_dir``.

    ``trajectories_pitch_rate.png``: mated pitch (deg) vs pitch rate (deg/s) from ramp clear to
    physical separation of up to ``max_traj`` kept histories, coloured by hand-over class, with the
    logic window; ``window_entry_scatter.png``: window-entry pitch and rate of the successful cases
    by class (Wilson 95 % intervals of the class fractions); ``histograms.png``: separation
    command time (s from ramp clear), min pitch, max rate, peak extraction-line load (lbf),
    hand-over alpha (deg) and solver steps of the successful cases; a 6-DOF run adds
    ``lateral.png`` (:func:`plot_lateral`).

    Arguments:
        res: the merged case results (:func:`merge_chunks`), with the kept histories.
        s: the run's :class:`Setup` (output grid, logic window, flight).
        plot_dir: output folder.
        max_traj: most histories drawn.

    Returns:
        The paths of the files.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .. import api

    plot_dir = Path(plot_dir)
    ts = api.default_grid(*s.grid_spec)
    oc = outcomes(res)
    cls = handover_classes(res["out_handover_alpha_deg"])
    row = {int(c): i for i, c in enumerate(res["case_index"])}
    paths = []

    fig, ax = plt.subplots(figsize=(7, 5.5))
    for j, c in enumerate(res["traj_case"][:max_traj]):
        i = row[int(c)]
        rc, sep = res["ev_ramp_clear_s"][i], res["ev_physical_separation_s"][i]
        m = (ts >= rc) & (ts <= sep)
        ax.plot(
            res["traj_pitch_deg"][j][m],
            res["traj_q_dps"][j][m],
            lw=0.7,
            color=CLASS_COLOR[cls[i]],
            alpha=0.7,
        )
    okm = oc == OK
    ax.plot(
        res["out_window_entry_pitch_deg"][okm],
        res["out_window_entry_q_dps"][okm],
        "k.",
        ms=3,
        label="window entry",
    )
    _box(ax, s.base_cond.pitch_box_deg, s.base_cond.rate_box_dps, label="logic window")
    for c in HANDOVER_CLASSES:
        ax.plot([], [], color=CLASS_COLOR[c], label=c.replace("_", " "))
    ax.set_xlabel("mated pitch, deg")
    ax.set_ylabel("mated pitch rate, deg/s")
    ax.set_title(
        f"{s.flight.test_id}: ramp clear to separation "
        f"({min(len(res['traj_case']), max_traj)} cases)"
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    paths.append(plot_dir / "trajectories_pitch_rate.png")
    _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(6.5, 5))
    class_scatter(ax, res, okm, cls, interval=True)
    _box(ax, s.base_cond.pitch_box_deg, s.base_cond.rate_box_dps, label="logic window")
    ax.set_xlabel("window-entry pitch, deg")
    ax.set_ylabel("window-entry pitch rate, deg/s")
    ax.set_title(
        f"{s.flight.test_id}: window-entry state of {int(okm.sum())} successful cases "
        f"({s.options.line} lines)",
        fontsize=10,
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    paths.append(plot_dir / "window_entry_scatter.png")
    _save(fig, paths[-1])

    rc = res["ev_ramp_clear_s"]
    panels = (
        ("separation command, s from ramp clear", res["ev_separation_command_s"] - rc),
        ("min pitch, deg", res["out_min_pitch_deg"]),
        ("max pitch rate, deg/s", res["out_max_q_dps"]),
        ("peak extraction-line load, lbf", res["out_peak_line_load_lbf"]),
        ("hand-over |alpha capsule|, deg", res["out_handover_alpha_deg"]),
        ("solver steps", res["steps"].astype(float)),
    )
    fig, axs = plt.subplots(2, 3, figsize=(12, 6.5))
    for ax, (lab, x) in zip(axs.ravel(), panels, strict=True):
        x = np.asarray(x, dtype=float)[okm]
        x = x[np.isfinite(x)]
        if x.size:
            ax.hist(x, bins=max(5, min(40, x.size // 3)), color="tab:blue", alpha=0.8)
        ax.set_xlabel(lab)
        ax.grid(alpha=0.3)
    axs[0, 0].set_ylabel("cases")
    axs[1, 0].set_ylabel("cases")
    fig.suptitle(f"{s.flight.test_id}: {int(okm.sum())} successful of {len(okm)} cases")
    fig.tight_layout()
    paths.append(plot_dir / "histograms.png")
    _save(fig, paths[-1])
    if lateral_outputs(res):
        paths.append(plot_lateral(res, s, okm, cls, plot_dir / "lateral.png"))
    return paths


def lateral_wind_fps(res: dict, s: Setup) -> np.ndarray:
    """Per case, the lateral air velocity from the right, ft/s: the crosswind's component
    S sin(psi) plus the sideslip's V0 tan(beta) (the drawn inputs; 0 where not dispersed).

    Arguments:
        res: case results with the drawn inputs as ``in_<name>``.
        s: the run's :class:`Setup` (the nominal values of the variables not dispersed; V0 the
            flight's velocity where ``velocity_fps`` is not dispersed).

    Returns:
        (n,) numpy array, ft/s (:func:`lateral_air_velocity_fps`).
    """
    n = len(res["case_index"])

    def get(k):
        v = res.get("in_" + k)
        return np.full(n, float(s.nominal[k])) if v is None else np.asarray(v, dtype=float)

    return lateral_air_velocity_fps(
        get("crosswind_speed_fps"),
        get("crosswind_from_deg"),
        get("velocity_fps"),
        get("sideslip_deg"),
    )


def plot_lateral(res: dict, s: Setup, okm, cls, path: Path) -> Path:
    """A 6-DOF run's out-of-plane hand-over: the lateral miss (PTV y, ft) against the lateral
    air velocity from the right (:func:`lateral_wind_fps`), by hand-over class, and histograms
    of the hand-over axis angles (x axis out of the pitch plane, y axis from the horizontal) and
    total angle of attack (deg) of the successful cases ``okm``.
    Returns ``path``.

    Arguments:
        res: merged case results of a 6-DOF run (with the lateral outputs and the inputs).
        s: the run's :class:`Setup`.
        okm: (n,) bool, the successful cases.
        cls: (n,) hand-over class of each case (:func:`handover_classes`).
        path: the PNG file to write.

    Returns:
        ``path``.
    """
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 4, figsize=(16, 4))
    w = lateral_wind_fps(res, s)
    for c in HANDOVER_CLASSES:
        m = okm & (cls == c)
        axs[0].plot(w[m], res["out_handover_y_ft"][m], "o", ms=3, color=CLASS_COLOR[c], label=c)
    axs[0].set_xlabel("lateral air velocity from the right, ft/s")
    axs[0].set_ylabel("lateral miss at hand-over (PTV y, + right), ft")
    axs[0].legend(fontsize=7)
    # the two axis angles rather than the 3-2-1 roll and yaw, which jump by 180 deg near 90 deg
    # pitch (hand-over pitch reaches it in the tail of the distribution)
    panels = (
        ("PTV x axis out of pitch plane (+ right), deg", "out_handover_x_axis_out_of_plane_deg"),
        ("PTV y axis from horizontal (+ right down), deg", "out_handover_y_axis_bank_deg"),
        ("hand-over total angle of attack, deg", "out_handover_alpha_total_deg"),
    )
    for ax, (lab, k) in zip(axs[1:], panels, strict=True):
        x = np.asarray(res[k], dtype=float)[okm]
        x = x[np.isfinite(x)]
        if x.size:
            ax.hist(x, bins=max(5, min(40, x.size // 3)), color="tab:blue", alpha=0.8)
        ax.set_xlabel(lab)
    for ax in axs:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{s.flight.test_id}: out of the plane, {int(okm.sum())} successful cases")
    fig.tight_layout()
    _save(fig, path)
    return path
