# %% [markdown]
# # 04 — Close the loop on a shipped flight: residual -> missing effect -> refit
#
# A best fit that leaves a structured residual is telling what the model lacks. This notebook fits
# CDT39, looks at where the residual concentrates, projects it onto the sensitivities of the
# candidate effects, fits a generic spline pitch moment as a discrepancy, and selects an effect by
# BIC (reduced settings to keep it quick: every 2nd BET frame, massless lines).

# %%
import matplotlib.pyplot as plt
import numpy as np

from cpasjax import close_loop as cl
from cpasjax import fit

target = fit.target_from_flight("../flights/CDT39", stride=2)
opts = cl.CloseLoopOptions(line="massless", max_iter=6, n_candidates=2, verbose=False)
res = cl.close_loop(target, options=opts)
print("identified:", res.identified_effect)
print("baseline RMS:", {k: round(v, 3) for k, v in res.baseline.rms.items()})
print("augmented RMS:", {k: round(v, 3) for k, v in res.augmented.rms.items()})

# %% [markdown]
# ## Evidence: projections of the baseline residual onto each candidate's sensitivities

# %%
for name, d in sorted(res.projection.items(), key=lambda kv: -kv[1]["fraction"]):
    print(f"{name:24s} predicted chi2 reduction {d['predicted_chi2_reduction']:9.1f} "
          f"({d['fraction']:6.1%})")
shape = res.discrepancy_shape
print("discrepancy (spline pitch moment): peak", round(shape["peak_lbf_ft"]), "lbf ft at t-RC",
      round(shape["peak_time_s"], 3), "s; fixes most:", shape["fixes_channel"])

# %% [markdown]
# ## Where the residual concentrates (per segment between events, sigma units)

# %%
segs = list(res.analysis["segments_s"])
print(f"{'channel':14s}" + "".join(f"{s:>14s}" for s in segs) + "   (share of chi2, mean residual)")
for c, d in res.analysis["per_channel"].items():
    cells = "".join(f"{d['segments'][s]['share']:7.0%} {d['segments'][s]['mean_std']:+5.1f}"
                    for s in segs)
    print(f"{c:14s}{cells}   densest: {d['densest']}")
print("q residual spectrum after ramp clear:", res.analysis["q_spectrum"])

# %% [markdown]
# ## Candidates: BIC and RMS

# %%
print(f"{'model':24s} {'BIC':>12s} {'q RMS':>8s} {'pitch RMS':>10s}")
for f in [res.baseline] + res.candidates + [res.discrepancy]:
    print(f"{f.name:24s} {f.bic:12.1f} {f.rms['q_dps']:8.3f} {f.rms['pitch_deg']:10.3f}")
assert res.augmented.rms["q_dps"] <= res.baseline.rms["q_dps"] + 1e-9
