"""Forward-mode derivatives (docs/forward-mode.md): ``jax.jacfwd`` and ``jax.jvp`` through
``pj.simulate`` with the default configuration (whose adjoint, diffrax's
RecursiveCheckpointAdjoint, is a custom_vjp), under ``jax.jit`` on either side, against
reverse mode and central finite differences of tight solves; the stability functions under
``jax.jacfwd`` against ``jax.jacrev``.
"""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import paradyn_jax as pj
from paradyn_jax.solver_config import REFERENCE

NAMES = ("mu11", "mu33", "Cmq")
TS = jnp.linspace(0.0, 3.0, 4)


@pytest.fixture(scope="module")
def system():
    return pj.personnel("flat_circular", Cmq=-0.08)


@pytest.fixture(scope="module")
def values(system):
    return jnp.array([float(pj.value(system, n)) for n in NAMES])


def _final_state(system, config=None):
    """(mu11, mu33, Cmq) -> the body velocity and rates at 3 s after a 30 deg release."""
    y0 = pj.initial_state(system, 30.0)

    def f(p):
        s = pj.replace(system, **{n: p[i] for i, n in enumerate(NAMES)})
        return pj.simulate(s, y0, TS, config=config).ys[-1, :6]

    return f


BOSH3 = pj.SolverConfig(solver="bosh3")     # the default adjoint; a smaller program


@pytest.fixture(scope="module")
def jacobians(system, values):
    """jacfwd and jacrev (jitted, one program each) of a Bosh3 solve with the default
    adjoint, jacfwd of the all-default configuration (Tsit5, rtol 1e-8), and the central
    finite difference of the reference solve (rtol 1e-10)."""
    f = _final_state(system, BOSH3)
    fwd = jax.jit(jax.jacfwd(f))(values)
    rev = jax.jit(jax.jacrev(f))(values)
    default = jax.jit(jax.jacfwd(_final_state(system)))(values)
    g = jax.jit(_final_state(system, REFERENCE))
    h = 1e-5
    fd = np.stack([(np.asarray(g(values.at[i].add(h))) - np.asarray(g(values.at[i].add(-h))))
                   / (2 * h) for i in range(len(NAMES))], axis=1)
    return np.asarray(fwd), np.asarray(rev), np.asarray(default), fd


def test_jacfwd_of_simulate_with_the_default_adjoint_equals_jacrev_and_finite_differences(
        jacobians):
    fwd, rev, default, fd = jacobians
    assert isinstance(pj.SolverConfig().adjoint, diffrax.RecursiveCheckpointAdjoint)
    assert isinstance(BOSH3.adjoint, diffrax.RecursiveCheckpointAdjoint)
    assert np.all(np.isfinite(fwd)) and np.any(np.abs(fwd) > 1e-3)
    scale = np.max(np.abs(fd), axis=0)             # per parameter
    # Forward and reverse mode differentiate the same discrete (Bosh3) solve: to rounding.
    np.testing.assert_allclose(fwd, rev, rtol=1e-9, atol=1e-10 * np.max(scale))
    # Each solve's derivative is the true one to its discretisation (rtol 1e-8).
    for J in (fwd, default):
        assert np.all(np.max(np.abs(J - fd), axis=0) < 1e-3 * scale), J - fd


