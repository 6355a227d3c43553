"""`cpasjax check FLIGHT_DIR`: summary on valid flights; `error: ...` and exit 2 on bad input."""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cpasjax import cli
from cpasjax.io.flight import BET_COLUMNS, LOADS_COLUMNS

FLIGHTS = Path(__file__).parent.parent / "flights"
ALL_FLIGHTS = sorted(p.name for p in FLIGHTS.iterdir() if (p / "meta.json").exists())
SCRIPT = Path(sys.executable).parent / "cpasjax"


def corrupt_pitch_cell(tmp_path: Path, line: int, text: str) -> Path:
    """Copy CDT39 into tmp_path and set pitch_deg on 1-based file line ``line`` to ``text``."""
    folder = tmp_path / "CDT39"
    shutil.copytree(FLIGHTS / "CDT39", folder)
    path = folder / "bet.csv"
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    rows[line - 1][1] = text
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return folder


def run_cli(*args: str, module: bool = False) -> subprocess.CompletedProcess[str]:
    """Run the installed console script (or ``python -m cpasjax``) in a subprocess."""
    cmd = [sys.executable, "-m", "cpasjax"] if module else [str(SCRIPT)]
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    return subprocess.run(
        cmd + list(args), capture_output=True, text=True, timeout=120, check=False, env=env
    )


def test_subcommands_registered() -> None:
    names = [c.name for c in cli.SUBCOMMANDS]
    assert "check" in names
    assert len(names) == len(set(names))


@pytest.mark.parametrize("name", ALL_FLIGHTS)
def test_check_valid_flight(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["check", str(FLIGHTS / name)]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    assert out.startswith(f"{name} (flight {name}):")
    assert ("backstop_reposition" if name in ("CDT310", "CDT315") else "standard") in out
    for text in ("Table 1", "ft/s", "lbm in^2", "slug/ft^3", "Aircraft pitch rate", "deg/s"):
        assert text in out
    for col in BET_COLUMNS[1:]:
        assert col in out
    for event in ("green_light_s", "bag_strip_s", "ramp_clear_s", "end_of_data_s"):
        assert event in out
    assert out.rstrip().endswith("OK")
    assert len(out.splitlines()) <= 50  # one screen


def test_check_summary_contents_cdt310(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["check", str(FLIGHTS / "CDT310")]) == 0
    out = capsys.readouterr().out
    assert "bet.csv: 730 frames at 100 Hz" in out
    assert "loads.csv: 2501 frames at 1000 Hz" in out
    for col in LOADS_COLUMNS[1:]:
        assert col in out
    assert "confluence_release_s" in out
    # Events are listed in time order.
    events = [
        ln.split()[0] for ln in out.split("Events (s t-RC)")[1].splitlines() if ln[:2] == "  "
    ]
    assert events.index("ramp_clear_s") < events.index("confluence_release_s")
    assert events.index("confluence_release_s") < events.index("separation_command_s")


def test_check_not_instrumented_line_load(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["check", str(FLIGHTS / "CDT33")]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if "line_load_lbf" in ln)
    assert line.split()[2:4] == ["0", "717"]  # present, missing
    assert "not instrumented" in line


def test_check_bad_input_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = corrupt_pitch_cell(tmp_path, 42, "abc")
    assert cli.main(["check", str(folder)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.startswith("error: ")
    assert "bet.csv: pitch_deg row 42: non-numeric value 'abc'; expected a number" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("kind", ["missing", "file"])
def test_check_bad_folder_exit_2(
    tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "nope"
    if kind == "file":
        target.write_text("x")
    assert cli.main(["check", str(target)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(target) in err
    assert ("not found" if kind == "missing" else "not a folder") in err


def test_check_several_folders_one_bad(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = corrupt_pitch_cell(tmp_path, 3, "nan")
    assert cli.main(["check", str(FLIGHTS / "CDT37"), str(bad)]) == 2
    out, err = capsys.readouterr()
    assert "CDT37 (flight CDT37)" in out
    assert "bet.csv: pitch_deg row 3: non-finite value 'nan'" in err


def test_usage_errors() -> None:
    assert cli.main([]) == 2
    assert cli.main(["bogus"]) == 2
    assert cli.main(["check"]) == 2


def test_help_exit_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["--help"]) == 0
    assert "check" in capsys.readouterr().out


@pytest.mark.skipif(not SCRIPT.exists(), reason="console script not installed next to python")
def test_console_script_all_flights() -> None:
    proc = run_cli("check", *(str(FLIGHTS / n) for n in ALL_FLIGHTS))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("\nOK") == len(ALL_FLIGHTS)
    assert "Traceback" not in proc.stderr


def test_module_bad_input_subprocess(tmp_path: Path) -> None:
    folder = corrupt_pitch_cell(tmp_path, 7, "")
    (folder / "meta.json").write_text('{"format_version": "1.0",\n "test_id": }')
    proc = run_cli("check", str(folder), module=True)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.startswith("error: ")
    assert "meta.json row 2: invalid JSON" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_module_valid_subprocess() -> None:
    proc = run_cli("check", str(FLIGHTS / "CDT310"), module=True)
    assert proc.returncode == 0, proc.stderr
    assert "loads.csv: 2501 frames" in proc.stdout
