"""Generalised mass matrices with the block pattern of a body of revolution (docs/model.md
sections 2-3).

In ``nu = (u, v, w, p, q, r)`` the matrix couples only ``(u, q)`` and ``(v, p)``; ``w`` and
``r`` stand alone. Products and the inverse use those four 2x2/1x1 blocks directly.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array


class AxisymmetricMass(NamedTuple):
    """A symmetric 6x6 generalised mass with the pattern

    ``M[0,0] = M[1,1] = lateral``, ``M[2,2] = axial``, ``M[3,3] = M[4,4] = inertia_lateral``,
    ``M[5,5] = inertia_axial``, ``M[0,4] = M[4,0] = coupling``, ``M[1,3] = M[3,1] = -coupling``.
    Units: kg, kg m, kg m^2.
    """

    lateral: Array
    axial: Array
    coupling: Array
    inertia_lateral: Array
    inertia_axial: Array

    def __add__(self, other: "AxisymmetricMass") -> "AxisymmetricMass":  # type: ignore[override]
        return AxisymmetricMass(*(a + b for a, b in zip(self, other)))

    def matvec_rows(self, nu) -> tuple:
        """The six components of ``M nu`` from those of ``nu`` on its leading axis (a (6, ...)
        array or a 6-tuple: one state, or rows of lanes with leaves of the lane shape)."""
        u, v, w, p, q, r = (nu[i] for i in range(6))
        m, K, I = self.lateral, self.coupling, self.inertia_lateral
        return (m * u + K * q, m * v - K * p, self.axial * w,
                -K * v + I * p, K * u + I * q, self.inertia_axial * r)

    def matvec(self, nu: Array) -> Array:
        """``M nu``, shape (6,) (:meth:`matvec_rows`)."""
        return jnp.stack(self.matvec_rows(nu))

    def inverse(self) -> "AxisymmetricMass":
        """``M^-1``, which has the same pattern: each 2x2 block ``[[m, K], [K, I]]`` inverts
        to ``[[I, -K], [-K, m]] / (m I - K^2)``."""
        m, K, I = self.lateral, self.coupling, self.inertia_lateral
        det = m * I - K * K
        return AxisymmetricMass(I / det, 1.0 / self.axial, -K / det, m / det,
                                1.0 / self.inertia_axial)

    def dense(self) -> Array:
        """The full 6x6 matrix (for tests and reports)."""
        z = jnp.zeros_like(self.lateral)
        m, a, K, I, J = self
        return jnp.array([[m, z, z, z, K, z], [z, m, z, -K, z, z], [z, z, a, z, z, z],
                          [z, -K, z, I, z, z], [K, z, z, z, I, z], [z, z, z, z, z, J]])


def rigid_body_mass(system) -> AxisymmetricMass:
    """``M_B`` about O (docs/model.md section 2): ``m``, ``K1 = sum m_i z_i``, ``Ixx``, ``Izz``."""
    m = system.mass
    return AxisymmetricMass(m, m, system.K1, system.Ixx, system.Izz)


# -- the positive-definite rule of M_B + A ------------------------------------------------

#: Relative floor of the lateral determinant: below it ``M_B + A`` is taken as singular.
SINGULAR_DETERMINANT = 1e-12


def definiteness_margins(m, K1, Ixx, Izz, A11, A33, A55, A15, A66) -> dict:
    """The quantities that must all be > 0 for ``M_B + A`` (docs/model.md sections 2-3) to be
    positive definite: with the block pattern of a body of revolution, the axial mass, the
    axial inertia and the lateral 2x2 block ``[[m + A11, K1 + A15], [K1 + A15, Ixx + A55]]``.

    Works elementwise on NumPy or JAX arrays (sweeps check every case at once). Returns
    ``{"m + A11": .., "m + A33": .., "Izz + A66": .., "lateral determinant": ..}``, the last
    minus :data:`SINGULAR_DETERMINANT` times ``(m + A11)(Ixx + A55)`` so that > 0 is the rule
    for it too. This is the one rule: the configuration loader, the sweep's case check and the
    fit's parameter bounds use it.
    """
    m_lat, I_lat, K = m + A11, Ixx + A55, K1 + A15
    det = m_lat * I_lat - K * K
    return {"m + A11": m_lat, "m + A33": m + A33, "Izz + A66": Izz + A66,
            "lateral determinant": det - SINGULAR_DETERMINANT * abs(m_lat * I_lat)}

