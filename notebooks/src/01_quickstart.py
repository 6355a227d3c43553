# %% [markdown]
# # 01 — Quick start: simulate a shipped flight, fit it, look at the pitch-plane match
#
# Uses only the public `cpasjax` API. The massless ("simple") line model keeps this notebook fast;
# pass `line="lumped"` for the lumped-mass lines (same parameters, loads with line dynamics).

# %%
import matplotlib.pyplot as plt
import numpy as np

import cpasjax as cj
from cpasjax import fit

fl = cj.load_flight("../flights/CDT39")
print(fl.test_id, fl.configuration, fl.table1)
print({k: round(v, 3) for k, v in fl.events.items()})

# %% [markdown]
# ## Simulate with the paper's Table 2 values and the nominal inflation parameters

# %%
p_nom = cj.nominal_params_for(fl)
sol = cj.simulate(fl, p_nom, line="massless")
print("status:", sol.status_message())
print({k: round(float(v), 3) for k, v in sol.events.items()})
print({k: round(float(v), 2) for k, v in sol.outputs.items()})

# %% [markdown]
# ## Fit: staged Levenberg-Marquardt with forward-mode sensitivities

# %%
res = fit.fit(fl, options=fit.FitOptions(line="massless", verbose=False))
print(res.converged, res.message, f"{res.wall_s:.1f} s")
for k in cj.PARAM_NAMES:
    s = res.sigmas[k]
    print(f"{k:18s} {res.values[k]:10.4f} +- {s if s is None else round(s, 4)}")
print("RMS:", {k: round(v, 3) for k, v in res.rms.items()})
sol_fit = cj.simulate(fl, res.params, line="massless")

# %% [markdown]
# ## BET vs nominal vs fit

# %%
t = fl.bet.time_s
fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
for ax, k, lab in ((axs[0], "pitch_deg", "pitch, deg"), (axs[1], "q_dps", "pitch rate, deg/s")):
    ax.plot(t, np.where(fl.bet.mask[k], fl.bet.values[k], np.nan), ".", ms=2, c="0.5", label="BET")
    ax.plot(sol.t_s, sol.channels[k], label="nominal (Table 2)")
    ax.plot(sol_fit.t_s, sol_fit.channels[k], label="fit")
    ax.set_ylabel(lab)
    ax.grid(alpha=0.3)
axs[0].legend()
axs[1].set_xlabel("time from ramp clear, s")

# %% [markdown]
# ## The pitch vs pitch-rate domain with the logic window (the paper's primary criterion)

# %%
sysm = cj.system()
(p0, p1), (q0, q1) = np.asarray(sysm.pitch_box_deg), np.asarray(sysm.rate_box_dps)
fig, ax = plt.subplots(figsize=(6, 5))
ax.plot(fl.bet.values["pitch_deg"], fl.bet.values["q_dps"], ".", ms=2, c="0.5", label="BET")
ax.plot(sol_fit.channels["pitch_deg"], sol_fit.channels["q_dps"], label="fit")
ax.add_patch(plt.Rectangle((p0, q0), p1 - p0, q1 - q0, fill=False, ec="tab:red", lw=1.5))
ax.set_xlabel("pitch, deg")
ax.set_ylabel("pitch rate, deg/s")
ax.legend()
ax.grid(alpha=0.3)
assert res.rms["pitch_deg"] < 1.0
