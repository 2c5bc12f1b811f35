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
from fit.filter_error import (MARKOV_ORDERS, FilterErrorOptions, FilterErrorProblem,
                              FilterErrorResult)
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
    # The Fisher information at every step (fisher_every=1): on a record this short it is
    # as cheap as the reverse-mode gradient, which then is never compiled here.
    return identify([turbulent_drop], FREE, options=FitOptions(
        process_noise=True, filter_error=FilterErrorOptions(fisher_every=1)))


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


def test_result_names_its_least_determined_combination(fe_fit):
    """The filter-error result reports, as the output-error one does, the combination of the
    free parameters the data determine least (the unit eigenvector of the normalised Fisher
    information's smallest eigenvalue) and its relative standard deviation, one over the
    root of that eigenvalue; it warns "poorly determined" exactly when that exceeds
    :data:`fit.statistics.WEAK_REL_STD` (a fit on the mu11 = mu33 ridge of a turbulent drop
    says so)."""
    from fit.statistics import WEAK_REL_STD
    res = fe_fit
    w = np.array([res.weak_direction[k] for k in FREE])
    assert np.sum(w**2) == pytest.approx(1.0, rel=1e-12)
    assert res.weak_combination and all(k in res.weak_combination
                                        for k, c in zip(FREE, w) if abs(c) >= 0.005)
    assert res.eigenvalues == sorted(res.eigenvalues) and res.eigenvalues[0] > 0
    assert res.weak_rel_std == pytest.approx(1.0 / math.sqrt(res.eigenvalues[0]), rel=1e-12)
    warned = any(m.startswith("poorly determined") for m in res.warnings)
    assert warned == (res.weak_rel_std > WEAK_REL_STD), (res.weak_rel_std, res.warnings)
    assert res.to_json()["identifiability"]["weak_combination"] == res.weak_combination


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
    _, g, F, _, G = problem.information(x)
    labels = ["mu11"] + problem.drops[0].labels[problem.n_phys:]
    for j in (0, labels.index("noise_force_lateral"), labels.index("force_time")):
        h = 1e-5
        e = np.zeros_like(x)
        e[j] = h
        fd = (problem.value(x + e) - problem.value(x - e)) / (2 * h)
        assert g[j] == pytest.approx(fd, rel=1e-5, abs=1e-6), labels[j]
    assert np.all(np.linalg.eigvalsh(F) > 0)
    assert np.all(np.linalg.eigvalsh(G) > -1e-9 * np.abs(G).max())     # a covariance


def test_drops_on_threads_give_what_one_thread_gives(turbulent_drop):
    """Two drops' filters at once on two threads (FilterErrorOptions.threads): the
    likelihood, the gradient, the Fisher information and the score covariance are those of
    one drop after the other, to the bit; the first pass (the first drop alone, for its
    compile) and a later one (both at once) alike."""
    drops = [turbulent_drop, turbulent_drop]
    serial = FilterErrorProblem(drops, FREE, options=FilterErrorOptions(threads=1))
    threaded = FilterErrorProblem(drops, FREE, options=FilterErrorOptions(threads=2))
    assert (serial.threads, threaded.threads) == (1, 2)
    # Each drop's own nuisances moved differently, so the two filters compute different things.
    x = serial.x0 + 0.02 * np.arange(serial.n_x) / serial.n_x
    a, b = serial.information(x), threaded.information(x)
    assert a[0] == b[0]
    for i in (1, 2, 4):
        np.testing.assert_array_equal(a[i], b[i])
    assert threaded.score_lags == serial.score_lags
    v = serial.value(x)
    assert threaded.value(x) == v and threaded.value(x) == v      # first pass, then both at once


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
    force_states = 6 * MARKOV_ORDERS[FilterErrorOptions().noise_model]
    assert fe_fit.filtered[0].shape == (d.time.size, 13 + force_states)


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
    with pytest.raises(FitError, match="threads"):
        FilterErrorOptions(threads=0)
    with pytest.raises(FitError, match="innovation_lag"):
        FilterErrorOptions(innovation_lag=-1.0)
    with pytest.raises(FitError, match="accel"):
        FilterErrorProblem([turbulent_drop], ["mu11"], signals=["theta", "accel"],
                           options=FilterErrorOptions(noise_model="force"))
    with pytest.raises(FitError, match="free"):
        FilterErrorProblem([turbulent_drop], [])
    with pytest.raises(FitError, match="filter_error"):
        FitOptions(process_noise=True, filter_error="fast")


