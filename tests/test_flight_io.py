"""Flight folder reader and validator (cpasjax.io.flight).

Each bad-input test writes a corrupted copy of a shipped flight into tmp_path and checks that the
message names the file, the column or field, the row (1-based file line, header = 1) and what was
expected.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np
import pytest

import cpasjax as cj
from cpasjax.errors import DataError
from cpasjax.io.flight import (
    BET_COLUMNS,
    LOADS_COLUMNS,
    OPTIONAL_EVENTS,
    REQUIRED_EVENTS,
    Flight,
    load_flight,
)
from cpasjax.physics.atmosphere import MAX_ALTITUDE_FT

FLIGHTS = Path(__file__).parent.parent / "flights"
ALL_FLIGHTS = sorted(p.name for p in FLIGHTS.iterdir() if (p / "meta.json").exists())
BACKSTOP = ("CDT310", "CDT315")
NOT_INSTRUMENTED = ("CDT33", "CDT35")

Rows = list[list[str]]


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def copy_flight(tmp_path: Path, name: str = "CDT39") -> Path:
    """Copy a shipped flight folder into tmp_path."""
    dst = tmp_path / name
    shutil.copytree(FLIGHTS / name, dst)
    return dst


def edit_csv(folder: Path, fn: Callable[[Rows], Any], name: str = "bet.csv") -> None:
    """Apply ``fn`` to the rows of a CSV (rows[0] is the header = file line 1), write it back."""
    path = folder / name
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    fn(rows)
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)


def set_cell(rows: Rows, line: int, column: str, text: str) -> None:
    """Set the cell of ``column`` on 1-based file line ``line``."""
    rows[line - 1][rows[0].index(column)] = text


def edit_meta(folder: Path, fn: Callable[[dict], Any]) -> None:
    """Apply ``fn`` to the parsed meta.json and write it back."""
    path = folder / "meta.json"
    meta = json.loads(path.read_text())
    fn(meta)
    path.write_text(json.dumps(meta, indent=1))


def error_of(folder: Path) -> DataError:
    """The DataError raised by load_flight(folder)."""
    with pytest.raises(DataError) as info:
        load_flight(folder)
    return info.value


def assert_message(err: DataError, *parts: str, row: int | None = None) -> None:
    """Every part occurs in the message, and the row attribute and text match."""
    msg = str(err)
    for part in parts:
        assert part in msg, f"{part!r} not in {msg!r}"
    assert "expected" in msg
    assert err.row == row, msg
    if row is not None:
        assert f"row {row}" in msg


# ---------------------------------------------------------------------------------------------
# valid flights
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ALL_FLIGHTS)
def test_shipped_flight_loads(name: str) -> None:
    f = load_flight(FLIGHTS / name)
    meta = json.loads((FLIGHTS / name / "meta.json").read_text())
    assert isinstance(f, Flight)
    assert f.test_id == meta["test_id"] == name
    assert f.flight_id == meta["flight_id"]
    assert f.configuration == ("backstop_reposition" if name in BACKSTOP else "standard")
    assert f.table1.mated_mass_lbm == pytest.approx(meta["table1"]["mated_mass_lbm"])
    assert f.table1.altitude_ft == pytest.approx(meta["table1"]["altitude_ft"])
    assert set(REQUIRED_EVENTS) <= set(f.events) <= set(REQUIRED_EVENTS + OPTIONAL_EVENTS)
    assert f.events == pytest.approx(meta["events_t_rc"])
    assert f.events["ramp_clear_s"] == 0.0
    assert f.density_table is not None
    dens = meta["day_of_flight_density"]
    np.testing.assert_allclose(f.density_table.altitude_ft, dens["altitude_ft"])
    np.testing.assert_allclose(f.density_table.density_slug_per_ft3, dens["density_slug_per_ft3"])
    np.testing.assert_allclose(f.aircraft_pitch_rate.q_dps, meta["aircraft_pitch_rate"]["q_dps"])
    assert f.line_load_instrumented == (name not in NOT_INSTRUMENTED)
    assert f.sensors["pitch_deg"] == pytest.approx(0.1)
    assert f.sensors["line_load_lbf_sigma_fraction"] == pytest.approx(0.01)

    bet = f.bet
    assert bet.columns == BET_COLUMNS[1:]
    assert bet.time_s.dtype == np.float64
    np.testing.assert_allclose(np.diff(bet.time_s), 0.01, atol=1e-9)
    assert bet.time_s[-1] == pytest.approx(f.events["end_of_data_s"], abs=0.005)
    assert 0.0 <= bet.time_s[0] - f.events["green_light_s"] < 0.01
    for col in BET_COLUMNS[1:-1]:
        assert bet.mask[col].all(), col
        assert np.isfinite(bet.values[col]).all()
    assert bet.mask["line_load_lbf"].all() == f.line_load_instrumented
    assert (f.loads is not None) == (name in BACKSTOP)


def test_tables_unpack_as_pairs() -> None:
    f = load_flight(FLIGHTS / "CDT39")
    assert f.density_table is not None
    alt, rho = f.density_table
    assert alt is f.density_table.altitude_ft and rho is f.density_table.density_slug_per_ft3
    t, q = f.aircraft_pitch_rate
    assert t.shape == q.shape == (69,)


def test_flight_is_immutable() -> None:
    f = load_flight(FLIGHTS / "CDT39")
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.test_id = "x"  # type: ignore[misc]
    with pytest.raises(ValueError):
        f.bet.values["pitch_deg"][0] = 0.0
    with pytest.raises(ValueError):
        f.bet.time_s[0] = 0.0


def test_not_instrumented_line_load_is_masked() -> None:
    f = load_flight(FLIGHTS / "CDT33")
    assert not f.line_load_instrumented
    assert not f.bet.mask["line_load_lbf"].any()
    assert np.isnan(f.bet.values["line_load_lbf"]).all()


def test_missing_values_carried_as_mask(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)

    def blank(rows: Rows) -> None:
        for line in (10, 11, 12, 300):
            set_cell(rows, line, "pitch_deg", "")
        set_cell(rows, 20, "alt_ft", "")

    edit_csv(folder, blank)
    f = load_flight(folder)
    pitch, mask = f.bet.values["pitch_deg"], f.bet.mask["pitch_deg"]
    idx = np.array([10, 11, 12, 300]) - 2  # file line -> frame index
    assert not mask[idx].any()
    assert np.isnan(pitch[idx]).all()
    assert mask.sum() == len(f.bet) - 4
    assert np.isfinite(pitch[mask]).all()
    assert not f.bet.mask["alt_ft"][18]
    assert f.bet.mask["q_dps"][idx].all()  # other channels untouched
    t, v, m = f.channel("pitch_deg")
    assert t is f.bet.time_s and m is mask and v is pitch
    tp, vp = f.bet.present("pitch_deg")
    assert tp.size == vp.size == len(f.bet) - 4


def test_loads_csv_parsed_for_cdt310() -> None:
    f = load_flight(FLIGHTS / "CDT310")
    ld = f.loads
    assert ld is not None
    assert ld.columns == LOADS_COLUMNS[1:]
    assert len(ld) == 2501
    assert ld.rate_hz == 1000.0
    assert ld.time_s[0] == pytest.approx(-0.5) and ld.time_s[-1] == pytest.approx(2.0)
    np.testing.assert_allclose(np.diff(ld.time_s), 0.001, atol=1e-9)
    for col in LOADS_COLUMNS[1:]:
        assert ld.mask[col].all()
    # Row 2 of the file: -0.500,24184,0,0,0
    assert ld.values["extraction_line_lbf"][0] == 24184.0
    assert ld.values["reposition_line_lbf"][0] == 0.0
    assert ld.values["extraction_line_lbf"].max() > 1.0e4
    assert f.sensors["loads_sigma_fraction"] == pytest.approx(0.01)
    t, v, m = f.channel("sling_port_lbf")
    assert t is ld.time_s and m.all() and v.shape == t.shape


def test_channel_unknown_name() -> None:
    f = load_flight(FLIGHTS / "CDT39")
    with pytest.raises(KeyError, match="pitch_deg"):
        f.channel("pitch_rad")


def test_folder_missing_or_not_a_folder(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope"):
        load_flight(tmp_path / "nope")
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError):
        load_flight(tmp_path / "file")


# ---------------------------------------------------------------------------------------------
# files missing / empty
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("flight", "name"), [("CDT39", "meta.json"), ("CDT39", "bet.csv"), ("CDT310", "loads.csv")]
)
def test_file_missing(tmp_path: Path, flight: str, name: str) -> None:
    folder = copy_flight(tmp_path, flight)
    (folder / name).unlink()
    err = error_of(folder)
    assert_message(err, name, "file is missing")
    assert err.file.endswith(name)


@pytest.mark.parametrize(
    ("flight", "name"), [("CDT39", "meta.json"), ("CDT39", "bet.csv"), ("CDT310", "loads.csv")]
)
def test_file_empty(tmp_path: Path, flight: str, name: str) -> None:
    folder = copy_flight(tmp_path, flight)
    (folder / name).write_text("")
    assert_message(error_of(folder), name, "file is empty")


def test_header_only(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: rows.__delitem__(slice(1, None)))
    assert_message(error_of(folder), "bet.csv", "no data rows")


def test_header_missing(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: rows.pop(0))
    assert_message(error_of(folder), "bet.csv", "header row is missing", "time_s,pitch_deg", row=1)


# ---------------------------------------------------------------------------------------------
# header
# ---------------------------------------------------------------------------------------------

EXPECTED_HEADER = ",".join(BET_COLUMNS)


def test_header_missing_column(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)

    def drop(rows: Rows) -> None:
        for r in rows:
            del r[-1]

    edit_csv(folder, drop)
    assert_message(
        error_of(folder),
        "bet.csv: line_load_lbf",
        "missing column 'line_load_lbf'",
        EXPECTED_HEADER,
        "any order",
        row=1,
    )


def test_header_missing_middle_column(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)

    def drop(rows: Rows) -> None:
        for r in rows:
            del r[3]  # ax_g

    edit_csv(folder, drop)
    assert_message(
        error_of(folder), "bet.csv: ax_g", "missing column 'ax_g'", EXPECTED_HEADER, row=1
    )


def test_header_extra_columns_are_kept_and_ignored(tmp_path: Path) -> None:
    """Columns beyond the format's are read by name and kept (numbers as float, text as text);
    the model's channels are those of the same file without them."""
    folder = copy_flight(tmp_path)

    def add(rows: Rows) -> None:
        rows[0][1:1] = ["temp_degf"]
        rows[0].append("operator_note")
        for k, r in enumerate(rows[1:]):
            r[1:1] = ["" if k == 3 else f"{20 + k * 0.5:g}"]
            r.append("ok" if k % 2 else "")

    edit_csv(folder, add)
    fl = load_flight(folder)
    ref = load_flight(FLIGHTS / "CDT39")
    assert fl.bet.columns == ref.bet.columns
    for c in ref.bet.columns:
        assert np.array_equal(fl.bet.values[c], ref.bet.values[c], equal_nan=True), c
    assert list(fl.bet.extra) == ["temp_degf", "operator_note"]
    t = fl.bet.extra["temp_degf"]
    assert t.dtype == np.float64 and t[0] == 20.0 and math.isnan(t[3]) and t[4] == 22.0
    assert list(fl.bet.extra["operator_note"][:3]) == ["", "ok", ""]
    assert not t.flags.writeable


