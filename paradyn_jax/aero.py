"""Canopy aerodynamics (MODEL.md sections 5-6): the shape-preserving cubic interpolant of the
coefficient tables and the force and moment at the centre of pressure.

The interpolant is Fritsch-Carlson PCHIP with the end-point rule of
``scipy.interpolate.PchipInterpolator``, written in JAX so that the table values are
differentiable. Tables are evaluated in degrees.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

_DEG = 180.0 / jnp.pi


def _safe_div(a: Array, b: Array) -> Array:
    """``a / b`` where ``b != 0``, else 0; gradients stay finite in both branches."""
    nonzero = b != 0
    return jnp.where(nonzero, a / jnp.where(nonzero, b, 1.0), 0.0)


def _edge_slope(h0, h1, m0, m1):
    """One-sided three-point end slope with scipy's shape-preserving corrections."""
    d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    d = jnp.where(jnp.sign(d) != jnp.sign(m0), 0.0, d)
    too_big = (jnp.sign(m0) != jnp.sign(m1)) & (jnp.abs(d) > 3 * jnp.abs(m0))
    return jnp.where(too_big, 3 * m0, d)


def pchip_slopes(x: Array, y: Array) -> Array:
    """Knot derivatives ``dy/dx`` of the PCHIP interpolant, shape (K,), K >= 3."""
    h = jnp.diff(x)
    m = jnp.diff(y) / h
    sm = jnp.sign(m)
    flat_or_turn = (sm[1:] != sm[:-1]) | (m[1:] == 0) | (m[:-1] == 0)
    w1 = 2 * h[1:] + h[:-1]
    w2 = h[1:] + 2 * h[:-1]
    # Weighted harmonic mean of the neighbouring secants; both are non-zero where used.
    safe_m0 = jnp.where(flat_or_turn, 1.0, m[:-1])
    safe_m1 = jnp.where(flat_or_turn, 1.0, m[1:])
    interior = jnp.where(flat_or_turn, 0.0, (w1 + w2) / (w1 / safe_m0 + w2 / safe_m1))
    first = _edge_slope(h[0], h[1], m[0], m[1])
    last = _edge_slope(h[-1], h[-2], m[-1], m[-2])
    return jnp.concatenate([first[None], interior, last[None]])


def _hermite_coefficients(x0, y0, d0, x1, y1, d1):
    """Coefficients ``c0..c3`` of the cubic Hermite piece in powers of ``(x - x0)``."""
    h = x1 - x0
    s = (y1 - y0) / h
    return y0, d0, (3 * s - 2 * d0 - d1) / h, (d0 + d1 - 2 * s) / h**2


def pchip(x: Array, y: Array, xq: Array, slopes: Array | None = None) -> Array:
    """PCHIP interpolant of the knots ``(x, y)`` evaluated at ``xq`` (the end pieces extend
    beyond the table, as scipy extrapolates). ``slopes``: :func:`pchip_slopes` if known."""
    d = pchip_slopes(x, y) if slopes is None else slopes
    # Piece index by counting interior knots <= xq: for tables of tens of knots this is
    # cheaper to run and to compile than a binary search.
    i = jnp.sum(jnp.asarray(xq)[..., None] >= x[1:-1], axis=-1)
    c0, c1, c2, c3 = _hermite_coefficients(x[i], y[i], d[i], x[i + 1], y[i + 1], d[i + 1])
    s = xq - x[i]
    return c0 + s * (c1 + s * (c2 + s * c3))


def _x_over_sin(x: Array) -> Array:
    """``x / sin x`` for ``x`` in [0, pi/2], smooth through ``x = 0``."""
    small = x < 1e-3
    xs = jnp.where(small, 1.0, x)
    series = 1.0 + x**2 / 6.0 + 7.0 * x**4 / 360.0
    return jnp.where(small, series, xs / jnp.sin(xs))


