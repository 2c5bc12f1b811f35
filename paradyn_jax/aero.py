"""Canopy aerodynamics (docs/model.md sections 5-6): the shape-preserving cubic interpolant of the
coefficient tables and the force and moment at the centre of pressure.

The interpolant is Fritsch-Carlson PCHIP with the end-point rule of
``scipy.interpolate.PchipInterpolator``, written in JAX so that the table values are
differentiable. Tables are evaluated in degrees.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from .compiled import one_program
from .lane_math import arctan2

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


class AeroPieces(NamedTuple):
    """Both coefficient tables as cubic pieces on their common angle-of-attack grid, computed
    once per system so that the vector field does no table work beyond one lookup.

    Attributes:
        interior_knots_deg: (K-2,) the knots that separate the pieces, deg.
        pieces: (K-1, 9) per piece: its left knot (deg), then the power coefficients of
            ``C_T`` and of ``C_N`` in ``alpha_deg - left knot`` (constant term first).
        cn_tail: (3,) the linear, quadratic and cubic coefficients of the last ``C_N`` piece
            in powers of ``alpha_deg - 180`` (its constant term is ``C_N(180) = 0``).
    """

    interior_knots_deg: Array
    pieces: Array
    cn_tail: Array


def aero_pieces(alpha_deg_knots: Array, CT_knots: Array, CN_knots: Array) -> AeroPieces:
    """The :class:`AeroPieces` of the PCHIP interpolants of the tables (docs/model.md section 6)."""
    x = alpha_deg_knots
    columns = [x[:-1]]
    for y in (CT_knots, CN_knots):
        d = pchip_slopes(x, y)
        columns += list(_hermite_coefficients(x[:-1], y[:-1], d[:-1], x[1:], y[1:], d[1:]))
    # y, d are now those of C_N: its last piece re-expanded about 180 deg.
    _, b1, b2, b3 = _hermite_coefficients(x[-1], y[-1], d[-1], x[-2], y[-2], d[-2])
    return AeroPieces(interior_knots_deg=x[1:-1], pieces=jnp.stack(columns, axis=-1),
                      cn_tail=jnp.stack([b1, b2, b3]))


@one_program
def system_aero_pieces(system) -> AeroPieces:
    """The :class:`AeroPieces` of a :class:`paradyn_jax.System`'s coefficient tables."""
    return aero_pieces(system.aero_alpha_deg, system.aero_CT, system.aero_CN)


def tabulated_coefficients(aero: AeroPieces, alpha: Array,
                           sin_alpha: Array | None = None) -> tuple[Array, Array]:
    """``(C_T, C_N / sin(alpha))`` at ``alpha`` in [0, pi] (rad), from :func:`aero_pieces`.

    ``sin_alpha``: ``sin(alpha)`` where the caller has it without a sine (the force takes
    ``lateral / speed``, the same number to rounding: a sine is about a tenth of a lane's
    right-hand side on the CPU, where XLA's sine does not vectorise).

    The same functions as :func:`pchip` and :func:`normal_coefficient_over_sin`: on the
    first piece ``C_N = k a (c1 + c2 k a + c3 k^2 a^2)`` (``k = 180/pi``, ``C_N(0) = 0``), so
    the ratio is that bracket times ``k a / sin a``, and the last piece is expanded about
    180 deg in the same way; elsewhere ``sin(alpha)`` is bounded away from zero."""
    alpha_deg = alpha * _DEG
    i = jnp.sum(alpha_deg[..., None] >= aero.interior_knots_deg, axis=-1)
    row = aero.pieces[i]
    s = alpha_deg - row[..., 0]
    CT = row[..., 1] + s * (row[..., 2] + s * (row[..., 3] + s * row[..., 4]))
    CN_bracket = row[..., 6] + s * (row[..., 7] + s * row[..., 8])  # C_N = c0 + s * bracket
    in_head = i == 0
    in_tail = i == aero.pieces.shape[0] - 1
    b1, b2, b3 = aero.cn_tail[0], aero.cn_tail[1], aero.cn_tail[2]
    s_tail = alpha_deg - 180.0
    tail_bracket = -(b1 + s_tail * (b2 + s_tail * b3))
    # Distance (rad) to the nearer end of [0, pi]; u / sin(u) with its series near 0.
    u = jnp.where(in_tail, jnp.pi - alpha, alpha)
    small = u < 1e-3
    sin_a = (jnp.sin(jnp.where(small, 1.0, alpha)) if sin_alpha is None
             else jnp.where(small, 1.0, sin_alpha))
    u_over_sin = jnp.where(small, 1.0 + u**2 / 6.0 + 7.0 * u**4 / 360.0,
                           jnp.where(small, 1.0, u) / sin_a)
    end_ratio = _DEG * jnp.where(in_head, CN_bracket, tail_bracket) * u_over_sin
    middle = ~(in_head | in_tail)
    body = (row[..., 5] + s * CN_bracket) / jnp.where(middle, sin_a, 1.0)
    return CT, jnp.where(middle, body, end_ratio)


