"""Bad input to the Python API is refused before any solve, in one line that names what is
wrong (a solve from such input would stop at its step limit, or fail inside JAX, and say
something else)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import paradyn_jax as pj


@pytest.fixture(scope="module")
def system():
    return pj.personnel("flat_circular", Cmq=-0.08)


@pytest.fixture(scope="module")
def y0(system):
    return pj.initial_state(system, 30.0)


TS = jnp.linspace(0.0, 1.0, 3)


@pytest.mark.parametrize("change, match", [
    (lambda y0, ts: (y0[:12], ts), r"^simulate: y0 must have shape \(13,\).*got \(12,\)$"),
    (lambda y0, ts: (y0.at[4].set(jnp.nan), ts),
     r"^simulate: y0 has non-finite entries at indices \[4\]$"),
    (lambda y0, ts: (y0.at[0].set(jnp.inf).at[11].set(jnp.nan), ts),
     r"^simulate: y0 has non-finite entries at indices \[0, 11\]$"),
    (lambda y0, ts: (y0, jnp.array([0.0, 2.0, 1.0])),
     r"^simulate: ts must be non-decreasing, but ts\[2\] = 1 < ts\[1\] = 2$"),
    (lambda y0, ts: (y0, jnp.array([0.0, np.nan])),
     r"^simulate: ts has non-finite entries at indices \[1\]$"),
    (lambda y0, ts: (y0, jnp.zeros((2, 2))), r"^simulate: ts must be a 1-D array"),
    (lambda y0, ts: (y0, jnp.zeros((0,))), r"^simulate: ts must be a 1-D array"),
])
def test_simulate_refuses_bad_input_in_one_line(system, y0, change, match):
    bad_y0, bad_ts = change(y0, TS)
    with pytest.raises(pj.ParadynError, match=match) as info:
        pj.simulate(system, bad_y0, bad_ts)
    assert "\n" not in str(info.value)


def test_the_checks_leave_traced_input_alone(system, y0):
    """Under jax.jit the values are not known: only the shapes are checked, and the jitted
    solve gives the eager one's states (to rounding: the jitted and eager programs' steps
    part by it)."""
    eager = pj.simulate(system, y0, TS).ys
    jitted = jax.jit(lambda y, t: pj.simulate(system, y, t).ys)(y0, TS)
    np.testing.assert_allclose(jitted, eager, rtol=1e-7, atol=1e-9)
    with pytest.raises(pj.ParadynError, match=r"y0 must have shape \(13,\)"):
        jax.jit(lambda y: pj.simulate(system, y, TS).ys)(y0[:10])


@pytest.mark.parametrize("transform", [jax.grad, jax.jit])
def test_assess_under_a_transformation_points_to_the_traceable_forms(system, transform):
    def damping(mu11):
        return pj.assess(pj.replace(system, mu11=mu11), theta0_deg=30.0,
                         t1=10.0)["damping_ratio"]

    with pytest.raises(pj.ParadynError, match=r"^assess: returns Python numbers.*"
                       r"assess_arrays.*large_disturbance_sensitivities") as info:
        transform(damping)(0.2)
    assert "\n" not in str(info.value)
