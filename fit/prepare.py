"""One drop made ready for the fit: the signals and their weights, the first estimate of the
initial state, and which per-drop nuisance entries (:data:`fit.parameters.NUISANCE_NAMES`)
are free.

A file with ``/initial_state`` gives the start; otherwise :func:`estimate_start` estimates it
from the first samples of the signals (straight-line fits through the first ~0.25 s), and the
fit adjusts it. A drop without attitude signals but with an inertial unit (``accel``, best
with ``gyro``) and GPS (``vel_ned`` or ``pos_ned``) gets its initial attitude from
:func:`align_attitude`: the specific force, turned into the release body axes by the
integrated gyro, must explain the GPS velocity change with gravity (velocity matching; roll
and pitch from the direction of gravity, the yaw from the horizontal accelerations, or left to
a multi-start over a few yaw values when they are too small to tell it).
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np

from .droptest import DropTest, read_droptest
from .errors import FitError
from .parameters import (ACCEL_BIAS, ATT, GYRO_BIAS, NUISANCE_SIZE, POS, RATES, TIME_OFFSET, VEL,
                         WIND)
from .signals import DEFAULT_SIGMA, KNOWN_SIGNALS, check_names, columns_of

#: Seconds from the first sample over which :func:`align_attitude` matches the inertial unit
#: to the GPS: long enough for the swing to accelerate the drop sideways (which tells the
#: yaw), short enough that a gyro bias turns the integrated attitude little.
ALIGN_WINDOW = 4.0
#: Standard deviation of the aligned yaw (rad) above which the data are taken not to tell the
#: yaw: the fit then starts from several yaw values (:attr:`PreparedDrop.yaw_known` False).
YAW_UNDETERMINED = 0.2
#: Prior standard deviation of each gyro-bias component in :func:`align_attitude`, rad/s.
GYRO_BIAS_PRIOR = 0.01
#: Signals that measure the attitude directly.
ATTITUDE_SIGNALS = ("theta", "phi", "psi", "tilt")


def _first_samples(t: np.ndarray, y: np.ndarray, window: float, minimum: int = 4):
    """Indices of the finite samples of ``y`` (N,) used to estimate the start: those in the
    first ``window`` seconds, at least ``minimum`` of them when the record has them."""
    good = np.flatnonzero(np.isfinite(y))
    if good.size == 0:
        return good
    inside = good[t[good] <= t[0] + window]
    if inside.size < minimum:
        inside = good[:minimum]
    return inside


def _value_and_slope(t: np.ndarray, y: np.ndarray, window: float = 0.25,
                     unwrap: bool = False):
    """``(y(t0), dy/dt(t0))`` from a straight line through the first samples, or ``None``."""
    idx = _first_samples(t, y, window)
    if idx.size == 0:
        return None
    yy = y[idx]
    if unwrap:
        yy = np.unwrap(yy)
    tt = t[idx] - t[0]
    if idx.size == 1:
        return float(yy[0]), 0.0
    slope, intercept = np.polyfit(tt, yy, 1)
    return float(intercept), float(slope)


@dataclass
class PreparedDrop:
    """One drop ready for the fit (NumPy; see :func:`prepare_drop`).

    Attributes:
        label: name used in reports (the file name, or ``drop<k>``).
        file: the path it was read from, or ``None``.
        drop: the :class:`fit.droptest.DropTest`.
        system: its ``paradyn_jax.System`` (float64, nominal values from the file).
        names: the signals fitted, in :data:`fit.signals.KNOWN_SIGNALS` order.
        sigma: name -> (columns,) 1-sigma noise used as weight, in the signal's units.
        sigma_source: name -> ``"file"``, ``"default"`` or ``"user"``.
        eta0: (:data:`fit.parameters.NUISANCE_SIZE`,) nuisance start values; ``q_ref`` (4,)
            the reference attitude.
        free: (:data:`fit.parameters.NUISANCE_SIZE`,) bool, which nuisance entries are
            fitted.
        initial_from: ``"file"`` (the file's /initial_state) or ``"estimated"``.
        notes: what was estimated from which signal.
        sensor_position: (3,) m, body axes, from O: the accelerometer's (the ``accel``
            signal's ``sensor_position``; zeros without one).
        yaw_known: False when the start's yaw is a guess the data could not tell (the fit
            then tries several, :func:`fit.identify`).
        yaw_std: the standard deviation of the aligned yaw, rad (NaN when not aligned).
    """

    label: str
    file: str | None
    drop: DropTest
    system: Any
    names: tuple
    sigma: dict
    sigma_source: dict
    eta0: np.ndarray
    q_ref: np.ndarray
    free: np.ndarray
    initial_from: str
    notes: list = field(default_factory=list)
    sensor_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_known: bool = True
    yaw_std: float = math.nan

    @property
    def time(self) -> np.ndarray:
        return np.asarray(self.drop.time, dtype=np.float64)

    def values(self, name: str) -> np.ndarray:
        """(N,) or (N, 3) measured values (NaN where not measured)."""
        return np.asarray(self.drop.signals[name].values, dtype=np.float64)

    @property
    def n_measured(self) -> int:
        """Measured (finite) samples times columns of the fitted signals."""
        return int(sum(np.isfinite(self.values(n)).sum() for n in self.names))


def _quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """The unit quaternion (scalar first, q0 >= 0) of a rotation matrix body -> NED."""
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                      (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
        q = np.zeros(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def yaw_quaternion(angle: float) -> np.ndarray:
    """The quaternion of a rotation by ``angle`` (rad) about the NED vertical: ``q (x) q_ref``
    turns an attitude's yaw by ``angle``."""
    return np.array([math.cos(0.5 * angle), 0.0, 0.0, math.sin(0.5 * angle)])


