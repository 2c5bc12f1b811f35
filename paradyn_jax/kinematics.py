"""Attitude kinematics: quaternion (scalar first, body -> NED), rotation matrix, 3-2-1 Euler
angles and tilt (docs/model.md sections 1 and 4)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def normalize(q_wxyz: Array) -> Array:
    """Unit quaternion ``q / |q|``, shape (4,)."""
    return q_wxyz / jnp.sqrt(jnp.sum(q_wxyz**2, axis=-1, keepdims=True))


def rotation_matrix(q_wxyz: Array) -> Array:
    """``R_EB`` with ``v_E = R_EB v_B``, built from the normalised quaternion; shape (3, 3)."""
    q0, q1, q2, q3 = jnp.moveaxis(normalize(q_wxyz), -1, 0)
    return jnp.stack([
        jnp.stack([q0**2 + q1**2 - q2**2 - q3**2, 2 * (q1 * q2 - q0 * q3),
                   2 * (q1 * q3 + q0 * q2)], axis=-1),
        jnp.stack([2 * (q1 * q2 + q0 * q3), q0**2 - q1**2 + q2**2 - q3**2,
                   2 * (q2 * q3 - q0 * q1)], axis=-1),
        jnp.stack([2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1),
                   q0**2 - q1**2 - q2**2 + q3**2], axis=-1),
    ], axis=-2)


def quaternion_rate(q_wxyz: Array, omega_B: Array) -> Array:
    """``q_dot = 1/2 Omega(omega) q`` for body rates ``omega_B = (p, q, r)`` in rad/s."""
    p, q, r = omega_B[0], omega_B[1], omega_B[2]
    q0, q1, q2, q3 = q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3]
    return 0.5 * jnp.stack([
        -p * q1 - q * q2 - r * q3,
        p * q0 + r * q2 - q * q3,
        q * q0 - r * q1 + p * q3,
        r * q0 + q * q1 - p * q2,
    ])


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


def euler_angles(q_wxyz: Array) -> Array:
    """3-2-1 Euler angles ``(psi, theta, phi)`` in rad, shape (..., 3).

    ``theta = asin(clip(2 (q0 q2 - q3 q1), -1, 1))`` (docs/model.md section 1)."""
    q0, q1, q2, q3 = jnp.moveaxis(normalize(q_wxyz), -1, 0)
    psi = jnp.arctan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2**2 + q3**2))
    theta = jnp.arcsin(jnp.clip(2 * (q0 * q2 - q3 * q1), -1.0, 1.0))
    phi = jnp.arctan2(2 * (q0 * q1 + q2 * q3), 1 - 2 * (q1**2 + q2**2))
    return jnp.stack([psi, theta, phi], axis=-1)


def pitch(q_wxyz: Array) -> Array:
    """The pitch Euler angle ``theta`` in rad (the paper's Table 1 angle)."""
    q0, q1, q2, q3 = jnp.moveaxis(normalize(q_wxyz), -1, 0)
    return jnp.arcsin(jnp.clip(2 * (q0 * q2 - q3 * q1), -1.0, 1.0))


def tilt(q_wxyz: Array) -> Array:
    """Angle of the symmetry axis from the vertical, ``acos(clip(R33, -1, 1))``, rad."""
    q0, q1, q2, q3 = jnp.moveaxis(normalize(q_wxyz), -1, 0)
    return jnp.arccos(jnp.clip(q0**2 - q1**2 - q2**2 + q3**2, -1.0, 1.0))
