"""Identification of added-mass ratios from synthetic drop tests (fit.identify, paradyn-fit).

Short records (12 s at 25 Hz) of the flat circular personnel system; every single-drop fit
without an initial state shares one compiled residual program (same layout), so the module
compiles a handful of programs in all.
"""

import json
import math

import numpy as np
import pytest

import paradyn_jax as pj
from fit.droptest import write_droptest
from fit.errors import FitError
from fit.identify import identify
from fit.options import FitOptions
from fit.parameters import ParameterSpec, apply_physical, physical_to_internal
from fit.problem import Problem
from fit.residuals import FAIL_RESIDUAL
from fit.synth import synthesize
from paradyn_jax.added_mass import added_mass_components
from paradyn_jax.errors import ParadynError
from paradyn_jax.mass import definiteness_margins
from paradyn_jax.solver_config import FIT

TRUTH = {"mu11": 0.2, "mu33": 0.4}
NOMINAL = {"mu11": 0.25, "mu33": 0.45}      # the files' /system: the "nominal" first guess
FAR = {"mu11": 0.05, "mu33": 0.9}
SHORT = dict(t1=12.0, rate=25.0)


@pytest.fixture(scope="module")
def truth_system():
    return pj.personnel("flat_circular", Cmq=-0.08, **TRUTH)


@pytest.fixture(scope="module")
def drop_a(truth_system):
    """A three-dimensional release, no initial state in the file."""
    return synthesize(truth_system, theta0_deg=30.0, phi0_deg=10.0, seed=11,
                      include_initial_state=False, nominal=NOMINAL, **SHORT)


@pytest.fixture(scope="module")
def drop_b(truth_system):
    return synthesize(truth_system, theta0_deg=25.0, phi0_deg=-15.0,
                      omega_B=(0.05, -0.1, 0.1), seed=12, include_initial_state=False,
                      nominal=NOMINAL, **SHORT)


@pytest.fixture(scope="module")
def fit_a(drop_a):
    return identify([drop_a], ["mu11", "mu33"])


@pytest.fixture(scope="module")
def fit_a_far(drop_a):
    """From far away, with the L-BFGS stages (the default is Levenberg-Marquardt only)."""
    return identify([drop_a], ["mu11", "mu33"], guess=FAR,
                    options=FitOptions(method="lbfgs"))


@pytest.fixture(scope="module")
def fit_b(drop_b):
    return identify([drop_b], "mu11,mu33")


def _check_recovery(res, truth=TRUTH, k=3.0):
    for name, value in truth.items():
        est, std = res.values[name], res.std[name]
        assert math.isfinite(std) and std > 0, (name, std)
        assert abs(est - value) < k * std, f"{name}: {est} +- {std}, truth {value}"
    assert 0.7 < res.reduced_chi2 < 1.3, res.reduced_chi2
    assert 0.7 < res.chi2_per_n < 1.3, res.chi2_per_n
    assert res.converged and res.identifiable, res.warnings


def test_recovery_from_nominal_guess(fit_a):
    assert fit_a.guess == pytest.approx(NOMINAL)
    _check_recovery(fit_a)
    assert fit_a.warnings == []
    # The estimated initial state is close to the truth of the synthesis.
    d = fit_a.drops[0]
    assert d.initial_from == "estimated"
    assert fit_a.correlation.shape == (2, 2)
    assert fit_a.correlation[0, 0] == pytest.approx(1.0)
    assert abs(fit_a.correlation[0, 1]) <= 1.0
    for name in d.names:
        assert d.fit_percent[name] <= 100.0
    assert d.fit_percent["theta"] > 90.0


def test_estimated_initial_state_matches_truth(fit_a, drop_a):
    y_true = np.asarray(drop_a.truth["initial_state"])
    y_fit = fit_a.drops[0].initial_state
    assert np.allclose(y_fit[0:3], y_true[0:3], atol=0.15)      # m/s (vel_ned sigma 0.1)
    assert np.allclose(y_fit[3:6], y_true[3:6], atol=0.02)      # rad/s
    q_fit, q_true = y_fit[6:10], y_true[6:10]
    assert 2 * math.acos(min(1.0, abs(q_fit @ q_true))) < 0.01   # rad
    assert np.allclose(y_fit[10:13], y_true[10:13], atol=1.0)   # m (pos_ned sigma 0.5)


def test_recovery_from_far_guess(fit_a_far):
    assert fit_a_far.guess == pytest.approx(FAR)
    _check_recovery(fit_a_far)


def test_multi_drop_fit_beats_each_single_drop(drop_a, drop_b, fit_a, fit_b):
    _check_recovery(fit_b)
    joint = identify([drop_a, drop_b], ["mu11", "mu33"], options=FitOptions(method="lm"))
    _check_recovery(joint)
    for name in TRUTH:
        assert joint.std[name] < min(fit_a.std[name], fit_b.std[name]), name
    assert [d.label for d in joint.drops] == ["drop1", "drop2"]
    assert joint.n == fit_a.n + fit_b.n


