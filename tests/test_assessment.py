"""The docs/model.md section 9 metric on signals with known answers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from paradyn_jax.assessment import CLASSES, metrics_from_signal

DEG = np.pi / 180
TS = jnp.arange(0.0, 120.0 + 1e-9, 0.01)
metrics = jax.jit(metrics_from_signal)


def damped(zeta, period, amplitude_deg, mean_deg=0.0):
    """A free damped oscillation that starts at rest (a turning point at t = 0)."""
    wd = 2 * np.pi / period
    wn = wd / np.sqrt(1 - zeta**2)
    a = zeta * wn
    t = np.asarray(TS)
    x = np.exp(-a * t) * (np.cos(wd * t) + a / wd * np.sin(wd * t))
    return jnp.asarray((mean_deg + amplitude_deg * x) * DEG)


def run(theta, **kw):
    out = metrics(TS, theta, **kw)
    return {k: (CLASSES[int(v)] if k == "class" else float(v)) for k, v in out.items()}


@pytest.mark.parametrize("zeta, period", [(0.05, 5.0), (0.12, 4.2), (0.02, 6.1)])
def test_damped_sinusoid_gives_its_damping_ratio_and_period(zeta, period):
    r = run(damped(zeta, period, 30.0))
    assert r["class"] == "convergent"
    assert r["damping_ratio"] == pytest.approx(zeta, rel=1e-3)
    assert r["period_s"] == pytest.approx(period, rel=1e-4)
    assert r["amplitude_deg"] == 0.0
    assert r["cycles"] >= 3


def test_oscillation_about_a_nonzero_mean():
    r = run(damped(0.05, 5.0, 10.0, mean_deg=15.0), final_alpha=15.0 * DEG)
    assert r["class"] == "convergent"
    assert r["damping_ratio"] == pytest.approx(0.05, rel=1e-3)
    assert r["period_s"] == pytest.approx(5.0, rel=1e-4)
    assert r["final_alpha_deg"] == pytest.approx(15.0)


def test_growing_oscillation_is_divergent():
    r = run(damped(-0.01, 5.0, 2.0))
    assert r["class"] == "divergent"
    assert r["damping_ratio"] == pytest.approx(-0.01, rel=1e-2)


def test_pure_decay_without_overshoot():
    theta = jnp.asarray(30.0 * DEG * np.exp(-np.asarray(TS) / 3.0))
    r = run(theta)
    assert r["class"] == "critically_damped" and r["cycles"] == 0
    assert np.isnan(r["damping_ratio"]) and np.isnan(r["period_s"])
    r = run(theta + 15 * DEG, final_alpha=15 * DEG)
    assert r["class"] == "steady_glide"


def test_limit_cycle_and_its_amplitude():
    t = np.asarray(TS)
    # Grows from 5 deg into a 20 deg limit cycle.
    amp = 20.0 - 15.0 * np.exp(-t / 15.0)
    theta = jnp.asarray(amp * np.cos(2 * np.pi * t / 4.0) * DEG)
    r = run(theta)
    assert r["class"] == "limit_cycle"
    assert r["amplitude_deg"] == pytest.approx(20.0, rel=2e-3)
    assert r["period_s"] == pytest.approx(4.0, rel=1e-3)


def test_noise_after_convergence_adds_no_cycles():
    rng = np.random.default_rng(0)
    clean = damped(0.25, 5.0, 30.0)
    noisy = clean + jnp.asarray(rng.normal(0, 0.003 * DEG, TS.shape))
    a, b = run(clean), run(noisy)
    assert b["class"] == "convergent"
    assert b["cycles"] == a["cycles"]
    assert b["damping_ratio"] == pytest.approx(0.25, rel=2e-2)


def test_tumbling_is_divergent():
    t = np.asarray(TS)
    tilt = jnp.asarray(np.minimum(t * 3.0, 179.0) * DEG)
    r = run(jnp.asarray(np.sin(t) * 0.5), tilt=tilt)
    assert r["class"] == "divergent" and np.isnan(r["amplitude_deg"])


def test_solver_failure_is_divergent():
    assert run(damped(0.05, 5.0, 30.0), solver_ok=False)["class"] == "divergent"


def test_metric_is_differentiable_in_the_signal():
    def ratio(scale):
        x = jnp.exp(-scale * TS) * jnp.cos(2 * np.pi * TS / 5.0)
        return metrics_from_signal(TS, 0.5 * x)["damping_ratio"]
    g = jax.grad(ratio)(0.05)
    h = 1e-6
    fd = (ratio(0.05 + h) - ratio(0.05 - h)) / (2 * h)
    assert np.isfinite(g) and g == pytest.approx(float(fd), rel=1e-4)


def test_pitch_terms_equal_the_separate_functions():
    """The one-pass (theta, theta_dot, tilt) of the sweep equals pitch, pitch_rate and tilt,
    including the gimbal-lock attitude theta = 90 deg (phi undefined, taken as 0)."""
    import jax
    from paradyn_jax.assessment import pitch_rate, pitch_terms
    from paradyn_jax.kinematics import pitch, tilt

    rng = np.random.default_rng(3)
    Y = rng.normal(size=(500, 13))
    Y[0, 6:10] = [np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0]
    got = jax.vmap(pitch_terms)(jnp.asarray(Y))
    want = (pitch(jnp.asarray(Y[:, 6:10])), pitch_rate(jnp.asarray(Y)), tilt(jnp.asarray(Y[:, 6:10])))
    for g, w in zip(got, want):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=0, atol=1e-12)


def test_pitch_signal_gives_the_pitch_terms():
    """The sweep's per-step signal (sin theta, theta_dot, cos tilt) on rows of states is
    pitch_terms' (theta, theta_dot, tilt) before arcsin and arccos, gimbal lock included."""
    from paradyn_jax.assessment import pitch_signal, pitch_terms

    rng = np.random.default_rng(4)
    Y = rng.normal(size=(300, 13))
    Y[0, 6:10] = [np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0]
    theta, theta_dot, tilt = jax.vmap(pitch_terms)(jnp.asarray(Y))
    sin_theta, rate, cos_tilt = pitch_signal(jnp.asarray(Y.T))
    np.testing.assert_allclose(np.arcsin(np.asarray(sin_theta)), np.asarray(theta), atol=1e-7)
    np.testing.assert_allclose(np.asarray(sin_theta), np.sin(np.asarray(theta)), atol=1e-13)
    np.testing.assert_allclose(np.asarray(rate), np.asarray(theta_dot), atol=1e-12)
    np.testing.assert_allclose(np.asarray(cos_tilt), np.cos(np.asarray(tilt)), atol=1e-13)