def test_lateral_columns_read_checked_and_optional(tmp_path: Path) -> None:
    """The optional lateral columns of a 6-DOF BET (roll_deg, yaw_deg, p_dps, r_dps, ay_g,
    vy_fps) are channels where the file has them (any subset, any position, empty fields
    missing) and absent otherwise; their cells are checked like the others' (range, unit)."""
    folder = copy_flight(tmp_path)

    def add(rows: Rows) -> None:
        rows[0][2:2] = ["p_dps"]
        rows[0].append("roll_deg")
        for k, r in enumerate(rows[1:]):
            r[2:2] = [""]
            r.append("" if k == 4 else f"{0.01 * k:.2f}")

    edit_csv(folder, add)
    fl, ref = load_flight(folder), load_flight(FLIGHTS / "CDT39")
    assert fl.bet.columns == ref.bet.columns + ("roll_deg", "p_dps") and not fl.bet.extra
    for c in ref.bet.columns:
        assert np.array_equal(fl.bet.values[c], ref.bet.values[c], equal_nan=True), c
    roll = fl.bet.values["roll_deg"]
    assert roll[3] == 0.03 and math.isnan(roll[4]) and not fl.bet.mask["roll_deg"][4]
    assert not fl.bet.mask["p_dps"].any()
    assert "yaw_deg" not in fl.bet.values and not roll.flags.writeable

    def out_of_range(rows: Rows) -> None:
        rows[6][-1] = "400"

    edit_csv(folder, out_of_range)
    assert_message(
        error_of(folder), "bet.csv: roll_deg", "400 deg is outside", "<= roll_deg <=", row=7
    )

    def wrong_unit(rows: Rows) -> None:
        rows[0][-1] = "roll_rad"

    edit_csv(folder, wrong_unit)
    assert_message(error_of(folder), "bet.csv: roll_rad", "wrong unit 'rad' for roll", row=1)


