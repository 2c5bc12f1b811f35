"""Synthetic drop tests (fit.synth), ``paradyn-fit synth``, and the shipped drops of
data/drops."""

from __future__ import annotations

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import paradyn_jax as pj
from fit.cli import main
from fit.droptest import read_droptest
from fit.signals import WRAPPED_SIGNALS, model_signals
from fit.synth import forced_vector_field, synthesize, turbulence_of
from paradyn_jax.eom import prepare_system

ROOT = pathlib.Path(__file__).resolve().parent.parent
DROPS = ROOT / "data" / "drops"
T1, RATE = 20.0, 50.0                     # every solve here has the same shape: one compile
N = int(T1 * RATE) + 1
ALL = ("theta", "phi", "psi", "tilt", "p", "q", "r", "pos_ned", "vel_ned")
CREATED = "2025-01-01T00:00:00+00:00"


@pytest.fixture(scope="module")
def system():
    return pj.personnel("flat_circular", Cmq=-0.08)


@pytest.fixture(scope="module")
def noisy(system):
    """A three-dimensional drop with default noise, 10% dropouts, and its noise-free twin."""
    return synthesize(system, t1=T1, rate=RATE, theta0_deg=25.0, phi0_deg=10.0,
                      psi0_deg=170.0, omega_B=(0.05, -0.1, 0.3), dropout=0.1, signals=ALL,
                      seed=7, created=CREATED, return_clean=True)


def residual(name, values, clean):
    d = values - clean
    if name in WRAPPED_SIGNALS:
        d = np.mod(d + np.pi, 2 * np.pi) - np.pi
    return d


def test_noise_statistics(noisy):
    drop, clean = noisy
    defaults = {"theta": 0.005, "phi": 0.005, "psi": 0.005, "tilt": 0.005, "p": 0.01,
                "q": 0.01, "r": 0.01, "pos_ned": 0.5, "vel_ned": 0.1}
    assert list(drop.signals) == list(ALL)
    for name, sig in drop.signals.items():
        assert sig.sigma == defaults[name]
        d = residual(name, sig.values, clean[name])
        d = d[np.isfinite(d)]
        assert abs(np.std(d) / sig.sigma - 1) < 0.10, name
        assert abs(np.mean(d)) < 4 * sig.sigma / np.sqrt(d.size), name
    # psi starts at 170 deg and turns: the wrapped signal stays in (-pi, pi].
    psi = drop.signals["psi"].values
    assert np.nanmax(psi) <= np.pi and np.nanmin(psi) > -np.pi


def test_dropout_fraction(noisy):
    drop, _ = noisy
    patterns = []
    for name, sig in drop.signals.items():
        missing = np.isnan(sig.values)
        rows = missing if missing.ndim == 1 else missing.all(axis=1)
        if missing.ndim == 2:                           # a (N, 3) sample is lost whole
            assert np.array_equal(missing.any(axis=1), rows)
        assert rows.mean() == pytest.approx(0.1, abs=1.0 / N), name
        patterns.append(rows)
    assert not np.array_equal(patterns[0], patterns[1])  # independent per signal


def test_clean_signals_are_the_simulation(system, noisy):
    drop, clean = noisy
    assert clean["theta"][0] == pytest.approx(np.radians(25.0), abs=1e-12)
    assert clean["phi"][0] == pytest.approx(np.radians(10.0), abs=1e-12)
    np.testing.assert_allclose(clean["pos_ned"][0], 0.0, atol=1e-15)
    y0 = pj.initial_state(system, 25.0, phi0_deg=10.0, psi0_deg=170.0,
                          omega_B=(0.05, -0.1, 0.3))
    np.testing.assert_array_equal(drop.initial_state, np.asarray(y0))
    np.testing.assert_allclose(clean["vel_ned"][0], [0, 0, float(pj.descent_speed(system))],
                               atol=1e-12)
    np.testing.assert_array_equal(drop.time, np.arange(N) / RATE)


