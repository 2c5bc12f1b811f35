"""The drop-test file format (docs/droptest.md): round trip, read-only reading, every refusal
rule, the model-predicted signals, and ``paradyn-fit info``."""

from __future__ import annotations

import hashlib
import json
import os
import re

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import paradyn_jax as pj
from fit.cli import main
from fit.droptest import DropTest, ExtraSignal, Signal, read_droptest, write_droptest
from fit.errors import DropTestError
from fit.signals import KNOWN_SIGNALS, model_signals, signal_residual
from paradyn_jax.errors import ParadynError
from paradyn_jax.kinematics import wrap_angle
from paradyn_jax.presets import personnel_config

N = 40


def make_drop(**changes) -> DropTest:
    """A small synthetic drop written by hand (no simulation)."""
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 0.78, N)
    theta = 0.3 * np.cos(2.0 * t)
    theta[5] = np.nan
    pos = np.column_stack([t, 0.1 * t, 6.0 * t])
    pos[7] = np.nan
    fields = dict(
        time=t,
        signals={"theta": Signal.of("theta", theta, 0.005),
                 "q": Signal.of("q", rng.normal(size=N)),
                 "pos_ned": Signal.of("pos_ned", pos, [0.5, 0.5, 1.0])},
        config=personnel_config("flat_circular", Cmq=-0.08),
        initial_state=np.array([-3.0, 0, 5.3, 0, 0, 0, 0.97, 0, 0.26, 0, 0, 0, 0]),
        truth={"mu11": 0.2, "mu33": 0.4, "seed": 3, "formulation": "kirchhoff",
               "omega_B": np.array([0.0, 0.1, 0.2]), "names": np.array(["a", "bc"])},
        title="hand-made drop", source="synthetic", created="2025-01-01T00:00:00+00:00",
        extra_signals={"battery_V": ExtraSignal(np.linspace(12, 11, N).astype(np.float32),
                                                {"units": "V", "note": "logger"})},
    )
    fields.update(changes)
    return DropTest(**fields)


@pytest.fixture
def drop_file(tmp_path):
    path = tmp_path / "drop.h5"
    write_droptest(path, make_drop())
    return path


