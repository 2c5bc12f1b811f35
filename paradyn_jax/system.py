"""The parachute system as an immutable pytree.

Every physical number is a differentiable array leaf; only what changes the program (the
formulation, the body names, the index of the store) is static. Build one with
:func:`paradyn_jax.load_system` or :func:`paradyn_jax.personnel`, which validate; the
constructor itself does not.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
from jax import Array

FORMULATIONS = ("kirchhoff", "tory_ayres", "none")


class System(eqx.Module):
    """A fully deployed parachute: bodies on the symmetry axis, canopy aerodynamics, added-mass
    ratios and environment (docs/model.md sections 2-5, 8).

    Attributes (SI units; body axes with origin O at the canopy reference point, ``z`` positive
    from the canopy towards the store):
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
        rho: kg/m^3, air density.  g: m/s^2, gravity.  wind_ned: (3,) m/s, steady wind, NED.
        formulation: ``"kirchhoff"``, ``"tory_ayres"`` or ``"none"`` (static).
        body_names: names of the bodies (static); ``store_index`` is the one named ``store``.
        aero_name: the preset name, or ``None`` for a user table (static).
        name: free text (static).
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
    aero_name: str | None = eqx.field(static=True, default=None)
    name: str = eqx.field(static=True, default="")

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


def without_labels(system: System) -> System:
    """``system`` with its free-text static fields (``name``, ``aero_name``) cleared, so that
    jitted functions compile once for all systems of the same structure."""
    if system.name == "" and system.aero_name is None:
        return system
    return dataclasses.replace(system, name="", aero_name=None)


def replace(system: System, **values) -> System:
    """A copy of ``system`` with numeric values replaced (differentiable, jit- and vmap-safe).

    Names: ``mu11 mu33 mu55 mu15 mu66 D0 Cmq z_cp rho g wind_ned``, and per body
    ``<body>_mass``, ``<body>_z``, ``<body>_Ixx``, ``<body>_Izz`` (e.g. ``store_mass``).
    """
    for key, value in values.items():
        if key in _SCALAR_FIELDS:
            old = getattr(system, key)
            system = eqx.tree_at(lambda s, k=key: getattr(s, k), system,
                                 jnp.asarray(value, dtype=jnp.result_type(old, value)))
            continue
        body, _, quantity = key.rpartition("_")
        if quantity in ("mass", "z", "Ixx", "Izz") and body in system.body_names:
            i = system.body_names.index(body)
            field = f"body_{quantity}"
            arr = getattr(system, field)
            arr = arr.astype(jnp.result_type(arr, value)).at[i].set(value)
            system = eqx.tree_at(lambda s, f=field: getattr(s, f), system, arr)
            continue
        raise ValueError(f"replace: unknown system value {key!r}; known: "
                         f"{', '.join(replaceable_names(system))}")
    return system


_SCALAR_FIELDS = ("mu11", "mu33", "mu55", "mu15", "mu66", "D0", "Cmq", "z_cp", "rho", "g",
                  "wind_ned")


def replaceable_names(system: System) -> list[str]:
    """The names :func:`replace` accepts for ``system``."""
    names = list(_SCALAR_FIELDS)
    for b in system.body_names:
        names += [f"{b}_mass", f"{b}_z", f"{b}_Ixx", f"{b}_Izz"]
    return names
