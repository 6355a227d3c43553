# %% [markdown]
# # 03 — A Monte Carlo dispersion study of the separation window
#
# Before a drop test the team disperses the aircraft deck angle and pitch-rate profile, the
# inflation and aero parameters, mass and CG and the separation lag, and looks at how often the
# mated vehicle enters the smart-separation window and how the PTV is handed over (paper Secs. II,
# VI.A). Two studies of 512 cases each (CDT39 conditions, the default dispersion file), massless
# lines to keep the notebook quick; `line="lumped"` gives the same study with line dynamics.

# %%
import json
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import cpasjax as cj
from cpasjax import montecarlo as mc

FLIGHT = "../flights/CDT39"
N = 512
work = Path(tempfile.mkdtemp(prefix="cpasjax_mc_"))
nominal = mc.run_montecarlo(FLIGHT, work / "nominal", n=N, seed=1, line="massless",
                            batch=512, plots=False)
print(json.dumps({k: nominal[k] for k in ("counts", "failures_by_reason",
                                          "window_entry_fraction", "handover_class_fractions")},
                 indent=1))

# %% [markdown]
# ## Window-entry states and hand-over classes
#
# `cj.load_montecarlo` reads the run folder back into memory: `.cases` (cases.csv as a pandas
# DataFrame, one row per case: the drawn inputs, event times in s from the case's ramp clear, the
# window-entry state, the hand-over angle of attack and class, the solver status),
# `.trajectories` (pitch and pitch rate of the first cases as an xarray Dataset, case x time)
# and `.summary` (summary.json, every fraction with its Wilson 95 % interval).

# %%
run = cj.load_montecarlo(work / "nominal")
cases = run.cases
ci = run.summary["confidence_intervals_95"]["handover_class_fractions"]
fig, ax = plt.subplots(figsize=(6, 5))
for c, color in mc.CLASS_COLOR.items():
    sel = cases[cases["handover_class"] == c]
    lo, hi = ci.get(c) or (np.nan, np.nan)
    ax.scatter(sel["window_entry_pitch_deg"], sel["window_entry_q_dps"], s=5, color=color,
               label=f"{c} ({len(sel) / len(cases):.0%}, 95 % CI {lo:.0%}-{hi:.0%})")
ax.add_patch(plt.Rectangle((-11, 5), 13, 70, fill=False, ec="tab:red", label="logic window"))
ax.set_xlabel("window-entry pitch, deg")
ax.set_ylabel("window-entry pitch rate, deg/s")
ax.legend(fontsize=8)
ax.grid(alpha=0.3)

# %% [markdown]
# ## Separation time and hand-over angle

# %%
fig, axs = plt.subplots(1, 2, figsize=(10, 3.5))
axs[0].hist(cases["physical_separation_s"].dropna(), bins=40)
axs[0].set_xlabel("physical separation, s after ramp clear")
axs[1].hist(cases["handover_alpha_deg"].dropna(), bins=40)
for a in (90, 150):
    axs[1].axvline(a, color="k", lw=0.8)
axs[1].set_xlabel("|alpha| of the capsule at hand-over, deg (90 / 150: class limits)")
for ax in axs:
    ax.grid(alpha=0.3)
print("physical separation percentiles (s):", nominal["physical_separation_s"])

# %% [markdown]
# ## Pitch histories of the first cases (xarray)

# %%
tr = run.trajectories
fig, ax = plt.subplots(figsize=(8, 3.5))
for case in tr["case"].values[:32]:
    ax.plot(tr["time_s"], tr["pitch_deg"].sel(case=case), lw=0.6, alpha=0.6)
ax.set_xlabel(f"time, {tr['time_s'].attrs['units']}")
ax.set_ylabel(f"pitch, {tr['pitch_deg'].attrs['units']}")
ax.set_title(f"{tr.attrs['flight']}: pitch of {min(32, tr.sizes['case'])} dispersed cases")
ax.grid(alpha=0.3)

# %% [markdown]
# ## Widen one dispersion: the aircraft pitch-rate dispersion factor 0.7-1.3 -> 0.4-1.6
#
# Same seed, so every case draws the same uniforms: only the widened input moves.