def sha256(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


# -- round trip and read-only ------------------------------------------------------------

def test_round_trip_is_exact(drop_file):
    drop = make_drop()
    back = read_droptest(drop_file)
    assert back == drop
    assert np.array_equal(back.time, drop.time)
    for name, sig in drop.signals.items():
        assert back.signals[name].units == sig.units
        assert np.array_equal(back.signals[name].values, sig.values, equal_nan=True)
        assert back.signals[name].values.dtype == np.float64
    assert back.signals["theta"].sigma == 0.005
    assert back.signals["q"].sigma is None
    assert np.array_equal(back.signals["pos_ned"].sigma, [0.5, 0.5, 1.0])
    assert back.config == drop.config
    assert np.array_equal(back.initial_state, drop.initial_state)
    assert back.truth["mu11"] == 0.2 and back.truth["seed"] == 3
    assert back.truth["formulation"] == "kirchhoff"
    assert list(back.truth["names"]) == ["a", "bc"]
    extra = back.extra_signals["battery_V"]
    assert extra.values.dtype == np.float32 and extra.attrs == {"units": "V", "note": "logger"}
    assert (back.title, back.source, back.created) == (drop.title, drop.source, drop.created)
    # A second write of what was read gives the same drop again.
    again = drop_file.parent / "again.h5"
    write_droptest(again, back)
    assert read_droptest(again) == drop
    twice = drop_file.parent / "twice.h5"
    write_droptest(twice, back)
    assert sha256(again) == sha256(twice)              # the writer is deterministic


def test_optional_parts_absent(tmp_path):
    drop = make_drop(initial_state=None, truth=None, source=None, extra_signals={})
    assert drop.source == "measured"
    write_droptest(tmp_path / "m.h5", drop)
    back = read_droptest(tmp_path / "m.h5")
    assert back == drop and back.initial_state is None and back.truth is None


def test_reader_leaves_file_byte_identical(drop_file):
    before, mtime = sha256(drop_file), os.stat(drop_file).st_mtime_ns
    read_droptest(drop_file)
    read_droptest(str(drop_file))
    assert sha256(drop_file) == before
    assert os.stat(drop_file).st_mtime_ns == mtime


def test_writer_is_atomic(tmp_path):
    path = tmp_path / "d.h5"
    path.write_bytes(b"old contents")
    write_droptest(path, make_drop())
    assert read_droptest(path) == make_drop()
    assert sorted(os.listdir(tmp_path)) == ["d.h5"]        # no temporary file left behind
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~umask  # not the private temp-file mode
    with pytest.raises(ParadynError, match="does not exist"):
        write_droptest(tmp_path / "no" / "such" / "d.h5", make_drop())
    assert sorted(os.listdir(tmp_path)) == ["d.h5"]


def test_drop_is_frozen_and_read_only():
    drop = make_drop()
    with pytest.raises(AttributeError):
        drop.title = "x"                                  # frozen dataclass
    with pytest.raises(ValueError):
        drop.time[0] = 1.0                                # arrays are read-only
    assert drop.n_samples == N
    assert drop.rate == pytest.approx((N - 1) / 0.78)
    # The system of the file's configuration; its name stays in the configuration (a label
    # is not part of a System).
    assert float(drop.system().mu11) == drop.config["added_mass"]["mu11"]
    assert drop.config["name"] == "personnel-flat_circular"


# -- refusals: one crafted file per rule ----------------------------------------------------

def _set_attr(obj, key, value):
    def edit(f):
        f[obj].attrs[key] = value
    return edit


def _del(name, attr=None):
    def edit(f):
        if attr is None:
            del f[name]
        else:
            del f[name].attrs[attr]
    return edit


def _replace(name, data, attrs=None):
    def edit(f):
        old = dict(f[name].attrs) if name in f else {}
        if name in f:
            del f[name]
        ds = f.create_dataset(name, data=data)
        for k, v in (old if attrs is None else attrs).items():
            ds.attrs[k] = v
    return edit


def _config(**overrides):
    return json.dumps(personnel_config("flat_circular", **overrides))


def _shorten(f):
    """Every dataset cut to 5 samples: N < 10."""
    for name in ["time", "signals/theta", "signals/q", "signals/pos_ned",
                 "signals/battery_V"]:
        _replace(name, f[name][:5])(f)


def _only_extra(f):
    for name in ["theta", "q", "pos_ned"]:
        del f["signals"][name]


def _bad_time(value, index):
    def edit(f):
        t = f["time"][()]
        t[index] = value
        _replace("time", t)(f)
    return edit


def _all_nan(f):
    _replace("signals/theta", np.full(N, np.nan))(f)


def _string_signal(f):
    _replace("signals/theta", np.array(["x"] * N, dtype="S1"))(f)


def _group_signal(f):
    del f["signals/theta"]
    f["signals"].create_group("theta")


def _measured_with_truth(f):
    f.attrs["source"] = "measured"


REFUSALS = {
    "missing format": (_del("/", "format"), ["attribute 'format'", "missing"]),
    "wrong format": (_set_attr("/", "format", "something-else"), ["attribute 'format'"]),
    "missing format_version": (_del("/", "format_version"), ["'format_version'", "missing"]),
    "format_version 3": (_set_attr("/", "format_version", 3), ["'format_version'", "future"]),
    "format_version 0": (_set_attr("/", "format_version", 0), ["'format_version'", "unknown"]),
    "format_version text": (_set_attr("/", "format_version", "1"), ["'format_version'",
                                                                     "integer"]),
    "bad source": (_set_attr("/", "source", "wind tunnel"), ["attribute 'source'"]),
    "missing /system": (_del("system"), ["group /system", "missing"]),
    "missing config": (_del("system", "config"), ["attribute 'config' of /system", "missing"]),
    "config not JSON": (_set_attr("system", "config", "{not json"), ["'config' of /system",
                                                                    "JSON"]),
    "config invalid": (_set_attr("system", "config", _config(mu33=-1.0)),
                       ["'config' of /system", "added_mass.mu33"]),
    "config unknown key": (_set_attr("system", "config", json.dumps(
        {**personnel_config(), "colour": "red"})), ["'config' of /system", "colour"]),
    "missing /time": (_del("time"), ["dataset /time", "missing"]),
    "time 2-D": (_replace("time", np.zeros((N, 2))), ["dataset /time", "shape"]),
    "time non-increasing": (_bad_time(0.1, 10), ["dataset /time", "increasing", "time[10] = 0.1"]),
    "time repeated": (_bad_time(0.0, 1), ["dataset /time", "increasing"]),
    "time NaN": (_bad_time(np.nan, 3), ["dataset /time", "finite", "time[3]"]),
    "time inf": (_bad_time(np.inf, N - 1), ["dataset /time", "finite"]),
    "time units": (_set_attr("time", "units", "ms"), ["attribute 'units' of /time"]),
    "N < 10": (_shorten, ["dataset /time", "at least 10"]),
    "missing /signals": (_del("signals"), ["group /signals", "missing"]),
    "no known signal": (_only_extra, ["group /signals", "no known signal"]),
    "signal too short": (_replace("signals/theta", np.zeros(N - 1)),
                         ["dataset /signals/theta", "shape", "/time"]),
    "vector signal 1-D": (_replace("signals/pos_ned", np.zeros(N)),
                          ["dataset /signals/pos_ned", "shape"]),
    "vector signal 2 columns": (_replace("signals/pos_ned", np.zeros((N, 2))),
                                ["dataset /signals/pos_ned", "shape"]),
    "signal all NaN": (_all_nan, ["dataset /signals/theta", "no finite sample"]),
    "signal inf": (_replace("signals/q", np.full(N, np.inf)), ["dataset /signals/q",
                                                                "infinite"]),
    "signal not numbers": (_string_signal, ["dataset /signals/theta", "real numbers"]),
    "signal is a group": (_group_signal, ["dataset /signals/theta", "group"]),
    "wrong units": (_set_attr("signals/theta", "units", "deg"),
                    ["attribute 'units' of /signals/theta", "'rad'", "'deg'"]),
    "wrong vector units": (_set_attr("signals/pos_ned", "units", "ft"),
                           ["attribute 'units' of /signals/pos_ned", "'m'"]),
    "missing units": (_del("signals/q", "units"), ["attribute 'units' of /signals/q",
                                                   "missing"]),
    "negative sigma": (_set_attr("signals/theta", "sigma", -0.1),
                       ["attribute 'sigma' of /signals/theta"]),
    "sigma wrong length": (_set_attr("signals/pos_ned", "sigma", [1.0, 2.0]),
                           ["attribute 'sigma' of /signals/pos_ned"]),
    "initial_state shape": (_replace("initial_state", np.zeros(12)),
                            ["dataset /initial_state", "(13,)"]),
    "initial_state NaN": (_replace("initial_state", np.full(13, np.nan)),
                          ["dataset /initial_state", "finite"]),
    "truth in measured file": (_measured_with_truth, ["group /truth", "measured"]),
}


@pytest.mark.parametrize("case", list(REFUSALS))
def test_refusal(case, drop_file):
    edit, needles = REFUSALS[case]
    with h5py.File(drop_file, "r+") as f:
        edit(f)
    before = sha256(drop_file)
    with pytest.raises(DropTestError) as info:
        read_droptest(drop_file)
    message = str(info.value)
    assert isinstance(info.value, ValueError)
    assert "\n" not in message
    assert message.startswith(f"{drop_file}: ")
    for needle in needles:
        assert needle in message, (needle, message)
    assert sha256(drop_file) == before                 # a refused file is not touched either


@pytest.mark.parametrize("cut", [0.5, 0.9, 100])
def test_truncated_file_refused(drop_file, cut):
    data = drop_file.read_bytes()
    size = cut if isinstance(cut, int) else int(len(data) * cut)
    drop_file.write_bytes(data[:size])
    with pytest.raises(DropTestError) as info:
        read_droptest(drop_file)
    message = str(info.value)
    assert message.startswith(f"{drop_file}: ") and "\n" not in message


@pytest.mark.parametrize("content", [b"time,theta\n0,0.1\n", b""])
def test_not_hdf5_refused(tmp_path, content):
    path = tmp_path / "notes.h5"
    path.write_bytes(content)
    with pytest.raises(DropTestError, match="not an HDF5 file") as info:
        read_droptest(path)
    assert str(info.value).startswith(f"{path}: ")


def test_missing_file_and_folder_refused(tmp_path):
    with pytest.raises(DropTestError, match="no such file"):
        read_droptest(tmp_path / "absent.h5")
    with pytest.raises(DropTestError, match="folder"):
        read_droptest(tmp_path)


def test_other_hdf5_file_refused(tmp_path):
    path = tmp_path / "trajectory.h5"
    with h5py.File(path, "w") as f:                    # e.g. the output of `paradyn simulate`
        f.create_dataset("time", data=np.arange(20.0))
    with pytest.raises(DropTestError, match="attribute 'format' of /: missing"):
        read_droptest(path)


def test_constructor_refuses_like_the_reader():
    with pytest.raises(DropTestError, match=r"^DropTest: dataset /signals/theta: has shape"):
        make_drop(signals={"theta": Signal.of("theta", np.zeros(N - 2))})
    with pytest.raises(DropTestError, match="unknown signal name"):
        make_drop(signals={"alpha": Signal(np.zeros(N), "rad")})
    with pytest.raises(DropTestError, match="units"):
        make_drop(signals={"theta": Signal(np.zeros(N), "deg")})
    with pytest.raises(DropTestError, match="added_mass.mu11"):
        make_drop(config=personnel_config(mu11=float("nan")))
    with pytest.raises(DropTestError, match="known signal name"):
        make_drop(extra_signals={"theta": ExtraSignal(np.zeros(N))})
    with pytest.raises(DropTestError, match="/time"):
        make_drop(time=np.linspace(1.0, 0.0, N))


# -- format version 2: the inertial unit ----------------------------------------------------

R_SENSOR = np.array([0.1, -0.05, 8.5])


def make_v2_drop(**changes) -> DropTest:
    """``make_drop`` with a gyro (scalar sigma) and an accelerometer (per-column sigma, at a
    lever arm), and a GPS position at a quarter of the rate (NaN between fixes)."""
    rng = np.random.default_rng(1)
    gyro = rng.normal(scale=0.1, size=(N, 3))
    accel = rng.normal(size=(N, 3)) + [0.0, 0.0, -9.8]
    accel[3] = np.nan
    base = make_drop()
    pos = base.signals["pos_ned"].values.copy()
    pos[np.arange(N) % 4 != 0] = np.nan
    signals = {**base.signals,
               "pos_ned": Signal.of("pos_ned", pos, [0.5, 0.5, 1.0]),
               "gyro": Signal.of("gyro", gyro, 0.002),
               "accel": Signal.of("accel", accel, [0.05, 0.05, 0.08],
                                  sensor_position=R_SENSOR)}
    return make_drop(**{"signals": signals, **changes})


def test_version2_round_trip(tmp_path):
    drop = make_v2_drop()
    assert drop.format_version == 2
    path = tmp_path / "imu.h5"
    write_droptest(path, drop)
    with h5py.File(path, "r") as f:
        assert f.attrs["format_version"] == 2
        assert f["signals/accel"].attrs["units"] == "m/s^2"
        np.testing.assert_array_equal(f["signals/accel"].attrs["sensor_position"], R_SENSOR)
        assert "sensor_position" not in f["signals/gyro"].attrs
    back = read_droptest(path)
    assert back == drop
    assert list(back.signals) == ["theta", "q", "pos_ned", "gyro", "accel"]
    accel = back.signals["accel"]
    np.testing.assert_array_equal(accel.sensor_position, R_SENSOR)
    np.testing.assert_array_equal(accel.sigma, [0.05, 0.05, 0.08])
    assert accel.units == "m/s^2" and back.signals["gyro"].sigma == 0.002
    assert back.signals["gyro"].sensor_position is None
    np.testing.assert_array_equal(accel.values, drop.signals["accel"].values)
    # Per-signal rates: the GPS position at a quarter of the record's rate.
    assert back.signal_rate("gyro") == pytest.approx(back.rate)
    assert back.signal_rate("pos_ned") == pytest.approx(back.rate / 4)
    # A different sensor position is a different drop.
    other = make_drop(signals={**drop.signals, "accel": Signal.of(
        "accel", accel.values, accel.sigma, sensor_position=[0.0, 0.0, 8.5])})
    assert other != drop


def test_version1_files_unchanged(tmp_path, drop_file):
    """A drop of version-1 signals is still written as format_version 1; the shipped version-1
    drops read as before."""
    assert make_drop().format_version == 1
    with h5py.File(drop_file, "r") as f:
        assert f.attrs["format_version"] == 1
        assert f.attrs["format_version"].dtype == np.int64
        assert all("sensor_position" not in f["signals"][k].attrs for k in f["signals"])
    import pathlib
    drops = pathlib.Path(__file__).resolve().parent.parent / "data" / "drops"
    for name in ("planar_theta30.h5", "spatial_theta25_phi15.h5",
                 "dropout_theta40_noinit.h5"):
        with h5py.File(drops / name, "r") as f:
            assert f.attrs["format_version"] == 1
        drop = read_droptest(drops / name)
        assert drop.format_version == 1
        assert list(drop.signals) == ["theta", "phi", "psi", "p", "q", "r", "pos_ned",
                                      "vel_ned"]
        assert all(sig.sensor_position is None for sig in drop.signals.values())
        out = tmp_path / name
        write_droptest(out, drop)
        assert read_droptest(out) == drop
        with h5py.File(out, "r") as f:
            assert f.attrs["format_version"] == 1


@pytest.fixture
def v2_file(tmp_path):
    path = tmp_path / "imu.h5"
    write_droptest(path, make_v2_drop())
    return path


def _as_version1(f):
    f.attrs["format_version"] = np.int64(1)


def _accel_only_version1(f):
    del f["signals/gyro"]
    f.attrs["format_version"] = np.int64(1)


V2_REFUSALS = {
    "missing sensor_position": (_del("signals/accel", "sensor_position"),
                                ["attribute 'sensor_position' of /signals/accel", "missing"]),
    "sensor_position shape (2,)": (_set_attr("signals/accel", "sensor_position", [0.0, 8.5]),
                                   ["attribute 'sensor_position' of /signals/accel", "(3,)"]),
    "sensor_position shape (3, 1)": (
        _set_attr("signals/accel", "sensor_position", np.zeros((3, 1))),
        ["attribute 'sensor_position' of /signals/accel", "(3,)"]),
    "sensor_position scalar": (_set_attr("signals/accel", "sensor_position", 8.5),
                               ["attribute 'sensor_position' of /signals/accel", "(3,)"]),
    "sensor_position NaN": (_set_attr("signals/accel", "sensor_position", [0.0, np.nan, 8.5]),
                            ["attribute 'sensor_position' of /signals/accel", "finite"]),
    "sensor_position inf": (_set_attr("signals/accel", "sensor_position", [np.inf, 0.0, 8.5]),
                            ["attribute 'sensor_position' of /signals/accel", "finite"]),
    "sensor_position text": (_set_attr("signals/accel", "sensor_position", "store"),
                             ["attribute 'sensor_position' of /signals/accel", "numbers"]),
    "gyro units deg/s": (_set_attr("signals/gyro", "units", "deg/s"),
                         ["attribute 'units' of /signals/gyro", "'rad/s'", "'deg/s'"]),
    "accel units g": (_set_attr("signals/accel", "units", "g"),
                      ["attribute 'units' of /signals/accel", "'m/s^2'"]),
    "accel units m/s2": (_set_attr("signals/accel", "units", "m/s2"),
                         ["attribute 'units' of /signals/accel", "'m/s^2'"]),
    "gyro shape (N,)": (_replace("signals/gyro", np.zeros(N)),
                        ["dataset /signals/gyro", "shape", "(N, 3)"]),
    "accel shape (N, 2)": (_replace("signals/accel", np.zeros((N, 2))),
                           ["dataset /signals/accel", "shape", "(N, 3)"]),
    "gyro in a version-1 file": (_as_version1, ["dataset /signals/gyro", "format_version 2",
                                                "format_version 1"]),
    "accel in a version-1 file": (_accel_only_version1, ["dataset /signals/accel",
                                                         "format_version 1"]),
}


@pytest.mark.parametrize("case", list(V2_REFUSALS))
def test_version2_refusal(case, v2_file):
    edit, needles = V2_REFUSALS[case]
    with h5py.File(v2_file, "r+") as f:
        edit(f)
    before = sha256(v2_file)
    with pytest.raises(DropTestError) as info:
        read_droptest(v2_file)
    message = str(info.value)
    assert isinstance(info.value, ParadynError)
    assert "\n" not in message
    assert message.startswith(f"{v2_file}: ")
    for needle in needles:
        assert needle in message, (needle, message)
    assert sha256(v2_file) == before


def test_version2_constructor_refuses():
    drop = make_v2_drop()
    accel = drop.signals["accel"]
    cases = [
        (Signal.of("accel", accel.values, 0.05), "sensor_position"),
        (Signal.of("accel", accel.values, 0.05, sensor_position=[0.0, 1.0]), "(3,)"),
        (Signal.of("accel", accel.values, 0.05, sensor_position=[0, np.nan, 1]), "finite"),
    ]
    for sig, needle in cases:
        with pytest.raises(DropTestError, match=re.escape(needle)) as info:
            make_drop(signals={**drop.signals, "accel": sig})
        assert "/signals/accel" in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(DropTestError, match="only accel carries a sensor position"):
        make_drop(signals={**drop.signals, "gyro": Signal.of(
            "gyro", drop.signals["gyro"].values, sensor_position=[0, 0, 1])})
    with pytest.raises(DropTestError, match="sensor_position must be 3 numbers"):
        Signal.of("accel", accel.values, sensor_position="store")


def test_unknown_signals_carried_through(tmp_path, drop_file):
    with h5py.File(drop_file, "r+") as f:
        ds = f["signals"].create_dataset("comment", data="dropped from 300 m",
                                         dtype=h5py.string_dtype())
        ds.attrs["by"] = "range crew"
        f["signals"].create_dataset("counts", data=np.arange(N, dtype=np.int16))
    drop = read_droptest(drop_file)
    assert set(drop.extra_signals) == {"battery_V", "comment", "counts"}
    out = tmp_path / "copy.h5"
    write_droptest(out, drop)
    with h5py.File(out, "r") as f:
        assert f["signals/counts"].dtype == np.int16
        assert np.array_equal(f["signals/counts"][()], np.arange(N))
        assert f["signals/comment"].asstr()[()] == "dropped from 300 m"
        assert f["signals/comment"].attrs["by"] == "range crew"
    assert read_droptest(out) == drop


# -- model-predicted signals ----------------------------------------------------------------

def _states(n=7, seed=1):
    rng = np.random.default_rng(seed)
    ys = rng.normal(size=(n, 13))
    ys[:, 6:10] /= np.linalg.norm(ys[:, 6:10], axis=1, keepdims=True)
    return jnp.asarray(ys)


def test_model_signals_match_the_simulator():
    system = pj.personnel(Cmq=-0.08, wind_ned=[1.0, -2.0, 0.5])
    ys = _states()
    out = model_signals(system, ys)
    assert set(out) == set(KNOWN_SIGNALS)
    sol = pj.Solution(ts=jnp.arange(7.0), ys=ys, result=None, num_steps=0,
                      num_accepted_steps=0, num_rejected_steps=0)
    euler = np.asarray(sol.euler_angles())
    np.testing.assert_allclose(out["psi"], euler[:, 0], atol=1e-14)
    np.testing.assert_allclose(out["theta"], euler[:, 1], atol=1e-14)
    np.testing.assert_allclose(out["phi"], euler[:, 2], atol=1e-14)
    np.testing.assert_allclose(out["tilt"], sol.tilt(), atol=1e-7)   # acos loses digits
    np.testing.assert_array_equal(out["q"], ys[:, 4])
    np.testing.assert_array_equal(out["pos_ned"], ys[:, 10:13])
    # Ground velocity is the position rate of the equations of motion (wind included).
    for t, y in enumerate(ys):
        dy = pj.vector_field(0.0, y, system)
        np.testing.assert_allclose(out["vel_ned"][t], dy[10:13], rtol=1e-12, atol=1e-12)
    assert out["vel_ned"].shape == (7, 3) and out["theta"].shape == (7,)


def test_model_signals_jit_and_grad():
    system = pj.personnel(Cmq=-0.08)
    ys = _states()
    f = jax.jit(model_signals, static_argnames="names")
    out = f(system, ys, names=("theta", "vel_ned"))
    assert set(out) == {"theta", "vel_ned"}
    np.testing.assert_allclose(out["theta"], model_signals(system, ys, ("theta",))["theta"])
    # Gradients are finite, in exact vertical descent too (tilt = 0).
    vertical = jnp.zeros(13).at[6].set(1.0).at[2].set(6.0)
    for name in ("tilt", "theta", "phi", "psi", "vel_ned"):
        g = jax.grad(lambda y: jnp.sum(model_signals(system, y, (name,))[name]))(vertical)
        assert np.all(np.isfinite(g)), name
    g = jax.grad(lambda s: jnp.sum(model_signals(s, ys, ("vel_ned",))["vel_ned"]))(system)
    np.testing.assert_allclose(g.wind_ned, [7.0, 7.0, 7.0])
    with pytest.raises(ValueError, match="unknown"):
        model_signals(system, ys, ("alpha",))


def test_residual_wraps_angles():
    assert float(wrap_angle(jnp.pi)) == pytest.approx(np.pi)
    assert float(wrap_angle(-jnp.pi)) == pytest.approx(np.pi)
    assert float(signal_residual("psi", 3.1, -3.1)) == pytest.approx(6.2 - 2 * np.pi)
    assert float(signal_residual("theta", 1.0, -1.0)) == pytest.approx(2.0)
    assert np.isnan(float(signal_residual("phi", jnp.nan, 0.0)))


# -- paradyn-fit info -----------------------------------------------------------------------

def test_info_prints_summary(drop_file, capsys):
    assert main(["info", str(drop_file)]) == 0
    out = capsys.readouterr().out
    for needle in [str(drop_file), "hand-made drop", "40 samples", "theta", "rad/s",
                   "pos_ned", "NaN", "sigma 0.005", "mu11 0.2", "mu33 0.4",
                   "personnel-flat_circular", "initial state: present", "truth: present",
                   "battery_V", "format version 1"]:
        assert needle in out, needle


def test_info_shows_the_inertial_unit(v2_file, capsys):
    assert main(["info", str(v2_file)]) == 0
    out = capsys.readouterr().out
    rate = (N - 1) / 0.78
    for needle in ["format version 2", "gyro", "accel", "m/s^2", "sensor at [0.1, -0.05, 8.5] m",
                   f"{rate:.4g} Hz", f"{rate / 4:.4g} Hz", "NaN  75.0%"]:
        assert needle in out, (needle, out)


def test_info_bad_file_one_line_error(tmp_path, drop_file, capsys):
    bad = tmp_path / "bad.h5"
    bad.write_text("not hdf5")
    assert main(["info", str(bad)]) != 0
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err
    assert str(bad) in captured.err
    # A good and a bad file: the good one is summarised, the exit status still says failure.
    assert main(["info", str(drop_file), str(bad)]) == 2
    captured = capsys.readouterr()
    assert "hand-made drop" in captured.out and captured.err.count("\n") == 1


def test_cli_help_and_usage_errors(capsys):
    for argv in (["--help"], ["info", "--help"], ["synth", "--help"]):
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code
        assert rc == 0, argv
        assert "usage" in capsys.readouterr().out.lower()
    with pytest.raises(SystemExit) as e:
        main(["info"])                                   # no file
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