def _rows(values: np.ndarray) -> np.ndarray:
    """Samples where every column of a (N, 3) signal is finite."""
    return np.all(np.isfinite(values), axis=1)


def _body_rotations(t: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``Delta R_k`` (N, 3, 3): the body axes at ``t_k`` in the body axes at ``t_0``, from the
    body rates ``omega`` (N, 3) (rotation vector of the mean rate over each interval)."""
    theta = 0.5 * (omega[1:] + omega[:-1]) * np.diff(t)[:, None]       # rotation vectors
    angle = np.linalg.norm(theta, axis=1)
    half = np.where(angle > 0, np.sin(0.5 * angle) / np.where(angle > 0, angle, 1.0), 0.5)
    steps = np.concatenate([np.cos(0.5 * angle)[:, None], half[:, None] * theta], axis=1)
    q = np.zeros((t.size, 4))
    q[0] = (1.0, 0.0, 0.0, 0.0)
    for k in range(1, t.size):                  # q_k = q_{k-1} (x) dq_k (Hamilton product)
        a0, a1, a2, a3 = q[k - 1]
        b0, b1, b2, b3 = steps[k - 1]
        q[k] = (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3, a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1, a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)
    return np.asarray(_batched_rotation()(_jnp(q)))


@functools.cache
def _batched_rotation():
    """:func:`paradyn_jax.kinematics.rotation_matrix` jitted (the alignment calls it on the
    same shape a few dozen times)."""
    from paradyn_jax.compiled import jit
    from paradyn_jax.kinematics import rotation_matrix
    return jit(rotation_matrix)


def _cumulative(t: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Cumulative trapezoidal integral of ``f`` (N, ...) over ``t`` from ``t_0``."""
    dt = np.diff(t).reshape((-1,) + (1,) * (f.ndim - 1))
    return np.concatenate([np.zeros((1,) + f.shape[1:]),
                           np.cumsum(0.5 * dt * (f[1:] + f[:-1]), axis=0)])


def _detrend(T: np.ndarray, a: np.ndarray, order: int) -> np.ndarray:
    """``a`` (n, 3) minus its least-squares polynomial of degree ``order`` in ``T``."""
    V = np.vander(T, order + 1)
    coef, *_ = np.linalg.lstsq(V, a, rcond=None)
    return a - V @ coef


@dataclass
class Alignment:
    """The result of :func:`align_attitude`.

    Attributes:
        R0: (3, 3) the attitude at ``t[0]``, body -> NED.
        yaw_std: standard deviation of its yaw, rad (inf when the data cannot tell it).
        gyro_bias: (3,) the gyro bias the velocity matching estimated, rad/s (zeros without
            a gyro or a GPS velocity).
        notes: what was used.
    """

    R0: np.ndarray
    yaw_std: float
    gyro_bias: np.ndarray
    notes: list


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation ``R`` that minimises ``sum |R a_k - b_k|^2`` (rows of (n, 3) arrays)."""
    Us, _, Vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(Vt.T @ Us.T)) or 1.0
    return Vt.T @ np.diag([1.0, 1.0, d]) @ Us.T


def align_attitude(t: np.ndarray, accel: np.ndarray, gyro: np.ndarray | None,
                   sensor_position, gps: tuple | None, g: float,
                   window: float = ALIGN_WINDOW) -> Alignment:
    """The attitude at ``t[0]`` (body -> NED rotation matrix) of a drop measured by an
    inertial unit and a GPS, with the standard deviation of its yaw and the gyro bias.

    With ``Delta R(t)`` the body axes at ``t`` in those at ``t_0`` (the integrated
    ``gyro - b``; without a gyro, no rotation), ``f`` the specific force at the sensor ``r``
    and ``omega`` the bias-corrected gyro, the velocity of O obeys

        v(t) - v(t_0) - g e_3 (t - t_0) = R_0 [ int_0^t Delta R f - Delta R(t) (omega(t) x r)
                                                 + omega(t_0) x r ]

    so ``R_0`` is the rotation that best maps the body-axis vectors on the right onto the
    NED vectors on the left at the GPS samples of the first ``window`` seconds (Kabsch, both
    sides centred; with GPS positions only, the once-more-integrated relation with a linear
    trend removed). Gravity, ``g t``, sets roll and pitch; the yaw comes from the horizontal
    accelerations. A gyro bias turns ``Delta R`` steadily (0.02 rad/s: 3 degrees of pitch
    error over the window), so with a gyro and the GPS velocity the bias ``b`` is fitted too:
    Gauss-Newton on the misfit with ``R_0`` re-solved by Kabsch at each ``b`` (variable
    projection) and a prior ``b ~ N(0, GYRO_BIAS_PRIOR^2)`` per axis (the bias about the
    symmetry axis turns the specific force little and is poorly told apart).

    The yaw's standard deviation is ``sigma_fit / sqrt(sum |horizontal|^2)`` (the horizontal
    part of the turned inertial vectors), inflated for the misfit's lag-1 autocorrelation
    ``rho`` by ``sqrt((1 + rho) / (1 - rho))`` (the misfit integrates the noise). Without GPS
    the drop is taken not to accelerate (``f = -R^T g e_3``: roll and pitch only).

    Args:
        t: (N,) s. accel: (N, 3) m/s^2, body axes (NaN where not sampled). gyro: (N, 3)
            rad/s or ``None``. sensor_position: (3,) m, body axes, from O.
        gps: ``("vel", values)`` (N, 3) NED velocity of O, ``("pos", values)`` (N, 3) NED
            position of O, or ``None``.
        g: gravity, m/s^2. window: s.

    Returns:
        :class:`Alignment`.
    """
    r = np.asarray(sensor_position, dtype=np.float64)
    end = t[0] + window
    ok = _rows(accel) & (t <= end)
    if gyro is not None:
        ok &= _rows(gyro)
    imu = np.flatnonzero(ok)
    if imu.size < 3:
        raise FitError("initial attitude: fewer than 3 inertial samples in the first "
                       f"{window:g} s")
    ti = t[imu]
    f = accel[imu]
    measured = gyro[imu] if gyro is not None else np.zeros_like(f)
    notes = []
    e3 = np.array([0.0, 0.0, 1.0])
    if gps is not None:
        kind, values = gps
        rows = np.flatnonzero(_rows(values) & (t >= ti[0]) & (t <= ti[-1]))
        if rows.size < 3:
            gps = None
    if gps is None:
        T = ti - t[0]
        b = -g * np.outer(T, e3)
        kind, order = "none", 0
        notes.append("attitude: roll and pitch from the specific force (no GPS to tell the "
                     "acceleration: taken as zero)")
    else:
        T = t[rows] - t[0]
        if kind == "vel":
            b = values[rows] - g * np.outer(T, e3)
            order = 0
        else:
            b = values[rows] - 0.5 * g * np.outer(T**2, e3)
            order = 1
    b_c = _detrend(T, b, order)

    def inertial(bias):
        """The centred body-axis vectors (n, 3) with the gyro bias ``bias``."""
        omega = measured - bias if gyro is not None else measured
        dR = _body_rotations(ti, omega)                                # (n, 3, 3)
        F = np.einsum("kij,kj->ki", dR, f)
        lever = np.einsum("kij,kj->ki", dR, np.cross(omega, r))
        U = _cumulative(ti, F) - lever + np.cross(omega[0], r)        # velocity form
        if kind == "none":
            a = U
        else:
            if kind == "pos":
                U = _cumulative(ti, U)       # = int int Delta R f - Delta R r + linear in t
            a = np.stack([np.interp(t[rows], ti, U[:, c]) for c in range(3)], axis=1)
        return _detrend(T, a, order)

    def misfit(bias):
        a_c = inertial(bias)
        R0 = _kabsch(a_c, b_c)
        return a_c @ R0.T - b_c, a_c, R0

    bias = np.zeros(3)
    e, a_c, R0 = misfit(bias)
    if gyro is not None and kind == "vel":
        # Gauss-Newton on |e|^2 / s^2 + |b|^2 / GYRO_BIAS_PRIOR^2: the prior keeps the bias
        # about the symmetry axis (which turns the specific force little) from running off.
        s = math.sqrt(float(np.sum(e**2)) / max(e.size - 6, 1))
        prior = GYRO_BIAS_PRIOR

        def cost(err, b):
            return float(np.sum(err**2)) / s**2 + float(np.sum(b**2)) / prior**2
        value, h = cost(e, bias), 1e-5
        for _ in range(6):
            Jb = np.stack([(misfit(bias + h * np.eye(3)[i])[0] - e).ravel() / h
                           for i in range(3)], axis=1)
            A = np.concatenate([Jb / s, np.eye(3) / prior])
            rhs = np.concatenate([-e.ravel() / s, -bias / prior])
            trial_bias = bias + np.linalg.lstsq(A, rhs, rcond=None)[0]
            trial = misfit(trial_bias)
            new = cost(trial[0], trial_bias)
            if not new < value:
                break
            done = value - new < 1e-6 * value
            bias, (e, a_c, R0), value = trial_bias, trial, new
            if done:
                break
    if kind == "none":
        return Alignment(R0=R0, yaw_std=math.inf, gyro_bias=bias, notes=notes)
    notes.append(f"attitude: aligned from accel{'+gyro' if gyro is not None else ''} and "
                 f"the GPS {'velocity' if kind == 'vel' else 'position'} over {T[-1]:.3g} s"
                 + (f" (gyro bias ({', '.join(f'{v:.3g}' for v in bias)}) rad/s)"
                    if gyro is not None else ""))
    dof = max(e.size - 3 - 3 * (order + 1) - (3 if gyro is not None else 0), 1)
    s2 = float(np.sum(e**2)) / dof
    # The misfit integrates the noise: correlated from sample to sample, which inflates the
    # variance of the yaw by (1 + rho) / (1 - rho) for a lag-1 correlation rho (AR(1)).
    rho = float(np.sum(e[1:] * e[:-1]) / max(np.sum(e**2), 1e-300)) if len(e) > 2 else 0.0
    rho = min(max(rho, 0.0), 0.95)
    horizontal = float(np.sum((a_c @ R0.T)[:, :2] ** 2))   # the IMU side: far less noisy
    yaw_std = (math.sqrt(s2 / horizontal * (1.0 + rho) / (1.0 - rho)) if horizontal > 0
               else math.inf)
    return Alignment(R0=R0, yaw_std=yaw_std, gyro_bias=bias, notes=notes)


def _start(drop: DropTest, system, names: Iterable[str], *, wind_free: bool = False,
           yaw: float | None = None) -> dict:
    """:func:`estimate_start` with its details: a dict with ``eta0``, ``q_ref``, ``notes``,
    ``yaw_known``, ``yaw_std``."""
    import paradyn_jax as pj
    from paradyn_jax.kinematics import euler_angles, quaternion_from_euler, rotation_matrix
    names = set(names)
    t = np.asarray(drop.time, dtype=np.float64)
    notes = []

    def values(name):
        return np.asarray(drop.signals[name].values, dtype=np.float64)

    def fit(name, unwrap=False, column=None):
        if name not in names:
            return None
        y = values(name)
        if column is not None:
            y = y[:, column]
        return _value_and_slope(t, y, unwrap=unwrap)

    def fit3(name):
        cols = [fit(name, column=c) for c in range(3)]
        return None if any(c is None for c in cols) else cols

    gps = None
    if "vel_ned" in names:
        gps = ("vel", values("vel_ned"))
    elif "pos_ned" in names:
        gps = ("pos", values("pos_ned"))
    yaw_known, yaw_std = True, math.nan
    gyro_bias = np.zeros(3)
    psi, theta, phi = fit("psi", unwrap=True), fit("theta"), fit("phi")
    aligned = (psi is None and theta is None and phi is None and "accel" in names)
    if aligned:
        gyro = values("gyro") if "gyro" in names else None
        al = align_attitude(t, values("accel"), gyro, drop.signals["accel"].sensor_position,
                            gps, float(system.g))
        notes += al.notes
        yaw_std, gyro_bias = al.yaw_std, al.gyro_bias
        q_ref = _quaternion_from_matrix(al.R0)
        yaw_known = yaw_std <= YAW_UNDETERMINED
        if not yaw_known:
            notes.append("attitude: the data cannot tell the yaw"
                         + (f" (std {math.degrees(yaw_std):.3g} deg)"
                            if math.isfinite(yaw_std) else "") + ": several yaw starts")
        if yaw is not None:
            q_ref = np.asarray(quaternion_from_euler(
                yaw, *np.asarray(euler_angles(_jnp(q_ref)))[1:]), dtype=np.float64)
        ps, th, ph = (float(v) for v in np.asarray(euler_angles(_jnp(q_ref))))
        dps = dth = dph = 0.0
    else:
        if theta is None and "tilt" in names:
            theta = fit("tilt")
            notes.append("attitude: theta from tilt (phi = psi = 0)")
        euler = [(0.0, 0.0) if a is None else a for a in (psi, theta, phi)]
        (ps, dps), (th, dth), (ph, dph) = euler
        if yaw is not None:
            ps = float(yaw)
        q_ref = np.asarray(quaternion_from_euler(ps, th, ph), dtype=np.float64)
    rates = []
    from_angles = (dph - dps * math.sin(th),
                   dth * math.cos(ph) + dps * math.cos(th) * math.sin(ph),
                   -dth * math.sin(ph) + dps * math.cos(th) * math.cos(ph))
    gyro0 = fit3("gyro")
    for i, name in enumerate("pqr"):
        est = fit(name)
        if est is None and gyro0 is not None:
            est = (gyro0[i][0] - gyro_bias[i], gyro0[i][1])
            if i == 0:
                notes.append("rates from the first gyro samples")
        rates.append(from_angles[i] if est is None else est[0])
        if est is None:
            notes.append(f"{name}0 from Euler-angle slopes")
    wind = np.asarray(system.wind_ned, dtype=np.float64)
    if wind_free and gps is not None:
        if gps[0] == "vel":
            v = gps[1][_rows(gps[1])]
            mean = v[:, :2].mean(axis=0)
        else:
            ok = _rows(gps[1])
            mean = np.polyfit(t[ok] - t[0], gps[1][ok][:, :2], 1)[0]
        wind = np.array([mean[0], mean[1], 0.0])
        notes.append("wind: start at the mean horizontal GPS velocity")
    R = np.asarray(rotation_matrix(_jnp(q_ref)), dtype=np.float64)
    v_ned = None
    vel = fit3("vel_ned")
    if vel is not None:
        v_ned = np.array([c[0] for c in vel])
    pos = fit3("pos_ned")
    if v_ned is None and pos is not None:
        v_ned = np.array([c[1] for c in pos])
        notes.append("velocity from the slope of pos_ned")
    if v_ned is None:
        V_e = float(pj.descent_speed(system))
        v_ned = np.array([0.0, 0.0, V_e]) + wind
        notes.append(f"velocity: steady vertical descent at V_e = {V_e:.3f} m/s")
    V_B = R.T @ (v_ned - wind)
    x0 = np.zeros(3) if pos is None else np.array([c[0] for c in pos])
    eta0 = np.zeros(NUISANCE_SIZE)
    eta0[RATES], eta0[VEL], eta0[POS], eta0[WIND] = rates, V_B, x0, wind
    eta0[GYRO_BIAS] = gyro_bias
    return {"eta0": eta0, "q_ref": q_ref, "notes": notes, "yaw_known": yaw_known,
            "yaw_std": yaw_std}


def _jnp(x):
    """``x`` as a float64 jax array (the kinematics helpers are written in jax)."""
    import jax.numpy as jnp
    return jnp.asarray(x, dtype=jnp.float64)


def estimate_start(drop: DropTest, system, names: Iterable[str], *, wind_free: bool = False,
                   yaw: float | None = None) -> tuple[np.ndarray, np.ndarray, list]:
    """A first estimate of the state at ``time[0]`` from the first samples of the signals.

    - attitude: 3-2-1 Euler angles from straight-line fits through the first ~0.25 s of
      ``psi``, ``theta``, ``phi`` (a missing one is 0; with only ``tilt``, theta = tilt);
      without any of them but with ``accel`` (and best ``gyro`` and GPS):
      :func:`align_attitude`;
    - body rates: the first ``p, q, r``, else the first ``gyro`` samples less the gyro bias of
      the alignment; where missing, from the Euler-angle slopes, ``p = phi' - psi' sin(theta)``,
      ``q = theta' cos(phi) + psi' cos(theta) sin(phi)``,
      ``r = -theta' sin(phi) + psi' cos(theta) cos(phi)``;
    - the wind: the configuration's; when ``wind_free`` and the GPS measures, the mean
      horizontal GPS velocity (the drift over the record), vertical 0;
    - air-relative velocity: ``R^T (v_ned - wind)`` from the first ``vel_ned``, else from the
      slope of ``pos_ned``, else steady vertical descent at ``V_e`` (docs/model.md section 7);
    - position: the first ``pos_ned``, else 0;
    - the gyro bias: the alignment's (0 without one); the accelerometer bias and the time
      offset: 0.

    ``yaw`` (rad) replaces the estimated yaw (the multi-start of :func:`fit.identify`).

    Returns ``(eta0 (NUISANCE_SIZE,), q_ref (4,), notes)`` with ``delta = 0`` (the attitude is
    ``q_ref``).
    """
    out = _start(drop, system, names, wind_free=wind_free, yaw=yaw)
    return out["eta0"], out["q_ref"], out["notes"]


def restart_values(drop: PreparedDrop, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """``(eta0, q_ref)`` of a prepared drop whose start estimate is redone with the initial
    yaw ``yaw`` (rad): the attitude turned about the vertical, the air-relative velocity
    turned with it (the yaw multi-start of :func:`fit.identify`)."""
    out = _start(drop.drop, drop.system, drop.names, wind_free=bool(drop.free[WIND].any()),
                 yaw=yaw)
    return out["eta0"], out["q_ref"]


def sensor_position_of(drop: DropTest) -> np.ndarray:
    """The accelerometer's position (3,), m, body axes, from O; zeros without ``accel``."""
    sig = drop.signals.get("accel")
    if sig is None or sig.sensor_position is None:
        return np.zeros(3)
    return np.asarray(sig.sensor_position, dtype=np.float64).copy()


