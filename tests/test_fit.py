"""Reconstruction fit (cpasjax.fit, cpasjax.fit_cli): recovery, covariance, failures, CLI schema.

Every test uses the massless line on CDT39's grid with the same FitOptions, so the whole module
shares ONE compiled residual + Jacobian function (checked with fit.trace_count()).
"""

from __future__ import annotations

import argparse
import collections
import csv
import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import TRUTH

import cpasjax as cj
from cpasjax import fit, fit_cli
from cpasjax.io.atomic import json_safe

FLIGHTS = Path(__file__).parent.parent / "flights"
#: model_form off: the model-form term is checked by test_model_form_shift_is_the_refit_difference
#: and by fits/coverage.py; here it would only add compiles.
OPT = fit.FitOptions(line="massless", verbose=False, model_form=False)
#: Recovery tolerance: |fit - truth| <= REL_TOL x max(|truth|, 5 % of the bound range)
#: (and <= 3 sigma); t_inflation (a time) within T_TOL_S.
REL_TOL = 0.05
T_TOL_S = 0.02


@pytest.fixture(scope="module")
def base():
    flight = cj.load_flight(FLIGHTS / "CDT39")
    target = fit.target_from_flight(flight)
    problem = fit.make_problem(target, OPT)
    return flight, target, problem


@pytest.fixture(scope="module")
def truth(base):
    _, target, _ = base
    return target.nominal.replace(**TRUTH)


@pytest.fixture(scope="module")
def clean_synthetic(base, truth):
    """Noise-free synthetic CDT39 from cpasjax's own simulator at TRUTH."""
    _, target, problem = base
    return fit.synthetic_target(target, truth, noise=False, problem=problem)


def _tolerance(name: str, value: float, bounds: dict) -> float:
    if name == "t_inflation_s":
        return T_TOL_S
    lo, hi = bounds[name]
    return REL_TOL * max(abs(value), 0.05 * (hi - lo))


# ---------------------------------------------------------------------------------------------
# pure pieces (no simulation)
# ---------------------------------------------------------------------------------------------


def test_reparametrisation_roundtrip_and_bounds() -> None:
    b = fit.default_bounds(-2.446)
    d = b.as_dict()
    assert d["t_inflation_s"] == pytest.approx((-2.946, -1.946))
    assert d["cds_ft2"] == (200.0, 800.0) and d["ck"] == (1.0, 2.0)
    x = np.array([460.0, 4.5, 1.2, 1.2, -2.446, 5.6, 0.5, 1000.0, 1.0])
    u = fit.to_unconstrained(x, b)
    assert np.allclose(np.asarray(fit.to_physical(u, b)), x, rtol=1e-12)
    # any u maps inside the bounds; values at a bound are pulled inside, not to +-inf
    lo, hi = np.asarray(b.lo), np.asarray(b.hi)
    for big in (-50.0, 50.0):
        xb = np.asarray(fit.to_physical(np.full(9, big), b))
        assert np.all(xb >= lo) and np.all(xb <= hi)
    assert np.all(np.isfinite(fit.to_unconstrained(lo, b)))
    # chain rule factor of the reparametrisation against finite differences
    h = 1e-6
    fd = (np.asarray(fit.to_physical(u + h, b)) - np.asarray(fit.to_physical(u - h, b))) / (2 * h)
    assert np.allclose(fit.dphysical_du(u, b), fd, rtol=1e-6)


def test_parameter_table_is_the_one_source() -> None:
    """cj.PARAM_SPECS: the parameter vector's order is Params' fields, every table derives from
    it, every flight's nominal (Table 2 aero) lies inside the bounds, and every Table 2 key is in
    the reference file."""
    import dataclasses

    specs = cj.PARAM_SPECS
    assert tuple(s.name for s in specs) == cj.PARAM_NAMES
    assert tuple(f.name for f in dataclasses.fields(cj.Params)) == cj.PARAM_NAMES
    assert {k: s.unit for k, s in zip(cj.PARAM_NAMES, specs, strict=True)} == cj.PARAM_UNITS
    assert fit.BOUNDS == {s.name: s.bounds for s in specs}
    assert fit.PAPER_NAMES["wake_distance_in"] == "D" and fit.START_AERO_KEYS is cj.TABLE2_KEYS
    for s in specs:
        lo, hi = s.bounds
        assert lo < hi and 0 < s.scale < hi - lo and s.description, s.name
    tests = cj.reference()["tests"]
    assert set(cj.TABLE2_KEYS) == {"cmq_wake", "cmq", "wake_distance_in", "kcm_ptv"}
    for test_id in tests:
        fl = cj.load_flight(FLIGHTS / test_id)
        b = fit.default_bounds(fl.events["bag_strip_s"]).as_dict()
        nom = cj.nominal_params_for(fl).to_dict()
        for k, key in cj.TABLE2_KEYS.items():
            assert nom[k] == tests[test_id][key]
        for k, v in nom.items():
            assert b[k][0] < v < b[k][1], (test_id, k, v)
    assert fit_cli.table2_reference("CDT39")["kcm_ptv"] == tests["CDT39"]["table2_kcm_ptv_nd"]


def test_json_safe_is_strict_json(tmp_path: Path) -> None:
    """The one output sanitiser: NaN/inf -> null, numpy scalars and arrays -> Python, written
    atomically as strict JSON."""
    from cpasjax.io.atomic import atomic_write_json

    doc = {
        "a": np.float64("nan"),
        "b": [np.inf, 1.5, np.int64(3), np.bool_(True)],
        2: (np.array([1.0, np.nan]),),
    }
    assert json_safe(doc) == {"a": None, "b": [None, 1.5, 3, True], "2": [[1.0, None]]}
    atomic_write_json(tmp_path / "x.json", doc)
    assert json.loads((tmp_path / "x.json").read_text())["b"] == [None, 1.5, 3, True]
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_stage_weights_fixed_size_and_zero_where_missing(base) -> None:
    _, target, _ = base
    n = len(fit.CHANNELS) * fit.N_FRAMES_PAD + len(fit.EVENTS)
    for weighting in ("ramp", "pitch", "joint"):
        w = fit.stage_weights(target, weighting)
        assert w.shape == (n,)
        frames = w[: -len(fit.EVENTS)].reshape(len(fit.CHANNELS), -1)
        assert np.all(frames[~target.present] == 0.0)
    joint = fit.stage_weights(target, "joint")[: -len(fit.EVENTS)].reshape(len(fit.CHANNELS), -1)
    ip, iax = fit.CHANNELS.index("pitch_deg"), fit.CHANNELS.index("ax_g")
    # pitch is the primary objective after ramp clear
    after = target.present[ip] & (target.t_s > 0.5) & (target.t_s < 2.0)
    assert np.all(joint[ip][after] >= joint[iax][after])
    with pytest.raises(ValueError):
        fit.stage_weights(target, "nonsense")


