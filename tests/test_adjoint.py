"""The stage-Jacobian discrete adjoint (paradyn_jax.adjoint): its solve is diffrax's to the
integration tolerance, and its reverse-mode gradient equals forward-mode differentiation of
the same discrete solve (JAX's own JVP through the loop) and diffrax's own reverse mode."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import paradyn_jax as pj
from paradyn_jax.adjoint import StageJacobianAdjoint, integrate_saved
from paradyn_jax.eom import ENTERING_STATE, prepare_system
from paradyn_jax.kinematics import pitch

TS = jnp.linspace(0.0, 8.0, 81)
RTOL, ATOL = 1e-7, 1e-9
# Weights on every state component, position included (its cotangent reaches y0 only).
WEIGHTS = jnp.linspace(0.5, 1.5, 13)


def _system():
    return pj.personnel("flat_circular", mu11=0.25, mu33=0.45, mu15=0.02, Cmq=-0.08,
                        wind_ned=[0.5, -0.3, 0.0])


def _loss_of_ys(ys):
    return jnp.sum(pitch(ys[:, 6:10]) ** 2) + 1e-3 * jnp.sum(WEIGHTS * ys ** 2)


def config(solver):
    """The solver configuration of these tests (10 000 steps at most)."""
    return pj.SolverConfig(solver, rtol=RTOL, atol=ATOL, max_steps=10_000)


def test_old_keywords_warn_and_give_the_same_solve():
    # The first release's loose keywords still work for one release, with a warning.
    system = _system()
    y0 = pj.initial_state(system, 30.0)
    new = pj.simulate(system, y0, TS, config=config("dopri5"))
    with pytest.warns(DeprecationWarning, match="max_steps, solver"):
        old = pj.simulate(system, y0, TS, rtol=RTOL, atol=ATOL, solver="dopri5",
                          max_steps=10_000)
    np.testing.assert_array_equal(np.asarray(old.ys), np.asarray(new.ys))


def _split(system):
    return eqx.partition(system, eqx.is_inexact_array)


@pytest.fixture(scope="module", params=["tsit5", "dopri5"])
def gradients(request):
    """Gradients of one loss w.r.t. every inexact leaf of the system and the initial state,
    by the adjoint (with small blocks, so the backward pass spans several) and by forward
    mode through the same loop; plus diffrax's reverse mode."""
    solver = request.param
    system = _system()
    params, static = _split(system)
    y0 = pj.initial_state(system, 25.0, omega_B=(0.05, -0.1, 0.02))
    adjoint = StageJacobianAdjoint(block=16)

    def loss(params, y0, reverse_mode=True):
        prepared = prepare_system(eqx.combine(params, static))
        ys, result, _ = integrate_saved(adjoint, config(solver), TS, y0, prepared,
                                        reverse_mode=reverse_mode)
        return _loss_of_ys(ys)

    def loss_diffrax(params, y0):
        sol = pj.simulate(eqx.combine(params, static), y0, TS, config=config(solver))
        return _loss_of_ys(sol.ys)

    rev = jax.jit(jax.grad(loss, argnums=(0, 1)))(params, y0)
    fwd = jax.jit(jax.jacfwd(lambda p, y: loss(p, y, reverse_mode=False),
                             argnums=(0, 1)))(params, y0)
    ref = jax.jit(jax.grad(loss_diffrax, argnums=(0, 1)))(params, y0)
    return dict(solver=solver, rev=rev, fwd=fwd, ref=ref, params=params, static=static,
                y0=y0, loss=loss)


def _flat(tree):
    return np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree.leaves(tree)])


def _worst_leaf_error(a, b) -> float:
    """Largest ``|a - b|`` of a leaf relative to that leaf's largest ``|b|``."""
    worst = 0.0
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        assert np.all(np.isfinite(x))
        scale = np.max(np.abs(y))
        if scale > 0:
            worst = max(worst, float(np.max(np.abs(x - y)) / scale))
        else:
            assert np.all(x == 0)
    return worst


def test_adjoint_equals_forward_mode_of_the_same_solve(gradients):
    # The exact derivative of the same discrete solution, so rounding only; but rounding
    # grows along the trajectory (diffrax's own forward and reverse modes differ by ~1e-9
    # of a leaf's largest derivative here too), so each leaf is held to 1e-7 of its largest.
    assert _worst_leaf_error(gradients["rev"], gradients["fwd"]) < 1e-7


