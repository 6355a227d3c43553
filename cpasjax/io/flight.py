"""Reader and validator of one flight folder: ``meta.json``, ``bet.csv`` and optional ``loads.csv``.

This is the I/O edge of cpasjax: everything here is plain numpy (float64) and Python, not JAX. The
format is described in docs/flight_format.md (JSON Schema: docs/meta.schema.json). Times are
seconds from ramp clear (t-RC).

Every problem found raises :class:`cpasjax.errors.DataError` naming the file, the field or column,
the 1-based line number in the file where it applies (header = line 1) and what was expected. Only
the first problem found is reported. The checks run in this order: meta.json, bet.csv, loads.csv.

Missing values (empty CSV fields) are carried as NaN in ``Channels.values`` together with a
``Channels.mask`` that is False there; they are never replaced by zeros.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cpasjax.errors import DataError
from cpasjax.io.inputs import json_type as _json_type
from cpasjax.io.inputs import loads_json, short
from cpasjax.physics.atmosphere import MAX_ALTITUDE_FT, MIN_ALTITUDE_FT

__all__ = [
    "BET_COLUMNS",
    "BET_LATERAL_COLUMNS",
    "BET_RATE_HZ",
    "CONFIGURATIONS",
    "FORMAT_VERSION",
    "LOADS_COLUMNS",
    "LOADS_RATE_HZ",
    "OPTIONAL_EVENTS",
    "REQUIRED_EVENTS",
    "AircraftLateralRate",
    "AircraftPitchRate",
    "Channels",
    "DensityTable",
    "Flight",
    "Table1",
    "load_flight",
]

META_FILE = "meta.json"
BET_FILE = "bet.csv"
LOADS_FILE = "loads.csv"

FORMAT_VERSION = "1.0"
CONFIGURATIONS = ("standard", "backstop_reposition")

#: bet.csv columns, in file order (name = quantity + "_" + unit).
BET_COLUMNS = (
    "time_s",
    "pitch_deg",
    "q_dps",
    "ax_g",
    "az_g",
    "vx_fps",
    "vz_fps",
    "x_ft",
    "alt_ft",
    "line_load_lbf",
)
#: Optional lateral bet.csv columns (a 6-DOF BET): read and checked like the others where the
#: file has them (any of them, any order), absent otherwise. Roll and yaw are 3-2-1 Euler angles
#: (yaw, pitch, roll) of the same body, p and r its body-axis roll and yaw rates, ay the
#: specific force along body +y (starboard), vy the earth-frame velocity y (starboard).
BET_LATERAL_COLUMNS = ("roll_deg", "yaw_deg", "p_dps", "r_dps", "ay_g", "vy_fps")
#: loads.csv columns, in file order.
LOADS_COLUMNS = (
    "time_s",
    "extraction_line_lbf",
    "reposition_line_lbf",
    "sling_port_lbf",
    "sling_stbd_lbf",
)
BET_RATE_HZ = 100.0
LOADS_RATE_HZ = 1000.0
#: loads.csv time span, s t-RC.
LOADS_START_S = -0.5
LOADS_END_S = 2.0
#: Tolerance of a time stamp against its k / rate grid point, s.
TIME_GRID_TOL_S = 1e-6
#: Last bet frame vs end_of_data_s, and first frame vs green light, s.
END_OF_DATA_TOL_S = 0.005
GREEN_LIGHT_TOL_S = 0.01

#: Required events, in the order they must occur (non-decreasing times).
REQUIRED_EVENTS = (
    "green_light_s",
    "bag_strip_s",
    "first_motion_s",
    "aft_edge_off_s",
    "ramp_clear_s",
    "separation_command_s",
    "physical_separation_s",
    "end_of_data_s",
)
OPTIONAL_EVENTS = ("cg_over_edge_s", "confluence_release_s", "programmer_line_stretch_s")
_EVENT_ORDER_TEXT = " <= ".join(REQUIRED_EVENTS)

# Physical ranges (Table 1, events, sensors and plausibility of every CSV column); documented in
# docs/flight_format.md. They are far outside anything a CPAS extraction test can produce (the
# shipped flights' values in brackets) and exist to catch wrong units, typos and garbage.
VELOCITY_MAX_FPS = 2000.0
RAMP_ANGLE_RANGE_DEG = (-10.0, 20.0)
PITCH_MAX_ABS_DEG = 360.0
#: Upper bound of a plausible air density, slug/ft^3 (sea level is 0.00238; 1.2 means kg/m^3).
DENSITY_MAX_SLUG_PER_FT3 = 0.004
#: Every event time and every time stamp, s t-RC [shipped: -3.6 .. 3.7].
EVENT_RANGE_S = (-60.0, 60.0)
#: Mated mass, lbm (above the C-17's 170,900 lb payload limit) [31,339 .. 34,322].
MATED_MASS_MAX_LBM = 200_000.0
#: Mated pitch inertia, lbm in^2 [1.87e8 .. 2.03e8].
MATED_IYY_MAX_LBM_IN2 = 1.0e11
#: Radius of gyration sqrt(Iyy / mass) of the mated vehicle, in [76 .. 78].
GYRATION_RADIUS_RANGE_IN = (10.0, 600.0)
#: Aircraft pitch rate, deg/s [-0.41 .. 2.46].
AIRCRAFT_RATE_MAX_DPS = 30.0
#: Most entries of a meta.json list (density profile, aircraft pitch rate) [10, 61 .. 74].
LIST_MAX_ENTRIES = 10_000
#: Sensor 1-sigma noise, per BET column, column unit: (low, high], low exclusive (a zero sigma
#: would give the channel infinite weight, or drop it) [0.1, 0.3, 0.01, 0.5, 2].
SIGMA_RANGES = {
    "pitch_deg": (0.0, 10.0),
    "q_dps": (0.0, 30.0),
    "ax_g": (0.0, 1.0),
    "az_g": (0.0, 1.0),
    "vx_fps": (0.0, 50.0),
    "vz_fps": (0.0, 50.0),
    "x_ft": (0.0, 500.0),
    "alt_ft": (0.0, 500.0),
}
#: The optional sigmas of the lateral columns (``sensors.<column>.sigma``) take the range of
#: the in-plane column named here (and, where absent, a 6-DOF fit uses that column's sigma).
LATERAL_SIGMA_LIKE = {
    "roll_deg": "pitch_deg",
    "yaw_deg": "pitch_deg",
    "p_dps": "q_dps",
    "r_dps": "q_dps",
    "ay_g": "az_g",
    "vy_fps": "vz_fps",
}
#: Noise as a fraction of reading (line load, loads.csv): (0, 0.5] [0.01].
SIGMA_FRACTION_MAX = 0.5
#: Plausible range of each CSV column (lo, hi, unit) [shipped min .. max in the comments].
COLUMN_RANGES = {
    "pitch_deg": (-PITCH_MAX_ABS_DEG, PITCH_MAX_ABS_DEG, "deg"),  # [-44 .. 85]
    "q_dps": (-720.0, 720.0, "deg/s"),  # [-77 .. 89]
    "roll_deg": (-PITCH_MAX_ABS_DEG, PITCH_MAX_ABS_DEG, "deg"),  # lateral: none shipped
    "yaw_deg": (-PITCH_MAX_ABS_DEG, PITCH_MAX_ABS_DEG, "deg"),
    "p_dps": (-720.0, 720.0, "deg/s"),
    "r_dps": (-720.0, 720.0, "deg/s"),
    "ay_g": (-50.0, 50.0, "g"),
    "vy_fps": (-VELOCITY_MAX_FPS, VELOCITY_MAX_FPS, "ft/s"),
    "ax_g": (-50.0, 50.0, "g"),  # [-4.6 .. 0.16]
    "az_g": (-50.0, 50.0, "g"),  # [-1.5 .. 0.79]
    "vx_fps": (-VELOCITY_MAX_FPS, VELOCITY_MAX_FPS, "ft/s"),  # [221 .. 557]
    "vz_fps": (-VELOCITY_MAX_FPS, VELOCITY_MAX_FPS, "ft/s"),  # [-1.6 .. 113]
    "x_ft": (-120_000.0, 120_000.0, "ft"),  # [-1637 .. 1267]; 2000 ft/s x 60 s
    "alt_ft": (MIN_ALTITUDE_FT, MAX_ALTITUDE_FT, "ft"),  # [24,756 .. 35,280]
    "line_load_lbf": (-10_000.0, 2_000_000.0, "lbf"),  # [0 .. 58,909]
    "extraction_line_lbf": (-10_000.0, 2_000_000.0, "lbf"),  # [0 .. 59,094]
    "reposition_line_lbf": (-10_000.0, 2_000_000.0, "lbf"),  # [0 .. 505,654]
    "sling_port_lbf": (-10_000.0, 2_000_000.0, "lbf"),  # [0 .. 81,797]
    "sling_stbd_lbf": (-10_000.0, 2_000_000.0, "lbf"),  # [0 .. 80,723]
}
#: Reading limits of a CSV: bytes per line (the shipped lines have 72), characters per number
#: cell, blank lines at the end, rows looked ahead to measure a burst of non-finite values.
MAX_LINE_BYTES = 4096
MAX_CELL_CHARS = 64
MAX_BLANK_LINES = 1000
MAX_BURST_ROWS = 10_000
#: Largest meta.json, bytes (the shipped ones have 3-4 kB).
META_MAX_BYTES = 4 * 1024 * 1024
#: Longest test_id / flight_id, characters.
ID_MAX_CHARS = 64

_UNIT_WORDS = {
    "s": "seconds",
    "deg": "degrees",
    "dps": "degrees per second",
    "g": "g (32.174 ft/s^2)",
    "fps": "feet per second",
    "ft": "feet",
    "lbf": "pounds force",
}
_QUANTITY_WORDS = {
    "time": "time from ramp clear",
    "pitch": "pitch angle",
    "q": "pitch rate",
    "roll": "roll angle",
    "yaw": "yaw angle",
    "p": "roll rate",
    "r": "yaw rate",
    "ay": "body-y specific force",
    "vy": "earth-y velocity",
    "ax": "body-x specific force",
    "az": "body-z specific force",
    "vx": "earth-x velocity",
    "vz": "earth-z velocity",
    "x": "earth-x position",
    "alt": "altitude MSL",
    "line_load": "extraction-line load",
    "extraction_line": "extraction-line load",
    "reposition_line": "reposition-line load",
    "sling_port": "port sling load",
    "sling_stbd": "starboard sling load",
}
_NUMBER_RE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)
_NONFINITE_TEXT = frozenset(
    sign + word for sign in ("", "+", "-") for word in ("nan", "inf", "infinity")
)


# ---------------------------------------------------------------------------------------------
# Data classes
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Table1:
    """Paper Table 1 test conditions of one flight."""

    altitude_ft: float
    """Drop altitude MSL, ft."""
    velocity_fps: float
    """Aircraft true airspeed at extraction, ft/s."""
    ramp_angle_deg: float
    """Aircraft deck (ramp) angle at extraction, deg, nose-up positive."""
    mated_mass_lbm: float
    """Mass of the mated PTV + CPSS, lbm."""
    mated_iyy_lbm_in2: float
    """Pitch moment of inertia of the mated vehicle about its CG, lbm in^2."""


@dataclass(frozen=True, eq=False)
class DensityTable:
    """Day-of-flight balloon density profile; interpolate linearly in altitude."""

    altitude_ft: np.ndarray
    """Geometric altitude MSL, ft, strictly increasing."""
    density_slug_per_ft3: np.ndarray
    """Air density at each altitude, slug/ft^3, positive."""

    def __iter__(self) -> Iterator[np.ndarray]:
        """``alt_ft, rho = table`` (the ``(altitude, density)`` pair config.py takes)."""
        return iter((self.altitude_ft, self.density_slug_per_ft3))


@dataclass(frozen=True, eq=False)
class AircraftPitchRate:
    """Measured C-17 pitch rate (10 Hz, sigma 0.05 deg/s)."""

    t_rc_s: np.ndarray
    """Sample times, s t-RC, strictly increasing."""
    q_dps: np.ndarray
    """Aircraft pitch rate, deg/s, nose-up positive."""
    source: str | None = None
    """Free-text description of the source, if given."""

    def __iter__(self) -> Iterator[np.ndarray]:
        """``t_rc_s, q_dps = rate`` (the ``(time, rate)`` pair config.py takes)."""
        return iter((self.t_rc_s, self.q_dps))


@dataclass(frozen=True, eq=False)
class AircraftLateralRate:
    """Measured C-17 roll or yaw rate (optional in meta.json; the 6-DOF model turns the deck
    with it, the planar model does not read it)."""

    t_rc_s: np.ndarray
    """Sample times, s t-RC, strictly increasing."""
    rate_dps: np.ndarray
    """Body rate, deg/s: roll p (+ right wing going down) or yaw r (+ nose going right)."""
    source: str | None = None
    """Free-text description of the source, if given."""

    def __iter__(self) -> Iterator[np.ndarray]:
        """``t_rc_s, rate_dps = rate`` (the ``(time, rate)`` pair config.py takes)."""
        return iter((self.t_rc_s, self.rate_dps))


@dataclass(frozen=True, eq=False)
class Channels:
    """Sampled channels of one CSV file (read-only float64 arrays).

    ``values[name]`` is NaN where the file had an empty field and ``mask[name]`` is False there.
    Keys are the CSV column names (with their unit suffix), without ``time_s``.
    """

    time_s: np.ndarray
    """Sample times, s t-RC, strictly increasing on the file's k / rate grid."""
    values: Mapping[str, np.ndarray]
    """Column name -> float64 values in the column's unit, NaN where missing."""
    mask: Mapping[str, np.ndarray]
    """Column name -> bool array, True where a value is present."""
    rate_hz: float = BET_RATE_HZ
    """Nominal sample rate, Hz."""
    extra: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """Columns beyond the format's, by name, in file order: float64 (NaN where empty) when
    every cell is a number, else the text. Kept for the analyst, ignored by the model."""

    @property
    def columns(self) -> tuple[str, ...]:
        """Data column names in file order.

        Returns:
            tuple of str: the keys of ``values`` (without ``time_s`` and the ``extra`` columns).
        """
        return tuple(self.values)

    def __len__(self) -> int:
        """Number of frames (rows)."""
        return int(self.time_s.shape[0])

    def present(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Times (s t-RC) and values of the samples of ``name`` that are present.

        Arguments:
            name: a column of :attr:`columns`.

        Returns:
            (time_s (k,), values (k,)): float64 arrays, the k frames where ``mask[name]`` is
            True; values in the column's unit.

        Raises:
            KeyError: ``name`` is not a column.
        """
        m = self.mask[name]
        return self.time_s[m], self.values[name][m]


@dataclass(frozen=True, eq=False)
class Flight:
    """One validated flight folder (numpy data; this is the I/O edge, not a JAX pytree)."""

    path: Path
    """Flight folder."""
    test_id: str
    flight_id: str
    configuration: str
    """``"standard"`` or ``"backstop_reposition"``."""
    table1: Table1
    events: Mapping[str, float]
    """Event name (as in meta.json, e.g. ``"bag_strip_s"``) -> time, s t-RC. Optional events that
    were not observed are absent."""
    density_table: DensityTable | None
    """Day-of-flight density profile, or None where meta.json gives null."""
    aircraft_pitch_rate: AircraftPitchRate
    line_load_instrumented: bool
    """True when bet.csv has line_load_lbf values."""
    sensors: Mapping[str, float]
    """BET column -> 1-sigma noise in the column unit; ``line_load_lbf_sigma_fraction`` (fraction of
    reading) for the line load; ``loads_sigma_fraction`` (fraction of reading) where loads.csv
    exists."""
    bet: Channels
    """bet.csv channels (100 Hz)."""
    loads: Channels | None
    """loads.csv channels (1000 Hz) on backstop_reposition flights, else None."""
    time_reference: str = ""
    """Free-text definition of t = 0 from meta.json."""
    aircraft_roll_rate: AircraftLateralRate | None = None
    """meta.json ``aircraft_roll_rate`` ({t_rc_s, p_dps}), or None where it is absent or null."""
    aircraft_yaw_rate: AircraftLateralRate | None = None
    """meta.json ``aircraft_yaw_rate`` ({t_rc_s, r_dps}), or None where it is absent or null."""

    def channel(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(time_s, values, mask)`` of a bet.csv or loads.csv column (bet.csv first).

        Arguments:
            name: a column name with its unit suffix (e.g. ``"pitch_deg"``,
                ``"extraction_line_lbf"``).

        Returns:
            (time_s (n,), values (n,), mask (n,)): the file's times (s t-RC), the values in the
            column's unit (NaN where missing) and the bool present mask.

        Raises:
            KeyError: ``name`` is in neither file (the message names the known columns).
        """
        for ch in (self.bet, self.loads):
            if ch is not None and name in ch.values:
                return ch.time_s, ch.values[name], ch.mask[name]
        known = list(self.bet.values) + (list(self.loads.values) if self.loads else [])
        raise KeyError(f"unknown channel {name!r}; known channels: {', '.join(known)}")


# ---------------------------------------------------------------------------------------------
# Public entry point
# ---------------------------------------------------------------------------------------------


def load_flight(path: str | Path) -> Flight:
    """Read and validate a flight folder.

    Arguments:
        path: the flight folder (holding meta.json, bet.csv and, where meta.json names it,
            loads.csv).

    Returns:
        The validated :class:`Flight`.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        NotADirectoryError: ``path`` is not a folder.
        DataError: the folder cannot be accessed or listed, or the first problem found in its
            files (meta.json, then bet.csv, then loads.csv).
    """
    folder = Path(path)
    try:
        exists, is_dir = folder.exists(), folder.is_dir()
        if is_dir:
            with os.scandir(folder) as it:  # a folder that cannot be listed
                next(it, None)
    except (OSError, ValueError) as e:
        why = e.strerror if isinstance(e, OSError) and e.strerror else type(e).__name__
        raise DataError(
            short(str(folder), 200).strip("'"),
            None,
            f"cannot access the flight folder ({why})",
            "a readable folder holding meta.json and bet.csv",
        ) from None
    if not exists:
        raise FileNotFoundError(2, "flight folder not found", str(folder))
    if not is_dir:
        raise NotADirectoryError(20, "flight path is not a folder", str(folder))

    meta_file = folder / META_FILE
    meta = _parse_meta(meta_file)

    bet_file = folder / BET_FILE
    bet, bet_lines = _read_csv(
        bet_file,
        BET_COLUMNS,
        BET_RATE_HZ,
        _bet_span(bet_file, meta["events"]),
        optional=BET_LATERAL_COLUMNS,
    )
    _check_bet(bet_file, bet, bet_lines, meta)

    loads = None
    if meta["loads_file"] is not None:
        loads_file = folder / meta["loads_file"]
        loads, loads_lines = _read_csv(
            loads_file, LOADS_COLUMNS, LOADS_RATE_HZ, _loads_span(loads_file)
        )
        _check_loads(loads_file, loads, loads_lines)

    return Flight(
        path=folder,
        test_id=meta["test_id"],
        flight_id=meta["flight_id"],
        configuration=meta["configuration"],
        table1=meta["table1"],
        events=meta["events"],
        density_table=meta["density_table"],
        aircraft_pitch_rate=meta["aircraft_pitch_rate"],
        line_load_instrumented=meta["line_load_instrumented"],
        sensors=meta["sensors"],
        bet=bet,
        loads=loads,
        time_reference=meta["time_reference"],
        aircraft_roll_rate=meta["aircraft_roll_rate"],
        aircraft_yaw_rate=meta["aircraft_yaw_rate"],
    )


# ---------------------------------------------------------------------------------------------
# meta.json
# ---------------------------------------------------------------------------------------------


def _read_text(file: Path) -> str:
    """Text of ``file`` (UTF-8, optional BOM); DataError if missing, unreadable or empty."""
    if not file.exists():
        raise DataError(file, None, "file is missing", f"{file.name} in the flight folder")
    if not file.is_file():
        raise DataError(file, None, "is not a regular file", f"a {file.name} file")
    try:
        with file.open("rb") as fh:  # no more than the limit is ever read
            data = fh.read(min(os.fstat(fh.fileno()).st_size, META_MAX_BYTES) + 1)
    except OSError as e:
        raise DataError(file, None, f"cannot read file ({e.strerror})", "a readable file") from e
    if len(data) > META_MAX_BYTES:
        raise DataError(
            file, None, f"file is larger than {META_MAX_BYTES} bytes", f"a {file.name} file"
        )
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise DataError(
            file, None, f"not UTF-8 text (byte {e.start})", "UTF-8 encoded text", row=line
        ) from e
    if not text.strip():
        raise DataError(
            file, None, "file is empty", f"the {file.name} content of docs/flight_format.md"
        )
    return text


def _no_duplicate_keys(file: Path):
    """object_pairs_hook for json.loads that rejects duplicated keys."""

    def hook(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in pairs:
            if key in out:
                raise DataError(file, key, "duplicated key", "each key once per object")
            out[key] = value
        return out

    return hook


def _parse_meta(file: Path) -> dict[str, Any]:
    """Parse and validate meta.json into the values of the Flight fields."""
    text = _read_text(file)
    raw = loads_json(text, str(file), "a valid JSON object", _no_duplicate_keys(file))
    meta = _Obj(file, raw, "")

    version = meta.get("format_version")
    if version != FORMAT_VERSION or not isinstance(version, str):
        raise DataError(
            file,
            "format_version",
            f"unsupported version {json.dumps(version)}",
            f'"{FORMAT_VERSION}" (a string)',
        )
    out: dict[str, Any] = {
        "test_id": meta.string("test_id", nonempty=True),
        "flight_id": meta.string("flight_id", nonempty=True),
        "time_reference": meta.string("time_reference"),
    }
    config = meta.string("configuration")
    if config not in CONFIGURATIONS:
        raise DataError(
            file,
            "configuration",
            f"unknown configuration {config!r}",
            " or ".join(f'"{c}"' for c in CONFIGURATIONS),
        )
    out["configuration"] = config

    loads_file = meta.get("loads_file")
    want_loads = config == "backstop_reposition"
    if want_loads and loads_file != LOADS_FILE:
        raise DataError(
            file,
            "loads_file",
            f"is {json.dumps(loads_file)} on a backstop_reposition flight",
            f'"{LOADS_FILE}"',
        )
    if not want_loads and loads_file is not None:
        raise DataError(
            file, "loads_file", f"is {json.dumps(loads_file)} on a standard flight", "null"
        )
    out["loads_file"] = loads_file

    out["table1"] = _parse_table1(meta.obj("table1"))
    out["events"] = _parse_events(meta.obj("events_t_rc"))
    density = meta.get("day_of_flight_density")
    out["density_table"] = (
        None if density is None else _parse_density(meta.obj("day_of_flight_density"))
    )
    out["aircraft_pitch_rate"] = _parse_pitch_rate(meta.obj("aircraft_pitch_rate"))
    for axis, column in (("roll", "p_dps"), ("yaw", "r_dps")):
        key = f"aircraft_{axis}_rate"
        present = meta.raw.get(key) is not None
        out[key] = _parse_lateral_rate(meta.obj(key), column) if present else None
    out["line_load_instrumented"] = meta.boolean("line_load_instrumented")
    out["sensors"] = _parse_sensors(
        meta.obj("sensors"), out["line_load_instrumented"], loads_file is not None
    )
    return out


class _Obj:
    """Typed access to one JSON object of meta.json; errors name the dotted key path."""

    def __init__(self, file: Path, raw: Any, prefix: str):
        self.file = file
        self.prefix = prefix
        if not isinstance(raw, dict):
            raise DataError(
                file, prefix or None, f"is a JSON {_json_type(raw)}", "a JSON object {...}"
            )
        self.raw = raw

    def key(self, name: str) -> str:
        """Dotted path of ``name`` for messages."""
        return f"{self.prefix}.{name}" if self.prefix else name

    def get(self, name: str) -> Any:
        """Value of a required key (may be null)."""
        if name not in self.raw:
            where = f"object {self.prefix}" if self.prefix else "the top-level object"
            raise DataError(self.file, self.key(name), f"missing key in {where}", "the key present")
        return self.raw[name]

    def obj(self, name: str) -> _Obj:
        """A required nested object."""
        return _Obj(self.file, self.get(name), self.key(name))

    def string(self, name: str, nonempty: bool = False) -> str:
        """A required string."""
        value = self.get(name)
        if not isinstance(value, str):
            raise DataError(
                self.file,
                self.key(name),
                f"is a JSON {_json_type(value)} ({_show(value)})",
                "a string",
            )
        if nonempty and not value.strip():
            raise DataError(self.file, self.key(name), "is an empty string", "a non-empty string")
        if nonempty and (len(value) > ID_MAX_CHARS or not value.isprintable()):
            raise DataError(
                self.file,
                self.key(name),
                f"is {short(value)}",
                f"a name of at most {ID_MAX_CHARS} printable characters",
            )
        return value

    def boolean(self, name: str) -> bool:
        """A required true/false."""
        value = self.get(name)
        if not isinstance(value, bool):
            raise DataError(
                self.file,
                self.key(name),
                f"is a JSON {_json_type(value)} ({_show(value)})",
                "true or false",
            )
        return value

    def number(self, name: str, unit: str) -> float:
        """A required finite number (in ``unit``, for messages)."""
        return _number(self.file, self.key(name), self.get(name), unit)

    def numbers(self, name: str, unit: str, min_len: int = 1) -> np.ndarray:
        """A required list of finite numbers, as float64."""
        value = self.get(name)
        key = self.key(name)
        if not isinstance(value, list):
            raise DataError(
                self.file, key, f"is a JSON {_json_type(value)}", f"a list of numbers ({unit})"
            )
        if len(value) < min_len:
            raise DataError(
                self.file, key, f"has {len(value)} entries", f"at least {min_len} numbers ({unit})"
            )
        if len(value) > LIST_MAX_ENTRIES:
            raise DataError(
                self.file,
                key,
                f"has {len(value)} entries",
                f"at most {LIST_MAX_ENTRIES} numbers ({unit})",
            )
        return np.array(
            [_number(self.file, f"{key}[{i}]", v, unit) for i, v in enumerate(value)],
            dtype=np.float64,
        )


def _show(value: Any) -> str:
    """Short JSON text of a value for messages."""
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _number(file: Path, key: str, value: Any, unit: str) -> float:
    """Finite float from a JSON number (booleans and numeric strings are rejected)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DataError(
            file, key, f"is a JSON {_json_type(value)} ({_show(value)})", f"a number in {unit}"
        )
    x = float(value)
    if not math.isfinite(x):
        raise DataError(file, key, f"is not finite ({value})", f"a finite number in {unit}")
    return x


def _in_range(
    file: Path, key: str, x: float, lo: float, hi: float, unit: str, lo_open: bool = False
) -> None:
    """DataError unless lo <= x <= hi (lo < x where lo_open)."""
    bad_lo = x <= lo if lo_open else x < lo
    if bad_lo or x > hi:
        lo_text = f"{lo:g} < " if lo_open else f"{lo:g} <= "
        side = "below" if bad_lo else "above"
        raise DataError(
            file,
            key,
            f"{x:g} {unit} is {side} the physical range",
            f"{lo_text}{key.rsplit('.', 1)[-1]} <= {hi:g} {unit}",
        )


def _positive(file: Path, key: str, x: float, unit: str) -> None:
    """DataError unless x > 0."""
    if not x > 0.0:
        raise DataError(
            file, key, f"{x:g} {unit} is not positive", f"{key.rsplit('.', 1)[-1]} > 0 {unit}"
        )


def _parse_table1(t: _Obj) -> Table1:
    """Table 1 conditions with range checks."""
    f = t.file
    alt = t.number("altitude_ft", "ft")
    _in_range(f, t.key("altitude_ft"), alt, MIN_ALTITUDE_FT, MAX_ALTITUDE_FT, "ft")
    vel = t.number("velocity_fps", "ft/s")
    _in_range(f, t.key("velocity_fps"), vel, 0.0, VELOCITY_MAX_FPS, "ft/s", lo_open=True)
    ramp = t.number("ramp_angle_deg", "deg")
    _in_range(f, t.key("ramp_angle_deg"), ramp, *RAMP_ANGLE_RANGE_DEG, "deg")
    mass = t.number("mated_mass_lbm", "lbm")
    _positive(f, t.key("mated_mass_lbm"), mass, "lbm")
    _in_range(f, t.key("mated_mass_lbm"), mass, 0.0, MATED_MASS_MAX_LBM, "lbm", lo_open=True)
    iyy = t.number("mated_iyy_lbm_in2", "lbm in^2")
    _positive(f, t.key("mated_iyy_lbm_in2"), iyy, "lbm in^2")
    _in_range(
        f, t.key("mated_iyy_lbm_in2"), iyy, 0.0, MATED_IYY_MAX_LBM_IN2, "lbm in^2", lo_open=True
    )
    k = math.sqrt(iyy / mass)
    lo, hi = GYRATION_RADIUS_RANGE_IN
    if not lo <= k <= hi:
        raise DataError(
            f,
            t.key("mated_iyy_lbm_in2"),
            f"{iyy:g} lbm in^2 with mated_mass_lbm {mass:g} lbm gives a radius of gyration of "
            f"{k:.4g} in",
            f"{lo:g} <= sqrt(mated_iyy_lbm_in2 / mated_mass_lbm) <= {hi:g} in",
        )
    return Table1(
        altitude_ft=alt,
        velocity_fps=vel,
        ramp_angle_deg=ramp,
        mated_mass_lbm=mass,
        mated_iyy_lbm_in2=iyy,
    )


def _parse_events(ev: _Obj) -> dict[str, float]:
    """Event times (s t-RC): known names, ramp clear = 0, and the order of docs/flight_format.md."""
    f = ev.file
    known = REQUIRED_EVENTS + OPTIONAL_EVENTS
    for name in ev.raw:
        if name not in known:
            raise DataError(f, ev.key(name), "unknown event name", f"one of {', '.join(known)}")
    events = {name: ev.number(name, "s") for name in REQUIRED_EVENTS}
    for name in OPTIONAL_EVENTS:
        if name in ev.raw and ev.raw[name] is not None:
            events[name] = ev.number(name, "s")
    for name, t in events.items():
        _in_range(f, ev.key(name), t, *EVENT_RANGE_S, "s")

    rc = events["ramp_clear_s"]
    if abs(rc) > 1e-9:
        raise DataError(
            f, ev.key("ramp_clear_s"), f"is {rc:g} s", "0 (t = 0 is ramp clear by definition)"
        )
    for prev, name in zip(REQUIRED_EVENTS[:-1], REQUIRED_EVENTS[1:], strict=True):
        if events[name] < events[prev]:
            raise DataError(
                f,
                ev.key(name),
                f"{name} = {events[name]:g} s is before {prev} = {events[prev]:g} s",
                f"events in order {_EVENT_ORDER_TEXT}",
            )
    bounds = {
        "cg_over_edge_s": ("aft_edge_off_s", "ramp_clear_s"),
        "confluence_release_s": ("green_light_s", "end_of_data_s"),
        "programmer_line_stretch_s": ("green_light_s", "end_of_data_s"),
    }
    for name, (lo, hi) in bounds.items():
        if name in events and not events[lo] <= events[name] <= events[hi]:
            raise DataError(
                f,
                ev.key(name),
                f"{name} = {events[name]:g} s is outside [{lo}, {hi}] = "
                f"[{events[lo]:g}, {events[hi]:g}] s",
                f"{lo} <= {name} <= {hi}",
            )
    return events


def _parse_density(d: _Obj) -> DensityTable:
    """Balloon density profile: equal lengths, altitudes strictly increasing, density > 0."""
    f = d.file
    alt = d.numbers("altitude_ft", "ft", min_len=2)
    rho = d.numbers("density_slug_per_ft3", "slug/ft^3", min_len=2)
    if alt.shape != rho.shape:
        raise DataError(
            f,
            d.key("density_slug_per_ft3"),
            f"has {rho.size} entries but altitude_ft has {alt.size}",
            "one density per altitude (lists of equal length)",
        )
    for i, a in enumerate(alt):
        _in_range(f, d.key(f"altitude_ft[{i}]"), float(a), MIN_ALTITUDE_FT, MAX_ALTITUDE_FT, "ft")
        if i > 0 and a <= alt[i - 1]:
            raise DataError(
                f,
                d.key(f"altitude_ft[{i}]"),
                f"{a:g} ft is not above the previous altitude {alt[i - 1]:g} ft",
                "strictly increasing altitudes",
            )
    for i, r in enumerate(rho):
        key = d.key(f"density_slug_per_ft3[{i}]")
        _positive(f, key, float(r), "slug/ft^3")
        if r > DENSITY_MAX_SLUG_PER_FT3:
            raise DataError(
                f,
                key,
                f"{r:g} slug/ft^3 is implausibly large (wrong unit? 1.2 is kg/m^3)",
                f"0 < density <= {DENSITY_MAX_SLUG_PER_FT3:g} slug/ft^3",
            )
    return DensityTable(altitude_ft=_ro(alt), density_slug_per_ft3=_ro(rho))


def _parse_pitch_rate(p: _Obj) -> AircraftPitchRate:
    """Aircraft pitch-rate samples: equal lengths, times strictly increasing."""
    t, q = _parse_rate_table(p, "q_dps", "pitch rate")
    source = p.raw.get("source")
    return AircraftPitchRate(
        t_rc_s=_ro(t), q_dps=_ro(q), source=source if isinstance(source, str) else None
    )


def _parse_lateral_rate(p: _Obj, column: str) -> AircraftLateralRate:
    """Aircraft roll- (``p_dps``) or yaw-rate (``r_dps``) samples, checked as the pitch rate."""
    t, v = _parse_rate_table(p, column, "roll rate" if column == "p_dps" else "yaw rate")
    source = p.raw.get("source")
    return AircraftLateralRate(
        t_rc_s=_ro(t), rate_dps=_ro(v), source=source if isinstance(source, str) else None
    )


def _parse_rate_table(p: _Obj, column: str, what: str) -> tuple[np.ndarray, np.ndarray]:
    """``t_rc_s`` and ``column`` of a rate object: equal lengths, in range, times strictly
    increasing (DataError naming the file, the key and the entry)."""
    f = p.file
    t = p.numbers("t_rc_s", "s")
    q = p.numbers(column, "deg/s")
    if t.shape != q.shape:
        raise DataError(
            f,
            p.key(column),
            f"has {q.size} entries but t_rc_s has {t.size}",
            f"one {what} per time (lists of equal length)",
        )
    for i in range(t.size):
        _in_range(f, p.key(f"t_rc_s[{i}]"), float(t[i]), *EVENT_RANGE_S, "s")
        _in_range(
            f,
            p.key(f"{column}[{i}]"),
            float(q[i]),
            -AIRCRAFT_RATE_MAX_DPS,
            AIRCRAFT_RATE_MAX_DPS,
            "deg/s",
        )
    for i in range(1, t.size):
        if t[i] <= t[i - 1]:
            raise DataError(
                f,
                p.key(f"t_rc_s[{i}]"),
                f"{t[i]:g} s is not after the previous time {t[i - 1]:g} s",
                "strictly increasing times",
            )
    return t, q


def _parse_sensors(s: _Obj, line_load: bool, has_loads: bool) -> dict[str, float]:
    """Noise sigmas per BET column (column units), line-load and loads.csv fractions of reading."""
    f = s.file
    rate = s.number("sample_rate_hz", "Hz")
    if abs(rate - BET_RATE_HZ) > 1e-9:
        raise DataError(
            f, s.key("sample_rate_hz"), f"is {rate:g} Hz", f"{BET_RATE_HZ:g} (bet.csv rate)"
        )
    out: dict[str, float] = {}
    for col in BET_COLUMNS[1:-1]:
        unit = _unit_of(col)
        sigma = s.obj(col).number("sigma", unit)
        _in_range(f, s.key(f"{col}.sigma"), sigma, *SIGMA_RANGES[col], unit, lo_open=True)
        out[col] = sigma
    for col, like in LATERAL_SIGMA_LIKE.items():  # optional: a 6-DOF fit's lateral columns
        if col in s.raw:
            unit = _unit_of(col)
            sigma = s.obj(col).number("sigma", unit)
            _in_range(f, s.key(f"{col}.sigma"), sigma, *SIGMA_RANGES[like], unit, lo_open=True)
            out[col] = sigma
    if line_load or "line_load_lbf" in s.raw:
        key = s.key("line_load_lbf.sigma_fraction_of_reading")
        frac = s.obj("line_load_lbf").number("sigma_fraction_of_reading", "fraction of reading")
        _in_range(f, key, frac, 0.0, SIGMA_FRACTION_MAX, "(fraction)", lo_open=True)
        out["line_load_lbf_sigma_fraction"] = frac
    loads_csv = s.get("loads_csv") if has_loads else s.raw.get("loads_csv")
    if has_loads:
        lc = s.obj("loads_csv")
        lrate = lc.number("sample_rate_hz", "Hz")
        if abs(lrate - LOADS_RATE_HZ) > 1e-9:
            raise DataError(
                f,
                lc.key("sample_rate_hz"),
                f"is {lrate:g} Hz",
                f"{LOADS_RATE_HZ:g} (loads.csv rate)",
            )
        frac = lc.number("sigma_fraction_of_reading", "fraction of reading")
        key = lc.key("sigma_fraction_of_reading")
        _in_range(f, key, frac, 0.0, SIGMA_FRACTION_MAX, "(fraction)", lo_open=True)
        out["loads_sigma_fraction"] = frac
    elif loads_csv is not None:
        raise DataError(
            f, s.key("loads_csv"), "is given but loads_file is null", "null on a standard flight"
        )
    return out


# ---------------------------------------------------------------------------------------------
# CSV files
# ---------------------------------------------------------------------------------------------


def _unit_of(column: str) -> str:
    """Unit suffix of a column name (text after the last underscore)."""
    return column.rsplit("_", 1)[-1]


def _quantity_of(column: str) -> str:
    """Quantity part of a column name (text before the last underscore, or the whole name)."""
    parts = column.rsplit("_", 1)
    return parts[0]


def _describe(column: str) -> str:
    """``'q_dps' (pitch rate in degrees per second)``."""
    q, u = _quantity_of(column), _unit_of(column)
    return f"'{column}' ({_QUANTITY_WORDS.get(q, q)} in {_UNIT_WORDS.get(u, u)})"


def _check_header(file: Path, header: list[str], columns: tuple[str, ...]) -> list[int]:
    """Position in ``header`` of every required column (read by name, in any order; other
    columns are extra: kept, ignored by the model). DataError naming the first missing,
    repeated, unnamed or wrongly-united column."""
    required = ",".join(columns)
    expected_all = f"the columns {required} (any order; extra columns are kept)"
    seen: dict[str, int] = {}
    for pos, name in enumerate(header):
        n = pos + 1
        if name == "":
            raise DataError(
                file, f"column {n}", f"column {n} has no name", "a name for every column", row=1
            )
        if name in seen:
            raise DataError(
                file,
                name,
                f"column {n} repeats '{name}' (column {seen[name] + 1})",
                "each column name once",
                row=1,
            )
        seen[name] = pos
    positions = []
    for want in columns:
        if want in seen:
            positions.append(seen[want])
            continue
        for pos, got in enumerate(header):
            n = pos + 1
            if got in columns:
                continue
            if got.lower() == want.lower():
                problem = f"column {n} is '{got}': names are case-sensitive"
            elif _quantity_of(got) == _quantity_of(want) and got != _quantity_of(want):
                problem = (
                    f"column {n} is '{got}': wrong unit '{_unit_of(got)}' for "
                    f"{_QUANTITY_WORDS.get(_quantity_of(want), want)}"
                )
            elif got == _quantity_of(want):
                problem = f"column {n} is '{got}': missing unit suffix"
            else:
                continue
            raise DataError(
                file, want, problem, f"{_describe(want)} as '{want}'; {expected_all}", row=1
            )
        raise DataError(
            file,
            want,
            f"missing column '{want}' (header {short(','.join(header), 120)})",
            f"{_describe(want)}; {expected_all}",
            row=1,
        )
    return positions


#: Unit suffixes of other systems, refused on an optional column's quantity.
_OTHER_UNITS = frozenset({"rad", "rps", "rads", "radps", "mps", "ms", "m", "kt", "kts", "mph"})


def _check_optional_units(file: Path, header: list[str], optional: tuple[str, ...]) -> None:
    """DataError for a header column with the quantity of an optional column and another known
    unit (``roll_rad`` for ``roll_deg``): such a column would otherwise be kept as an extra."""
    for pos, got in enumerate(header):
        for want in optional:
            if got == want or _quantity_of(got) != _quantity_of(want):
                continue
            if _unit_of(got) in _UNIT_WORDS or _unit_of(got) in _OTHER_UNITS:
                raise DataError(
                    file,
                    got,
                    f"column {pos + 1} is '{got}': wrong unit '{_unit_of(got)}' for "
                    f"{_QUANTITY_WORDS.get(_quantity_of(want), want)}",
                    f"the optional lateral column {_describe(want)} as '{want}'",
                    row=1,
                )


class _Span:
    """Where a CSV's frames must lie: the first frame (``first``), the last (``last``) and the
    latest time a frame may have (``t_max``); each check raises the DataError of its file."""

    def __init__(self, first, last, t_max: float, late):
        self.first = first
        """``first(t, line)``: checks the first frame's time."""
        self.last = last
        """``last(t, line)``: checks the last frame's time."""
        self.t_max = t_max
        self.late = late
        """``late(t, line)``: the DataError of a frame after ``t_max``."""


def _lines(file: Path, max_bytes: int) -> Iterator[str]:
    """Decoded lines of ``file`` read one at a time (binary, then UTF-8 per line): DataError on
    a line longer than ``max_bytes`` or a line that is not UTF-8, naming its line number."""
    try:
        fh = file.open("rb")
    except OSError as e:
        raise DataError(file, None, f"cannot read file ({e.strerror})", "a readable file") from e
    with fh:
        n = 0
        while True:
            try:
                raw = fh.readline(max_bytes + 1)
            except OSError as e:
                raise DataError(
                    file, None, f"cannot read file ({e.strerror})", "a readable file", row=n + 1
                ) from e
            if not raw:
                return
            n += 1
            if len(raw) > max_bytes:
                raise DataError(
                    file,
                    None,
                    f"line longer than {max_bytes} bytes",
                    f"one frame per line of at most {max_bytes} bytes (the shipped lines have 72)",
                    row=n,
                )
            try:
                text = raw.decode("utf-8-sig" if n == 1 else "utf-8")
            except UnicodeDecodeError as e:
                raise DataError(
                    file,
                    None,
                    f"not UTF-8 text (byte {e.start} of the line)",
                    "UTF-8 encoded text",
                    row=n,
                ) from e
            yield text


def _read_csv(
    file: Path,
    columns: tuple[str, ...],
    rate_hz: float,
    span: _Span,
    optional: tuple[str, ...] = (),
) -> tuple[Channels, np.ndarray]:
    """Parse a CSV with a time_s column on the k / rate_hz grid, streaming: the file is read one
    line at a time and the first bad row stops the reading (a file of any size costs at most the
    rows before it; every frame must lie within ``span``, so the rows kept are bounded by the
    time span of meta.json, and a line by :data:`MAX_LINE_BYTES`).

    Checks per row, in this order: line length and UTF-8, quotes, field count (blank lines
    between frames), the time cell (empty, number, finite, grid, duplicate, backward, gap, first
    frame, after the last frame), then every other cell (number, finite, :data:`COLUMN_RANGES`).
    The ``optional`` columns the header has are read and checked like the required ones (after
    them, in ``optional``'s order); a header column with an optional column's quantity and
    another unit is refused.

    Returns the channels and the 1-based file line number of each frame.
    """
    if not file.exists():
        raise DataError(file, None, "file is missing", f"{file.name} in the flight folder")
    if not file.is_file():
        raise DataError(file, None, "is not a regular file", f"a {file.name} file")
    reader = csv.reader(_lines(file, MAX_LINE_BYTES))
    ncol = len(columns)  # fields per row: len(header), once the header is read
    header_text = ",".join(columns)
    pos: list[int] = list(range(ncol))  # position of each required column in a row
    extra_pos: list[int] = []  # positions of the extra columns
    extra_rows: list[list[str]] = []
    dt = 1.0 / rate_hz
    ranges = [COLUMN_RANGES.get(c) for c in columns]
    rows: list[list[float]] = []
    lines: list[int] = []
    start = 1
    blank_from = None  # first line of a run of blank lines not yet followed by a frame
    n_blank = 0
    header: list[str] | None = None
    k_prev = None
    gap = None  # (DataError of a gap, k before it): reported unless the next row steps back
    rows_iter = iter(reader)

    def next_row():
        nonlocal start
        try:
            row = next(rows_iter)
        except StopIteration:
            return None
        except csv.Error as e:
            raise DataError(
                file, None, f"malformed CSV ({e})", "comma-separated values", row=start
            ) from e
        if reader.line_num != start:
            raise DataError(
                file,
                None,
                f"quoted field runs from line {start} to line {reader.line_num} (unbalanced quote)",
                "one record per line, no quotes",
                row=start,
            )
        line = start
        start = reader.line_num + 1
        return line, [cell.strip() for cell in row]

    while True:
        got = next_row()
        if got is None:
            break
        line, row = got
        if not any(row):
            if blank_from is None:
                blank_from = line
            n_blank += 1
            if n_blank > MAX_BLANK_LINES:
                raise DataError(
                    file,
                    None,
                    f"more than {MAX_BLANK_LINES} blank lines from line {blank_from}",
                    "one row per frame (a few blank lines at the end are tolerated)",
                    row=blank_from,
                )
            continue
        if header is None:
            if blank_from is not None or not any(row):
                raise DataError(file, None, "header row is missing", f"header {header_text}", row=1)
            if all(_cell_value(cell) is not None for cell in row if cell):
                raise DataError(
                    file,
                    None,
                    "header row is missing (line 1 holds numbers)",
                    f"header {header_text}",
                    row=1,
                )
            pos = _check_header(file, row, columns)
            _check_optional_units(file, row, optional)
            opt = tuple(c for c in optional if c in row)
            pos += [row.index(c) for c in opt]
            columns = columns + opt
            ranges = [COLUMN_RANGES.get(c) for c in columns]
            extra_pos = [i for i in range(len(row)) if i not in set(pos)]
            header = row
            ncol = len(row)
            header_text = ",".join(row)
            continue
        if blank_from is not None:
            raise DataError(
                file,
                None,
                "blank line",
                f"{ncol} comma-separated fields ({header_text})",
                row=blank_from,
            )
        if len(row) != ncol:
            raise DataError(
                file,
                None,
                f"row has {len(row)} field{'' if len(row) == 1 else 's'}",
                f"{ncol} comma-separated fields ({header_text})",
                row=line,
            )
        values = [math.nan] * len(columns)
        # time cell
        cell = row[pos[0]]
        t = _cell_value(cell) if cell else None
        if t is None or not math.isfinite(t):
            _raise_gap(gap)
            if cell == "":
                raise DataError(
                    file,
                    columns[0],
                    "time is empty",
                    "a time in every row (time_s is never missing)",
                    row=line,
                )
            if t is None:
                raise DataError(file, columns[0], _bad_cell(cell), "a number of seconds", row=line)
            raise DataError(
                file, columns[0], f"non-finite value {short(cell)}", "a finite time", row=line
            )
        if t > span.t_max:
            _raise_gap(gap)
            raise span.late(t, line)
        if k_prev is None:
            span.first(t, line)
        elif t < rows[-1][0] - TIME_GRID_TOL_S:  # also a swap of two rows: a gap, a step back
            raise DataError(
                file,
                columns[0],
                f"non-monotonic time: {t:g} s comes after {rows[-1][0]:g} s (row {lines[-1]})",
                "strictly increasing times",
                row=line,
            )
        _raise_gap(gap)
        k = round(t * rate_hz)  # |t| is bounded here: by the first frame and t_max
        if abs(t - k * dt) > TIME_GRID_TOL_S:
            raise DataError(
                file,
                columns[0],
                f"time {t:.6f} s is off the {rate_hz:g} Hz grid" + _rate_hint(rows, t, rate_hz),
                f"time_s = k x {dt:g} s (within {TIME_GRID_TOL_S:g} s)",
                row=line,
            )
        if k_prev is not None:
            step = k - k_prev
            t_prev = rows[-1][0]
            if step <= 0:
                raise DataError(
                    file,
                    columns[0],
                    f"duplicated time {t:g} s (rows {lines[-1]} and {line})",
                    "strictly increasing times, one row per frame",
                    row=line,
                )
            if step > 1:
                gap = DataError(
                    file,
                    columns[0],
                    f"time jumps from {t_prev:g} s to {t:g} s: {_frames(step - 1)} missing"
                    + _rate_hint(rows, t, rate_hz),
                    f"one row every {dt:g} s (missing values are empty fields, not missing rows)",
                    row=line,
                )
        values[0] = t
        # data cells
        for j in range(1, len(columns)):
            cell = row[pos[j]]
            if cell == "":
                continue
            x = _cell_value(cell)
            if x is None:
                _raise_gap(gap)
                unit = _unit_of(columns[j])
                raise DataError(
                    file,
                    columns[j],
                    _bad_cell(cell),
                    f"a number in {_UNIT_WORDS.get(unit, unit)} or an empty field for a missing "
                    "value",
                    row=line,
                )
            if not math.isfinite(x):
                _raise_gap(gap)
                count, last = 1, line
                while count < MAX_BURST_ROWS:  # how long the burst is (bounded look-ahead)
                    try:
                        nxt = next_row()
                    except DataError:
                        break
                    if nxt is None or len(nxt[1]) != ncol:
                        break
                    v = _cell_value(nxt[1][pos[j]]) if nxt[1][pos[j]] else 0.0
                    if v is None or math.isfinite(v):
                        break
                    count, last = count + 1, nxt[0]
                burst = f" in {count} consecutive rows {line}-{last}" if count > 1 else ""
                raise DataError(
                    file,
                    columns[j],
                    f"non-finite value {short(cell)}{burst}",
                    "a finite number, or an empty field for a missing value",
                    row=line,
                )
            rng = ranges[j]
            if rng is not None and not rng[0] <= x <= rng[1]:
                _raise_gap(gap)
                raise DataError(
                    file,
                    columns[j],
                    f"{x:g} {rng[2]} is outside the physical range",
                    f"{rng[0]:g} <= {columns[j]} <= {rng[1]:g} {rng[2]}",
                    row=line,
                )
            values[j] = x
        rows.append(values)
        extra_rows.append([row[i] for i in extra_pos])
        lines.append(line)
        k_prev = k

    _raise_gap(gap)
    if header is None:
        raise DataError(
            file, None, "file is empty", f"the {file.name} content of docs/flight_format.md"
        )
    if not rows:
        raise DataError(
            file, None, "no data rows after the header", f"one row per frame at {rate_hz:g} Hz"
        )
    span.last(rows[-1][0], lines[-1])
    data = np.asarray(rows, dtype=np.float64).reshape(len(rows), len(columns))
    line_arr = np.asarray(lines, dtype=np.int64)
    values = {c: _ro(data[:, j].copy()) for j, c in enumerate(columns) if j}
    mask = {c: _ro(np.isfinite(v)) for c, v in values.items()}
    extra = {header[i]: _extra_column([r[k] for r in extra_rows]) for k, i in enumerate(extra_pos)}
    return Channels(
        time_s=_ro(data[:, 0].copy()), values=values, mask=mask, rate_hz=rate_hz, extra=extra
    ), line_arr


def _rate_hint(rows: list, t: float, rate_hz: float) -> str:
    """At the second frame: the sample rate the file seems to have, and what to do about it."""
    if len(rows) != 1:
        return ""
    dt = t - rows[0][0]
    if dt <= 0:
        return ""
    return (
        f" (frames {dt:g} s apart from the start: the file looks sampled at {1.0 / dt:.4g} Hz; "
        f"this file must be sampled at {rate_hz:g} Hz: resample it onto k x {1.0 / rate_hz:g} s, "
        "docs/flight_format.md)"
    )


def _extra_column(cells: list[str]) -> np.ndarray:
    """An extra column's cells: float64 (NaN where empty) when every cell is a number or empty,
    else the text as written (object array). Read-only; never checked against a range."""
    vals = [math.nan if c == "" else _cell_value(c) for c in cells]
    if all(v is not None for v in vals):
        return _ro(np.asarray(vals, dtype=np.float64))
    return _ro(np.asarray(cells, dtype=object))


def _bad_cell(cell: str) -> str:
    """Problem text of a cell that is not a number (long cells echoed truncated)."""
    if len(cell) > MAX_CELL_CHARS:
        return f"cell of {len(cell)} characters ({short(cell, 24)}), too long for a number"
    return f"non-numeric value {short(cell)}"


def _raise_gap(gap: DataError | None) -> None:
    """Report a pending time gap (held back one row: a swap of two rows reads as non-monotonic)."""
    if gap is not None:
        raise gap


def _cell_value(cell: str) -> float | None:
    """Float of a numeric cell (ASCII digits only), NaN/inf for non-finite text, None when not
    a number. Python's float() alone would also take '1_000', ' 1' or Arabic-Indic digits."""
    if len(cell) <= MAX_CELL_CHARS and _NUMBER_RE.fullmatch(cell):
        return float(cell)
    if cell.lower() in _NONFINITE_TEXT:
        return float(cell.lower().replace("infinity", "inf"))
    return None


def _frames(n: int) -> str:
    """``1 frame`` / ``3 frames``."""
    return f"{n} frame" if n == 1 else f"{n} frames"


def _first_true(a: np.ndarray) -> int | None:
    """Index of the first True in ``a``, or None."""
    idx = np.flatnonzero(a)
    return int(idx[0]) if idx.size else None


def _bet_span(file: Path, events: Mapping[str, float]) -> _Span:
    """bet.csv: the first frame at or after green light, the last at end_of_data_s."""
    green, end = events["green_light_s"], events["end_of_data_s"]

    def first(t0: float, line: int) -> None:
        if t0 < green - TIME_GRID_TOL_S or t0 >= green + GREEN_LIGHT_TOL_S - TIME_GRID_TOL_S:
            raise DataError(
                file,
                "time_s",
                f"first frame {t0:g} s is not the first frame at or after green light "
                f"(green_light_s = {green:g} s)",
                f"a first frame in [{green:g}, {green + GREEN_LIGHT_TOL_S:g}) s",
                row=line,
            )

    def last(t1: float, line: int) -> None:
        if abs(t1 - end) > END_OF_DATA_TOL_S:
            raise DataError(
                file,
                "time_s",
                f"last frame {t1:g} s does not match end_of_data_s = {end:g} s",
                f"a last frame within {END_OF_DATA_TOL_S:g} s of end_of_data_s",
                row=line,
            )

    def late(t: float, line: int) -> DataError:
        return DataError(
            file,
            "time_s",
            f"frame at {t:g} s is after end_of_data_s = {end:g} s",
            f"a last frame within {END_OF_DATA_TOL_S:g} s of end_of_data_s",
            row=line,
        )

    return _Span(first, last, end + END_OF_DATA_TOL_S, late)


def _loads_span(file: Path) -> _Span:
    """loads.csv: -0.5 .. 2.0 s t-RC."""

    def first(t0: float, line: int) -> None:
        if abs(t0 - LOADS_START_S) > TIME_GRID_TOL_S:
            raise DataError(
                file,
                "time_s",
                f"first frame is {t0:g} s",
                f"a first frame at {LOADS_START_S:g} s t-RC",
                row=line,
            )

    def last(t1: float, line: int) -> None:
        if abs(t1 - LOADS_END_S) > TIME_GRID_TOL_S:
            raise DataError(
                file,
                "time_s",
                f"last frame is {t1:g} s",
                f"a last frame at {LOADS_END_S:g} s t-RC",
                row=line,
            )

    def late(t: float, line: int) -> DataError:
        return DataError(
            file,
            "time_s",
            f"frame at {t:g} s is after the last frame",
            f"a last frame at {LOADS_END_S:g} s t-RC",
            row=line,
        )

    return _Span(first, last, LOADS_END_S + TIME_GRID_TOL_S, late)


def _check_bet(file: Path, bet: Channels, lines: np.ndarray, meta: dict[str, Any]) -> None:
    """Consistency of bet.csv channels with meta.json (times and ranges are checked while
    reading)."""
    for col in BET_COLUMNS[1:]:
        n = int(bet.mask[col].sum())
        if col == "line_load_lbf" and not meta["line_load_instrumented"]:
            i = _first_true(bet.mask[col])
            if i is not None:
                raise DataError(
                    file,
                    col,
                    f"has a value ({bet.values[col][i]:g}) but meta.json says "
                    "line_load_instrumented: false",
                    "an empty line_load_lbf column on a flight without a load link",
                    row=int(lines[i]),
                )
        elif n == 0:
            why = " (meta.json: line_load_instrumented true)" if col == "line_load_lbf" else ""
            raise DataError(
                file,
                col,
                f"channel is entirely missing (all {len(bet)} fields empty){why}",
                "values for an instrumented channel",
            )


def _check_loads(file: Path, loads: Channels, lines: np.ndarray) -> None:
    """Every loads.csv channel has values (the span is checked while reading)."""
    for col in LOADS_COLUMNS[1:]:
        if not loads.mask[col].any():
            raise DataError(
                file,
                col,
                f"channel is entirely missing (all {len(loads)} fields empty)",
                "values for every loads.csv channel",
            )


def _ro(a: np.ndarray) -> np.ndarray:
    """Mark an array read-only (Flight data is immutable) and return it."""
    a.setflags(write=False)
    return a
