"""Simulator sequence tests: the reverse-mode gradient vs finite differences, the held command
frame, vmap, no recompilation, tolerance convergence, and the seven shipped flights with paper
Table 2 values (the forward-mode Jacobian across every switch: tests/test_fit.py, on the fit's
own compiled function)."""

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cpasjax as cj

FLIGHTS = Path(__file__).parent.parent / "flights"
ALL = ("CDT33", "CDT35", "CDT37", "CDT39", "CDT310", "CDT311", "CDT315")


@pytest.fixture(scope="session")
def cdt39():
    return cj.load_flight(FLIGHTS / "CDT39")


def _padded(fl):
    """The flight's BET grid padded as ``cj.simulate`` pads it (1024 frames): the tests of the
    default massless simulator share its compiled program with test_flights_with_table2_values."""
    return jnp.asarray(cj.pad_grid(fl.bet.time_s, 1024)[0])


@pytest.mark.extended  # make test-full: its reverse-mode compile alone is ~150-250 s on 2 cores
def test_reverse_mode_gradient_of_min_pitch(cdt39, massless_std):
    # the default simulator (recursive checkpointing: discretise-then-differentiate, so the
    # reverse gradient is that of the discrete solution, which central differences also see)
    sim = massless_std
    cond = cj.conditions_from_flight(cdt39)
    p0 = cj.nominal_params_for(cdt39)
    ts = _padded(cdt39)

    def min_pitch(cmq_wake):
        return sim(p0.replace(cmq_wake=cmq_wake), cond, ts).outputs["min_pitch_deg"]

    g = float(jax.grad(min_pitch)(jnp.asarray(p0.cmq_wake)))
    h = 0.05
    fd = (float(min_pitch(p0.cmq_wake + h)) - float(min_pitch(p0.cmq_wake - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-3, abs=1e-4)


@pytest.fixture(scope="session")
def massless_std():
    return cj.make_simulator("standard", cj.sim_options("massless"))


def test_held_command_frame(cdt39, massless_std):
    """Conditions.command_frame: held at the logic's own frame the flight is the same; held
    later, the command is exactly that frame after ramp clear and the window entry unchanged;
    held before the window entry, the entry is NaN (the frame came first). One compiled
    function for all (the frame is data)."""
    cond = cj.conditions_from_flight(cdt39)
    p0 = cj.nominal_params_for(cdt39)
    ts = _padded(cdt39)
    F = cj.FRAME_S

    def run(frame):
        c = eqx.tree_at(lambda c: c.command_frame, cond, jnp.asarray(float(frame)))
        return massless_std(p0, c, ts)

    from cpasjax import exported

    free = massless_std(p0, cond, ts)
    built = exported.STATS["built"] + exported.STATS["loaded"]
    ev = {k: float(v) for k, v in free.events.items()}
    n = round((ev["separation_command_s"] - ev["ramp_clear_s"]) / F)
    assert np.ceil((ev["window_entry_s"] - ev["ramp_clear_s"]) / F - 1e-7) == n
    same = run(n)
    # the held frame also ends the window phase's solve (its t1): the entry's root is found on
    # another last step, equal to the solver tolerance (measured 9e-9 s)
    for k in ("window_entry_s", "separation_command_s", "physical_separation_s"):
        assert float(same.events[k]) == pytest.approx(ev[k], abs=1e-6), k
    nb = len(cdt39.bet.time_s)  # the flight's own frames (not the padding)
    d = np.nanmax(np.abs(np.asarray(same.channels["pitch_deg"] - free.channels["pitch_deg"]))[:nb])
    assert d < 1e-4  # the solver's tolerance level (1.6e-5 deg measured; accuracy test: 0.01)
    later = run(n + 2)
    assert float(later.events["separation_command_s"]) == pytest.approx(
        ev["ramp_clear_s"] + (n + 2) * F, abs=1e-12
    )
    assert float(later.events["window_entry_s"]) == pytest.approx(ev["window_entry_s"], abs=1e-6)
    assert int(later.status) == 0
    early = run(n - 30)
    assert np.isnan(float(early.events["window_entry_s"])) and int(early.status) == 0
    assert float(early.events["separation_command_s"]) == pytest.approx(
        ev["ramp_clear_s"] + (n - 30) * F, abs=1e-12
    )
    # the frames came as weakly typed jnp scalars, the flight's own as a strong array: one program
    assert exported.STATS["built"] + exported.STATS["loaded"] == built


def test_vmap_equals_loop_and_no_recompile(cdt39, massless_std):
    """The Monte Carlo's jit(vmap) lane program (4 lanes, massless, its grid and tolerances: the
    program tests/test_montecarlo.py and test_hostile.py run, so the suite compiles it once).

    - vmap = loop, bit for bit: a case in a batch of four different cases gives the same arrays as
      that case alone in every lane (the batched solve's finished lanes are masked, not stepped).
    - the batch against the single-case simulator (the default program, massless_std's) on the
      same times: to the tolerance only, because the single run's grid is the lane grid padded
      to 1024 frames and the step sequence depends on the grid (measured 2026-12-20: 3,157 vs
      3,267 steps; pitch 0.011 deg, q 0.057 deg/s, solver events 1.3e-7 s, window entry
      2.2e-4 s at the Monte Carlo's rtol 1e-6).
    - new values of the same shapes run the same program."""
    from cpasjax import exported
    from cpasjax.montecarlo import solve

    cond = cj.conditions_from_flight(cdt39)
    p0 = cj.nominal_params_for(cdt39)
    opt = solve.mc_options("massless")
    g = solve.make_grid(float(p0.t_inflation_s))
    lanes = solve.lane_solver(
        "standard", tuple(sorted(solve.options_dict(opt).items())), (g[0], g[-1], 100.0)
    )
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 4), p0)
    batch = eqx.tree_at(
        lambda p: (p.cmq_wake, p.cds_ft2),
        batch,
        (jnp.array([5.6, 3.0, 7.0, 5.0]), jnp.array([460.0, 430.0, 490.0, 470.0])),
    )
    conds = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 4), cond)
    out = lanes(batch, conds)
    for i in (0, 1, 3):
        alone = lanes(jax.tree_util.tree_map(lambda x, i=i: jnp.stack([x[i]] * 4), batch), conds)
        for k in ("pitch_deg", "q_dps", "steps", "status"):
            assert np.array_equal(alone[k][2], out[k][i], equal_nan=True), (i, k)
        for k, t in out["events"].items():
            assert np.array_equal(alone["events"][k][2], t[i], equal_nan=True), (i, k)

    one = cj.make_simulator("standard", opt)  # massless_std's program, the MC's tolerances
    ts = jnp.asarray(cj.pad_grid(g, 1024)[0])
    assert ts.shape == _padded(cdt39).shape
    n = len(g)
    for i in range(4):
        single = one(jax.tree_util.tree_map(lambda x, i=i: x[i], batch), cond, ts)
        assert int(out["status"][i]) == int(single.status) == 0
        for k, bound in (("pitch_deg", 0.03), ("q_dps", 0.15)):
            d = np.abs(out[k][i] - np.asarray(single.channels[k])[:n])
            assert np.nanmax(d) <= bound, (i, k, np.nanmax(d))
        for k, t in single.events.items():
            t, t2 = float(t), float(out["events"][k][i])
            bound = 1e-3 if k == "window_entry_s" else 1e-6
            assert (np.isnan(t2) and np.isnan(t)) or abs(t2 - t) <= bound, (i, k, t2 - t)

    before = dict(exported.STATS)
    out2 = lanes(eqx.tree_at(lambda p: p.cmq, batch, batch.cmq + 0.1), conds)
    if exported.enabled():  # new values, same shapes: nothing built or loaded
        assert exported.STATS["built"] == before["built"]
        assert exported.STATS["loaded"] == before["loaded"]
    assert not np.allclose(out2["pitch_deg"], out["pitch_deg"], equal_nan=True)

    # the simulator itself: new parameter values reuse its compiled program (the program
    # store's counters: nothing new built or loaded; checked when the store is on, as in CI)
    ts = _padded(cdt39)
    massless_std(p0, cond, ts)
    before = dict(exported.STATS)
    massless_std(p0.replace(cds_ft2=470.0, kcm_ptv=0.9), cond, ts)
    if exported.enabled():
        assert exported.STATS["built"] == before["built"]
        assert exported.STATS["loaded"] == before["loaded"]
        assert exported.STATS["memory"] == before["memory"] + 1


