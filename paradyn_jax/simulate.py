"""Integration of the equations of motion (docs/model.md sections 4 and 9).

:func:`simulate` hands the solve to the configuration's adjoint: every adjoint type has a
``solve_saved`` rule registered with :func:`solve_saved` (diffrax's adjoints: ``diffeqsolve``;
:class:`paradyn_jax.StageJacobianAdjoint`: this package's loop of the same steps with its
discrete adjoint), so ``simulate`` itself never asks which one it has.

Forward mode (``jax.jvp``, ``jax.jacfwd``) works with every adjoint (docs/forward-mode.md).
diffrax's ``RecursiveCheckpointAdjoint`` (the default), ``BacksolveAdjoint`` and
:class:`paradyn_jax.StageJacobianAdjoint` are ``custom_vjp`` rules, which JAX cannot push a
tangent through. :func:`simulate` therefore wraps the solve of such an adjoint in a
``jax.custom_jvp`` (:func:`_solve_either_mode`) whose rule looks at the tangents it is given:
the unknown tangents of a linearisation (``jax.grad``, ``jax.vjp``, ``jax.jacrev``) take the
configuration's adjoint as before; any other tangent (a forward-mode derivative, under
``jax.jit`` or ``jax.vmap`` or not) takes ``diffrax.ForwardMode()``.
"""

from __future__ import annotations

import functools

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from . import solver_config as _configs
from .adjoint import StageJacobianAdjoint, integrate_saved
from .eom import prepare_system, vector_field
from .kinematics import euler_angles, tilt
from .release import initial_state as initial_state  # noqa: F401  (its public home: pj)
from .solver_config import SOLVERS as SOLVERS  # noqa: F401  (kept for callers of the 0.1 API)
from .solver_config import SolverConfig, make_solver as make_solver  # noqa: F401


class Solution(eqx.Module):
    """A trajectory.

    Attributes:
        ts: (T,) save times, s.
        ys: (T, 13) states (docs/model.md layout); rows after a failure are ``inf``.
        result: diffrax ``RESULTS`` of the solve (``successful`` or why not).
        num_steps, num_accepted_steps, num_rejected_steps: step counts of the solve.
    """

    ts: Array
    ys: Array
    result: diffrax.RESULTS
    num_steps: Array
    num_accepted_steps: Array
    num_rejected_steps: Array

    @property
    def ok(self) -> Array:
        """True where the solve succeeded."""
        return self.result == diffrax.RESULTS.successful

    @property
    def status(self) -> str:
        """The solver outcome in words (``"successful"``, ``"max_steps_reached"``, ...)."""
        return result_name(self.result)

    def euler_angles(self) -> Array:
        """(T, 3) 3-2-1 Euler angles ``(psi, theta, phi)``, rad."""
        return euler_angles(self.ys[..., 6:10])

    def tilt(self) -> Array:
        """(T,) angle of the symmetry axis from the vertical, rad."""
        return tilt(self.ys[..., 6:10])


def result_name(result) -> str:
    """Name of a diffrax result (the attribute of ``diffrax.RESULTS`` it equals)."""
    for name in ("successful", "max_steps_reached", "singular", "breakdown",
                 "dt_min_reached", "event_occurred"):
        member = getattr(diffrax.RESULTS, name, None)
        if member is not None and bool(result == member):
            return name
    return "failed"


@functools.singledispatch
def solve_saved(adjoint, config: SolverConfig, ts: Array, y0: Array, args):
    """Solve from ``y0`` at ``ts[0]`` and save at every ``ts``, the rule of ``adjoint``'s
    type. Returns ``(ys, result, (num_steps, num_accepted_steps, num_rejected_steps))`` with
    ``throw=False`` semantics (a failure is the result, rows after it ``inf``)."""
    raise TypeError(f"adjoint: {type(adjoint).__name__} is neither a diffrax adjoint nor "
                    "paradyn_jax.StageJacobianAdjoint")


@solve_saved.register
def _(adjoint: diffrax.AbstractAdjoint, config, ts, y0, args):
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field), config.solver, t0=ts[0], t1=ts[-1], dt0=config.dt0,
        y0=y0, args=args, saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=config.stepsize_controller, max_steps=config.max_steps,
        throw=False, adjoint=adjoint)
    stats = (sol.stats["num_steps"], sol.stats["num_accepted_steps"],
             sol.stats["num_rejected_steps"])
    return sol.ys, sol.result, stats


@solve_saved.register
def _(adjoint: StageJacobianAdjoint, config, ts, y0, args):
    ys, result, stats = integrate_saved(adjoint, config, ts, y0, args)
    # Integer outputs of a custom_vjp carry (zero) tangents; the error check needs none.
    return ys, jax.lax.stop_gradient(result), jax.lax.stop_gradient(stats)