def _toy_fun(A, b, status=0, scale=1.0):
    """Linear toy residual e(u) = A u - b as an Evaluation (no simulation)."""

    def fun(u):
        return fit.Evaluation(
            e=A @ u - b,
            jac=A * scale,
            channels=np.zeros((len(fit.CHANNELS), 1)),
            valid=np.ones(1, dtype=bool),
            events=np.zeros(len(fit.EVENTS)),
            status=status,
            steps=0,
        )

    return fun


def test_lm_stop_at_a_branch_boundary_is_named() -> None:
    """A piecewise-smooth cost (the command on its 100 Hz frame): started on a boundary whose
    next piece costs more, no step can lower the cost; minimize(branch=...) names that stop
    "branch boundary", and without ``branch`` it stays "no decrease"."""
    from types import SimpleNamespace

    from cpasjax import inference

    def fun(z):
        piece = int(z[0] > 0.0)
        return SimpleNamespace(
            e=np.array([z[0] - 1.0 + 10.0 * piece]), jac=np.array([[1.0]]), piece=piece
        )

    out = inference.minimize(fun, np.zeros(1), np.ones(1), branch=lambda ev: ev.piece)
    assert not out.converged and out.stopped_by == "branch boundary", out.message
    assert "another branch" in out.message and out.z[0] == 0.0
    out = inference.minimize(fun, np.zeros(1), np.ones(1))
    assert not out.converged and out.stopped_by == "no decrease", out.message
    # a smooth cost never reports a boundary
    out = inference.minimize(
        lambda z: SimpleNamespace(e=z - 1.0, jac=np.eye(1), piece=0),
        np.zeros(1),
        np.ones(1),
        branch=lambda ev: ev.piece,
    )
    assert out.converged and out.stopped_by == "criteria"


def test_convergence_criteria_ignore_vanishing_columns() -> None:
    """A column that vanishes (an effect's centre time while its amplitude is zero) has no step:
    the criteria are those of the other columns. Beside a near-collinear pair, the pseudo-inverse's
    rounding once gave it 1e284 sigma (measured on the nested fit of the suite's tip-off flight:
    1.1e290), so a start there could never be called converged."""
    from cpasjax.inference.lm import criteria

    rng = np.random.default_rng(0)
    for _ in range(3):
        J = rng.standard_normal((300, 8))
        r = rng.standard_normal(300)
        J[:, 5] = J[:, 4] * (1 + 1e-13) + 1e-14 * rng.standard_normal(300)
        J[:, [2, 6]] = 0.0
        got = criteria(J, r, 300)
        want = criteria(np.delete(J, [2, 6], axis=1), r, 298)  # same s^2 (n - 8 dof)
        for k in ("scaled_gradient", "gn_step_sigma"):
            assert got[k] == pytest.approx(want[k], rel=1e-9), k
        assert got["gn_step_sigma"] < 10.0
    assert criteria(np.zeros((10, 2)), np.ones(10), 10) == {
        "scaled_gradient": 0.0,
        "gn_step_sigma": 0.0,
    }


def test_levenberg_marquardt_toy_problem_and_failure_reasons() -> None:
    rng = np.random.default_rng(0)
    A = rng.standard_normal((40, 9))
    b = rng.standard_normal(40)
    w = np.ones(40)
    free = np.zeros(9, dtype=bool)
    free[[0, 3, 5]] = True
    opt = fit.FitOptions(verbose=False, lambda0=1e-3)
    u, ev, st = fit.levenberg_marquardt(_toy_fun(A, b), np.zeros(9), free, w, opt)
    assert st.converged and st.stopped_by == "criteria", st.message
    assert st.gn_step_sigma <= opt.step_sigma and st.scaled_gradient <= opt.gradient_sigma
    # "converged" means within step_sigma white sigmas of the least-squares solution
    Af = A[:, free]
    x_ls = np.linalg.lstsq(Af, b, rcond=None)[0]
    r = Af @ x_ls - b
    sig = np.sqrt(float(r @ r) / (40 - 3) * np.diag(np.linalg.inv(Af.T @ Af)))
    assert np.all(np.abs(u[free] - x_ls) <= opt.step_sigma * sig) and np.all(u[~free] == 0.0)
    # a tighter criterion goes on to the exact solution
    tight = fit.FitOptions(verbose=False, lambda0=1e-3, step_sigma=1e-6, gradient_sigma=1e-6)
    u, _, st = fit.levenberg_marquardt(_toy_fun(A, b), np.zeros(9), free, w, tight)
    assert st.converged and np.allclose(u[free], x_ls, atol=1e-6), st.message
    # a small cost gain alone is not convergence: a strict stage stalls, says so and fails
    slow = fit.FitOptions(verbose=False, lambda0=1e6, ftol=0.5, stall_iters=2)
    _, _, st = fit.levenberg_marquardt(_toy_fun(A, b), np.zeros(9), free, w, slow)
    assert not st.converged and st.stopped_by == "stall" and "Gauss-Newton step" in st.message
    # ... while a preparatory (non-strict) stage stops there as a start point
    _, _, st = fit.levenberg_marquardt(_toy_fun(A, b), np.zeros(9), free, w, slow, strict=False)
    assert st.converged and st.stopped_by == "stall"
    # failures say why
    _, _, st = fit.levenberg_marquardt(
        _toy_fun(A, b), np.zeros(9), free, w, fit.FitOptions(verbose=False, max_iter=0)
    )
    assert not st.converged and "max iterations" in st.message
    _, _, st = fit.levenberg_marquardt(_toy_fun(A, b, status=3), np.zeros(9), free, w, opt)
    assert not st.converged and cj.STATUS[3] in st.message
    _, _, st = fit.levenberg_marquardt(_toy_fun(A, b * np.nan), np.zeros(9), free, w, opt)
    assert not st.converged and "non-finite" in st.message
    _, _, st = fit.levenberg_marquardt(_toy_fun(A, b, scale=1e12), np.zeros(9), free, w, opt)
    assert not st.converged and "Jacobian blow-up" in st.message


