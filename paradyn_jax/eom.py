"""Equations of motion (docs/model.md section 4; the paper's Eqs. 1-12).

State ``y`` (13,): ``(u, v, w)`` air-relative velocity of O, body axes, m/s; ``(p, q, r)``
body rates, rad/s; ``(q0, q1, q2, q3)`` attitude quaternion, body -> NED; ``(x_N, y_E, z_D)``
position of O in NED, m.

The model is written once, component by component: every term (``*_rows``) takes and returns
tuples of components whose leading index is the component, each of any shape, so the same
arithmetic serves one state (scalar components, :func:`vector_field`) and rows of lanes
((13, L), :func:`vector_field_rows`, the sweep engine), where every operation is elementwise
across contiguous lanes (no 3x3 product, stack or cross product per lane). The array
functions (:func:`gravity_force`, :func:`kirchhoff_terms`, ...) stack those components.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jax import Array

from .added_mass import added_mass_tensor
from .aero import AeroPieces, aerodynamic_rows, system_aero_pieces
from .compiled import jit, one_program
from .kinematics import quaternion_rate_rows, rotation_rows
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
    # The pieces on their own (one program where called on values), so that a system
    # prepared with and without them given is the same to the last bit.
    return _prepared(system, system_aero_pieces(system) if aero is None else aero)


@one_program
def _prepared(system, aero: AeroPieces) -> PreparedSystem:
    M_B = rigid_body_mass(system)
    A = added_mass_tensor(system)
    return PreparedSystem(
        rigid=M_B, added=A, inverse=(M_B + A).inverse(),
        weight=system.mass * system.g, z_G=system.z_G, z_cp=system.z_cp,
        half_rho_S0=0.5 * system.rho * system.S0,
        pitch_damping=0.25 * system.rho * system.S0 * system.D0**2 * system.Cmq,
        wind_ned=system.wind_ned,
        aero=aero,
        formulation=system.formulation)


def _cross(a, b) -> tuple:
    """``a x b`` of two component triples."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def gravity_rows(p: PreparedSystem, R_EB) -> tuple:
    """The six components of the weight of the solid masses, body axes, moment about O,
    ``(F_g, r_G x F_g)`` (the enclosed air's weight is balanced by its buoyancy).

    Args:
        p: the :class:`PreparedSystem` (leaves of the components' shape on rows of lanes).
        R_EB: ``R_EB`` by rows (:func:`~paradyn_jax.kinematics.rotation_rows`, or a (3, 3)
            array); only its third row enters.
    """
    F = tuple(p.weight * R_EB[2][j] for j in range(3))  # m R^T (0, 0, g)
    return F + (-p.z_G * F[1], p.z_G * F[0], jnp.zeros_like(F[2]))  # (0, 0, z_G) x F


def gravity_force(system, R_EB: Array) -> Array:
    """Weight of the solid masses, body axes, moment about O: ``(F_g, r_G x F_g)``, (6,)
    (:func:`gravity_rows`). The weight of the enclosed air is balanced by its buoyancy, so
    only solid mass counts."""
    return jnp.stack(gravity_rows(prepare_system(system), R_EB))


def kirchhoff_rows(M: AxisymmetricMass, nu) -> tuple:
    """The six velocity terms of Kirchhoff's equations, ``[omega x P_lin ; V x P_lin +
    omega x P_ang]`` with ``P = M nu`` (Eqs. 1-4; expanded, the left sides of Eqs. 9-10
    without the rates), from the components of ``nu = (V, omega)``."""
    P = M.matvec_rows(nu)
    V, omega = (nu[0], nu[1], nu[2]), (nu[3], nu[4], nu[5])
    a = _cross(omega, P[:3])
    b, c = _cross(V, P[:3]), _cross(omega, P[3:])
    return a + tuple(bi + ci for bi, ci in zip(b, c))


def kirchhoff_terms(M: AxisymmetricMass, nu: Array) -> Array:
    """Velocity terms of Kirchhoff's equations, ``[omega x P_lin ; V x P_lin + omega x P_ang]``
    with ``P = M nu`` (Eqs. 1-4; expanded, the left sides of Eqs. 9-10 without the rates),
    shape (6,) (:func:`kirchhoff_rows`)."""
    return jnp.stack(kirchhoff_rows(M, nu))


def tory_ayres_fluid_rows(A: AxisymmetricMass, nu) -> tuple:
    """The six velocity terms of the Tory-Ayres fluid force and moment, Eqs. (11)-(12), from
    the components of ``nu``."""
    u, v, w, p, q, r = (nu[i] for i in range(6))
    A11, A33, A55, A66 = A.lateral, A.axial, A.inertia_lateral, A.inertia_axial
    return (A11 * (-v * r + w * q), A11 * (-w * p + u * r), A33 * (-u * q + v * p),
            -A55 * q * r + A66 * q * r, A55 * p * r - A66 * p * r, jnp.zeros_like(u))


