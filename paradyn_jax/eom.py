"""Equations of motion (docs/model.md section 4; the paper's Eqs. 1-12).

State ``y`` (13,): ``(u, v, w)`` air-relative velocity of O, body axes, m/s; ``(p, q, r)``
body rates, rad/s; ``(q0, q1, q2, q3)`` attitude quaternion, body -> NED; ``(x_N, y_E, z_D)``
position of O in NED, m.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from .added_mass import added_mass_tensor
from .aero import AeroPieces, aerodynamic_force, system_aero_pieces
from .kinematics import quaternion_rate, rotation_matrix
from .mass import AxisymmetricMass, rigid_body_mass

#: The state components the vector field depends on: ``y[:ENTERING_STATE]`` (velocity,
#: rates, attitude). The position does not enter (uniform air density, docs/model.md section 6),
#: so ``d(dy/dt)/d(position) = 0`` (used by :mod:`paradyn_jax.adjoint`).
ENTERING_STATE = 10


class PreparedSystem(eqx.Module):
    """The constants of the vector field of one system, computed once per solve instead of
    once per call (:func:`prepare_system`); a pytree of differentiable arrays.

    Attributes (SI units, body axes, about O):
        rigid: ``M_B``; added: ``A``; inverse: ``(M_B + A)^-1``, all with the
            :class:`~paradyn_jax.mass.AxisymmetricMass` block pattern.
        weight: ``m g``, N.  z_G: m.  z_cp: m.
        half_rho_S0: ``rho S0 / 2``, kg/m.
        pitch_damping: ``rho S0 D0^2 Cmq / 4``, kg m (times ``V_c omega``: N m).
        wind_ned: (3,) m/s.  aero: :class:`~paradyn_jax.aero.AeroPieces`.
        formulation: as :class:`paradyn_jax.System` (static).
    """

    rigid: AxisymmetricMass
    added: AxisymmetricMass
    inverse: AxisymmetricMass
    weight: Array
    z_G: Array
    z_cp: Array
    half_rho_S0: Array
    pitch_damping: Array
    wind_ned: Array
    aero: AeroPieces
    formulation: str = eqx.field(static=True, default="kirchhoff")


def prepare_system(system, aero: AeroPieces | None = None) -> PreparedSystem:
    """The :class:`PreparedSystem` of a :class:`paradyn_jax.System` (returned unchanged if it
    already is one). Differentiable: gradients flow back to the system's leaves.

    ``aero``: the system's :func:`~paradyn_jax.aero.system_aero_pieces`, if already computed (a
    sweep computes them once for all its cases, whose tables are those of the base)."""
    if isinstance(system, PreparedSystem):
        return system
    M_B = rigid_body_mass(system)
    A = added_mass_tensor(system)
    return PreparedSystem(
        rigid=M_B, added=A, inverse=(M_B + A).inverse(),
        weight=system.mass * system.g, z_G=system.z_G, z_cp=system.z_cp,
        half_rho_S0=0.5 * system.rho * system.S0,
        pitch_damping=0.25 * system.rho * system.S0 * system.D0**2 * system.Cmq,
        wind_ned=system.wind_ned,
        aero=system_aero_pieces(system) if aero is None else aero,
        formulation=system.formulation)


def gravity_force(system, R_EB: Array) -> Array:
    """Weight of the solid masses, body axes, moment about O: ``(F_g, r_G x F_g)``, (6,).

    The weight of the enclosed air is balanced by its buoyancy, so only solid mass counts."""
    p = prepare_system(system)
    F = p.weight * R_EB[2, :]  # m R^T (0, 0, g)
    z_G = p.z_G
    M = jnp.stack([-z_G * F[1], z_G * F[0], jnp.zeros_like(F[2])])  # (0, 0, z_G) x F
    return jnp.concatenate([F, M])


def kirchhoff_terms(M: AxisymmetricMass, nu: Array) -> Array:
    """Velocity terms of Kirchhoff's equations, ``[omega x P_lin ; V x P_lin + omega x P_ang]``
    with ``P = M nu`` (Eqs. 1-4; expanded, the left sides of Eqs. 9-10 without the rates)."""
    P = M.matvec(nu)
    V, omega = nu[:3], nu[3:]
    return jnp.concatenate([jnp.cross(omega, P[:3]),
                            jnp.cross(V, P[:3]) + jnp.cross(omega, P[3:])])


def tory_ayres_fluid_terms(A: AxisymmetricMass, nu: Array) -> Array:
    """Velocity terms of the Tory-Ayres fluid force and moment, Eqs. (11)-(12)."""
    u, v, w, p, q, r = nu
    A11, A33, A55, A66 = A.lateral, A.axial, A.inertia_lateral, A.inertia_axial
    return jnp.stack([
        A11 * (-v * r + w * q),
        A11 * (-w * p + u * r),
        A33 * (-u * q + v * p),
        -A55 * q * r + A66 * q * r,
        A55 * p * r - A66 * p * r,
        jnp.zeros_like(u),
    ])


def generalized_acceleration(system, nu: Array, tau: Array) -> Array:
    """``nu_dot`` from the generalised force ``tau = (F, M)`` (body axes, about O)."""
    p = prepare_system(system)
    if p.formulation == "tory_ayres":
        rhs = tau - kirchhoff_terms(p.rigid, nu) - tory_ayres_fluid_terms(p.added, nu)
    else:  # kirchhoff, or none (A = 0)
        rhs = tau - kirchhoff_terms(p.rigid + p.added, nu)
    return p.inverse.matvec(rhs)


def generalized_force(system, y: Array) -> Array:
    """Total external force and moment about O, body axes, (6,): gravity plus aerodynamics."""
    p = prepare_system(system)
    R_EB = rotation_matrix(y[6:10])
    return gravity_force(p, R_EB) + aerodynamic_force(p, y[0:3], y[3:6])


@jax.jit
def vector_field(t, y: Array, system) -> Array:
    """The state derivative ``dy/dt`` of docs/model.md, shape (13,).

    Args:
        t: time, s (the model is autonomous; present for diffrax's signature).
        y: state (13,), docs/model.md section 1; the quaternion need not be normalised.
        system: a :class:`paradyn_jax.System`, or its :class:`PreparedSystem` (the same
            function; solvers pass the prepared form so that the constants are computed
            once per solve).

    Jitted: inside a traced program (a solver's stages, the lanes of a sweep) every call
    with the same shapes reuses one trace, so the program is traced and lowered once per
    shape instead of once per stage; XLA inlines the calls, so run time is unchanged.
    """
    del t
    p = prepare_system(system)
    nu = y[0:6]
    q_wxyz = y[6:10]
    R_EB = rotation_matrix(q_wxyz)
    tau = gravity_force(p, R_EB) + aerodynamic_force(p, y[0:3], y[3:6])
    nu_dot = generalized_acceleration(p, nu, tau)
    q_dot = quaternion_rate(q_wxyz, y[3:6])
    x_dot = R_EB @ y[0:3] + p.wind_ned
    return jnp.concatenate([nu_dot, q_dot, x_dot])