def test_gaps_are_skipped(truth_system):
    drop = synthesize(truth_system, theta0_deg=30.0, phi0_deg=10.0, seed=13, dropout=0.15,
                      include_initial_state=False, nominal=NOMINAL, **SHORT)
    n_finite = sum(int(np.isfinite(s.values).sum()) for s in drop.signals.values())
    res = identify([drop], ["mu11", "mu33"], guess=FAR)
    assert res.n == n_finite
    _check_recovery(res)
    d = res.drops[0]
    for name, sig in drop.signals.items():
        missing = np.isnan(sig.values)
        assert missing.any()
        assert np.all(np.isnan(d.residuals[name][missing]))
        assert np.all(np.isfinite(d.residuals[name][~missing]))
        assert math.isfinite(d.rms[name]) and math.isfinite(d.fit_percent[name])


def test_unidentifiable_free_set_warns(truth_system):
    """A planar release measured through psi alone: psi stays 0 whatever mu11 and mu33."""
    drop = synthesize(truth_system, theta0_deg=30.0, seed=14, signals=("psi",),
                      include_initial_state=True, nominal=NOMINAL, **SHORT)
    res = identify([drop], ["mu11", "mu33"], options=FitOptions(method="lm", scan=False))
    assert not res.identifiable
    assert any("not identifiable" in w for w in res.warnings)
    assert res.condition_number > 1e10 or not all(math.isfinite(s) and s < 0.5 * abs(v)
                                                  for s, v in zip(res.std.values(),
                                                                  res.values.values()))
    json.dumps(res.to_json(), allow_nan=False)       # no NaN or infinity in the JSON


@pytest.fixture(scope="module")
def tight_problem(drop_a):
    """Tight tolerances so that central differences are not swamped by the step-size
    controller's jitter."""
    return Problem([drop_a], ["mu11", "mu33"],
                   config=FIT.replace(rtol=1e-10, atol=1e-12, max_steps=3000))


def test_loss_gradient_matches_central_differences(tight_problem):
    """Along both physical coordinates and three random directions of all 14 numbers."""
    pr = tight_problem
    x = pr.x_from({"mu11": 0.22, "mu33": 0.37})
    horizon = 4.0
    out = pr.evaluate(x, horizon)
    g = out["grad"]
    assert g.shape == (pr.n_x,) and np.all(np.isfinite(g))
    rng = np.random.default_rng(0)
    directions = [np.eye(pr.n_x)[0], np.eye(pr.n_x)[1]]
    directions += [v / np.linalg.norm(v) for v in rng.standard_normal((3, pr.n_x))]
    h = 1e-4
    for v in directions:
        fd = (pr.evaluate(x + h * v, horizon)["value"]
              - pr.evaluate(x - h * v, horizon)["value"]) / (2 * h)
        assert g @ v == pytest.approx(fd, rel=2e-3, abs=1e-4 * np.abs(g).max()), (v, g @ v, fd)
    # The gradient is J^T r / n, consistent with the reported Gauss-Newton matrix.
    assert np.allclose(out["grad"], out["Jtr"] / out["n_active"])
    assert np.all(np.linalg.eigvalsh(out["JtJ"]) > -1e-8 * np.abs(out["JtJ"]).max())


def test_failed_simulation_costs_a_finite_penalty(tight_problem):
    pr = tight_problem
    x = pr.x0.copy()
    x[0] = 800.0                                   # mu11 = exp(800) = inf: the solve fails
    out = pr.evaluate(x, 2.0)
    assert not out["ok"].any()
    assert math.isfinite(float(out["value"]))
    assert float(out["value"]) == pytest.approx(0.5 * FAIL_RESIDUAL**2)
    assert np.all(np.isfinite(out["grad"])) and np.all(out["grad"] == 0.0)
    assert np.all(np.isfinite(out["JtJ"]))