def test_sigmas_fisher_and_robust(fe_fit):
    """The three covariances are reported (Fisher, the score sandwich, the innovation
    sandwich); the default sigma is the largest of them per parameter, and covers the truth
    (test above); all are of the same order here."""
    assert fe_fit.covariance_method == "larger"
    for name in TRUTH:
        sf, sr = fe_fit.std_fisher[name], fe_fit.std_robust[name]
        si = fe_fit.std_innovation[name]
        assert all(math.isfinite(v) for v in (sf, sr, si)), (name, sf, sr, si)
        assert 0.2 < sr / sf < 5.0 and 0.2 < si / sf < 5.0, (name, sf, sr, si)
        assert fe_fit.std[name] == pytest.approx(max(sf, sr, si), rel=1e-9)
    assert set(fe_fit.to_json()["std_innovation"]) == set(TRUTH)
    assert "sandwich / Fisher sigma" in fe_fit.summary()


def test_imu_averaged_onto_the_filter_grid():
    """:func:`average_imu` at 100 Hz onto a 0.1 s grid: every 10th sample, the mean of the
    10 samples -5..4 around it, slope- and curvature-corrected: a quadratic's corrected mean
    is its value at the grid sample (the first and last windows too, from one-sided
    differences), a cubic's to the third-order term; the variance factor is one over the
    samples kept; a missing sample drops its mirror about the window's centre too; every sample counts once; the GPS samples stay, on the grid or not; at 20 Hz the
    windows are pairs."""
    from fit.filter_error import average_imu
    t = np.arange(401) / 100.0
    quadratic = 0.3 + 0.5 * t - 0.2 * t**2
    cubic = quadratic + 0.04 * t**3
    gyro = np.stack([quadratic, cubic, -cubic], axis=1)
    gyro[103, 1] = np.nan                   # the window of sample 100 loses 103 and 96
    gps = np.full(401, np.nan)
    gps[::20] = 1.0
    gps[35] = 2.0                            # off the grid
    index, values, factors = average_imu(t, {"gyro": gyro, "pos_ned": gps}, 0.1)
    np.testing.assert_array_equal(index, np.union1d(np.arange(0, 401, 10), [35]))
    g = values["gyro"]
    interior = (index > 30) & (index < 370) & np.isin(index, np.arange(0, 401, 10))
    truth = np.stack([quadratic, cubic, -cubic], axis=1)[index]
    np.testing.assert_allclose(g[interior, 0], truth[interior, 0], rtol=0, atol=1e-12)
    # The first and last windows too, from one-sided differences (the first has no samples
    # before it; the last keeps only its middle pair).
    measured = np.isin(index, np.arange(0, 401, 10)) & np.isfinite(g[:, 0])
    assert measured.sum() == 40
    np.testing.assert_allclose(g[measured, 0], truth[measured, 0], rtol=0, atol=1e-12)
    # The slope from the means +-0.3 s away misses the third derivative's (0.3 s)^2 / 6
    # share: 2e-5 here.
    np.testing.assert_allclose(g[interior], truth[interior], rtol=0, atol=3e-5)
    raw = np.array([gyro[i - 5:i + 5, 2].mean() for i in index[interior]])
    assert np.min(np.abs(raw - truth[interior, 2])) > 5e-4      # the uncorrected mean is not
    k100 = int(np.flatnonzero(index == 100)[0])
    assert factors["gyro"][k100, 0] == pytest.approx(1 / 10)     # offsets -5..4
    assert factors["gyro"][k100, 1] == pytest.approx(1 / 8)      # the pair (-4, 3) dropped
    on_grid = np.isin(index, np.arange(0, 401, 10))
    # Each sample once, but 0..4 and 395..398: the first window would start before the
    # record, the last end after it (its middle pair, 399 and 400, is kept).
    assert np.sum(1 / factors["gyro"][on_grid & np.isfinite(g[:, 0]), 0]) == 401 - 5 - 4
    assert np.isnan(g[index == 0]).all()
    assert np.isnan(g[index == 35]).all()                        # no IMU mean off the grid
    assert values["pos_ned"][index == 35] == 2.0
    np.testing.assert_array_equal(values["pos_ned"][index % 20 == 0], 1.0)
    same, _, ones = average_imu(t, {"gyro": gyro}, None)
    assert same.size == t.size and np.all(ones["gyro"] == 1.0)
    pairs, slow, half = average_imu(t[::5], {"gyro": gyro[::5]}, 0.1)     # 20 Hz
    assert pairs.size == 41 and np.all(half["gyro"][1:] == 0.5)
    inner = slice(4, -4)
    np.testing.assert_allclose(slow["gyro"][inner, 0], quadratic[::5][pairs][inner],
                               rtol=0, atol=1e-12)


