"""Writers (CSV/JSON, atomic) and standard plots of a simulation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..model.simulate import CHANNELS, STATUS, Solution, handover_class
from ..provenance import flight_inputs, provenance
from .atomic import atomic_savefig, atomic_write_text, json_safe
from .flight import BET_LATERAL_COLUMNS, Flight
from .tables import csv_text

EVENT_NAMES = (
    "bag_strip_s",
    "first_motion_s",
    "aft_edge_off_s",
    "cg_over_edge_s",
    "ramp_clear_s",
    "confluence_release_s",
    "window_entry_s",
    "separation_command_s",
    "physical_separation_s",
    "programmer_line_stretch_s",
    "end_s",
)
_FMT = {
    "time_s": "{:.3f}",
    "pitch_deg": "{:.3f}",
    "q_dps": "{:.3f}",
    "ax_g": "{:.4f}",
    "az_g": "{:.4f}",
    "vx_fps": "{:.2f}",
    "vz_fps": "{:.2f}",
    "x_ft": "{:.1f}",
    "alt_ft": "{:.1f}",
    "line_load_lbf": "{:.0f}",
}
#: The optional lateral columns of a 6-DOF run (docs/flight_format.md), after the BET columns.
LATERAL = BET_LATERAL_COLUMNS
#: Hand-over outputs of a 6-DOF solution (``Solution.outputs``; none in the planar model): PTV
#: roll and yaw (3-2-1, deg: singular at 90 deg pitch, where they jump by 180 deg), total angle
#: of attack (deg), the lateral miss (PTV y, ft) and two angles defined at every attitude: the
#: PTV's body x axis out of the vertical pitch plane (deg, + toward the right) and its body y
#: (pitch) axis from the horizontal (deg, + right side down), both level frame, 0 in the plane.
HANDOVER_LATERAL = (
    "handover_roll_deg",
    "handover_yaw_deg",
    "handover_alpha_total_deg",
    "handover_y_ft",
    "handover_x_axis_out_of_plane_deg",
    "handover_y_axis_bank_deg",
)
_FMT.update(
    roll_deg="{:.3f}",
    yaw_deg="{:.3f}",
    p_dps="{:.3f}",
    r_dps="{:.3f}",
    ay_g="{:.4f}",
    vy_fps="{:.2f}",
)


def trajectory_csv(sol: Solution) -> str:
    """The trajectory as CSV text (trajectory.csv), one row per output frame.

    Columns ``time_s`` (s, t-RC axis) then :data:`CHANNELS` (units in the names; vx / vz in the
    earth frame, x forward, z down; see :class:`Solution`), with a fixed number of decimals per
    column; a 6-DOF run adds the :data:`LATERAL` columns (roll and yaw: 3-2-1 Euler angles,
    deg; p, r body rates, deg/s; ay body-axis specific force, g; vy earth frame, ft/s). A cell is
    empty where the frame is not valid or the value is not finite.

    Arguments:
        sol: a single run's :class:`Solution` (not a vmapped batch): ``t_s`` (N,), ``valid``
            (N,) and the written ``channels`` (N,) each.

    Returns:
        str: the CSV text (header row, then N rows; ``\\n`` line ends, :func:`csv_text`).
    """
    t = np.asarray(sol.t_s)
    valid = np.asarray(sol.valid)
    names = CHANNELS + tuple(c for c in LATERAL if c in sol.channels)
    cols = {c: np.asarray(sol.channels[c]) for c in names}
    rows = (
        [_FMT["time_s"].format(t[i])]
        + [
            _FMT[c].format(cols[c][i]) if valid[i] and np.isfinite(cols[c][i]) else ""
            for c in names
        ]
        for i in range(len(t))
    )
    return csv_text(("time_s",) + names, rows)


def events_dict(sol: Solution) -> dict:
    """Events and derived outputs of a simulation as a JSON-ready dict (events.json).

    Arguments:
        sol: a single run's :class:`Solution` (its ``events``, ``outputs``, ``window_entered``,
            ``status`` and ``steps``).

    Returns:
        dict: the :data:`EVENT_NAMES` times (s, t-RC axis), ``min_pitch_deg``, ``max_q_dps``
        (deg/s), window entry (flag, pitch deg, rate deg/s), hand-over alpha (deg), class, pitch
        (deg) and rate (deg/s), ``peak_loads_lbf`` (extraction line, reposition line, sling per
        leg; lbf), the status text and the solver steps, and for a 6-DOF solution
        :data:`HANDOVER_LATERAL`; None for a non-finite number.
    """
    ev = {k: json_safe(float(sol.events[k])) for k in EVENT_NAMES}
    out = dict(ev)
    o = {k: json_safe(float(v)) for k, v in sol.outputs.items()}
    out.update(
        {
            "min_pitch_deg": o["min_pitch_deg"],
            "max_q_dps": o["max_q_dps"],
            "window_entered": bool(sol.window_entered),
            "window_entry_pitch_deg": o["window_entry_pitch_deg"],
            "window_entry_q_dps": o["window_entry_q_dps"],
            "handover_alpha_deg": o["handover_alpha_deg"],
            "handover_class": handover_class(o["handover_alpha_deg"]),
            "handover_pitch_deg": o["handover_pitch_deg"],
            "handover_q_dps": o["handover_q_dps"],
            "peak_loads_lbf": {
                "extraction_line": o["peak_line_load_lbf"],
                "reposition_line": o["peak_reposition_line_lbf"],
                "sling_per_leg": o["peak_sling_lbf"],
            },
            "status": STATUS.get(int(sol.status), "unknown"),
            "solver_steps": int(sol.steps),
        }
    )
    out.update({k: o[k] for k in HANDOVER_LATERAL if k in o})  # 6-DOF
    return out


def write_simulation(
    sol: Solution,
    out_dir: Path,
    flight: Flight | None = None,
    params: dict | None = None,
    inputs: dict | None = None,
) -> dict:
    """Write trajectory.csv, events.json (simulated and observed events, the parameters, the
    provenance block with ``inputs`` {label: path} hashed beside the flight's files) and the
    plots of a simulation into ``out_dir``; returns the events dict.

    events.json holds ``flight`` (the test id, or null), ``parameters``, the
    :func:`events_dict` entries, ``observed`` (the flight's events, s t-RC; only with a flight)
    and ``provenance``; the plots (:func:`plot_simulation`) go to ``out_dir / "plots"``. Each
    file is written atomically.

    Arguments:
        sol: a single run's :class:`Solution`.
        out_dir: the output folder (created if missing).
        flight: the simulated flight (its test id, observed events, input files in the
            provenance and BET in the plots); None: none.
        params: written as ``parameters`` (name -> value in the parameter's unit; None: null).
        inputs: further input files for the provenance block, label -> path (hashed).

    Returns:
        dict: :func:`events_dict` of ``sol``.

    Raises:
        OSError: a file cannot be written.
    """
    out_dir = Path(out_dir)
    ev = events_dict(sol)
    atomic_write_text(out_dir / "trajectory.csv", trajectory_csv(sol))
    doc = {"flight": flight.test_id if flight else None, "parameters": params, **ev}
    if flight is not None:
        doc["observed"] = dict(flight.events)
    doc["provenance"] = provenance(
        (flight_inputs(flight.path) if flight is not None else {}) | dict(inputs or {})
    )
    atomic_write_text(out_dir / "events.json", json.dumps(doc, indent=2) + "\n")
    plot_simulation(sol, out_dir / "plots", flight)
    return ev


def _event_lines(ax, sol: Solution):
    for k, style in (("ramp_clear_s", "k:"), ("physical_separation_s", "r:")):
        v = float(sol.events[k])
        if math.isfinite(v):
            ax.axvline(v, color=style[0], ls=":", lw=0.8)


def window_box(ax, system=None):
    """Draw the logic window (pitch box x pitch-rate box) as a red rectangle on ``ax``.

    Arguments:
        ax: matplotlib Axes with pitch (deg) on x and pitch rate (deg/s) on y.
        system: the :class:`~cpasjax.config.System` whose ``pitch_box_deg`` (deg) and
            ``rate_box_dps`` (deg/s) are drawn (default :func:`cpasjax.api.system`).
    """
    from matplotlib.patches import Rectangle

    from ..api import system as _system

    s = system or _system()
    p0, p1 = (float(x) for x in s.pitch_box_deg)
    q0, q1 = (float(x) for x in s.rate_box_dps)
    ax.add_patch(
        Rectangle(
            (p0, q0), p1 - p0, q1 - q0, fill=False, ec="tab:red", lw=1.5, label="logic window"
        )
    )


def plot_simulation(
    sol: Solution, plot_dir: Path, flight: Flight | None = None, label: str = "cpasjax"
) -> list[Path]:
    """Standard plots of a simulation as PNG files in ``plot_dir`` (created if needed).

    ``pitch_rate_vs_time.png`` (pitch, deg, and pitch rate, deg/s, vs s from ramp clear),
    ``pitch_vs_rate.png`` (phase plane with the logic window and the window entry) and
    ``line_load.png`` (line loads, lbf); the flight's BET is drawn beside where given.

    Arguments:
        sol: the simulation.
        plot_dir: output folder.
        flight: the flight whose BET is drawn (optional).
        label: legend label of the simulation.

    Returns:
        The paths of the three files.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plot_dir = Path(plot_dir)
    plot_dir.mkdir(parents=True, exist_ok=True)
    t = np.asarray(sol.t_s)
    v = np.asarray(sol.valid)
    ch = {k: np.where(v, np.asarray(sol.channels[k]), np.nan) for k in CHANNELS}
    bet = None
    if flight is not None:
        bet = {k: np.where(flight.bet.mask[k], flight.bet.values[k], np.nan) for k in CHANNELS}
    paths = []

    fig, axs = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax, key, lab in (
        (axs[0], "pitch_deg", "pitch, deg"),
        (axs[1], "q_dps", "pitch rate, deg/s"),
    ):
        if bet is not None:
            ax.plot(flight.bet.time_s, bet[key], ".", ms=2, color="0.5", label="BET")
        ax.plot(t, ch[key], "-", color="tab:blue", label=label)
        _event_lines(ax, sol)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axs[0].legend(loc="best")
    axs[1].set_xlabel("time from ramp clear, s")
    fig.tight_layout()
    paths.append(plot_dir / "pitch_rate_vs_time.png")
    _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(6, 5))
    if bet is not None:
        ax.plot(bet["pitch_deg"], bet["q_dps"], ".", ms=2, color="0.5", label="BET")
    ax.plot(ch["pitch_deg"], ch["q_dps"], "-", color="tab:blue", label=label)
    window_box(ax)
    ax.plot(
        float(sol.outputs["window_entry_pitch_deg"]),
        float(sol.outputs["window_entry_q_dps"]),
        "o",
        color="tab:red",
        label="window entry",
    )
    ax.set_xlabel("pitch, deg")
    ax.set_ylabel("pitch rate, deg/s")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    paths.append(plot_dir / "pitch_vs_rate.png")
    _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(8, 3.5))
    if bet is not None and np.any(np.isfinite(bet["line_load_lbf"])):
        ax.plot(flight.bet.time_s, bet["line_load_lbf"], ".", ms=2, color="0.5", label="BET")
    ax.plot(t, ch["line_load_lbf"], "-", color="tab:blue", label=label + " extraction line")
    if sol.loads:
        lt = np.asarray(sol.loads_t_s)
        for k in ("reposition_line_lbf", "sling_lbf"):
            ax.plot(lt, np.asarray(sol.loads[k]), lw=0.8, label=k)
    _event_lines(ax, sol)
    ax.set_xlabel("time from ramp clear, s")
    ax.set_ylabel("line load, lbf")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    paths.append(plot_dir / "line_load.png")
    _save(fig, paths[-1])
    return paths


def _save(fig, path: Path):
    atomic_savefig(fig, path)
