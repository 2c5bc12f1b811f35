"""Regenerate the synthetic drop tests of ``data/drops/`` (see data/drops/README.md).

    python data/make_drops.py            # (re)write the five files
    python data/make_drops.py --check    # regenerate in memory and compare with the files
    python data/make_drops.py imu_gps_calm.h5 ...   # only the files named

The three attitude drops (format version 1): the flat circular personnel system
(docs/model.md section 7) with Cmq = -0.08 and the default added mass (mu11 = 0.2,
mu33 = 0.4, mu55 = 0.01, mu15 = 0, mu66 = 0), Kirchhoff formulation; 40 s at 50 Hz, default
noise levels. The two inertial-unit drops (format version 2): the same system with
mu11 = 0.31, mu33 = 0.47, Cmq = -0.10 as the truth and /system holding the nominal 0.2, 0.4,
-0.08; gyro and accelerometer (at the store) at 100 Hz with biases, GPS at 5 Hz, a steady
wind, no attitude, no initial state; calm, and in turbulence. Fixed seeds: the output is
deterministic.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import jax

jax.config.update("jax_enable_x64", True)

from paradyn_jax.presets import personnel_config  # noqa: E402

from fit.droptest import read_droptest, write_droptest  # noqa: E402
from fit.synth import synthesize  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent / "drops"
CREATED = "2025-01-01T00:00:00+00:00"     # fixed, so that the files are reproducible
SIGNALS = ("theta", "phi", "psi", "p", "q", "r", "pos_ned", "vel_ned")

#: file name -> synthesize() arguments (with :func:`truth_system`, 40 s at 50 Hz, SIGNALS).
DROPS = {
    "planar_theta30.h5": dict(
        theta0_deg=30.0, seed=1,
        title="synthetic planar drop: theta0 30 deg"),
    "spatial_theta25_phi15.h5": dict(
        theta0_deg=25.0, phi0_deg=15.0, omega_B=(0.05, -0.10, 0.20), seed=2,
        title="synthetic three-dimensional drop: theta0 25 deg, phi0 15 deg, "
              "rates (0.05, -0.10, 0.20) rad/s"),
    "dropout_theta40_noinit.h5": dict(
        theta0_deg=40.0, dropout=0.05, include_initial_state=False, seed=3,
        title="synthetic planar drop: theta0 40 deg, 5% dropouts, no initial state"),
}


#: The inertial-unit drops: what the truth is, and what /system says (the first guess).
IMU_TRUTH = dict(mu11=0.31, mu33=0.47, Cmq=-0.10)
IMU_NOMINAL = dict(mu11=0.2, mu33=0.4, Cmq=-0.08)
IMU_COMMON = dict(
    t1=40.0, rate=100.0, gps_rate=5.0, signals=("gyro", "accel", "pos_ned", "vel_ned"),
    theta0_deg=30.0, phi0_deg=10.0, omega_B=(0.05, -0.10, 0.15), wind_ned=(2.0, 1.0, 0.0),
    include_initial_state=False, nominal=IMU_NOMINAL, seed=4)

#: file name -> synthesize() arguments of the inertial-unit drops (with :func:`imu_system`).
IMU_DROPS = {
    "imu_gps_calm.h5": dict(
        IMU_COMMON,
        title="synthetic inertial-unit drop: gyro and accel at 100 Hz with biases, GPS 5 Hz, "
              "wind (2, 1, 0) m/s, calm air, no attitude, no initial state"),
    "imu_gps_turbulent.h5": dict(
        IMU_COMMON, turbulence=0.05,
        title="synthetic inertial-unit drop: gyro and accel at 100 Hz with biases, GPS 5 Hz, "
              "wind (2, 1, 0) m/s, turbulence 0.05, no attitude, no initial state"),
}

ALL_DROPS = (*DROPS, *IMU_DROPS)


def truth_system():
    """The configuration the attitude drops were made with (a configuration keeps its name)."""
    return personnel_config("flat_circular", Cmq=-0.08, mu11=0.2, mu33=0.4)


def imu_system():
    """The true configuration of the inertial-unit drops."""
    return personnel_config("flat_circular", **IMU_TRUTH)


def make(name: str):
    if name in IMU_DROPS:
        return synthesize(imu_system(), created=CREATED, **IMU_DROPS[name])
    return synthesize(truth_system(), t1=40.0, rate=50.0, signals=SIGNALS, created=CREATED,
                      **DROPS[name])


#: A regenerated signal's values may differ from the file's by this fraction of the signal's
#: noise sigma: the same noise on a solve at rtol 1e-10, so only the compiler's rounding
#: (1e-8 to 3e-7 seen, against sigmas of 0.005 to 0.5) differs.
VALUE_TOLERANCE = 1e-4


def difference(made, shipped) -> str | None:
    """Why the regenerated drop ``made`` is not the file's ``shipped`` (None: it is):
    everything but the signals' values must be equal, the values within
    :data:`VALUE_TOLERANCE` of each signal's sigma, with NaN at the same samples."""
    import dataclasses

    import numpy as np
    if list(made.signals) != list(shipped.signals):
        return f"signals {list(made.signals)} against {list(shipped.signals)}"
    for name, sig in made.signals.items():
        other = shipped.signals[name]
        a, b = np.asarray(sig.values), np.asarray(other.values)
        if a.shape != b.shape or not np.array_equal(np.isnan(a), np.isnan(b)):
            return f"/signals/{name}: shape or missing samples differ"
        atol = 0.0 if sig.sigma is None else VALUE_TOLERANCE * float(np.min(sig.sigma))
        worst = float(np.nanmax(np.abs(a - b), initial=0.0))
        if worst > atol:
            return f"/signals/{name}: values differ by up to {worst:.3g} (tolerance {atol:.3g})"
    same_values = {n: dataclasses.replace(made.signals[n], values=shipped.signals[n].values)
                   for n in made.signals}
    if dataclasses.replace(made, signals=same_values) != shipped:
        return "units, sigma, metadata or truth differ"
    return None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="compare regenerated drops with the files; write nothing")
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help=f"only these files (default all: {', '.join(ALL_DROPS)})")
    args = parser.parse_args(argv)
    for name in args.names:
        if name not in ALL_DROPS:
            parser.error(f"{name}: not one of {', '.join(ALL_DROPS)}")
    bad = 0
    for name in args.names or ALL_DROPS:
        drop = make(name)
        path = HERE / name
        if args.check:
            why = difference(drop, read_droptest(path)) if path.exists() else "missing"
            print(f"{path}: {'matches' if why is None else 'DIFFERS: ' + why}")
            bad += why is not None
        else:
            write_droptest(path, drop)
            print(f"wrote {path} ({path.stat().st_size} bytes)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
