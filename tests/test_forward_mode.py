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


@pytest.fixture(scope="module")
def jacobians(system, values):
    """jacfwd and jacrev of the default configuration (jitted, one program each), and the
    central finite difference of the reference solve (rtol 1e-10)."""
    f = _final_state(system)
    fwd = jax.jit(jax.jacfwd(f))(values)
    rev = jax.jit(jax.jacrev(f))(values)
    g = jax.jit(_final_state(system, REFERENCE))
    h = 1e-5
    fd = np.stack([(np.asarray(g(values.at[i].add(h))) - np.asarray(g(values.at[i].add(-h))))
                   / (2 * h) for i in range(len(NAMES))], axis=1)
    return np.asarray(fwd), np.asarray(rev), fd


def test_jacfwd_of_simulate_with_the_default_adjoint_equals_jacrev_and_finite_differences(
        jacobians):
    fwd, rev, fd = jacobians
    assert isinstance(pj.SolverConfig().adjoint, diffrax.RecursiveCheckpointAdjoint)
    assert np.all(np.isfinite(fwd)) and np.any(np.abs(fwd) > 1e-3)
    scale = np.max(np.abs(fd), axis=0)             # per parameter
    # Both differentiate the same rtol-1e-8 solve; the difference is the discretisation's.
    assert np.all(np.max(np.abs(fwd - rev), axis=0) < 1e-4 * scale)
    assert np.all(np.max(np.abs(fwd - fd), axis=0) < 1e-3 * scale)
    assert np.all(np.max(np.abs(rev - fd), axis=0) < 1e-3 * scale)


def test_jvp_and_jacfwd_of_a_jitted_function_equal_the_explicit_forward_mode_adjoint(
        system, values):
    """jax.jvp outside any jit, and jacfwd of a jitted function (the jit traced before the
    tangent is seen), give what SolverConfig(adjoint=diffrax.ForwardMode()) gives; Bosh3
    (a smaller program to compile) with the default RecursiveCheckpointAdjoint."""
    config = pj.SolverConfig(solver="bosh3")
    f = _final_state(system, config)
    explicit = _final_state(system, config.replace(adjoint=diffrax.ForwardMode()))
    direction = jnp.array([1.0, -0.5, 0.2])
    primal, tangent = jax.jvp(f, (values,), (direction,))
    _, t_ref = jax.jvp(explicit, (values,), (direction,))
    np.testing.assert_allclose(tangent, t_ref, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(tangent)) > 1e-2
    J = jax.jacfwd(jax.jit(f))(values)
    # The jitted program's steps part from the eager one's by rounding (rtol 1e-8 solves).
    np.testing.assert_allclose(J @ direction, t_ref, rtol=1e-5, atol=1e-8)


@pytest.fixture(scope="module")
def pendulum_metrics(system):
    def metrics(p):
        s = pj.replace(system, **{n: p[i] for i, n in enumerate(NAMES)})
        mode, tr = pj.pendulum_mode(s), pj.trim(s)
        return jnp.stack([mode.damping_ratio, mode.period_s, tr.speed, tr.theta_deg])

    return metrics


def test_stability_under_jacfwd_equals_jacrev(system, values, pendulum_metrics):
    """Trim (implicit differentiation through a stopped Newton solve) and the pendulum mode
    (eigenvalue with a custom JVP): pj.sensitivities (jax.jacfwd inside, through trim,
    Jacobian and eigenvalue) and jax.jacfwd of the trim give what jax.jacrev gives."""
    rev = np.asarray(jax.jit(jax.jacrev(pendulum_metrics))(values))
    assert np.all(np.isfinite(rev)) and abs(rev[0, 2]) > 1e-3    # d zeta / d Cmq
    table = pj.sensitivities(system, NAMES)["parameters"]
    for i, n in enumerate(NAMES):
        np.testing.assert_allclose([table[n]["dzeta"], table[n]["dT"]], rev[:2, i],
                                   rtol=1e-9, atol=1e-12)
    def trim_only(p):
        tr = pj.trim(pj.replace(system, **{n: p[i] for i, n in enumerate(NAMES)}))
        return jnp.stack([tr.speed, tr.theta_deg])

    fwd_trim = np.asarray(jax.jit(jax.jacfwd(trim_only))(values))
    np.testing.assert_allclose(fwd_trim, rev[2:], rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(fwd_trim)) > 1e-2
