"""Identification from drops as they are really flown (issue 15): an inertial unit (gyro and
accelerometer at the store, each with a constant bias), a 5 Hz GPS, an unknown steady wind, no
attitude signal and no initial state in the file.

Short records (15 s at 50 Hz) of the flat circular personnel system with the truth of the
issue (mu11 0.31, mu33 0.47, Cmq -0.10; the files' /system says 0.2, 0.4, -0.08). The joint
fit of two drops is computed once for the module.
"""

import argparse
import json
import math

import numpy as np
import pytest

import paradyn_jax as pj
from fit.droptest import Signal
from fit.identify import identify
from fit.options import FitOptions
from fit.parameters import (ACCEL_BIAS, ATT, GYRO_BIAS, NUISANCE_NAMES, POS, TIME_OFFSET, WIND)
from fit.prepare import align_attitude, prepare_drop
from fit.problem import Problem
from fit.synth import synthesize
from paradyn_jax.kinematics import euler_angles
from paradyn_jax.solver_config import FIT

TRUTH = {"mu11": 0.31, "mu33": 0.47, "Cmq": -0.10}
NOMINAL = {"mu11": 0.2, "mu33": 0.4, "Cmq": -0.08}
FREE = ["mu11", "mu33", "Cmq"]
IMU_GPS = ("pos_ned", "vel_ned", "gyro", "accel")
SHORT = dict(t1=15.0, rate=50.0, gps_rate=5.0, signals=IMU_GPS, include_initial_state=False,
             nominal=NOMINAL)
RELEASES = [
    dict(theta0_deg=30.0, phi0_deg=10.0, psi0_deg=40.0, omega_B=(0.05, -0.10, 0.10),
         wind_ned=(2.0, -1.0, 0.0), gyro_bias=(0.010, -0.020, 0.005),
         accel_bias=(0.10, -0.05, 0.08), seed=21),
    dict(theta0_deg=25.0, phi0_deg=-15.0, psi0_deg=-120.0, wind_ned=(-1.5, 2.5, 0.0),
         gyro_bias=(-0.004, 0.012, -0.008), accel_bias=(-0.06, 0.09, -0.10), seed=22),
]
BIAS_TRUTH = (("gyro_bias", GYRO_BIAS, "gyro_bias"), ("accel_bias", ACCEL_BIAS, "accel_bias"),
              ("wind", WIND, "wind_ned"))


@pytest.fixture(scope="module")
def truth_system():
    return pj.personnel("flat_circular", **TRUTH)


@pytest.fixture(scope="module")
def drops(truth_system):
    return [synthesize(truth_system, **SHORT, **release) for release in RELEASES]


@pytest.fixture(scope="module")
def fit_imu(drops):
    return identify(drops, FREE, options=FitOptions(wind=True))


def _angles_deg(q):
    return np.degrees(np.asarray(euler_angles(np.asarray(q))))       # psi, theta, phi


def test_initial_state_from_accel_and_gps_before_any_fit(drops):
    """Roll and pitch from gravity in the accelerometer, the yaw from the horizontal
    accelerations against the GPS, the rates from the gyro less its bias, the air velocity
    from the GPS less the wind start: close to the truth before the fit."""
    for drop in drops:
        p = prepare_drop(drop, wind=True)
        assert p.initial_from == "estimated" and p.yaw_known
        assert any("aligned from accel+gyro and the GPS velocity" in n for n in p.notes)
        est, true = _angles_deg(p.q_ref), _angles_deg(drop.truth["initial_state"][6:10])
        err = (est - true + 180.0) % 360.0 - 180.0
        assert np.all(np.abs(err[1:]) < 3.0), err           # pitch, roll, deg
        assert abs(err[0]) < 8.0, err                       # yaw
        assert abs(err[0]) < 4.0 * math.degrees(p.yaw_std), (err, p.yaw_std)
        y0 = np.asarray(drop.truth["initial_state"])
        assert np.allclose(p.eta0[3:6], y0[3:6], atol=0.03)          # rad/s
        # The alignment's gyro bias (held near 0 by its prior where the window tells little).
        assert np.all(np.abs(p.eta0[GYRO_BIAS] - drop.truth["gyro_bias"]) < 0.012)
        assert np.linalg.norm(p.eta0[6:9] - y0[0:3]) < 2.0           # m/s (wind start)
        # Every nuisance entry but the time offset is free, the biases included.
        assert p.free.tolist() == [name != "time_offset" for name in NUISANCE_NAMES]
        assert np.allclose(p.sensor_position, (0.0, 0.0, 8.5))


