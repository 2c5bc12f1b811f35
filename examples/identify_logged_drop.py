# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Identifying added mass from a logged drop
#
# A drop test as it arrives from the field: a flight logger's CSV file with the inertial
# unit (gyro in deg/s, accelerometer in g, time stamps in ms since the logger booted) and a
# GPS log beside it (latitude, longitude, altitude and NED velocity at 5 Hz). This example
# takes them through the whole chain:
#
# 1. the logger files (here a stand-in: a synthetic drop written as a logger writes it, so
#    that the answer is known);
# 2. the column map, a small TOML file (docs/logger-import.md);
# 3. `fit.import_logger`: CSV to a drop-test file (docs/droptest.md, format version 2);
# 4. `fit.identify`: the added-mass ratios mu11 and mu33 (and, in the full run, the pitch
#    damping Cmq) with the drop's initial state, wind and sensor biases as nuisances;
# 5. the report: the estimate with its uncertainty, the fit's figures and a JSON record.
#
# Run it with `python examples/identify_logged_drop.py`, or open it as a notebook with
# jupytext. `PARADYN_EXAMPLE_OUT` names the output folder
# (default `./example-output/identify_logged_drop`);
# `PARADYN_EXAMPLE_QUICK=1` shortens the drop and the fit (the test suite's run).

# %%
import json
import math
import os
import pathlib

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import fit
import paradyn_jax as pj
from fit.logger import STANDARD_GRAVITY, ned_to_geodetic
from fit.plots import plot_fit
from paradyn_jax.io import write_json

QUICK = os.environ.get("PARADYN_EXAMPLE_QUICK", "") == "1"
OUT = pathlib.Path(os.environ.get("PARADYN_EXAMPLE_OUT")
                   or os.path.join("example-output", "identify_logged_drop"))
OUT.mkdir(parents=True, exist_ok=True)
pj.enable_compilation_cache()      # a second run loads the compiled programs from disk

# %% [markdown]
# ## 1. The logger files
#
# In a real test these come off the logger's card. Here a synthetic drop stands in for the
# flight: the flat circular personnel parachute with "true" added-mass ratios that the fit
# must find, released at 30 deg pitch (in the full run in a light wind), measured by a gyro and an
# accelerometer at the store (with constant biases) and a 5 Hz GPS. The file's first guess
# (`/system`) is the preset's mu11 = 0.2, mu33 = 0.4.

# %%
# The quick run fits mu11 and mu33 (Cmq at the preset's 0, true and guessed); the full run
# also fits Cmq, simulated at -0.10 and guessed at the file's -0.08, and a steady wind.
TRUTH = {"mu11": 0.31, "mu33": 0.47} if QUICK else {"mu11": 0.31, "mu33": 0.47, "Cmq": -0.10}
FREE = list(TRUTH)
DURATION, RATE = (10.0, 20.0) if QUICK else (30.0, 50.0)
GPS_RATE = 5.0
BOOT_MS = 612_000                          # the logger's clock: ms since it was switched on
ORIGIN = (47.2500, 8.5000, 1420.0)         # where the GPS was at release: deg, deg, m

flight = fit.synthesize(
    pj.personnel("flat_circular", **TRUTH), t1=DURATION, rate=RATE, gps_rate=GPS_RATE,
    signals=("pos_ned", "vel_ned", "gyro", "accel"), include_initial_state=False,
    nominal={"mu11": 0.2, "mu33": 0.4, **({} if QUICK else {"Cmq": -0.08})},
    theta0_deg=30.0, phi0_deg=10.0, omega_B=(0.05, -0.1, 0.1),
    wind_ned=None if QUICK else (1.5, -0.8, 0.0), seed=3)


def write_logger_files(drop, folder):
    """Write ``drop`` as the logger and the GPS write it: LOG.csv (ms, deg/s, g) at every
    sample, GPS.csv (ms, deg, deg, m, m/s) at the fixes only."""
    folder.mkdir(parents=True, exist_ok=True)
    ms = BOOT_MS + np.rint(drop.time * 1000).astype(int)
    gyro_dps = np.degrees(drop.signals["gyro"].values)
    accel_g = drop.signals["accel"].values / STANDARD_GRAVITY
    with open(folder / "LOG.csv", "w") as f:
        f.write("# logger fw 2.4, IMU at the store\n")
        f.write("t_ms,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z\n")
        for t, g, a in zip(ms, gyro_dps, accel_g):
            f.write(f"{t},{g[0]:.10g},{g[1]:.10g},{g[2]:.10g},"
                    f"{a[0]:.10g},{a[1]:.10g},{a[2]:.10g}\n")
    pos, vel = drop.signals["pos_ned"].values, drop.signals["vel_ned"].values
    fix = np.isfinite(pos[:, 0])
    lat, lon, alt = ned_to_geodetic(pos[fix], (math.radians(ORIGIN[0]),
                                               math.radians(ORIGIN[1]), ORIGIN[2]))
    with open(folder / "GPS.csv", "w") as f:
        f.write("time_ms,lat,lon,alt,vn,ve,vd\n")
        for t, la, lo, h, v in zip(ms[fix], np.degrees(lat), np.degrees(lon), alt, vel[fix]):
            f.write(f"{t},{la:.10f},{lo:.10f},{h:.3f},{v[0]:.3f},{v[1]:.3f},{v[2]:.3f}\n")
    return folder / "LOG.csv", folder / "GPS.csv"


