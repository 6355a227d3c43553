# %% [markdown]
# # 02 — Exact sensitivities of the extraction-separation sequence
#
# The paper's reconstruction starts with a sensitivity analysis of which parameters matter for the
# mated vehicle's motion (Sec. II.C). With a differentiable simulator the sensitivities are exact
# (forward-mode through the diffrax solve, across lock release, ramp clear and separation) and take
# one call. This notebook uses only the public `cpasjax` API.

# %%
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import cpasjax as cj

fl = cj.load_flight("../flights/CDT39")
cond = cj.conditions_from_flight(fl)
p0 = cj.nominal_params_for(fl)
# forward-mode adjoint; the 100 Hz command quantisation off so that the separation time is smooth
sim = cj.make_simulator(
    fl.configuration, cj.sim_options("massless", adjoint="forward", quantize_command=False)
)
ts, n = cj.pad_grid(fl.bet.time_s, 1024)
names = cj.PARAM_NAMES
print({k: float(getattr(p0, k)) for k in names})

# %% [markdown]
# ## Outputs as a function of the parameter vector

# %%
OUT = ("window_entry_pitch_deg", "window_entry_q_dps", "min_pitch_deg", "max_q_dps",
       "physical_separation_s", "handover_alpha_deg", "peak_line_load_lbf")


def vec(p):
    return jnp.stack([getattr(p, k) for k in names])


def unvec(v):
    return cj.Params(**{k: v[i] for i, k in enumerate(names)})


def outputs(v):
    """Scalar outputs, and the pitch and pitch-rate histories on the BET frames."""
    s = sim(unvec(v), cond, ts)
    o = dict(s.outputs, physical_separation_s=s.events["physical_separation_s"])
    return jnp.stack([o[k] for k in OUT]), s.channels["pitch_deg"], s.channels["q_dps"]


# two compiled functions for the whole notebook: the outputs, and their forward-mode Jacobian
f_out = jax.jit(outputs)
jac_out = jax.jit(jax.jacfwd(outputs))
v0 = vec(p0)
y0, pitch0, q0 = f_out(v0)
J, Jpitch, Jq = (np.asarray(a) for a in jac_out(v0))
for k, y in zip(OUT, np.asarray(y0)):
    print(f"{k:24s} {y:10.3f}")

# %% [markdown]
# ## Normalised sensitivity table
# Change of each output for a change of each parameter by its typical spread (10 % of the nominal
# value; 0.05 s for the inflation start; 1.0 for the two Cmq values, which straddle zero).

# %%
scale = np.array([0.1 * abs(float(getattr(p0, k))) for k in names])
scale[names.index("t_inflation_s")] = 0.05
scale[names.index("cmq_wake")] = 1.0
scale[names.index("cmq")] = 1.0
S = J * scale[None, :]
header = f"{'output':24s}" + "".join(f"{k:>17s}" for k in names)
print(header)
for i, k in enumerate(OUT):
    print(f"{k:24s}" + "".join(f"{x:17.3f}" for x in S[i]))

# %% [markdown]
# ## Tornado plot: window-entry pitch rate and minimum pitch

# %%
fig, axs = plt.subplots(1, 2, figsize=(11, 4))
for ax, k in zip(axs, ("window_entry_q_dps", "min_pitch_deg")):
    i = OUT.index(k)
    order = np.argsort(np.abs(S[i]))
    ax.barh(np.array(names)[order], S[i][order], color="tab:blue")
    ax.set_title(f"{k}: change per typical parameter spread")
    ax.grid(alpha=0.3)
fig.tight_layout()

# %% [markdown]
# ## d(pitch)/d(parameter) through the sequence

# %%
t = np.asarray(ts)[:n]
fig, ax = plt.subplots(figsize=(9, 4.5))
for j, k in enumerate(names):
    ax.plot(t, Jpitch[:n, j] * scale[j], label=k)
for ev in ("first_motion_s", "ramp_clear_s", "physical_separation_s"):
    ax.axvline(fl.events[ev], color="k", ls=":", lw=0.8)
ax.set_xlabel("time from ramp clear, s")
ax.set_ylabel("d pitch, deg per typical spread")
ax.legend(ncol=3, fontsize=8)
ax.grid(alpha=0.3)

# %% [markdown]
# ## Check a few entries against central finite differences

# %%
def f(v):
    return f_out(v)[0]


for k, h in (("cds_ft2", 1.0), ("cmq_wake", 0.05), ("kcm_ptv", 0.005)):
    j = names.index(k)
    e = np.zeros(len(names))
    e[j] = h
    fd = (np.asarray(f(v0 + e)) - np.asarray(f(v0 - e))) / (2 * h)
    for i, o in enumerate(OUT):
        print(f"d {o:24s}/d {k:10s}  AD {J[i, j]: .5e}   FD {fd[i]: .5e}")
    # smooth outputs agree to 2 %; max_q and the hand-over alpha are extremes / end values of
    # 100 Hz samples whose finite differences straddle sample switches, so they are only printed
    for o in ("window_entry_q_dps", "min_pitch_deg", "physical_separation_s", "peak_line_load_lbf"):
        i = OUT.index(o)
        assert abs(J[i, j] - fd[i]) <= 0.02 * abs(fd[i]) + 1e-9, (o, k, J[i, j], fd[i])

# %% [markdown]
# ## What the flight data can identify
# The singular values of the sigma-scaled Jacobian of the pitch and pitch-rate history (the
# primary fit objective) show how many parameter combinations the data determine. Directions with
# tiny singular values are the ones `cpasjax fit` flags as undetermined in `fit.json` (its
# correlation matrix shows the same trade-offs, e.g. CdS against the inflation start).

# %%
Jr = np.nan_to_num(np.concatenate([Jpitch[:n] / 0.1, Jq[:n] / 0.3])) * scale[None, :]
sv = np.linalg.svd(Jr, compute_uv=False)
print("singular values (per typical spread):", np.array2string(sv, precision=3))
_, _, vt = np.linalg.svd(Jr, full_matrices=False)
weak = vt[-1]
print("weakest combination:", {k: round(float(x), 3) for k, x in zip(names, weak)})