def test_alignment_without_gps_velocity_leaves_the_yaw_open(drops):
    """Without the GPS velocity (or any GPS) the yaw cannot be told: roll and pitch still come
    from the specific force, and the drop is marked for the yaw multi-start."""
    drop = drops[0]
    t = drop.time
    accel, gyro = drop.signals["accel"].values, drop.signals["gyro"].values
    truth = _angles_deg(drop.truth["initial_state"][6:10])
    al = align_attitude(t, accel, gyro, (0.0, 0.0, 8.5), None, 9.80665)
    assert al.yaw_std == math.inf
    from fit.prepare import _quaternion_from_matrix
    est = _angles_deg(_quaternion_from_matrix(al.R0))
    assert np.all(np.abs(est[1:] - truth[1:]) < 6.0), (est, truth)
    # A drop without GPS: its yaw is unknown, the wind not fitted, the position not free.
    gyro_only = drop.replace(signals={k: drop.signals[k] for k in ("gyro", "accel")})
    p = prepare_drop(gyro_only, wind=True)
    assert not p.yaw_known and not p.free[WIND].any() and not p.free[POS].any()
    assert any("several yaw starts" in n for n in p.notes)


def test_recovery_of_the_truth_and_the_biases(fit_imu, drops):
    res = fit_imu
    assert res.converged, res.warnings
    assert res.identifiable and not res.model_error, res.warnings
    assert 0.8 < res.reduced_chi2 < 1.2
    for name, value in TRUTH.items():
        est, std = res.values[name], res.std[name]
        assert math.isfinite(std) and std > 0
        assert abs(est - value) < 3 * std, f"{name}: {est} +- {std}, truth {value}"
    for d, drop in zip(res.drops, drops):
        assert d.initial_from == "estimated"
        for label, where, key in BIAS_TRUTH:
            true = np.asarray(drop.truth[key], dtype=np.float64)
            names = NUISANCE_NAMES[where]
            for name, t in zip(names, true):
                e = d.nuisance[name]
                assert math.isfinite(e["std"]) and e["std"] > 0, (d.label, name)
                assert abs(e["value"] - t) < 3 * e["std"], (d.label, name, e, t)
        y0 = np.asarray(drop.truth["initial_state"])
        ang = (_angles_deg(d.initial_state[6:10]) - _angles_deg(y0[6:10]) + 180) % 360 - 180
        assert np.all(np.abs(ang[1:]) < 0.5), ang                      # pitch, roll, deg
        assert abs(ang[0]) < 3 * math.degrees(d.nuisance["att_d"]["std"]), (ang, d.nuisance)
        assert np.allclose(d.initial_state[0:6], y0[0:6], atol=0.05)
        # The whiteness of every residual series passes (calm air, the right model).
        assert d.not_white() == [], d.whiteness
    text = res.summary()
    for word in ("gyro bias:", "accel bias:", "wind:", "attitude:", "correlation:",
                 "least determined:"):
        assert word in text
    data = json.loads(json.dumps(res.to_json(), allow_nan=False))
    nuis = data["drops"][0]["nuisance"]
    assert {"gyro_bias_x", "accel_bias_z", "wind_e", "att_d"} <= set(nuis)
    assert set(nuis["gyro_bias_x"]) == {"value", "std", "units"}
    assert data["drops"][0]["whiteness"]["gyro"]["white"] == [True, True, True]
    assert data["model_error"] is False


def test_multi_rate_nan_masks_per_column(drops):
    """Signals at different rates share /time (the GPS is NaN in 9 rows of 10); single
    columns may miss too: every NaN entry, and only those, is left out of the residuals."""
    rng = np.random.default_rng(4)
    masked = []
    for drop in drops:
        vel = drop.signals["vel_ned"].values.copy()
        acc = drop.signals["accel"].values.copy()
        rows = np.flatnonzero(np.isfinite(vel[:, 0]))
        vel[rng.choice(rows, 10, replace=False), 2] = np.nan          # one column of a fix
        acc[rng.choice(acc.shape[0], 40, replace=False), 1] = np.nan
        sig = dict(drop.signals)
        sig["vel_ned"] = Signal.of("vel_ned", vel, drop.signals["vel_ned"].sigma)
        sig["accel"] = Signal.of("accel", acc, drop.signals["accel"].sigma,
                                 sensor_position=drop.signals["accel"].sensor_position)
        masked.append(drop.replace(signals=sig))
    pr = Problem(masked, FREE, wind=True)
    n_finite = sum(int(np.isfinite(s.values).sum()) for d in masked for s in d.signals.values())
    assert pr.n_data == n_finite
    out = pr.evaluate(pr.x0)
    assert int(np.asarray(out["used"]).sum()) == n_finite
    for k, drop in enumerate(masked):
        used = pr.unpack_rows(k, np.asarray(out["used"])[dict(pr.row_blocks())[k]])
        r = pr.unpack_rows(k, np.asarray(out["r"])[dict(pr.row_blocks())[k]])
        for name, sig in drop.signals.items():
            assert np.array_equal(used[name].astype(bool), np.isfinite(sig.values)), name
            assert np.all(r[name][~np.isfinite(sig.values)] == 0.0)
        assert np.isfinite(drop.signals["vel_ned"].values[:, 0]).mean() == pytest.approx(
            0.1, abs=0.01)


