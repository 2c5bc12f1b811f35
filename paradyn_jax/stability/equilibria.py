"""Every steady descent of a system: vertical, inverted and every glide, both senses, each with
all its small-disturbance modes (docs/model.md sections 4-5; docs/stability-maps.md).

A steady motion has ``omega = 0`` and a constant air-relative velocity; by the symmetry of the
canopy it lies in a vertical plane, so it is a planar trim ``(u, w, theta)`` of
:mod:`.equilibrium`. At ``omega = 0`` the force equations hold exactly when the aerodynamic
force balances the weight:

    q_bar S0 (C_N(alpha), C_T(alpha)) = m g (-sin theta, cos theta)      (body x, z)

which gives, for every total angle of attack ``alpha``, the pitch
``theta(alpha) = atan2(-C_N, C_T)`` and the speed
``V(alpha) = sqrt(2 m g / (rho S0 |(C_N, C_T)|))``. What is left is the pitching moment about
O: the steady Munk moment ``-(A33 - A11) u w`` (Eq. 10, third row), the gravity moment of
``z_G`` and the moment of the normal force at ``z_cp``. Its zeros along ``alpha`` in
``[0, 180]`` deg are all the steady descents: ``alpha = 0`` (vertical descent) and
``alpha = 180`` (inverted descent) always, and a glide at every other zero (the zeros of
``C_N`` when ``A33 = A11`` and ``z_cp = z_G`` moments vanish). Each is refined by the Newton
iteration of :func:`paradyn_jax.stability.trim`; the mirror glide (``u -> -u``,
``theta -> -theta``) has the same modes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..aero import pchip
from ..compiled import filter_jit
from ..system import System, value
from .points import newton_trim
from .equilibrium import Trim, _default_tol, trim_residual
from .modal import modes

#: Angle-of-attack grid of the scan for steady descents, deg (0.25 deg spacing).
SCAN_POINTS = 721


def force_balanced_state(alpha: Array, system: System) -> Array:
    """``(u, w, theta)`` at which gravity balances the aerodynamic force at total angle of
    attack ``alpha`` (rad) with ``omega = 0``: ``theta = atan2(-C_N, C_T)``,
    ``V = sqrt(2 m g / (rho S0 |(C_N, C_T)|))``, ``(u, w) = V (sin alpha, cos alpha)``."""
    a_deg = jnp.degrees(alpha)
    CN = pchip(system.aero_alpha_deg, system.aero_CN, a_deg)
    CT = pchip(system.aero_alpha_deg, system.aero_CT, a_deg)
    theta = jnp.arctan2(-CN, CT)
    V = jnp.sqrt(2 * system.mass * system.g / (system.rho * system.S0 * jnp.hypot(CN, CT)))
    return jnp.stack([V * jnp.sin(alpha), V * jnp.cos(alpha), theta])


def moment_residual(alpha: Array, system: System) -> Array:
    """``q_dot`` (rad/s^2) at the force-balanced state of ``alpha`` (rad): zero exactly at a
    steady descent (its sign is that of the pitching moment about O)."""
    return trim_residual(force_balanced_state(alpha, system), system)[2]


@filter_jit
def _scan(system: System):
    """:func:`moment_residual` and the force-balanced states on the scan grid."""
    dtype = jnp.result_type(system.D0, float)
    alpha = jnp.linspace(0.0, jnp.pi, SCAN_POINTS, dtype=dtype)
    states = jax.vmap(force_balanced_state, (0, None))(alpha, system)
    return alpha, jax.vmap(moment_residual, (0, None))(alpha, system), states


def planar_state_np(x) -> np.ndarray:
    """:func:`paradyn_jax.stability.planar_state` of ``x = (u, w, theta)`` in NumPy (13,)."""
    u, w, theta = (float(v) for v in x)
    return np.array([u, 0.0, w, 0.0, 0.0, 0.0, np.cos(theta / 2), 0.0, np.sin(theta / 2), 0.0,
                     0.0, 0.0, 0.0])


def _trim_of(x: np.ndarray, residual: float, iterations: int, tol: float) -> Trim:
    """The :class:`paradyn_jax.stability.Trim` of a planar trim ``x`` (NumPy values)."""
    u, w, theta = (float(v) for v in x)
    # Earth-frame velocity of a pure pitch theta: (u cos + w sin, 0, -u sin + w cos).
    v_north = u * np.cos(theta) + w * np.sin(theta)
    v_down = -u * np.sin(theta) + w * np.cos(theta)
    return Trim(state=planar_state_np(x), alpha_deg=np.degrees(np.arctan2(abs(u), w)),
                speed=np.hypot(u, w), theta_deg=np.degrees(theta),
                glide_angle_deg=np.degrees(np.arctan2(abs(v_north), v_down)),
                converged=residual <= tol, residual=residual, iterations=iterations)


@filter_jit
def _cn(system: System, alpha_deg):
    return pchip(system.aero_alpha_deg, system.aero_CN, alpha_deg)


def equilibria(system: System, *, both_senses: bool = True) -> list[dict]:
    """Every steady descent of ``system`` with all its modes (not jittable; plain values).

    Args:
        system: the :class:`paradyn_jax.System` (any formulation).
        both_senses: also list the mirror of each glide (``u < 0``, ``theta -> -theta``;
            the same modes).

    Returns:
        A list ordered by angle of attack, one dict per steady descent: ``kind``
        (``"vertical_descent"``, ``"glide"`` or ``"inverted_descent"``), ``sense`` (+1 for
        ``u >= 0``, -1 for the mirror), ``alpha_deg``, ``theta_deg``, ``speed`` (m/s),
        ``glide_angle_deg`` (flight path from the vertical), ``state`` (13,), ``x``
        (``(u, w, theta)``, m/s and rad), ``residual``, ``converged``, ``cn``
        (``C_N`` at the trim: 0 where no moment shifts it), ``A`` (9, 9), ``stable`` (every
        non-neutral mode decays), ``unstable_modes`` (names) and ``modes``
        (:func:`paradyn_jax.stability.modes`: name, plane, eigenvalue, damping ratio,
        period...).
    """
    alpha, g, states = (np.asarray(a, dtype=float) for a in _scan(system))
    # Starts: both ends (the moment vanishes there by symmetry) and, between them, each sign
    # change of the moment, the state interpolated linearly to its zero.
    starts = [states[0]]
    scale = np.max(np.abs(g)) + 1e-300
    for i in range(1, len(alpha) - 2):
        a, b = g[i], g[i + 1]
        if abs(a) <= 1e-13 * scale:
            starts.append(states[i])
        elif np.sign(a) != np.sign(b) and abs(b) > 1e-13 * scale:
            f = a / (a - b)
            starts.append(states[i] + f * (states[i + 1] - states[i]))
    starts.append(states[-1])
    name = "mu11"  # any value: the point program is addressed by name, the value unchanged
    p = float(value(system, name))
    out = []
    for x0 in starts:
        x, d, ok = newton_trim(system, x0, name, p)
        tr = _trim_of(x, float(np.max(np.abs(d.F))), 0, _default_tol(alpha.dtype))
        alpha_deg = float(tr.alpha_deg)
        if any(abs(alpha_deg - e["alpha_deg"]) < 1e-6 for e in out):
            continue
        kind = ("vertical_descent" if alpha_deg < 1e-6 else
                "inverted_descent" if alpha_deg > 180 - 1e-6 else "glide")
        table = modes(system, tr, d.A)
        unstable = [m["name"] for m in table if m["stable"] is False]
        cn = float(_cn(system, jnp.asarray(alpha_deg)))
        entry = {"kind": kind, "sense": 1, "alpha_deg": alpha_deg,
                 "theta_deg": float(tr.theta_deg) + 0.0, "speed": float(tr.speed),
                 "glide_angle_deg": float(tr.glide_angle_deg),
                 "state": tr.state, "x": x,
                 "residual": float(tr.residual), "converged": ok, "cn": cn,
                 "stable": not unstable, "unstable_modes": unstable, "modes": table,
                 "A": d.A}
        out.append(entry)
        if both_senses and kind == "glide":
            mirror = dict(entry, sense=-1, theta_deg=-entry["theta_deg"],
                          x=x * np.array([-1.0, 1.0, -1.0]))
            mirror["state"] = planar_state_np(mirror["x"])
            out.append(mirror)
    return out
