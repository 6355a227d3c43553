# %% [markdown]
# # 04 — Close the loop on a shipped flight: residual -> missing effect -> refit
#
# A best fit that leaves a structured residual is telling what the model lacks. This notebook fits
# CDT39, looks at where the residual concentrates, projects it onto the sensitivities of the
# candidate effects, fits a generic spline pitch moment + normal force as a discrepancy, selects an
# effect by BIC and checks that it is adequate (the discrepancy fitted on top of it finds nothing
# more). Reduced settings to keep it quick: every 2nd BET frame, massless lines.

# %%
import matplotlib.pyplot as plt
import numpy as np

from cpasjax import close_loop as cl
from cpasjax import fit

target = fit.target_from_flight("../flights/CDT39", stride=2)
opts = cl.CloseLoopOptions(
    line="massless", max_iter=6, n_candidates=2, strict=False, verbose=False
)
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
print("discrepancy: moment peak", round(shape["peak_lbf_ft"]), "lbf ft at t-RC",
      round(shape["peak_time_s"], 3), "s; normal force peak", round(shape["force_peak_lbf"]),
      "lbf at t-RC", round(shape["force_peak_time_s"], 3), "s; fixes most:",
      shape["fixes_channel"])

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
print(f"{'model':38s} {'BIC':>12s} {'q RMS':>8s} {'pitch RMS':>10s}")
nested = [res.nested] if res.nested is not None else []
for f in [res.baseline] + res.candidates + [res.discrepancy] + nested:
    print(f"{f.name:38s} {f.bic:12.1f} {f.rms['q_dps']:8.3f} {f.rms['pitch_deg']:10.3f}")
assert res.augmented.rms["q_dps"] <= res.baseline.rms["q_dps"] + 1e-9

# %% [markdown]
# ## The fitted discrepancy: when, how large, which channel

# %%
fig, axs = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True)
axs[0].plot(shape["t_s"], np.asarray(shape["moment_lbf_ft"]) / 1e3)
axs[0].set_ylabel("pitch moment, 1000 lbf ft")
axs[1].plot(shape["t_s"], shape["force_lbf"])
axs[1].set_ylabel("normal force, lbf")
axs[1].set_xlabel("t - ramp clear, s")
for ax in axs:
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="0.5", ls=":")
plt.tight_layout()

# %% [markdown]
# ## The shipped reconstructions, declared model and with the tip-off moment (`cj.load_fit`)
#
# `fits/results/` holds the full-BET fits of `fits/reconstruct_all.py` (lumped line where rerun).
# `cj.load_fit` reads a fit.json back: parameters, honest and white sigmas, the effect, the line.

# %%
import cpasjax as cj

declared = cj.load_fit("../fits/results/CDT39.json", flight="../flights/CDT39")
with_tipoff = cj.load_fit("../fits/results/CDT39_tipoff_moment.json", flight="../flights/CDT39")
effect_cols = with_tipoff.to_dataframe()[["value", "sigma"]].add_suffix(f" ({with_tipoff.effect})")
table = declared.to_dataframe()[["paper_name", "unit", "value", "sigma"]].join(effect_cols, how="outer")
print(f"declared: {declared.line} line, converged {declared.converged}; with effect: "
      f"{with_tipoff.line} line, converged {with_tipoff.converged}")
table