def prepare_drop(drop: DropTest | str | os.PathLike, *, label: str | None = None,
                 signals: Iterable[str] | None = None,
                 sigma: Mapping[str, Any] | None = None, wind: bool = False,
                 refine_initial: bool = False, gyro_bias: bool = True,
                 accel_bias: bool = True, time_offset: bool = False) -> PreparedDrop:
    """Read (if a path) and prepare one drop: the signals to fit, their sigma, the nuisance
    start and which nuisance entries are free.

    Free nuisance entries: the attitude, rates and velocity when the file has no
    ``/initial_state`` (estimated by :func:`estimate_start`) or when ``refine_initial``; the
    position as well, but only when ``pos_ned`` is measured (position does not enter the
    dynamics); the wind when ``wind`` and ``vel_ned`` or ``pos_ned`` is measured (in a steady
    uniform wind the attitude motion does not depend on it); the gyro bias when
    ``gyro_bias`` and ``gyro`` is fitted; the accelerometer bias when ``accel_bias`` and
    ``accel`` is fitted; the inertial unit's time offset when ``time_offset``, an inertial
    signal and a GPS signal are fitted.

    Sigma: the file's ``sigma`` attribute, else ``sigma[name]`` given here, else
    :data:`fit.signals.DEFAULT_SIGMA`; a ``sigma`` given here overrides the file's.
    """
    import paradyn_jax as pj
    file = None
    if not isinstance(drop, DropTest):
        file = os.fspath(drop)
        drop = read_droptest(file)
    if label is None:
        label = os.path.basename(file) if file else "drop"
    available = [n for n in KNOWN_SIGNALS if n in drop.signals]
    if signals is None:
        names = tuple(available)
    else:
        wanted = check_names(signals)
        names = tuple(n for n in KNOWN_SIGNALS if n in wanted and n in drop.signals)
        if not names:
            raise FitError(f"{label}: none of the signals {', '.join(wanted)} is in the file "
                           f"(it has {', '.join(available)})")
    sig, source = {}, {}
    user = dict(sigma or {})
    for name in names:
        ncol = columns_of(name) or 1
        s = drop.signals[name].sigma
        src = "file"
        if name in user:
            s, src = user[name], "user"
        elif s is None:
            s, src = DEFAULT_SIGMA[name], "default"
        try:
            arr = np.broadcast_to(np.asarray(s, dtype=np.float64), (ncol,)).copy()
        except (TypeError, ValueError):
            raise FitError(f"{label}: sigma of {name} must be one number"
                           + (f" or {ncol}" if ncol > 1 else "") + f", got {s!r}") from None
        if not (np.all(np.isfinite(arr)) and np.all(arr > 0)):
            raise FitError(f"{label}: sigma of {name} must be finite and > 0, got {s!r}")
        sig[name], source[name] = arr, src
    system = pj.load_system(drop.config)
    free = np.zeros(NUISANCE_SIZE, dtype=bool)
    gps = "vel_ned" in names or "pos_ned" in names
    wind_free = bool(wind and gps)
    yaw_known, yaw_std = True, math.nan
    if drop.initial_state is None:
        start = _start(drop, system, names, wind_free=wind_free)
        eta0, q_ref, notes = start["eta0"], start["q_ref"], start["notes"]
        yaw_known, yaw_std = start["yaw_known"], start["yaw_std"]
        initial_from = "estimated"
    else:
        y0 = np.asarray(drop.initial_state, dtype=np.float64)
        q_ref = y0[6:10] / np.linalg.norm(y0[6:10])
        eta0 = np.zeros(NUISANCE_SIZE)
        eta0[RATES], eta0[VEL], eta0[POS] = y0[3:6], y0[0:3], y0[10:13]
        eta0[WIND] = np.asarray(system.wind_ned, dtype=np.float64)
        notes, initial_from = [], "file"
    if drop.initial_state is None or refine_initial:
        free[ATT] = free[RATES] = free[VEL] = True
        free[POS] = "pos_ned" in names
    if wind_free:
        free[WIND] = True
    elif wind:
        notes.append("wind not fitted: neither vel_ned nor pos_ned is measured")
    free[GYRO_BIAS] = gyro_bias and "gyro" in names
    free[ACCEL_BIAS] = accel_bias and "accel" in names
    inertial = "gyro" in names or "accel" in names
    if time_offset and inertial and gps:
        free[TIME_OFFSET] = True
    elif time_offset:
        notes.append("time offset not fitted: it needs an inertial signal (gyro, accel) and "
                     "a GPS one (pos_ned, vel_ned)")
    return PreparedDrop(label=label, file=file, drop=drop, system=system, names=names,
                        sigma=sig, sigma_source=source, eta0=eta0, q_ref=q_ref, free=free,
                        initial_from=initial_from, notes=notes,
                        sensor_position=sensor_position_of(drop), yaw_known=yaw_known,
                        yaw_std=yaw_std)