def test_parameter_transforms(truth_system):
    import jax.numpy as jnp
    specs = [ParameterSpec.of(n, truth_system) for n in ("mu11", "mu33", "mu15", "Cmq")]
    assert [s.kind for s in specs] == ["log", "log", "mu15", "identity"]
    values = {"mu11": 0.3, "mu33": 0.6, "mu15": -0.05, "Cmq": -0.08}
    xi = physical_to_internal(truth_system, specs, values)
    _, back = apply_physical(truth_system, specs, jnp.asarray(xi))
    assert {k: float(v) for k, v in back.items()} == pytest.approx(values)
    # Any internal point keeps M_B + A positive definite (the coupled (u, q) block).
    for x15 in (-30.0, -3.0, 0.0, 3.0, 30.0):
        s, _ = apply_physical(truth_system, specs, jnp.asarray([-5.0, 2.0, x15, 0.1]))
        m, K = float(s.mass), float(s.K1)
        A11 = float(s.mu11) * m
        A55 = float(s.mu55) * m * float(s.z_store) ** 2
        A15 = float(s.mu15) * m * float(s.z_store)
        assert (m + A11) * (float(s.Ixx) + A55) - (K + A15) ** 2 > 0
        # ... and the one positive-definite rule of the configuration loader agrees.
        A = added_mass_components(s.mu11, s.mu33, s.mu55, s.mu15, s.mu66, s.mass, s.z_store,
                                  s.Izz, s.formulation)
        margins = definiteness_margins(s.mass, s.K1, s.Ixx, s.Izz, *A)
        assert all(float(v) > 0 for v in margins.values()), (x15, margins)
    with pytest.raises(FitError, match="unknown"):
        ParameterSpec.of("mu99", truth_system)
    with pytest.raises(FitError, match="> 0"):
        physical_to_internal(truth_system, specs[:1], {"mu11": 0.0})


def test_options_defaults_checks_and_first_release_keywords():
    import warnings

    from fit.options import fold_legacy
    defaults = FitOptions()
    assert (defaults.first_horizon, defaults.growth, defaults.method, defaults.starts,
            defaults.tol, defaults.stage_tol, defaults.scan) == (5.0, 2.0, "lm", 2, 0.05,
                                                                  1.0, True)
    assert (defaults.gyro_bias, defaults.accel_bias, defaults.time_offset,
            defaults.yaw_starts) == (True, True, False, 4)
    assert defaults.solver_config is FIT
    for bad in (dict(method="newton"), dict(growth=1.0), dict(starts=0), dict(tol=-1.0),
                dict(lm_iterations=2.5), dict(search={"mu11": (1.0, 0.1)}), dict(yaw_starts=0),
                dict(solver_config="tsit5")):
        with pytest.raises(FitError):
            FitOptions(**bad)
    assert issubclass(FitError, ParadynError)
    # The loose keywords fold into the options; all but rtol/atol warn, naming FitOptions.
    with pytest.warns(DeprecationWarning, match="FitOptions"):
        opts = fold_legacy(None, {"method": "lm", "starts": 3, "solver": "dopri5",
                                  "max_steps": 5000, "rtol": 1e-7})
    assert (opts.method, opts.starts) == ("lm", 3)
    cfg = opts.solver_config
    assert (cfg.solver_name, cfg.max_steps, cfg.rtol, cfg.atol) == ("dopri5", 5000, 1e-7,
                                                                    FIT.atol)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        quiet = fold_legacy(defaults, {"rtol": 1e-7, "atol": 1e-9})
    assert (quiet.solver_config.rtol, quiet.solver_config.atol) == (1e-7, 1e-9)
    with pytest.raises(TypeError, match="horizon"):
        fold_legacy(None, {"horizon": 3.0})
    with pytest.warns(DeprecationWarning, match="FitOptions"), \
            pytest.raises(FitError, match="no drop"):
        identify([], method="lm")


def test_cli_fit_writes_documented_json(drop_a, tmp_path, capsys):
    from fit.cli import main
    path = tmp_path / "drop_a.h5"
    write_droptest(path, drop_a)
    out, png = tmp_path / "fit.json", tmp_path / "fit.png"
    rc = main([str(path), "--free", "mu11,mu33", "--json", str(out), "--plot", str(png),
               "-q"])
    assert rc == 0, capsys.readouterr().err
    data = json.loads(out.read_text())
    assert set(data["parameters"]) == {"mu11", "mu33"}
    for name, p in data["parameters"].items():
        assert {"value", "std"} <= set(p)
        assert abs(p["value"] - TRUTH[name]) < 3 * p["std"]
    assert np.asarray(data["correlation"]).shape == (2, 2)
    assert isinstance(data["cost"], float) and data["converged"] is True
    assert len(data["drops"]) == 1
    d = data["drops"][0]
    assert d["file"] == str(path)
    assert set(d["rms"]) == set(d["fit_percent"]) == set(drop_a.signals)
    assert 0.7 < data["reduced_chi2"] < 1.3
    assert png.exists() and png.stat().st_size > 10_000


def test_cli_bad_input_is_one_line_error(drop_a, tmp_path, capsys):
    from fit.cli import main
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"this is not an HDF5 file")
    good = tmp_path / "good.h5"
    write_droptest(good, drop_a)
    for argv, where in (([str(bad), "--free", "mu11,mu33"], str(bad)),
                        ([str(tmp_path / "missing.h5")], "missing.h5"),
                        ([str(good), "--free", "mu11,mu99"], "mu99"),
                        ([str(good), "--guess", "mu11=abc"], "mu11: 'abc'")):
        rc = main(argv)
        err = capsys.readouterr().err
        assert rc != 0
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("paradyn-fit: error:"), err
        assert where in lines[0]