def test_start_search_candidates_and_choice(base) -> None:
    """The start candidates: the base and each distinct Table 2 aero row (only free parameters
    moved, inside the bounds); the search takes the cheapest, a failed (infinite) cost last."""
    _, target, _ = base
    nominal = target.nominal
    rows = {
        tuple(float(t[k]) for k in fit.START_AERO_KEYS.values())
        for t in cj.reference()["tests"].values()
    }
    cands = fit.start_candidates(nominal, target.bounds)
    assert cands[0] == ("base", nominal)
    aero = [tuple(float(getattr(p, k)) for k in fit.START_AERO_KEYS) for _, p in cands]
    assert len(set(aero)) == len(aero)  # no duplicate start
    assert set(aero) <= rows | {aero[0]} and len(aero) >= len(rows)  # every row (base is one)
    lo, hi = np.asarray(target.bounds.lo), np.asarray(target.bounds.hi)
    for _, p in cands:
        x = fit.params_to_vector(p)
        assert np.all((x > lo) & (x < hi))
        for k in cj.PARAM_NAMES:  # inflation values are the base's
            if k not in fit.START_AERO_KEYS:
                assert float(getattr(p, k)) == float(getattr(nominal, k))
    only = fit.start_candidates(nominal, target.bounds, free=("kcm_ptv", "cds_ft2"))
    for _, p in only:
        for k in ("cmq_wake", "cmq", "wake_distance_in"):
            assert float(getattr(p, k)) == float(getattr(nominal, k))
    assert len(only) == len(
        {float(t["table2_kcm_ptv_nd"]) for t in cj.reference()["tests"].values()}
        | {float(nominal.kcm_ptv)}
    )
    assert fit.start_candidates(nominal, target.bounds, free=("cds_ft2",)) == [("base", nominal)]
    # the cheapest: distance to one row's aero; a candidate whose simulation fails ranks last
    goal = np.array(aero[2])

    def cost_of(p):
        a = np.array([float(getattr(p, k)) for k in fit.START_AERO_KEYS])
        return (
            np.inf
            if np.allclose(a, aero[1])
            else float(np.sum(((a - goal) / (1 + abs(goal))) ** 2))
        )

    srch = fit.search_start(cost_of, nominal, target.bounds)
    assert srch.chosen == 2 and srch.labels[2] == cands[2][0]
    assert srch.costs[1] == np.inf
    doc = srch.to_dict()
    assert doc["chosen"] == cands[2][0] and len(doc["candidates"]) == len(cands)
    json.dumps(doc, allow_nan=False)


def test_profile_direction_of_a_linear_model_is_the_white_parabola() -> None:
    """On a linear least-squares problem with white residuals the re-evaluated cost along the
    worst direction is exactly 0.5 (alpha sigma_h / sigma_w)^2 s^2, and with the white
    covariance as the 'honest' one sigma_h = sigma_w (checks the direction/scale mapping)."""
    from cpasjax.inference import uncertainty

    rng = np.random.default_rng(3)
    n, names = 200, ["a", "b", "c"]
    X = rng.standard_normal((n, 3)) * np.array([1.0, 30.0, 0.01])
    X[:, 2] += 0.002 * X[:, 1]  # a correlated pair: the worst direction mixes b and c
    y = X @ np.array([1.0, 2.0, 3.0]) + rng.standard_normal(n)
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    e = X @ beta - y
    s2 = float(e @ e) / (n - 3)
    cov = s2 * np.linalg.inv(X.T @ X)
    sig = np.sqrt(np.diag(cov))
    corr = cov / np.outer(sig, sig)
    ident = uncertainty.identifiability(X, names)

    def cost_at(dx):
        r = X @ (beta + np.array([dx[k] for k in names])) - y
        return 0.5 * float(r @ r)

    prof = fit.profile_direction(
        ident,
        dict(zip(names, sig, strict=True)),
        names,
        corr,
        X,
        s2,
        cost_at(dict.fromkeys(names, 0.0)),
        cost_at,
    )
    assert prof["honest_over_white"] == pytest.approx(1.0, rel=1e-9)
    assert set(prof["combination"]) >= {"b", "c"}
    for p in prof["points"]:
        assert p["delta_cost_s2"] == pytest.approx(0.5 * p["alpha_sigma"] ** 2, rel=1e-8)
        assert p["quadratic_white_s2"] == pytest.approx(0.5 * p["alpha_sigma"] ** 2, rel=1e-9)


def test_model_form_shift_is_the_refit_difference() -> None:
    """A model-form alternative that changes the residual by de at fixed parameters moves a
    linear least-squares estimate by exactly consider_shift(J, de): the refit with the
    alternative model minus the fit with the model."""
    rng = np.random.default_rng(5)
    X = rng.standard_normal((120, 4))
    y = X @ np.array([1.0, -2.0, 0.5, 3.0]) + 0.1 * rng.standard_normal(120)
    de = 0.3 * np.sin(np.linspace(0, 6, 120)) + 0.2 * X[:, 2]  # what the alternative model adds
    b0 = np.linalg.lstsq(X, y, rcond=None)[0]
    b1 = np.linalg.lstsq(X, y - de, rcond=None)[0]  # residual X b + de - y
    np.testing.assert_allclose(fit.consider_shift(X, de), b1 - b0, rtol=1e-10, atol=1e-12)
    # model_form_terms / with_model_form: a central pair (its half difference is 1 sigma) and a
    # one-sided alternative (its difference is 1 sigma); the total sigma is the data sigma and
    # the shifts added in quadrature
    r0 = X @ b0 - y
    alts = {0.5: r0 - 0.5 * de, 2.0: r0 + 0.5 * de, "one": r0 + 0.1 * X[:, 0]}
    forms = (
        fit.ModelForm("pair", "central pair", ({"k": 0.5}, {"k": 2.0})),
        fit.ModelForm("one", "one-sided", ({"k": "one"},), "one_sided"),
    )
    names = ["a", "b", "c", "d"]
    mf = fit.model_form_terms(
        lambda alt: alts[alt["k"]], r0, X, np.ones(120), np.ones(4), names, forms
    )
    shift_pair = fit.consider_shift(X, 0.5 * (alts[2.0] - alts[0.5]))
    shift_one = fit.consider_shift(X, alts["one"] - r0)
    for k, j in zip(names, range(4), strict=True):
        assert mf["terms"]["pair"]["shift_at_1_sigma"][k] == pytest.approx(shift_pair[j])
        assert mf["terms"]["one"]["shift_at_1_sigma"][k] == pytest.approx(shift_one[j])
    data_sigma = {k: 0.01 * (j + 1) for j, k in enumerate(names)}
    cov = {
        "names": names,
        "cov": np.diag([v**2 for v in data_sigma.values()]),
        "sigma": data_sigma,
        "method": "data",
    }
    tot = fit.with_model_form(cov, mf)
    for j, k in enumerate(names):
        want = np.sqrt(data_sigma[k] ** 2 + shift_pair[j] ** 2 + shift_one[j] ** 2)
        assert tot["sigma"][k] == pytest.approx(want, rel=1e-12)
        assert tot["sigma_output_error"][k] == data_sigma[k]
    assert "pair, one" in tot["method"]
    # the terms a fit carries: contact constants and the line (massless: the declared lumped line)
    assert [f.name for f in fit.model_forms_for("massless")] == [
        "contact_stiffness",
        "contact_damping",
        "line_model",
    ]
    assert [f.name for f in fit.model_forms_for("lumped")] == [
        "contact_stiffness",
        "contact_damping",
        "line_discretisation",
    ]


# ---------------------------------------------------------------------------------------------
# residual, Jacobian, single compile
# ---------------------------------------------------------------------------------------------