def test_aircraft_roll_and_yaw_rates_optional_and_checked(tmp_path: Path) -> None:
    """meta.json's optional aircraft_roll_rate / aircraft_yaw_rate ({t_rc_s, p_dps | r_dps}) are
    read where given (null or absent: None) and checked like the pitch rate; the 6-DOF
    conditions carry them, the planar ones do not."""
    folder = copy_flight(tmp_path)
    assert load_flight(folder).aircraft_roll_rate is None
    yaw = {"t_rc_s": [-2.0, -1.0, 0.5], "r_dps": [0.0, 0.4, -0.2], "source": "INS"}
    edit_meta(folder, lambda m: m.update(aircraft_yaw_rate=yaw, aircraft_roll_rate=None))
    fl = load_flight(folder)
    assert fl.aircraft_roll_rate is None and fl.aircraft_yaw_rate.source == "INS"
    t, r = fl.aircraft_yaw_rate
    assert t.tolist() == yaw["t_rc_s"] and r.tolist() == yaw["r_dps"]
    c6, c3 = cj.conditions_from_flight(fl, dof=6), cj.conditions_from_flight(fl)
    assert float(np.degrees(c6.aircraft_rates_rps(jnp.asarray(-1.0))[2])) == pytest.approx(0.4)
    assert not np.any(np.asarray(c3.ac_yaw_rate_dps)) and not np.any(c6.ac_roll_rate_dps)
    edit_meta(folder, lambda m: m["aircraft_yaw_rate"]["r_dps"].append(0.1))
    assert_message(error_of(folder), "aircraft_yaw_rate.r_dps", "has 4 entries but t_rc_s has 3")
    edit_meta(folder, lambda m: m["aircraft_yaw_rate"].update(t_rc_s=[-2.0, -2.0, 0.5, 1.0]))
    assert_message(error_of(folder), "aircraft_yaw_rate.t_rc_s[1]", "strictly increasing")