def test_truth_recorded(system, noisy):
    drop, _ = noisy
    t = drop.truth
    assert (t["mu11"], t["mu33"], t["mu55"], t["mu15"], t["mu66"]) == (0.2, 0.4, 0.01, 0, 0)
    assert t["Cmq"] == -0.08 and t["formulation"] == "kirchhoff"
    np.testing.assert_array_equal(t["initial_state"], drop.initial_state)
    np.testing.assert_array_equal(t["omega_B"], [0.05, -0.1, 0.3])
    assert (t["theta0_deg"], t["phi0_deg"], t["psi0_deg"], t["seed"]) == (25, 10, 170, 7)
    assert json.loads(t["config"]) == pj.to_config(system)
    assert drop.source == "synthetic" and drop.config == pj.to_config(system)


def test_options_sigma_nominal_seed(system, noisy):
    ref, clean = noisy
    drop, clean2 = synthesize(
        system, t1=T1, rate=RATE, theta0_deg=25.0, phi0_deg=10.0, psi0_deg=170.0,
        omega_B=(0.05, -0.1, 0.3), signals=("theta", "q", "pos_ned"), seed=8,
        sigma={"theta": 0.02, "q": 0.0, "pos_ned": [0.1, 0.2, 0.4]},
        include_initial_state=False, nominal={"mu11": 0.3, "Cmq": -0.05}, created=CREATED,
        return_clean=True)
    np.testing.assert_array_equal(clean2["theta"], clean["theta"])
    d = drop.signals["theta"].values - clean["theta"]
    assert abs(np.std(d) / 0.02 - 1) < 0.10
    assert drop.signals["q"].sigma is None                # exact: no noise, no sigma
    np.testing.assert_array_equal(drop.signals["q"].values, clean["q"])
    d = drop.signals["pos_ned"].values - clean["pos_ned"]
    np.testing.assert_allclose(np.std(d, axis=0) / [0.1, 0.2, 0.4], 1.0, atol=0.10)
    assert drop.initial_state is None and drop.truth["initial_state"].shape == (13,)
    assert drop.config["added_mass"]["mu11"] == 0.3 and drop.config["canopy"]["Cmq"] == -0.05
    assert drop.truth["mu11"] == 0.2 and drop.truth["Cmq"] == -0.08
    # Another seed, other noise; the same seed, the same drop.
    assert not np.array_equal(drop.signals["theta"].values, ref.signals["theta"].values)
    again = synthesize(system, t1=T1, rate=RATE, theta0_deg=25.0, phi0_deg=10.0,
                       psi0_deg=170.0, omega_B=(0.05, -0.1, 0.3), dropout=0.1,
                       signals=ALL, seed=7, created=CREATED)
    assert again == ref


@pytest.mark.parametrize("kwargs, match", [
    (dict(dropout=1.0), "dropout"),
    (dict(dropout=-0.1), "dropout"),
    (dict(signals=("theta", "alpha")), "alpha"),
    (dict(signals=()), "at least one"),
    (dict(signals=("q",), sigma={"theta": 0.1}), "not among"),
    (dict(sigma={"theta": -1.0}), "sigma"),
    (dict(sigma={"q": [1, 2, 3]}), "sigma"),
    (dict(t1=0.1), "at least 10"),
    (dict(rate=0.0), "rate"),
    (dict(seed=-1), "seed"),
    (dict(theta0_deg=float("nan")), "theta0"),
    (dict(omega_B=(0, 1)), "omega_B"),
    (dict(nominal={"D0": 5.0}), "nominal"),
])
def test_bad_arguments(system, kwargs, match):
    with pytest.raises(ValueError, match=match):
        synthesize(system, **kwargs)


# -- drops as they are really flown: inertial unit, GPS, wind, turbulence ---------------------

IMU_T1, IMU_RATE, GPS_RATE = 8.0, 100.0, 5.0
IMU_N = int(IMU_T1 * IMU_RATE) + 1
IMU_SIGNALS = ("gyro", "accel", "pos_ned", "vel_ned")
WIND = (2.0, 1.0, 0.0)


