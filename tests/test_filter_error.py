"""The filter-error method (fit.filter_error) on a synthetic turbulent drop: recovery of the
truth, exact gradients of the likelihood, the output-error fit worse on the same data.

One short record (8 s at 20 Hz) of the flat circular personnel system in turbulence
(fit.synthesize, a smooth random force and moment of correlation time 2 s); every test of the
default noise model shares one compiled likelihood and one information program. The fit runs
through the hook, ``fit.identify(..., options=FitOptions(process_noise=True))``.
"""

import json
import math

import numpy as np
import pytest

import paradyn_jax as pj
from fit.droptest import write_droptest
from fit.errors import FitError
from fit.filter_error import FilterErrorOptions, FilterErrorProblem, FilterErrorResult
from fit.identify import identify
from fit.options import FitOptions
from fit.result import FitResult
from fit.synth import synthesize

TRUTH = {"mu11": 0.2, "mu33": 0.4, "Cmq": -0.08}
FREE = list(TRUTH)
NOMINAL = {"mu11": 0.25, "mu33": 0.45}
SIGNALS = ("theta", "phi", "psi", "p", "q", "r", "vel_ned")


@pytest.fixture(scope="module")
def turbulent_drop():
    system = pj.personnel("flat_circular", **TRUTH)
    return synthesize(system, t1=8.0, rate=20.0, theta0_deg=25.0, phi0_deg=10.0, seed=11,
                      include_initial_state=False, nominal=NOMINAL, signals=SIGNALS,
                      turbulence=0.03, dropout=0.02)


@pytest.fixture(scope="module")
def fe_fit(turbulent_drop):
    return identify([turbulent_drop], FREE, options=FitOptions(process_noise=True))


def test_recovers_the_truth_in_turbulence(fe_fit):
    res = fe_fit
    assert isinstance(res, FitResult) and isinstance(res, FilterErrorResult)
    for name, value in TRUTH.items():
        est, std = res.values[name], res.std[name]
        assert math.isfinite(std) and 0 < std < 0.1 * max(abs(value), 0.3), (name, std)
        assert abs(est - value) < 3 * std, f"{name}: {est} +- {std}, truth {value}"
    assert res.converged and res.identifiable, res.warnings
    assert 0.85 < res.chi2_per_n < 1.15, res.chi2_per_n     # normalised innovations ~ N(0, 1)
    noise = res.process_noise[0]
    assert noise["force_lateral"]["value"] > 10 * noise["moment_axial"]["value"] / 1e4
    assert 0.1 < res.nuisance[0]["force_time"]["value"] < 20.0
    for ch, w in res.whiteness[0].items():
        if ch != "lags":
            assert abs(w["lag1"]) < 0.25, (ch, w)
            assert 0.7 < w["std"] < 1.3, (ch, w)


def test_output_error_fit_is_worse_on_the_same_data(turbulent_drop, fe_fit):
    oe = identify([turbulent_drop], FREE,
                  options=FitOptions(scan=False, starts=1, horizons=()))
    assert oe.chi2_per_n > 10 * fe_fit.chi2_per_n, (oe.chi2_per_n, fe_fit.chi2_per_n)
    z_oe = max(abs(oe.values[k] - v) / oe.std[k] for k, v in TRUTH.items())
    z_fe = max(abs(fe_fit.values[k] - v) / fe_fit.std[k] for k, v in TRUTH.items())
    assert z_oe > 3 and z_oe > z_fe, (oe.values, oe.std, fe_fit.values, fe_fit.std)


def test_information_gradient_matches_finite_differences(turbulent_drop, fe_fit):
    """The forward-mode gradient of the likelihood (and the Fisher matrix) at a point near
    the optimum, against central differences of the likelihood, for a physical parameter
    (log mu11), a process-noise density and the force's correlation time."""
    problem = FilterErrorProblem([turbulent_drop], FREE)
    x = np.asarray(fe_fit.x) + 0.05
    _, g, F, _ = problem.information(x)
    labels = ["mu11"] + problem.drops[0].labels[problem.n_phys:]
    for j in (0, labels.index("noise_force_lateral"), labels.index("force_time")):
        h = 1e-5
        e = np.zeros_like(x)
        e[j] = h
        fd = (problem.value(x + e) - problem.value(x - e)) / (2 * h)
        assert g[j] == pytest.approx(fd, rel=1e-5, abs=1e-6), labels[j]
    assert np.all(np.linalg.eigvalsh(F) > 0)


def test_result_reports_and_serialises(fe_fit):
    text = fe_fit.summary()
    assert "filter-error method" in text and "process noise" in text
    assert "normalised innovations" in text and "correlation time" in text
    obj = json.loads(json.dumps(fe_fit.to_json()))
    assert obj["method"] == "filter_error"
    assert set(obj["parameters"]) == set(TRUTH)
    assert obj["process_noise"][0]["force_lateral"]["units"] == "N^2/s"
    d = fe_fit.drops[0]
    assert d.residuals["theta"].shape == d.measured["theta"].shape
    assert np.isnan(d.residuals["theta"][np.isnan(d.measured["theta"])]).all()
    assert fe_fit.filtered[0].shape == (d.time.size, 19)


def test_paradyn_fit_process_noise_flag(turbulent_drop, fe_fit, tmp_path, monkeypatch, capsys):
    """``paradyn-fit --process-noise`` hands ``FitOptions(process_noise=True)`` to
    ``identify`` (stubbed with the fit above) and writes the filter-error JSON."""
    import importlib
    from fit.cli import main
    seen = {}

    def fake(drops, free, *, options, **kw):
        seen["options"], seen["free"] = options, free
        return fe_fit
    monkeypatch.setattr(importlib.import_module("fit.identify"), "identify", fake)
    path, out = tmp_path / "turbulent.h5", tmp_path / "fit.json"
    write_droptest(path, turbulent_drop)
    rc = main([str(path), "--free", ",".join(FREE), "--process-noise", "--json", str(out),
               "-q"])
    assert rc == 0, capsys.readouterr().err
    assert seen["options"].process_noise and seen["free"] == FREE
    assert json.loads(out.read_text())["method"] == "filter_error"
    assert "process noise" in capsys.readouterr().out
    main([str(path), "--free", "mu11", "-q"])
    assert not seen["options"].process_noise


def test_bad_options_and_signals(turbulent_drop):
    with pytest.raises(FitError, match="noise_model"):
        FilterErrorOptions(noise_model="pink")
    with pytest.raises(FitError, match="noise_groups"):
        FilterErrorOptions(noise_groups=(("f", (0, 7)),))
    with pytest.raises(FitError, match="noise_guess"):
        FilterErrorOptions(noise_guess={"nope": 1.0})
    with pytest.raises(FitError, match="substeps"):
        FilterErrorOptions(substeps=0)
    with pytest.raises(FitError, match="accel"):
        FilterErrorProblem([turbulent_drop], ["mu11"], signals=["theta", "accel"],
                           options=FilterErrorOptions(noise_model="force"))
    with pytest.raises(FitError, match="free"):
        FilterErrorProblem([turbulent_drop], [])
    with pytest.raises(FitError, match="filter_error"):
        FitOptions(process_noise=True, filter_error="fast")
