"""The elementary functions of paradyn_jax/lane_math.py against NumPy's: values to a few ulp
over their domains and edge cases, and gradients against the analytic derivatives."""

import jax
import jax.numpy as jnp
import numpy as np

from paradyn_jax.lane_math import arcsin, arctan2, log


def test_arctan2_is_numpys_to_a_few_ulp_in_every_quadrant():
    """The vectorisable atan2 of the angle of attack against the C library's, with its
    gradient against ``(x, -y) / (x^2 + y^2)``: every quadrant, the octant boundaries, tiny
    and huge ratios, signed zeros."""
    rng = np.random.default_rng(3)
    y = np.concatenate([rng.normal(size=100_000), rng.exponential(size=20_000) * 1e-9,
                        np.tan(np.pi / 8) * np.ones(3), [1.0, -1.0, 0.0, -0.0, 0.0, 1e-300]])
    x = np.concatenate([rng.normal(size=100_000), rng.normal(size=20_000),
                        [1.0, -1.0, np.nextafter(1.0, 2.0)], [1.0, -1.0, -1.0, -1.0, 0.0, 1.0]])
    ours = np.asarray(jax.jit(arctan2)(jnp.asarray(y), jnp.asarray(x)))
    ref = np.arctan2(y, x)
    ulp = np.abs(ours - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300))
    assert ulp.max() <= 4 and np.mean(ulp > 1) < 0.01
    np.testing.assert_array_equal(np.signbit(ours), np.signbit(ref))
    gy, gx = jax.vmap(jax.grad(arctan2, argnums=(0, 1)))(jnp.asarray(y[:2000]),
                                                           jnp.asarray(x[:2000]))
    r2 = y[:2000] ** 2 + x[:2000] ** 2
    np.testing.assert_allclose(np.asarray(gy), x[:2000] / r2, rtol=1e-14)
    np.testing.assert_allclose(np.asarray(gx), -y[:2000] / r2, rtol=1e-14)
    g00 = jax.grad(arctan2, argnums=(0, 1))(0.0, 0.0)
    assert float(arctan2(0.0, 0.0)) == 0.0 and np.all(np.isfinite(np.asarray(g00)))


def test_arcsin_is_numpys_to_a_few_ulp():
    x = np.concatenate([np.random.default_rng(4).uniform(-1, 1, 100_000),
                        [-1.0, -0.5, -0.0, 0.0, 1e-300, 0.5, np.nextafter(1.0, 0.0), 1.0]])
    ours = np.asarray(jax.jit(arcsin)(jnp.asarray(x)))
    ref = np.arcsin(x)
    ulp = np.abs(ours - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300))
    assert ulp.max() <= 4 and np.mean(ulp > 1) < 0.02
    np.testing.assert_array_equal(np.signbit(ours), np.signbit(ref))


def test_lane_log_is_numpys_to_an_ulp():
    rng = np.random.default_rng(5)
    x = np.concatenate([np.exp(rng.uniform(-708, 709, 100_000)), rng.uniform(0.5, 2, 50_000),
                        [1.0, 2.0, 0.5, np.sqrt(0.5), np.nextafter(1.0, 0.0), 1e300]])
    ours = np.asarray(jax.jit(log)(jnp.asarray(x)))
    ref = np.log(x)
    nonzero = ref != 0
    ulp = np.abs(ours - ref)[nonzero] / np.spacing(np.abs(ref[nonzero]))
    assert ulp.max() <= 1 and ours[x == 1.0][0] == 0.0
    ends = np.asarray(log(jnp.array([0.0, np.inf, -1.0, np.nan])))
    assert ends[0] == -np.inf and ends[1] == np.inf and np.isnan(ends[2:]).all()
    g = jax.vmap(jax.grad(log))(jnp.asarray(x[100_000:101_000]))
    np.testing.assert_allclose(np.asarray(g) * x[100_000:101_000], 1.0, rtol=1e-14)