def test_header_any_column_order(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)

    def shuffle(rows: Rows) -> None:
        for r in rows:
            r[:] = r[::-1]  # time_s last

    edit_csv(folder, shuffle)
    fl, ref = load_flight(folder), load_flight(FLIGHTS / "CDT39")
    assert np.array_equal(fl.bet.time_s, ref.bet.time_s)
    for c in ref.bet.columns:
        assert np.array_equal(fl.bet.values[c], ref.bet.values[c], equal_nan=True), c
    assert not fl.bet.extra


def test_header_repeated_or_unnamed_column(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: [r.append(r[2]) for r in rows])  # q_dps twice
    assert_message(error_of(folder), "bet.csv: q_dps", "column 11 repeats 'q_dps'", row=1)
    folder = copy_flight(tmp_path / "b")
    edit_csv(folder, lambda rows: [r.append("" if i == 0 else "1") for i, r in enumerate(rows)])
    assert_message(error_of(folder), "bet.csv: column 11", "column 11 has no name", row=1)


def test_other_sample_rate_refused_clearly(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: rows.__delitem__(slice(2, None, 2)))  # every 2nd frame: 50 Hz
    assert_message(
        error_of(folder), "bet.csv: time_s", "looks sampled at 50 Hz", "sampled at 100 Hz", row=3
    )


@pytest.mark.parametrize(
    ("wrong", "right", "pos"),
    [
        ("pitch_rad", "pitch_deg", 2),
        ("q_rps", "q_dps", 3),
        ("time_ms", "time_s", 1),
        ("vx_mps", "vx_fps", 6),
        ("line_load_n", "line_load_lbf", 10),
    ],
)
def test_header_wrong_unit(tmp_path: Path, wrong: str, right: str, pos: int) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: rows[0].__setitem__(pos - 1, wrong))
    assert_message(
        error_of(folder),
        f"bet.csv: {right}",
        f"column {pos} is '{wrong}'",
        "wrong unit",
        f"'{right}'",
        EXPECTED_HEADER,
        row=1,
    )


