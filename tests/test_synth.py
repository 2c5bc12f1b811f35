"""Synthetic drop tests (fit.synth), ``paradyn-fit synth``, and the shipped drops of
data/drops."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

import paradyn_jax as pj
from fit.cli import main
from fit.droptest import read_droptest
from fit.signals import WRAPPED_SIGNALS
from fit.synth import synthesize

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


@pytest.mark.parametrize("extra, needle", [
    (["--sigma", "theta"], "NAME=VALUE"),
    (["--sigma", "alpha=1"], "alpha"),
    (["--dropout", "2"], "dropout"),
    (["--rates", "1,2"], "--rates"),
    (["--signals", "theta,beta"], "beta"),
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


def test_shipped_drop_regenerates(tmp_path):
    """data/make_drops.py reproduces the shipped planar drop exactly."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_drops", ROOT / "data" / "make_drops.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.make("planar_theta30.h5") == read_droptest(DROPS / "planar_theta30.h5")
