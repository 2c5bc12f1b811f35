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
# # A gradient-based stability design: pitch damping and store mass for two target dampings
#
# A parachute designer wants a canopy whose oscillation dies out at a given rate, after a
# small gust (the **pendulum mode** of the linearised motion about the trim) and after a
# large disturbance (the paper's Table 1 procedure: release pitched 30 deg, the **mean
# damping ratio** over the resolved cycles of theta(t)). This example chooses two design
# values of the flat circular personnel canopy, the pitch-damping coefficient `Cmq` and the
# store mass, that reach a target damping ratio of each, by minimising
#
#     J = w_lin (zeta - zeta*)^2 + w_large (xi - xi*)^2
#
# with optax, through the exact derivatives of both:
#
# - `pj.sensitivities`: `d zeta / d p` by forward-mode autodiff through the trim (implicit
#   function theorem), the Jacobian and the eigenvalue;
# - `pj.large_disturbance_sensitivities`: `d xi / d p` by reverse-mode autodiff through the
#   integration and the extremum tracker.
#
# Both targets are then checked by simulation: the designed canopy is simulated from a
# small pitch-rate kick about its trim and from the 30 deg release, and the damping ratio
# is measured from each trajectory by the logarithmic decrement of its extrema (NumPy, apart
# from the library's tracker).
#
# Run it with `python examples/stability_design.py`. The figures go to
# `$PARADYN_EXAMPLE_OUT` (default `./example-output/stability_design`);
# `PARADYN_EXAMPLE_QUICK=1` uses 30 s records instead of 60 s.

# %%
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)   # float64 is the caller's choice

import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

import paradyn_jax as pj  # noqa: E402
from paradyn_jax import stability  # noqa: E402

QUICK = os.environ.get("PARADYN_EXAMPLE_QUICK", "") not in ("", "0")
OUT = os.environ.get("PARADYN_EXAMPLE_OUT") or os.path.join("example-output",
                                                            "stability_design")
os.makedirs(OUT, exist_ok=True)
pj.enable_compilation_cache()   # a second run loads the compiled programs from disk

# %% [markdown]
# ## The baseline and the targets
#
# The baseline is the flat circular canopy of docs/model.md section 7 with `mu11 = 0.2`,
# `mu33 = 0.4`, `Cmq = -0.08` and a 100 kg store. Its pendulum mode has `zeta = 0.378`, and
# its large-disturbance mean damping ratio is 0.28. The targets ask for more of both.
#
# The two derivatives pull the store mass in opposite directions (a heavier store raises
# the pendulum mode's damping and lowers the large-disturbance damping), while a more
# negative `Cmq` raises both: two design values can meet both targets, where one alone
# would give the compromise the weights set.

# %%
T1 = 30.0 if QUICK else 60.0          # s, the large-disturbance record
THETA0 = 30.0                         # deg, the release pitch
ZETA_TARGET = 0.42                    # pendulum mode (small disturbance)
XI_TARGET = 0.34                      # mean damping ratio of the large-disturbance motion
WEIGHTS = {"linear": 1.0, "large": 1.0}
TOLERANCE = 0.005                     # stop when both damping ratios are this close
ITERATIONS = 100
DESIGN = ("Cmq", "store_mass")

baseline = pj.personnel("flat_circular", mu11=0.2, mu33=0.4, Cmq=-0.08)
p0 = np.array([float(pj.value(baseline, n)) for n in DESIGN])
print("baseline:", dict(zip(DESIGN, p0.tolist())))

# %% [markdown]
# ## The objective and its exact gradient
#
# The design values are optimised as ratios to the baseline (`x = p / p0`, start 1), so that
# both coordinates have the same scale. One evaluation compiles two programs the first time
# (the pendulum-mode Jacobian and the reverse-mode derivative of the assessment); every later
# evaluation reuses them, because the design values are traced, not static.

# %%
def design_system(x):
    """The baseline with the design values ``x * p0``."""
    return pj.replace(baseline, **{n: float(v) for n, v in zip(DESIGN, np.asarray(x) * p0)})