def imu_drop(system, **changes):
    kwargs = dict(t1=IMU_T1, rate=IMU_RATE, theta0_deg=25.0, phi0_deg=10.0,
                  omega_B=(0.05, -0.1, 0.2), signals=IMU_SIGNALS, gps_rate=GPS_RATE,
                  wind_ned=WIND, include_initial_state=False, seed=11, created=CREATED,
                  return_clean=True)
    kwargs.update(changes)
    return synthesize(system, **kwargs)


@pytest.fixture(scope="module")
def calm(system):
    return imu_drop(system)


@pytest.fixture(scope="module")
def turbulent(system):
    return imu_drop(system, turbulence=0.05)


def test_imu_drop_layout_and_truth(system, calm, turbulent):
    for drop, _ in (calm, turbulent):
        assert drop.format_version == 2
        assert list(drop.signals) == ["pos_ned", "vel_ned", "gyro", "accel"]
        assert drop.initial_state is None
        assert drop.n_samples == IMU_N and drop.rate == pytest.approx(IMU_RATE)
        t = drop.truth
        np.testing.assert_array_equal(t["wind_ned"], WIND)
        assert json.loads(t["config"])["environment"]["wind_ned"] == list(WIND)
        # The file's system does not know the wind: a fit estimates it.
        assert drop.config["environment"]["wind_ned"] == [0.0, 0.0, 0.0]
        assert t["rate"] == IMU_RATE and t["gps_rate"] == GPS_RATE
        np.testing.assert_array_equal(t["sensor_position"], [0.0, 0.0, 8.5])   # the store
        np.testing.assert_array_equal(drop.signals["accel"].sensor_position, [0, 0, 8.5])
        assert t["initial_state"].shape == (13,)
        # Random biases of about one noise sigma, from the seed: the same in both drops.
        for key, sigma in (("gyro_bias", 0.002), ("accel_bias", 0.05)):
            assert t[key].shape == (3,) and np.all(np.abs(t[key]) < 4 * sigma)
            assert np.all(t[key] != 0)
        assert drop.signals["gyro"].sigma == 0.002 and drop.signals["accel"].sigma == 0.05
    np.testing.assert_array_equal(calm[0].truth["gyro_bias"], turbulent[0].truth["gyro_bias"])
    assert calm[0].truth["turbulence_modes"] == 0 and "turbulence_omega" not in calm[0].truth
    t = turbulent[0].truth
    weight = float(system.mass * system.g)
    assert t["turbulence_force"] == pytest.approx(0.05 * weight)
    assert t["turbulence_moment"] == pytest.approx(0.05 * weight * float(system.D0) / 2)
    assert t["turbulence_time"] == 2.0 and t["turbulence_modes"] == 8
    assert t["turbulence_omega"].shape == (6, 8) and t["turbulence_phase"].shape == (6, 8)
    gust = turbulence_of(t)
    np.testing.assert_array_equal(gust.omega, t["turbulence_omega"])
    assert turbulence_of(calm[0].truth) is None


def test_gps_rate_nan_pattern(calm):
    drop, clean = calm
    step = int(IMU_RATE / GPS_RATE)
    fixes = np.arange(IMU_N) % step == 0
    for name in ("pos_ned", "vel_ned"):
        values = drop.signals[name].values
        assert np.array_equal(np.isfinite(values).all(axis=1), fixes)
        assert np.isnan(values[~fixes]).all()
        assert drop.signal_rate(name) == pytest.approx(GPS_RATE)
    for name in ("gyro", "accel"):
        assert np.isfinite(drop.signals[name].values).all()
        assert drop.signal_rate(name) == pytest.approx(IMU_RATE)
    # Dropouts take a fraction of the fixes, not of the rows.
    drop2, _ = imu_drop(pj.personnel("flat_circular", Cmq=-0.08), dropout=0.25,
                        signals=("pos_ned",))
    rows = np.isfinite(drop2.signals["pos_ned"].values).all(axis=1)
    assert not rows[~fixes].any() and rows.sum() == fixes.sum() - round(0.25 * fixes.sum())


