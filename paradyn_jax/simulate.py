"""Integration of the equations of motion with diffrax (docs/model.md sections 4 and 9)."""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from .adjoint import StageJacobianAdjoint, solve_saved
from .aero import descent_speed
from .eom import prepare_system, vector_field
from .kinematics import euler_angles, quaternion_from_euler, rotation_matrix, tilt

SOLVERS = {"tsit5": diffrax.Tsit5, "dopri5": diffrax.Dopri5, "dopri8": diffrax.Dopri8,
           "heun": diffrax.Heun, "bosh3": diffrax.Bosh3}


def initial_state(system, theta0_deg=30.0, *, phi0_deg=0.0, psi0_deg=0.0,
                  omega_B=(0.0, 0.0, 0.0), speed=None) -> Array:
    """The release state of docs/model.md section 9, shape (13,).

    Attitude: 3-2-1 Euler angles ``psi0, theta0, phi0`` (deg; the Table 1 start is a pure
    pitch ``theta0`` about ``y_B``). Air-relative velocity of O: vertical (NED down) at
    ``speed`` (default the steady descent speed ``V_e``), expressed in body axes. Body rates
    ``omega_B`` in rad/s. Position 0.
    """
    deg = jnp.pi / 180.0
    dtype = jnp.result_type(system.D0, float)
    q = quaternion_from_euler(jnp.asarray(psi0_deg, dtype) * deg,
                              jnp.asarray(theta0_deg, dtype) * deg,
                              jnp.asarray(phi0_deg, dtype) * deg)
    V_e = descent_speed(system) if speed is None else jnp.asarray(speed, dtype)
    R_EB = rotation_matrix(q)
    V_B = R_EB.T @ jnp.stack([jnp.zeros_like(V_e), jnp.zeros_like(V_e), V_e])
    omega = jnp.asarray(omega_B, dtype) * jnp.ones(3, dtype)
    return jnp.concatenate([V_B, omega, q, jnp.zeros(3, dtype)])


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


def make_solver(solver):
    """A diffrax solver from a name in :data:`SOLVERS` or an instance."""
    if isinstance(solver, str):
        try:
            return SOLVERS[solver]()
        except KeyError:
            raise ValueError(f"solver: must be one of {', '.join(SOLVERS)}, "
                             f"got {solver!r}") from None
    return solver


def simulate(system, y0: Array, ts: Array, *, rtol: float = 1e-8, atol: float = 1e-10,
             solver="tsit5", max_steps: int = 100_000, dt0: float | None = None,
             throw: bool = True, adjoint=None, pcoeff: float = 0.0,
             icoeff: float = 1.0) -> Solution:
    """Integrate docs/model.md from ``y0`` at ``ts[0]`` and save at every ``ts``.

    Args:
        system: the :class:`paradyn_jax.System` (a pytree; differentiable).
        y0: initial state (13,).
        ts: (T,) increasing save times, s.
        rtol, atol: tolerances of diffrax's PID step-size controller.
        pcoeff, icoeff: its proportional and integral gains (default: diffrax's I
            controller, ``0, 1``; ``0.4, 0.3`` is a PI controller, fewer rejected steps).
        solver: an explicit Runge-Kutta solver, by name (``"tsit5"``, ``"dopri5"``,
            ``"dopri8"``...) or a diffrax solver instance.
        max_steps: the most steps before the solve stops with ``max_steps_reached``.
        dt0: first step, s (default: chosen by the controller).
        throw: if True a failed solve raises; if False the failure is ``Solution.result``.
        adjoint: how reverse-mode gradients are computed: a diffrax adjoint (default
            ``RecursiveCheckpointAdjoint``), or
            :class:`~paradyn_jax.adjoint.StageJacobianAdjoint` (~2.7x cheaper on a CPU;
            Tsit5 and Dopri5 only; the solve is then this package's loop of the solver's
            step and diffrax's controller rather than ``diffeqsolve``, equal to it to the
            tolerance, and so is the gradient).

    Returns:
        :class:`Solution`.
    """
    ts = jnp.asarray(ts)
    if isinstance(adjoint, StageJacobianAdjoint):
        ys, result, (n, n_acc, n_rej) = solve_saved(
            adjoint, make_solver(solver), ts, jnp.asarray(y0), prepare_system(system),
            rtol=rtol, atol=atol, max_steps=max_steps, dt0=dt0, pcoeff=pcoeff, icoeff=icoeff)
        # Integer outputs of a custom_vjp carry (zero) tangents; the error check needs none.
        result, n, n_acc, n_rej = jax.lax.stop_gradient((result, n, n_acc, n_rej))
        if throw:
            too_many = result == diffrax.RESULTS.max_steps_reached
            ys = eqx.error_if(
                ys, too_many,
                f"simulate: the solve stopped before t1 after max_steps={max_steps} steps or "
                f"StageJacobianAdjoint.max_recorded_steps={adjoint.max_recorded_steps} "
                f"accepted steps; raise the one that binds")
            ys = result.error_if(ys, (result != diffrax.RESULTS.successful) & ~too_many)
        return Solution(ts=ts, ys=ys, result=result, num_steps=n, num_accepted_steps=n_acc,
                        num_rejected_steps=n_rej)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field), make_solver(solver), t0=ts[0], t1=ts[-1], dt0=dt0,
        y0=jnp.asarray(y0), args=prepare_system(system), saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol, pcoeff=pcoeff,
                                                  icoeff=icoeff),
        max_steps=max_steps, throw=throw,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint)
    return Solution(ts=sol.ts, ys=sol.ys, result=sol.result,
                    num_steps=sol.stats["num_steps"],
                    num_accepted_steps=sol.stats["num_accepted_steps"],
                    num_rejected_steps=sol.stats["num_rejected_steps"])
