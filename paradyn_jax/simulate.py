"""Integration of the equations of motion (docs/model.md sections 4 and 9).

:func:`simulate` hands the solve to the configuration's adjoint: every adjoint type has a
``solve_saved`` rule registered with :func:`solve_saved` (diffrax's adjoints: ``diffeqsolve``;
:class:`paradyn_jax.StageJacobianAdjoint`: this package's loop of the same steps with its
discrete adjoint), so ``simulate`` itself never asks which one it has.

Forward mode (``jax.jvp``, ``jax.jacfwd``) works with every adjoint (docs/forward-mode.md).
diffrax's ``RecursiveCheckpointAdjoint`` (the default), ``BacksolveAdjoint`` and
:class:`paradyn_jax.StageJacobianAdjoint` are ``custom_vjp`` rules, which JAX cannot push a
tangent through. :func:`simulate` therefore wraps the solve of such an adjoint in a
``jax.custom_jvp`` (:func:`_solve_either_mode`) whose rule looks at the tangents it is given
(:func:`_tangent_use`): the unknown tangents of a linearisation (``jax.grad``, ``jax.vjp``,
``jax.jacrev``) take the configuration's adjoint; a tangent pushed forward now takes
``diffrax.ForwardMode()``; a tangent traced into a program (a ``jax.jit`` between the
derivative and the solve), which JAX may push forward or transpose, gets the forward-mode
Jacobian applied to it, which serves both.
"""

from __future__ import annotations

import functools

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from . import solver_config as _configs
from .adjoint import StageJacobianAdjoint, integrate_saved
from .compiled import filter_jit, one_program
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
        return _euler_angles_of_states(self.ys)

    def tilt(self) -> Array:
        """(T,) angle of the symmetry axis from the vertical, rad."""
        return _tilt_of_states(self.ys)


@one_program
def _euler_angles_of_states(ys: Array) -> Array:
    return euler_angles(ys[..., 6:10])


@one_program
def _tilt_of_states(ys: Array) -> Array:
    return tilt(ys[..., 6:10])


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
        ts: (T,) non-decreasing save times, s.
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

    Raises:
        ParadynError: before the solve, ``y0`` not of shape (13,) or ``ts`` not 1-D; where
            their values are known (not traced), a non-finite ``y0`` or ``ts``, or ``ts``
            decreasing.
        SolveError: with ``throw``, called on values, a failed solve (the step limit that
            binds named). Inside ``jax.jit`` or another trace a failed solve raises JAX's
            runtime error with the same message instead.
    """
    config = _configs.resolve(config, _configs.TRAJECTORY, "simulate", rtol=rtol, atol=atol,
                              **_known_deprecated(deprecated, "simulate"))
    ts, y0 = jnp.asarray(ts), jnp.asarray(y0)
    _check_inputs(y0, ts)
    from .cache import cacheable_errors
    from .errors import known_now

    if known_now((system, y0, ts)):
        # Called on values: the preparation and the solve run as one program, traced without
        # host callbacks (the inputs are checked above, the result below) so that the
        # persistent compilation cache can keep it, and a failure is told in one line.
        with cacheable_errors():
            ys, result, (n, n_acc, n_rej) = _checked_solve_program(config, ts, y0, system,
                                                                   False)
        if throw:
            _raise_if_failed(result, config)
    else:
        ys, result, (n, n_acc, n_rej) = _checked_solve(config, ts, y0, system, throw)
    return Solution(ts=ts, ys=ys, result=result, num_steps=n, num_accepted_steps=n_acc,
                    num_rejected_steps=n_rej)


def _checked_solve(config: SolverConfig, ts: Array, y0: Array, system, throw: bool):
    """:func:`_solve` of the prepared system, with the failure checks of ``throw``."""
    ys, result, stats = _solve(config, ts, y0, prepare_system(system))
    if throw:
        too_many = result == diffrax.RESULTS.max_steps_reached
        ys = eqx.error_if(ys, too_many, _max_steps_message(config))
        ys = result.error_if(ys, (result != diffrax.RESULTS.successful) & ~too_many)
    return ys, result, stats


#: :func:`_checked_solve` as one program (the configuration and ``throw`` are static).
_checked_solve_program = filter_jit(_checked_solve)


def _raise_if_failed(result, config: SolverConfig) -> None:
    """A :class:`paradyn_jax.errors.SolveError` for a solve that did not reach ``t1``: the
    step limit that binds, or diffrax's outcome."""
    from .errors import SolveError

    name = result_name(result)
    if name == "max_steps_reached":
        raise SolveError(_max_steps_message(config))
    if name != "successful":
        raise SolveError(f"simulate: the solve failed ({name}); try looser tolerances, a "
                         "larger max_steps or throw=False to inspect the trajectory")