def objective(x):
    """``J(x)``, its gradient in ``x``, and the two damping ratios."""
    system = design_system(x)
    linear = pj.sensitivities(system, DESIGN)
    large = pj.large_disturbance_sensitivities(system, DESIGN, theta0_deg=THETA0, t1=T1)
    zeta, xi = linear["damping_ratio"], large["damping_ratio"]
    design = ", ".join(f"{n}={v:.4g}" for n, v in zip(DESIGN, np.asarray(x) * p0))
    if not all(v is not None and np.isfinite(v) for v in (zeta, xi)):
        raise SystemExit(f"stability_design: no finite damping ratio at {design}")
    dzeta = np.array([linear["parameters"][n]["dzeta"] for n in DESIGN], float) * p0
    dxi = np.array([large["parameters"][n]["dxi"] for n in DESIGN], float) * p0
    if not (np.all(np.isfinite(dzeta)) and np.all(np.isfinite(dxi))):
        raise SystemExit(f"stability_design: a non-finite derivative at {design}")
    ez, ex = zeta - ZETA_TARGET, xi - XI_TARGET
    value = WEIGHTS["linear"] * ez**2 + WEIGHTS["large"] * ex**2
    grad = 2 * WEIGHTS["linear"] * ez * dzeta + 2 * WEIGHTS["large"] * ex * dxi
    return value, grad, zeta, xi


# %% [markdown]
# ## Optimisation with optax
#
# Adam on the ratios. The large-disturbance mean is a mean over the *resolved* cycles, so it
# is piecewise smooth: it jumps a little where a cycle enters or leaves the mean (the
# derivative holds between the jumps, see `pj.large_disturbance_sensitivities`). A
# first-order method with a bounded step walks through such jumps; the loop stops when both
# damping ratios are within the tolerance.

# %%
optimizer = optax.adam(learning_rate=0.03)
x = jnp.ones(len(DESIGN))
state = optimizer.init(x)
history = []
t0 = time.perf_counter()
for k in range(ITERATIONS):
    value, grad, zeta, xi = objective(x)
    history.append({"iteration": k, "x": np.asarray(x).tolist(), "J": value, "zeta": zeta,
                    "xi": xi})
    if abs(zeta - ZETA_TARGET) < TOLERANCE and abs(xi - XI_TARGET) < TOLERANCE:
        break
    updates, state = optimizer.update(jnp.asarray(grad), state, x)
    x = optax.apply_updates(x, updates)
seconds = time.perf_counter() - t0
design = dict(zip(DESIGN, (np.asarray(x) * p0).tolist()))
print(f"{len(history)} evaluations in {seconds:.1f} s (compile included): "
      f"zeta {zeta:.4f} (target {ZETA_TARGET}), xi {xi:.4f} (target {XI_TARGET})")
print("design:", {k: round(v, 4) for k, v in design.items()})

# %% [markdown]
# ## The check by simulation
#
# The damping ratio of an oscillation from its extrema: with half-amplitudes
# `a_k = |theta_{k+1} - theta_k| / 2` of successive extrema, the logarithmic decrement over
# a cycle is `delta_k = ln(a_k / a_{k+2})` and the damping ratio
# `delta_k / sqrt(4 pi^2 + delta_k^2)`; the period is the time between extrema of the same
# sense. This is measured here with NumPy on the sampled trajectory, apart from the
# library's online tracker.

# %%
def log_decrement(ts, theta, *, start_is_extremum, min_amplitude):
    """Damping ratios and periods per cycle of ``theta`` (rad) sampled at ``ts`` (s):
    cycles whose later half-amplitude is at least ``min_amplitude`` (rad)."""
    rate = np.diff(theta)
    turns = np.flatnonzero(np.sign(rate[:-1]) != np.sign(rate[1:])) + 1
    if start_is_extremum:   # released at rest: the start is a turning point
        turns = np.concatenate([[0], turns])
    t, v = ts[turns], theta[turns]
    a = 0.5 * np.abs(np.diff(v))
    keep = a[2:] >= min_amplitude
    delta = np.log(a[:-2][keep] / a[2:][keep])
    return delta / np.sqrt(4 * np.pi**2 + delta**2), (t[2:-1] - t[:-3])[keep]


system = design_system(x)
_, mode = stability.sensitivities_with_mode(system, DESIGN)   # the compiled program again
ts = jnp.linspace(0.0, T1, int(round(T1 / 0.01)) + 1)