def test_imu_grid_means_of_white_noise_stay_white():
    """White sensor noise at 100 Hz averaged onto the 0.1 s grid (:func:`average_imu`, with
    its slope and curvature corrections): consecutive grid means are uncorrelated (the
    corrections from the next windows made lag 1 about -0.07; sigma of the estimate here
    0.01) and their variance is the raw one times the variance factor."""
    from fit.filter_error import average_imu
    rng = np.random.default_rng(5)
    t = np.arange(100_001) / 100.0
    noise = rng.normal(0.0, 1.0, (t.size, 3))
    index, values, factors = average_imu(t, {"gyro": noise}, 0.1)
    z = values["gyro"][30:-30] / np.sqrt(factors["gyro"][30:-30])
    z = z - z.mean(axis=0)
    lag1 = np.sum(z[1:] * z[:-1], axis=0) / np.sum(z * z, axis=0)
    assert np.all(np.abs(lag1) < 0.03), lag1
    np.testing.assert_allclose(np.var(z, axis=0), 1.0, rtol=0.05)


class _ToyLikelihood:
    """A stand-in for :class:`FilterErrorProblem` with what :func:`fisher_scoring` reads: a
    physical parameter of information 100 and optimum 1, and a process-noise log-density
    near its lower bound whose information is about zero (the likelihood flat in it) but
    which ruins the likelihood when it rises far (a density the data do not want)."""

    lower = np.array([-np.inf, -23.0])
    upper = np.array([np.inf, 14.0])
    drop_noise_columns = [[1]]
    n_data = 100

    def value(self, x):
        return float(50.0 * (x[0] - 1.0) ** 2 - 1e-6 * x[1] + 1e3 * np.logaddexp(0, x[1]))

    def drop_values(self, points):
        return {k: self.value(x) for k, x in points.items()}

    def gradient(self, x):
        g = np.array([100.0 * (x[0] - 1.0), -1e-6 + 1e3 / (1.0 + np.exp(-x[1]))])
        return self.value(x), g

    def information(self, x):
        v, g = self.gradient(x)
        # The Fisher information of a flat direction: its curvature at the point, ~0.
        return v, g, np.diag([100.0, 1e-9]), [{}], np.zeros((2, 2))

    def clip(self, x):
        return np.clip(x, self.lower, self.upper)

    def physical(self, x):
        return {"p": float(x[0])}


def test_fisher_scoring_holds_an_uninformed_density_and_converges():
    """:func:`fisher_scoring` on :class:`_ToyLikelihood` from ``(0, -22.9)``: the uninformed
    density stays where it is (the Fisher step would throw it across its box), the physical
    parameter reaches its optimum, and convergence is declared by the Fisher gain, not by
    small damped steps."""
    from fit.filter_error import _stepped, fisher_scoring
    toy = _ToyLikelihood()
    x0 = np.array([0.0, -22.9])
    _, g, F, _, _ = toy.information(x0)
    np.testing.assert_array_equal(_stepped(x0, g, F, toy.lower, toy.upper), [True, False])
    x, state, _, converged = fisher_scoring(toy, x0, iterations=20, tol=1e-6)
    assert converged
    assert x[0] == pytest.approx(1.0, abs=1e-6)
    assert x[1] == x0[1]
    assert state[0] == pytest.approx(toy.value(np.array([1.0, -22.9])), abs=1e-9)


class _TwoDrops:
    """Two drops' NLLs for :func:`fit.filter_error._probe_lower_bounds`: a shared parameter
    (column 0) and two densities each (columns 1-2, 3-4). Drop 0 wants its first density at
    the lower bound and its second where it is; drop 1 wants both where they are. Records
    which drops each call evaluates."""

    lower = np.array([-np.inf, -20.0, -20.0, -20.0, -20.0])
    drop_noise_columns = [[1, 2], [3, 4]]

    def __init__(self):
        self.calls = []

    def part(self, k, x):
        a, b = x[1 + 2 * k], x[2 + 2 * k]
        if k == 0:
            return float(x[0] ** 2 + 0.1 * (a + 20.0) + (b + 5.0) ** 2)
        return float(x[0] ** 2 + (a + 5.0) ** 2 + (b + 5.0) ** 2)

    def drop_values(self, points):
        self.calls.append(sorted(points))
        return {k: self.part(k, x) for k, x in points.items()}


