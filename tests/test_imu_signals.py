"""The inertial unit's signals (docs/droptest.md, version 2): ``gyro`` and ``accel`` predicted
by :func:`fit.signals.model_signals`, checked against finite differences of a simulated
trajectory, and their jit and gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import paradyn_jax as pj
from fit.signals import (DEFAULT_SIGMA, KNOWN_SIGNALS, model_signals, specific_force,
                         units_of)
from paradyn_jax.kinematics import rotation_matrix
from paradyn_jax.solver_config import REFERENCE

WIND = np.array([2.0, -1.0, 0.3])
R_SENSOR = np.array([0.3, -0.2, 8.5])
H = 1e-3                                  # the finite-difference grid, s


@pytest.fixture(scope="module")
def tumbling():
    """A tumbling 3-D trajectory in a steady wind, saved on a fine grid."""
    system = pj.personnel("flat_circular", Cmq=-0.08, wind_ned=WIND.tolist())
    y0 = pj.initial_state(system, 35.0, phi0_deg=20.0, psi0_deg=40.0,
                          omega_B=(0.4, -0.6, 0.9))
    ts = jnp.arange(0.0, 1.5 + H / 2, H)
    sol = pj.simulate(system, y0, ts, config=REFERENCE)
    return system, np.asarray(sol.ts), np.asarray(sol.ys)


def _derivative(x: np.ndarray, h: float) -> np.ndarray:
    """Central differences of fourth order along axis 0; the two samples at each end are NaN."""
    d = np.full_like(x, np.nan)
    d[2:-2] = (x[:-4] - 8 * x[1:-3] + 8 * x[3:-1] - x[4:]) / (12 * h)
    return d


def test_signals_are_known():
    assert KNOWN_SIGNALS["gyro"][:2] == (3, "rad/s")
    assert KNOWN_SIGNALS["accel"][:2] == (3, "m/s^2")
    assert units_of("accel") == "m/s^2"
    assert DEFAULT_SIGMA["gyro"] == 0.002 and DEFAULT_SIGMA["accel"] == 0.05


def test_gyro_is_the_body_rates(tumbling):
    system, _, ys = tumbling
    gyro = model_signals(system, ys, ["gyro"])["gyro"]
    assert gyro.shape == (ys.shape[0], 3)
    np.testing.assert_array_equal(gyro, ys[:, 3:6])


def test_accel_is_the_differentiated_velocity(tumbling):
    """accel = Rᵀ d/dt(R V + wind) + dω/dt × r + ω × (ω × r) − Rᵀ (0, 0, g), every derivative
    taken by finite differences of the simulated states."""
    system, ts, ys = tumbling
    R = np.asarray(rotation_matrix(jnp.asarray(ys[:, 6:10])))        # (T, 3, 3), body -> NED
    v_ground = np.einsum("tij,tj->ti", R, ys[:, 0:3]) + WIND
    a_B = np.einsum("tji,tj->ti", R, _derivative(v_ground, H))         # Rᵀ a_E
    omega = ys[:, 3:6]
    omega_dot = _derivative(omega, H)
    g_B = float(system.g) * R[:, 2, :]
    expected = (a_B + np.cross(omega_dot, R_SENSOR)
                + np.cross(omega, np.cross(omega, R_SENSOR)) - g_B)
    got = np.asarray(model_signals(system, ys, ["accel"],
                                   sensor_position=jnp.asarray(R_SENSOR))["accel"])
    inner = slice(2, -2)
    scale = np.max(np.abs(expected[inner]))
    err = np.max(np.abs(got[inner] - expected[inner]))
    print(f"accel vs finite differences: max error {err:.3g} m/s^2 of {scale:.3g}")
    assert err < 1e-5 * scale, (err, scale)
    # The lever arm matters here: at O the reading differs by far more than the tolerance.
    at_O = np.asarray(model_signals(system, ys, ["accel"])["accel"])
    assert np.max(np.abs(at_O[inner] - expected[inner])) > 1e-2 * scale
    # The motion is really a tumble (rates and angular accelerations of order 1 rad/s).
    assert np.max(np.abs(omega)) > 0.5 and np.nanmax(np.abs(omega_dot)) > 0.1


def test_steady_descent_reads_minus_g():
    system = pj.personnel("flat_circular", Cmq=-0.08)
    y = pj.initial_state(system, 0.0)
    f = model_signals(system, y, ["accel"], sensor_position=jnp.asarray(R_SENSOR))["accel"]
    np.testing.assert_allclose(f, [0.0, 0.0, -float(system.g)], atol=1e-9)


def test_accel_with_given_derivatives(tumbling):
    system, _, ys = tumbling
    ys = ys[:50]
    dys = jax.vmap(lambda y: pj.vector_field(0.0, y, system))(jnp.asarray(ys))
    r = jnp.asarray(R_SENSOR)
    a = model_signals(system, ys, ["accel"], sensor_position=r)["accel"]
    b = model_signals(system, ys, ["accel"], sensor_position=r, dys=dys)["accel"]
    np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(specific_force(system, ys[7], dys[7], r), a[7], rtol=1e-13)
    # A (13,) state gives a (3,) result.
    assert model_signals(system, ys[7], ["accel"])["accel"].shape == (3,)


def test_accel_jit_and_gradients(tumbling):
    system, _, ys = tumbling
    ys = jnp.asarray(ys[:20])
    f = jax.jit(model_signals, static_argnames="names")
    r = jnp.asarray(R_SENSOR)
    out = f(system, ys, names=("gyro", "accel"), sensor_position=r)
    np.testing.assert_allclose(out["accel"], model_signals(
        system, ys, ("accel",), sensor_position=r)["accel"], rtol=1e-12)

    @jax.jit
    def total(r, mu11, Cmq):
        s = pj.replace(system, mu11=mu11, Cmq=Cmq)
        return jnp.sum(model_signals(s, ys, ("accel",), sensor_position=r)["accel"])

    args = (r, system.mu11, system.Cmq)
    g_r, g_mu11, g_Cmq = jax.jit(jax.grad(total, argnums=(0, 1, 2)))(*args)
    eps = 1e-6
    fd = [(total(r + eps * e, *args[1:]) - total(r - eps * e, *args[1:])) / (2 * eps)
          for e in jnp.eye(3)]
    np.testing.assert_allclose(g_r, fd, rtol=1e-6, atol=1e-8)
    fd = (total(r, args[1] + eps, args[2]) - total(r, args[1] - eps, args[2])) / (2 * eps)
    np.testing.assert_allclose(g_mu11, fd, rtol=1e-5)
    assert float(g_mu11) != 0.0 and np.isfinite(float(g_Cmq)) and float(g_Cmq) != 0.0
    # Finite in exact vertical descent too.
    vertical = jnp.zeros(13).at[6].set(1.0).at[2].set(6.0)
    g = jax.grad(lambda y: jnp.sum(model_signals(system, y, ("accel",),
                                                 sensor_position=r)["accel"]))(vertical)
    assert np.all(np.isfinite(g))
