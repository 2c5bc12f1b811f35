"""The Kirchhoff added-mass tensor of a rigid body of revolution at O (docs/model.md section 3).

``A11 = mu11 m``, ``A33 = mu33 m``, ``A55 = mu55 m z_s^2``, ``A15 = mu15 m z_s``,
``A66 = mu66 Izz``, with ``A22 = A11``, ``A44 = A55`` and ``A24 = -A15`` (the paper's
Kirchhoff symmetry argument before Eq. 7).
"""

from __future__ import annotations

import jax.numpy as jnp

from .errors import ConfigError
from .mass import AxisymmetricMass


def added_mass_components(mu11, mu33, mu55, mu15, mu66, m, z_store, Izz, formulation):
    """``(A11, A33, A55, A15, A66)`` from the ratios (docs/model.md section 3):
    ``A11 = mu11 m``, ``A33 = mu33 m``, ``A55 = mu55 m z_s^2``, ``A15 = mu15 m z_s``,
    ``A66 = mu66 Izz`` (kg, kg m^2, kg m); all zero for the formulation ``"none"``, ``A15``
    zero for ``"tory_ayres"``. Elementwise on NumPy or JAX arrays."""
    s = 0.0 if formulation == "none" else 1.0
    s15 = 0.0 if formulation in ("none", "tory_ayres") else 1.0
    return (s * mu11 * m, s * mu33 * m, s * mu55 * m * z_store**2, s15 * mu15 * m * z_store,
            s * mu66 * Izz)


def added_mass_tensor(system) -> AxisymmetricMass:
    """``A`` for the system's formulation: the full tensor for ``kirchhoff``, the tensor
    without A15 for ``tory_ayres`` (Eqs. 11-12 have none), zero for ``none``."""
    A11, A33, A55, A15, A66 = added_mass_components(
        system.mu11, system.mu33, system.mu55, system.mu15, system.mu66, system.mass,
        system.z_store, system.Izz, "kirchhoff")
    if system.formulation == "kirchhoff":
        return AxisymmetricMass(A11, A33, A15, A55, A66)
    if system.formulation == "tory_ayres":
        return AxisymmetricMass(A11, A33, jnp.zeros_like(A15), A55, A66)
    if system.formulation == "none":
        zero = jnp.zeros_like(A11)
        return AxisymmetricMass(zero, zero, zero, zero, zero)
    raise ConfigError(f"formulation: must be one of kirchhoff, tory_ayres, none, got "
                      f"{system.formulation!r}")


def shift_origin(A11, A33, A55, A15, d):
    """The tensor at a reference point moved by ``d`` (m, + towards the store) along the axis:
    ``A15' = A15 - d A11``, ``A55' = A55 - 2 d A15 + d^2 A11``; A11 and A33 do not change."""
    return A11, A33, A55 - 2 * d * A15 + d**2 * A11, A15 - d * A11