def tory_ayres_fluid_terms(A: AxisymmetricMass, nu: Array) -> Array:
    """Velocity terms of the Tory-Ayres fluid force and moment, Eqs. (11)-(12), shape (6,)
    (:func:`tory_ayres_fluid_rows`)."""
    return jnp.stack(tory_ayres_fluid_rows(A, nu))


def generalized_acceleration_rows(p: PreparedSystem, nu, tau) -> tuple:
    """The six components of ``nu_dot = (M_B + A)^-1 (tau - velocity terms)`` from those of
    ``nu`` and of the generalised force ``tau = (F, M)`` (body axes, about O): Eqs. 9-10 for
    ``kirchhoff`` (and ``none``, A = 0), Eqs. 11-12 for ``tory_ayres``."""
    if p.formulation == "tory_ayres":
        rhs = tuple(ti - ki - fi for ti, ki, fi in zip(
            tau, kirchhoff_rows(p.rigid, nu), tory_ayres_fluid_rows(p.added, nu)))
    else:  # kirchhoff, or none (A = 0)
        rhs = tuple(ti - ki for ti, ki in zip(tau, kirchhoff_rows(p.rigid + p.added, nu)))
    return p.inverse.matvec_rows(rhs)


def generalized_acceleration(system, nu: Array, tau: Array) -> Array:
    """``nu_dot`` (6,) from the generalised force ``tau = (F, M)`` (body axes, about O)
    (:func:`generalized_acceleration_rows`)."""
    return jnp.stack(generalized_acceleration_rows(prepare_system(system), nu, tau))


def generalized_force_rows(p: PreparedSystem, y, R_EB, aero: AeroPieces | None = None) -> tuple:
    """The six components of the total external force and moment about O, body axes:
    gravity (:func:`gravity_rows`) plus aerodynamics
    (:func:`~paradyn_jax.aero.aerodynamic_rows`), from the state's components ``y`` and
    ``R_EB`` by rows."""
    g = gravity_rows(p, R_EB)
    a = aerodynamic_rows(p, (y[0], y[1], y[2]), (y[3], y[4], y[5]), aero)
    return tuple(gi + ai for gi, ai in zip(g, a))


def generalized_force(system, y: Array) -> Array:
    """Total external force and moment about O, body axes, (6,): gravity plus aerodynamics
    (:func:`generalized_force_rows`)."""
    p = prepare_system(system)
    return jnp.stack(generalized_force_rows(p, y, rotation_rows(y[6:10])))


def vector_field_rows(y, p: PreparedSystem, aero: AeroPieces | None = None) -> Array:
    """The state derivative of docs/model.md section 4 (Eqs. 1-12) on the components of the
    state: ``y`` (13, ...) -> ``dy/dt`` (13, ...), any trailing shape (``()`` for one state,
    ``(L,)`` for rows of lanes).

    Args:
        y: the state's 13 components on the leading axis (docs/model.md section 1); the
            quaternion need not be normalised.
        p: the :class:`PreparedSystem`; on rows of lanes every leaf with the lanes' shape
            (``wind_ned`` (L, 3)).
        aero: the :class:`~paradyn_jax.aero.AeroPieces` (default ``p.aero``; lanes share one
            table and pass it here, their ``p.aero`` being None).
    """
    q_wxyz = (y[6], y[7], y[8], y[9])
    V, omega = (y[0], y[1], y[2]), (y[3], y[4], y[5])
    R = rotation_rows(q_wxyz)
    tau = generalized_force_rows(p, y, R, aero)
    nu_dot = generalized_acceleration_rows(p, V + omega, tau)
    q_dot = quaternion_rate_rows(q_wxyz, omega)
    x_dot = tuple(R[i][0] * V[0] + R[i][1] * V[1] + R[i][2] * V[2] + p.wind_ned[..., i]
                  for i in range(3))
    return jnp.stack(nu_dot + q_dot + x_dot)


@jit
def vector_field(t, y: Array, system) -> Array:
    """The state derivative ``dy/dt`` of docs/model.md, shape (13,) (:func:`vector_field_rows`
    of one state).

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
    if jnp.shape(y) != (13,):    # a shape, known while tracing: checked once per shape
        from .errors import ParadynError
        raise ParadynError(f"vector_field: y must have shape (13,) (docs/model.md section "
                           f"1), got {jnp.shape(y)}; use jax.vmap for many states")
    return vector_field_rows(y, prepare_system(system))