def test_header_missing_unit_suffix(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: rows[0].__setitem__(1, "pitch"))
    assert_message(error_of(folder), "bet.csv: pitch_deg", "missing unit suffix", row=1)


def test_loads_header_wrong_unit(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path, "CDT310")
    edit_csv(folder, lambda rows: rows[0].__setitem__(1, "extraction_line_kn"), "loads.csv")
    assert_message(
        error_of(folder),
        "loads.csv: extraction_line_lbf",
        "wrong unit 'kn'",
        ",".join(LOADS_COLUMNS),
        row=1,
    )


# ---------------------------------------------------------------------------------------------
# cells
# ---------------------------------------------------------------------------------------------


def test_non_numeric_cell(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: set_cell(rows, 50, "az_g", "-0.99g"))
    assert_message(
        error_of(folder), "bet.csv: az_g", "non-numeric value '-0.99g'", "a number", row=50
    )


def test_wrong_field_count(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: rows[40].append("7"))
    assert_message(error_of(folder), "bet.csv", "row has 11 fields", "10 comma-separated", row=41)


def test_blank_line_between_frames(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: rows.insert(30, []))
    assert_message(error_of(folder), "bet.csv", "blank line", row=31)


def test_unbalanced_quote(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    path = folder / "bet.csv"
    lines = path.read_text().splitlines()
    lines[9] = '"' + lines[9]  # line 10
    path.write_text("\n".join(lines) + "\n")
    assert_message(error_of(folder), "bet.csv", "unbalanced quote", "from line 10", row=10)


@pytest.mark.parametrize("text", ["nan", "NaN", "inf", "-inf", "1e999"])
def test_non_finite_cell(tmp_path: Path, text: str) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: set_cell(rows, 77, "vz_fps", text))
    err = error_of(folder)
    assert_message(err, "bet.csv: vz_fps", f"non-finite value '{text}'", "finite", row=77)
    assert "consecutive" not in str(err)


def test_non_finite_burst(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)

    def burst(rows: Rows) -> None:
        for line in range(120, 125):
            set_cell(rows, line, "q_dps", "nan")

    edit_csv(folder, burst)
    assert_message(
        error_of(folder), "bet.csv: q_dps", "'nan' in 5 consecutive rows 120-124", row=120
    )


def test_non_finite_time(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: set_cell(rows, 5, "time_s", "-inf"))
    assert_message(error_of(folder), "bet.csv: time_s", "non-finite", "finite time", row=5)


# ---------------------------------------------------------------------------------------------
# time column
# ---------------------------------------------------------------------------------------------


def test_time_empty(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: set_cell(rows, 9, "time_s", ""))
    assert_message(error_of(folder), "bet.csv: time_s", "time is empty", "every row", row=9)


def test_time_duplicated(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: set_cell(rows, 15, "time_s", rows[13][0]))
    assert_message(error_of(folder), "bet.csv: time_s", "duplicated time", "rows 14 and 15", row=15)


def test_time_non_monotonic(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)

    def swap(rows: Rows) -> None:
        rows[20], rows[21] = rows[21], rows[20]

    edit_csv(folder, swap)
    assert_message(
        error_of(folder), "bet.csv: time_s", "non-monotonic", "strictly increasing", row=22
    )


def test_time_off_grid(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: set_cell(rows, 60, "time_s", f"{float(rows[59][0]) + 0.004:.3f}"))
    assert_message(error_of(folder), "bet.csv: time_s", "off the 100 Hz grid", "k x 0.01 s", row=60)


def test_time_gap(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: rows.pop(100))
    assert_message(error_of(folder), "bet.csv: time_s", "1 frame missing", row=101)


def test_loads_time_off_1000hz_grid(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path, "CDT310")
    edit_csv(folder, lambda rows: set_cell(rows, 500, "time_s", "-0.0015"), "loads.csv")
    assert_message(
        error_of(folder), "loads.csv: time_s", "off the 1000 Hz grid", "k x 0.001 s", row=500
    )


def test_loads_time_span(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path, "CDT310")
    edit_csv(folder, lambda rows: rows.__delitem__(slice(-10, None)), "loads.csv")
    assert_message(error_of(folder), "loads.csv: time_s", "last frame", "2 s t-RC", row=2492)


