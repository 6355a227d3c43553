"""Close the loop (cpasjax.close_loop, issue 5) on synthetic flights with an undeclared effect.

Synthetic CDT39 flights (every 2nd frame) from cpasjax's own simulator with one effect switched
on that the fitting model does not declare, noise at the meta.json sigmas: each of four library
effects, one effect outside the library (a vertical gust), and none. The loop must name the
library effect, say "unattributed" for the outside one (still reducing its error) and "none" for
the clean one; the augmented pitch-rate RMS must be <= 50 % of the baseline's where an effect is
present. One module-scoped problem: the whole file compiles ONE residual + Jacobian function.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from helpers import TRUTH

import cpasjax as cj
from cpasjax import close_loop as cl
from cpasjax import close_loop_cli, fit, fit_cli

FLIGHTS = Path(__file__).parent.parent / "flights"
#: The fast tier: massless line (a same-model synthetic flight), two candidates, 4 LM iterations
#: that stop at the first small gain, the command-frame search one frame each way after the
#: baseline and the best candidate (the default: two frames, two candidates; the search itself is
#: tested in tests/test_fit.py), no amplitude- or width-ladder starts (their selection logic:
#: test_amplitude_ladder_continues_the_cheapest_probe, test_width_ladder_keeps_the_impulse);
#: the finer-model table with the defaults is tests/test_close_loop_unseen.py (extended).
OPT = cl.CloseLoopOptions(
    line="massless",
    max_iter=4,
    baseline_stages=False,
    n_candidates=2,
    strict=False,
    frame_search=1,
    frame_search_candidates=1,
    ladder=(),
    width_ladder=(),
    verbose=False,
)
OPT_EXTENDED = dataclasses.replace(OPT, max_iter=8)
#: The clean flight without the command-frame search (the search runs in the tip-off case): two
#: baseline refits fewer in the suite's slowest test.
OPT_CLEAN = dataclasses.replace(OPT, frame_search=0)
#: Undeclared library effects of the synthetic flights (Effects field -> value).
#: Sizes as found in the shipped flights (CDT39's tip-off moment ~3.4e4 lbf ft), large enough that
#: the declared model's best fit misses the pitch rate by >= 2x the 0.3 deg/s noise.
LIBRARY_CASES = {
    "tipoff_moment": {"tipoff_moment_lbf_ft": 4.0e4},
    "chute_axial_force": {"chute_axial_force_lbf": 4000.0},
    "chute_downdraft": {"chute_downdraft_lbf": 2000.0},
    # dz 6 in: at 10 in cg_offset wins by BIC (the two are near-degenerate on this data; at 6 in
    # line_of_action_offset wins by ~1 BIC point only)
    "line_of_action_offset": {"line_offset_in": [0.0, 6.0]},
}


@pytest.fixture(scope="module")
def base():
    target = fit.target_from_flight(cj.load_flight(FLIGHTS / "CDT39"), stride=2)
    problem = cl.make_ext_problem(target, fit.FitOptions(line="massless", verbose=False))
    truth = target.nominal.replace(**TRUTH)
    return target, problem, truth


_CACHE: dict[str, cl.CloseLoopResult] = {}


def _run(base, case: str, effects=None, conditions=None, seed=0) -> cl.CloseLoopResult:
    if case not in _CACHE:
        target, problem, truth = base
        syn = cl.synthetic_with_effect(
            target, problem, truth, effects, conditions=conditions, seed=seed
        )
        opt = OPT_CLEAN if effects is None else OPT
        _CACHE[case] = cl.close_loop(syn, start=truth, options=opt, problem=problem)
    return _CACHE[case]


def _check_reduced(res: cl.CloseLoopResult) -> None:
    """The augmented pitch-rate RMS is <= 50 % of the baseline's (the issue's criterion)."""
    b, a = res.baseline.rms["q_dps"], res.augmented.rms["q_dps"]
    ie = res.identified_effect
    print(f"named {ie['name']}, q rms {b:.3f} -> {a:.3f} ({a / b:.0%}), {ie.get('parameters')}")
    assert a <= 0.5 * b, (res.baseline.rms, res.augmented.rms)


def test_clean_flight_needs_no_effect(base):
    res = _run(base, "none")
    assert res.identified_effect["name"] == "none", res.identified_effect
    assert res.augmented is res.baseline
    # noise-level fit: pitch-rate RMS close to its 0.3 deg/s sigma
    assert res.baseline.rms["q_dps"] < 0.4
    d = res.to_dict()
    assert set(d) >= {"flight", "baseline", "candidates", "identified_effect", "augmented"}
    assert {"name", "rms", "bic", "parameters"} <= set(d["candidates"][0])


def test_tipoff_moment_identified(base):
    res = _run(base, "tipoff_moment", LIBRARY_CASES["tipoff_moment"], seed=1)
    assert res.identified_effect["name"] == "tipoff_moment", res.identified_effect
    m = res.identified_effect["parameters"]["tipoff_moment_lbf_ft"]
    assert 0.8 * 4.0e4 < m < 1.2 * 4.0e4
    # the projection ranks it among the refitted candidates and classes it as a moment
    proj = {k: v for k, v in res.projection.items() if k in cl.LIBRARY}
    ranked = sorted(proj, key=lambda k: -proj[k]["predicted_chi2_reduction"])
    assert ranked.index("tipoff_moment") < OPT.n_candidates
    assert proj["tipoff_moment"]["category"] == "moment"
    _check_reduced(res)


@pytest.mark.extended
@pytest.mark.parametrize("name", ["chute_axial_force", "chute_downdraft", "line_of_action_offset"])
def test_library_effect_identified(base, name):
    # 8 LM iterations per refit (OPT's 4 leave the chute_axial_force fit, with its nonlinear
    # centre time, short of its minimum: the nested discrepancy then takes the rest)
    target, problem, truth = base
    syn = cl.synthetic_with_effect(target, problem, truth, LIBRARY_CASES[name], seed=2)
    res = cl.close_loop(syn, start=truth, options=OPT_EXTENDED, problem=problem)
    assert res.identified_effect["name"] == name, res.identified_effect
    _check_reduced(res)


#: Outside the library: a vertical gust pulse (t-RC +1.5 s, 0.4 s wide). 30 ft/s so that the
#: declared model's best fit misses q by > 2x the 0.3 deg/s noise (at 25 ft/s it is 2.03x: no model
#: can then meet the 50 % criterion, the noise floor alone is 49 %).
GUST = {"gust_vz_fps": 30.0}


@pytest.mark.extended
def test_outside_effect_unattributed(base):
    target, problem, truth = base
    syn = cl.synthetic_with_effect(target, problem, truth, GUST, seed=3)
    res = cl.close_loop(syn, start=truth, options=OPT_EXTENDED, problem=problem)
    assert res.identified_effect["name"] == "unattributed", res.identified_effect
    _check_reduced(res)
    # the best library effect mimics the gust only in part: the nested spline's gain over it is
    # where the gust acts (centre +1.5 s, 0.4 s wide, plus the vehicle's response)
    assert res.nested is not None
    gain = res.nested_shape["chi2_gain"]
    assert 1.0 < gain["peak_time_s"] < 2.5, gain
    assert gain["segment_share"]["free_mated"] > 0.5, gain


def test_single_compiled_function(base):
    before = cl.trace_count()
    _run(base, "none")
    assert cl.trace_count() == before


def test_cli_parser_and_report(base, tmp_path):
    p = argparse.ArgumentParser()
    close_loop_cli.add_close_loop_parser(p)
    args = p.parse_args([str(FLIGHTS / "CDT39"), "--out", str(tmp_path), "--line", "massless"])
    assert args.line == "massless" and args.out == str(tmp_path) and args.candidates is None
    assert p.parse_args([str(FLIGHTS / "CDT39"), "--out", str(tmp_path)]).line == "auto"
    res = _run(base, "tipoff_moment", LIBRARY_CASES["tipoff_moment"], seed=1)
    close_loop_cli.write_json(tmp_path / "report.json", res.to_dict())
    files = close_loop_cli.make_plots(res, tmp_path)
    close_loop_cli.write_text(
        tmp_path / "report.md", close_loop_cli.report_markdown(res, files, line="massless")
    )
    import json

    d = json.loads((tmp_path / "report.json").read_text())
    assert d["identified_effect"]["name"] == "tipoff_moment"
    assert set(d["baseline"]["rms"]) >= {"pitch_deg", "q_dps", "ax_g", "az_g"}
    assert (tmp_path / "report.md").read_text().startswith("# Close the loop")
    assert all((tmp_path / f).exists() for f, _ in files)
    assert not list(tmp_path.glob(".*.tmp"))


def test_fit_with_effect_recovers_the_tipoff_moment(base, tmp_path, capsys):
    """The effect as a model option (cpasjax fit --effect): amplitude within 3 sigma of the truth,
    the nine parameters too, and the declared-model baseline reported beside it; the CLI's
    outputs of the result (fit.json, report.md with the cost profile, plots, Table-2 text)."""
    target, problem, truth = base
    syn = cl.synthetic_with_effect(target, problem, truth, LIBRARY_CASES["tipoff_moment"], seed=4)
    v0 = cl.initial_v(fit.to_unconstrained(fit.params_to_vector(truth), target.bounds))
    w = fit.stage_weights(syn, "joint")
    syn_problem = cl.bind_target(problem, syn)
    proj, _ = cl.project_candidates(syn, syn_problem, v0, w)
    before = cl.trace_count()
    # the one-effect projection: the same step from the first compiled function alone
    step = cl.project_effect(syn_problem, v0, w, "tipoff_moment")
    np.testing.assert_allclose(step, proj["tipoff_moment"]["_step"], rtol=1e-8, atol=1e-12)
    res = cl.fit_with_effect(syn, "tipoff_moment", start=truth, options=OPT, problem=problem)
    assert cl.trace_count() == before  # the close-loop function, no new compile
    d = res.to_dict()
    amp = d["effect"]["parameters"]["tipoff_moment_lbf_ft"]
    assert abs(amp["value"] - 4.0e4) <= 3.0 * amp["sigma"] + 0.02 * 4.0e4, amp
    assert amp["unit"] == "lbf ft" and 0 < amp["sigma"] < 0.1 * 4.0e4
    for k in ("cmq_wake", "kcm_ptv", "cds_ft2"):
        p = d["parameters"][k]
        assert abs(p["value"] - TRUTH[k]) <= 3.0 * p["sigma"] + 0.01 * abs(TRUTH[k]), (k, p)
    assert d["rms"]["q_dps"] <= 0.5 * d["declared_model"]["rms"]["q_dps"]
    assert d["bic"] < d["declared_model"]["bic"]
    assert set(d["correlation"]["names"]) >= {"tipoff_moment_lbf_ft", "tipoff_center_s"}
    # what `cpasjax fit --effect` writes for this result (make demo's path)
    parser = argparse.ArgumentParser(prog="cpasjax")
    fit_cli.add_fit_parser(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "fit"
    args = parser.parse_args(
        ["fit", str(FLIGHTS / "CDT39"), "--out", str(out), "--line", "massless", "--no-model-form"]
        + ["--effect", "tipoff_moment"]
    )
    rc = fit_cli.write_effect_fit(res, OPT, args, "massless")
    assert rc == (fit_cli.EXIT_OK if res.converged else fit_cli.EXIT_NOT_CONVERGED)
    doc = json.loads((out / "fit.json").read_text())
    assert doc["effect"]["name"] == "tipoff_moment" and doc["line"] == "massless"
    report = (out / "report.md").read_text()
    for k in cj.PARAM_NAMES:
        assert f"| {k} |" in report, k
    assert "tipoff_moment_lbf_ft" in report and "(timeseries.png)" in report
    assert "with tipoff_moment" in capsys.readouterr().out


@pytest.mark.extended  # an option, off by default (87 s on the CI machine): in make test-full
def test_fit_with_effect_model_form_weights(base, monkeypatch):
    """With model_form and model_form_weights on (fit --effect's model form, and the weights
    asked for), the baseline is refitted with the model-form
    weights (1/a at its end point) and the effect fit, its cost and its uncertainty use them:
    the weights are recorded, the contact terms leave no new compile (same state layout), and
    the tip-off amplitude is still recovered within 3 sigma."""
    target, problem, truth = base
    contact = fit.MODEL_FORMS[:2]
    monkeypatch.setattr(fit, "model_forms_for", lambda line: contact)
    syn = cl.synthetic_with_effect(target, problem, truth, LIBRARY_CASES["tipoff_moment"], seed=4)
    opt = dataclasses.replace(OPT, model_form=True, model_form_weights=True, frame_search=0)
    cl.fit_with_effect(  # compiled here when this test runs first
        syn,
        "tipoff_moment",
        start=truth,
        options=dataclasses.replace(opt, max_iter=0),
        problem=problem,
    )
    before = cl.trace_count()
    res = cl.fit_with_effect(syn, "tipoff_moment", start=truth, options=opt, problem=problem)
    assert cl.trace_count() == before
    doc = res.uncertainty["model_form_weights"]
    assert set(doc["terms_solved"]) == {"contact_stiffness", "contact_damping"}
    assert doc["channels"]["az_g"]["min_weight_factor"] < 0.9
    w0 = fit.stage_weights(syn, "joint")
    assert res.weights is not None and np.all(res.weights <= w0 + 1e-15)
    assert np.any(res.weights < 0.9 * w0)
    # the reported costs are those of the weighted noise model
    r = res.weights * np.nan_to_num(res.fitted.ev.e)
    assert res.fitted.chi2 == pytest.approx(float(r @ r), rel=1e-9)
    d = res.to_dict()
    amp = d["effect"]["parameters"]["tipoff_moment_lbf_ft"]
    assert abs(amp["value"] - 4.0e4) <= 3.0 * amp["sigma"] + 0.02 * 4.0e4, amp


def _residual_layout(n_t: int, rng, rho: float) -> np.ndarray:
    """A residual vector in fit's layout (channels x n_t frames, then the events) whose channel
    blocks are AR(1) with coefficient rho and unit variance."""
    blocks = []
    for _ in fit.CHANNELS:
        x = np.zeros(n_t)
        eps = rng.standard_normal(n_t) * np.sqrt(1.0 - rho * rho)
        x[0] = rng.standard_normal()
        for i in range(1, n_t):
            x[i] = rho * x[i - 1] + eps[i]
        blocks.append(x)
    return np.concatenate(blocks + [rng.standard_normal(len(fit.EVENTS))])


def test_noise_model_counts_correlated_residuals_once():
    """White residuals: tau ~ 1 (the plain BIC); AR(1) with rho 0.8: tau near the integrated
    autocorrelation time (1 + rho) / (1 - rho) = 9 (the Bartlett window shortens it), N_eff
    ~ N / tau, and the BIC is chi2 / tau + k ln N_eff."""
    from types import SimpleNamespace

    rng = np.random.default_rng(7)
    n_t = 4000
    for rho, lo, hi in ((0.0, 1.0, 1.15), (0.8, 5.0, 11.0)):
        e = _residual_layout(n_t, rng, rho)
        w = np.ones_like(e)
        nm = cl.noise_model(SimpleNamespace(e=e), w, "test")
        taus = [nm.tau[c] for c in fit.CHANNELS]
        assert all(lo <= t <= hi for t in taus), (rho, taus)
        assert nm.tau["events"] == 1.0
        n_exp = sum(n_t / nm.tau[c] for c in fit.CHANNELS) + len(fit.EVENTS)
        assert nm.n_eff == pytest.approx(n_exp)
        chi2, bic = nm.bic(SimpleNamespace(e=e), w, 9)
        i0 = 0
        exp = 0.0
        for c in fit.CHANNELS:
            exp += float(e[i0 : i0 + n_t] @ e[i0 : i0 + n_t]) / nm.tau[c]
            i0 += n_t
        exp += float(e[i0:] @ e[i0:])
        assert chi2 == pytest.approx(exp)
        assert bic == pytest.approx(exp + 9 * np.log(n_exp))
    white = cl.white_noise_model(w, e.size)
    assert white.n_eff == e.size and white.chi2(SimpleNamespace(e=e), w) == pytest.approx(e @ e)


def test_excess_share_and_decision_rules():
    """The verdict is a pure function of the scored fits: a library effect needs the BIC margin,
    z >= 3 honest sigmas, >= 30 % of the excess pitch-rate error, and adequacy."""
    from types import SimpleNamespace as F

    s = 0.3
    assert cl.excess_share({"q_dps": 0.5}, {"q_dps": 0.3}, s) == pytest.approx(1.0)
    assert cl.excess_share({"q_dps": 0.5}, {"q_dps": np.sqrt(0.3**2 + 0.2**2)}, s) == (
        pytest.approx(0.5)
    )
    assert cl.excess_share({"q_dps": 0.29}, {"q_dps": 0.2}, s) == 0.0  # nothing in excess
    opt = cl.CloseLoopOptions()
    base = F(bic=1000.0, significance={})
    disc = F(bic=900.0, significance={"excess_q_share": 0.8})
    good = F(bic=950.0, significance={"z": 8.0, "excess_q_share": 0.7})
    nested_flat = F(bic=945.0)
    nested_more = F(bic=900.0)
    assert cl._decide(base, disc, good, nested_flat, opt) == "library"
    assert cl._decide(base, disc, good, nested_more, opt) == "unattributed"
    # a time-localised effect, the larger part, the spline's further gain outside its window:
    # named, the rest a separate finding; not when the spline's gain is the larger part
    assert cl._decide(base, disc, good, F(bic=920.0), opt, 0.1, localised=True) == (
        "library_remainder"
    )
    assert cl._decide(base, disc, good, F(bic=850.0), opt, 0.1, localised=True) == ("unattributed")
    assert cl._decide(base, disc, None, None, opt) == "unattributed"
    weak = F(bic=950.0, significance={"z": 2.0, "excess_q_share": 0.7})
    assert cl._decide(base, disc, weak, nested_flat, opt) == "unattributed"
    flat_disc = F(bic=995.0, significance={"excess_q_share": 0.8})
    assert cl._decide(base, flat_disc, None, None, opt) == "none"
    small = F(bic=900.0, significance={"excess_q_share": 0.1})
    assert cl._decide(base, small, None, None, opt) == "none"
    # another supported effect within the margin: neither is named (a tie only matters where a
    # name would be given)
    assert cl._decide(base, disc, good, nested_flat, opt, tied=True) == "ambiguous"
    assert cl._decide(base, disc, good, F(bic=920.0), opt, 0.1, True, tied=True) == "ambiguous"
    assert cl._decide(base, disc, good, nested_more, opt, tied=True) == "unattributed"
    assert cl._decide(base, flat_disc, None, None, opt, tied=True) == "none"
    cg = F(name="cg_offset", bic=950.0, parameters={"cg_offset_in": [2.3, 1.5]}, significance={})
    loa = F(
        name="line_of_action_offset",
        bic=955.0,
        parameters={"line_offset_in": [0, 4.0]},
        significance={},
    )
    ie = cl.ambiguous_effect(base, cg, [loa], nested_flat, opt.bic_margin)
    assert ie["name"] == "ambiguous" and ie["candidates"] == ["cg_offset", "line_of_action_offset"]
    assert ie["parameters"]["line_of_action_offset"] == {"line_offset_in": [0, 4.0]}
    assert ie["delta_bic"] == 50.0 and ie["nested_discrepancy_delta_bic"] == 5.0


def test_rate_gyro_lag_delays_the_measured_rate(base):
    """rate_gyro_lag: q_meas(t) = q(t - tau) on the output grid, the other channels untouched;
    its Jacobian column matches central differences (same compiled function)."""
    target, problem, truth = base
    v0 = cl.initial_v(fit.to_unconstrained(fit.params_to_vector(truth), target.bounds))
    i = cl.effect_indices("rate_gyro_lag")[0]
    tau = 0.047
    v1 = v0.copy()
    v1[i] = tau / cl.EFFECT_SCALES["rate_gyro_lag_s"]
    e0, e1 = cl.evaluate_ext(problem, v0, ()), cl.evaluate_ext(problem, v1, [i])
    iq = fit.CHANNELS.index("q_dps")
    t, ok = target.t_s, e0.valid
    expect = np.interp(t - tau, t[ok], e0.channels[iq][ok])
    m = ok & (t - tau >= t[ok][0])
    np.testing.assert_allclose(e1.channels[iq][m], expect[m], atol=1e-9)
    others = [j for j in range(len(fit.CHANNELS)) if j != iq]
    np.testing.assert_allclose(e1.channels[others][:, ok], e0.channels[others][:, ok], atol=1e-12)
    h = 1e-4
    vp, vm = v1.copy(), v1.copy()
    vp[i] += h
    vm[i] -= h
    fd = (cl.evaluate_ext(problem, vp, ()).e - cl.evaluate_ext(problem, vm, ()).e) / (2 * h)
    np.testing.assert_allclose(e1.jac[:, 0], fd, rtol=1e-5, atol=1e-6)


def test_profile_verdict_and_active_windows():
    """A significant library effect whose nested spline still finds structure is "X, profile
    differs" when most of that structure lies in X's own window; elsewhere "unattributed" for an
    effect without a window, "X + remainder" for a time-localised one that is the larger part
    (test_excess_share_and_decision_rules)."""
    from types import SimpleNamespace as F

    opt = cl.CloseLoopOptions()
    base = F(bic=1000.0, significance={})
    disc = F(bic=900.0, significance={"excess_q_share": 0.8})
    good = F(bic=950.0, significance={"z": 8.0, "excess_q_share": 0.7})
    nested = F(bic=900.0)
    assert cl._decide(base, disc, good, nested, opt, 0.8) == "library_profile"
    assert cl._decide(base, disc, good, nested, opt, 0.2) == "unattributed"
    tg = F(phase_times_s={"first_motion_s": -1.2, "ramp_clear_s": 0.0})
    pulse = {"tipoff_center_s": -0.05, "tipoff_width_s": 0.1}
    assert cl.active_window_s("tipoff_moment", pulse, tg) == pytest.approx((-0.35, 0.25))
    assert cl.active_window_s("chute_downdraft", {}, tg) == (-1.2, 0.0)
    assert cl.active_window_s("cg_offset", {}, tg) is None
    t = np.linspace(-1.0, 2.0, 301)
    g = np.where(np.abs(t) < 0.2, 1.0, 0.0)
    gain = {"total": float(g.sum()), "_t": t, "_gain": g}
    assert cl.window_share(gain, (-0.35, 0.25)) == pytest.approx(1.0)
    assert cl.window_share(gain, (1.0, 2.0)) == 0.0
    assert cl.window_share(gain, None) == 0.0


def _lm_result(v, cost, converged=False, status=0) -> cl.LMResult:
    """A stand-in LM end point at ``v`` with ``cost`` (no problem solved)."""
    ev = fit.Evaluation(
        e=np.zeros(3),
        jac=np.zeros((3, 1)),
        channels=None,
        valid=None,
        events=None,
        status=status,
        steps=0,
    )
    return cl.LMResult(np.array(v, float), ev, cost, 3, 4, "", converged, {}, None)


def test_amplitude_ladder_continues_the_cheapest_probe():
    """The ladder starts lie along the projected direction at the stated levels (both signs, the
    projection's first; none on top of the projected start); the cheapest usable probe is run on
    only when it beats the projected refit, and the cheaper end point is kept."""
    starts = cl.ladder_starts(np.array([0.3]), (2.0, 4.0))
    assert [float(x[0]) for x in starts] == [2.0, -2.0, 4.0, -4.0]
    assert [float(x[0]) for x in cl.ladder_starts(np.array([2.2]), (2.0, 4.0))] == [-2.0, 4.0, -4.0]
    flat = cl.ladder_starts(np.zeros(2), (2.0,))
    np.testing.assert_allclose(flat[0], [np.sqrt(2.0), np.sqrt(2.0)])

    # cost of a start at amplitude a (one coordinate): a basin at +4, a failed solve at -4
    def probe(vs, label, n):
        a = float(vs[0])
        return _lm_result(vs, 50.0 + (a - 4.0) ** 2, status=1 if a < -3 else 0)

    ran = []

    def run(vs, label):
        ran.append(float(vs[0]))
        return _lm_result([3.9], 40.0, converged=True)

    rc = _lm_result([0.3], 100.0, converged=True)
    out, n_eval = cl._ladder_refit(
        rc, np.zeros(1), np.array([0.3]), [0], (2.0, 4.0), 3, run, "x", probe
    )
    assert ran == [4.0] and out.cost == 40.0 and n_eval == 4 * 4 + 4
    # no probe beats the projected refit: it is kept, nothing run on
    ran.clear()
    cheap = _lm_result([0.3], 10.0, converged=True)
    out, _ = cl._ladder_refit(
        cheap, np.zeros(1), np.array([0.3]), [0], (2.0, 4.0), 3, run, "x", probe
    )
    assert out is cheap and ran == []


def test_width_ladder_keeps_the_impulse():
    """The width starts scale the pulse's width by the factors within its bounds and divide the
    amplitude by the same ratio (amplitude x width, the impulse, kept); an effect without a
    width has none; the cheapest usable probe is run on only when it beats the refit."""
    assert (
        cl.width_indices("rate_gyro_bias") == []
        and cl.width_starts(np.zeros(cl.N_ALL), "rate_gyro_bias", (0.5, 2.0)) == []
    )
    assert len(cl.width_indices("tipoff_moment")) == 1
    assert len(cl.width_indices("chute_axial_force")) == 1
    (wi,) = cl.width_indices("tipoff_moment")
    (ai,) = cl.amplitude_indices("tipoff_moment")
    scale_w = cl._SCALE[wi - cl.N_BASE]
    v = cl.initial_v(np.zeros(cl.N_BASE))
    v[ai], v[wi] = 2.0, 0.2 / scale_w  # 4e4 lbf ft, 0.2 s wide
    half, double = cl.width_starts(v, "tipoff_moment", (0.5, 2.0))
    assert half[wi] * scale_w == pytest.approx(0.1) and half[ai] == pytest.approx(4.0)
    assert double[wi] * scale_w == pytest.approx(0.4) and double[ai] == pytest.approx(1.0)
    for s in (half, double):
        others = [i for i in range(cl.N_ALL) if i not in (wi, ai)]
        np.testing.assert_array_equal(s[others], v[others])
    # at the upper bound (0.6 s) the doubling is clipped there, the ratio that of the clip
    v[wi] = 0.4 / scale_w
    (half, clipped) = cl.width_starts(v, "tipoff_moment", (0.5, 2.0))
    assert clipped[wi] * scale_w == pytest.approx(0.6) and clipped[ai] == pytest.approx(2.0 / 1.5)
    v[wi] = 0.6 / scale_w
    assert len(cl.width_starts(v, "tipoff_moment", (0.5, 2.0))) == 1  # x2 is the width itself

    v[wi] = 0.13 / scale_w
    rc = _lm_result(v, 100.0, converged=True)
    # a basin at 0.26 s (the doubled width), the halved one worse than the refit
    probe = lambda vs, label, n: _lm_result(vs, 50.0 + 1e3 * abs(vs[wi] * scale_w - 0.26))  # noqa: E731
    ran = []

    def run(vs, label):
        ran.append(float(vs[wi] * scale_w))
        return _lm_result(vs, 45.0, converged=True)

    out, n_eval = cl._width_refit(rc, "tipoff_moment", (0.5, 2.0), 8, run, probe)
    assert ran == [pytest.approx(0.26)] and out.cost == 45.0 and n_eval == 2 * 4 + 4
    ran.clear()
    cheap = _lm_result(v, 10.0, converged=True)
    out, _ = cl._width_refit(cheap, "tipoff_moment", (0.5, 2.0), 8, run, probe)
    assert out is cheap and ran == []


def test_baseline_runs_both_stage_sequences_and_keeps_the_lower(monkeypatch, capsys) -> None:
    """The close-loop baseline runs fit.DEFAULT_STAGES and fit.ALTERNATIVE_STAGES from the same
    start, the shared inflation stage once, and keeps the lower joint-weighted end cost (the LM
    replaced by a stand-in whose end residual depends on the stages run before)."""
    from types import SimpleNamespace as F

    from cpasjax.close_loop import effect_fit

    target = fit.target_from_flight(cj.load_flight(FLIGHTS / "CDT39"), stride=8)
    n_res = fit.stage_weights(target, "joint").size
    calls = []

    def fake_lm(problem, v, cols, w, *, name, **kw):
        calls.append(name)
        v = np.append(v, len(calls))  # the path of stages taken so far
        scale = {"baseline 3-joint": 2.0 if "baseline 2-aero" not in calls else 1.0}
        ev = F(e=np.full(n_res, scale.get(name, 3.0) / (1 + ("2-aero" in name))), status=0)
        ev.finite = lambda: True
        return F(v=v, ev=ev, evaluations=1)

    monkeypatch.setattr(effect_fit, "lm", fake_lm)
    opt = cl.CloseLoopOptions(verbose=True)
    v, ev, _, n = effect_fit._baseline_fit(None, target, np.zeros(0), opt, None)
    assert calls == [
        "baseline 1-inflation",
        "baseline 3-joint",
        "baseline 2-aero",
        "baseline 3-joint",
    ]  # inflation once, then each sequence's own stages
    assert n == 4
    assert list(v) == [1, 3, 4]  # the paper's sequence: inflation, aero, its joint stage
    assert float(ev.e[0]) == 1.0
    assert "(taken)" in capsys.readouterr().out
    calls.clear()
    one = dataclasses.replace(opt, baseline_stages=False)
    v1, _, _, _ = effect_fit._baseline_fit(None, target, np.zeros(0), one, None)
    assert calls == ["baseline joint"] and list(v1) == [1]