def test_residual_fixed_size_masked_and_finite(base) -> None:
    _, target, problem = base
    u0 = fit.to_unconstrained(fit.params_to_vector(target.nominal), target.bounds)
    ev = fit.evaluate(problem, u0)
    traces = fit.trace_count()
    n = len(fit.CHANNELS) * fit.N_FRAMES_PAD + len(fit.EVENTS)
    assert ev.e.shape == (n,) and ev.jac.shape == (n, len(cj.PARAM_NAMES))
    assert int(ev.status) == 0 and ev.finite()
    frames = ev.e[: -len(fit.EVENTS)].reshape(len(fit.CHANNELS), -1)
    assert np.all(frames[~target.present] == 0.0)
    # every parameter moves the residual
    assert np.all(np.linalg.norm(ev.jac, axis=0) > 0.0)
    ev2 = fit.evaluate(problem, u0 + 0.01)
    assert fit.trace_count() == traces  # same compiled function at another point
    assert not np.allclose(ev2.e, ev.e)
    # a model-form alternative with the same state layout (contact stiffness x2) runs on the same
    # compiled function and changes the residual
    e_alt = fit._variant_residual(problem, {"contact_stiffness_factor": 2.0}, u0)
    assert fit.trace_count() == traces
    assert np.all(np.isfinite(e_alt)) and not np.allclose(e_alt, ev.e)


def test_jacobian_matches_finite_differences_across_events(base) -> None:
    """The fit's forward-mode Jacobian (its own compiled function: the separation command on its
    100 Hz frame, derivative with the frame held, SimOptions.command_derivative="frame") against
    central differences of its residual, for every parameter: pitch and pitch rate on the ramp,
    in free flight and after separation, and the event times across lock release, aft edge off,
    ramp clear, the separation command and physical separation. Steps small enough that the
    command stays on its frame (halved until it does)."""
    _, target, problem = base
    u0 = fit.to_unconstrained(fit.params_to_vector(target.nominal), target.bounds)
    ev = fit.evaluate(problem, u0)
    assert int(ev.status) == 0 and ev.finite()
    n_frames = fit.N_FRAMES_PAD
    t = np.asarray(target.t_s)
    sim_ev = dict(zip(fit.EVENTS, np.asarray(ev.events, dtype=float), strict=True))
    fm, rc = sim_ev["first_motion_s"], sim_ev["ramp_clear_s"]
    sep = sim_ev["physical_separation_s"]

    def frame_rows(times):
        rows = []
        for c in ("pitch_deg", "q_dps"):
            for tt in times:
                k = int(np.argmin(np.abs(t - tt)))
                assert target.present[fit.CHANNELS.index(c), k], (c, tt)
                rows.append(fit.CHANNELS.index(c) * n_frames + k)
        return rows

    pre = frame_rows([0.5 * (fm + rc), rc + 0.5, sep - 0.3])  # ramp, free flight, window
    post = frame_rows([sep + 0.2, sep + 0.6])
    ev_names = [
        k
        for k in (
            "first_motion_s",
            "aft_edge_off_s",
            "ramp_clear_s",
            "separation_command_s",
            "physical_separation_s",
        )
        if target.event_present[fit.EVENTS.index(k)]
    ]
    assert {"first_motion_s", "ramp_clear_s", "separation_command_s"} <= set(ev_names)
    ev_rows = [len(fit.CHANNELS) * n_frames + fit.EVENTS.index(k) for k in ev_names]
    smooth = pre + ev_rows
    # physical steps as in the simulator's own sensitivity checks, in the fit's coordinates
    steps_phys = np.array([1.0, 0.02, 0.01, 0.005, 0.002, 0.05, 0.05, 5.0, 0.005])
    h_u = steps_phys / fit.dphysical_du(u0, target.bounds)
    cmd_frame = round(float(ev.frames[0]))
    for i, name in enumerate(cj.PARAM_NAMES):
        e = np.zeros(9)
        for _ in range(6):
            e[i] = h_u[i]
            hi, lo = fit.evaluate(problem, u0 + e), fit.evaluate(problem, u0 - e)
            if round(float(hi.frames[0])) == cmd_frame == round(float(lo.frames[0])):
                break
            h_u[i] *= 0.5
        else:
            raise AssertionError(f"{name}: the command frame flips at every step tried")
        fd = (hi.e - lo.e) / (2 * h_u[i])
        jac = ev.jac[:, i]
        # ramp, free flight, events: 1e-3 relative with a floor of 1e-2 x the largest sensitivity
        # (the forward tangents through the tip-off are not error-controlled by the solver)
        floor = 1e-2 * np.max(np.abs(fd[smooth])) + 1e-9
        err = np.abs(jac[smooth] - fd[smooth])
        assert np.all(err <= 1e-3 * np.abs(fd[smooth]) + floor), (name, jac[smooth], fd[smooth])
        # after separation: 20 % of the largest sensitivity (measured for CdS 0.7-15 %; left
        # open in docs/performance.md)
        floor = 0.2 * np.max(np.abs(fd[post])) + 1e-9
        assert np.all(np.abs(jac[post] - fd[post]) <= floor), (name, jac[post], fd[post])
    # the switches move with the parameters, and the held command moves with ramp clear
    inv = dict(zip(fit.EVENTS, np.asarray(problem.event_inv_sigma), strict=True))
    d_dt = {k: ev.jac[r] / inv[k] for k, r in zip(ev_names, ev_rows, strict=True)}
    assert abs(d_dt["first_motion_s"][0]) > 1e-7 and abs(d_dt["ramp_clear_s"][0]) > 1e-7  # CdS
    np.testing.assert_allclose(
        d_dt["separation_command_s"], d_dt["ramp_clear_s"], rtol=1e-9, atol=1e-12
    )


# ---------------------------------------------------------------------------------------------
# parameter recovery on synthetic data
# ---------------------------------------------------------------------------------------------


def test_parameter_recovery_from_perturbed_start(base, truth, clean_synthetic) -> None:
    _, target, _ = base
    synth = fit.add_noise(clean_synthetic, seed=7)
    problem = fit.make_problem(synth, OPT)
    signs = np.array([1, -1, 1, 1, -1, 1, -1, -1, 1], dtype=float)
    start = {}
    for s, k in zip(signs, cj.PARAM_NAMES, strict=True):
        v = TRUTH[k]
        if k == "t_inflation_s":
            start[k] = v + 0.15 * s  # 30 % of the +-0.5 s bound
        elif k == "ck":
            start[k] = 1.0 + (v - 1.0) * (1.0 + 0.3 * s)  # 30 % of the overinflation
        else:
            start[k] = v * (1.0 + 0.3 * s)
    traces = fit.trace_count()
    res = fit.fit(synth, start=target.nominal.replace(**start), options=OPT, problem=problem)
    assert fit.trace_count() == traces, "a staged fit must reuse the one compiled function"
    assert res.converged, res.message
    assert 0.5 < res.s2 < 2.0  # noise at the stated sigmas
    bounds = target.bounds.as_dict()
    for k in cj.PARAM_NAMES:
        err = res.values[k] - TRUTH[k]
        sig = res.sigmas[k]
        assert sig is not None and sig > 0.0
        assert abs(err) <= 3.0 * sig, f"{k}: error {err:.3g} > 3 sigma ({sig:.3g})"
        assert abs(err) <= _tolerance(k, TRUTH[k], bounds), f"{k}: error {err:.3g}"
    assert res.rms["pitch_deg"] < 0.15 and res.rms["q_dps"] < 0.45