def test_jvp_and_jacfwd_of_a_jitted_function_equal_jacfwd(system, values, jacobians):
    """jax.jvp outside any jit, and jacfwd of a jitted function (the jit traced before the
    tangent is seen), with the default adjoint."""
    fwd = jacobians[0]
    f = _final_state(system, BOSH3)
    direction = jnp.array([1.0, -0.5, 0.2])
    primal, tangent = jax.jvp(f, (values,), (direction,))
    assert np.max(np.abs(tangent)) > 1e-2
    # The jitted and eager programs' steps part by rounding (rtol 1e-8 solves).
    np.testing.assert_allclose(tangent, fwd @ direction, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(primal, jax.jit(f)(values), rtol=1e-7, atol=1e-9)
    J = jax.jacfwd(jax.jit(f))(values)
    np.testing.assert_allclose(J, fwd, rtol=1e-5, atol=1e-8)


def test_stability_under_jacfwd_equals_reverse_mode(system):
    """Trim (implicit differentiation through a stopped Newton solve), the Jacobian and the
    pendulum mode's eigenvalue (a custom JVP): pj.sensitivities (jax.jacfwd through all
    three) gives the damping-ratio gradient that reverse mode (jax.grad) gives."""
    from paradyn_jax.stability.sensitivity import default_parameters

    names = default_parameters(system)      # the program test_stability.py compiles too
    values = jnp.array([float(pj.value(system, n)) for n in names])

    def damping_ratio(p):
        s = pj.replace(system, **{n: p[i] for i, n in enumerate(names)})
        return pj.pendulum_mode(s).damping_ratio

    rev = np.asarray(jax.jit(jax.grad(damping_ratio))(values))
    assert np.all(np.isfinite(rev)) and np.max(np.abs(rev)) > 1e-2
    table = pj.sensitivities(system)["parameters"]
    np.testing.assert_allclose([table[n]["dzeta"] for n in names], rev, rtol=1e-9,
                               atol=1e-12)


def test_reverse_mode_through_a_jitted_or_batched_solve_equals_jacrev(system, values,
                                                                       jacobians):
    """A ``jax.jit`` (or a ``jax.vmap``) between a reverse-mode derivative and the solve: the
    rule then sees a tangent that is either pushed forward or transposed later, and returns
    the forward-mode Jacobian applied to it, which serves both. ``jax.jacrev`` and
    ``jax.linearize`` of a jitted function and ``jax.grad`` of a batched one give the
    Jacobian that ``jax.jit(jax.jacrev(f))`` gives."""
    fwd, rev = jacobians[0], jacobians[1]
    f = _final_state(system, BOSH3)
    jitted = jax.jit(f)
    scale = np.max(np.abs(rev))
    np.testing.assert_allclose(jax.jacrev(jitted)(values), rev, rtol=1e-9,
                               atol=1e-10 * scale)
    direction = jnp.array([1.0, -0.5, 0.2])
    primal, linear = jax.linearize(jitted, values)
    np.testing.assert_allclose(linear(direction), fwd @ direction, rtol=1e-9,
                               atol=1e-10 * scale)
    np.testing.assert_allclose(primal, jitted(values), rtol=1e-12, atol=1e-14)
    weights = jnp.array([1.0, 0.0, -2.0, 0.5, 0.0, 3.0])

    def batched(p):                                 # two parameter sets, one vmap
        return jnp.sum(jax.vmap(f)(jnp.stack([p, 1.1 * p])) @ weights)

    # jacrev of the jitted function (its program compiled above; equal to rev, checked).
    expected = weights @ rev + 1.1 * (weights @ np.asarray(jax.jacrev(jitted)(1.1 * values)))
    np.testing.assert_allclose(jax.grad(batched)(values), expected, rtol=1e-8,
                               atol=1e-10 * scale)


def test_hessian_of_a_solve_equals_forward_over_forward(system, values):
    """``jax.hessian`` (forward over reverse) of a loss through the solve with the default
    adjoint: the rule sees a linearisation inside a forward-mode derivative and takes the
    forward-mode Jacobian, which the outer derivative can push a tangent through. It equals
    forward over forward (``diffrax.ForwardMode()`` twice) and is symmetric."""
    f = _final_state(system, BOSH3)
    weights = jnp.array([1.0, 0.0, -2.0, 0.5, 0.0, 3.0])

    def loss(p):
        return jnp.sum((f(p) @ weights) ** 2)

    H = np.asarray(jax.hessian(loss)(values))
    forward_forward = np.asarray(jax.jit(jax.jacfwd(jax.jacfwd(loss)))(values))
    scale = np.max(np.abs(forward_forward))
    assert scale > 1e-2 and np.all(np.isfinite(H))
    np.testing.assert_allclose(H, forward_forward, rtol=1e-7, atol=1e-9 * scale)
    np.testing.assert_allclose(H, H.T, rtol=0, atol=1e-10 * scale)
