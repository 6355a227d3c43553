"""The nine reconstruction parameters: one table of names, units, paper names, bounds and scales.

Everything else derives from :data:`PARAM_SPECS`: ``config.PARAM_NAMES`` / ``PARAM_UNITS``
(the order of the parameter vector), ``fit.BOUNDS`` / ``fit.PAPER_NAMES``, the Table 2 keys of
the reference file (the start search, the CLI's Table 2 column) and the coverage study's draws.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ParamSpec:
    """One reconstruction parameter."""

    name: str
    """Field of :class:`cpasjax.config.Params` (unit in the name where it has one)."""
    unit: str
    paper_name: str
    """Name in the paper's Table 2 / Sec. II.C."""
    bounds: tuple[float, float]
    """Physical bounds of the fit (t_inflation_s: relative to the flight's observed bag strip)."""
    scale: float
    """A typical size of a change, about a tenth of the bound range (metadata for users and
    plots; the fit's steps are capped in its own unconstrained coordinates)."""
    table2_key: str | None
    """Key of the paper's Table 2 value in the reference file's ``tests[TEST]`` (None: the paper
    gives no value)."""
    description: str


PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "cds_ft2",
        "ft^2",
        "CdS",
        (200.0, 800.0),
        60.0,
        None,
        "extraction parachute drag area, fully open (CdS peak = Ck CdS, Eq. 29)",
    ),
    ParamSpec(
        "n_fill",
        "nd",
        "n",
        (1.0, 12.0),
        1.0,
        None,
        "fill constant: inflation time t_f = n D0 / v (Eq. 28)",
    ),
    ParamSpec(
        "expopen",
        "nd",
        "expopen",
        (0.5, 3.0),
        0.25,
        None,
        "exponent of the drag-area growth during inflation (Eqs. 27, 31)",
    ),
    ParamSpec(
        "ck",
        "nd",
        "Ck",
        (1.0, 2.0),
        0.1,
        None,
        "opening-load (overshoot) factor (Eqs. 29-30)",
    ),
    ParamSpec(
        "t_inflation_s",
        "s (t-RC)",
        "t_inflation",
        (-0.5, 0.5),
        0.05,
        None,
        "inflation start on the flight's t-RC axis (bounds relative to the observed bag strip)",
    ),
    ParamSpec(
        "cmq_wake",
        "nd",
        "Mated_cmq_wake",
        (-15.0, 15.0),
        1.0,
        "table2_mated_cmq_wake_nd",
        "mated pitch damping inside the aircraft wake (Eq. 8, blended over D)",
    ),
    ParamSpec(
        "cmq",
        "nd",
        "Mated_cmq",
        (-15.0, 15.0),
        1.0,
        "table2_mated_cmq_nd",
        "mated pitch damping in free stream (Eq. 8)",
    ),
    ParamSpec(
        "wake_distance_in",
        "in",
        "D",
        (300.0, 3000.0),
        150.0,
        "table2_wake_distance_in",
        "wake distance behind the ramp edge over which the damping blends (MODEL.md 5)",
    ),
    ParamSpec(
        "kcm_ptv",
        "nd",
        "KCm_ptv",
        (0.3, 2.0),
        0.1,
        "table2_kcm_ptv_nd",
        "scale factor of the PTV's pitching-moment table after separation",
    ),
)

PARAM_NAMES: tuple[str, ...] = tuple(s.name for s in PARAM_SPECS)
PARAM_UNITS: dict[str, str] = {s.name: s.unit for s in PARAM_SPECS}
PAPER_NAMES: dict[str, str] = {s.name: s.paper_name for s in PARAM_SPECS}
BOUNDS: dict[str, tuple[float, float]] = {s.name: s.bounds for s in PARAM_SPECS}
#: Parameters with a Table 2 value -> its reference-file key.
TABLE2_KEYS: dict[str, str] = {s.name: s.table2_key for s in PARAM_SPECS if s.table2_key}


def table2_values(test_row: dict) -> dict[str, float | None]:
    """The paper's Table 2 values in a reference-file ``tests[TEST]`` row, by parameter name.

    Arguments:
        test_row: one test's dict of the reference file (``tests[TEST]``).

    Returns:
        {parameter name: the row's value as stored, or None where the row lacks its key} for
        the parameters of :data:`TABLE2_KEYS`, in their units (nondimensional, in).
    """
    return {k: test_row.get(key) for k, key in TABLE2_KEYS.items()}