GN_FREE = ("cmq_wake", "cmq", "wake_distance_in", "kcm_ptv")


def _gn_from_truth(truth, clean_synthetic, seeds, correlation_s=0.0):
    """For each noise seed: one LM iteration from the truth over GN_FREE (lambda0 ~ 0, the truth
    evaluation shared through fit.restandardize): (fit - truth of GN_FREE, covariance, stage,
    evaluation)."""
    mask = np.array([k in GN_FREE for k in cj.PARAM_NAMES])
    opt = fit.FitOptions(line="massless", verbose=False, max_iter=1, lambda0=1e-9)
    w = fit.stage_weights(clean_synthetic, "joint")
    u_truth = fit.to_unconstrained(fit.params_to_vector(truth), clean_synthetic.bounds)
    at_truth = fit.evaluate(fit.make_problem(clean_synthetic, opt), u_truth)
    runs = []
    for seed in seeds:
        synth = fit.add_noise(clean_synthetic, seed=seed, correlation_s=correlation_s)
        problem = fit.make_problem(synth, opt)
        start = fit.restandardize(at_truth, clean_synthetic, synth)
        u, ev, stage = fit.levenberg_marquardt(
            lambda x, p=problem: fit.evaluate(p, x), u_truth, mask, w, opt, start=start
        )
        cov = fit.covariance(ev, w, u, mask, synth.bounds)
        x = np.asarray(fit.to_physical(u, synth.bounds))
        runs.append(([x[cj.PARAM_NAMES.index(k)] - TRUTH[k] for k in GN_FREE], cov, stage, ev))
    return runs


@pytest.mark.slow
def test_covariance_sigma_matches_spread_over_noise(truth, clean_synthetic) -> None:
    """RMS of (fit - truth) over 20 noise realisations vs the covariance sigma, within 1.5x.

    Cheap version: the four aero parameters, each realisation one LM iteration from the truth
    with lambda0 ~ 0 (from the truth, that Gauss-Newton step is the least-squares estimate) and
    the truth evaluation shared (fit.restandardize): one simulation per realisation. 20
    realisations because the per-parameter RMS of n samples has a relative standard error of
    ~1/sqrt(2n) (16 % here): the factor-1.5 band is ~2.5 of them."""
    runs = _gn_from_truth(truth, clean_synthetic, range(100, 120))
    errs, sigs = [], []
    for errors, cov, stage, ev in runs:
        assert stage.iterations == 1 and stage.evaluations == 1 and int(ev.status) == 0
        assert 0.8 < cov["s2"] < 1.25
        errs.append(errors)
        sigs.append([cov["sigma"][k] for k in GN_FREE])
    spread = np.sqrt(np.mean(np.square(errs), axis=0))
    sigma = np.mean(sigs, axis=0)
    ratio = spread / sigma
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), dict(zip(GN_FREE, ratio, strict=True))


# ---------------------------------------------------------------------------------------------
# failures are reported, not returned as garbage
# ---------------------------------------------------------------------------------------------


def test_stage_sequences_lowest_end_cost_taken(base) -> None:
    """fit.fit runs FitOptions.stages and each alternative sequence from the same start (the
    shared inflation stage once) and keeps the lowest end cost; without alternatives it runs
    the first sequence alone and gives that sequence's result."""
    _, target, problem = base
    free = ("cds_ft2", "cmq_wake", "kcm_ptv")
    opt = dataclasses.replace(OPT, max_iter=3, frame_search=0, start_search=False)
    u0 = fit.to_unconstrained(fit.params_to_vector(target.nominal), target.bounds)
    fit.evaluate(problem, u0)  # compiled (traced) here when this test runs first
    n0 = fit.trace_count()
    res = fit.fit(target, free=free, options=opt, problem=problem)
    seqs = res.stage_sequences
    assert [p["stages"] for p in seqs] == [
        [s.name for s in fit.DEFAULT_STAGES],
        [s.name for s in fit.PAPER_STAGES],
    ]
    assert [p["ran"] for p in seqs] == [
        ["1-inflation", "3-joint"],
        ["1-inflation", "2-aero", "3-joint"],
    ]
    costs = [p["cost"] for p in seqs]
    taken = [p["chosen"] for p in seqs]
    assert taken.count(True) == 1
    k = taken.index(True)
    assert res.cost == pytest.approx(costs[k], rel=1e-12)
    assert costs[k] <= min(costs) * (1.0 + fit.PIPELINE_RTOL)
    assert [s.name for s in res.stages] == seqs[k]["ran"]
    # the shared first stage ran once: its result heads both sequences' stage lists
    assert res.stages[0].name == "1-inflation"
    assert fit.trace_count() == n0, "the sequences share the one compiled function"
    one = fit.fit(
        target,
        free=free,
        options=dataclasses.replace(opt, alternative_stages=()),
        problem=problem,
    )
    assert one.stage_sequences is None
    assert [s.name for s in one.stages] == seqs[0]["ran"]
    assert one.cost == pytest.approx(costs[0], rel=1e-12)
    assert res.to_dict()["stage_sequences"] == seqs


