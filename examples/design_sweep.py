# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # A design study: the (mu11, mu33) map of a flat circular canopy
#
# Eaton (AIAA 82-4113) concluded that the two main added-mass terms act in opposite ways on
# the large-disturbance stability of a parachute: the mean damping ratio and the period of
# the oscillation **increase with A11** (the transverse added mass) and **decrease with
# A33** (the axial added mass), so better measured added-mass values are needed. This
# example sweeps the two ratios `mu11` and `mu33` of the flat circular personnel canopy
# over a grid, draws the maps of the Table 1 metrics (class, mean damping ratio, period,
# limit-cycle amplitude) and checks the paper's four statements on them.
#
# Each case is the paper's Table 1 procedure (docs/model.md section 9): release pitched
# 30 deg with the vertical descent speed, integrate, and measure the mean damping ratio and
# period over the resolved cycles of theta(t). `pj.sweep` runs all the cases at compiled
# speed (the lane engine, sharded over one CPU device per core) and writes nothing itself;
# here the results go into the resumable sweep file of `paradyn sweep`, so that
# `paradyn plot-sweep` and any later script can read them.
#
# Run it with `python examples/design_sweep.py`. The figures go to
# `$PARADYN_EXAMPLE_OUT` (default `./example-output/design_sweep`);
# `PARADYN_EXAMPLE_QUICK=1` runs a 9 x 9 grid with 30 s records instead of 41 x 41 with
# 60 s records.

# %%
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)   # float64 is the caller's choice

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import paradyn_jax as pj  # noqa: E402  (before any JAX array: one CPU device per core)
from paradyn_jax.batch import file as sweep_file  # noqa: E402
from paradyn_jax.cli.demo import BASELINE  # noqa: E402
from paradyn_jax.report import trend_checks  # noqa: E402
from paradyn_jax.cli.sweep import plot_sweep_figure  # noqa: E402
from paradyn_jax.solver_config import SWEEP  # noqa: E402

QUICK = os.environ.get("PARADYN_EXAMPLE_QUICK", "") not in ("", "0")
OUT = os.environ.get("PARADYN_EXAMPLE_OUT") or os.path.join("example-output", "design_sweep")
os.makedirs(OUT, exist_ok=True)
pj.enable_compilation_cache()   # a second run loads the compiled engine from disk

# %% [markdown]
# ## The base design and the grid
#
# The baseline is the demo's: `mu11 = 0.2`, `mu33 = 0.4`, `Cmq = -0.08`
# (docs/model.md section 7). The grid spans `mu11` in [0, 0.5] and `mu33` in [0, 1], C order
# over (mu11, mu33), as `paradyn sweep --grid mu11=0:0.5:N --grid mu33=0:1:N` lays it out.

# %%
N = 9 if QUICK else 41
T1 = 30.0 if QUICK else 60.0        # s, record length of every case
THETA0 = 30.0                       # deg, release pitch

system = pj.personnel("flat_circular", **BASELINE)
mu11_axis = np.linspace(0.0, 0.5, N)
mu33_axis = np.linspace(0.0, 1.0, N)
g11, g33 = np.meshgrid(mu11_axis, mu33_axis, indexing="ij")
cases = {"mu11": g11.reshape(-1), "mu33": g33.reshape(-1)}
grid = {"axes": [{"name": "mu11", "start": 0.0, "stop": 0.5, "n": N},
                 {"name": "mu33", "start": 0.0, "stop": 1.0, "n": N}], "shape": [N, N]}
print(f"{N * N} cases, t1 = {T1:g} s, devices: {pj.devices.status()['reason']}")

# %% [markdown]
# ## The sweep, into a sweep file
#
# `on_chunk` receives each batch of finished cases; the sweep file's `Writer` stores it and
# marks it done, so a sweep that is stopped can be completed later (see
# `examples/cluster_sweep.py` for a resumed sweep).

# %%
path = os.path.join(OUT, "sweep.h5")
sweep_file.create(path, cases, config=pj.to_config(system, name="flat circular, Cmq -0.08"),
                  grid=grid, settings=sweep_file.sweep_settings(THETA0, T1, SWEEP))
writer = sweep_file.Writer(path)
t0 = time.perf_counter()
try:
    pj.sweep(system, cases, theta0_deg=THETA0, t1=T1, config=SWEEP, on_chunk=writer.write)
finally:
    writer.close()
seconds = time.perf_counter() - t0
res = sweep_file.read(path)
classes, counts = np.unique(res["class"], return_counts=True)
print(f"{N * N} cases in {seconds:.1f} s (compile included):",
      ", ".join(f"{c} {k}" for c, k in zip(classes, counts)))

# %% [markdown]
# ## The maps
#
# The four panels of `paradyn plot-sweep`: mean damping ratio, period, limit-cycle amplitude
# and class over (mu11, mu33).

# %%
fig = plot_sweep_figure(res, "mu11", "mu33", plt, pj.CLASSES, res["attrs"]["grid"])
fig.savefig(os.path.join(OUT, "maps.png"), dpi=110)

# %% [markdown]
# ## The paper's trends
#
# On the two grid lines through the baseline, the sign of the least-squares slope of the
# damping ratio and of the period along `mu11` (at the baseline `mu33`) and along `mu33`
# (at the baseline `mu11`): the check `paradyn demo` reports as "4/4 of the paper's trends".
# The ratios scale the added masses with the system's mass (`A11 = mu11 m`,
# `A33 = mu33 m`; docs/model.md section 3), so a trend in `mu11` is a trend in A11.

# %%
checks = trend_checks(res, (N, N), BASELINE)
for c in checks:
    print(f"[{'PASS' if c['pass'] else 'FAIL'}] {c['statement']} (slope {c['slope']:+.3g})")
print(f"{sum(c['pass'] for c in checks)}/{len(checks)} of the paper's trends")

i = int(np.argmin(np.abs(mu11_axis - BASELINE["mu11"])))
j = int(np.argmin(np.abs(mu33_axis - BASELINE["mu33"])))
fig, axs = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
for ax, metric, label in zip(axs, ("damping_ratio", "period_s"),
                             ("mean damping ratio", "period (s)")):
    z = res[metric].reshape(N, N)
    ax.plot(mu11_axis, z[:, j], "o-", label=f"along mu11 (mu33 = {mu33_axis[j]:.2f})")
    ax.plot(mu33_axis, z[i, :], "s-", label=f"along mu33 (mu11 = {mu11_axis[i]:.2f})")
    ax.set_xlabel("added-mass ratio")
    ax.set_ylabel(label)
    ax.legend()
fig.suptitle("Large-disturbance metrics on the grid lines through the baseline")
fig.savefig(os.path.join(OUT, "trends.png"), dpi=110)

# %%
summary = {"cases": N * N, "t1": T1, "seconds": seconds,
           "classes": {str(c): int(k) for c, k in zip(classes, counts)},
           "checks": checks, "figures": ["maps.png", "trends.png"], "sweep_file": "sweep.h5"}
with open(os.path.join(OUT, "summary.json"), "w", encoding="utf-8") as f:
    json.dump(summary, f, indent=1)
print("wrote", OUT)
