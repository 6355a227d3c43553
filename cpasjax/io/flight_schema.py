"""JSON Schema (draft 2020-12) of a flight folder's meta.json, generated from the validator's
own constants in :mod:`cpasjax.io.flight` (names, ranges, rates, event lists), so it cannot drift
from what ``cpasjax check`` accepts.

The schema states every key, type and range; the rules JSON Schema cannot express are named in
``description`` and enforced by :func:`cpasjax.load_flight` only: the event order, ramp clear =
0, the radius of gyration sqrt(Iyy / mass), equal list lengths, strictly increasing tables.

``python -m cpasjax.io.flight_schema > docs/meta.schema.json`` writes the shipped copy (a test
checks that it is current).
"""

from __future__ import annotations

import json
import sys
from typing import Any

from ..physics.atmosphere import MAX_ALTITUDE_FT, MIN_ALTITUDE_FT
from . import flight as F

__all__ = ["meta_json_schema"]


def _num(lo=None, hi=None, *, lo_open=False, unit="", desc="") -> dict[str, Any]:
    s: dict[str, Any] = {"type": "number"}
    if lo is not None:
        s["exclusiveMinimum" if lo_open else "minimum"] = lo
    if hi is not None:
        s["maximum"] = hi
    text = " ".join(x for x in (desc, f"[{unit}]" if unit else "") if x)
    if text:
        s["description"] = text
    return s


def _numbers(item: dict, min_items: int = 1) -> dict[str, Any]:
    return {"type": "array", "items": item, "minItems": min_items, "maxItems": F.LIST_MAX_ENTRIES}


def _ident(desc: str) -> dict[str, Any]:
    return {
        "type": "string",
        "minLength": 1,
        "maxLength": F.ID_MAX_CHARS,
        "pattern": r"\S",
        "description": desc + " (printable)",
    }