def test_calm_imu_is_the_model_plus_bias(calm):
    """The calm drop's gyro and accel are model_signals of the truth's trajectory (simulated
    again from the recorded truth: system, wind, initial state) plus the bias, to the noise."""
    drop, _ = calm
    t = drop.truth
    truth_system = pj.load_system(json.loads(t["config"]))
    sol = pj.simulate(truth_system, t["initial_state"], drop.time,
                      config=pj.solver_config.REFERENCE)
    pred = model_signals(truth_system, sol.ys, ("gyro", "accel", "vel_ned"),
                         sensor_position=drop.signals["accel"].sensor_position)
    for name, sigma in (("gyro", 0.002), ("accel", 0.05)):
        d = drop.signals[name].values - np.asarray(pred[name]) - t[f"{name}_bias"]
        assert np.all(np.abs(np.std(d, axis=0) / sigma - 1) < 0.1), name
        assert np.all(np.abs(np.mean(d, axis=0)) < 4 * sigma / np.sqrt(IMU_N)), name
    d = drop.signals["vel_ned"].values - np.asarray(pred["vel_ned"])
    d = d[np.isfinite(d).all(axis=1)]
    assert np.all(np.abs(np.mean(d, axis=0)) < 4 * 0.1 / np.sqrt(d.shape[0]))


def test_turbulence_changes_the_flight_smoothly(system, calm, turbulent):
    (drop_c, clean_c), (drop_t, clean_t) = calm, turbulent
    # The same seed: the same release, biases and noise draws; another trajectory.
    np.testing.assert_array_equal(drop_c.truth["initial_state"], drop_t.truth["initial_state"])
    assert np.max(np.abs(clean_t["gyro"] - clean_c["gyro"])) > 0.02
    assert np.max(np.abs(clean_t["pos_ned"] - clean_c["pos_ned"])) > 0.05
    # The solve succeeded and the motion is smooth: the measured specific force includes the
    # turbulence, and its second differences stay near the calm ones (a kink or a jump of the
    # force, 0.5 m/s^2 from one sample to the next, would show as ~5000 m/s^4).
    assert np.all(np.isfinite(clean_t["accel"]))
    second = [np.diff(c["accel"], 2, axis=0) * IMU_RATE ** 2 for c in (clean_c, clean_t)]
    assert np.max(np.abs(second[1] - second[0])) < 20.0
    assert np.max(np.abs(clean_t["accel"] - clean_c["accel"])) > 0.1
    # The force is smooth in time (C-infinity): its rate is finite, its RMS near the setting.
    gust = turbulence_of(drop_t.truth)
    rate = jax.vmap(jax.jacfwd(gust))(jnp.linspace(0.0, 10.0, 7))
    assert np.all(np.isfinite(rate))
    long = jax.vmap(gust)(jnp.linspace(0.0, 2000.0, 20001))
    rms = np.sqrt(np.mean(np.asarray(long) ** 2, axis=0))
    np.testing.assert_allclose(rms[:5], gust.amplitude[:5], rtol=0.3)
    assert rms[5] == 0.0                                 # no torque about the symmetry axis
    # The turbulent accel is the specific force of the forced motion.
    prepared = prepare_system(pj.load_system(json.loads(drop_t.truth["config"])))
    ys = jnp.asarray(drop_t.truth["initial_state"])[None]
    dy = forced_vector_field(0.0, ys[0], (prepared, gust))
    f0 = model_signals(system, ys, ("accel",), dys=dy[None],
                       sensor_position=jnp.asarray([0.0, 0.0, 8.5]))["accel"][0]
    np.testing.assert_allclose(clean_t["accel"][0], f0, rtol=1e-9, atol=1e-9)