def test_adjoint_equals_diffrax_reverse_mode_to_the_tolerance(gradients):
    # diffrax's solve takes its own (slightly different) step sequence, so the two
    # gradients agree to the integration tolerance, not to rounding.
    rev, ref = _flat(gradients["rev"]), _flat(gradients["ref"])
    np.testing.assert_allclose(rev, ref, rtol=1e-4, atol=1e-5 * np.max(np.abs(ref)))


def test_every_leaf_gets_a_gradient(gradients):
    # mu11, mu33, mu15, Cmq, the tables and the wind all enter the loss.
    g = gradients["rev"][0]
    for name in ("mu11", "mu33", "mu15", "Cmq", "aero_CN", "wind_ned"):
        assert np.any(np.asarray(getattr(g, name)) != 0), name


# The blocks partition the backward pass's steps whatever the tableau: one solver holds the
# claim (each further solver would compile another gradient program for it).
@pytest.mark.parametrize("gradients", ["tsit5"], indirect=True)
def test_block_size_does_not_change_the_gradient(gradients):
    params, static, y0 = gradients["params"], gradients["static"], gradients["y0"]
    cfg = config(gradients["solver"])

    def loss(params, block):
        prepared = prepare_system(eqx.combine(params, static))
        ys, _, _ = integrate_saved(StageJacobianAdjoint(block=block), cfg, TS, y0, prepared)
        return _loss_of_ys(ys)

    g = jax.jit(jax.grad(lambda p: loss(p, 64)))(params)
    # One block instead of several: the same arithmetic in another order (rounding only).
    assert _worst_leaf_error(g, gradients["rev"][0]) < 1e-7


def test_solution_is_as_accurate_as_diffrax():
    # Against a converged solve: this loop's error is diffrax's own (the same controller,
    # first step and method; the step sequences part only by rounding in the error norm).
    system = _system()
    y0 = pj.initial_state(system, 30.0)
    ts = jnp.linspace(0.0, 20.0, 201)
    cfg = pj.SolverConfig(rtol=1e-7, atol=1e-9)
    ours = pj.simulate(system, y0, ts, config=cfg.replace(adjoint=StageJacobianAdjoint()))
    ref = pj.simulate(system, y0, ts, config=cfg)
    tight = pj.simulate(system, y0, ts, config=pj.SolverConfig("dopri8", rtol=1e-12,
                                                               atol=1e-14))
    assert ours.status == "successful"
    err_ours = float(jnp.max(jnp.abs(ours.ys - tight.ys)))
    err_ref = float(jnp.max(jnp.abs(ref.ys - tight.ys)))
    assert err_ours < 1.5 * err_ref + 1e-9
    assert abs(int(ours.num_steps) - int(ref.num_steps)) <= 0.1 * int(ref.num_steps)


def test_too_many_steps_is_reported_and_raised():
    system = _system()
    y0 = pj.initial_state(system, 30.0)
    cfg = config("tsit5").replace(adjoint=StageJacobianAdjoint(max_recorded_steps=20))
    sol = pj.simulate(system, y0, TS, config=cfg, throw=False)
    assert sol.status == "max_steps_reached"
    assert int(sol.num_accepted_steps) == 20
    assert np.all(np.isinf(np.asarray(sol.ys[-1])))
    with pytest.raises(pj.SolveError, match="max_recorded_steps=20 accepted steps"):
        pj.simulate(system, y0, TS, config=cfg, throw=True)
    # Inside a trace the same message comes as JAX's runtime error.
    with pytest.raises(Exception, match="max_recorded_steps=20 accepted steps"):
        jax.block_until_ready(jax.jit(
            lambda y0: pj.simulate(system, y0, TS, config=cfg, throw=True).ys)(y0))


def test_unsupported_solver_is_refused():
    system = _system()
    y0 = pj.initial_state(system, 30.0)
    with pytest.raises(pj.ParadynError, match="supports the solvers tsit5 and dopri5"):
        pj.simulate(system, y0, TS,
                    config=pj.SolverConfig("heun", adjoint=StageJacobianAdjoint()))
    with pytest.raises(pj.ParadynError, match="block"):
        StageJacobianAdjoint(block=0)


def test_vector_field_does_not_depend_on_position():
    # The adjoint differentiates only y[:ENTERING_STATE]; the rest must not enter.
    system = _system()
    y = jnp.array([1.2, -0.8, 5.5, 0.3, -0.2, 0.1, 0.9, 0.1, 0.3, -0.2, 10.0, -20.0, 30.0])
    J = jax.jacfwd(pj.vector_field, argnums=1)(0.0, y, system)
    assert np.all(np.asarray(J[:, ENTERING_STATE:]) == 0.0)
    assert np.all(np.any(np.asarray(J[:, :ENTERING_STATE]) != 0.0, axis=0))
