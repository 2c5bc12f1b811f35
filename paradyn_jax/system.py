"""The parachute system as an immutable pytree.

Every physical number is a differentiable array leaf; only what changes the program (the
formulation, the body names, the index of the store) is static. Free-text labels (a
configuration's ``name``, the preset name of its aerodynamic table) are not part of the
system: two systems with the same numbers are the same program, whatever they are called. Build one with
:func:`paradyn_jax.load_system` or :func:`paradyn_jax.personnel`, which validate; the
constructor itself does not.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jax import Array

from .errors import ParadynError

FORMULATIONS = ("kirchhoff", "tory_ayres", "none")


class System(eqx.Module):
    """A fully deployed parachute: bodies on the symmetry axis, canopy aerodynamics, added-mass
    ratios and environment (docs/model.md sections 2-5, 8).

    SI units; body axes with origin O at the canopy reference point, ``z`` positive from the
    canopy towards the store.

    Attributes:
        body_mass: (n,) kg.
        body_z: (n,) m, axial position of each body's mass centre from O.
        body_Ixx: (n,) kg m^2, lateral moment of inertia about the body's own mass centre.
        body_Izz: (n,) kg m^2, axial moment of inertia.
        D0: m, nominal canopy diameter; reference area ``S0 = pi D0^2 / 4``.
        Cmq: pitch-damping coefficient (the paper's ``l_p``; negative damps).
        z_cp: m, axial position of the centre of pressure from O.
        aero_alpha_deg: (K,) angle-of-attack knots, degrees, strictly increasing over [0, 180].
        aero_CT, aero_CN: (K,) tangential and normal force coefficients at the knots.
        mu11, mu33, mu55, mu15, mu66: added-mass ratios (docs/model.md section 3).
        rho: kg/m^3, air density.
        g: m/s^2, gravity.
        wind_ned: (3,) m/s, steady wind, NED.
        formulation: ``"kirchhoff"``, ``"tory_ayres"`` or ``"none"`` (static).
        body_names: names of the bodies (static); ``store_index`` is the one named ``store``.
    """

    body_mass: Array
    body_z: Array
    body_Ixx: Array
    body_Izz: Array
    D0: Array
    Cmq: Array
    z_cp: Array
    aero_alpha_deg: Array
    aero_CT: Array
    aero_CN: Array
    mu11: Array
    mu33: Array
    mu55: Array
    mu15: Array
    mu66: Array
    rho: Array
    g: Array
    wind_ned: Array
    formulation: str = eqx.field(static=True, default="kirchhoff")
    body_names: tuple = eqx.field(static=True, default=())
    store_index: int = eqx.field(static=True, default=-1)

    # -- derived mass properties (docs/model.md section 2) ---------------------------------------
    @property
    def mass(self) -> Array:
        """Total solid mass ``m``, kg."""
        return jnp.sum(self.body_mass)

    @property
    def K1(self) -> Array:
        """First mass moment ``K1 = sum m_i z_i`` about O, kg m."""
        return jnp.sum(self.body_mass * self.body_z)

    @property
    def z_G(self) -> Array:
        """Axial position of the solid mass centre from O, m."""
        return self.K1 / self.mass

    @property
    def Ixx(self) -> Array:
        """Lateral moment of inertia about O, ``sum(Ixx_i + m_i z_i^2)``, kg m^2."""
        return jnp.sum(self.body_Ixx + self.body_mass * self.body_z**2)

    @property
    def Izz(self) -> Array:
        """Axial moment of inertia, kg m^2."""
        return jnp.sum(self.body_Izz)

    @property
    def z_store(self) -> Array:
        """Reference length ``z_s``: the axial position of the store, m."""
        return self.body_z[self.store_index]

    @property
    def S0(self) -> Array:
        """Reference area ``pi D0^2 / 4``, m^2."""
        return jnp.pi * self.D0**2 / 4.0


def replace(system: System, **values) -> System:
    """A copy of ``system`` with numeric values replaced (differentiable, jit- and vmap-safe).

    Names: ``mu11 mu33 mu55 mu15 mu66 D0 Cmq z_cp rho g wind_ned``, and per body
    ``<body>_mass``, ``<body>_z``, ``<body>_Ixx``, ``<body>_Izz`` (e.g. ``store_mass``).
    """
    for key, new in values.items():
        if key in _SCALAR_FIELDS:
            old = getattr(system, key)
            system = eqx.tree_at(lambda s, k=key: getattr(s, k), system,
                                 jnp.asarray(new, dtype=jnp.result_type(old, new)))
            continue
        body, _, quantity = key.rpartition("_")
        if quantity in BODY_QUANTITIES and body in system.body_names:
            i = system.body_names.index(body)
            field = f"body_{quantity}"
            arr = getattr(system, field)
            arr = arr.astype(jnp.result_type(arr, new)).at[i].set(new)
            system = eqx.tree_at(lambda s, f=field: getattr(s, f), system, arr)
            continue
        raise ParadynError(f"replace: unknown system value {key!r}; known: "
                           f"{', '.join(replaceable_names(system))}")
    return system


def value(system: System, name: str) -> Array:
    """The current value of a :func:`replace` name (``mu11``, ``Cmq``, ``store_mass``...):
    a scalar array, or (3,) for ``wind_ned``. Differentiable; the inverse of :func:`replace`."""
    if name in _SCALAR_FIELDS:
        return getattr(system, name)
    body, _, quantity = name.rpartition("_")
    if quantity in BODY_QUANTITIES and body in system.body_names:
        return getattr(system, f"body_{quantity}")[system.body_names.index(body)]
    raise ParadynError(f"unknown system value {name!r}; known: "
                       f"{', '.join(replaceable_names(system))}")


#: Scalar (and, for the wind, vector) fields that :func:`replace` and :func:`value` name.
_SCALAR_FIELDS = ("mu11", "mu33", "mu55", "mu15", "mu66", "D0", "Cmq", "z_cp", "rho", "g",
                  "wind_ned")
#: Per-body quantities, named ``<body>_<quantity>``.
BODY_QUANTITIES = ("mass", "z", "Ixx", "Izz")


def replaceable_names(system: System) -> list[str]:
    """The names :func:`replace` and :func:`value` accept for ``system``."""
    return list(_SCALAR_FIELDS) + [f"{b}_{q}" for b in system.body_names
                                   for q in BODY_QUANTITIES]


def scalar_names(system: System) -> list[str]:
    """The scalar names of :func:`replaceable_names` (all but the wind vector)."""
    return [n for n in replaceable_names(system) if n != "wind_ned"]
