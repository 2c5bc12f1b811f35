"""Attitude kinematics: quaternion (scalar first, body -> NED), rotation matrix, 3-2-1 Euler
angles and tilt (docs/model.md sections 1 and 4)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from .compiled import one_program


@one_program
def normalize(q_wxyz: Array) -> Array:
    """Unit quaternion ``q / |q|``, shape (4,)."""
    return q_wxyz / jnp.sqrt(jnp.sum(q_wxyz**2, axis=-1, keepdims=True))


def rotation_rows(q_wxyz) -> tuple:
    """``R_EB`` of the normalised quaternion as three rows of three components, each of the
    quaternion components' shape.

    Args:
        q_wxyz: the quaternion components ``(q0, q1, q2, q3)`` on the leading axis: a
            (4, ...) array or a 4-tuple of arrays (one state, or rows of lanes).

    Returns:
        ``((R11, R12, R13), (R21, R22, R23), (R31, R32, R33))`` with ``v_E = R_EB v_B``.
    """
    norm = jnp.sqrt(q_wxyz[0]**2 + q_wxyz[1]**2 + q_wxyz[2]**2 + q_wxyz[3]**2)
    q0, q1, q2, q3 = (q_wxyz[i] / norm for i in range(4))  # as normalize()
    return ((q0**2 + q1**2 - q2**2 - q3**2, 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)),
            (2 * (q1 * q2 + q0 * q3), q0**2 - q1**2 + q2**2 - q3**2, 2 * (q2 * q3 - q0 * q1)),
            (2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), q0**2 - q1**2 - q2**2 + q3**2))


@one_program
def rotation_matrix(q_wxyz: Array) -> Array:
    """``R_EB`` with ``v_E = R_EB v_B``, built from the normalised quaternion
    (:func:`rotation_rows`); ``q_wxyz`` (..., 4) -> (..., 3, 3)."""
    R = rotation_rows(jnp.moveaxis(jnp.asarray(q_wxyz), -1, 0))
    return jnp.stack([jnp.stack(row, axis=-1) for row in R], axis=-2)


def quaternion_rate_rows(q_wxyz, omega_B) -> tuple:
    """The components of ``q_dot = 1/2 Omega(omega) q`` (four rows), from the components of
    ``q_wxyz`` and of the body rates ``omega_B = (p, q, r)`` (rad/s) on their leading axis."""
    p, q, r = omega_B[0], omega_B[1], omega_B[2]
    q0, q1, q2, q3 = q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3]
    return (0.5 * (-p * q1 - q * q2 - r * q3),
            0.5 * (p * q0 + r * q2 - q * q3),
            0.5 * (q * q0 - r * q1 + p * q3),
            0.5 * (r * q0 + q * q1 - p * q2))


def quaternion_rate(q_wxyz: Array, omega_B: Array) -> Array:
    """``q_dot = 1/2 Omega(omega) q`` for body rates ``omega_B = (p, q, r)`` in rad/s, shape
    (4,) (:func:`quaternion_rate_rows`)."""
    return jnp.stack(quaternion_rate_rows(q_wxyz, omega_B))


@one_program
def quaternion_from_euler(psi: Array, theta: Array, phi: Array) -> Array:
    """Quaternion of the 3-2-1 sequence yaw ``psi``, pitch ``theta``, roll ``phi`` (rad)."""
    cy, sy = jnp.cos(psi / 2), jnp.sin(psi / 2)
    cp, sp = jnp.cos(theta / 2), jnp.sin(theta / 2)
    cr, sr = jnp.cos(phi / 2), jnp.sin(phi / 2)
    return jnp.stack([
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    ], axis=-1)


@one_program
def euler_angles(q_wxyz: Array) -> Array:
    """3-2-1 Euler angles ``(psi, theta, phi)`` in rad, shape (..., 3).

    ``theta = asin(clip(2 (q0 q2 - q3 q1), -1, 1))`` (docs/model.md section 1)."""
    q0, q1, q2, q3 = jnp.moveaxis(normalize(q_wxyz), -1, 0)
    psi = jnp.arctan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2**2 + q3**2))
    theta = jnp.arcsin(jnp.clip(2 * (q0 * q2 - q3 * q1), -1.0, 1.0))
    phi = jnp.arctan2(2 * (q0 * q1 + q2 * q3), 1 - 2 * (q1**2 + q2**2))
    return jnp.stack([psi, theta, phi], axis=-1)


@one_program
def pitch(q_wxyz: Array) -> Array:
    """The pitch Euler angle ``theta`` in rad (the paper's Table 1 angle)."""
    q0, q1, q2, q3 = jnp.moveaxis(normalize(q_wxyz), -1, 0)
    return jnp.arcsin(jnp.clip(2 * (q0 * q2 - q3 * q1), -1.0, 1.0))


def _safe_sqrt(x: Array) -> Array:
    """``sqrt(x)`` for ``x >= 0`` with a finite (zero) gradient at 0."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


@one_program
def tilt(q_wxyz: Array) -> Array:
    """Angle of the symmetry axis from the vertical, ``acos(R33)``, rad, shape (...).

    Written as ``2 atan2(sqrt(q1^2 + q2^2), sqrt(q0^2 + q3^2))``: the same angle (for a unit
    quaternion ``R33 = (q0^2 + q3^2) - (q1^2 + q2^2)``), accurate near 0 and with a finite
    gradient in exact vertical descent, where ``acos`` has none. Needs no normalisation."""
    q0, q1, q2, q3 = jnp.moveaxis(q_wxyz, -1, 0)
    return 2.0 * jnp.arctan2(_safe_sqrt(q1**2 + q2**2), _safe_sqrt(q0**2 + q3**2))


def quaternion_multiply(a: Array, b: Array) -> Array:
    """Hamilton product ``a (x) b`` of scalar-first quaternions, shape (4,). With ``a = q_EB``
    and ``b`` a body-frame rotation, ``a (x) b`` rotates by ``b`` first (in body axes)."""
    a0, a1, a2, a3 = a[0], a[1], a[2], a[3]
    b0, b1, b2, b3 = b[0], b[1], b[2], b[3]
    return jnp.stack([a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
                      a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                      a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
                      a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0])


@one_program
def small_rotation(q_ref: Array, half_angles: Array) -> Array:
    """``q_ref (x) (1, e)`` normalised: ``q_ref`` turned by the small body-axis rotation
    whose half-angles (rad) are ``half_angles`` (3,). The attitude error of the linearisation
    and of the fit's initial-state nuisances."""
    dq = jnp.concatenate([jnp.ones((1,), half_angles.dtype), half_angles])
    q = quaternion_multiply(q_ref, dq)
    return q / jnp.sqrt(jnp.sum(q**2))


@one_program
def wrap_angle(x: Array) -> Array:
    """``x`` wrapped to the interval (-pi, pi], rad: the one rule for angle differences (the
    fit's residuals of ``phi``, ``psi``, and its plots)."""
    y = jnp.mod(x + jnp.pi, 2 * jnp.pi) - jnp.pi        # [-pi, pi)
    return jnp.where(y == -jnp.pi, jnp.pi, y)