log_csv, gps_csv = write_logger_files(flight, OUT / "logger")
print("\n".join(log_csv.read_text().splitlines()[:4]))
print("\n".join(gps_csv.read_text().splitlines()[:3]))

# %% [markdown]
# ## 2. The column map
#
# What the logger's columns are and in which units, and the noise of each sensor from its
# data sheet (in the columns' units). The accelerometer's position from the canopy
# reference point O (body axes, m) is part of the map: the fit predicts the specific force
# at that point.

# %%
sensor_position = flight.signals["accel"].sensor_position
mapping_toml = f"""title = "Logged drop, release at 30 deg"

[time]
column = "t_ms"
units = "ms"

[gyro]
columns = ["gyro_x", "gyro_y", "gyro_z"]
units = "deg/s"
sigma = {math.degrees(fit.DEFAULT_SIGMA["gyro"]):.6g}

[accel]
columns = ["acc_x", "acc_y", "acc_z"]
units = "g"
sigma = {fit.DEFAULT_SIGMA["accel"] / STANDARD_GRAVITY:.6g}
sensor_position = [{", ".join(f"{x:g}" for x in sensor_position)}]

[gps]
time = "time_ms"
latitude = "lat"
longitude = "lon"
altitude = "alt"
velocity = ["vn", "ve", "vd"]
position_sigma = 0.5
velocity_sigma = 0.1
"""
mapping_file = OUT / "logger" / "mapping.toml"
mapping_file.write_text(mapping_toml)
config_file = OUT / "logger" / "system.json"
config_file.write_text(json.dumps(flight.config, indent=1))   # the first guess, not the truth

# %% [markdown]
# ## 3. Import
#
# The same as `paradyn-fit import LOG.csv GPS.csv --out drop.h5 --config system.json
# --mapping mapping.toml`. The GPS's latitude, longitude and altitude become local NED
# about the first fix; both time bases are merged onto one `/time` (the GPS NaN between
# its fixes) that starts at 0.

# %%
drop = fit.import_logger(log_csv, gps_csv, mapping=mapping_file, config=config_file,
                         out=OUT / "drop.h5")
print(f"{drop.n_samples} samples over {drop.duration:g} s; "
      + ", ".join(f"{n} at {drop.signal_rate(n):.3g} Hz" for n in drop.signals))

# %% [markdown]
# The imported signals, as a check before fitting: rates in deg/s, the specific force
# (about -g along z in steady descent) and the GPS track.

# %%
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
for c, axis in enumerate("xyz"):
    axes[0].plot(drop.time, np.degrees(drop.signals["gyro"].values[:, c]), lw=0.8,
                 label=f"gyro {axis}")
    axes[1].plot(drop.time, drop.signals["accel"].values[:, c], lw=0.8, label=f"accel {axis}")
fix = np.isfinite(drop.signals["pos_ned"].values[:, 0])
for c, axis in enumerate("NED"):
    axes[2].plot(drop.time[fix], drop.signals["pos_ned"].values[fix, c], ".-", ms=3,
                 label=f"GPS {axis}")
axes[0].set_ylabel("deg/s")
axes[1].set_ylabel("m/s^2")
axes[2].set_ylabel("m")
axes[2].set_xlabel("time [s]")
for ax in axes:
    ax.legend(fontsize=7, ncol=3)
fig.suptitle(drop.title)
fig.tight_layout()
fig.savefig(OUT / "imported_signals.png", dpi=100)
plt.close(fig)

# %% [markdown]
# ## 4. Fit
#
# The drop has no attitude signal and no initial state: the fit aligns the initial
# attitude from the accelerometer and the GPS, then estimates it with the gyro and
# accelerometer biases (and the wind in the full run) beside the physical parameters.

# %%
options = (fit.FitOptions(scan=False, starts=1, yaw_starts=1) if QUICK
           else fit.FitOptions(wind=True))
result = fit.identify([drop], FREE, options=options, progress=not QUICK,
                      labels=["logged drop"])
print(result.summary())

# %% [markdown]
# ## 5. Report
#
# The estimate against the values the flight was simulated with, the fit's figure
# (measured against fitted signals and the residuals) and the JSON record
# (docs/interface.md).

# %%
figures = plot_fit(result, str(OUT / "fit.png"))
record = result.to_json()
record["truth"] = {k: TRUTH[k] for k in FREE}
write_json(OUT / "fit.json", record)
lines = ["# Logged drop: the fit", "",
         f"{drop.n_samples} samples over {drop.duration:g} s, reduced chi2 "
         f"{result.reduced_chi2:.3g}", "",
         "| parameter | estimate | 1 sigma | simulated with |", "|---|---|---|---|"]
for name in FREE:
    lines.append(f"| {name} | {result.values[name]:.4f} | {result.std[name]:.2g} | "
                 f"{TRUTH[name]:g} |")
lines += ["", "![imported signals](imported_signals.png)", ""]
lines += [f"![fit]({os.path.basename(p)})" for p in figures]
(OUT / "report.md").write_text("\n".join(lines) + "\n")
for name in FREE:
    sigmas = abs(result.values[name] - TRUTH[name]) / result.std[name]
    print(f"{name}: {result.values[name]:.4f} +- {result.std[name]:.2g} "
          f"(simulated with {TRUTH[name]:g}: {sigmas:.1f} sigma)")
print(f"wrote {OUT / 'report.md'}, {OUT / 'fit.json'} and the figures")