def test_each_nuisance_can_be_switched_off(drops):
    from fit.fit_command import options_from_args, register_fit_arguments
    parser = argparse.ArgumentParser()
    register_fit_arguments(parser)
    opts = options_from_args(parser.parse_args(["d.h5", "--no-biases", "--time-offset"]))
    assert (opts.gyro_bias, opts.accel_bias, opts.time_offset) == (False, False, True)
    opts = options_from_args(parser.parse_args(["d.h5", "--no-accel-bias", "--yaw-starts",
                                                "6"]))
    assert (opts.gyro_bias, opts.accel_bias, opts.yaw_starts) == (True, False, 6)
    assert "--no-biases" in parser.format_help() and "--time-offset" in parser.format_help()
    drop = drops[0]
    p = prepare_drop(drop, gyro_bias=False, accel_bias=False)
    assert not p.free[GYRO_BIAS].any() and not p.free[ACCEL_BIAS].any()
    assert not p.free[WIND].any() and p.free[ATT].all()
    p = prepare_drop(drop, time_offset=True)
    assert p.free[TIME_OFFSET].all()
    no_gps = drop.replace(signals={k: drop.signals[k] for k in ("gyro", "accel")})
    p = prepare_drop(no_gps, time_offset=True)
    assert not p.free[TIME_OFFSET].any() and any("time offset not fitted" in n
                                                 for n in p.notes)
    pr = Problem([drop], FREE, wind=True, gyro_bias=False)
    assert pr.n_x == 3 + int(pr.drops[0].free.sum()) and not pr.drops[0].free[GYRO_BIAS].any()


def _shifted_drop(truth_system, tau):
    """A drop whose inertial samples stamped ``t`` measure the motion at ``t - tau``: a
    200 Hz synthesis, the IMU rows taken ``tau`` earlier, everything decimated to 50 Hz, GPS at
    5 Hz."""
    step = int(round(tau * 200.0))
    fine = synthesize(truth_system, t1=10.0 + tau, rate=200.0, signals=IMU_GPS,
                      include_initial_state=False, nominal=NOMINAL, theta0_deg=30.0,
                      phi0_deg=10.0, omega_B=(0.05, -0.1, 0.1), wind_ned=(2.0, -1.0, 0.0),
                      gyro_bias=(0.01, -0.02, 0.005), accel_bias=(0.1, -0.05, 0.08), seed=23)
    idx = np.arange(step, fine.n_samples, 4)
    sig = {}
    for name, s in fine.signals.items():
        v = s.values[idx - step] if name in ("gyro", "accel") else s.values[idx].copy()
        if name in ("pos_ned", "vel_ned"):
            v[np.arange(idx.size) % 10 != 0] = np.nan
        sig[name] = Signal.of(name, v, s.sigma, sensor_position=s.sensor_position)
    return fine.replace(time=fine.time[idx], signals=sig)


def test_time_offset_is_recovered(truth_system):
    """An inertial unit 0.1 s late against the GPS (over 10 s with a 5 Hz GPS the offset is
    determined to about 10 ms)."""
    tau = 0.1
    drop = _shifted_drop(truth_system, tau)
    res = identify([drop], FREE, options=FitOptions(wind=True, time_offset=True))
    e = res.drops[0].nuisance["time_offset"]
    assert e["units"] == "s" and 0 < e["std"] < 0.03
    assert abs(e["value"] - tau) < 3 * e["std"], e
    assert e["value"] > 3 * e["std"], e                    # told apart from no offset
    for name, value in TRUTH.items():
        assert abs(res.values[name] - value) < 3 * res.std[name], (name, res.values[name])