def test_explicit_biases_and_sensor_position(system):
    drop, clean = imu_drop(system, sigma={"gyro": 0.0, "accel": 0.0}, signals=("gyro", "accel"),
                           gyro_bias=(0.01, -0.02, 0.0), accel_bias=(0.1, 0.0, -0.1),
                           sensor_position=(0.2, 0.0, 8.0), gps_rate=None)
    np.testing.assert_array_equal(drop.signals["gyro"].values,
                                  clean["gyro"] + [0.01, -0.02, 0.0])
    np.testing.assert_array_equal(drop.signals["accel"].values,
                                  clean["accel"] + [0.1, 0.0, -0.1])
    assert drop.signals["gyro"].sigma is None
    np.testing.assert_array_equal(drop.truth["sensor_position"], [0.2, 0.0, 8.0])
    np.testing.assert_array_equal(drop.signals["accel"].sensor_position, [0.2, 0.0, 8.0])
    assert drop.truth["gps_rate"] == 0.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(gps_rate=7.0), "gps_rate"),
    (dict(gps_rate=200.0), "gps_rate"),
    (dict(gps_rate=0.0), "gps_rate"),
    (dict(signals=("gyro",), sensor_position=(0, 0, 1)), "sensor_position"),
    (dict(signals=("accel",), sensor_position=(0, 1)), "sensor_position"),
    (dict(signals=("accel",), gyro_bias=(0, 0, 0)), "gyro_bias"),
    (dict(signals=("gyro",), gyro_bias=(0, 0)), "gyro_bias"),
    (dict(wind_ned=(1.0, float("nan"), 0.0)), "wind_ned"),
    (dict(turbulence=-0.1), "turbulence"),
    (dict(turbulence_force=-1.0), "turbulence"),
    (dict(turbulence=0.1, turbulence_time=0.0), "turbulence_time"),
    (dict(turbulence=0.1, turbulence_modes=0), "turbulence_modes"),
])
def test_bad_imu_arguments(system, kwargs, match):
    with pytest.raises(ValueError, match=match):
        synthesize(system, **kwargs)


# -- paradyn-fit synth ------------------------------------------------------------------------

def test_cli_synth_then_info(tmp_path, capsys):
    config = tmp_path / "system.json"
    config.write_text(json.dumps(pj.to_config(pj.personnel(Cmq=-0.08))))
    out = tmp_path / "drop.h5"
    rc = main(["synth", str(config), "--out", str(out), "--seed", "5", "--t1", str(T1),
               "--rate", str(RATE), "--theta0", "20", "--phi0", "5", "--rates", "0,0.1,0",
               "--sigma", "theta=0.01", "pos_ned=1,1,2", "--dropout", "0.05",
               "--signals", "theta,phi,q,pos_ned", "--no-initial-state",
               "--guess", "mu33=0.5"])
    assert rc == 0, capsys.readouterr().err
    assert "wrote" in capsys.readouterr().out
    drop = read_droptest(out)
    assert list(drop.signals) == ["theta", "phi", "q", "pos_ned"]
    assert drop.signals["theta"].sigma == 0.01
    np.testing.assert_array_equal(drop.signals["pos_ned"].sigma, [1, 1, 2])
    assert drop.initial_state is None and drop.truth["seed"] == 5
    assert drop.truth["theta0_deg"] == 20 and drop.truth["mu33"] == 0.4
    assert drop.config["added_mass"]["mu33"] == 0.5
    assert drop.n_samples == N
    assert np.isnan(drop.signals["q"].values).mean() == pytest.approx(0.05, abs=1 / N)
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "initial state: absent" in text and "truth: present" in text
    assert "mu33 0.5" in text and "NaN   5.0%" in text


