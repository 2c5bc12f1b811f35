"""Linearisation about a steady state: the nine dynamic states and their exact Jacobian.

The states are ``x = (u, v, w, p, q, r, phi, theta, psi)`` (:data:`STATE_NAMES`): the
generalised velocity and a three-parameter attitude error ``e`` about body axes,
``q_att = q_trim (x) (1, e/2)`` normalised (:func:`paradyn_jax.kinematics.small_rotation`;
a Gibbs vector ``g = e/2``). Its kinematics are exact,
``e_dot = omega + 1/2 e x omega + 1/4 e (e . omega)``, so ``A = d x_dot / d x`` at ``e = 0``
is exact and free of the quaternion's redundant direction. ``e_y`` is the pitch perturbation
``d theta`` exactly in the plane; ``e_x``, ``e_z`` are small rotations about the body x and z
axes (named ``phi`` and ``psi``; they equal the Euler perturbations in vertical descent).

The position is left out: nothing depends on it (flat earth, uniform wind), so it only adds
neutral integrators. For a planar trim the matrix splits exactly into the longitudinal block
``(u, w, q, theta)`` and the lateral block ``(v, p, r, phi, psi)`` (:func:`blocks`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from ..eom import vector_field
from ..kinematics import small_rotation
from ..system import System

#: Names of the nine dynamic states of :func:`linearize` (body-axis attitude errors last).
STATE_NAMES = ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi")
#: Units of :data:`STATE_NAMES`.
STATE_UNITS = ("m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s", "rad", "rad", "rad")
#: Indices of the longitudinal (x-z plane) block ``(u, w, q, theta)``.
LONGITUDINAL = (0, 2, 4, 7)
#: Indices of the lateral block ``(v, p, r, phi, psi)``.
LATERAL = (1, 3, 5, 6, 8)


def reduced_vector_field(x: Array, q_ref: Array, system: System) -> Array:
    """The nine-state dynamics ``x_dot`` of ``x = (nu, e)`` about the reference attitude
    ``q_ref``: ``nu_dot`` from :func:`paradyn_jax.vector_field` at ``q_ref (x) (1, e/2)`` and
    ``e_dot = omega + 1/2 e x omega + 1/4 e (e . omega)`` (Gibbs-vector kinematics, exact)."""
    nu, e = x[:6], x[6:]
    y = jnp.concatenate([nu, small_rotation(q_ref, 0.5 * e), jnp.zeros((3,), x.dtype)])
    nu_dot = vector_field(0.0, y, system)[:6]
    omega = nu[3:]
    e_dot = omega + 0.5 * jnp.cross(e, omega) + 0.25 * e * jnp.dot(e, omega)
    return jnp.concatenate([nu_dot, e_dot])


def linearize(system: System, state: Array) -> Array:
    """``A = d x_dot / d x`` (9, 9) at a steady ``state`` (13,), in the states
    :data:`STATE_NAMES` (units :data:`STATE_UNITS`); exact (``jax.jacfwd``)."""
    if jnp.shape(state) != (13,):
        from ..errors import ParadynError
        raise ParadynError(f"linearize: state must have shape (13,) (docs/model.md section "
                           f"1, e.g. pj.trim(system).state), got {jnp.shape(state)}")
    x0 = jnp.concatenate([state[:6], jnp.zeros((3,), state.dtype)])
    return jax.jacfwd(reduced_vector_field)(x0, state[6:10], system)


def blocks(A: Array) -> tuple[Array, Array]:
    """The longitudinal (4, 4) and lateral (5, 5) diagonal blocks of :func:`linearize`'s
    ``A`` (:data:`LONGITUDINAL`, :data:`LATERAL`)."""
    lon, lat = jnp.array(LONGITUDINAL), jnp.array(LATERAL)
    return A[lon][:, lon], A[lat][:, lat]