def test_jacobian_with_inertial_nuisance_matches_central_differences(truth_system):
    """Biases, wind, position, time offset and the initial state through the two-step
    forward-mode Jacobian (the solve's sensitivities, then the prediction), against central
    differences of the residuals at tight tolerances."""
    import jax
    import jax.numpy as jnp
    drop = synthesize(truth_system, t1=2.0, rate=10.0, gps_rate=5.0, signals=IMU_GPS,
                      include_initial_state=False, nominal=NOMINAL, theta0_deg=30.0,
                      phi0_deg=10.0, wind_ned=(2.0, -1.0, 0.0), seed=24)
    pr = Problem([drop], FREE, wind=True, time_offset=True,
                 config=FIT.replace(rtol=1e-10, atol=1e-12, max_steps=20000))
    assert pr.drops[0].free.all()
    rng = np.random.default_rng(5)
    x = pr.x0 + 1e-3 * rng.standard_normal(pr.n_x)
    x[pr.nuisance_columns[0][-1]] = 0.02                      # a time offset of 20 ms
    out = pr.evaluate(x)
    J = pr.jacobian(out)
    fn = jax.jit(pr.residual_fn())
    assert np.allclose(np.asarray(fn(jnp.asarray(x))), out["r"], atol=1e-6)
    h = 1e-4
    for i in range(pr.n_x):
        e = np.zeros(pr.n_x)
        e[i] = h
        fd = (np.asarray(fn(jnp.asarray(x + e))) - np.asarray(fn(jnp.asarray(x - e)))) / (2 * h)
        scale = max(np.abs(fd).max(), 1e-12)
        assert np.abs(fd - J[:, i]).max() < 2e-3 * scale, (i, np.abs(fd - J[:, i]).max(),
                                                            scale)


@pytest.fixture(scope="module")
def single_release():
    return dict(theta0_deg=30.0, phi0_deg=10.0, psi0_deg=150.0, omega_B=(0.05, -0.10, 0.10),
                wind_ned=(1.0, 2.0, 0.0), gyro_bias=(0.005, 0.01, -0.005),
                accel_bias=(0.05, 0.05, -0.05), seed=25)


def test_yaw_multi_start_finds_the_yaw(truth_system, single_release):
    """A start whose yaw is half a turn wrong and marked as unknown: the first horizon is
    scored at four yaw values, the drop restarts from the best, and the fit ends at the
    truth."""
    from fit.prepare import restart_values
    drop = synthesize(truth_system, **SHORT, **single_release)
    p = prepare_drop(drop, wind=True)
    yaw = float(np.asarray(euler_angles(p.q_ref))[0])
    p.eta0, p.q_ref = restart_values(p, yaw + math.pi)
    p.yaw_known = False
    res = identify([p], FREE, options=FitOptions(wind=True))
    d = res.drops[0]
    assert any("the best of 4" in n for n in d.notes), d.notes
    err = (_angles_deg(d.initial_state[6:10]) - _angles_deg(drop.truth["initial_state"][6:10])
           + 180) % 360 - 180
    assert np.all(np.abs(err) < 2.0), err
    for name, value in TRUTH.items():
        assert abs(res.values[name] - value) < 3 * res.std[name], (name, res.values[name])


def test_turbulence_shows_as_model_error(truth_system, single_release):
    """In turbulence the output-error residuals are correlated: the fit says so and names the
    filter-error method."""
    drop = synthesize(truth_system, **SHORT, **single_release, turbulence=0.05)
    res = identify([drop], FREE, options=FitOptions(wind=True))
    assert res.model_error
    assert any("--process-noise" in w and "lag-1 autocorrelation" in w
               for w in res.warnings), res.warnings
    assert res.drops[0].not_white()
    assert "residuals not white" in res.summary()


def test_levenberg_marquardt_on_chosen_columns_holds_the_others():
    """The nuisance-first stage steps only the nuisance columns: on a linear least-squares
    toy, the held entry stays put and the others reach NumPy's least-squares solution with
    it fixed."""
    from types import SimpleNamespace

    from fit.optimizers import levenberg_marquardt
    from fit.progress import FitProgress

    rng = np.random.default_rng(3)
    A = rng.standard_normal((40, 3))
    b = rng.standard_normal(40)

    def obj(x):
        r = A @ x - b
        return {"chi2": float(r @ r), "JtJ": A.T @ A, "Jtr": A.T @ r, "ok": np.array([True]),
                "n_active": 40}
    obj.problem = SimpleNamespace(physical=lambda x: {})
    x0 = np.array([0.7, 0.0, 0.0])
    x, _, converged = levenberg_marquardt(obj, x0, max_iter=50, tol=1e-10,
                                          progress=FitProgress(False), stage="toy",
                                          columns=np.array([1, 2]))
    expected = np.linalg.lstsq(A[:, 1:], b - A[:, 0] * 0.7, rcond=None)[0]
    assert converged
    assert x[0] == 0.7
    assert np.allclose(x[1:], expected, rtol=1e-6, atol=1e-8)