def test_lower_bound_probes_run_each_drop_alone():
    """:func:`fit.filter_error._probe_lower_bounds`: a density the step lowered goes to its
    bound where that lowers its drop's NLL (drop 0's first) and stays otherwise (its second:
    together they rise, so one at a time); drop 1's stay. The returned NLL is the sum of the
    drops' at the returned point; each call evaluates only the drops still trying, one
    trial each, at once."""
    from fit.filter_error import _probe_lower_bounds
    toy = _TwoDrops()
    x = np.array([0.5, -4.0, -4.0, -4.0, -4.0])
    x_new = np.array([0.4, -6.0, -5.0, -5.5, -5.0])       # every density lowered
    v_new = toy.part(0, x_new) + toy.part(1, x_new)
    out, v = _probe_lower_bounds(toy, x, x_new, v_new)
    np.testing.assert_array_equal(out, [0.4, -20.0, -5.0, -5.5, -5.0])
    assert v == pytest.approx(toy.part(0, out) + toy.part(1, out), abs=1e-12)
    assert v < v_new
    # base, both together (both drops), drop 0's first and drop 1's first alone, then the
    # seconds alone (both drops).
    assert toy.calls == [[0, 1], [0, 1], [0, 1], [0, 1]], toy.calls


def test_gradient_waits_for_its_background_compile(turbulent_drop, monkeypatch):
    """:meth:`FilterErrorProblem.compile_gradient_in_background` calls the reverse-mode
    gradient once, on its own thread, for the first drop; :meth:`gradient` joins it, then
    runs every drop (none alone: the program exists) and sums them. The gradient program is
    replaced by a recorder, so nothing is compiled here."""
    import threading

    import jax.numpy as jnp

    import fit.filter_error as fe
    import paradyn_jax.devices as devices
    calls = []
    release = threading.Event()

    def recorder(layout, z, data, system):
        name = threading.current_thread().name
        if name == "compile-gradient":
            assert release.wait(30)                  # held back: the main thread must wait
            name += " done"
        calls.append(name)
        return jnp.asarray(1.5), jnp.ones_like(z)
    monkeypatch.setattr(fe, "drop_gradient", recorder)
    monkeypatch.setattr(devices, "available_cores", lambda: 2)
    problem = FilterErrorProblem([turbulent_drop, turbulent_drop], FREE,
                                 options=FilterErrorOptions(threads=2))
    problem.compile_gradient_in_background()
    problem.compile_gradient_in_background()         # started once only
    timer = threading.Timer(0.2, release.set)
    timer.start()
    value, g = problem.gradient(problem.x0)
    timer.join()
    assert calls[0] == "compile-gradient done" and len(calls) == 3, calls
    assert not any(c.startswith("compile-gradient") for c in calls[1:])
    assert value == 3.0
    np.testing.assert_array_equal(g[:problem.n_phys], 2.0)        # shared: both drops
    monkeypatch.setattr(devices, "available_cores", lambda: 1)
    single = FilterErrorProblem([turbulent_drop], FREE)
    single.compile_gradient_in_background()
    assert single._gradient_compile is None                        # one core: nothing


def test_reported_covariance_takes_the_largest_sigma_with_the_fisher_correlations():
    from fit.filter_error import reported_covariance
    C_f = np.array([[4.0, 1.0], [1.0, 1.0]])
    C_r = np.diag([9.0, 0.5])             # sigma 3 > 2 on the first, smaller on the second
    C_i = np.diag([1.0, 2.25])            # sigma 1.5 > 1 on the second
    C = reported_covariance("larger", C_f, C_r, C_i)
    np.testing.assert_allclose(np.sqrt(np.diag(C)), [3.0, 1.5])
    np.testing.assert_allclose(C[0, 1] / np.sqrt(C[0, 0] * C[1, 1]), 0.5)   # Fisher's
    np.testing.assert_allclose(np.sqrt(np.diag(reported_covariance("larger", C_f, C_r))),
                               [3.0, 1.0])
    assert reported_covariance("fisher", C_f, C_r, C_i) is C_f