def test_cli_synth_imu_then_info(tmp_path, capsys):
    config = tmp_path / "system.json"
    config.write_text(json.dumps(pj.to_config(pj.personnel(Cmq=-0.08))))
    out = tmp_path / "imu.h5"
    rc = main(["synth", str(config), "--out", str(out), "--t1", str(IMU_T1), "--rate",
               str(IMU_RATE), "--signals", "gyro,accel,pos_ned,vel_ned", "--no-initial-state",
               "--gps-rate", "5", "--wind", "2,1,0", "--turbulence", "0.05",
               "--turbulence-time", "3", "--gyro-bias", "0.001,0,-0.001",
               "--sensor-position", "0,0.1,8", "--seed", "2"])
    assert rc == 0, capsys.readouterr().err
    said = capsys.readouterr().out
    assert "format version 2" in said and "turbulence" in said and "wind [2, 1, 0]" in said
    drop = read_droptest(out)
    assert drop.format_version == 2 and drop.initial_state is None
    t = drop.truth
    np.testing.assert_array_equal(t["gyro_bias"], [0.001, 0, -0.001])
    np.testing.assert_array_equal(t["sensor_position"], [0, 0.1, 8])
    np.testing.assert_array_equal(t["wind_ned"], [2, 1, 0])
    assert t["turbulence_time"] == 3.0 and t["turbulence_modes"] == 8 and t["gps_rate"] == 5
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    for needle in ["format version 2", "gyro", "accel", "m/s^2", "at 5 Hz", "at 100 Hz",
                   "NaN  94.9%", "sensor at [0, 0.1, 8] m", "wind [2, 1, 0] m/s NED",
                   "gyro bias [0.001, 0, -0.001] rad/s", "turbulence "]:
        assert needle in text, (needle, text)
    # Force and moment given directly.
    out2 = tmp_path / "imu2.h5"
    assert main(["synth", str(config), "--out", str(out2), "--t1", str(IMU_T1), "--rate",
                 str(IMU_RATE), "--signals", "gyro,accel", "--turbulence-force", "20",
                 "--turbulence-moment", "50"]) == 0
    t = read_droptest(out2).truth
    assert (t["turbulence_force"], t["turbulence_moment"]) == (20.0, 50.0)


@pytest.mark.parametrize("extra, needle", [
    (["--sigma", "theta"], "NAME=VALUE"),
    (["--sigma", "alpha=1"], "alpha"),
    (["--dropout", "2"], "dropout"),
    (["--rates", "1,2"], "--rates"),
    (["--signals", "theta,beta"], "beta"),
    (["--gps-rate", "7"], "gps_rate"),
    (["--wind", "1,2"], "--wind"),
    (["--sensor-position", "0,0,x", "--signals", "accel"], "--sensor-position"),
    (["--turbulence", "nan"], "--turbulence"),
])
def test_cli_synth_bad_input(tmp_path, capsys, extra, needle):
    config = tmp_path / "system.json"
    config.write_text(json.dumps(pj.to_config(pj.personnel())))
    out = tmp_path / "drop.h5"
    assert main(["synth", str(config), "--out", str(out)] + extra) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and needle in err
    assert not out.exists()


