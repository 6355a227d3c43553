"""The analyst's workflow without a solve: readers of the outputs, the provenance block, the
meta.json schema (generated from the validator, agreeing with it), the shipped flights as
package data, the data selection of a fit, binomial intervals, one line default everywhere."""

from __future__ import annotations

import copy
import json
import math
import shutil
from pathlib import Path

import jsonschema
import numpy as np
import pytest

import cpasjax as cj
from cpasjax import api, fit, provenance
from cpasjax.cli import main
from cpasjax.examples import copy_example, example_flights, example_path
from cpasjax.inference.stats import wilson_interval
from cpasjax.io import flight as flight_io
from cpasjax.io import flight_schema
from cpasjax.io.inputs import read_params_file

ROOT = Path(__file__).resolve().parent.parent
FLIGHTS = ROOT / "flights"
RESULTS = ROOT / "fits" / "results"


# ---------------------------------------------------------------------------------------------
# meta.json schema
# ---------------------------------------------------------------------------------------------


def _validator():
    schema = flight_schema.meta_json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_shipped_schema_is_current_and_accepts_the_shipped_flights():
    shipped = json.loads((ROOT / "docs" / "meta.schema.json").read_text())
    assert shipped == flight_schema.meta_json_schema(), (
        "docs/meta.schema.json is stale: python -m cpasjax.io.flight_schema > docs/meta.schema.json"
    )
    v = _validator()
    for d in sorted(FLIGHTS.iterdir()):
        errors = list(v.iter_errors(json.loads((d / "meta.json").read_text())))
        assert not errors, (d.name, [e.message for e in errors])


MUTATIONS = [
    ("format_version", lambda m: m.__setitem__("format_version", "2.0")),
    ("configuration", lambda m: m.__setitem__("configuration", "backstop")),
    ("table1.altitude_ft", lambda m: m["table1"].__setitem__("altitude_ft", 1e6)),
    ("table1.velocity_fps", lambda m: m["table1"].__setitem__("velocity_fps", 0.0)),
    ("table1.mated_mass_lbm", lambda m: m["table1"].__setitem__("mated_mass_lbm", "34000")),
    ("table1.ramp_angle_deg", lambda m: m["table1"].pop("ramp_angle_deg")),
    ("events_t_rc.bogus_s", lambda m: m["events_t_rc"].__setitem__("bogus_s", 0.1)),
    ("events_t_rc.end_of_data_s", lambda m: m["events_t_rc"].__setitem__("end_of_data_s", 99.0)),
    ("sensors.q_dps.sigma", lambda m: m["sensors"]["q_dps"].__setitem__("sigma", 0.0)),
    ("sensors.sample_rate_hz", lambda m: m["sensors"].__setitem__("sample_rate_hz", 50.0)),
    ("loads_file", lambda m: m.__setitem__("loads_file", "loads.csv")),
    ("line_load_instrumented", lambda m: m.__setitem__("line_load_instrumented", "yes")),
    ("test_id", lambda m: m.__setitem__("test_id", " ")),
    (
        "aircraft_pitch_rate.q_dps",
        lambda m: m["aircraft_pitch_rate"]["q_dps"].__setitem__(0, 45.0),
    ),
    (
        "aircraft_yaw_rate.r_dps",
        lambda m: m.__setitem__("aircraft_yaw_rate", {"t_rc_s": [0.0, 1.0], "r_dps": [0.0, 45.0]}),
    ),
    (
        "aircraft_roll_rate.p_dps",
        lambda m: m.__setitem__("aircraft_roll_rate", {"t_rc_s": [0.0, 1.0], "q_dps": [0.0, 1.0]}),
    ),
    (
        "day_of_flight_density.density_slug_per_ft3",
        lambda m: m["day_of_flight_density"]["density_slug_per_ft3"].__setitem__(0, 1.2),
    ),
]


@pytest.mark.parametrize(("field", "mutate"), MUTATIONS, ids=[m[0] for m in MUTATIONS])
def test_schema_and_validator_refuse_the_same_mutations(tmp_path, field, mutate):
    """Each mutation of a shipped meta.json is refused by the schema and by load_flight (which
    names the field): the schema is the validator's, not a second opinion."""
    src = FLIGHTS / "CDT39"
    meta = json.loads((src / "meta.json").read_text())
    bad = copy.deepcopy(meta)
    mutate(bad)
    assert list(_validator().iter_errors(bad)), f"schema accepts a bad {field}"
    d = tmp_path / "F"
    shutil.copytree(src, d)
    (d / "meta.json").write_text(json.dumps(bad))
    with pytest.raises(cj.DataError) as e:
        cj.load_flight(d)
    assert field.split(".")[0] in str(e.value)