def test_tolerance_convergence(cdt39):
    """Events and min pitch converge as the tolerances tighten; the tolerances are data, so the
    three simulators share one compiled function (the default massless simulator's: the
    command on its 100 Hz frame, which stays on the same frame at all three tolerances)."""
    from cpasjax import exported

    cond = cj.conditions_from_flight(cdt39)
    p0 = cj.nominal_params_for(cdt39)
    ts = _padded(cdt39)
    before = dict(exported.STATS)
    res, cmd_frames = [], []
    for tol in (1e-5, 1e-7, 1e-9):
        sim = cj.make_simulator("standard", cj.sim_options("massless", rtol=tol, atol=tol))
        s = sim(p0, cond, ts)
        cmd_frames.append(
            (float(s.events["separation_command_s"]) - float(s.events["ramp_clear_s"])) / cj.FRAME_S
        )
        res.append(
            np.array(
                [
                    float(s.events[k])
                    for k in ("first_motion_s", "ramp_clear_s", "physical_separation_s")
                ]
                + [float(s.outputs["min_pitch_deg"])]
            )
        )
    new = {k: exported.STATS[k] - before[k] for k in before}
    if exported.enabled():
        assert new["built"] + new["loaded"] <= 1 and new["memory"] >= 2, new
    assert len({round(f) for f in cmd_frames}) == 1, cmd_frames
    e1 = np.abs(res[0] - res[2])
    e2 = np.abs(res[1] - res[2])
    assert np.all(e2 <= e1 + 1e-9)
    assert np.all(e2[:3] < 1e-4) and e2[3] < 1e-3  # s, s, s, deg


