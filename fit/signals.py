"""The signals a drop-test file knows (docs/droptest.md) and the model's prediction of them.

Everything here that touches a trajectory is written in ``jax.numpy``: :func:`model_signals`,
:func:`specific_force` and :func:`signal_residual` are jit-able (``names`` static),
vmap-able and differentiable with respect to the state, the system and the sensor position,
so a fitter can put them inside its loss.

Frames and units (docs/model.md section 1): angles in rad, rates in rad/s about body axes,
position of O in NED (m), ground velocity of O in NED (m/s) = ``R(q) (u, v, w) + wind_ned``;
an inertial unit's gyro (rad/s) and accelerometer (specific force, m/s^2) in body axes.
"""

from __future__ import annotations

from typing import Iterable, Mapping

import jax
import jax.numpy as jnp
from jax import Array

from paradyn_jax.compiled import one_program
from paradyn_jax.eom import prepare_system, vector_field
from paradyn_jax.kinematics import euler_angles, rotation_matrix, tilt, wrap_angle

from .errors import FitError

#: name -> (number of columns, ``None`` for a (N,) signal; required ``units`` string; meaning).
KNOWN_SIGNALS: Mapping[str, tuple[int | None, str, str]] = {
    "theta": (None, "rad", "3-2-1 Euler pitch of the body"),
    "phi": (None, "rad", "3-2-1 Euler roll of the body"),
    "psi": (None, "rad", "3-2-1 Euler yaw of the body"),
    "tilt": (None, "rad", "angle of the symmetry axis from the vertical"),
    "p": (None, "rad/s", "body angular rate about x_B"),
    "q": (None, "rad/s", "body angular rate about y_B"),
    "r": (None, "rad/s", "body angular rate about z_B"),
    "pos_ned": (3, "m", "position of O, NED"),
    "vel_ned": (3, "m/s", "ground velocity of O, NED"),
    "gyro": (3, "rad/s", "body angular rates (p, q, r) of a gyro triad aligned with the body "
                         "axes"),
    "accel": (3, "m/s^2", "specific force (acceleration minus gravity) of the accelerometer "
                          "at sensor_position, body axes"),
}

#: The first drop-test format version that knows a signal (docs/droptest.md); a name not
#: listed is in version 1. A file that carries one of these says ``format_version`` 2.
SIGNAL_SINCE_VERSION: Mapping[str, int] = {"gyro": 2, "accel": 2}

#: Signals that carry the attribute ``sensor_position`` ((3,), m, body axes, from O).
POSITIONED_SIGNALS = frozenset({"accel"})

#: Signals whose value is an angle defined modulo 2 pi: their residuals are wrapped to
#: (-pi, pi] (:func:`signal_residual`), and so are their noisy samples. The one list: the
#: fit's residuals, its statistics, its plots and the synthetic noise all read it. ``theta``
#: (in [-pi/2, pi/2]) and ``tilt`` (in [0, pi]) are angles too but cannot jump by 2 pi, so a
#: difference of two of them never needs wrapping.
WRAPPED_SIGNALS = frozenset({"phi", "psi"})

#: Default 1-sigma measurement noise of :func:`fit.synth.synthesize`, in each signal's units.
DEFAULT_SIGMA: Mapping[str, float] = {
    "theta": 0.005, "phi": 0.005, "psi": 0.005, "tilt": 0.005,   # rad
    "p": 0.01, "q": 0.01, "r": 0.01,                             # rad/s
    "pos_ned": 0.5,                                              # m
    "vel_ned": 0.1,                                              # m/s
    "gyro": 0.002,                                               # rad/s
    "accel": 0.05,                                               # m/s^2
}


def units_of(name: str) -> str:
    """The ``units`` string the format requires for a known signal."""
    return KNOWN_SIGNALS[name][1]


def columns_of(name: str) -> int | None:
    """3 for a (N, 3) signal, ``None`` for a (N,) one."""
    return KNOWN_SIGNALS[name][0]


def format_version_of(name: str) -> int:
    """The first drop-test format version that knows the signal ``name`` (1 or 2)."""
    return SIGNAL_SINCE_VERSION.get(name, 1)


def check_names(names: Iterable[str]) -> tuple[str, ...]:
    """``names`` as a tuple; a :class:`fit.errors.FitError` for a name this version does not
    know."""
    names = tuple(names)
    for name in names:
        if name not in KNOWN_SIGNALS:
            raise FitError(f"signal {name!r}: unknown (known: {', '.join(KNOWN_SIGNALS)})")
    return names