# %%
disp = json.loads(mc.default_dispersions_text())
var = disp["variables"]["ac_rate_factor"]
print("default:", var)
var_w = dict(var)
for key in ("range", "25kft", "35kft"):
    if key in var_w and isinstance(var_w[key], list):
        var_w[key] = [0.4, 1.6]
disp["variables"]["ac_rate_factor"] = var_w
path = work / "wide.json"
path.write_text(json.dumps(disp))
wide = mc.run_montecarlo(FLIGHT, work / "wide", n=N, seed=1, line="massless", dispersions=path,
                         batch=512, plots=False)
print(f"{'':22s} {'window entry':>12s} {'apex fwd':>9s} {'heat shield':>11s} {'over-rot.':>9s}"
      f" {'sep p50 s':>9s} {'sep p99 s':>9s}")
for name, s in (("default dispersions", nominal), ("wide ac-rate factor", wide)):
    h = s["handover_class_fractions"]
    print(f"{name:22s} {s['window_entry_fraction']['of_all_cases']:12.3f} "
          f"{h['apex_forward']:9.3f} {h['heat_shield_forward']:11.3f} {h['over_rotating']:9.3f}"
          f" {s['physical_separation_s']['p50']:9.3f} {s['physical_separation_s']['p99']:9.3f}")
assert nominal["counts"]["cases"] == wide["counts"]["cases"] == N

# %% [markdown]
# ## A crosswind study in 6-DOF
#
# The same in-plane dispersions plus a crosswind of 0-30 ft/s from any direction, run in the
# 6-DOF model (`dof=6`; the planar model refuses lateral dispersions). The lateral miss at
# hand-over (the PTV's y, ft) follows the lateral part of the air velocity; the in-plane part of
# the wind (head or tail) moves the dynamic pressure and with it the separation time. Same seed:
# the in-plane draws are those of the first cases of the default study.

# %%
N6 = 64
disp6 = json.loads(mc.default_dispersions_text())
disp6["variables"]["crosswind_speed_fps"] = {
    "mode": "absolute", "distribution": "uniform", "range": [0.0, 30.0]}
disp6["variables"]["crosswind_from_deg"] = {
    "mode": "absolute", "distribution": "uniform", "range": [0.0, 360.0]}
path6 = work / "crosswind.json"
path6.write_text(json.dumps(disp6))
cross = mc.run_montecarlo(FLIGHT, work / "crosswind", n=N6, seed=1, line="massless", dof=6,
                          dispersions=path6, batch=N6, plots=False)
c6 = cj.load_montecarlo(work / "crosswind").cases
# lateral air velocity from the right: the crosswind's component across the heading
w_lat = c6["crosswind_speed_fps"] * np.sin(np.radians(c6["crosswind_from_deg"]))
fig, axs = plt.subplots(1, 2, figsize=(10, 3.8))
for c, color in mc.CLASS_COLOR.items():
    sel = c6["handover_class"] == c
    axs[0].scatter(w_lat[sel], c6["handover_y_ft"][sel], s=8, color=color,
                   label=c.replace("_", " "))
axs[0].set_xlabel("lateral air velocity from the right, ft/s")
axs[0].set_ylabel("lateral miss at hand-over (PTV y, + right), ft")
axs[0].legend(fontsize=8)
base = cases.iloc[:N6]
axs[1].scatter(base["physical_separation_s"], c6["physical_separation_s"], s=8)
lim = [np.nanmin(base["physical_separation_s"]), np.nanmax(base["physical_separation_s"])]
axs[1].plot(lim, lim, "k", lw=0.8)
axs[1].set_xlabel("physical separation, planar, still air, s")
axs[1].set_ylabel("physical separation, 6-DOF, crosswind, s")
for ax in axs:
    ax.grid(alpha=0.3)
fig.tight_layout()
ok = np.isfinite(c6["handover_y_ft"]) & np.isfinite(w_lat)
slope = np.polyfit(w_lat[ok], c6["handover_y_ft"][ok], 1)[0]
print(f"lateral miss: {slope:.2f} ft per ft/s of lateral air velocity; "
      f"window entered {cross['window_entry_fraction']['of_all_cases']:.3f} of {N6} cases")
assert cross["counts"]["cases"] == N6
