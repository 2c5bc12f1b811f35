"""The release state of the large-disturbance assessment (docs/model.md section 9): the
start of every Table 1 run, sweep case and synthetic drop."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from .aero import descent_speed
from .compiled import one_program
from .kinematics import quaternion_from_euler, rotation_matrix


def initial_state(system, theta0_deg=30.0, *, phi0_deg=0.0, psi0_deg=0.0,
                  omega_B=(0.0, 0.0, 0.0), speed=None) -> Array:
    """The release state of docs/model.md section 9, shape (13,).

    Attitude: 3-2-1 Euler angles ``psi0, theta0, phi0`` (deg; the Table 1 start is a pure
    pitch ``theta0`` about ``y_B``). Air-relative velocity of O: vertical (NED down) at
    ``speed`` (default the steady descent speed ``V_e``), expressed in body axes. Body rates
    ``omega_B`` in rad/s. Position 0.
    """
    _check_finite(theta0_deg=theta0_deg, phi0_deg=phi0_deg, psi0_deg=psi0_deg,
                  omega_B=omega_B, speed=speed)
    return _release_state(system, theta0_deg, phi0_deg, psi0_deg, omega_B, speed)


@one_program
def _release_state(system, theta0_deg, phi0_deg, psi0_deg, omega_B, speed) -> Array:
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


def _check_finite(**values) -> None:
    """A :class:`paradyn_jax.ParadynError` naming the first argument with a non-finite
    value; traced values (under ``jax.jit``, ``jax.vmap``) and None are not checked."""
    import numpy as np

    from .errors import ParadynError, known_now

    for name, v in values.items():
        if v is None or not known_now(v):
            continue
        if not np.all(np.isfinite(np.asarray(v, dtype=float))):
            raise ParadynError(f"initial_state: {name} must be finite, got {v!r}")