# Small disturbance: a pitch-rate kick of 0.01 rad/s about the trim; the first four cycles
# (the oscillation has decayed to rounding after a few more).
kick = mode.trim.state.at[4].add(0.01)
small = pj.simulate(system, kick, ts)
theta_small = np.asarray(small.euler_angles()[:, 1])
zeta_cycles, period_cycles = log_decrement(np.asarray(ts), theta_small - theta_small[-1],
                                           start_is_extremum=False, min_amplitude=0.0)
zeta_simulated = float(np.median(zeta_cycles[:4]))

# Large disturbance: the 30 deg release; the resolved cycles (later half-amplitude at least
# 0.25 deg, the rule of docs/model.md section 9).
release = pj.simulate(system, pj.initial_state(system, THETA0), ts)
theta_large = np.asarray(release.euler_angles()[:, 1])
xi_cycles, _ = log_decrement(np.asarray(ts), theta_large, start_is_extremum=True,
                             min_amplitude=np.deg2rad(0.25))
xi_simulated = float(np.mean(xi_cycles))
print(f"pendulum mode: target {ZETA_TARGET}, eigenvalue {float(mode.damping_ratio):.4f}, "
      f"simulated {zeta_simulated:.4f} (cycles {np.round(zeta_cycles[:4], 4)})")
print(f"large disturbance: target {XI_TARGET}, assessed {xi:.4f}, simulated "
      f"{xi_simulated:.4f} ({len(xi_cycles)} cycles {np.round(xi_cycles, 4)})")

# %% [markdown]
# ## Figures

# %%
fig, axs = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
its = [h["iteration"] for h in history]
axs[0].plot(its, [h["zeta"] for h in history], label="pendulum mode zeta")
axs[0].plot(its, [h["xi"] for h in history], label="large-disturbance xi")
axs[0].axhline(ZETA_TARGET, color="C0", ls=":")
axs[0].axhline(XI_TARGET, color="C1", ls=":")
axs[0].set_xlabel("iteration")
axs[0].set_ylabel("damping ratio")
axs[0].legend()
xs = np.array([h["x"] for h in history]) * p0
axs[1].plot(xs[:, 0], xs[:, 1], "o-", ms=3)
axs[1].plot(*p0, "ks", label="baseline")
axs[1].plot(*xs[-1], "r*", ms=12, label="design")
axs[1].set_xlabel("Cmq")
axs[1].set_ylabel("store mass (kg)")
axs[1].legend()
fig.suptitle("Adam through the exact derivatives of both damping ratios")
fig.savefig(os.path.join(OUT, "optimisation.png"), dpi=110)

fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
base_release = pj.simulate(baseline, pj.initial_state(baseline, THETA0), ts)
axs[0].plot(ts, np.rad2deg(np.asarray(base_release.euler_angles()[:, 1])), label="baseline")
axs[0].plot(ts, np.rad2deg(theta_large), label="design")
axs[0].set_ylabel("theta (deg), 30 deg release")
axs[0].legend()
axs[1].plot(ts, np.rad2deg(theta_small - theta_small[-1]))
axs[1].set_ylabel("theta - trim (deg), rate kick")
axs[1].set_xlabel("t (s)")
fig.savefig(os.path.join(OUT, "check_by_simulation.png"), dpi=110)

# %%
summary = {"design": design, "baseline": dict(zip(DESIGN, p0.tolist())),
           "targets": {"zeta": ZETA_TARGET, "xi": XI_TARGET}, "weights": WEIGHTS,
           "t1": T1, "evaluations": len(history), "seconds": seconds,
           "optimised": {"zeta": zeta, "xi": xi},
           "simulated": {"zeta": zeta_simulated, "xi": xi_simulated,
                         "zeta_cycles": zeta_cycles[:4].tolist(),
                         "xi_cycles": xi_cycles.tolist()},
           "eigenvalue_zeta": float(mode.damping_ratio), "history": history,
           "figures": ["optimisation.png", "check_by_simulation.png"]}
with open(os.path.join(OUT, "summary.json"), "w", encoding="utf-8") as f:
    json.dump(summary, f, indent=1)
print("wrote", OUT)
