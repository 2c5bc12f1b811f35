"""One drop made ready for the fit: the signals and their weights, the first estimate of the
initial state, and which per-drop nuisance entries (:data:`fit.parameters.NUISANCE_NAMES`)
are free.

A file with ``/initial_state`` gives the start; otherwise :func:`estimate_start` estimates it
from the first samples of the signals (straight-line fits through the first ~0.25 s), and the
fit adjusts it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np

from .droptest import DropTest, read_droptest
from .errors import FitError
from .parameters import ATT, NUISANCE_SIZE, POS, RATES, VEL, WIND
from .signals import DEFAULT_SIGMA, KNOWN_SIGNALS, check_names, columns_of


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
        eta0: (15,) nuisance start values; ``q_ref`` (4,) the reference attitude.
        free: (15,) bool, which nuisance entries are fitted.
        initial_from: ``"file"`` (the file's /initial_state) or ``"estimated"``.
        notes: what was estimated from which signal.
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


def estimate_start(drop: DropTest, system, names: Iterable[str]) -> tuple[np.ndarray,
                                                                          np.ndarray, list]:
    """A first estimate of the state at ``time[0]`` from the first samples of the signals.

    - attitude: 3-2-1 Euler angles from straight-line fits through the first ~0.25 s of
      ``psi``, ``theta``, ``phi`` (a missing one is 0; with only ``tilt``, theta = tilt);
    - body rates: the first ``p, q, r``; where missing, from the Euler-angle slopes,
      ``p = phi' - psi' sin(theta)``, ``q = theta' cos(phi) + psi' cos(theta) sin(phi)``,
      ``r = -theta' sin(phi) + psi' cos(theta) cos(phi)``;
    - air-relative velocity: ``R^T (v_ned - wind)`` from the first ``vel_ned``, else from the
      slope of ``pos_ned``, else steady vertical descent at ``V_e`` (docs/model.md section 7);
    - position: the first ``pos_ned``, else 0.

    Returns ``(eta0 (15,), q_ref (4,), notes)`` with ``delta = 0`` (the attitude is ``q_ref``)
    and the wind of the configuration.
    """
    import paradyn_jax as pj
    from paradyn_jax.kinematics import quaternion_from_euler, rotation_matrix
    names = set(names)
    t = np.asarray(drop.time, dtype=np.float64)
    notes = []

    def fit(name, unwrap=False, column=None):
        if name not in names:
            return None
        y = np.asarray(drop.signals[name].values, dtype=np.float64)
        if column is not None:
            y = y[:, column]
        return _value_and_slope(t, y, unwrap=unwrap)

    psi, theta, phi = fit("psi", unwrap=True), fit("theta"), fit("phi")
    if theta is None and "tilt" in names:
        theta = fit("tilt")
        notes.append("attitude: theta from tilt (phi = psi = 0)")
    euler = [(0.0, 0.0) if a is None else a for a in (psi, theta, phi)]
    (ps, dps), (th, dth), (ph, dph) = euler
    q_ref = np.asarray(quaternion_from_euler(ps, th, ph), dtype=np.float64)
    rates = []
    from_angles = (dph - dps * math.sin(th),
                   dth * math.cos(ph) + dps * math.cos(th) * math.sin(ph),
                   -dth * math.sin(ph) + dps * math.cos(th) * math.cos(ph))
    for i, name in enumerate("pqr"):
        est = fit(name)
        rates.append(from_angles[i] if est is None else est[0])
        if est is None:
            notes.append(f"{name}0 from Euler-angle slopes")
    wind = np.asarray(system.wind_ned, dtype=np.float64)
    R = np.asarray(rotation_matrix(q_ref), dtype=np.float64)
    v_ned = None
    if "vel_ned" in names:
        cols = [fit("vel_ned", column=c) for c in range(3)]
        if all(c is not None for c in cols):
            v_ned = np.array([c[0] for c in cols])
    if v_ned is None and "pos_ned" in names:
        cols = [fit("pos_ned", column=c) for c in range(3)]
        if all(c is not None for c in cols):
            v_ned = np.array([c[1] for c in cols])
            notes.append("velocity from the slope of pos_ned")
    if v_ned is None:
        V_e = float(pj.descent_speed(system))
        v_ned = np.array([0.0, 0.0, V_e]) + wind
        notes.append(f"velocity: steady vertical descent at V_e = {V_e:.3f} m/s")
    V_B = R.T @ (v_ned - wind)
    pos = np.zeros(3)
    if "pos_ned" in names:
        cols = [fit("pos_ned", column=c) for c in range(3)]
        if all(c is not None for c in cols):
            pos = np.array([c[0] for c in cols])
    eta0 = np.concatenate([np.zeros(3), rates, V_B, pos, wind])
    return eta0, q_ref, notes


def prepare_drop(drop: DropTest | str | os.PathLike, *, label: str | None = None,
                 signals: Iterable[str] | None = None,
                 sigma: Mapping[str, Any] | None = None, wind: bool = False,
                 refine_initial: bool = False) -> PreparedDrop:
    """Read (if a path) and prepare one drop: the signals to fit, their sigma, the nuisance
    start and which nuisance entries are free.

    Free nuisance entries: the attitude, rates and velocity when the file has no
    ``/initial_state`` (estimated by :func:`estimate_start`) or when ``refine_initial``; the
    position as well, but only when ``pos_ned`` is measured (position does not enter the
    dynamics); the wind when ``wind`` and ``vel_ned`` or ``pos_ned`` is measured (in a steady
    uniform wind the attitude motion does not depend on it).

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
    if drop.initial_state is None:
        eta0, q_ref, notes = estimate_start(drop, system, names)
        initial_from = "estimated"
    else:
        y0 = np.asarray(drop.initial_state, dtype=np.float64)
        q_ref = y0[6:10] / np.linalg.norm(y0[6:10])
        eta0 = np.concatenate([np.zeros(3), y0[3:6], y0[0:3], y0[10:13],
                               np.asarray(system.wind_ned, dtype=np.float64)])
        notes, initial_from = [], "file"
    if drop.initial_state is None or refine_initial:
        free[ATT] = free[RATES] = free[VEL] = True
        free[POS] = "pos_ned" in names
    if wind and ("vel_ned" in names or "pos_ned" in names):
        free[WIND] = True
    elif wind:
        notes.append("wind not fitted: neither vel_ned nor pos_ned is measured")
    return PreparedDrop(label=label, file=file, drop=drop, system=system, names=names,
                        sigma=sig, sigma_source=source, eta0=eta0, q_ref=q_ref, free=free,
                        initial_from=initial_from, notes=notes)