def test_model_form_weights_refit_and_noise_model(base, monkeypatch) -> None:
    """With model_form and model_form_weights on, fit.fit weights each entry by 1/a
    (a = sqrt(1 + model-form output spread^2) at the sequences' end point), refits the last
    stage with those weights, and takes the uncertainty with that noise model: no retrace (the
    contact terms share the compiled function); the weights are those of model_form_error_scale
    at the pre-refit point."""
    _, target, problem = base
    contact = fit.MODEL_FORMS[:2]  # same state layout: no extra compile here
    assert [f.name for f in contact] == ["contact_stiffness", "contact_damping"]
    monkeypatch.setattr(fit, "model_forms_for", lambda line: contact)
    free = ("cmq_wake", "kcm_ptv")  # the joint stage alone (no inflation parameter free)
    opt = dataclasses.replace(
        OPT,
        model_form=True,
        model_form_weights=True,
        max_iter=2,
        frame_search=0,
        start_search=False,
        alternative_stages=(),
    )
    u0 = fit.to_unconstrained(fit.params_to_vector(target.nominal), target.bounds)
    fit.evaluate(problem, u0)  # compiled (traced) here when this test runs first
    n0 = fit.trace_count()
    res = fit.fit(target, free=free, options=opt, problem=problem)
    assert fit.trace_count() == n0
    names = [s.name for s in res.stages]
    assert names[-1] == "3-joint (model-form weights)" and names[-2] == "3-joint"
    doc = res.uncertainty["model_form_weights"]
    assert doc["terms_solved"] == {"contact_stiffness": True, "contact_damping": True}
    for ch, d in doc["channels"].items():
        assert 0.0 < d["min_weight_factor"] <= d["mean_weight_factor"] <= 1.0, ch
    # the ramp contact decides the accelerations on the deck: somewhere they lose weight
    assert doc["channels"]["az_g"]["min_weight_factor"] < 0.9
    # the weights are those of the pre-refit end point, recomputed here from its parameters
    pre = fit.fit(
        target,
        free=free,
        options=dataclasses.replace(opt, model_form=False),  # the same fit before the weights
        problem=problem,
    )
    u_pre = fit.to_unconstrained(fit.params_to_vector(pre.params), target.bounds)
    ev_pre = fit.evaluate(problem, u_pre)
    a, doc2 = fit.model_form_error_scale(
        lambda alt: np.asarray(fit.evaluate(fit.variant_problem(problem, alt)[0], u_pre).e),
        np.asarray(ev_pre.e),
        contact,
    )
    assert doc2["channels"]["az_g"]["min_weight_factor"] == pytest.approx(
        doc["channels"]["az_g"]["min_weight_factor"], rel=1e-9
    )
    w = fit.stage_weights(target, "joint") / a
    assert np.allclose(res.weights, w, rtol=1e-9, atol=0.0)
    assert res.cost == pytest.approx(0.5 * float(np.nansum((w * res.final_eval.e) ** 2)), rel=1e-9)
    # the reported sigma: the rescaled-residual output-error covariance plus the contact terms
    u = fit.to_unconstrained(fit.params_to_vector(res.params), target.bounds)
    mask = np.array([k in free for k in fit.PARAM_NAMES])
    cov = fit.covariance(res.final_eval, w, u, mask, target.bounds, a)
    assert all(res.sigmas_white[k] == pytest.approx(cov["sigma_white"][k], rel=1e-9) for k in free)
    assert all(
        res.uncertainty["sigma_output_error"][k] == pytest.approx(cov["sigma"][k], rel=1e-9)
        for k in free
    )


def test_model_form_error_scale_is_the_spread_in_quadrature() -> None:
    """a = sqrt(1 + sum_f de_f^2): a central pair counts half its difference, a one-sided term
    its difference to the model; an alternative that did not solve (NaN) adds nothing there."""
    n = 6 * len(fit.CHANNELS) + len(fit.EVENTS)
    e0 = np.linspace(-1.0, 1.0, n)
    d1, d2 = np.zeros(n), np.zeros(n)
    d1[3], d2[3], d2[5] = 4.0, 3.0, 2.0
    forms = (
        fit.ModelForm("c", "central", ({"k": 0}, {"k": 1})),
        fit.ModelForm("o", "one-sided", ({"j": 0},), "one_sided"),
    )

    def residual_with(alt):
        if "k" in alt:
            return e0 + (d1 if alt["k"] else -d1)  # half difference d1
        r = e0 + d2
        r[7] = np.nan
        return r

    a, doc = fit.model_form_error_scale(residual_with, e0, forms)
    want = np.sqrt(1.0 + d1**2 + d2**2)
    assert np.allclose(a, want, rtol=1e-14)
    assert a[3] == pytest.approx(np.sqrt(26.0)) and a[7] == 1.0
    assert doc["terms_solved"] == {"c": True, "o": False}
    first = doc["channels"][fit.CHANNELS[0]]
    assert first["min_weight_factor"] == pytest.approx(1.0 / np.sqrt(26.0))


def test_covariance_with_error_scale_matches_the_heteroscedastic_truth() -> None:
    """Residual e = a * white noise, fitted with weights 1/a: the estimator's covariance is
    (G^T G)^-1 (G = d(e/a)/dx). covariance_of with error_scale=a recovers it; without it, the
    stationary per-channel estimate of the raw residual does not."""
    rng = np.random.default_rng(3)
    nt, p = 2000, 2
    n = nt * len(fit.CHANNELS) + len(fit.EVENTS)
    a = np.ones(n)
    a[:nt] = np.where(np.arange(nt) < 200, 30.0, 1.0)  # a burst of model-form spread
    D = rng.normal(size=(n, p))  # de/dx
    D[:nt, 0] += np.where(np.arange(nt) < 200, 0.0, 1.0)  # the clean frames carry x0
    w = 1.0 / a
    G = w[:, None] * D
    e = a * rng.normal(size=n)
    want = np.linalg.inv(G.T @ G)
    got = fit.covariance_of(G, w, e, ["x0", "x1"], error_scale=a)
    raw = fit.covariance_of(G, w, e, ["x0", "x1"])
    for j, k in enumerate(["x0", "x1"]):
        assert got["sigma"][k] == pytest.approx(np.sqrt(want[j, j]), rel=0.1)
    assert raw["sigma"]["x0"] > 2.0 * np.sqrt(want[0, 0])


def test_bad_start_at_bounds_converges_or_says_why(base) -> None:
    _, target, problem = base
    lo = np.asarray(target.bounds.lo)
    start = fit.params_from_vector(lo)
    opt = fit.FitOptions(line="massless", verbose=False, max_iter=2, model_form=False)
    res = fit.fit(target, start=start, options=opt, problem=problem)
    if not res.converged:
        reasons = ("simulator status", "non-finite", "max iterations", "no decrease")
        assert any(r in res.message for r in reasons), res.message
    if res.status != 0:
        assert not res.converged and cj.STATUS[res.status] in res.message
    json.dumps(json_safe(res.to_dict()), allow_nan=False)


def test_unknown_free_parameter_is_a_data_error(base) -> None:
    _, target, problem = base
    with pytest.raises(cj.DataError):
        fit.fit(target, free=["cmq_wake", "bogus"], options=OPT, problem=problem)


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


def _parse(argv):
    parser = argparse.ArgumentParser(prog="cpasjax")
    sub = parser.add_subparsers(dest="command", required=True)
    fit_cli.add_fit_parser(sub)
    return parser.parse_args(argv)