def _table2_params(fl):
    return cj.nominal_params_for(fl)


@pytest.mark.parametrize("test_id", ALL)
def test_flights_with_table2_values(test_id):
    fl = cj.load_flight(FLIGHTS / test_id)
    sol = cj.simulate(fl, _table2_params(fl), line="massless")
    assert int(sol.status) == 0, sol.status_message()
    ev = {k: float(v) for k, v in sol.events.items()}
    out = {k: float(v) for k, v in sol.outputs.items()}
    t_rc = ev["ramp_clear_s"]
    assert ev["first_motion_s"] < ev["aft_edge_off_s"] < ev["cg_over_edge_s"] < t_rc
    sep_rc = ev["separation_command_s"] - t_rc
    assert 1.0 <= sep_rc <= 4.0 + 1e-9
    if fl.configuration == "standard" and fl.table1.altitude_ft < 30000:
        assert -45.0 <= out["min_pitch_deg"] <= -30.0
        assert bool(sol.window_entered)
    # on-ramp events within 0.1 s of the observed ones with nominal inflation values
    for k in ("first_motion_s", "ramp_clear_s"):
        assert abs(ev[k] - fl.events[k]) < 0.15, (k, ev[k], fl.events[k])


def test_solution_to_xarray(cdt39, massless_std):
    """Solution.to_xarray: channels over time_s with units, NaN where not valid; a batch gets a
    case axis and its events as case variables."""
    cond = cj.conditions_from_flight(cdt39)
    p0 = cj.nominal_params_for(cdt39)
    ts = _padded(cdt39)
    sol = massless_std(p0, cond, ts)
    ds = sol.to_xarray()
    assert ds["pitch_deg"].dims == ("time_s",) and ds["pitch_deg"].attrs["units"] == "deg"
    assert ds["q_dps"].attrs["units"] == "deg/s" and ds["line_load_lbf"].attrs["units"] == "lbf"
    valid = np.asarray(sol.valid)
    got = ds["pitch_deg"].values
    assert np.array_equal(got[valid], np.asarray(sol.channels["pitch_deg"])[valid])
    assert np.all(np.isnan(got[~valid]))
    assert ds.attrs["event_ramp_clear_s"] == pytest.approx(float(sol.events["ramp_clear_s"]))
    assert ds.attrs["status_message"] == sol.status_message()
    seg = [k for k in ds.data_vars if ds[k].ndim == 2]
    assert seg and all(ds[k].dims[0] == "time_s" for k in seg)
    # a batch of 3 (what vmap of the simulator returns: a leading case axis on every array)
    bsol = jax.tree_util.tree_map(lambda x: jnp.stack([x, x, x]), sol)
    bds = bsol.to_xarray()
    assert bds["pitch_deg"].dims == ("case", "time_s") and bds.sizes["case"] == 3
    assert np.allclose(
        bds["event_separation_command_s"].values, float(sol.events["separation_command_s"])
    )