def test_last_frame_not_end_of_data(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: rows.__delitem__(slice(-3, None)))
    n = len((folder / "bet.csv").read_text().splitlines())
    assert_message(error_of(folder), "bet.csv: time_s", "end_of_data_s = 3.45", row=n)


def test_first_frame_not_at_green_light(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: rows.__delitem__(slice(1, 4)))
    assert_message(
        error_of(folder), "bet.csv: time_s", "green_light_s = -3.442", "[-3.442, -3.432)", row=2
    )


# ---------------------------------------------------------------------------------------------
# channels vs meta, plausibility
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("column", ["line_load_lbf", "ax_g"])
def test_instrumented_channel_entirely_missing(tmp_path: Path, column: str) -> None:
    folder = copy_flight(tmp_path)

    def blank(rows: Rows) -> None:
        for line in range(2, len(rows) + 1):
            set_cell(rows, line, column, "")

    edit_csv(folder, blank)
    assert_message(error_of(folder), f"bet.csv: {column}", "entirely missing", "instrumented")


def test_line_load_value_when_not_instrumented(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path, "CDT33")
    edit_csv(folder, lambda rows: set_cell(rows, 200, "line_load_lbf", "1234"))
    assert_message(
        error_of(folder),
        "bet.csv: line_load_lbf",
        "line_load_instrumented: false",
        "empty line_load_lbf",
        row=200,
    )


def test_loads_channel_entirely_missing(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path, "CDT310")

    def blank(rows: Rows) -> None:
        for line in range(2, len(rows) + 1):
            set_cell(rows, line, "sling_stbd_lbf", "")

    edit_csv(folder, blank, "loads.csv")
    assert_message(error_of(folder), "loads.csv: sling_stbd_lbf", "entirely missing")


@pytest.mark.parametrize(
    ("column", "text", "line"),
    [("alt_ft", "250000.0", 33), ("alt_ft", "-6000", 34), ("pitch_deg", "400.0", 35)],
)
def test_bet_value_implausible(tmp_path: Path, column: str, text: str, line: int) -> None:
    folder = copy_flight(tmp_path)
    edit_csv(folder, lambda rows: set_cell(rows, line, column, text))
    assert_message(error_of(folder), f"bet.csv: {column}", "outside the physical range", row=line)


# ---------------------------------------------------------------------------------------------
# meta.json
# ---------------------------------------------------------------------------------------------