def simulate(system, y0: Array, ts: Array, *, config: SolverConfig | None = None,
             throw: bool = True, rtol: float | None = None, atol: float | None = None,
             **deprecated) -> Solution:
    """Integrate docs/model.md from ``y0`` at ``ts[0]`` and save at every ``ts``.

    Args:
        system: the :class:`paradyn_jax.System` (a pytree; differentiable).
        y0: initial state (13,), docs/model.md section 1 layout.
        ts: (T,) increasing save times, s.
        config: the :class:`paradyn_jax.SolverConfig` (solver, step-size controller,
            ``max_steps``, ``dt0``, adjoint); default
            :data:`paradyn_jax.solver_config.TRAJECTORY` (Tsit5, rtol 1e-8, atol 1e-10).
            With ``adjoint=paradyn_jax.StageJacobianAdjoint()`` reverse-mode gradients cost
            ~2x a forward solve (Tsit5 and Dopri5). ``jax.jvp`` and ``jax.jacfwd`` work with
            every adjoint: a ``custom_vjp`` adjoint's solve switches to
            ``diffrax.ForwardMode()`` for them (docs/forward-mode.md).
        throw: if True a failed solve raises; if False the failure is ``Solution.result``.
        rtol, atol: shorthand for ``config.replace(rtol=..., atol=...)``.
        **deprecated: the loose keywords of the first release (``solver``, ``max_steps``,
            ``dt0``, ``adjoint``, ``pcoeff``, ``icoeff``), folded into ``config`` with a
            ``DeprecationWarning``.

    Returns:
        :class:`Solution`.
    """
    config = _configs.resolve(config, _configs.TRAJECTORY, "simulate", rtol=rtol, atol=atol,
                              **_known_deprecated(deprecated, "simulate"))
    ts = jnp.asarray(ts)
    ys, result, (n, n_acc, n_rej) = _solve(config, ts, jnp.asarray(y0), prepare_system(system))
    if throw:
        too_many = result == diffrax.RESULTS.max_steps_reached
        ys = eqx.error_if(ys, too_many, _max_steps_message(config))
        ys = result.error_if(ys, (result != diffrax.RESULTS.successful) & ~too_many)
    return Solution(ts=ts, ys=ys, result=result, num_steps=n, num_accepted_steps=n_acc,
                    num_rejected_steps=n_rej)


#: Adjoints that differentiate in forward mode themselves: their solve is used as it is.
FORWARD_CAPABLE_ADJOINTS = (diffrax.ForwardMode, diffrax.DirectAdjoint)


def _solve(config: SolverConfig, ts: Array, y0: Array, args):
    """:func:`solve_saved` of the configuration's adjoint, differentiable in both modes: an
    adjoint that cannot take a forward-mode tangent (a ``custom_vjp``) goes through
    :func:`_solve_either_mode`."""
    if isinstance(config.adjoint, FORWARD_CAPABLE_ADJOINTS):
        return solve_saved(config.adjoint, config, ts, y0, args)
    return _solve_either_mode(config, ts, y0, args)


def _is_linearisation_tangent(tangent) -> bool:
    """Whether ``tangent`` is an unknown tangent of JAX's linearisation (the first half of
    ``jax.grad``, ``jax.vjp``, ``jax.jacrev``: a partial-evaluation tracer, to be transposed
    later), rather than a tangent that is pushed forward now (``jax.jvp``, ``jax.jacfwd``:
    an array, or a tracer of ``jax.vmap`` or ``jax.jit``)."""
    from jax.interpreters import partial_eval

    tracer = getattr(partial_eval, "JaxprTracer", None)
    # Without the type (a JAX that moved it), keep the configuration's adjoint: the
    # behaviour of a custom_vjp adjoint alone.
    return tracer is None or isinstance(tangent, tracer)


def _solve_either_mode(config: SolverConfig, ts: Array, y0: Array, args):
    """:func:`solve_saved` of ``config.adjoint`` (a reverse-mode ``custom_vjp`` adjoint) as a
    ``jax.custom_jvp``: its rule differentiates the configuration's solve when JAX
    linearises it for reverse mode, and a ``diffrax.ForwardMode()`` solve when a tangent is
    pushed forward (``jax.jvp``, ``jax.jacfwd``), where the ``custom_vjp`` would fail with
    "can't apply forward-mode autodiff (jvp) to a custom_vjp function". The primal solve
    is the configuration's; a forward-mode derivative's primal is the ForwardMode solve's
    (the same steps through ``diffrax.diffeqsolve``)."""
    dynamic, static = eqx.partition((ts, y0, args), eqx.is_inexact_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)

    def run(adjoint, leaves):
        ts_, y0_, args_ = eqx.combine(jax.tree_util.tree_unflatten(treedef, list(leaves)),
                                      static)
        return solve_saved(adjoint, config, ts_, y0_, args_)

    @jax.custom_jvp
    def solve(*leaves):
        return run(config.adjoint, leaves)

    def solve_jvp(primals, tangents):
        # Only the perturbed inputs are differentiated; the rest are constants of the solve.
        perturbed = [not isinstance(t, jax.custom_derivatives.SymbolicZero) for t in tangents]
        xs = tuple(x for x, p in zip(primals, perturbed) if p)
        dxs = tuple(t for t, p in zip(tangents, perturbed) if p)
        reverse = any(_is_linearisation_tangent(t) for t in dxs)
        adjoint = config.adjoint if reverse else diffrax.ForwardMode()

        def of_perturbed(*xs):
            it = iter(xs)
            return run(adjoint, [next(it) if p else x for x, p in zip(primals, perturbed)])

        return jax.jvp(of_perturbed, xs, dxs)

    solve.defjvp(solve_jvp, symbolic_zeros=True)
    return solve(*leaves)


def _max_steps_message(config: SolverConfig) -> str:
    limit = f"SolverConfig.max_steps={config.max_steps} steps"
    if isinstance(config.adjoint, StageJacobianAdjoint):
        limit += (f" or StageJacobianAdjoint.max_recorded_steps="
                  f"{config.adjoint.max_recorded_steps} accepted steps; raise the one that "
                  "binds")
    return f"simulate: the solve stopped before t1 after {limit}"


def _known_deprecated(kw: dict, where: str) -> dict:
    unknown = sorted(set(kw) - set(_configs.SETTINGS))
    if unknown:
        raise TypeError(f"{where}() got an unexpected keyword argument {unknown[0]!r}")
    return kw
