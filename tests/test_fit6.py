"""The 6-DOF fit (``fit --dof 6``, ``FitOptions(dof=6)``, issue 16): a 6-DOF target carries the
lateral BET columns its flight has, with their sigmas; the residual, its blocks and the stage
weights follow the target's channels; a planar simulator refuses a 6-DOF target; the CLI refuses
effects and lateral inputs where they cannot go. The fit itself (its own compiled 6-DOF
forward-mode Jacobian, ~6-8 min cold) recovers the parameters of a synthetic crosswind flight in
``make test-full``."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import cpasjax as cj
from cpasjax import fit, fit_cli

FLIGHTS = Path(__file__).parent.parent / "flights"


def _with_lateral_columns(tmp_path: Path) -> Path:
    """CDT39 with BET columns r_dps (its own sigma in meta.json) and vy_fps (no sigma given)."""
    d = tmp_path / "CDT39"
    shutil.copytree(FLIGHTS / "CDT39", d)
    with (d / "bet.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    rows[0] += ["r_dps", "vy_fps"]
    for k, r in enumerate(rows[1:]):
        r += ["" if k == 3 else f"{0.01 * k:.2f}", f"{-0.02 * k:.2f}"]
    with (d / "bet.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    meta = json.loads((d / "meta.json").read_text())
    meta["sensors"]["r_dps"] = {"sigma": 0.4}
    (d / "meta.json").write_text(json.dumps(meta, indent=1))
    return d


def test_six_dof_target_channels_sigmas_and_weights(tmp_path):
    d = _with_lateral_columns(tmp_path)
    t3 = fit.target_from_flight(d)
    t6 = fit.target_from_flight(d, dof=6)
    assert t3.channels == fit.CHANNELS and t3.dof == 3
    assert t6.channels == fit.CHANNELS + ("r_dps", "vy_fps") and t6.dof == 6
    n = t6.n_frames
    np.testing.assert_array_equal(t6.values[: len(fit.CHANNELS)], t3.values)
    ir, iv = t6.channels.index("r_dps"), t6.channels.index("vy_fps")
    assert np.all(t6.sigma[ir, :n] == 0.4)  # meta.json's own
    vz_sigma = cj.load_flight(d).sensors["vz_fps"]
    assert np.all(t6.sigma[iv, :n] == vz_sigma)  # none given: the in-plane one's
    assert not t6.present[ir, 3] and t6.present[ir, 4] and t6.values[ir, 4] == 0.04
    # the residual's layout follows the channels: weights, blocks
    w = fit.stage_weights(t6, "joint")
    assert w.size == len(t6.channels) * t6.t_s.size + len(fit.EVENTS)
    wr = w[ir * t6.t_s.size : (ir + 1) * t6.t_s.size]
    wq = w[1 * t6.t_s.size : 2 * t6.t_s.size]
    both = t6.present[ir] & t6.present[1]
    assert both.sum() > 100
    np.testing.assert_array_equal(wr[both], wq[both])  # the yaw rate weighted as the pitch rate
    blocks = fit.residual_blocks(w.size, t6.channels)
    assert [b[2] for b in blocks] == list(t6.channels) + ["events"]
    with pytest.raises(ValueError, match="pass the target's channels"):
        fit.residual_blocks(w.size)
    # a planar simulator cannot take a 6-DOF target (and the other way round)
    with pytest.raises(ValueError, match="dof 6"):
        fit.make_problem(t6, fit.FitOptions(dof=3))
    with pytest.raises(ValueError, match="dof 3"):
        fit.make_problem(t3, fit.FitOptions(dof=6))
    # a template with the lateral channels a planar BET lacks (for synthetic 6-DOF flights)
    tmpl = fit.with_lateral_channels(fit.target_from_flight(FLIGHTS / "CDT39", dof=6))
    assert tmpl.channels == fit.CHANNELS + fit.LATERAL_CHANNELS
    ip = tmpl.channels.index("pitch_deg")
    assert np.array_equal(tmpl.present[-1], tmpl.present[ip]) and np.isnan(tmpl.values[-1]).all()
    with pytest.raises(ValueError, match="6-DOF target"):
        fit.with_lateral_channels(t3)
    more = fit.with_lateral_channels(t6)  # the ones its BET lacks
    assert more.channels == t6.channels + ("roll_deg", "yaw_deg", "p_dps", "ay_g")
    with pytest.raises(ValueError, match="named twice"):
        fit.with_lateral_channels(fit.target_from_flight(FLIGHTS / "CDT39", dof=6), ["ay_g"] * 2)
    # a problem bound to another layout is refused by the fit, before anything is compiled
    p3 = fit.make_problem(t3, fit.FitOptions(dof=3))
    with pytest.raises(ValueError, match="was not made for this target"):
        fit.check_problem(p3, t6)
    with pytest.raises(ValueError, match="dof must be 3"):
        cj.conditions_from_flight(d, dof=5)


def test_fit_cli_refuses_what_the_model_cannot_take(tmp_path, capsys):
    d = _with_lateral_columns(tmp_path)
    out = tmp_path / "out"
    rc = fit_cli.main([str(d), "--out", str(out), "--dof", "6", "--effect", "tipoff_moment"])
    assert rc == 2 and "effects are planar" in capsys.readouterr().err
    rc = fit_cli.main([str(d), "--out", str(out), "--wind-fps", "0,10,0"])
    err = capsys.readouterr().err
    assert rc == 2 and "--wind-fps" in err and "--dof 6" in err
    rc = fit_cli.main([str(d), "--out", str(out), "--aircraft-roll-deg", "3"])
    err = capsys.readouterr().err
    assert rc == 2 and "--aircraft-roll-deg" in err
    assert not out.exists()


@pytest.mark.extended  # its own compiled program: the 6-DOF forward-mode Jacobian
def test_six_dof_fit_recovers_a_crosswind_flight():
    """A synthetic CDT39 made by the 6-DOF model with a 15 ft/s crosswind from the right and
    every lateral channel (noise at the in-plane sigmas), fitted with the crosswind known: the
    free parameters come back within 3 of their stated sigmas, and the lateral channels are
    matched to their noise. Measured 2026-12-22: cmq z +0.96, KCm_ptv z -0.90 (sigmas 0.0056,
    0.0020), every RMS at its sigma; the planar fit of the same in-plane data, blind to the
    crosswind: z +1.89 / -2.00 with 6x / 5x larger sigmas and pitch RMS 0.136 deg against 0.1."""
    base = fit.with_lateral_channels(fit.target_from_flight(FLIGHTS / "CDT39", dof=6))
    cond = cj.config.with_wind(base.conditions, wind_fps=np.array([0.0, -15.0, 0.0]))
    import dataclasses

    template = dataclasses.replace(base, conditions=cond)
    opt = fit.FitOptions(dof=6, verbose=False, model_form=False, start_search=False)
    problem = fit.make_problem(template, opt)
    truth = base.nominal
    import equinox as eqx

    truth = eqx.tree_at(
        lambda p: (p.cmq, p.kcm_ptv), truth, (truth.cmq + 0.3, truth.kcm_ptv * 1.04)
    )
    data = fit.synthetic_target(template, truth, seed=3, problem=problem)
    res = fit.fit(data, start=base.nominal, free=["cmq", "kcm_ptv"], options=opt)
    assert int(res.status) == 0
    for k, v in (("cmq", float(truth.cmq)), ("kcm_ptv", float(truth.kcm_ptv))):
        assert abs(res.values[k] - v) <= 3.0 * res.sigmas[k], (k, res.values[k], v, res.sigmas[k])
    for c in ("r_dps", "vy_fps", "yaw_deg"):
        i = data.channels.index(c)
        assert res.rms[c] < 1.5 * float(np.median(data.sigma[i, : data.n_frames])), (c, res.rms)