def normal_coefficient_over_sin(alpha_deg_knots: Array, CN_knots: Array, alpha: Array) -> Array:
    """``C_N(alpha) / sin(alpha)`` for ``alpha`` in [0, pi] (rad) from the ``C_N`` table alone,
    finite with finite gradients at both ends (:func:`tabulated_coefficients`; its limit at
    0 is ``C_N'(0)``). Validation guarantees ``C_N = 0`` at 0 and 180 deg."""
    pieces = aero_pieces(alpha_deg_knots, CN_knots, CN_knots)
    return tabulated_coefficients(pieces, alpha)[1]


def _safe_sqrt(sq: Array) -> Array:
    """``sqrt(sq)`` of a sum of squares, with a zero gradient (not NaN) at ``sq = 0``: the
    Euclidean norm's safe form."""
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def aerodynamic_rows(p, V_B, omega_B, aero: AeroPieces | None = None) -> tuple:
    """The six components of the aerodynamic force and moment about O, body axes
    ``(F_x, F_y, F_z, M_x, M_y, M_z)``, N and N m (docs/model.md section 5), each of the
    shape of the velocity components (one state, or rows of lanes).

    Args:
        p: the :class:`paradyn_jax.eom.PreparedSystem` (``prepare_system(system)``); on rows
            of lanes, its leaves with the lane shape.
        V_B: air-relative velocity of O, body axes, m/s: its three components on the leading
            axis ((3, ...) array or 3-tuple).
        omega_B: angular velocity, body axes, rad/s, the same way.
        aero: the coefficient pieces (default ``p.aero``; lanes share one table).
    """
    aero = p.aero if aero is None else aero
    z_cp = p.z_cp
    # v_c = V_B + omega x (0, 0, z_cp)
    vc0, vc1, vc2 = V_B[0] + omega_B[1] * z_cp, V_B[1] - omega_B[0] * z_cp, V_B[2]
    lat2 = vc0**2 + vc1**2
    lateral = _safe_sqrt(lat2)
    speed = _safe_sqrt(lat2 + vc2**2)
    alpha = arctan2(lateral, vc2)
    # sin(alpha) = lateral / speed on [0, pi]; at rest alpha = 0 and the ratio is not used.
    sin_alpha = lateral / jnp.where(speed > 0, speed, 1.0)
    CT, CN_over_sin = tabulated_coefficients(aero, alpha, sin_alpha)
    # q S0 (C_N / sin a) v_cx / V_c = 1/2 rho S0 V_c (C_N / sin a) v_cx: no division by V_c.
    F = (-p.half_rho_S0 * (CN_over_sin * speed * vc0),
         -p.half_rho_S0 * (CN_over_sin * speed * vc1), -p.half_rho_S0 * (CT * speed**2))
    # q S0 D0 Cmq D0 / (2 V_c) = 1/4 rho S0 D0^2 Cmq V_c; (0, 0, z_cp) x F.
    damping = p.pitch_damping * speed
    return F + (-z_cp * F[1] + damping * omega_B[0], z_cp * F[0] + damping * omega_B[1],
                jnp.zeros_like(F[2]))


def aerodynamic_force(p, V_B: Array, omega_B: Array) -> Array:
    """Aerodynamic force and moment about O, body axes: ``(F_aero_B, M_aero_B)``, shape (6,),
    N and N m (docs/model.md section 5; :func:`aerodynamic_rows`).

    Args:
        p: the :class:`paradyn_jax.eom.PreparedSystem` (``prepare_system(system)``).
        V_B: air-relative velocity of O, body axes, m/s, shape (3,).
        omega_B: angular velocity, body axes, rad/s, shape (3,).
    """
    return jnp.stack(aerodynamic_rows(p, V_B, omega_B))


@one_program
def descent_speed(system, aero: AeroPieces | None = None) -> Array:
    """Steady vertical descent speed ``V_e = sqrt(2 m g / (rho S0 C_T(0)))``, m/s.

    ``aero``: the system's :func:`aero_pieces`, if already computed (the same ``C_T``)."""
    if aero is None:
        CT0 = pchip(system.aero_alpha_deg, system.aero_CT, jnp.zeros_like(system.D0))
    else:
        CT0 = tabulated_coefficients(aero, jnp.zeros_like(system.D0))[0]
    return jnp.sqrt(2 * system.mass * system.g / (system.rho * system.S0 * CT0))