def test_meta_invalid_json(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    path = folder / "meta.json"
    lines = path.read_text().splitlines()
    lines[4] = lines[4].rstrip(",")  # drop a comma on line 5
    path.write_text("\n".join(lines))
    err = error_of(folder)
    assert_message(err, "meta.json", "invalid JSON", "line 6, column", "valid JSON", row=6)


def test_meta_not_an_object(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    (folder / "meta.json").write_text("[1, 2]")
    assert_message(error_of(folder), "meta.json", "is a JSON list", "JSON object")


def test_meta_duplicated_key(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    path = folder / "meta.json"
    path.write_text(
        path.read_text().replace('"test_id": "CDT39",', '"test_id": "a", "test_id": "b",')
    )
    assert_message(error_of(folder), "meta.json: test_id", "duplicated key")


@pytest.mark.parametrize(
    ("keys", "field"),
    [
        (("sensors",), "sensors"),
        (("table1", "mated_mass_lbm"), "table1.mated_mass_lbm"),
        (("events_t_rc", "bag_strip_s"), "events_t_rc.bag_strip_s"),
        (("aircraft_pitch_rate", "q_dps"), "aircraft_pitch_rate.q_dps"),
        (("sensors", "q_dps"), "sensors.q_dps"),
    ],
)
def test_meta_missing_key(tmp_path: Path, keys: tuple[str, ...], field: str) -> None:
    folder = copy_flight(tmp_path)

    def drop(meta: dict) -> None:
        d = meta
        for k in keys[:-1]:
            d = d[k]
        del d[keys[-1]]

    edit_meta(folder, drop)
    assert_message(error_of(folder), f"meta.json: {field}", "missing key", "present")


@pytest.mark.parametrize(
    ("section", "key", "value", "problem", "expected"),
    [
        ("table1", "velocity_fps", "371.0", 'is a JSON string ("371.0")', "a number in ft/s"),
        ("table1", "mated_mass_lbm", True, "is a JSON boolean", "a number in lbm"),
        ("table1", "altitude_ft", None, "is a JSON null", "a number in ft"),
        ("events_t_rc", "end_of_data_s", [3.45], "is a JSON list", "a number in s"),
        (None, "line_load_instrumented", "yes", "is a JSON string", "true or false"),
        (None, "test_id", 39, "is a JSON number", "a string"),
        (None, "table1", [1, 2], "is a JSON list", "a JSON object"),
    ],
)
def test_meta_mistyped(
    tmp_path: Path, section: str | None, key: str, value: Any, problem: str, expected: str
) -> None:
    folder = copy_flight(tmp_path)

    def set_(meta: dict) -> None:
        (meta[section] if section else meta)[key] = value

    edit_meta(folder, set_)
    field = f"{section}.{key}" if section else key
    assert_message(error_of(folder), f"meta.json: {field}", problem, expected)


def test_meta_nan_number(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["table1"].__setitem__("mated_iyy_lbm_in2", float("nan")))
    assert_message(error_of(folder), "meta.json: table1.mated_iyy_lbm_in2", "not finite", "finite")


def test_meta_density_lengths_mismatch(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["day_of_flight_density"]["density_slug_per_ft3"].pop())
    assert_message(
        error_of(folder),
        "meta.json: day_of_flight_density.density_slug_per_ft3",
        "has 9 entries but altitude_ft has 10",
        "equal length",
    )


def test_meta_pitch_rate_lengths_mismatch(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["aircraft_pitch_rate"]["t_rc_s"].append(3.5))
    assert_message(
        error_of(folder), "meta.json: aircraft_pitch_rate.q_dps", "entries but t_rc_s", "equal"
    )


def test_meta_list_entry_mistyped(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["day_of_flight_density"]["altitude_ft"].__setitem__(3, "19000"))
    assert_message(
        error_of(folder), "meta.json: day_of_flight_density.altitude_ft[3]", "JSON string", "number"
    )


@pytest.mark.parametrize("version", ["2.0", 1.0])
def test_meta_format_version(tmp_path: Path, version: Any) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m.__setitem__("format_version", version))
    assert_message(error_of(folder), "meta.json: format_version")
    assert "1.0" in str(error_of(folder)).split("expected")[1]


def test_meta_configuration(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m.__setitem__("configuration", "backstop"))
    assert_message(
        error_of(folder),
        "meta.json: configuration",
        "unknown configuration 'backstop'",
        '"standard" or "backstop_reposition"',
    )


def test_meta_loads_file_missing_on_backstop(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path, "CDT310")
    edit_meta(folder, lambda m: m.__setitem__("loads_file", None))
    assert_message(
        error_of(folder), "meta.json: loads_file", "null on a backstop_reposition", '"loads.csv"'
    )


def test_meta_loads_file_on_standard(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m.__setitem__("loads_file", "loads.csv"))
    assert_message(error_of(folder), "meta.json: loads_file", "on a standard flight", "null")


def test_meta_events_misordered(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["events_t_rc"].__setitem__("first_motion_s", -2.5))
    assert_message(
        error_of(folder),
        "meta.json: events_t_rc.first_motion_s",
        "first_motion_s = -2.5 s is before bag_strip_s = -2.446 s",
        "bag_strip_s <= first_motion_s <= aft_edge_off_s <= ramp_clear_s",
    )


def test_meta_separation_after_end_of_data(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["events_t_rc"].__setitem__("physical_separation_s", 3.6))
    assert_message(
        error_of(folder),
        "meta.json: events_t_rc.end_of_data_s",
        "before physical_separation_s = 3.6 s",
        "physical_separation_s <= end_of_data_s",
    )


def test_meta_ramp_clear_not_zero(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["events_t_rc"].__setitem__("ramp_clear_s", 0.1))
    assert_message(error_of(folder), "meta.json: events_t_rc.ramp_clear_s", "is 0.1 s", "0 (t = 0")


def test_meta_unknown_event(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["events_t_rc"].__setitem__("confluence_releas_s", 0.01))
    assert_message(
        error_of(folder),
        "meta.json: events_t_rc.confluence_releas_s",
        "unknown event",
        "confluence_release_s",
    )


def test_meta_optional_event_out_of_window(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["events_t_rc"].__setitem__("cg_over_edge_s", 0.2))
    assert_message(
        error_of(folder),
        "meta.json: events_t_rc.cg_over_edge_s",
        "outside [aft_edge_off_s, ramp_clear_s]",
        "aft_edge_off_s <= cg_over_edge_s <= ramp_clear_s",
    )


def test_meta_optional_event_absent() -> None:
    f = load_flight(FLIGHTS / "CDT39")
    assert "confluence_release_s" not in f.events
    assert "programmer_line_stretch_s" not in f.events
    assert "cg_over_edge_s" in f.events


@pytest.mark.parametrize(
    ("key", "value", "problem", "expected"),
    [
        ("mated_mass_lbm", -32000, "-32000 lbm is not positive", "mated_mass_lbm > 0 lbm"),
        ("mated_iyy_lbm_in2", 0, "0 lbm in^2 is not positive", "mated_iyy_lbm_in2 > 0"),
        ("velocity_fps", 0.0, "below the physical range", "0 < velocity_fps <= 2000 ft/s"),
        ("velocity_fps", 2500.0, "above the physical range", "0 < velocity_fps <= 2000 ft/s"),
        ("ramp_angle_deg", 25.0, "above the physical range", "-10 <= ramp_angle_deg <= 20 deg"),
        ("ramp_angle_deg", -11.0, "below the physical range", "-10 <= ramp_angle_deg <= 20 deg"),
        ("altitude_ft", 250000, "above the physical range", f"{MAX_ALTITUDE_FT:g} ft"),
    ],
)
def test_meta_table1_range(
    tmp_path: Path, key: str, value: float, problem: str, expected: str
) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["table1"].__setitem__(key, value))
    assert_message(error_of(folder), f"meta.json: table1.{key}", problem, expected)


def test_meta_density_not_positive(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(
        folder, lambda m: m["day_of_flight_density"]["density_slug_per_ft3"].__setitem__(2, -1e-3)
    )
    assert_message(
        error_of(folder),
        "meta.json: day_of_flight_density.density_slug_per_ft3[2]",
        "not positive",
        "> 0",
    )


def test_meta_density_wrong_unit(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)

    def kg_m3(m: dict) -> None:
        d = m["day_of_flight_density"]
        d["density_slug_per_ft3"] = [r / 0.0019403203 for r in d["density_slug_per_ft3"]]

    edit_meta(folder, kg_m3)
    assert_message(
        error_of(folder),
        "meta.json: day_of_flight_density.density_slug_per_ft3[0]",
        "wrong unit",
        "slug/ft^3",
    )


def test_meta_density_altitudes_not_increasing(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["day_of_flight_density"]["altitude_ft"].__setitem__(4, 19000.0))
    assert_message(
        error_of(folder),
        "meta.json: day_of_flight_density.altitude_ft[4]",
        "not above the previous altitude",
        "strictly increasing",
    )


def test_meta_density_altitude_above_atmosphere(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["day_of_flight_density"]["altitude_ft"].__setitem__(9, 3.0e5))
    assert_message(
        error_of(folder),
        "meta.json: day_of_flight_density.altitude_ft[9]",
        "above the physical range",
        f"{MAX_ALTITUDE_FT:g} ft",
    )


def test_meta_density_null_gives_none(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m.__setitem__("day_of_flight_density", None))
    assert load_flight(folder).density_table is None


def test_meta_pitch_rate_times_not_increasing(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["aircraft_pitch_rate"]["t_rc_s"].__setitem__(5, -3.3))
    assert_message(
        error_of(folder), "meta.json: aircraft_pitch_rate.t_rc_s[5]", "strictly increasing"
    )


def test_meta_sensor_rate(tmp_path: Path) -> None:
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["sensors"].__setitem__("sample_rate_hz", 50.0))
    assert_message(error_of(folder), "meta.json: sensors.sample_rate_hz", "is 50 Hz", "100")


def test_meta_checked_before_bet(tmp_path: Path) -> None:
    """First error found: meta.json is validated before bet.csv."""
    folder = copy_flight(tmp_path)
    edit_meta(folder, lambda m: m["table1"].__setitem__("mated_mass_lbm", -1))
    edit_csv(folder, lambda rows: set_cell(rows, 3, "pitch_deg", "x"))
    assert "meta.json" in str(error_of(folder))