def test_cli_writes_fit_json_and_report(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    args = _parse(
        [
            "fit",
            str(FLIGHTS / "CDT39"),
            "--out",
            str(out),
            "--max-iter",
            "1",
            "--free",
            "cmq_wake,kcm_ptv",
            "--line",
            "massless",
            "--no-model-form",  # the terms: test_model_form_shift_is_the_refit_difference
            "--quiet",
        ]
    )
    rc = args.run(args)
    assert rc in (fit_cli.EXIT_OK, fit_cli.EXIT_NOT_CONVERGED)
    doc = json.loads((out / "fit.json").read_text())
    for key in (
        "flight",
        "parameters",
        "correlation",
        "rms",
        "event_time_errors_s",
        "converged",
        "iterations",
        "wall_s",
        "undetermined",
        "stages",
    ):
        assert key in doc, key
    assert doc["flight"] == "CDT39"
    assert set(doc["parameters"]) == set(cj.PARAM_NAMES)
    for k, p in doc["parameters"].items():
        assert {"value", "sigma", "sigma_white", "unit"} <= set(p)
        assert p["unit"] == cj.PARAM_UNITS[k]
        assert isinstance(p["value"], float)
        assert (p["sigma"] is None) == (k not in ("cmq_wake", "kcm_ptv"))
    assert "Morelli" in doc["uncertainty"]["sigma"]
    assert doc["uncertainty"]["model_form"] is None  # --no-model-form
    ident = doc["identifiability"]
    assert ident["names"] == ["cmq_wake", "kcm_ptv"] and len(ident["worst_directions"]) == 2
    assert 0.0 < ident["worst_directions"][0]["relative_singular_value"] <= 1.0
    assert doc["correlation"]["names"] == ["cmq_wake", "kcm_ptv"]
    m = np.asarray(doc["correlation"]["matrix"])
    assert m.shape == (2, 2) and np.allclose(np.diag(m), 1.0) and np.allclose(m, m.T)
    assert set(doc["rms"]) >= {"pitch_deg", "q_dps", "ax_g", "az_g", "line_load_lbf"}
    assert set(doc["event_time_errors_s"]) >= {
        "first_motion_s",
        "ramp_clear_s",
        "separation_command_s",
    }
    assert isinstance(doc["converged"], bool) and isinstance(doc["iterations"], int)
    assert isinstance(doc["wall_s"], float) and isinstance(doc["undetermined"], list)
    assert [s["name"] for s in doc["stages"]] == ["3-joint"]  # 1-inflation: none free
    conv = doc["convergence"]
    assert conv["stage"] == "3-joint" and conv["stopped_by"]
    for k in ("scaled_gradient", "gn_step_sigma"):
        assert conv["criteria"][k]["tol"] > 0 and conv["criteria"][k]["value"] >= 0
    if doc["converged"]:
        assert all(c["value"] <= c["tol"] for c in conv["criteria"].values())
    prof = ident["profile"]
    assert len(prof["points"]) == len(fit.PROFILE_POINTS) and prof["honest_over_white"] > 0
    for p in prof["points"]:
        assert p["delta_cost_s2"] is not None and np.isfinite(p["delta_cost_s2"])
        if doc["converged"]:  # at a minimum displaced points cost more (to the cost noise)
            assert p["delta_cost_s2"] > -0.05
    # the start search moved only the free aero parameters (cmq_wake, kcm_ptv)
    ss = doc["start_search"]
    labels = [c["label"] for c in ss["candidates"]]
    assert labels[0] == "base" and len(labels) >= 4 and ss["chosen"] in labels
    chosen = ss["candidates"][labels.index(ss["chosen"])]
    assert chosen["cost"] == min(c["cost"] for c in ss["candidates"] if c["cost"] is not None)
    assert len({c["aero"]["cmq"] for c in ss["candidates"]}) == 1
    assert doc["start"]["cmq_wake"] == pytest.approx(chosen["aero"]["cmq_wake"])
    report = (out / "report.md").read_text()
    assert "Cost along the worst-determined direction" in report
    assert f"- start: {ss['chosen']}, the cheapest of {len(labels)}" in report
    for png in ("timeseries.png", "phase.png", "residuals.png", "profile.png"):
        assert f"]({png})" in report
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in out.iterdir() if p.name.startswith(".")], "temporary files left"
    assert "wrote" in capsys.readouterr().out
    # the CLI runs the API: fit.fit with the same options gives the same numbers, to the bit
    api = fit.fit(
        fit.target_from_flight(cj.load_flight(FLIGHTS / "CDT39")),
        free=["cmq_wake", "kcm_ptv"],
        options=fit.FitOptions(line="massless", max_iter=1, model_form=False, verbose=False),
    )
    for k in cj.PARAM_NAMES:
        assert doc["parameters"][k]["value"] == float(api.values[k]), k
    for k in ("cmq_wake", "kcm_ptv"):
        assert doc["parameters"][k]["sigma"] == api.sigmas[k], k


def test_cli_data_errors_exit_2(tmp_path: Path, capsys) -> None:
    # corrupted flight
    folder = tmp_path / "CDT39"
    shutil.copytree(FLIGHTS / "CDT39", folder)
    path = folder / "bet.csv"
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    rows[5][1] = "abc"
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    args = _parse(["fit", str(folder), "--out", str(tmp_path / "o1")])
    assert args.run(args) == fit_cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "bet.csv" in err
    # bad --free and bad --params, missing folder
    args = _parse(["fit", str(FLIGHTS / "CDT39"), "--out", str(tmp_path / "o2"), "--free", "x"])
    assert args.run(args) == fit_cli.EXIT_BAD_INPUT
    assert "--free" in capsys.readouterr().err
    start = tmp_path / "start.json"
    start.write_text('{"cmq_wake": 5.0, "nonsense": 1}')
    args = _parse(
        ["fit", str(FLIGHTS / "CDT39"), "--out", str(tmp_path / "o3"), "--params", str(start)]
    )
    assert args.run(args) == fit_cli.EXIT_BAD_INPUT
    assert "nonsense" in capsys.readouterr().err
    args = _parse(["fit", str(tmp_path / "missing"), "--out", str(tmp_path / "o4")])
    assert args.run(args) == fit_cli.EXIT_BAD_INPUT
    # --effect: not a library name; combined with --free
    args = _parse(["fit", str(FLIGHTS / "CDT39"), "--out", str(tmp_path / "o5"), "--effect", "x"])
    assert args.run(args) == fit_cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "--effect" in err and "tipoff_moment" in err
    args = _parse(
        [
            "fit",
            str(FLIGHTS / "CDT39"),
            "--out",
            str(tmp_path / "o6"),
            "--effect",
            "tipoff_moment",
            "--free",
            "cmq",
        ]
    )
    assert args.run(args) == fit_cli.EXIT_BAD_INPUT
    assert "--free" in capsys.readouterr().err
    assert not (tmp_path / "o5").exists() and not (tmp_path / "o6").exists()
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o3").exists()


def test_read_start_params_accepts_fit_json(tmp_path: Path) -> None:
    base = cj.nominal_params_for(FLIGHTS / "CDT39")
    p = tmp_path / "fit.json"
    p.write_text(json.dumps({"parameters": {"cmq": {"value": 0.25, "sigma": 0.1}}}))
    assert float(fit_cli.read_start_params(str(p), base).cmq) == 0.25
    p.write_text(json.dumps({"cds_ft2": 500.0}))
    assert float(fit_cli.read_start_params(str(p), base).cds_ft2) == 500.0