def meta_json_schema() -> dict[str, Any]:
    """The JSON Schema of meta.json (format_version :data:`cpasjax.io.flight.FORMAT_VERSION`).

    Returns:
        dict: the draft 2020-12 schema (JSON-serialisable; a new dict on every call).
    """
    ev_lo, ev_hi = F.EVENT_RANGE_S
    event = _num(ev_lo, ev_hi, unit="s, t - ramp clear")
    events = {
        "type": "object",
        "description": "event times, s t-RC. Also enforced: ramp_clear_s = 0; "
        + F._EVENT_ORDER_TEXT
        + "; aft_edge_off_s <= cg_over_edge_s <= ramp_clear_s; green_light_s <= "
        "confluence_release_s, programmer_line_stretch_s <= end_of_data_s",
        "properties": {
            **{k: event for k in F.REQUIRED_EVENTS},
            **{k: {"oneOf": [event, {"type": "null"}]} for k in F.OPTIONAL_EVENTS},
        },
        "required": list(F.REQUIRED_EVENTS),
        "additionalProperties": False,
    }
    table1 = {
        "type": "object",
        "description": "paper Table 1 test conditions. Also enforced: "
        f"{F.GYRATION_RADIUS_RANGE_IN[0]:g} <= sqrt(mated_iyy_lbm_in2 / mated_mass_lbm) <= "
        f"{F.GYRATION_RADIUS_RANGE_IN[1]:g} in",
        "properties": {
            "altitude_ft": _num(MIN_ALTITUDE_FT, MAX_ALTITUDE_FT, unit="ft MSL"),
            "velocity_fps": _num(0.0, F.VELOCITY_MAX_FPS, lo_open=True, unit="ft/s"),
            "ramp_angle_deg": _num(*F.RAMP_ANGLE_RANGE_DEG, unit="deg, nose up"),
            "mated_mass_lbm": _num(0.0, F.MATED_MASS_MAX_LBM, lo_open=True, unit="lbm"),
            "mated_iyy_lbm_in2": _num(0.0, F.MATED_IYY_MAX_LBM_IN2, lo_open=True, unit="lbm in^2"),
        },
        "required": [
            "altitude_ft",
            "velocity_fps",
            "ramp_angle_deg",
            "mated_mass_lbm",
            "mated_iyy_lbm_in2",
        ],
    }
    density = {
        "type": "object",
        "description": "day-of-flight balloon density. Also enforced: lists of equal length, "
        "altitudes strictly increasing",
        "properties": {
            "altitude_ft": _numbers(_num(MIN_ALTITUDE_FT, MAX_ALTITUDE_FT, unit="ft"), 2),
            "density_slug_per_ft3": _numbers(
                _num(0.0, F.DENSITY_MAX_SLUG_PER_FT3, lo_open=True, unit="slug/ft^3"), 2
            ),
        },
        "required": ["altitude_ft", "density_slug_per_ft3"],
    }
    rate = {
        "type": "object",
        "description": "measured C-17 pitch rate. Also enforced: lists of equal length, times "
        "strictly increasing",
        "properties": {
            "source": {"type": "string"},
            "t_rc_s": _numbers(_num(ev_lo, ev_hi, unit="s t-RC")),
            "q_dps": _numbers(
                _num(-F.AIRCRAFT_RATE_MAX_DPS, F.AIRCRAFT_RATE_MAX_DPS, unit="deg/s")
            ),
        },
        "required": ["t_rc_s", "q_dps"],
    }

    def lateral_rate(what, column):
        return {
            "oneOf": [
                {
                    "type": "object",
                    "description": f"optional measured C-17 {what} (6-DOF only). Also enforced: "
                    "lists of equal length, times strictly increasing",
                    "properties": {
                        "source": {"type": "string"},
                        "t_rc_s": _numbers(_num(ev_lo, ev_hi, unit="s t-RC")),
                        column: _numbers(
                            _num(-F.AIRCRAFT_RATE_MAX_DPS, F.AIRCRAFT_RATE_MAX_DPS, unit="deg/s")
                        ),
                    },
                    "required": ["t_rc_s", column],
                },
                {"type": "null"},
            ]
        }

    frac = _num(0.0, F.SIGMA_FRACTION_MAX, lo_open=True, unit="fraction of reading")
    sensors = {
        "type": "object",
        "description": "1-sigma noise of every BET channel (column units)",
        "properties": {
            "sample_rate_hz": {"const": F.BET_RATE_HZ, "description": "bet.csv rate [Hz]"},
            **{
                col: {
                    "type": "object",
                    "properties": {
                        "sigma": _num(lo, hi, lo_open=True, unit=F._unit_of(col)),
                        "source": {"type": "string"},
                    },
                    "required": ["sigma"],
                }
                for col, (lo, hi) in F.SIGMA_RANGES.items()
            },
            **{
                col: {
                    "type": "object",
                    "description": f"optional (6-DOF fits; default the {like} sigma)",
                    "properties": {
                        "sigma": _num(*F.SIGMA_RANGES[like], lo_open=True, unit=F._unit_of(col)),
                        "source": {"type": "string"},
                    },
                    "required": ["sigma"],
                }
                for col, like in F.LATERAL_SIGMA_LIKE.items()
            },
            "line_load_lbf": {
                "type": "object",
                "properties": {"sigma_fraction_of_reading": frac, "source": {"type": "string"}},
                "required": ["sigma_fraction_of_reading"],
            },
            "loads_csv": {
                "oneOf": [
                    {"type": "null"},
                    {
                        "type": "object",
                        "properties": {
                            "sample_rate_hz": {
                                "const": F.LOADS_RATE_HZ,
                                "description": "loads.csv rate [Hz]",
                            },
                            "sigma_fraction_of_reading": frac,
                        },
                        "required": ["sample_rate_hz", "sigma_fraction_of_reading"],
                    },
                ]
            },
        },
        "required": ["sample_rate_hz", *F.SIGMA_RANGES],
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "https://cpasjax.invalid/schemas/meta.json",
        "title": f"cpasjax flight folder meta.json, format {F.FORMAT_VERSION}",
        "description": "Generated by cpasjax.io.flight_schema from the constants of "
        "cpasjax.io.flight (the validator of cpasjax check); docs/flight_format.md explains every "
        "field. Duplicate keys are refused by the validator.",
        "type": "object",
        "properties": {
            "format_version": {"const": F.FORMAT_VERSION},
            "test_id": _ident("test name, e.g. CDT39"),
            "flight_id": _ident("flight name"),
            "configuration": {"enum": list(F.CONFIGURATIONS)},
            "time_reference": {"type": "string", "description": "definition of t = 0"},
            "table1": table1,
            "events_t_rc": events,
            "day_of_flight_density": {"oneOf": [density, {"type": "null"}]},
            "aircraft_pitch_rate": rate,
            "aircraft_roll_rate": lateral_rate("roll rate (+ right wing going down)", "p_dps"),
            "aircraft_yaw_rate": lateral_rate("yaw rate (+ nose going right)", "r_dps"),
            "line_load_instrumented": {"type": "boolean"},
            "loads_file": {"enum": [F.LOADS_FILE, None]},
            "sensors": sensors,
        },
        "required": [
            "format_version",
            "test_id",
            "flight_id",
            "configuration",
            "time_reference",
            "table1",
            "events_t_rc",
            "day_of_flight_density",
            "aircraft_pitch_rate",
            "line_load_instrumented",
            "loads_file",
            "sensors",
        ],
        "allOf": [
            {
                "if": {"properties": {"configuration": {"const": "backstop_reposition"}}},
                "then": {
                    "properties": {
                        "loads_file": {"const": F.LOADS_FILE},
                        "sensors": {
                            "properties": {"loads_csv": {"type": "object"}},
                            "required": ["loads_csv"],
                        },
                    }
                },
                "else": {
                    "properties": {
                        "loads_file": {"const": None},
                        "sensors": {"properties": {"loads_csv": {"type": "null"}}},
                    }
                },
            },
            {
                "if": {"properties": {"line_load_instrumented": {"const": True}}},
                "then": {"properties": {"sensors": {"required": ["line_load_lbf"]}}},
            },
        ],
    }


def main() -> int:
    """Write :func:`meta_json_schema` to stdout as indented JSON; returns the exit status 0.

    Returns:
        int: 0.
    """
    sys.stdout.write(json.dumps(meta_json_schema(), indent=2) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
