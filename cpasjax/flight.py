"""Reader and validator of one flight folder: ``meta.json``, ``bet.csv`` and optional ``loads.csv``.

This is the I/O edge of cpasjax: everything here is plain numpy (float64) and Python, not JAX. The
format is described in BET_FORMAT.md (docs). Times are seconds from ramp clear (t-RC).

Every problem found raises :class:`cpasjax.errors.DataError` naming the file, the field or column,
the 1-based line number in the file where it applies (header = line 1) and what was expected. Only
the first problem found is reported. The checks run in this order: meta.json, bet.csv, loads.csv.

Missing values (empty CSV fields) are carried as NaN in ``Channels.values`` together with a
``Channels.mask`` that is False there; they are never replaced by zeros.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cpasjax.errors import DataError
from cpasjax.physics.atmosphere import MAX_ALTITUDE_FT, MIN_ALTITUDE_FT

__all__ = [
    "BET_COLUMNS",
    "BET_RATE_HZ",
    "CONFIGURATIONS",
    "FORMAT_VERSION",
    "LOADS_COLUMNS",
    "LOADS_RATE_HZ",
    "OPTIONAL_EVENTS",
    "REQUIRED_EVENTS",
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

# Physical ranges (Table 1 and plausibility of the BET).
VELOCITY_MAX_FPS = 2000.0
RAMP_ANGLE_RANGE_DEG = (-10.0, 20.0)
PITCH_MAX_ABS_DEG = 360.0
#: Upper bound of a plausible air density, slug/ft^3 (sea level is 0.00238; 1.2 means kg/m^3).
DENSITY_MAX_SLUG_PER_FT3 = 0.004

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
_NUMBER_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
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

    @property
    def columns(self) -> tuple[str, ...]:
        """Data column names in file order."""
        return tuple(self.values)

    def __len__(self) -> int:
        """Number of frames (rows)."""
        return int(self.time_s.shape[0])

    def present(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Times (s t-RC) and values of the samples of ``name`` that are present."""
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

    def channel(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(time_s, values, mask)`` of a bet.csv or loads.csv column (bet.csv first).

        Raises KeyError naming the known columns where ``name`` is in neither file.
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

    Raises FileNotFoundError / NotADirectoryError where ``path`` is not an existing folder, and
    :class:`DataError` for the first problem found in its files.
    """
    folder = Path(path)
    if not folder.exists():
        raise FileNotFoundError(2, "flight folder not found", str(folder))
    if not folder.is_dir():
        raise NotADirectoryError(20, "flight path is not a folder", str(folder))

    meta_file = folder / META_FILE
    meta = _parse_meta(meta_file)

    bet_file = folder / BET_FILE
    bet, bet_lines = _read_csv(bet_file, BET_COLUMNS, BET_RATE_HZ)
    _check_bet(bet_file, bet, bet_lines, meta)

    loads = None
    if meta["loads_file"] is not None:
        loads_file = folder / meta["loads_file"]
        loads, loads_lines = _read_csv(loads_file, LOADS_COLUMNS, LOADS_RATE_HZ)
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
        text = file.read_bytes().decode("utf-8-sig")
    except OSError as e:
        raise DataError(file, None, f"cannot read file ({e.strerror})", "a readable file") from e
    except UnicodeDecodeError as e:
        line = file.read_bytes()[: e.start].count(b"\n") + 1
        raise DataError(
            file, None, f"not UTF-8 text (byte {e.start})", "UTF-8 encoded text", row=line
        ) from e
    if not text.strip():
        raise DataError(file, None, "file is empty", f"the {file.name} content of BET_FORMAT.md")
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
    try:
        raw = json.loads(text, object_pairs_hook=_no_duplicate_keys(file))
    except json.JSONDecodeError as e:
        raise DataError(
            file,
            None,
            f"invalid JSON: {e.msg} at line {e.lineno}, column {e.colno}",
            "a valid JSON object",
            row=e.lineno,
        ) from e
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
        return np.array(
            [_number(self.file, f"{key}[{i}]", v, unit) for i, v in enumerate(value)],
            dtype=np.float64,
        )


def _json_type(value: Any) -> str:
    """JSON type name of a parsed value."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "list"
    return "object"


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
    iyy = t.number("mated_iyy_lbm_in2", "lbm in^2")
    _positive(f, t.key("mated_iyy_lbm_in2"), iyy, "lbm in^2")
    return Table1(
        altitude_ft=alt,
        velocity_fps=vel,
        ramp_angle_deg=ramp,
        mated_mass_lbm=mass,
        mated_iyy_lbm_in2=iyy,
    )


def _parse_events(ev: _Obj) -> dict[str, float]:
    """Event times (s t-RC): known names, ramp clear = 0, and the order of BET_FORMAT.md."""
    f = ev.file
    known = REQUIRED_EVENTS + OPTIONAL_EVENTS
    for name in ev.raw:
        if name not in known:
            raise DataError(f, ev.key(name), "unknown event name", f"one of {', '.join(known)}")
    events = {name: ev.number(name, "s") for name in REQUIRED_EVENTS}
    for name in OPTIONAL_EVENTS:
        if name in ev.raw and ev.raw[name] is not None:
            events[name] = ev.number(name, "s")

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
    f = p.file
    t = p.numbers("t_rc_s", "s")
    q = p.numbers("q_dps", "deg/s")
    if t.shape != q.shape:
        raise DataError(
            f,
            p.key("q_dps"),
            f"has {q.size} entries but t_rc_s has {t.size}",
            "one pitch rate per time (lists of equal length)",
        )
    for i in range(1, t.size):
        if t[i] <= t[i - 1]:
            raise DataError(
                f,
                p.key(f"t_rc_s[{i}]"),
                f"{t[i]:g} s is not after the previous time {t[i - 1]:g} s",
                "strictly increasing times",
            )
    source = p.raw.get("source")
    return AircraftPitchRate(
        t_rc_s=_ro(t), q_dps=_ro(q), source=source if isinstance(source, str) else None
    )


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
        sigma = s.obj(col).number("sigma", _unit_of(col))
        if sigma < 0.0:
            raise DataError(f, s.key(f"{col}.sigma"), f"is negative ({sigma:g})", "sigma >= 0")
        out[col] = sigma
    if line_load or "line_load_lbf" in s.raw:
        frac = s.obj("line_load_lbf").number("sigma_fraction_of_reading", "fraction of reading")
        if frac < 0.0:
            raise DataError(
                f,
                s.key("line_load_lbf.sigma_fraction_of_reading"),
                f"is negative ({frac:g})",
                "a fraction >= 0",
            )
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
        if frac < 0.0:
            raise DataError(
                f, lc.key("sigma_fraction_of_reading"), f"is negative ({frac:g})", "a fraction >= 0"
            )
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


def _check_header(file: Path, header: list[str], columns: tuple[str, ...]) -> None:
    """DataError naming the first missing, extra, misordered or wrongly-united column."""
    expected_header = ",".join(columns)
    for pos, want in enumerate(columns):
        n = pos + 1
        if pos >= len(header):
            raise DataError(
                file,
                want,
                f"missing column {n} (header has {len(header)} columns)",
                f"{_describe(want)} at column {n}; header {expected_header}",
                row=1,
            )
        got = header[pos]
        if got == want:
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
        elif got in columns:
            where = columns.index(got) + 1
            problem = f"column {n} is '{got}', which belongs at column {where} (misordered columns)"
        elif want not in header:
            problem = f"missing column '{want}' (column {n} is '{got}')"
        else:
            problem = f"unexpected column '{got}' at column {n}"
        raise DataError(
            file,
            want,
            problem,
            f"{_describe(want)} at column {n}; header {expected_header}",
            row=1,
        )
    if len(header) > len(columns):
        n = len(columns) + 1
        raise DataError(
            file,
            header[len(columns)] or f"column {n}",
            f"extra column {n} '{header[len(columns)]}' after '{columns[-1]}'",
            f"exactly {len(columns)} columns; header {expected_header}",
            row=1,
        )


def _read_csv(file: Path, columns: tuple[str, ...], rate_hz: float) -> tuple[Channels, np.ndarray]:
    """Parse a CSV with a time_s column on the k / rate_hz grid.

    Returns the channels and the 1-based file line number of each frame.
    """
    text = _read_text(file)
    reader = csv.reader(io.StringIO(text, newline=""))
    rows: list[list[str]] = []
    lines: list[int] = []
    start = 1
    try:
        for row in reader:
            if reader.line_num != start:
                raise DataError(
                    file,
                    None,
                    f"quoted field runs from line {start} to line {reader.line_num} "
                    "(unbalanced quote)",
                    "one record per line, no quotes",
                    row=start,
                )
            rows.append([cell.strip() for cell in row])
            lines.append(start)
            start = reader.line_num + 1
    except csv.Error as e:
        raise DataError(
            file, None, f"malformed CSV ({e})", "comma-separated values", row=start
        ) from e

    header = rows[0]
    if not any(header):
        raise DataError(file, None, "header row is missing", f"header {','.join(columns)}", row=1)
    if all(_cell_value(cell) is not None for cell in header if cell):
        raise DataError(
            file,
            None,
            "header row is missing (line 1 holds numbers)",
            f"header {','.join(columns)}",
            row=1,
        )
    _check_header(file, header, columns)

    # Trailing blank lines are tolerated; blank lines between frames are not.
    while rows and not any(rows[-1]):
        rows.pop()
        lines.pop()
    body, body_lines = rows[1:], lines[1:]
    if not body:
        raise DataError(
            file, None, "no data rows after the header", f"one row per frame at {rate_hz:g} Hz"
        )
    ncol = len(columns)
    for row, line in zip(body, body_lines, strict=True):
        if len(row) != ncol:
            problem = (
                "blank line"
                if not any(row)
                else f"row has {len(row)} field{'' if len(row) == 1 else 's'}"
            )
            raise DataError(
                file,
                None,
                problem,
                f"{ncol} comma-separated fields ({','.join(columns)})",
                row=line,
            )

    data = np.full((len(body), ncol), np.nan, dtype=np.float64)
    for i, row in enumerate(body):
        for j, cell in enumerate(row):
            if cell == "":
                if j == 0:
                    raise DataError(
                        file,
                        columns[0],
                        "time is empty",
                        "a time in every row (time_s is never missing)",
                        row=body_lines[i],
                    )
                continue
            x = _cell_value(cell)
            if x is None:
                raise DataError(
                    file,
                    columns[j],
                    f"non-numeric value {cell!r}",
                    f"a number in {_UNIT_WORDS.get(_unit_of(columns[j]), _unit_of(columns[j]))}"
                    " or an empty field for a missing value"
                    if j
                    else "a number of seconds",
                    row=body_lines[i],
                )
            if not math.isfinite(x):
                count = 1
                while i + count < len(body):
                    nxt = _cell_value(body[i + count][j]) if body[i + count][j] else 0.0
                    if nxt is None or math.isfinite(nxt):
                        break
                    count += 1
                burst = (
                    f" in {count} consecutive rows {body_lines[i]}-{body_lines[i + count - 1]}"
                    if count > 1
                    else ""
                )
                raise DataError(
                    file,
                    columns[j],
                    f"non-finite value {cell!r}{burst}",
                    "a finite number, or an empty field for a missing value"
                    if j
                    else "a finite time",
                    row=body_lines[i],
                )
            data[i, j] = x

    line_arr = np.asarray(body_lines, dtype=np.int64)
    _check_time(file, data[:, 0], line_arr, rate_hz, columns[0])
    values = {c: _ro(data[:, j].copy()) for j, c in enumerate(columns) if j}
    mask = {c: _ro(np.isfinite(v)) for c, v in values.items()}
    return Channels(
        time_s=_ro(data[:, 0].copy()), values=values, mask=mask, rate_hz=rate_hz
    ), line_arr


def _cell_value(cell: str) -> float | None:
    """Float of a numeric cell, NaN/inf for non-finite text, None when not a number."""
    if _NUMBER_RE.fullmatch(cell):
        return float(cell)
    if cell.lower() in _NONFINITE_TEXT:
        return float(cell.lower().replace("infinity", "inf"))
    return None


def _check_time(file: Path, t: np.ndarray, lines: np.ndarray, rate_hz: float, column: str) -> None:
    """Time stamps on the k / rate grid, strictly increasing, no duplicates, no missing frames."""
    dt = 1.0 / rate_hz
    k = np.rint(t * rate_hz)
    i = _first_true(np.abs(t - k * dt) > TIME_GRID_TOL_S)
    if i is not None:
        raise DataError(
            file,
            column,
            f"time {t[i]:.6f} s is off the {rate_hz:g} Hz grid",
            f"time_s = k x {dt:g} s (within {TIME_GRID_TOL_S:g} s)",
            row=int(lines[i]),
        )
    # Duplicates, then backward steps, then missing frames (a swap reads as non-monotonic).
    step = np.diff(k)
    i = _first_true(step == 0)
    if i is not None:
        raise DataError(
            file,
            column,
            f"duplicated time {t[i + 1]:g} s (rows {lines[i]} and {lines[i + 1]})",
            "strictly increasing times, one row per frame",
            row=int(lines[i + 1]),
        )
    i = _first_true(step < 0)
    if i is not None:
        raise DataError(
            file,
            column,
            f"non-monotonic time: {t[i + 1]:g} s comes after {t[i]:g} s (row {lines[i]})",
            "strictly increasing times",
            row=int(lines[i + 1]),
        )
    i = _first_true(step > 1)
    if i is not None:
        raise DataError(
            file,
            column,
            f"time jumps from {t[i]:g} s to {t[i + 1]:g} s: {_frames(int(step[i]) - 1)} missing",
            f"one row every {dt:g} s (missing values are empty fields, not missing rows)",
            row=int(lines[i + 1]),
        )


def _frames(n: int) -> str:
    """``1 frame`` / ``3 frames``."""
    return f"{n} frame" if n == 1 else f"{n} frames"


def _first_true(a: np.ndarray) -> int | None:
    """Index of the first True in ``a``, or None."""
    idx = np.flatnonzero(a)
    return int(idx[0]) if idx.size else None


def _check_bet(file: Path, bet: Channels, lines: np.ndarray, meta: dict[str, Any]) -> None:
    """Consistency of bet.csv with meta.json and physical plausibility."""
    events = meta["events"]
    t0, t1 = float(bet.time_s[0]), float(bet.time_s[-1])
    green = events["green_light_s"]
    if t0 < green - TIME_GRID_TOL_S or t0 >= green + GREEN_LIGHT_TOL_S - TIME_GRID_TOL_S:
        raise DataError(
            file,
            "time_s",
            f"first frame {t0:g} s is not the first frame at or after green light "
            f"(green_light_s = {green:g} s)",
            f"a first frame in [{green:g}, {green + GREEN_LIGHT_TOL_S:g}) s",
            row=int(lines[0]),
        )
    end = events["end_of_data_s"]
    if abs(t1 - end) > END_OF_DATA_TOL_S:
        raise DataError(
            file,
            "time_s",
            f"last frame {t1:g} s does not match end_of_data_s = {end:g} s",
            f"a last frame within {END_OF_DATA_TOL_S:g} s of end_of_data_s",
            row=int(lines[-1]),
        )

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

    checks = (
        ("alt_ft", MIN_ALTITUDE_FT, MAX_ALTITUDE_FT, "ft"),
        ("pitch_deg", -PITCH_MAX_ABS_DEG, PITCH_MAX_ABS_DEG, "deg"),
    )
    for col, lo, hi, unit in checks:
        v = bet.values[col]
        with np.errstate(invalid="ignore"):
            bad = bet.mask[col] & ((v < lo) | (v > hi))
        i = _first_true(bad)
        if i is not None:
            raise DataError(
                file,
                col,
                f"{v[i]:g} {unit} is outside the physical range",
                f"{lo:g} <= {col} <= {hi:g} {unit}",
                row=int(lines[i]),
            )


def _check_loads(file: Path, loads: Channels, lines: np.ndarray) -> None:
    """loads.csv spans -0.5 .. 2.0 s t-RC and every channel has values."""
    t0, t1 = float(loads.time_s[0]), float(loads.time_s[-1])
    if abs(t0 - LOADS_START_S) > TIME_GRID_TOL_S:
        raise DataError(
            file,
            "time_s",
            f"first frame is {t0:g} s",
            f"a first frame at {LOADS_START_S:g} s t-RC",
            row=int(lines[0]),
        )
    if abs(t1 - LOADS_END_S) > TIME_GRID_TOL_S:
        raise DataError(
            file,
            "time_s",
            f"last frame is {t1:g} s",
            f"a last frame at {LOADS_END_S:g} s t-RC",
            row=int(lines[-1]),
        )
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
