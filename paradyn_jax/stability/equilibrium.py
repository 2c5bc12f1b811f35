"""Trim: the steady planar motion of the full model (docs/model.md sections 4-5).

The steady planar motion in the body x-z plane (``v = p = r = 0``, ``phi = psi = 0``) with
``q = 0``: the unknowns are the air-relative velocity of O in body axes ``(u, w)`` and the
pitch ``theta``; the equations are the planar accelerations ``(u_dot, w_dot, q_dot) = 0`` of
:func:`paradyn_jax.vector_field`, so the trim holds for every formulation (``kirchhoff``,
Eqs. 9-10; ``tory_ayres``, Eqs. 11-12; ``none``).

With ``q = 0`` the Kirchhoff velocity terms reduce to the steady Munk moment
``-(A33 - A11) u w`` (Eq. 10, third row), so the pitch equation balances that moment, the
gravity moment ``z_G x F_g`` and the aerodynamic moment of the normal force at ``z_cp``,
while the force equations balance weight, ``C_T`` and ``C_N`` (docs/model.md section 5). A
stable canopy (``C_N'(0) > 0``) trims in vertical descent (``u = 0``, ``w = V_e``,
``theta = 0``); a canopy unstable at ``alpha = 0`` (the flat circular one) trims in a steady
glide near the zero of ``C_N``, moved by the Munk moment when ``A33 != A11``.

The solve is a damped Newton iteration (``lax.while_loop``, Jacobian by ``jax.jacfwd``); its
derivative with respect to the system is the implicit-function-theorem derivative
``dx = -J^-1 dF``, applied by one Newton step through a stopped Jacobian.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..aero import normal_coefficient_over_sin, pchip
from ..compiled import one_program
from ..eom import vector_field
from ..errors import known_now, positive_number
from ..kinematics import rotation_matrix
from ..system import System

_RESIDUAL_INDEX = (0, 2, 4)  # u_dot, w_dot, q_dot


class Trim(NamedTuple):
    """A planar steady state (all entries arrays; a pytree).

    Attributes:
        state: (13,) the docs/model.md state at trim (position 0).
        alpha_deg: total angle of attack of O, deg (0 in vertical descent).
        speed: air-relative speed of O, m/s.
        theta_deg: pitch of the symmetry axis from the vertical, deg.
        glide_angle_deg: angle of the air-relative flight path of O from the vertical, deg
            (0 in vertical descent; a glide drifts horizontally at ``speed sin`` of it).
        converged: whether the Newton residual reached the tolerance.
        residual: max-norm of ``(u_dot, w_dot, q_dot)`` at the solution, m/s^2 and rad/s^2.
        iterations: Newton iterations taken.
    """

    state: Array
    alpha_deg: Array
    speed: Array
    theta_deg: Array
    glide_angle_deg: Array
    converged: Array
    residual: Array
    iterations: Array


def planar_state(u, w, theta) -> Array:
    """The (13,) state of planar motion: body velocity ``(u, 0, w)`` m/s, rates 0, attitude a
    pure pitch ``theta`` (rad) about ``y_B``, position 0."""
    u, w, theta = jnp.asarray(u), jnp.asarray(w), jnp.asarray(theta)
    z = jnp.zeros_like(u)
    return jnp.stack([u, z, w, z, z, z, jnp.cos(theta / 2), z, jnp.sin(theta / 2), z, z, z, z])


def trim_residual(x: Array, system: System) -> Array:
    """``(u_dot, w_dot, q_dot)`` of the full model (docs/model.md section 4) at the planar state
    ``x = (u, w, theta)`` with ``q = 0``; zero at a trim."""
    y = planar_state(x[0], x[1], x[2])
    return vector_field(0.0, y, system)[jnp.array(_RESIDUAL_INDEX)]


def _cn(system: System, alpha_deg):
    return pchip(system.aero_alpha_deg, system.aero_CN, alpha_deg)


def default_alpha_guess_deg(system: System) -> Array:
    """The starting angle of attack of :func:`trim`, deg (jittable): 0 (vertical descent) when
    the canopy is statically stable at ``alpha = 0`` (``C_N'(0) >= 0``), else the first
    upward zero crossing of ``C_N`` in (0, 90] deg (on a 0.25 deg grid)."""
    dtype = jnp.result_type(system.D0, float)
    slope0 = normal_coefficient_over_sin(system.aero_alpha_deg, system.aero_CN,
                                         jnp.zeros((), dtype))
    grid = jnp.linspace(0.25, 90.0, 360, dtype=dtype)
    cn = _cn(system, grid)
    up = (cn[:-1] < 0) & (cn[1:] >= 0)
    i = jnp.argmax(up)
    # linear interpolation of the crossing between the grid points
    a0, a1, c0, c1 = grid[i], grid[i + 1], cn[i], cn[i + 1]
    crossing = a0 - c0 * (a1 - a0) / jnp.where(c1 != c0, c1 - c0, 1.0)
    glide = jnp.where(jnp.any(up), crossing, jnp.zeros_like(crossing))
    return jnp.where(slope0 >= 0, jnp.zeros_like(glide), glide)


def alpha_guess_array(system: System, alpha_guess_deg=None) -> Array:
    """The start of the trim search as a scalar array, deg: NaN for ``None`` (the default
    start of :func:`trim`). Traced rather than static, so one compiled program serves every
    start."""
    value = math.nan if alpha_guess_deg is None else float(alpha_guess_deg)
    return jnp.asarray(value, jnp.result_type(system.D0, float))


def cn_zero_deg(system: System, near_deg) -> Array:
    """The zero of ``C_N(alpha)`` nearest ``near_deg`` within +-20 deg, deg (jittable;
    bisection on a sign change of the PCHIP interpolant; NaN if there is none). The
    aerodynamic trim of a canopy without Munk moment, gravity moment or ``z_cp`` offset."""
    dtype = jnp.result_type(system.D0, float)
    near = jnp.asarray(near_deg, dtype)
    grid = near + jnp.linspace(-20.0, 20.0, 161, dtype=dtype)
    grid = jnp.clip(grid, 1e-6, 180.0)
    cn = _cn(system, grid)
    change = (jnp.sign(cn[:-1]) != jnp.sign(cn[1:])) | (cn[:-1] == 0)
    dist = jnp.where(change, jnp.abs(0.5 * (grid[:-1] + grid[1:]) - near), jnp.inf)
    i = jnp.argmin(dist)
    lo, hi = grid[i], grid[i + 1]

    def body(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        same = jnp.sign(_cn(system, mid)) == jnp.sign(_cn(system, lo))
        return jnp.where(same, mid, lo), jnp.where(same, hi, mid)

    lo, hi = jax.lax.fori_loop(0, 60, body, (lo, hi))
    root = jnp.where(_cn(system, grid[i]) == 0, grid[i], 0.5 * (lo + hi))
    return jnp.where(jnp.any(change), root, jnp.nan)


def _default_tol(dtype) -> float:
    return 1e-10 if jnp.finfo(dtype).eps < 1e-10 else 1e-3


def _newton(system: System, x0: Array, tol, max_iter: int):
    """Damped Newton on :func:`trim_residual` (no derivative is taken through it)."""
    jac = jax.jacfwd(trim_residual)

    def norm(F):
        return jnp.max(jnp.abs(F))

    def cond(carry):
        x, F, k = carry
        return (k < max_iter) & (norm(F) > tol) & jnp.all(jnp.isfinite(x))

    def body(carry):
        x, F, k = carry
        dx = -jnp.linalg.solve(jac(x, system), F)
        # Limit the step: at most 0.1 rad in theta and a quarter of the speed in (u, w).
        speed = jnp.sqrt(x[0] ** 2 + x[1] ** 2)
        limit = jnp.maximum(jnp.maximum(jnp.abs(dx[0]), jnp.abs(dx[1])) / (0.25 * speed),
                            jnp.abs(dx[2]) / 0.1)
        dx = dx / jnp.maximum(1.0, limit)
        x = x + dx
        return x, trim_residual(x, system), k + 1

    F0 = trim_residual(x0, system)
    return jax.lax.while_loop(cond, body, (x0, F0, jnp.zeros((), jnp.int32)))


def trim(system: System, alpha_guess_deg=None, *, tol: float | None = None,
         max_iter: int = 60) -> Trim:
    """The planar steady state of ``system`` (jittable; differentiable with respect to the
    system by the implicit function theorem).

    Unknowns ``(u, w, theta)``, equations ``(u_dot, w_dot, q_dot) = 0`` with ``q = 0`` (the
    planar rows of Eqs. 9-10 or 11-12, with gravity and the aerodynamics of docs/model.md
    section 5).

    Args:
        system: the :class:`paradyn_jax.System`.
        alpha_guess_deg: starting angle of attack, deg; 0 starts from vertical descent.
            ``None`` or NaN (so that one compiled program serves both, see
            :func:`alpha_guess_array`): the default, :func:`default_alpha_guess_deg`
            (vertical descent for a canopy stable at ``alpha = 0``, the upward zero of
            ``C_N`` otherwise). The speed starts at ``sqrt(2 m g / (rho S0 C_T(alpha)))`` and
            ``theta`` at 0.
        tol: max-norm tolerance on the residual (m/s^2, rad/s^2); default 1e-10 in float64,
            1e-3 in float32.
        max_iter: Newton iterations at most.
    """
    dtype = jnp.result_type(system.D0, float)
    if tol is not None and known_now(tol):
        positive_number("trim: tol", tol)
    tol = _default_tol(dtype) if tol is None else tol
    return _trim(system, alpha_guess_deg, tol, max_iter)


@one_program(static_argnames=("max_iter",))
def _trim(system: System, alpha_guess_deg, tol, max_iter: int) -> Trim:
    dtype = jnp.result_type(system.D0, float)
    sg = jax.lax.stop_gradient(system)
    if alpha_guess_deg is None:
        a0 = default_alpha_guess_deg(sg)
    else:
        a0 = jnp.asarray(alpha_guess_deg, dtype)
        a0 = jnp.where(jnp.isnan(a0), default_alpha_guess_deg(sg), a0)
    a0 = jax.lax.stop_gradient(a0)
    CT = jnp.maximum(pchip(sg.aero_alpha_deg, sg.aero_CT, a0), 1e-3)
    V0 = jnp.sqrt(2 * sg.mass * sg.g / (sg.rho * sg.S0 * CT))
    x0 = jnp.stack([V0 * jnp.sin(jnp.radians(a0)), V0 * jnp.cos(jnp.radians(a0)),
                    jnp.zeros_like(V0)])
    x_star, _, iterations = _newton(sg, x0, tol, max_iter)
    x_star = jax.lax.stop_gradient(x_star)
    # Implicit differentiation: x = x* - J^-1 F(x*, system) with J stopped has the value x*
    # (one more Newton step) and the derivative -J^-1 dF/dsystem.
    J = jax.lax.stop_gradient(jax.jacfwd(trim_residual)(x_star, sg))
    x = x_star - jnp.linalg.solve(J, trim_residual(x_star, system))
    residual = jnp.max(jnp.abs(jax.lax.stop_gradient(trim_residual(x, sg))))
    u, w, theta = x[0], x[1], x[2]
    y = planar_state(u, w, theta)
    v_E = rotation_matrix(y[6:10]) @ y[0:3]
    return Trim(state=y, alpha_deg=jnp.degrees(jnp.arctan2(jnp.abs(u), w)),
                speed=jnp.sqrt(u**2 + w**2), theta_deg=jnp.degrees(theta),
                glide_angle_deg=jnp.degrees(jnp.arctan2(jnp.abs(v_E[0]), v_E[2])),
                converged=(residual <= tol) & jnp.all(jnp.isfinite(x)),
                residual=residual, iterations=iterations)
