"""Hostile input and faults (issue 17): no traceback, no silent wrong result, nothing lost.

Every hostile case goes through ``cli.main`` in process with the simulator replaced by a function
that fails the test (:func:`cli_run`): a case must be rejected (exit 2, one ``error:`` line
naming the file, the field/column and what was expected) before anything is compiled. Generated
cases (hypothesis, fixed examples, derandomized) mutate bet.csv and meta.json: each is either
accepted and round-trips (the Flight holds exactly the numbers of the file, all within their
documented ranges) or rejected with exit 2 naming the file. Faults: a write failure (disk full,
read-only folder) leaves no half-written file and a rerun completes; a Monte Carlo interrupted
at random points and resumed gives a byte-identical cases.csv (one interrupted run in CI, five
SIGKILLs of a subprocess in ``-m extended``).

Counts: ``CPASJAX_HOSTILE_TALLY=/tmp/tally.json pytest tests/test_hostile.py`` writes the cases
tried, rejected with exit 2, accepted correctly, tracebacks and silent wrong results.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cpasjax import cli
from cpasjax import montecarlo as mc
from cpasjax.errors import DataError
from cpasjax.io import atomic, flight, inputs
from cpasjax.io.flight import BET_COLUMNS, COLUMN_RANGES, SIGMA_RANGES, load_flight
from cpasjax.io.outputs import EVENT_NAMES
from cpasjax.model.simulate import Simulator

FLIGHTS = Path(__file__).parent.parent / "flights"
CDT39 = FLIGHTS / "CDT39"
CDT310 = FLIGHTS / "CDT310"
TALLY = {
    "tried": 0,
    "rejected_exit2": 0,
    "accepted_ok": 0,
    "traceback": 0,
    "silent_wrong": 0,
    "faults_recovered": 0,
}
GENERATED = settings(
    max_examples=40,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
# Same lanes / line / seed as tests/test_montecarlo.py: one compiled function for both files.
MC_ARGS = ["--n", "3", "--batch", "1", "--lanes", "4", "--line", "massless", "--seed", "3"]
MC_ARGS += ["--no-plots"]


@pytest.fixture(scope="module", autouse=True)
def tally():
    yield TALLY
    path = os.environ.get("CPASJAX_HOSTILE_TALLY")
    if path:
        Path(path).write_text(json.dumps(TALLY, indent=1) + "\n")


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def _no_simulation(*args, **kwargs):
    raise AssertionError("a simulator was called before the input was validated")


def cli_run(argv, capsys) -> tuple[int, str, str]:
    """``cli.main(argv)`` in process, the simulator replaced by a failure; (rc, stdout, stderr)."""
    capsys.readouterr()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Simulator, "__call__", _no_simulation)
        mp.setattr(mc.solve, "lane_solver", _no_simulation)
        rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _count(rc: int, err: str, want_rc: int) -> None:
    TALLY["tried"] += 1
    if rc == inputs.EXIT_INTERNAL or "Traceback" in err:
        TALLY["traceback"] += 1
    elif rc != want_rc and rc in (0, 1):
        TALLY["silent_wrong"] += 1
    elif rc == want_rc == 2:
        TALLY["rejected_exit2"] += 1


def rejected(argv, capsys, *parts: str, data_error: bool = True) -> str:
    """The command exits 2 with exactly one ``error:`` line holding every part; returns it."""
    rc, _, err = cli_run(argv, capsys)
    _count(rc, err, 2)
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for part in parts:
        assert part in lines[0], (part, lines[0])
    if data_error:
        assert "; expected " in lines[0], lines[0]
    assert len(lines[0]) < 600, lines[0]  # echoed values are truncated
    return lines[0]


def usage_rejected(argv, capsys, option: str) -> str:
    """argparse refuses an option value: exit 2, usage and one ``error: argument`` line."""
    rc, _, err = cli_run(argv, capsys)
    _count(rc, err, 2)
    assert rc == 2, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert f"error: argument {option}" in last, err
    return last


def accepted(argv, capsys) -> str:
    rc, out, err = cli_run(argv, capsys)
    _count(rc, err, 0)
    assert rc == 0 and err == "", err
    TALLY["accepted_ok"] += 1
    return out


def copy(tmp_path: Path, src: Path = CDT39) -> Path:
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    return dst


def edit_meta(folder: Path, fn) -> None:
    path = folder / "meta.json"
    meta = json.loads(path.read_text())
    fn(meta)
    path.write_text(json.dumps(meta, indent=1))


def set_bet_cell(folder: Path, line: int, column: str, text: str, name: str = "bet.csv") -> None:
    """Write ``text`` verbatim (no CSV quoting) into a cell on 1-based file line ``line``."""
    path = folder / name
    lines = path.read_text().split("\n")
    cells = lines[line - 1].split(",")
    cells[lines[0].split(",").index(column)] = text
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines))


def write(path: Path, content: str | bytes) -> Path:
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


def no_temp_files(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.name.endswith(".tmp")]


# ---------------------------------------------------------------------------------------------
# 1. the cases of the issue: each rejected before anything compiles, one line, exit 2
# ---------------------------------------------------------------------------------------------


def test_unreadable_flight_folder(tmp_path, capsys):
    long = tmp_path / ("x" * 300)  # stat() fails with ENAMETOOLONG, also as root
    rejected(["check", long], capsys, "cannot access the flight folder", "File name too long")
    if os.geteuid() != 0:  # permissions do not stop root
        folder = copy(tmp_path / "locked")
        os.chmod(folder.parent, 0)
        try:
            rejected(["check", folder], capsys, "cannot access the flight folder")
        finally:
            os.chmod(folder.parent, 0o755)


@pytest.mark.parametrize(
    ("content", "parts"),
    [
        ("FOLDER", ["is a folder"]),
        (b'\xff\xfe{"cds_ft2": 440}', ["not UTF-8", "row 1"]),
        ('{"cds_ft2": 1' + "0" * 5000 + "}", ["integer with 5001 digits"]),
        ('{"cds_ft2": 1' + "0" * 399 + "}", ["integer with 400 digits"]),
        ('{"effect": "tipoff_moment"}', ["effect: is a JSON string"]),
        ('{"effect": 7}', ["effect: is a JSON number"]),
        ('{"effect": {"name": "gust"}}', ["effect.name", "tipoff_moment"]),
        (
            '{"effect": {"name": "tipoff_moment", "parameters": {"tipoff_width_s": 9}}}',
            ["effect.parameters.tipoff_width_s", "0.05 <= tipoff_width_s <= 0.6"],
        ),
        (
            '{"effect": {"name": "cg_offset", "parameters": {"cg_offset_in": 3}}}',
            ["effect.parameters.cg_offset_in", "a list of 2 numbers"],
        ),
        ('{"parameters": {"cds_ft2": {"sigma": 1}}}', ["parameters.cds_ft2.value", "missing"]),
        ('{"parameters": [1, 2]}', ["parameters: is a JSON list"]),
        ('{"cds_ft2": -1}', ["cds_ft2", "200 <= cds_ft2 <= 800 ft^2"]),
        ('{"cmq": 1e308}', ["cmq", "-15 <= cmq <= 15"]),
        ('{"t_inflation_s": 0.0}', ["t_inflation_s", "-2.946 <= t_inflation_s <= -1.946"]),
        ('{"cdS": 400}', ["cdS", "unknown parameter name"]),
        ('{"cds_ft2": "440"}', ["cds_ft2", "is str"]),
        ('{"cds_ft2": true}', ["cds_ft2", "is bool"]),
        ("[1, 2]", ["is a JSON list"]),
        ("", ["file is empty"]),
        ("{", ["invalid JSON", "row 1"]),
        ("[" * 100_000, ["nested more than 32 levels"]),
    ],
)
def test_params_file(tmp_path, capsys, content, parts):
    p = tmp_path / "p.json"
    if content == "FOLDER":
        p.mkdir()
    else:
        write(p, content)
    rejected(["simulate", CDT39, "--out", tmp_path / "o", "--params", p], capsys, str(p), *parts)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["fit", "close-loop"])
def test_params_bounds_fit_and_close_loop(tmp_path, capsys, command):
    p = write(tmp_path / "p.json", json.dumps({"parameters": {"cds_ft2": {"value": -1}}}))
    argv = [command, CDT39, "--out", tmp_path / "o", "--params", p]
    rejected(argv, capsys, "parameters.cds_ft2", "200 <= cds_ft2 <= 800")


def test_fit_effect_unknown(tmp_path, capsys):
    argv = ["fit", CDT39, "--out", tmp_path / "o", "--effect", "x" * 500]
    line = rejected(argv, capsys, "--effect", "not a library effect", "tipoff_moment")
    assert "x" * 100 not in line  # echoed truncated


@pytest.mark.parametrize(
    ("text", "parts"),
    [
        ("1" + "0" * 399, ["meta.json", "integer with 400 digits", "row 7"]),
        ("1" + "0" * 5000, ["meta.json", "integer with 5001 digits", "row 7"]),
        ("[" * 100_000 + "]" * 100_000, ["meta.json", "nested more than 32 levels", "row 7"]),
        ("1e999", ["table1.altitude_ft", "not finite"]),
        ("NaN", ["table1.altitude_ft", "not finite"]),
        ("0." + "0" * 100 + "1", ["meta.json", "number of 103 characters"]),
    ],
)
def test_meta_hostile_numbers(tmp_path, capsys, text, parts):
    folder = copy(tmp_path)
    path = folder / "meta.json"
    path.write_text(path.read_text().replace('"altitude_ft": 24988', f'"altitude_ft": {text}'))
    rejected(["check", folder], capsys, *parts)


@pytest.mark.parametrize(
    ("edit", "parts"),
    [
        (lambda v: v.__setitem__("by_altitude", [5]), ["by_altitude[0]", "is 5"]),
        (
            lambda v: v["by_altitude"][0].__setitem__("up_to_altitude_ft", "high"),
            ["by_altitude[0].up_to_altitude_ft", "is 'high'", "a finite altitude"],
        ),
        (lambda v: v.__setitem__("by_altitude", {}), ["by_altitude", "a list of bands"]),
        (lambda v: v.__setitem__("by_altitude", [{"range": "x"}]), ["by_altitude[0].range"]),
        (
            lambda v: v["by_altitude"][0].__setitem__("range", [5.0, 70.0]),
            ["variables.ramp_angle_deg", "-10 <= ramp_angle_deg <= 20 deg"],
        ),
    ],
)
def test_dispersions_bands(tmp_path, capsys, edit, parts):
    doc = json.loads(mc.default_dispersions_text())
    edit(doc["variables"]["ramp_angle_deg"])  # CDT39 (25,000 ft) takes the first band
    d = write(tmp_path / "d.json", json.dumps(doc))
    argv = ["montecarlo", CDT39, "--out", tmp_path / "o", "--dispersions", d, *MC_ARGS]
    rejected(argv, capsys, str(d), *parts)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("name", "spec", "parts"),
    [
        ("cds_ft2", {"mode": "scale", "range": [-1.0, 1.0]}, ["variables.cds_ft2", "200 <="]),
        ("ck", {"range": [0.5, 1.2]}, ["variables.ck", "1 <= ck <= 2"]),
        ("mated_mass_lbm", {"mode": "scale", "range": [0.5, 1.0]}, ["21000 < mated_mass_lbm"]),
        ("separation_lag_s", {"range": [0.0, 5.0]}, ["0 <= separation_lag_s <= 1 s"]),
        ("cmq", {"range": [0, 1e308]}, ["variables.cmq", "-15 <= cmq <= 15"]),
    ],
)
def test_dispersions_bounds(tmp_path, capsys, name, spec, parts):
    doc = json.loads(mc.default_dispersions_text())
    doc["variables"][name] = spec
    d = write(tmp_path / "d.json", json.dumps(doc))
    argv = ["window-tune", CDT39, "--out", tmp_path / "o", "--dispersions", d, "--n", "2"]
    rejected(argv, capsys, str(d), *parts)


def test_dispersions_path_is_folder_or_bad(tmp_path, capsys):
    out = tmp_path / "o"
    rejected(["montecarlo", CDT39, "--out", out, "--dispersions", tmp_path], capsys, "is a folder")
    d = write(tmp_path / "d.json", "[1]")
    rejected(["montecarlo", CDT39, "--out", out, "--dispersions", d], capsys, "not a JSON object")
    d = write(tmp_path / "d.json", '{"format": "cpasjax-dispersions/1", "variables": {"x": 1}}')
    rejected(["montecarlo", CDT39, "--out", out, "--dispersions", d], capsys, "variables.x")


@pytest.mark.parametrize(
    ("content", "parts"),
    [
        ("[1]", ["run.json", "is not a JSON object"]),
        ('{"format": "other"}', ["run.json: format", "cpasjax-montecarlo/1"]),
        ("{", ["run.json", "invalid JSON"]),
        (
            '{"format": "cpasjax-montecarlo/1", "arguments": []}',
            ["run.json: arguments", "is not a JSON object"],
        ),
    ],
)
def test_run_manifest_damaged(tmp_path, capsys, content, parts):
    out = tmp_path / "o"
    out.mkdir()
    write(out / "run.json", content)
    rejected(["montecarlo", CDT39, "--out", out, *MC_ARGS], capsys, *parts)
    assert (out / "run.json").read_text() == content  # never overwritten


def test_monte_carlo_n_below_recorded_run(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    s = mc.setup(CDT39, None, seed=3, line="massless", lanes=4)
    args = mc.run_arguments(s, 1)
    manifest = {
        "format": mc.RUN_FORMAT,
        "fingerprint": mc.fingerprint_of(args),
        "arguments": args,
        "anchor_first_motion_s": -2.24,
        "nominal_case": {},
        "n_cases": 8,
    }
    write(out / "run.json", json.dumps(manifest))
    rejected(
        ["montecarlo", CDT39, "--out", out, *MC_ARGS],
        capsys,
        "--n",
        "3 is fewer than the 8 cases",
        "--n 8 (or more)",
    )


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("--seed", str(2**63)),
        ("--seed", "-" + str(2**63 + 1)),
        ("--seed", "1" * 5000),
        ("--seed", "١٢"),
        ("--n", "١٢"),
        ("--n", "1_000"),
        ("--n", "0"),
        ("--n", str(10**12)),
        ("--lanes", "100000"),
        ("--batch", "-1"),
    ],
)
def test_monte_carlo_option_values(tmp_path, capsys, option, value):
    argv = ["montecarlo", CDT39, "--out", tmp_path / "o", *MC_ARGS, option, value]
    usage_rejected(argv, capsys, option)


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["window-tune", CDT39, "--out", "o", "--pitch-step", "nan"], "--pitch-step"),
        (["window-tune", CDT39, "--out", "o", "--rate-step", "٣"], "--rate-step"),
        (["window-tune", CDT39, "--out", "o", "--rounds", "0"], "--rounds"),
        (["fit", CDT39, "--out", "o", "--max-iter", "-1"], "--max-iter"),
        (["close-loop", CDT39, "--out", "o", "--stride", "0"], "--stride"),
        (["close-loop", CDT39, "--out", "o", "--candidates", "1e3"], "--candidates"),
    ],
)
def test_other_option_values(tmp_path, capsys, argv, option):
    usage_rejected([a if a != "o" else tmp_path / "o" for a in argv], capsys, option)


@pytest.mark.parametrize(
    "command",
    [
        ["simulate"],
        ["fit"],
        ["close-loop"],
        ["montecarlo", *MC_ARGS],
        ["window-tune", "--n", "2"],
    ],
)
def test_out_is_existing_file_or_unwritable(tmp_path, capsys, command, monkeypatch):
    f = write(tmp_path / "taken", "keep me")
    argv = [command[0], CDT39, *command[1:]]
    rejected([*argv, "--out", f], capsys, "--out", "is an existing file", "a folder")
    rejected([*argv, "--out", f / "sub"], capsys, "--out", "is a file, not a folder")
    assert f.read_text() == "keep me"

    def read_only(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(inputs.tempfile, "mkstemp", read_only)  # root ignores chmod
    rejected([*argv, "--out", tmp_path / "ro"], capsys, "--out", "not writable (Permission denied)")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_out_read_only_folder_chmod(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    try:
        rejected(["simulate", CDT39, "--out", ro / "x"], capsys, "--out", "not writable")
    finally:
        os.chmod(ro, 0o755)


# ---------------------------------------------------------------------------------------------
# 2. physical plausibility
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("column", "text", "parts"),
    [
        ("q_dps", "1e308", ["bet.csv: q_dps row 40", "-720 <= q_dps <= 720 deg/s"]),
        ("ax_g", "-60", ["bet.csv: ax_g row 40", "-50 <= ax_g <= 50 g"]),
        ("vz_fps", "3000", ["bet.csv: vz_fps row 40", "ft/s"]),
        ("x_ft", "1e6", ["bet.csv: x_ft row 40"]),
        ("line_load_lbf", "-5e5", ["bet.csv: line_load_lbf row 40"]),
        ("pitch_deg", "١٢", ["bet.csv: pitch_deg row 40", "non-numeric value '١٢'"]),
        ("pitch_deg", "1_000", ["bet.csv: pitch_deg row 40", "non-numeric value '1_000'"]),
        ("pitch_deg", "0x10", ["bet.csv: pitch_deg row 40", "non-numeric"]),
        ("time_s", "-٣.٠٥", ["bet.csv: time_s row 40", "non-numeric"]),
        ("pitch_deg", "1" * 10_000, ["bet.csv row 40", "line longer than 4096 bytes"]),
        ("pitch_deg", "1" * 2000, ["bet.csv: pitch_deg row 40", "cell of 2000 characters"]),
        ("pitch_deg", "9" * 300, ["bet.csv: pitch_deg row 40", "300 characters"]),
        ("q_dps", "1" + "0" * 50, ["bet.csv: q_dps row 40", "1e+50 deg/s is outside"]),
        ("time_s", "1e300", ["bet.csv: time_s row 40", "after end_of_data_s"]),
        ("time_s", "-1e300", ["bet.csv: time_s row 40", "non-monotonic"]),
    ],
)
def test_bet_plausibility(tmp_path, capsys, column, text, parts):
    folder = copy(tmp_path)
    set_bet_cell(folder, 40, column, text)
    line = rejected(["check", folder], capsys, *parts)
    assert len(line) < 400  # long cells and huge numbers echoed truncated


def test_loads_plausibility(tmp_path, capsys):
    folder = copy(tmp_path, CDT310)
    set_bet_cell(folder, 100, "sling_port_lbf", "1e9", name="loads.csv")
    rejected(["check", folder], capsys, "loads.csv: sling_port_lbf row 100", "2e+06 lbf")


@pytest.mark.parametrize(
    ("edit", "parts"),
    [
        (("table1", "mated_iyy_lbm_in2", 1e308), ["table1.mated_iyy_lbm_in2", "1e+11"]),
        (("table1", "mated_iyy_lbm_in2", 1e6), ["radius of gyration of 5.59 in"]),
        (("table1", "mated_mass_lbm", 1e308), ["table1.mated_mass_lbm", "200000"]),
        (("table1", "mated_mass_lbm", 15000), ["not above the PTV mass 21000 lbm"]),
        (("table1", "mated_iyy_lbm_in2", 8e7), ["leaves the CPSS a pitch inertia of -"]),
        (("sensors", "q_dps", {"sigma": 0}), ["sensors.q_dps.sigma", "0 < sigma <= 30"]),
        (("sensors", "pitch_deg", {"sigma": 1e308}), ["sensors.pitch_deg.sigma"]),
        (("sensors", "ax_g", {"sigma": -0.01}), ["sensors.ax_g.sigma"]),
        (
            ("sensors", "line_load_lbf", {"sigma_fraction_of_reading": 0.0}),
            ["line_load_lbf.sigma_fraction_of_reading", "0 < sigma_fraction_of_reading <= 0.5"],
        ),
        (("events_t_rc", "end_of_data_s", 1e6), ["events_t_rc.end_of_data_s", "-60 <= "]),
        ((None, "test_id", "CDT\n39"), ["test_id", "printable"]),
        ((None, "flight_id", "x" * 5000), ["flight_id", "5002 characters"]),
    ],
)
def test_meta_plausibility(tmp_path, capsys, edit, parts):
    folder = copy(tmp_path)
    section, key, value = edit
    edit_meta(folder, lambda m: (m[section] if section else m).__setitem__(key, value))
    rejected(["check", folder], capsys, "meta.json", *parts)


def test_meta_aircraft_rate_and_list_size(tmp_path, capsys):
    folder = copy(tmp_path)
    edit_meta(folder, lambda m: m["aircraft_pitch_rate"]["q_dps"].__setitem__(5, 1e3))
    rejected(["check", folder], capsys, "aircraft_pitch_rate.q_dps[5]", "-30 <= q_dps[5] <= 30")

    def huge(m):
        m["aircraft_pitch_rate"]["t_rc_s"] = [i * 1e-3 for i in range(20_000)]
        m["aircraft_pitch_rate"]["q_dps"] = [0.0] * 20_000

    folder = copy(tmp_path / "b")
    edit_meta(folder, huge)
    rejected(["check", folder], capsys, "aircraft_pitch_rate.t_rc_s", "at most 10000 numbers")


def test_shipped_flights_accepted(capsys):
    for name in sorted(p.name for p in FLIGHTS.iterdir() if (p / "meta.json").exists()):
        out = accepted(["check", FLIGHTS / name], capsys)
        assert out.rstrip().endswith("OK")


# ---------------------------------------------------------------------------------------------
# 3. bounded cost: the reader streams and stops at the first bad row
# ---------------------------------------------------------------------------------------------

BIG = 30 * 1024 * 1024  # the 200 MB measurement is in docs/flight_format.md


def _big_rows(folder: Path) -> None:
    text = (folder / "bet.csv").read_text()
    last = text.rstrip("\n").split("\n")[-1].split(",")
    block = "".join(f"{3.46 + i / 100:.2f}," + ",".join(last[1:]) + "\n" for i in range(2000))
    with open(folder / "bet.csv", "a") as fh:
        for _ in range(BIG // len(block) + 1):
            fh.write(block)


def _big_line(folder: Path) -> None:
    lines = (folder / "bet.csv").read_text().split("\n")
    lines.insert(100, "1" * BIG)
    (folder / "bet.csv").write_text("\n".join(lines))


def _big_blank(folder: Path) -> None:
    with open(folder / "bet.csv", "a") as fh:
        fh.write("\n" * BIG)


@pytest.mark.parametrize(
    ("make", "parts"),
    [
        (_big_rows, ["time_s row 692", "after end_of_data_s"]),
        (_big_line, ["row 101", "line longer than 4096 bytes"]),
        (_big_blank, ["row 692", "more than 1000 blank lines"]),
    ],
)
def test_big_bet_rejected_fast_in_constant_memory(tmp_path, capsys, make, parts):
    folder = copy(tmp_path)
    tracemalloc.start()
    load_flight(folder)
    valid_peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    make(folder)
    assert (folder / "bet.csv").stat().st_size > BIG
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(DataError) as e:
            load_flight(folder)
        wall = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    for part in parts:
        assert part in str(e.value)
    assert wall < 2.0, wall
    # no more than reading the valid flight (about 0.5 MB); reading the file whole: > 30 MB
    assert peak < max(valid_peak, 2**20) + 2**20, (peak, valid_peak)
    rejected(["check", folder], capsys, "bet.csv", *parts)


def test_non_finite_burst_lookahead_is_bounded(tmp_path):
    folder = copy(tmp_path)
    lines = (folder / "bet.csv").read_text().split("\n")
    for i in range(2, 600):
        cells = lines[i - 1].split(",")
        cells[2] = "nan"
        lines[i - 1] = ",".join(cells)
    (folder / "bet.csv").write_text("\n".join(lines))
    with pytest.raises(DataError, match="'nan' in 598 consecutive rows 2-599"):
        load_flight(folder)


# ---------------------------------------------------------------------------------------------
# exit status contract: internal errors, --debug, --help, a subprocess without traceback
# ---------------------------------------------------------------------------------------------


def test_internal_error_one_line_exit_3(capsys, monkeypatch):
    def boom(flight):
        raise ZeroDivisionError("division by zero in the summary")

    monkeypatch.setattr(cli, "format_summary", boom)
    rc, _, err = cli_run(["check", CDT39], capsys)
    assert rc == inputs.EXIT_INTERNAL
    assert err.strip().splitlines() == [
        "error: internal error (ZeroDivisionError: division by zero in the summary); please "
        "report it; rerun with --debug for the traceback"
    ]
    rc, _, err = cli_run(["check", CDT39, "--debug"], capsys)
    assert rc == inputs.EXIT_INTERNAL and "Traceback" in err and "ZeroDivisionError" in err
    rc, _, err = cli_run(["--debug", "check", CDT39], capsys)
    assert rc == inputs.EXIT_INTERNAL and "Traceback" in err


@pytest.mark.parametrize("command", ["check", "simulate", "fit", "close-loop", "montecarlo"])
def test_help_documents_exit_status(capsys, command):
    rc, out, _ = cli_run([command, "--help"], capsys)
    assert rc == 0
    text = " ".join(out.split())
    assert "3 internal error" in text and "--debug" in text and "2 bad input" in text


def test_no_traceback_in_a_subprocess(tmp_path):
    """The console script on several hostile folders at once: exit 2, one line each."""
    bad = []
    for i, text in enumerate(["1" + "0" * 5000, "[" * 100_000, "1e308"]):
        folder = copy(tmp_path / str(i))
        path = folder / "meta.json"
        key = '"mated_iyy_lbm_in2": 190000000.0'
        path.write_text(path.read_text().replace(key, f'"mated_iyy_lbm_in2": {text}'))
        bad.append(str(folder))
    folder = copy(tmp_path / "ar")
    set_bet_cell(folder, 50, "q_dps", "١٢")
    bad.append(str(folder))
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    r = subprocess.run(
        [sys.executable, "-m", "cpasjax", "check", *bad, str(tmp_path / ("y" * 300))],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=False,
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 5 and all(ln.startswith("error: ") for ln in lines), r.stderr
    for _ in lines:
        _count(2, "", 2)


# ---------------------------------------------------------------------------------------------
# 4. Monte Carlo: a window never entered is an outcome, not a failure
# ---------------------------------------------------------------------------------------------


def _fake_results(status, entered) -> dict:
    n = len(status)
    res = {"case_index": np.arange(n), "status": np.asarray(status), "steps": np.full(n, 100)}
    res["window_entered"] = np.asarray(entered, dtype=bool)
    for k in EVENT_NAMES:
        res["ev_" + k] = np.where(np.asarray(status) == 0, 1.0, np.nan)
    res["ev_ramp_clear_s"] = np.where(np.asarray(status) == 0, 0.0, np.nan)
    for k in mc.OUTPUT_NAMES:
        res["out_" + k] = np.where(np.asarray(status) == 0, 120.0, np.nan)
    return res


def test_window_not_entered_is_an_outcome():
    res = _fake_results([0, 0, 0, 3, 0], [True, False, True, False, False])
    s = mc.summarize(res)
    c = s["counts"]
    assert c == {"cases": 5, "successful": 2, "window_not_entered": 2, "completed": 4, "failed": 1}
    assert mc.WINDOW_NOT_ENTERED not in s["failures_by_reason"]
    assert sum(s["failures_by_reason"].values()) == c["failed"] == 1
    assert s["outcomes"][mc.WINDOW_NOT_ENTERED] == 2 and s["outcomes"][mc.OK] == 2
    assert s["window_entry_fraction"]["of_completed_cases"] == 0.5
    assert list(mc.outcomes(res)).count(mc.WINDOW_NOT_ENTERED) == 2  # cases.csv "outcome"


# ---------------------------------------------------------------------------------------------
# 5. generated inputs (hypothesis): accepted and round-trips, or exit 2 naming the file
# ---------------------------------------------------------------------------------------------

BET_TEXT = (CDT39 / "bet.csv").read_text()
META_TEXT = (CDT39 / "meta.json").read_text()
N_LINES = len(BET_TEXT.rstrip("\n").split("\n"))
CELLS = st.one_of(
    st.sampled_from(
        [
            "",
            " ",
            "nan",
            "-inf",
            "1e999",
            "1_000",
            "١٢",
            "٣.٥",
            "0x10",
            "1e",
            ".",
            "-",
            "+.5",
            "-0",
            "1,5",
            '"',
            '"1"',
            "\t2",
            "1e308",
            "9" * 400,
            "\x00",
            "Infinity",
            "0.5",
            "12",
        ]
    ),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(10**30), max_value=10**30).map(str),
    st.text(max_size=8),
)
BET_MUTATION = st.one_of(
    st.tuples(st.just("cell"), st.integers(1, N_LINES), st.integers(0, 9), CELLS),
    st.tuples(st.just("delete"), st.integers(1, N_LINES)),
    st.tuples(st.just("duplicate"), st.integers(2, N_LINES)),
    st.tuples(st.just("swap"), st.integers(2, N_LINES - 1)),
    st.tuples(st.just("insert"), st.integers(0, N_LINES), st.text(max_size=20)),
    st.tuples(st.just("truncate"), st.integers(0, len(BET_TEXT))),
    st.tuples(st.just("bytes"), st.integers(0, len(BET_TEXT)), st.binary(min_size=1, max_size=6)),
)


def _mutate_bet(mutations) -> bytes:
    lines = BET_TEXT.rstrip("\n").split("\n")
    raw = None
    for m in mutations:
        kind = m[0]
        if kind == "cell":
            cells = lines[m[1] - 1].split(",")
            if m[2] < len(cells):
                cells[m[2]] = m[3]
            lines[m[1] - 1] = ",".join(cells)
        elif kind == "delete":
            del lines[m[1] - 1]
        elif kind == "duplicate":
            lines.insert(m[1] - 1, lines[m[1] - 1])
        elif kind == "swap":
            lines[m[1] - 1], lines[m[1]] = lines[m[1]], lines[m[1] - 1]
        elif kind == "insert":
            lines.insert(m[1], m[2])
        elif kind == "truncate":
            raw = ("\n".join(lines) + "\n").encode()[: m[1]]
        elif kind == "bytes":
            data = ("\n".join(lines) + "\n").encode()
            raw = data[: m[1]] + m[2] + data[m[1] :]
        if raw is not None:
            return raw
    return ("\n".join(lines) + "\n").encode()


NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)


def _reference_parse(data: bytes) -> np.ndarray:
    """An independent reading of an accepted bet.csv (the whole text through csv.reader): the
    numbers exactly as written, the header as specified."""
    rows = [[c.strip() for c in r] for r in csv.reader(io.StringIO(data.decode("utf-8-sig")))]
    while rows and not any(rows[-1]):
        rows.pop()
    assert rows[0] == list(BET_COLUMNS)
    assert all(len(r) == len(BET_COLUMNS) for r in rows[1:])
    assert all(c == "" or NUMBER.fullmatch(c) for r in rows[1:] for c in r)
    return np.array([[float(c) if c else np.nan for c in r] for r in rows[1:]])


def _judge(rc: int, err: str, names: tuple[str, ...]) -> None:
    _count(rc, err, 0 if rc == 0 else 2)
    assert rc in (0, 2), err
    if rc == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and "expected" in lines[0], err
        assert any(n in lines[0] for n in names), err


@GENERATED
@given(st.lists(BET_MUTATION, min_size=1, max_size=3))
def test_generated_bet_mutations(tmp_path_factory, capsys, mutations):
    folder = copy(tmp_path_factory.mktemp("bet"))
    data = _mutate_bet(mutations)
    (folder / "bet.csv").write_bytes(data)
    rc, _, err = cli_run(["check", folder], capsys)
    _judge(rc, err, ("bet.csv",))
    if rc == 0:
        fl = load_flight(folder)
        ref = _reference_parse(data)
        got = np.column_stack([fl.bet.time_s] + [fl.bet.values[c] for c in BET_COLUMNS[1:]])
        if not np.array_equal(got, ref, equal_nan=True):
            TALLY["silent_wrong"] += 1
            raise AssertionError("accepted bet.csv does not round-trip")
        for j, c in enumerate(BET_COLUMNS[1:], start=1):
            lo, hi, _ = COLUMN_RANGES[c]
            v = ref[:, j][np.isfinite(ref[:, j])]
            assert np.all((v >= lo) & (v <= hi)), c
        TALLY["accepted_ok"] += 1


def _leaves(obj, path=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(obj, list) and obj and not isinstance(obj[0], (dict, list)):
        yield (*path, 0)
        yield (*path, len(obj) - 1)
    else:
        yield path


META = json.loads(META_TEXT)
META_PATHS = sorted(set(_leaves(META)), key=str)
JSON_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**25), max_value=10**25),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    st.lists(st.integers(-5, 5), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.sampled_from([0, 0.0, -0.0, 1e308, -1e308, 5e-324, 2**63, "١٢"]),
)
META_MUTATION = st.one_of(
    st.tuples(st.just("set"), st.sampled_from(META_PATHS), JSON_VALUES),
    st.tuples(st.just("scale"), st.sampled_from(META_PATHS), st.sampled_from([0, -1, 10, 1e6])),
    st.tuples(st.just("delete"), st.sampled_from(META_PATHS)),
    st.tuples(st.just("text"), st.integers(0, len(META_TEXT)), st.text(max_size=10)),
)


def _mutate_meta(mutations) -> str:
    meta = json.loads(META_TEXT)
    for m in mutations:
        if m[0] == "text":
            text = json.dumps(meta, indent=1)
            return text[: m[1]] + m[2] + text[m[1] :]
        *parents, last = m[1]
        d = meta
        try:
            for k in parents:
                d = d[k]
            if m[0] == "set":
                d[last] = m[2]
            elif m[0] == "scale":
                if isinstance(d[last], (int, float)) and not isinstance(d[last], bool):
                    d[last] = d[last] * m[2]
            else:
                del d[last]
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation removed or retyped the parent
    return json.dumps(meta, indent=1)


@GENERATED
@given(st.lists(META_MUTATION, min_size=1, max_size=3))
def test_generated_meta_mutations(tmp_path_factory, capsys, mutations):
    folder = copy(tmp_path_factory.mktemp("meta"))
    text = _mutate_meta(mutations)
    (folder / "meta.json").write_text(text)
    rc, _, err = cli_run(["check", folder], capsys)
    _judge(rc, err, ("meta.json", "bet.csv"))
    if rc == 0:
        fl = load_flight(folder)
        doc = json.loads(text)
        t1 = doc["table1"]
        ok = all(getattr(fl.table1, k) == float(v) for k, v in t1.items())
        ok &= all(fl.events[k] == float(v) for k, v in doc["events_t_rc"].items() if v is not None)
        for col, (lo, hi) in SIGMA_RANGES.items():
            sigma = doc["sensors"][col]["sigma"]
            ok &= fl.sensors[col] == float(sigma) and lo < sigma <= hi
        ok &= 0 < t1["mated_mass_lbm"] <= flight.MATED_MASS_MAX_LBM
        ok &= 0 < t1["velocity_fps"] <= flight.VELOCITY_MAX_FPS
        if not ok:
            TALLY["silent_wrong"] += 1
            raise AssertionError("accepted meta.json does not round-trip or is out of range")
        TALLY["accepted_ok"] += 1


# ---------------------------------------------------------------------------------------------
# faults: write failures leave no half-written file; a rerun completes
# ---------------------------------------------------------------------------------------------


def _disk_full_after(n_bytes: int):
    """An atomic writer whose file system fills up after ``n_bytes`` of the temporary file."""
    real = atomic.atomic_write

    def atomic_write(path, writer):
        def failing(tmp):
            writer(tmp)
            with open(tmp, "r+b") as fh:
                fh.truncate(n_bytes)
            raise OSError(errno.ENOSPC, "No space left on device", tmp)

        real(path, failing)

    return atomic_write


def test_atomic_write_disk_full_and_read_only(tmp_path, monkeypatch):
    target = write(tmp_path / "fit.json", '{"old": true}\n')
    with monkeypatch.context() as mp:
        mp.setattr(atomic, "atomic_write", _disk_full_after(3))
        with pytest.raises(OSError, match="No space left"):
            atomic.atomic_write_text(target, '{"new": 1}\n' * 1000)
    assert target.read_text() == '{"old": true}\n'  # old file intact
    assert no_temp_files(tmp_path) == []
    with monkeypatch.context() as mp:

        def read_only(*a, **k):
            raise OSError(errno.EROFS, "Read-only file system", str(tmp_path))

        mp.setattr(atomic.tempfile, "mkstemp", read_only)
        with pytest.raises(OSError, match="Read-only"):
            atomic.atomic_write_text(tmp_path / "new.json", "{}")
    assert not (tmp_path / "new.json").exists() and no_temp_files(tmp_path) == []
    atomic.atomic_write_text(target, '{"new": 1}\n')  # the rerun completes
    assert target.read_text() == '{"new": 1}\n'


class Killed(BaseException):
    """Stands for SIGKILL: no except clause of cpasjax catches it."""


@pytest.fixture(scope="module")
def mc_reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("mc") / "reference"
    assert cli.main(["montecarlo", str(CDT39), "--out", str(out), *MC_ARGS]) == 0
    return out


def test_monte_carlo_interrupted_and_write_failures_resume_identical(
    mc_reference, tmp_path, monkeypatch, capsys
):
    reference = (mc_reference / "cases.csv").read_bytes()
    rng = np.random.default_rng(17)
    argv = ["montecarlo", str(CDT39), *MC_ARGS]
    real_npz = mc.write_npz_atomic

    # killed while writing chunk k (a random one): its temporary file left behind, as by SIGKILL
    out = tmp_path / "killed"
    k_kill = int(rng.integers(1, 3))
    calls = []

    def killed_npz(path, arrays):
        calls.append(path)
        if len(calls) == k_kill:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            (Path(path).parent / f".{Path(path).name}.x1y2.tmp").write_bytes(b"PK\x03\x04half")
            raise Killed
        real_npz(path, arrays)

    with monkeypatch.context() as mp:
        mp.setattr(mc.run, "write_npz_atomic", killed_npz)
        with pytest.raises(Killed):
            cli.main([*argv, "--out", str(out)])
    assert len(list((out / "chunks").glob("chunk_*.npz"))) == k_kill - 1
    assert cli.main([*argv, "--out", str(out)]) == 0
    assert (out / "cases.csv").read_bytes() == reference
    assert no_temp_files(out) == []
    TALLY["faults_recovered"] += 1

    # a damaged chunk (truncated) is recomputed
    chunk = sorted((out / "chunks").glob("chunk_*.npz"))[int(rng.integers(0, 3))]
    chunk.write_bytes(chunk.read_bytes()[:100])
    assert cli.main([*argv, "--out", str(out)]) == 0
    assert (out / "cases.csv").read_bytes() == reference
    TALLY["faults_recovered"] += 1

    # disk full while writing the second chunk, then the folder read-only for cases.csv: exit 2,
    # one error line, no half-written file; the reruns complete with the same cases
    out = tmp_path / "faults"
    full = _disk_full_after(int(rng.integers(0, 200)))

    def chunk_writer(path, writer):
        (full if "chunk_00001" in str(path) else atomic.atomic_write)(path, writer)

    with monkeypatch.context() as mp:
        mp.setattr(mc.store, "atomic_write", chunk_writer)
        capsys.readouterr()
        assert cli.main([*argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("error: No space left on device") and "(disk full)" in err[-1]
    assert not (out / "chunks" / "chunk_00001.npz").exists() and no_temp_files(out) == []
    real_mkstemp = atomic.tempfile.mkstemp

    def read_only(*a, **k):
        if ".cases.csv." in str(k.get("prefix", "")):
            raise PermissionError(errno.EACCES, "Permission denied", str(out))
        return real_mkstemp(*a, **k)

    with monkeypatch.context() as mp:
        mp.setattr(atomic.tempfile, "mkstemp", read_only)
        assert cli.main([*argv, "--out", str(out)]) == 2
        assert capsys.readouterr().err.strip().splitlines()[-1].startswith("error: Permission")
    assert not (out / "cases.csv").exists() and no_temp_files(out) == []
    assert cli.main([*argv, "--out", str(out)]) == 0
    assert (out / "cases.csv").read_bytes() == reference
    TALLY["faults_recovered"] += 2

    # --n below the finished run: refused, nothing changed
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    argv_small = list(argv)
    argv_small[argv_small.index("--n") + 1] = "2"
    capsys.readouterr()
    assert cli.main([*argv_small, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    _count(2, err, 2)
    assert "fewer than the 3 cases" in err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


@pytest.mark.extended
def test_monte_carlo_sigkill_five_times_then_resume(mc_reference, tmp_path):
    """A subprocess killed (SIGKILL) five times at random moments (during start-up and compile,
    or a random fraction of a second after its j-th chunk file appeared), then run to the end:
    the same cases.csv byte for byte as the uninterrupted run, no temporary file left."""
    out = tmp_path / "k"
    rng = np.random.default_rng(5)
    cmd = [sys.executable, "-m", "cpasjax", "montecarlo", str(CDT39), "--out", str(out)]
    cmd += MC_ARGS
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    n_chunks = int(MC_ARGS[MC_ARGS.index("--n") + 1])
    killed = 0
    for _ in range(5):
        target = int(rng.integers(0, n_chunks + 1))
        p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t0 = time.monotonic()
        if target == 0:
            time.sleep(float(rng.uniform(1.0, 30.0)))
        else:
            while p.poll() is None and time.monotonic() - t0 < 600:
                if len(list((out / "chunks").glob("chunk_*.npz"))) >= target:
                    break
                time.sleep(0.05)
            time.sleep(float(rng.uniform(0.0, 1.0)))
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
            killed += 1
        p.wait()
    assert killed >= 3  # most runs really were killed, not finished
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900, check=False)
    assert r.returncode == 0, r.stderr
    assert (out / "cases.csv").read_bytes() == (mc_reference / "cases.csv").read_bytes()
    assert no_temp_files(out / "chunks") == []
