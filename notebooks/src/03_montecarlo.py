# %% [markdown]
# # 03 — A small Monte Carlo dispersion study of the separation window
#
# Before a drop test the team disperses the aircraft deck angle and pitch-rate profile, the
# inflation and aero parameters, mass and CG and the separation lag, and looks at how often the
# mated vehicle enters the smart-separation window and how the PTV is handed over (paper Secs. II,
# VI.A). Massless lines keep this notebook fast; the case count is kept modest for CI.

# %%
import json
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from cpasjax import montecarlo as mc

FLIGHT = "../flights/CDT39"
N = 256
work = Path(tempfile.mkdtemp(prefix="cpasjax_mc_"))
summary = mc.run_montecarlo(FLIGHT, work / "nominal", n=N, seed=1, line="massless", plots=False)
print(json.dumps({k: summary[k] for k in list(summary)[:8]}, indent=1, default=str)[:2000])

# %% [markdown]
# ## Window-entry states and hand-over classes

# %%
import csv

def read_cases(path):
    with open(path / "cases.csv") as fh:
        rows = list(csv.DictReader(fh))
    return rows

rows = read_cases(work / "nominal")
print(rows[0].keys())


def col(rows, k):
    out = []
    for r in rows:
        try:
            out.append(float(r[k]))
        except (KeyError, ValueError):
            out.append(np.nan)
    return np.array(out)


fig, ax = plt.subplots(figsize=(6, 5))
ax.scatter(col(rows, "window_entry_pitch_deg"), col(rows, "window_entry_q_dps"), s=8)
ax.add_patch(plt.Rectangle((-11, 5), 13, 70, fill=False, ec="tab:red"))
ax.set_xlabel("window-entry pitch, deg")
ax.set_ylabel("window-entry pitch rate, deg/s")
ax.grid(alpha=0.3)

# %% [markdown]
# ## Widen one dispersion: the aircraft pitch-rate dispersion factor 0.7-1.3 -> 0.4-1.6

# %%
disp = json.loads(mc.default_dispersions_text())
print({k: v for k, v in disp.items() if k != "variables"})
var = disp["variables"]["ac_rate_factor"]
print("before:", var)
var_w = dict(var)
for key in ("range", "25kft", "35kft"):
    if key in var_w and isinstance(var_w[key], list):
        var_w[key] = [0.4, 1.6]
disp["variables"]["ac_rate_factor"] = var_w
path = work / "wide.json"
path.write_text(json.dumps(disp))
wide = mc.run_montecarlo(FLIGHT, work / "wide", n=N, seed=1, line="massless", dispersions=path,
                         plots=False)
for name, s in (("nominal", summary), ("wide ac rate", wide)):
    print(name, {k: s[k] for k in s if "fraction" in k})
