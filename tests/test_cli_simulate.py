"""`cpasjax simulate`: outputs written as documented; bad parameter files rejected clearly."""

import csv
import json
from pathlib import Path

import pytest

from cpasjax.cli import main

FLIGHTS = Path(__file__).parent.parent / "flights"


def test_simulate_writes_trajectory_events_plots(tmp_path, capsys):
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"cmq_wake": 5.0, "kcm_ptv": 0.95}))
    out = tmp_path / "out"
    rc = main(
        [
            "simulate",
            str(FLIGHTS / "CDT39"),
            "--out",
            str(out),
            "--params",
            str(params),
            "--line",
            "massless",
        ]
    )
    assert rc == 0
    with open(out / "trajectory.csv") as fh:
        rows = list(csv.reader(fh))
    bet_header = (FLIGHTS / "CDT39" / "bet.csv").read_text().splitlines()[0].split(",")
    assert rows[0] == bet_header
    n_bet = len((FLIGHTS / "CDT39" / "bet.csv").read_text().splitlines())
    assert len(rows) == n_bet  # same 100 Hz time base as the BET
    ev = json.loads((out / "events.json").read_text())
    for k in (
        "bag_strip_s",
        "first_motion_s",
        "aft_edge_off_s",
        "ramp_clear_s",
        "separation_command_s",
        "physical_separation_s",
        "programmer_line_stretch_s",
        "min_pitch_deg",
        "max_q_dps",
        "window_entry_pitch_deg",
        "window_entry_q_dps",
        "handover_alpha_deg",
        "handover_class",
        "peak_loads_lbf",
    ):
        assert k in ev
    assert ev["parameters"]["cmq_wake"] == 5.0
    assert ev["handover_class"] in ("apex_forward", "heat_shield_forward", "over_rotating")
    for name in ("pitch_rate_vs_time.png", "pitch_vs_rate.png", "line_load.png"):
        assert (out / "plots" / name).stat().st_size > 1000
    # separation command sits on a 100 Hz frame of the simulated t-RC
    rel = ev["separation_command_s"] - ev["ramp_clear_s"]
    assert abs(rel * 100 - round(rel * 100)) < 1e-6


@pytest.mark.parametrize(
    "content, expected",
    [
        ('{"cds": 400}', "p.json: cds: unknown parameter name; expected one of cds_ft2"),
        ('{"cds_ft2": "big"}', "p.json: cds_ft2: is str ('big'); expected a number in ft^2"),
        ('{"cds_ft2": -1}', "p.json: cds_ft2: -1 ft^2 is outside the physical bounds"),
        ("{not json", "p.json row 1: invalid JSON"),
    ],
)
def test_simulate_bad_params_file(tmp_path, capsys, content, expected):
    params = tmp_path / "p.json"
    params.write_text(content)
    rc = main(
        [
            "simulate",
            str(FLIGHTS / "CDT39"),
            "--out",
            str(tmp_path / "o"),
            "--params",
            str(params),
            "--line",
            "massless",
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
