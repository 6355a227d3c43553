"""Constants, outcome labels and the failure type shared by the Monte Carlo modules."""

from __future__ import annotations

import sys

from ..errors import CpasError
from ..io.outputs import HANDOVER_LATERAL

FORMAT = "cpasjax-dispersions/1"
RUN_FORMAT = "cpasjax-montecarlo/1"
DEFAULT_DISPERSIONS = "data/dispersions_default.json"
DEFAULT_LANES = 64
DEFAULT_BATCH = 64
TRAJECTORY_CASES = 64
"""Cases with an index below this keep their pitch / rate histories (plots)."""
GRID_RATE_HZ = 100.0
GRID_END_S = 7.0

PARAM_VARS = (
    "cds_ft2",
    "n_fill",
    "expopen",
    "ck",
    "t_inflation_s",
    "cmq_wake",
    "cmq",
    "wake_distance_in",
    "kcm_ptv",
)
COND_VARS = (
    "ramp_angle_deg",
    "velocity_fps",
    "mated_mass_lbm",
    "mated_iyy_lbm_in2",
    "separation_lag_s",
)
OTHER_VARS = ("ac_rate_factor", "cpss_cg_dx_in", "cpss_cg_dz_in")
#: Out-of-plane dispersions (the 6-DOF model only, ``dof=6``): crosswind speed (ft/s) and the
#: direction it blows from (deg from the aircraft heading, + clockwise seen from above: 0 a head
#: wind, 90 from the right), aircraft sideslip at release (deg, + the relative wind from the
#: right; as the lateral air velocity -V0 tan(beta)), aircraft roll at release (deg, + right wing
#: down: Conditions.aircraft_roll_deg), lateral CPSS CG shift and lateral extraction-line attach
#: offset (in, + right). Nominal 0.
LATERAL_VARS = (
    "crosswind_speed_fps",
    "crosswind_from_deg",
    "sideslip_deg",
    "aircraft_roll_deg",
    "cpss_cg_dy_in",
    "attach_dy_in",
)
VARIABLES = PARAM_VARS + COND_VARS + OTHER_VARS + LATERAL_VARS
MODES = ("absolute", "scale", "offset")
ANCHORS = ("nominal_simulated_first_motion", "observed_first_motion")

OUTPUT_NAMES = (
    "window_entry_pitch_deg",
    "window_entry_q_dps",
    "handover_alpha_deg",
    "handover_pitch_deg",
    "handover_q_dps",
    "min_pitch_deg",
    "max_q_dps",
    "peak_line_load_lbf",
    "peak_reposition_line_lbf",
    "peak_sling_lbf",
)
#: Hand-over outputs of the 6-DOF model (runs with ``dof=6``): PTV roll and yaw (3-2-1, deg),
#: total angle of attack (deg) and the lateral miss (PTV y, ft, + right); one definition, the
#: solution's (:data:`cpasjax.io.outputs.HANDOVER_LATERAL`).
LATERAL_OUTPUT_NAMES = HANDOVER_LATERAL
HANDOVER_CLASSES = ("apex_forward", "heat_shield_forward", "over_rotating")
OK = "ok"
WINDOW_NOT_ENTERED = "window never entered (command at window close)"
"""An outcome, not a failure: the solver completed, the separation command came at window close
(counted in summary ``counts.window_not_entered`` and ``outcomes``, not in ``failed``)."""
NON_FINITE_OUTPUT = "non-finite output"
#: Bounds of the dispersed values that are not one of the nine parameters (whose bounds are
#: cpasjax.fit.BOUNDS): (lo, hi, unit). mated_mass_lbm's lower bound is the PTV mass (reference).
OTHER_BOUNDS = {
    "ramp_angle_deg": (-10.0, 20.0, "deg"),
    "velocity_fps": (1.0, 2000.0, "ft/s"),
    "mated_mass_lbm": (None, 200_000.0, "lbm"),
    "mated_iyy_lbm_in2": (1.0, 1.0e11, "lbm in^2"),
    "separation_lag_s": (0.0, 1.0, "s"),
    "ac_rate_factor": (0.0, 5.0, "nd"),
    "cpss_cg_dx_in": (-50.0, 50.0, "in"),
    "cpss_cg_dz_in": (-50.0, 50.0, "in"),
    "crosswind_speed_fps": (0.0, 200.0, "ft/s"),
    "crosswind_from_deg": (-360.0, 360.0, "deg"),
    "sideslip_deg": (-30.0, 30.0, "deg"),
    "aircraft_roll_deg": (-30.0, 30.0, "deg"),
    "cpss_cg_dy_in": (-50.0, 50.0, "in"),
    "attach_dy_in": (-50.0, 50.0, "in"),
}


class ChunksFailed(CpasError, RuntimeError):
    """Some chunks of a run raised (the completed ones are kept; rerunning resumes): exit 1."""


def log(msg: str) -> None:
    """Print a progress message to stderr (flushed): the default ``progress`` of the runs.

    Arguments:
        msg: the message (``print`` adds the line end).
    """
    print(msg, file=sys.stderr, flush=True)
