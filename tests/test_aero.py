"""The JAX PCHIP interpolant against scipy.interpolate.PchipInterpolator, and the C_N / sin
alpha helper at the ends of the table."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

from paradyn_jax.aero import normal_coefficient_over_sin, pchip
from paradyn_jax.presets import AERO_PRESETS, PRESET_ALPHA_DEG

QUERY = np.concatenate([np.linspace(0.0, 180.0, 3601), np.array(PRESET_ALPHA_DEG)])


@pytest.mark.parametrize("name", sorted(AERO_PRESETS))
@pytest.mark.parametrize("coef", ["CT", "CN"])
def test_pchip_matches_scipy_on_presets(name, coef):
    x = np.array(PRESET_ALPHA_DEG)
    y = np.array(AERO_PRESETS[name][coef])
    ours = np.asarray(pchip(jnp.asarray(x), jnp.asarray(y), jnp.asarray(QUERY)))
    np.testing.assert_allclose(ours, PchipInterpolator(x, y)(QUERY), rtol=0, atol=1e-12)


def test_pchip_matches_scipy_on_random_tables():
    # Compiled whole, once per table length (op by op, each of the 17 lengths compiled some
    # twenty small programs).
    interpolate = jax.jit(pchip)
    rng = np.random.default_rng(7)
    for _ in range(50):
        n = rng.integers(3, 20)
        x = np.sort(rng.choice(np.arange(1, 180), n - 2, replace=False)).astype(float)
        x = np.concatenate([[0.0], x, [180.0]])
        y = rng.normal(size=x.size)
        if rng.random() < 0.3:  # flat stretches and repeated values exercise the zero slopes
            y[rng.integers(0, x.size - 1)] = y[rng.integers(0, x.size)]
        ours = np.asarray(interpolate(jnp.asarray(x), jnp.asarray(y), jnp.asarray(QUERY)))
        np.testing.assert_allclose(ours, PchipInterpolator(x, y)(QUERY), rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(AERO_PRESETS))
def test_normal_coefficient_over_sin(name):
    x = np.array(PRESET_ALPHA_DEG)
    y = np.array(AERO_PRESETS[name]["CN"])
    spline = PchipInterpolator(x, y)
    alpha = np.deg2rad(np.linspace(0.5, 179.5, 500))
    ours = np.asarray(normal_coefficient_over_sin(jnp.asarray(x), jnp.asarray(y), jnp.asarray(alpha)))
    np.testing.assert_allclose(ours, spline(np.rad2deg(alpha)) / np.sin(alpha), rtol=1e-11, atol=1e-13)
    # Limits at both ends: C_N'(0) and -C_N'(pi), per radian.
    d = spline.derivative()
    ends = np.asarray(normal_coefficient_over_sin(jnp.asarray(x), jnp.asarray(y), jnp.array([0.0, np.pi])))
    np.testing.assert_allclose(ends, [d(0.0) * 180 / np.pi, -d(180.0) * 180 / np.pi], rtol=1e-12)
    g = jax.grad(lambda a: normal_coefficient_over_sin(jnp.asarray(x), jnp.asarray(y), a))(0.0)
    assert np.isfinite(g)


@pytest.mark.parametrize("name", sorted(AERO_PRESETS))
def test_tabulated_pieces_match_scipy(name):
    """The per-system piece table used by the vector field gives scipy's C_T and C_N / sin
    alpha everywhere, the limits at 0 and 180 deg, and finite gradients at both ends."""
    from paradyn_jax.aero import aero_pieces, tabulated_coefficients

    x = np.array(PRESET_ALPHA_DEG)
    CT, CN = (np.array(AERO_PRESETS[name][c]) for c in ("CT", "CN"))
    pieces = aero_pieces(jnp.asarray(x), jnp.asarray(CT), jnp.asarray(CN))
    alpha = np.deg2rad(np.concatenate([np.linspace(0.5, 179.5, 719), x[1:-1]]))
    ct, cn_sin = (np.asarray(v) for v in tabulated_coefficients(pieces, jnp.asarray(alpha)))
    np.testing.assert_allclose(ct, PchipInterpolator(x, CT)(np.rad2deg(alpha)), rtol=0,
                               atol=1e-12)
    np.testing.assert_allclose(cn_sin, PchipInterpolator(x, CN)(np.rad2deg(alpha)) / np.sin(alpha),
                               rtol=1e-11, atol=1e-13)
    d = PchipInterpolator(x, CN).derivative()
    for a, limit in ((0.0, d(0.0)), (np.pi, -d(180.0))):
        for da in (0.0, 1e-7, 2e-3):  # the series branch, and just beyond it
            a_q = a + da if a == 0.0 else a - da
            _, v = tabulated_coefficients(pieces, jnp.asarray(a_q))
            want = (limit * 180 / np.pi if da < 1e-3
                    else PchipInterpolator(x, CN)(np.rad2deg(a_q)) / np.sin(a_q))
            np.testing.assert_allclose(float(v), want, rtol=1e-5 if da else 1e-12)
        g = jax.grad(lambda q: tabulated_coefficients(pieces, q)[1])(jnp.asarray(a))
        assert np.isfinite(float(g))


@pytest.mark.parametrize("name", sorted(AERO_PRESETS))
def test_descent_speed_from_pieces_matches_table(name):
    """The sweep takes V_e from the precomputed pieces: the same C_T(0) as the table's PCHIP,
    hence the same steady descent speed (and the same prepared system)."""
    import paradyn_jax as pj
    from paradyn_jax.aero import descent_speed, system_aero_pieces
    from paradyn_jax.eom import prepare_system

    system = pj.personnel(name)
    aero = system_aero_pieces(system)
    V_table = float(descent_speed(system))
    np.testing.assert_allclose(float(descent_speed(system, aero)), V_table, rtol=1e-15)
    CT0 = float(PchipInterpolator(np.asarray(system.aero_alpha_deg),
                                  np.asarray(system.aero_CT))(0.0))
    V_scipy = np.sqrt(2 * float(system.mass) * float(system.g)
                      / (float(system.rho) * float(system.S0) * CT0))
    np.testing.assert_allclose(V_table, V_scipy, rtol=1e-13)
    a, b = prepare_system(system, aero), prepare_system(system)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
