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


@pytest.mark.parametrize("call, match", [
    (lambda s, y0: pj.vector_field(0.0, y0[:10], s),
     r"^vector_field: y must have shape \(13,\).*got \(10,\); use jax.vmap"),
    (lambda s, y0: pj.vector_field(0.0, jnp.stack([y0, y0]), s),
     r"^vector_field: y must have shape \(13,\).*got \(2, 13\)"),
    (lambda s, y0: pj.initial_state(s, float("nan")),
     r"^initial_state: theta0_deg must be finite, got nan$"),
    (lambda s, y0: pj.initial_state(s, 30.0, omega_B=(0.0, float("inf"), 0.0)),
     r"^initial_state: omega_B must be finite"),
    (lambda s, y0: pj.assess(s, t1=0.0), r"^assess: t1: must be a finite number > 0, got 0.0$"),
    (lambda s, y0: pj.assess(s, t1=float("nan")), r"^assess: t1: must be a finite number > 0"),
    (lambda s, y0: pj.assess(s, theta0_deg=float("nan"), t1=5.0),
     r"^assess: theta0_deg: must be finite, got nan$"),
    (lambda s, y0: pj.sweep(s, {"mu11": np.array([0.1])}, t1=-5.0),
     r"^sweep: t1: must be a finite number > 0, got -5.0$"),
    (lambda s, y0: pj.sweep(s, {"mu11": np.array([0.1])}, theta0_deg=float("inf"), t1=5.0),
     r"^sweep: theta0_deg: must be finite, got inf$"),
])
def test_the_other_entry_points_refuse_bad_input_in_one_line(system, y0, call, match):
    with pytest.raises(pj.ParadynError, match=match) as info:
        call(system, y0)
    assert "\n" not in str(info.value)


def test_vector_field_still_maps_over_states(system, y0):
    """The shape check is per call: jax.vmap hands each call one (13,) state."""
    many = jnp.stack([y0, y0.at[0].add(0.5)])
    rows = jax.vmap(lambda y: pj.vector_field(0.0, y, system))(many)
    np.testing.assert_array_equal(rows[1], pj.vector_field(0.0, many[1], system))
    assert not np.array_equal(rows[0], rows[1])


@pytest.mark.parametrize("values, match", [
    ({"store_mass": -5.0}, r"^replace\(store_mass=-5.0\): bodies\[\d\]\.mass: must be >= 0"),
    ({"mu11": float("nan")}, r"^replace\(mu11=NaN\): added_mass\.mu11: must be a finite"),
    ({"D0": 0.0}, r"^replace\(D0=0.0\): canopy\.D0"),
    ({"mu15": 50.0}, r"^replace\(mu15=50.0\): .*M_B \+ A is not positive definite"),
])
def test_replace_refuses_a_non_physical_system(system, values, match):
    with pytest.raises(pj.ConfigError, match=match) as info:
        pj.replace(system, **values)
    assert "\n" not in str(info.value)


def test_replace_checks_only_what_it_knows(system):
    """Physical values pass; under jax.grad the values are traced and not checked, so a
    derivative may be taken anywhere (here at a negative mu11, outside the rules)."""
    assert float(pj.value(pj.replace(system, mu11=0.3, store_mass=90.0), "store_mass")) == 90.0
    g = jax.grad(lambda m: pj.value(pj.replace(system, mu11=m), "mu11") ** 2)(-0.5)
    assert float(g) == -1.0


def test_replace_allows_the_limits_a_sweep_allows(system):
    """A vacuum (rho = 0: no aerodynamic force) is a study the conservation tests make; the
    configuration file refuses it (no steady descent), a sweep's case and replace do not."""
    assert float(pj.value(pj.replace(system, rho=0.0), "rho")) == 0.0


@pytest.mark.parametrize("call, match", [
    (lambda s: pj.trim(s, tol=-1.0), r"^trim: tol: must be a finite number > 0, got -1.0$"),
    (lambda s: pj.linearize(s, jnp.zeros(5)),
     r"^linearize: state must have shape \(13,\).*got \(5,\)$"),
    (lambda s: pj.large_disturbance_sensitivities(s, ("mu11",), t1=-1.0),
     r"^large_disturbance_sensitivities: t1: must be a finite number > 0, got -1.0$"),
    (lambda s: pj.large_disturbance_sensitivities(s, ("mu11",), theta0_deg=float("nan")),
     r"^large_disturbance_sensitivities: theta0_deg: must be finite, got nan$"),
    (lambda s: pj.periodic_orbit(s, float("nan")),
     r"^periodic orbit: theta0_deg: must be finite, got nan$"),
    (lambda s: pj.periodic_orbit(s, 30.0, t_settle=-1.0),
     r"^periodic orbit: t_settle: must be a finite number > 0, got -1.0$"),
])
def test_the_stability_functions_refuse_bad_input_in_one_line(system, call, match):
    with pytest.raises(pj.ParadynError, match=match) as info:
        call(system)
    assert "\n" not in str(info.value)