@pytest.mark.slow
def test_output_error_sigma_covers_coloured_residuals(truth, clean_synthetic) -> None:
    """Coloured residuals (first-order Gauss-Markov noise, 0.1 s correlation time, as model error
    leaves them): the plain s^2 (J^T J)^-1 sigma is too small, the output-error sigma (residual
    autocorrelation folded in) matches the spread of (fit - truth) over 20 realisations within
    1.5x. Same cheap scheme as the white-noise test above (one Gauss-Newton step from the
    truth per realisation)."""
    runs = _gn_from_truth(truth, clean_synthetic, range(200, 220), correlation_s=0.1)
    errs = [errors for errors, *_ in runs]
    sigs = [[cov["sigma"][k] for k in GN_FREE] for _, cov, *_ in runs]
    sigs_white = [[cov["sigma_white"][k] for k in GN_FREE] for _, cov, *_ in runs]
    lags = [cov["lags"]["pitch_deg"] for _, cov, *_ in runs]
    spread = np.sqrt(np.mean(np.square(errs), axis=0))
    ratio = spread / np.mean(sigs, axis=0)
    ratio_white = spread / np.mean(sigs_white, axis=0)
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), dict(zip(GN_FREE, ratio, strict=True))
    assert np.all(ratio_white > 2.0), dict(zip(GN_FREE, ratio_white, strict=True))
    # 0.1 s correlation at 100 Hz: the autocorrelation falls below 0.05 after ~30 frames
    assert 20 <= np.median(lags) <= 120, lags


@pytest.mark.slow
def test_multistart_two_parameters_reach_one_optimum(clean_synthetic) -> None:
    """Two well-determined parameters (Mated_cmq_wake, KCm_ptv) on a noisy synthetic flight:
    the nominal start and a start drawn inside the bounds reach the same cost and the same
    values within 0.5 sigma; the summary is JSON and the problem is compiled once."""
    synth = fit.add_noise(clean_synthetic, seed=11)
    problem = fit.make_problem(synth, OPT)
    traces = fit.trace_count()
    ms = fit.multistart(
        synth, 2, seed=3, free=("cmq_wake", "kcm_ptv"), options=OPT, problem=problem
    )
    assert fit.trace_count() == traces
    starts = [r.start.to_dict() for r in ms.results]
    assert starts[0] == synth.nominal.to_dict() and starts[1] != starts[0]
    assert all(r.converged for r in ms.results), [r.message for r in ms.results]
    assert ms.fraction == 1.0, ms.to_dict()
    for k in ("cmq_wake", "kcm_ptv"):
        assert abs(ms.results[ms.best].values[k] - TRUTH[k]) <= 3.0 * ms.results[ms.best].sigmas[k]
    json.dumps(json_safe(ms.to_dict()), allow_nan=False)


def test_frame_search_takes_the_cheaper_consistent_neighbour() -> None:
    """frame_search on a model whose cost is smooth within a command frame and jumps between
    frames: from the fit at frame 229 it tries 228 and 230, takes the consistent cheaper one
    (230), goes on to 231 (worse: stops), and never takes an inconsistent frame however cheap."""

    def ev_at(frame, entry):
        return fit.Evaluation(
            e=np.zeros(1),
            jac=np.zeros((1, 1)),
            channels=None,
            valid=None,
            events=None,
            status=np.asarray(0),
            steps=None,
            frames=np.array([float(frame), entry]),
        )

    costs = {228: (5.0, 228.5), 230: (8.0, 229.4), 231: (9.0, 229.6)}  # 228, 231 inconsistent
    holder = collections.namedtuple("Problem", "conditions")(
        cj.conditions_from_flight(cj.load_flight(FLIGHTS / "CDT39"))
    )

    def refit(transform, state):
        n = float(transform(holder).conditions.command_frame)
        c, entry = costs[int(n)]
        return ("state", int(n)), ev_at(n, entry), c, f"fit at {n:g}"

    state, ev, cost, fs = fit.frame_search(refit, ("state", 229), ev_at(229, 228.3), 10.0)
    assert fs.frame == 230 and state == ("state", 230) and cost == 8.0
    tried = {h["frame"]: h for h in fs.history}
    assert set(tried) == {228, 229, 230, 231}
    assert not tried[228]["consistent"] and not tried[231]["consistent"]
    assert tried[230]["accepted"] and not tried[229]["accepted"]
    assert fit.frame_consistent(ev_at(230, 229.01)) and not fit.frame_consistent(ev_at(230, 230.2))
    assert not fit.frame_consistent(ev_at(230, np.nan))  # the held frame came first
    # nothing cheaper: the fit stays
    costs.update({228: (11.0, 227.5), 230: (12.0, 229.4)})  # 228 consistent now, but dearer
    state, _, cost, fs = fit.frame_search(refit, ("state", 229), ev_at(229, 228.3), 10.0)
    assert fs.frame == 229 and state == ("state", 229) and cost == 10.0
    assert len(fs.history) == 3
    # an inconsistent frame is taken when it is the observed avionics command's (and cheaper):
    # the data say the avionics commanded there, a finer truth's logic may differ by a frame
    costs.update({228: (11.0, 227.5), 230: (12.0, 229.4), 231: (9.0, 229.6)})
    rc = 0.004  # simulated ramp clear, s t-RC: frames count from it

    def ev_rc(frame, entry):
        events = np.full(len(fit.EVENTS), np.nan)
        events[fit.EVENTS.index("ramp_clear_s")] = rc
        ev = ev_at(frame, entry)
        return fit.Evaluation(
            e=ev.e,
            jac=ev.jac,
            channels=None,
            valid=None,
            events=events,
            status=ev.status,
            steps=None,
            frames=ev.frames,
        )

    def refit_rc(transform, state):
        n = float(transform(holder).conditions.command_frame)
        c, entry = costs[int(n)]
        return ("state", int(n)), ev_rc(n, entry), c, f"fit at {n:g}"

    obs = rc + 231 * cj.FRAME_S + 0.002
    assert fit.observed_command_frame(ev_rc(229, 228.3), obs) == 231
    state, _, cost, fs = fit.frame_search(
        refit_rc, ("state", 229), ev_rc(229, 228.3), 10.0, observed_s=obs
    )
    assert fs.frame == 231 and cost == 9.0
    tried = {h["frame"]: h for h in fs.history}
    assert tried[231]["observed"] and not tried[231]["consistent"] and tried[231]["accepted"]
    # without the observation the same search keeps the fit
    _, _, cost, fs = fit.frame_search(refit_rc, ("state", 229), ev_rc(229, 228.3), 10.0)
    assert fs.frame == 229 and cost == 10.0
    # a cost still falling at max_frames: the search goes on (a seed-1 coverage flight stopped
    # at the edge of +-2 frames with Mated_cmq 12 sigma off)
    costs.clear()
    costs.update({228: (11.0, 227.5), 230: (8.0, 229.4), 231: (7.0, 230.4), 232: (6.0, 231.4)})
    costs.update({233: (6.5, 232.4)})
    _, _, cost, fs = fit.frame_search(refit, ("state", 229), ev_at(229, 228.3), 10.0, max_frames=2)
    assert fs.frame == 232 and cost == 6.0
    assert {h["frame"] for h in fs.history} == {228, 229, 230, 231, 232, 233}