#: Adjoints that differentiate in forward mode themselves: their solve is used as it is.
FORWARD_CAPABLE_ADJOINTS = (diffrax.ForwardMode, diffrax.DirectAdjoint)


def _solve(config: SolverConfig, ts: Array, y0: Array, args):
    """:func:`solve_saved` of the configuration's adjoint, differentiable in both modes: an
    adjoint that cannot take a forward-mode tangent (a ``custom_vjp``) goes through
    :func:`_solve_either_mode`."""
    if isinstance(config.adjoint, FORWARD_CAPABLE_ADJOINTS):
        return solve_saved(config.adjoint, config, ts, y0, args)
    return _solve_either_mode(config, ts, y0, args)


#: The three ways :func:`_solve_either_mode` differentiates a solve (:func:`_tangent_use`).
LINEARISATION, FORWARD, JACOBIAN = "linearisation", "forward", "jacobian"


def _tangent_use(tangent) -> str:
    """Which derivative of the solve serves ``tangent``:

    - :data:`LINEARISATION`: an unknown tangent of JAX's linearisation (``jax.grad``,
      ``jax.vjp``, ``jax.jacrev`` traced where the solve is: a partial-evaluation tracer, to
      be transposed later): the configuration's reverse-mode adjoint;
    - :data:`FORWARD`: a tangent pushed forward now (``jax.jvp``, ``jax.jacfwd``: an array,
      or a ``jax.vmap`` tracer of one): a ``diffrax.ForwardMode()`` solve;
    - :data:`JACOBIAN`: a tangent traced into a program (a ``jax.jit`` between the
      derivative and the solve, or around a forward-mode derivative: JAX forms the same
      derivative program for ``jax.jvp`` and for ``jax.grad`` of a jitted function, so it
      may be evaluated or transposed), or a linearisation's tangent under ``jax.vmap``
      (whose batching of the adjoint's linear part JAX cannot evaluate): the Jacobian
      applied to the tangent (:func:`_jacobian_jvp`), which serves both.
    """
    from jax.interpreters import partial_eval

    linearising = getattr(partial_eval, "JaxprTracer", None)
    traced = getattr(partial_eval, "DynamicJaxprTracer", None)
    if linearising is None or traced is None:
        # A JAX that moved the types: keep the configuration's adjoint (what a custom_vjp
        # adjoint alone supports).
        return LINEARISATION
    batched = False
    while hasattr(tangent, "val") and not isinstance(tangent, traced):
        tangent, batched = tangent.val, True       # a vmap tracer: what it batches
    if isinstance(tangent, linearising):
        return JACOBIAN if batched else LINEARISATION
    if isinstance(tangent, traced):
        return JACOBIAN
    return FORWARD


def _pushed_forward(primal) -> bool:
    """Whether ``primal`` carries a forward-mode tangent of an enclosing derivative (a
    ``jax.jvp`` tracer, under ``jax.vmap`` tracers or not): the reverse-mode derivative
    being formed is then itself differentiated in forward mode (``jax.hessian``,
    ``jax.jacfwd(jax.grad(f))``), which the configuration's ``custom_vjp`` cannot take."""
    from jax.interpreters import ad

    jvp_tracer = getattr(ad, "JVPTracer", None)
    while jvp_tracer is not None:
        if isinstance(primal, jvp_tracer):
            return True
        if not hasattr(primal, "val"):
            return False
        primal = primal.val
    return False