def test_cli_synth_bad_config(tmp_path, capsys):
    config = tmp_path / "bad.json"
    config.write_text(json.dumps({**pj.to_config(pj.personnel()),
                                  "added_mass": {"mu11": "x", "mu33": 0.4}}))
    assert main(["synth", str(config), "--out", str(tmp_path / "d.h5")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "added_mass.mu11" in err and str(config) in err
    assert main(["synth", str(tmp_path / "absent.json"), "--out",
                 str(tmp_path / "d.h5")]) == 2
    assert "Traceback" not in capsys.readouterr().err


# -- the shipped drops ------------------------------------------------------------------------

SHIPPED = {"planar_theta30.h5": (30.0, 0.0, True, 0.0),
           "spatial_theta25_phi15.h5": (25.0, 15.0, True, 0.0),
           "dropout_theta40_noinit.h5": (40.0, 0.0, False, 0.05)}


@pytest.mark.parametrize("name", list(SHIPPED))
def test_shipped_drops(name):
    theta0, phi0, has_y0, dropout = SHIPPED[name]
    drop = read_droptest(DROPS / name)
    assert drop.n_samples == 2001 and drop.duration == 40.0
    assert drop.rate == pytest.approx(50.0)
    assert list(drop.signals) == ["theta", "phi", "psi", "p", "q", "r", "pos_ned", "vel_ned"]
    t = drop.truth
    assert (t["mu11"], t["mu33"], t["Cmq"], t["formulation"]) == (0.2, 0.4, -0.08,
                                                                   "kirchhoff")
    assert (t["theta0_deg"], t["phi0_deg"], t["dropout"]) == (theta0, phi0, dropout)
    assert (drop.initial_state is not None) == has_y0
    for sig in drop.signals.values():
        rows = np.isnan(sig.values) if sig.values.ndim == 1 else np.isnan(sig.values).all(1)
        assert rows.mean() == pytest.approx(dropout, abs=1e-3)
    assert (DROPS / name).stat().st_size < 400_000


def _make_drops():
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_drops", ROOT / "data" / "make_drops.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_shipped_drop_regenerates(tmp_path):
    """data/make_drops.py reproduces the shipped planar drop (its ``difference`` rule: all
    but the signals' values exactly, the values to a ten-thousandth of their noise sigma),
    and the rule sees a value moved by a thousandth of sigma."""
    import dataclasses
    module = _make_drops()
    made, shipped = module.make("planar_theta30.h5"), read_droptest(DROPS / "planar_theta30.h5")
    assert module.difference(made, shipped) is None
    theta = made.signals["theta"]
    moved = theta.values.copy()
    moved[100] += 1e-3 * theta.sigma
    off = dataclasses.replace(made, signals={**made.signals, "theta": dataclasses.replace(
        theta, values=moved)})
    assert "/signals/theta" in module.difference(off, shipped)


SHIPPED_IMU = {"imu_gps_calm.h5": False, "imu_gps_turbulent.h5": True}


@pytest.mark.parametrize("name", list(SHIPPED_IMU))
def test_shipped_imu_drops(name):
    drop = read_droptest(DROPS / name)
    assert drop.format_version == 2 and drop.initial_state is None
    assert drop.n_samples == 4001 and drop.duration == 40.0
    assert list(drop.signals) == ["pos_ned", "vel_ned", "gyro", "accel"]
    assert drop.signal_rate("gyro") == pytest.approx(100.0)
    assert drop.signal_rate("pos_ned") == pytest.approx(5.0)
    t = drop.truth
    assert (t["mu11"], t["mu33"], t["Cmq"]) == (0.31, 0.47, -0.10)
    am = drop.config["added_mass"]
    assert (am["mu11"], am["mu33"], drop.config["canopy"]["Cmq"]) == (0.2, 0.4, -0.08)
    np.testing.assert_array_equal(t["wind_ned"], [2.0, 1.0, 0.0])
    np.testing.assert_array_equal(t["sensor_position"], [0.0, 0.0, 8.5])
    assert t["gyro_bias"].shape == (3,) and t["accel_bias"].shape == (3,)
    assert bool(t["turbulence_modes"]) == SHIPPED_IMU[name]
    assert (DROPS / name).stat().st_size < 400_000


@pytest.mark.parametrize("name", list(SHIPPED_IMU))
def test_shipped_imu_drop_regenerates(name):
    """The first second of a fresh synthesis with the arguments of data/make_drops.py is the
    first second of the shipped file (every random stream is drawn in time order)."""
    module = _make_drops()
    args = dict(module.IMU_DROPS[name], t1=1.0)
    fresh = synthesize(module.imu_system(), created=module.CREATED, **args)
    drop = read_droptest(DROPS / name)
    n = fresh.n_samples
    np.testing.assert_array_equal(fresh.time, drop.time[:n])
    for key, sig in fresh.signals.items():
        np.testing.assert_allclose(sig.values, drop.signals[key].values[:n], rtol=1e-9,
                                   atol=1e-9, err_msg=key)
    for key in ("gyro_bias", "accel_bias", "sensor_position", "wind_ned", "initial_state"):
        np.testing.assert_array_equal(fresh.truth[key], drop.truth[key])
    if SHIPPED_IMU[name]:
        np.testing.assert_array_equal(fresh.truth["turbulence_omega"],
                                      drop.truth["turbulence_omega"])
