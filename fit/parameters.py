"""The numbers a fit adjusts and the internal coordinates the optimiser sees.

Everything the optimiser sees lives in *internal* coordinates, which map smoothly onto the
admissible set (see :class:`ParameterSpec`):

- added-mass ratios ``mu11 mu33 mu55 mu66`` and positive body numbers: ``mu = exp(x)`` (> 0);
- the scale factors of the aerodynamic table, ``CN_scale`` and ``CT_scale``
  (:data:`TABLE_SCALES`): ``scale = exp(x)`` (nominal 1), multiplying the ``C_N`` or ``C_T``
  column of the drop's own table (``system.aero_CN`` / ``system.aero_CT``, replaced with
  ``eqx.tree_at``). The Fritsch-Carlson interpolant is homogeneous in the knot values, so the
  scaled table interpolates to ``scale * C(alpha)`` exactly: ``CN_scale`` scales the
  normal-force slope, ``CT_scale`` the drag (and the descent speed as ``1/sqrt``);
- ``mu15``: ``K1 + A15 = c tanh(x)``, ``c`` the bound of the one positive-definite rule of
  ``M_B + A`` (:func:`paradyn_jax.mass.definiteness_margins`): the lateral determinant
  ``(m + A11)(Ixx + A55) - (K1 + A15)^2`` stays above its floor whatever ``x`` (the other
  blocks are positive with the ratios);
- everything else (``Cmq``, ``z_cp``, body ``z``): the value itself.

Per drop the 22 nuisance entries (:data:`NUISANCE_NAMES`) are: a rotation ``delta`` (3, rad,
**NED axes**) of the initial attitude from a reference quaternion ``q_ref``: a tilt about the
horizontal axes N, E by ``(delta_N, delta_E)``, then a turn by ``delta_D`` about the vertical,
``q0 = yaw(delta_D) (x) tilt(delta_N, delta_E) (x) q_ref`` (:func:`earth_rotation`). The
yaw goes last so that ``delta_D`` is exactly a rotation of the whole drop about the vertical,
whatever the tilt: a symmetry of the motion relative to the air, whose column of the
Jacobian carries only what the GPS sees. It is kept apart from the tilt, whose sensitivity
grows with an unstable lateral mode (a flat circular canopy, unstable at alpha = 0: over
40 s the tilt columns grow to 1e7 times the yaw's, and a yaw change in body axes, or a sum of
rotation vectors, moves the tilt at second order, which the growth amplifies); the
initial body rates (p, q, r) (3, rad/s); the initial air-relative velocity of O in body axes
(u, v, w) (3, m/s); the initial position of O, NED (3, m); the steady wind, NED (3, m/s); the
constant bias of the rate gyro (3, rad/s, body axes) and of the accelerometer (3, m/s^2, body
axes), added to the model's ``gyro`` and ``accel``; and the time offset of the inertial unit
(1, s: its samples stamped ``t`` measure the motion at ``t - time_offset`` of the GPS clock,
which is the model's). Which of them are free depends on what the file says and what it
measures (:func:`fit.prepare.prepare_drop`).

The entries split in two (:data:`DYNAMIC`): the attitude, rates and velocity set the
simulated motion; the position, wind, biases and time offset only enter the predicted signals
(in a steady uniform wind the motion relative to the air does not depend on the wind), so the
residuals differentiate the simulation with respect to the first kind only
(:mod:`fit.residuals`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from .errors import FitError

#: Names of the per-drop nuisance entries, in their order in a drop's nuisance vector.
NUISANCE_NAMES = ("att_n", "att_e", "att_d", "p0", "q0", "r0", "u0", "v0", "w0",
                  "x0", "y0", "z0", "wind_n", "wind_e", "wind_d",
                  "gyro_bias_x", "gyro_bias_y", "gyro_bias_z",
                  "accel_bias_x", "accel_bias_y", "accel_bias_z", "time_offset")
NUISANCE_SIZE = len(NUISANCE_NAMES)
ATT, RATES, VEL, POS, WIND = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12),
                              slice(12, 15))
GYRO_BIAS, ACCEL_BIAS, TIME_OFFSET = slice(15, 18), slice(18, 21), slice(21, 22)
#: The nuisance entries the simulated motion depends on (attitude, rates, velocity); the
#: others only enter the predicted signals.
DYNAMIC = slice(0, 9)
#: Units of each nuisance entry, for reports.
NUISANCE_UNITS = ("rad",) * 3 + ("rad/s",) * 3 + ("m/s",) * 3 + ("m",) * 3 + ("m/s",) * 3 \
    + ("rad/s",) * 3 + ("m/s^2",) * 3 + ("s",)

#: The aerodynamic-table scale factors: name -> the System field it multiplies.
TABLE_SCALES = {"CN_scale": "aero_CN", "CT_scale": "aero_CT"}

_LOG_NAMES = {"mu11", "mu33", "mu55", "mu66", "D0", "rho", "g"}
#: Scale of an identity-coordinate parameter for the identifiability measure: a standard
#: deviation above ``max(|value|, floor)`` means the data do not determine it.
_SCALE_FLOOR = {"Cmq": 0.01, "z_cp": 0.1}
#: How far inside the positive-definite bound ``mu15`` stays (relative), so that the
#: determinant never reaches its floor in floating point (``tanh`` rounds to 1 for x > 19).
_MU15_INSIDE = 1e-9


@dataclass(frozen=True)
class ParameterSpec:
    """How one shared physical parameter maps to its internal coordinate.

    Attributes:
        name: the :func:`paradyn_jax.replace` name (``mu11``, ``Cmq``, ``store_mass``...).
        kind: ``"log"`` (value = exp(x), > 0), ``"identity"`` (value = x), ``"scale"``
            (a table scale factor of :data:`TABLE_SCALES`, value = exp(x), nominal 1) or
            ``"mu15"`` (bounded so that ``M_B + A`` stays positive definite).
    """

    name: str
    kind: str

    @staticmethod
    def of(name: str, system) -> "ParameterSpec":
        """The spec of ``name`` for ``system``.

        Raises:
            FitError: ``name`` is neither a :func:`paradyn_jax.replace` name nor a table
                scale, is the wind (a per-drop nuisance), or is ``mu15`` of a formulation
                without ``A15``."""
        from paradyn_jax.system import scalar_names
        if name in TABLE_SCALES:
            return ParameterSpec(name, "scale")
        if name == "wind_ned":
            raise FitError("free wind_ned: the wind is a per-drop nuisance; use "
                           "FitOptions(wind=True) (--wind) instead")
        if name not in scalar_names(system):
            raise FitError(f"free parameter {name!r}: unknown; known: "
                           f"{', '.join(free_names(system))}")
        if name == "mu15":
            if system.formulation != "kirchhoff":
                raise FitError(f"free parameter mu15: the {system.formulation} formulation has "
                               f"no A15")
            return ParameterSpec(name, "mu15")
        if name in _LOG_NAMES or name.endswith(("_mass", "_Ixx", "_Izz")):
            return ParameterSpec(name, "log")
        return ParameterSpec(name, "identity")


def free_names(system) -> list[str]:
    """Every name :meth:`ParameterSpec.of` accepts for ``system``: the scalar
    :func:`paradyn_jax.replace` names and the table scales."""
    from paradyn_jax.system import scalar_names
    return scalar_names(system) + list(TABLE_SCALES)


def nominal_value(system, name: str) -> float:
    """The value of a free name in ``system`` (its configuration): the
    :func:`paradyn_jax.system.value`, or 1 for a table scale (the table as given)."""
    from paradyn_jax.system import value
    if name in TABLE_SCALES:
        return 1.0
    return float(value(system, name))


def scale_table(system, name: str, scale):
    """``system`` with the table column of the scale ``name`` (:data:`TABLE_SCALES`)
    multiplied by ``scale`` (``eqx.tree_at``; differentiable)."""
    import equinox as eqx
    field = TABLE_SCALES[name]
    column = getattr(system, field)
    return eqx.tree_at(lambda s: getattr(s, field), system, column * scale)


def mu15_bound(system):
    """``c``, kg m: ``|K1 + A15| < c`` is the positive-definite rule of ``M_B + A`` for the
    coupled lateral blocks, from :func:`paradyn_jax.mass.definiteness_margins` (its lateral
    margin is ``c_0^2 - (K1 + A15)^2``, ``c_0^2`` the margin at ``K1 + A15 = 0``), taken a
    hair inside (:data:`_MU15_INSIDE`). Differentiable."""
    import jax.numpy as jnp
    from paradyn_jax.added_mass import added_mass_components
    from paradyn_jax.mass import definiteness_margins
    A11, A33, A55, _, A66 = added_mass_components(
        system.mu11, system.mu33, system.mu55, 0.0, system.mu66, system.mass, system.z_store,
        system.Izz, system.formulation)
    uncoupled = definiteness_margins(system.mass, 0.0, system.Ixx, system.Izz, A11, A33, A55,
                                     0.0, A66)["lateral determinant"]
    return jnp.sqrt(uncoupled) * (1.0 - _MU15_INSIDE)


def apply_physical(system, specs: Sequence[ParameterSpec], xi):
    """The system with the shared parameters set from internal coordinates ``xi`` (P,).

    Returns ``(system, values)`` with ``values`` name -> physical value (jax scalars).
    Differentiable and jit-safe."""
    import jax.numpy as jnp

    from paradyn_jax.system import replace   # unchecked: a trial step may leave the region
    values = {}
    for i, spec in enumerate(specs):
        if spec.kind == "log":
            values[spec.name] = jnp.exp(xi[i])
        elif spec.kind == "identity":
            values[spec.name] = xi[i]
    if values:
        system = replace(system, **values)
    for i, spec in enumerate(specs):
        if spec.kind == "scale":
            values[spec.name] = jnp.exp(xi[i])
            system = scale_table(system, spec.name, values[spec.name])
    for i, spec in enumerate(specs):
        if spec.kind == "mu15":
            c = mu15_bound(system)
            mu15 = (c * jnp.tanh(xi[i]) - system.K1) / (system.mass * system.z_store)
            system = replace(system, mu15=mu15)
            values["mu15"] = mu15
    return system, values


def physical_to_internal(system, specs: Sequence[ParameterSpec],
                         values: Mapping[str, float]) -> np.ndarray:
    """Internal coordinates of physical ``values`` (the inverse of :func:`apply_physical`).

    Raises:
        FitError: a value outside the admissible set (a ratio <= 0 on a log scale, a ``mu15``
            that breaks positive definiteness)."""
    from paradyn_jax.system import replace   # unchecked: the checks below name the fit's rule
    xi = np.zeros(len(specs))
    plain = {s.name: float(values[s.name]) for s in specs if s.kind in ("log", "identity")}
    for i, spec in enumerate(specs):
        v = float(values[spec.name])
        if not math.isfinite(v):
            raise FitError(f"{spec.name}: first guess must be finite, got {v!r}")
        if spec.kind in ("log", "scale"):
            if not v > 0:
                raise FitError(f"{spec.name}: first guess must be > 0 (it is fitted on a log "
                               f"scale), got {v!r}")
            xi[i] = math.log(v)
        elif spec.kind == "identity":
            xi[i] = v
    for i, spec in enumerate(specs):
        if spec.kind == "mu15":
            s = replace(system, **plain) if plain else system
            ratio = (float(values["mu15"]) * float(s.mass) * float(s.z_store)
                     + float(s.K1)) / float(mu15_bound(s))
            if not abs(ratio) < 1:
                raise FitError(f"mu15: first guess {values['mu15']!r} makes M_B + A "
                               f"indefinite")
            xi[i] = math.atanh(ratio)
    return xi


def parameter_scale(spec: ParameterSpec, value: float) -> float:
    """Scale of the internal coordinate for the identifiability measure: 1 for log, scale and
    ``mu15`` coordinates (a relative change), ``max(|value|, floor)`` for identity ones."""
    if spec.kind != "identity":
        return 1.0
    floor = _SCALE_FLOOR.get(spec.name, 0.1)
    return max(abs(value), floor)


def initial_state_from_nuisance(eta, q_ref):
    """The (13,) state at the first sample from a nuisance vector ``eta``
    (:data:`NUISANCE_SIZE`,) and the
    reference attitude ``q_ref`` (4,): ``(u, v, w, p, q, r, q0..q3, x, y, z)``."""
    import jax.numpy as jnp
    q = earth_rotation(q_ref, 0.5 * eta[ATT])
    return jnp.concatenate([eta[VEL], eta[RATES], q, eta[POS]])


def earth_rotation(q_ref, half_angles):
    """The attitude ``q_ref`` (body -> NED) tilted about the horizontal NED axes by the
    half-angles ``(e_N, e_E)``, then turned about the vertical by the half-angle ``e_D``
    (rad; ``half_angles`` (3,)): ``(1, 0, 0, e_D) (x) (1, e_N, e_E, 0) (x) q_ref``, each
    factor normalised (a rotation by ``2 atan(e)``)."""
    import jax.numpy as jnp
    from paradyn_jax.kinematics import quaternion_multiply
    e = half_angles
    one, zero = jnp.ones((1,), e.dtype), jnp.zeros((1,), e.dtype)
    tilt = jnp.concatenate([one, e[0:2], zero])
    yaw = jnp.concatenate([one, zero, zero, e[2:3]])
    q = quaternion_multiply(tilt / jnp.sqrt(jnp.sum(tilt**2)), jnp.asarray(q_ref, e.dtype))
    q = quaternion_multiply(yaw / jnp.sqrt(jnp.sum(yaw**2)), q)
    return q / jnp.sqrt(jnp.sum(q**2))