def test_hand_written_flight_passes_check(tmp_path, capsys):
    """A flight written from docs/flight_format.md (columns in another order, an extra column,
    the meta.json built key by key, not copied) passes `cpasjax check` and fits's target."""
    ref = cj.load_flight(FLIGHTS / "CDT39")
    d = tmp_path / "HAND1"
    d.mkdir()
    cols = ["time_s", "alt_ft", "x_ft", "pitch_deg", "q_dps", "ax_g", "az_g", "vx_fps", "vz_fps"]
    cols += ["line_load_lbf", "gps_sats"]
    lines = [",".join(cols)]
    for i, t in enumerate(ref.bet.time_s):
        cells = [f"{t:.2f}"]
        for c in cols[1:-1]:
            v = ref.bet.values[c][i]
            cells.append("" if not math.isfinite(v) else f"{v:.6g}")
        cells.append("9")
        lines.append(",".join(cells))
    (d / "bet.csv").write_text("\n".join(lines) + "\n")
    ev = dict(ref.events)
    meta = {
        "format_version": "1.0",
        "test_id": "HAND1",
        "flight_id": "HAND1",
        "configuration": "standard",
        "time_reference": "t = 0 at ramp clear",
        "table1": {
            "altitude_ft": 25000,
            "velocity_fps": 370.0,
            "ramp_angle_deg": 3.5,
            "mated_mass_lbm": 32000,
            "mated_iyy_lbm_in2": 1.9e8,
        },
        "events_t_rc": ev,
        "day_of_flight_density": None,
        "aircraft_pitch_rate": {"t_rc_s": [-4.0, 0.0, 4.0], "q_dps": [0.5, 1.0, 0.5]},
        "line_load_instrumented": True,
        "loads_file": None,
        "sensors": {
            "sample_rate_hz": 100.0,
            **{c: {"sigma": s} for c, s in ref.sensors.items() if c in flight_io.SIGMA_RANGES},
            "line_load_lbf": {"sigma_fraction_of_reading": 0.01},
            "loads_csv": None,
        },
    }
    assert not list(_validator().iter_errors(meta))
    (d / "meta.json").write_text(json.dumps(meta, indent=1))
    assert main(["check", str(d)]) == 0
    assert "OK" in capsys.readouterr().out
    fl = cj.load_flight(d)
    assert list(fl.bet.extra) == ["gps_sats"]
    tg = fit.target_from_flight(fl, stride=2)
    assert tg.n_frames == -(-len(ref.bet.time_s) // 2)


# ---------------------------------------------------------------------------------------------
# data selection
# ---------------------------------------------------------------------------------------------


def test_t_range_and_stride_select_frames():
    fl = cj.load_flight(FLIGHTS / "CDT39")
    full = fit.target_from_flight(fl)
    sub = fit.target_from_flight(fl, stride=3, t_range_s=(-1.0, 2.0))
    t = sub.t_s[: sub.n_frames]
    assert t[0] >= -1.0 - 1e-9 and t[-1] <= 2.0 + 1e-9
    assert np.allclose(np.diff(t), 0.03)
    assert sub.window_s[1] <= 2.0 + 1e-9
    i0 = int(np.flatnonzero(np.isclose(full.t_s, t[0]))[0])
    assert np.array_equal(
        sub.values[:, : sub.n_frames],
        full.values[:, i0 : i0 + 3 * sub.n_frames : 3],
        equal_nan=True,
    )
    assert np.array_equal(sub.event_obs_s, full.event_obs_s)
    with pytest.raises(cj.DataError, match="at least 2 frames"):
        fit.target_from_flight(fl, t_range_s=(10.0, 11.0))
    with pytest.raises(cj.DataError, match="A < B"):
        fit.target_from_flight(fl, t_range_s=(2.0, 1.0))


def test_fit_cli_parses_data_selection():
    import argparse

    from cpasjax.fit_cli import add_fit_parser, parse_t_range

    p = argparse.ArgumentParser()
    add_fit_parser(p)
    a = p.parse_args([str(FLIGHTS / "CDT39"), "--out", "o", "--stride", "2", "--t-range=-3,6"])
    assert a.stride == 2 and a.t_range == (-3.0, 6.0)
    for bad in ("3", "a,b", "2,1", "nan,1"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_t_range(bad)


# ---------------------------------------------------------------------------------------------
# readers and provenance
# ---------------------------------------------------------------------------------------------


def test_load_fit_reads_shipped_results():
    r = cj.load_fit(RESULTS / "CDT39.json", flight=FLIGHTS / "CDT39")
    doc = json.loads((RESULTS / "CDT39.json").read_text())
    assert r.test_id == "CDT39" and r.line == doc["line"] and r.effect is None
    for k in cj.PARAM_NAMES:
        assert getattr(r.params, k) == pytest.approx(doc["parameters"][k]["value"])
        assert r.sigma[k] == pytest.approx(doc["parameters"][k]["sigma"])
    df = r.to_dataframe()
    assert list(df.index[:9]) == list(cj.PARAM_NAMES)
    assert df.loc["cmq", "paper_name"] == "Mated_cmq"
    e = cj.load_fit(RESULTS / "CDT35_tipoff_moment.json")
    assert e.effect == "tipoff_moment" and e.effects is not None
    assert float(e.effects.tipoff_moment_lbf_ft) == pytest.approx(
        json.loads((RESULTS / "CDT35_tipoff_moment.json").read_text())["effect"]["parameters"][
            "tipoff_moment_lbf_ft"
        ]["value"]
    )
    assert "tipoff_moment_lbf_ft" in e.to_dataframe().index


def test_load_fit_names_a_bad_file(tmp_path):
    f = tmp_path / "fit.json"
    f.write_text('{"parameters": [1]}')
    with pytest.raises(cj.DataError, match="fit.json: parameters"):
        cj.load_fit(f)
    f.write_text('{"parameters": {"cmq": {"value": 99.0}}}')
    with pytest.raises(cj.DataError, match="cmq"):
        cj.load_fit(f)


def test_provenance_block():
    meta = FLIGHTS / "CDT39" / "meta.json"
    p = provenance.provenance(provenance.flight_inputs(FLIGHTS / "CDT39"), command=["x", "--a b"])
    assert p["format"] == provenance.PROVENANCE_FORMAT and p["cpasjax"] == cj.__version__
    assert p["command"] == "x '--a b'"
    assert set(p["inputs"]) == {"flight/meta.json", "flight/bet.csv"}
    import hashlib

    assert (
        p["inputs"]["flight/meta.json"]["sha256"] == hashlib.sha256(meta.read_bytes()).hexdigest()
    )
    assert p["versions"]["jax"] and p["versions"]["diffrax"] and p["created_utc"].endswith("+00:00")
    json.dumps(p)  # plain JSON


# ---------------------------------------------------------------------------------------------
# package data, intervals, defaults
# ---------------------------------------------------------------------------------------------


def test_shipped_flights_are_package_data(tmp_path, capsys):
    assert example_flights() == sorted(p.name for p in FLIGHTS.iterdir())
    assert (example_path("CDT310") / "loads.csv").is_file()
    dest = copy_example("CDT39", tmp_path / "mine")
    assert sorted(f.name for f in dest.iterdir()) == ["bet.csv", "meta.json"]
    assert (dest / "bet.csv").read_bytes() == (FLIGHTS / "CDT39" / "bet.csv").read_bytes()
    assert main(["example", "CDT39", str(dest)]) == 2  # not an empty folder
    assert "not an empty folder" in capsys.readouterr().err
    assert main(["example", "CDT99", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
    assert main(["example", "--list"]) == 0 and "CDT315" in capsys.readouterr().out


def test_wilson_interval():
    assert wilson_interval(0, 100) == (0.0, pytest.approx(0.0370, abs=1e-4))
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
    assert wilson_interval(7, 7)[1] == 1.0 and wilson_interval(3, 0) is None
    # coverage of the 95 % interval by simulation, near the edge where Wald fails
    rng = np.random.default_rng(0)
    n, p = 40, 0.05
    ks = rng.binomial(n, p, size=4000)
    cover = np.mean([lo <= p <= hi for lo, hi in (wilson_interval(int(k), n) for k in ks)])
    assert cover > 0.92


def test_one_line_default_everywhere(tmp_path):
    assert api.resolve_line("auto", "standard") == api.default_line("standard") == "lumped"
    assert api.resolve_line("auto", "backstop_reposition") == "lumped"
    assert api.resolve_line("massless") == "massless"
    with pytest.raises(ValueError, match="line model"):
        api.resolve_line("rigid")
    assert api.sim_options().line == "lumped"
    import argparse

    from cpasjax import close_loop_cli, mc_cli, sim_cli

    for add in (
        sim_cli.add_simulate_parser,
        mc_cli.add_montecarlo_parser,
        mc_cli.add_window_tune_parser,
        close_loop_cli.add_close_loop_parser,
    ):
        p = argparse.ArgumentParser()
        add(p)
        assert p.parse_args([str(FLIGHTS / "CDT39"), "--out", "o"]).line == "auto", add
    base = cj.nominal_params_for(FLIGHTS / "CDT35")
    pf = read_params_file(RESULTS / "CDT35_tipoff_moment.json", base, -2.4)
    assert pf.line == "lumped" and pf.effects is not None
    # a parameter file keeps the line model it was fitted with, whatever the default
    doc = json.loads((RESULTS / "CDT35_tipoff_moment.json").read_text())
    doc["line"] = "massless"
    (tmp_path / "massless.json").write_text(json.dumps(doc))
    pf = read_params_file(tmp_path / "massless.json", base, -2.4)
    assert pf.line == "massless" and pf.effects is not None


def test_every_help_has_an_example_and_exit_codes(capsys):
    from cpasjax.cli import SUBCOMMANDS

    for cmd in SUBCOMMANDS:
        with pytest.raises(SystemExit):
            from cpasjax.cli import build_parser

            build_parser().parse_args([cmd.name, "--help"])
        out = capsys.readouterr().out
        assert "example:" in out and "exit status" in out, cmd.name


def test_progress_on_stderr_results_on_stdout(capsys):
    from cpasjax import log

    try:
        log.configure(0)
        log.info("progress")
        log.debug("detail")
        print("result")
        out, err = capsys.readouterr()
        assert out == "result\n" and err == "progress\n"
        log.configure(-1)
        log.info("hidden")
        log.warning("warned")
        assert capsys.readouterr().err == "warned\n"
        log.configure(1)
        log.debug("detail")
        assert capsys.readouterr().err == "detail\n"
    finally:
        log.configure(0)
    assert main(["check", str(FLIGHTS / "CDT39"), "-q"]) == 0
    assert "OK" in capsys.readouterr().out


def test_progress_bar_draws_only_on_a_terminal():
    import io

    from cpasjax import log

    class Tty(io.StringIO):
        def isatty(self):
            return True

    log.configure(0)
    tty = Tty()
    with log.Progress(4, "[montecarlo] chunks", stream=tty) as bar:
        for _ in range(4):
            bar.update()
    frames = tty.getvalue().split("\r")
    assert frames[-1].startswith("[montecarlo] chunks [" + "#" * 24 + "] 4/4")
    assert "0/4" in frames[1] and "ETA ?" in frames[1] and tty.getvalue().endswith("\n")
    plain = io.StringIO()  # not a terminal: nothing drawn (the log lines carry the news)
    with log.Progress(4, "x", stream=plain) as bar:
        bar.update(4)
    assert plain.getvalue() == ""
    try:
        log.configure(-1)  # -q: no bar either
        quiet = Tty()
        with log.Progress(2, "x", stream=quiet) as bar:
            bar.update()
        assert quiet.getvalue() == ""
    finally:
        log.configure(0)


def test_lm_progress_bar_over_iterations(monkeypatch):
    """inference.minimize(bar=...): one frame per accepted step with the cost, closed by a
    newline; not drawn at -v (the per-iteration lines say the same)."""
    import io
    import sys

    import numpy as np

    from cpasjax import inference, log

    class Tty(io.StringIO):
        def isatty(self):
            return True

    class Ev:
        def __init__(self, z):
            self.e = np.array([z[0] - 1.0, 10.0 * (z[1] - z[0] ** 2)])
            self.jac = np.array([[1.0, 0.0], [-20.0 * z[0], 10.0]])

    def run():
        return inference.minimize(Ev, np.array([-1.2, 1.0]), np.ones(2), max_iter=50, bar="lm")

    tty = Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    log.configure(0)
    out = run()
    assert out.converged and np.allclose(out.z, 1.0, atol=1e-4)  # Rosenbrock's minimum
    frames = [f for f in tty.getvalue().split("\r") if f]
    assert len(frames) == out.iterations and tty.getvalue().endswith("\n")
    assert frames[-1].startswith("lm [") and f"{out.iterations}/50" in frames[-1]
    assert "cost " in frames[-1]
    try:
        log.configure(1)
        tty2 = Tty()
        monkeypatch.setattr(sys, "stderr", tty2)
        run()
        assert tty2.getvalue() == ""
    finally:
        log.configure(0)
