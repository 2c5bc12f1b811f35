"""Differentiability: finite gradients in exact vertical descent (alpha = 0), check_grads of
the vector field with respect to the state and every numeric leaf, vmap over parameters."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

import paradyn_jax as pj

TS = jnp.linspace(0.0, 5.0, 51)


def test_grad_of_trajectory_from_exact_vertical_descent_is_finite():
    system = pj.personnel("aeroconical", Cmq=-0.05)
    y0 = pj.initial_state(system, 0.0)  # alpha = 0 exactly
    assert float(y0[0]) == 0.0 and float(y0[1]) == 0.0

    def loss(system, y0):
        sol = pj.simulate(system, y0, TS, rtol=1e-8, atol=1e-10)
        return jnp.sum(sol.ys[:, :6] ** 2) + jnp.sum(sol.ys[:, 12])

    g_sys, g_y0 = jax.grad(loss, argnums=(0, 1))(system, y0)
    leaves = jax.tree.leaves(eqx.filter(g_sys, eqx.is_inexact_array)) + [g_y0]
    assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
    # The lateral-velocity derivative at alpha = 0 equals its finite difference.
    e = jnp.zeros(13).at[0].set(1e-6)
    fd = (loss(system, y0 + e) - loss(system, y0 - e)) / 2e-6
    np.testing.assert_allclose(g_y0[0], fd, rtol=1e-4, atol=1e-6)


def test_vector_field_jacobian_at_alpha_zero_is_finite_and_matches_fd():
    system = pj.personnel("flat_circular", Cmq=-0.08, z_cp=0.3)
    y0 = pj.initial_state(system, 0.0)
    J = jax.jacfwd(pj.vector_field, argnums=1)(0.0, y0, system)
    Jr = jax.jacrev(pj.vector_field, argnums=1)(0.0, y0, system)
    assert np.all(np.isfinite(J))
    np.testing.assert_allclose(J, Jr, rtol=1e-12, atol=1e-12)
    h = 1e-6
    for k in (0, 1, 3, 4):  # u, v, p, q: the directions that leave alpha = 0
        e = jnp.zeros(13).at[k].set(h)
        fd = (pj.vector_field(0.0, y0 + e, system) - pj.vector_field(0.0, y0 - e, system)) / (2 * h)
        np.testing.assert_allclose(J[:, k], fd, rtol=1e-5, atol=1e-6)


def test_check_grads_vector_field_state_and_every_leaf():
    system = pj.personnel("flat_circular", mu11=0.3, mu33=0.5, mu15=0.02, mu66=0.1,
                          Cmq=-0.08, z_cp=0.2, wind_ned=[1.0, 0.5, 0.0])
    y = jnp.array([1.2, -0.8, 5.5, 0.3, -0.2, 0.1, 0.9, 0.1, 0.3, -0.2, 1.0, 2.0, 3.0])
    params, static = eqx.partition(system, eqx.is_inexact_array)

    def f(y, params):
        return pj.vector_field(0.0, y, eqx.combine(params, static))

    check_grads(f, (y, params), order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6)
    # Every numeric leaf actually enters the model (a non-zero derivative).
    g = jax.jacrev(lambda p: f(y, p))(params)
    names = [k for k, v in vars(params).items() if v is not None]
    for name in names:
        leaf = np.asarray(getattr(g, name))
        if name in ("wind_ned",):  # enters the position rate only
            assert np.any(leaf[10:] != 0), name
        else:
            assert np.any(leaf != 0), name


def test_vmap_of_simulate_equals_python_loop():
    base = pj.personnel("flat_circular", Cmq=-0.08)
    mu11 = jnp.array([0.0, 0.2, 0.45])
    mu33 = jnp.array([0.3, 0.5, 0.9])
    ts = jnp.linspace(0.0, 8.0, 81)

    def run(a, b):
        s = pj.replace(base, mu11=a, mu33=b)
        return pj.simulate(s, pj.initial_state(s, 30.0), ts, rtol=1e-12, atol=1e-14).ys

    # Batched lanes take their own adaptive steps, so the two agree to the integration
    # tolerance, not bit for bit.
    batched = jax.jit(jax.vmap(run))(mu11, mu33)
    for i in range(3):
        single = run(mu11[i], mu33[i])
        np.testing.assert_allclose(batched[i], single, rtol=0, atol=1e-7)
    assert float(jnp.abs(batched[0] - batched[2]).max()) > 1e-2