@one_program
def specific_force(system, y: Array, dy: Array, r_sensor: Array | None = None) -> Array:
    """The specific force an accelerometer at ``r_sensor`` measures, body axes, m/s^2.

    With a steady wind the acceleration of O is ``a_O = dV/dt + omega x V`` (``V = (u, v, w)``,
    the air-relative velocity, whose rate differs from the ground velocity's by nothing); at the
    sensor point ``a_S = a_O + domega/dt x r + omega x (omega x r)``; the accelerometer reads

        f_B = dV/dt + omega x V + domega/dt x r + omega x (omega x r) - R_EB^T (0, 0, g)

    (NED z is down, so gravity is ``+g`` along NED z; a body at rest reads ``-g`` along the
    body's "up"; in steady vertical descent ``f_B = (0, 0, -g)``).

    Args:
        system: the :class:`paradyn_jax.System` (only ``g`` is read).
        y: state (..., 13), docs/model.md layout.
        dy: its time derivative (..., 13) (:func:`paradyn_jax.vector_field`, or the derivative
            of a forced simulation).
        r_sensor: (3,) position of the sensor from O, body axes, m (default O itself).

    Returns:
        (..., 3) specific force at the sensor, body axes, m/s^2.
    """
    y, dy = jnp.asarray(y), jnp.asarray(dy)
    V, omega = y[..., 0:3], y[..., 3:6]
    V_dot, omega_dot = dy[..., 0:3], dy[..., 3:6]
    r = jnp.zeros(3, y.dtype) if r_sensor is None else jnp.asarray(r_sensor, y.dtype)
    r = jnp.broadcast_to(r, omega.shape)
    a = V_dot + jnp.cross(omega, V) + jnp.cross(omega_dot, r) + jnp.cross(
        omega, jnp.cross(omega, r))
    R_EB = rotation_matrix(y[..., 6:10])
    g_B = jnp.asarray(system.g, y.dtype) * R_EB[..., 2, :]       # R^T (0, 0, g)
    return a - g_B


def model_signals(system, ys: Array, names: Iterable[str] = tuple(KNOWN_SIGNALS), *,
                  sensor_position: Array | None = None, dys: Array | None = None
                  ) -> dict[str, Array]:
    """The signals a trajectory predicts, in the units of :data:`KNOWN_SIGNALS`.

    Args:
        system: the :class:`paradyn_jax.System` (``wind_ned`` is read for ``vel_ned``; for
            ``accel`` the vector field and ``g``).
        ys: (T, 13) states in the docs/model.md layout (``sol.ys`` of ``paradyn_jax.simulate``);
            a single (13,) state gives unbatched results.
        names: which signals (default all known ones); static under ``jax.jit``.
        sensor_position: (3,) position of the accelerometer from O, body axes, m (default
            zeros, at O); differentiable. Only ``accel`` reads it.
        dys: the state derivatives (T, 13) for ``accel`` (default
            :func:`paradyn_jax.vector_field` of ``system`` at each state, vmapped; give them
            for a simulation with extra forces, such as :func:`fit.synth.synthesize`'s
            turbulence).

    Returns:
        name -> array: (T,) for ``theta, phi, psi`` (3-2-1 Euler angles, rad; psi and phi in
        (-pi, pi], theta in [-pi/2, pi/2]), ``tilt`` (rad, [0, pi]), ``p, q, r`` (body rates,
        rad/s); (T, 3) for ``pos_ned`` (position of O, NED, m), ``vel_ned`` (ground velocity
        of O, NED, m/s: ``R(q) (u, v, w) + wind_ned``), ``gyro`` (``(p, q, r)``, rad/s, no
        bias) and ``accel`` (:func:`specific_force` at ``sensor_position``, m/s^2, no bias).
    """
    names = check_names(names)
    ys = jnp.asarray(ys)
    quat = ys[..., 6:10]
    out: dict[str, Array] = {}
    if any(n in ("theta", "phi", "psi") for n in names):
        euler = euler_angles(quat)                    # (..., 3) = psi, theta, phi
    for name in names:
        if name == "psi":
            out[name] = euler[..., 0]
        elif name == "theta":
            out[name] = euler[..., 1]
        elif name == "phi":
            out[name] = euler[..., 2]
        elif name == "tilt":
            out[name] = tilt(quat)
        elif name in ("p", "q", "r"):
            out[name] = ys[..., 3 + "pqr".index(name)]
        elif name == "pos_ned":
            out[name] = ys[..., 10:13]
        elif name == "vel_ned":
            R = rotation_matrix(quat)                 # (..., 3, 3), body -> NED
            wind = jnp.asarray(system.wind_ned, ys.dtype)
            out[name] = jnp.einsum("...ij,...j->...i", R, ys[..., 0:3]) + wind
        elif name == "gyro":
            out[name] = ys[..., 3:6]
        elif name == "accel":
            if dys is None:
                flat = ys.reshape(-1, ys.shape[-1])
                prepared = prepare_system(system)         # the constants once, not per sample
                dys_ = jax.vmap(lambda y: vector_field(0.0, y, prepared))(flat)
                dys_ = dys_.reshape(ys.shape)
            else:
                dys_ = jnp.asarray(dys, ys.dtype)
            out[name] = specific_force(system, ys, dys_, sensor_position)
    return out


def signal_residual(name: str, measured: Array, predicted: Array) -> Array:
    """``measured - predicted`` in the signal's units; for the :data:`WRAPPED_SIGNALS`
    (``phi``, ``psi``) the difference is wrapped to (-pi, pi]
    (:func:`paradyn_jax.kinematics.wrap_angle`) so that a jump of 2 pi is no error. NaN (a
    missing sample) stays NaN: mask it (``jnp.isfinite(measured)``) before summing."""
    check_names((name,))
    d = jnp.asarray(measured) - jnp.asarray(predicted)
    return wrap_angle(d) if name in WRAPPED_SIGNALS else d