def normal_coefficient_over_sin(alpha_deg_knots: Array, CN_knots: Array, alpha: Array) -> Array:
    """``C_N(alpha) / sin(alpha)`` for ``alpha`` in [0, pi] (rad), finite with finite
    gradients at both ends of the table.

    Near ``alpha = 0`` the first cubic piece, with ``C_N(0) = 0``, is
    ``k a (c1 + c2 k a + c3 k^2 a^2)`` (``k = 180/pi``), so the ratio is that bracket times
    ``k a / sin a``; its limit at 0 is ``C_N'(0)``. The last piece is expanded about 180 deg in
    the same way. Validation guarantees ``C_N = 0`` at 0 and 180 deg.
    """
    x, y = alpha_deg_knots, CN_knots
    d = pchip_slopes(x, y)
    alpha_deg = alpha * _DEG
    # First piece, in powers of alpha_deg - 0.
    _, a1, a2, a3 = _hermite_coefficients(x[0], y[0], d[0], x[1], y[1], d[1])
    t = alpha_deg - x[0]
    head = _DEG * (a1 + t * (a2 + t * a3)) * _x_over_sin(jnp.minimum(alpha, jnp.pi / 2))
    # Last piece, in powers of alpha_deg - 180 (<= 0); sin(alpha) = sin(pi - alpha).
    _, b1, b2, b3 = _hermite_coefficients(x[-1], y[-1], d[-1], x[-2], y[-2], d[-2])
    s = alpha_deg - x[-1]
    beta = jnp.clip(jnp.pi - alpha, 0.0, jnp.pi / 2)
    tail = -_DEG * (b1 + s * (b2 + s * b3)) * _x_over_sin(beta)
    # Everywhere else sin(alpha) is bounded away from zero.
    in_head = alpha_deg <= x[1]
    in_tail = alpha_deg >= x[-2]
    middle = ~(in_head | in_tail)
    sin_safe = jnp.where(middle, jnp.sin(alpha), 1.0)
    body = pchip(x, y, alpha_deg, d) / sin_safe
    return jnp.where(in_head, head, jnp.where(in_tail, tail, body))


def _safe_norm(v: Array) -> Array:
    """Euclidean norm with a zero gradient (not NaN) at ``v = 0``."""
    sq = jnp.sum(v**2)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def aerodynamic_force(system, V_B: Array, omega_B: Array) -> Array:
    """Aerodynamic force and moment about O, body axes: ``(F_aero_B, M_aero_B)``, shape (6,),
    N and N m (MODEL.md section 5).

    Args:
        V_B: air-relative velocity of O, body axes, m/s, shape (3,).
        omega_B: angular velocity, body axes, rad/s, shape (3,).
    """
    r_cp = jnp.stack([jnp.zeros_like(system.z_cp), jnp.zeros_like(system.z_cp), system.z_cp])
    v_c = V_B + jnp.cross(omega_B, r_cp)
    lateral = _safe_norm(v_c[:2])
    speed = _safe_norm(v_c)
    alpha = jnp.arctan2(lateral, v_c[2])
    CT = pchip(system.aero_alpha_deg, system.aero_CT, alpha * _DEG)
    CN_over_sin = normal_coefficient_over_sin(system.aero_alpha_deg, system.aero_CN, alpha)
    half_rho_S0 = 0.5 * system.rho * system.S0
    # q S0 (C_N / sin a) v_cx / V_c = 1/2 rho S0 V_c (C_N / sin a) v_cx: no division by V_c.
    F = -half_rho_S0 * jnp.stack([CN_over_sin * speed * v_c[0],
                                  CN_over_sin * speed * v_c[1],
                                  CT * speed**2])
    # q S0 D0 Cmq D0 / (2 V_c) = 1/4 rho S0 D0^2 Cmq V_c.
    damping = 0.25 * system.rho * system.S0 * system.D0**2 * system.Cmq * speed
    M = jnp.cross(r_cp, F) + damping * jnp.stack([omega_B[0], omega_B[1],
                                                  jnp.zeros_like(omega_B[2])])
    return jnp.concatenate([F, M])


def descent_speed(system) -> Array:
    """Steady vertical descent speed ``V_e = sqrt(2 m g / (rho S0 C_T(0)))``, m/s."""
    CT0 = pchip(system.aero_alpha_deg, system.aero_CT, jnp.zeros_like(system.D0))
    return jnp.sqrt(2 * system.mass * system.g / (system.rho * system.S0 * CT0))
