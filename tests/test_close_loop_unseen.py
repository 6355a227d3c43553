"""Close the loop on flights the fitting model has not seen (issue 14), the full table.

Every case of ``cpasjax.synthetic.UNSEEN_CASES``: a synthetic CDT39 made with the finer model
(twice the lumped line nodes, ramp contacts x0.5 / x2, tolerances 1e-9, meta.json noise) and one
undeclared effect (or none), run through ``close_loop`` with its defaults (declared lumped line,
every library effect refitted, BIC under the residuals' noise model, significance gates). The
control must give "none"; each library effect, at two sizes and with a time profile other than
the library default, its name; the gust (outside the library) "unattributed". Where an effect is
named, the pitch-rate error in excess of the sensor noise is at least halved.

Extended (``make test-full``): 15-30 min per case on 2 cores; ``fits/close_loop_unseen.py``
writes the same table to fits/results/close_loop_unseen/table.md.
"""

from __future__ import annotations

from pathlib import Path

import pytest

import cpasjax as cj
from cpasjax import close_loop as cl
from cpasjax import fit, synthetic

FLIGHTS = Path(__file__).parent.parent / "flights"


@pytest.fixture(scope="module")
def setting():
    flight = cj.load_flight(FLIGHTS / "CDT39")
    template = fit.target_from_flight(flight, stride=2)
    truth = synthetic.table2_truth(flight)
    return template, truth, synthetic.FinerModel(), cl.make_ext_problem(template)


@pytest.mark.extended
@pytest.mark.parametrize("name", list(synthetic.UNSEEN_CASES))
def test_unseen_flight_verdict(setting, name):
    template, truth, finer, problem = setting
    case = synthetic.UNSEEN_CASES[name]
    seed = list(synthetic.UNSEEN_CASES).index(name)
    syn = finer.flight(template, truth, case.effects_pytree(), seed=seed, test_id=name)
    res = cl.close_loop(syn, options=cl.CloseLoopOptions(verbose=False), problem=problem)
    assert res.line == "lumped"
    ie = res.identified_effect
    share = cl.excess_share(res.baseline.rms, res.augmented.rms, cl.q_noise_dps(syn))
    print(f"{name}: {ie['name']} (expected {case.expect}), excess q removed {share:.0%}")
    assert ie["name"] == case.expect, ie
    if case.expect != "none":
        assert share >= 0.5, (res.baseline.rms, res.augmented.rms)
    else:
        assert res.augmented is res.baseline