def _solve_either_mode(config: SolverConfig, ts: Array, y0: Array, args):
    """:func:`solve_saved` of ``config.adjoint`` (a reverse-mode ``custom_vjp`` adjoint) as a
    ``jax.custom_jvp``, so that the solve takes both forward and reverse derivatives. Its rule
    (see :func:`_tangent_use`) differentiates the configuration's solve when JAX linearises
    it for reverse mode, and a ``diffrax.ForwardMode()`` solve when a tangent is pushed
    forward (``jax.jvp``, ``jax.jacfwd``), where the ``custom_vjp`` would fail with "can't
    apply forward-mode autodiff (jvp) to a custom_vjp function". Where the tangent may be
    either (a ``jax.jit`` inside the derivative) or is a linearisation's under ``jax.vmap``,
    the rule forms the Jacobian of the saved states with respect to the perturbed inputs by
    forward mode and returns it applied to the tangents: plain array algebra, which JAX
    both evaluates and transposes.
    The primal solve is the configuration's; a forward-mode derivative's primal is the
    ForwardMode solve's (the same steps through ``diffrax.diffeqsolve``)."""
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
        uses = {_tangent_use(t) for t in dxs}
        if LINEARISATION in uses and any(_pushed_forward(x) for x in primals):
            uses.add(JACOBIAN)      # a linearisation inside a forward-mode derivative
        use = next(u for u in (JACOBIAN, LINEARISATION, FORWARD) if u in uses)

        def of_perturbed(adjoint):
            def f(*xs):
                it = iter(xs)
                return run(adjoint, [next(it) if p else x for x, p in zip(primals, perturbed)])
            return f

        if use == LINEARISATION:
            return jax.jvp(of_perturbed(config.adjoint), xs, dxs)
        if use == FORWARD:
            return jax.jvp(of_perturbed(diffrax.ForwardMode()), xs, dxs)
        return _jacobian_jvp(of_perturbed(diffrax.ForwardMode()), xs, dxs)

    solve.defjvp(solve_jvp, symbolic_zeros=True)
    return solve(*leaves)


def _jacobian_jvp(solve, xs, dxs):
    """``(outputs, tangents)`` of ``solve(*xs) = (ys, result, stats)`` with the tangent of
    ``ys`` formed as ``sum_k (d ys / d x_k) dx_k``: the Jacobians by ``jax.jacfwd`` (one
    forward-mode solve with as many tangents as the perturbed inputs have elements, whose
    primal is the output), the tangents' contraction plain linear algebra that JAX can both
    evaluate and transpose. The integer outputs get zero tangents."""
    def ys_and_outputs(*xs):
        out = solve(*xs)
        return out[0], out

    jacobians, (ys, result, stats) = jax.jacfwd(
        ys_and_outputs, argnums=tuple(range(len(xs))), has_aux=True)(*xs)
    dys = sum(jnp.tensordot(J, dx, axes=jnp.ndim(dx)) for J, dx in zip(jacobians, dxs))
    zero = lambda a: np.zeros(np.shape(a), jax.dtypes.float0)  # noqa: E731
    return (ys, result, stats), (dys, jax.tree.map(zero, result), jax.tree.map(zero, stats))


def _check_inputs(y0: Array, ts: Array) -> None:
    """Shapes always; values where they are known now (not traced): a finite ``y0`` of shape
    (13,) and finite, non-decreasing save times. A :class:`paradyn_jax.ParadynError` names
    what is wrong (a solve from such input would stop at the step limit and say so)."""
    from .errors import ParadynError, known_now

    if y0.shape != (13,):
        raise ParadynError(f"simulate: y0 must have shape (13,) (docs/model.md section 1), "
                           f"got {y0.shape}")
    if ts.ndim != 1 or ts.shape[0] < 1:
        raise ParadynError(f"simulate: ts must be a 1-D array of save times, got shape "
                           f"{ts.shape}")
    if not known_now((y0, ts)):
        return
    bad = np.flatnonzero(~np.isfinite(np.asarray(y0)))
    if bad.size:
        raise ParadynError(f"simulate: y0 has non-finite entries at indices "
                           f"{bad.tolist()}")
    t = np.asarray(ts)
    if not np.all(np.isfinite(t)):
        raise ParadynError(f"simulate: ts has non-finite entries at indices "
                           f"{np.flatnonzero(~np.isfinite(t)).tolist()}")
    down = np.flatnonzero(np.diff(t) < 0)
    if down.size:
        i = int(down[0])
        raise ParadynError(f"simulate: ts must be non-decreasing, but ts[{i + 1}] = "
                           f"{t[i + 1]:g} < ts[{i}] = {t[i]:g}")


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
