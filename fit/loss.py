"""The weighted least-squares problem of identifying parameters from drop tests.

For drops ``k = 1..K`` with samples ``t_kj`` and measured signals ``y_ks(t_kj)`` (the names of
:data:`fit.signals.KNOWN_SIGNALS`), the residual vector stacks, for every known and measured
sample,

    r_ksj = w_ks(t_kj) * d(y_ks(t_kj), yhat_ks(t_kj; theta, eta_k)),     w = 1 / sigma_ks,

where ``yhat`` is :func:`fit.signals.model_signals` of a simulation of the system from the
drop's initial state, ``theta`` are the physical parameters shared by all drops (``mu11``,
``mu33``, ...) and ``eta_k`` the per-drop nuisance parameters (initial state, optionally a
steady wind). ``d = y - yhat`` in the signal's units; for angles (``theta phi psi tilt``, rad)
it is wrapped, ``d = atan2(sin(y - yhat), cos(y - yhat))``. A NaN sample (not measured) gets
weight 0 and contributes nothing. The cost is ``chi2 = sum r^2`` (dimensionless).

Everything the optimiser sees lives in *internal* coordinates, which map smoothly onto the
admissible set (see :class:`ParameterSpec`):

- added-mass ratios ``mu11 mu33 mu55 mu66`` and positive body numbers: ``mu = exp(x)`` (> 0);
- ``mu15``: ``K1 + A15 = c tanh(x)`` with ``c^2 = (m + A11)(Ixx + A55)``, so that the coupled
  (u, q) and (v, p) blocks of ``M_B + A`` stay positive definite
  (``(m + A11)(Ixx + A55) - (K1 + A15)^2 > 0``; the other blocks are positive with the ratios);
- everything else (``Cmq``, ``z_cp``, body ``z``): the value itself.

Per drop the 15 nuisance entries are: a rotation ``delta`` (3, rad, body axes) of the initial
attitude from a reference quaternion ``q_ref``, ``q0 = q_ref (x) (1, delta/2) / |.|``; the initial
body rates (p, q, r) (3, rad/s); the initial air-relative velocity of O in body axes
(u, v, w) (3, m/s); the initial position of O, NED (3, m); the steady wind, NED (3, m/s).
Which of them are free depends on what the file says and what it measures
(:func:`prepare_drop`).

The residuals and their Jacobian are computed together by forward-mode differentiation
(``jax.jacfwd`` through ``diffrax`` with ``ForwardMode``), one ``vmap`` over the drops that
share a system structure. A drop only depends on the shared parameters and on its own
nuisance entries, so each drop's Jacobian has ``P + (its free nuisance)`` columns, scattered
into the global one. The horizon ``T`` (s from each drop's first sample) is a traced argument:
samples after ``t_0 + T`` get weight 0 and the simulation stops at ``t_0 + T``, so every stage
of a horizon continuation runs the same compiled program.

A trial point whose simulation fails (max steps, a non-finite state, a non-finite residual)
gives every active residual of that drop the finite value :data:`FAIL_RESIDUAL` and a zero
Jacobian: a large, finite cost that a line search backs away from, never a NaN.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .droptest import DropTest, read_droptest
from .signals import DEFAULT_SIGMA, KNOWN_SIGNALS, columns_of

#: Signals that are angles, rad: their residuals are wrapped to (-pi, pi].
ANGLE_SIGNALS = frozenset({"theta", "phi", "psi", "tilt"})

#: The residual given to every active sample of a drop whose simulation failed (in sigma
#: units): a cost ``FAIL_RESIDUAL^2`` per sample, finite and far above any real misfit.
FAIL_RESIDUAL = 1.0e3

#: Names of the per-drop nuisance entries, in their order in a drop's nuisance vector.
NUISANCE_NAMES = ("att_x", "att_y", "att_z", "p0", "q0", "r0", "u0", "v0", "w0",
                  "x0", "y0", "z0", "wind_n", "wind_e", "wind_d")
NUISANCE_SIZE = len(NUISANCE_NAMES)
ATT, RATES, VEL, POS, WIND = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12),
                              slice(12, 15))

_LOG_NAMES = {"mu11", "mu33", "mu55", "mu66", "D0", "rho", "g"}
_IDENTITY_NAMES = {"Cmq", "z_cp"}
#: Scale of an identity-coordinate parameter for the identifiability measure: a standard
#: deviation above ``max(|value|, floor)`` means the data do not determine it.
_SCALE_FLOOR = {"Cmq": 0.01, "z_cp": 0.1}


class FitError(ValueError):
    """A fit that cannot be set up (unknown parameter, no usable signal...); one line."""


@dataclass(frozen=True)
class ParameterSpec:
    """How one shared physical parameter maps to its internal coordinate.

    Attributes:
        name: the :func:`paradyn_jax.replace` name (``mu11``, ``Cmq``, ``store_mass``...).
        kind: ``"log"`` (value = exp(x), > 0), ``"identity"`` (value = x) or ``"mu15"``
            (bounded so that ``M_B + A`` stays positive definite).
    """

    name: str
    kind: str

    @staticmethod
    def of(name: str, system) -> "ParameterSpec":
        from paradyn_jax.system import replaceable_names
        if name == "wind_ned":
            raise FitError("free wind_ned: the wind is a per-drop nuisance; use wind=True "
                           "(--wind) instead")
        if name not in replaceable_names(system):
            raise FitError(f"free parameter {name!r}: unknown; known: "
                           f"{', '.join(n for n in replaceable_names(system) if n != 'wind_ned')}")
        if name == "mu15":
            if system.formulation != "kirchhoff":
                raise FitError(f"free parameter mu15: the {system.formulation} formulation has "
                               f"no A15")
            return ParameterSpec(name, "mu15")
        if name in _LOG_NAMES or name.endswith(("_mass", "_Ixx", "_Izz")):
            return ParameterSpec(name, "log")
        return ParameterSpec(name, "identity")


def _mu15_bound(system):
    """``c = sqrt((m + A11)(Ixx + A55))``, kg m: ``|K1 + A15| < c`` keeps ``M_B + A`` positive
    definite (a hair inside, so the determinant never reaches 0 in floating point)."""
    import jax.numpy as jnp
    m, zs = system.mass, system.z_store
    A11 = system.mu11 * m
    A55 = system.mu55 * m * zs**2
    return jnp.sqrt((m + A11) * (system.Ixx + A55)) * (1.0 - 1e-9)


def apply_physical(system, specs: Sequence[ParameterSpec], xi):
    """The system with the shared parameters set from internal coordinates ``xi`` (P,).

    Returns ``(system, values)`` with ``values`` name -> physical value (jax scalars).
    Differentiable and jit-safe."""
    import jax.numpy as jnp
    import paradyn_jax as pj
    values = {}
    for i, spec in enumerate(specs):
        if spec.kind == "log":
            values[spec.name] = jnp.exp(xi[i])
        elif spec.kind == "identity":
            values[spec.name] = xi[i]
    if values:
        system = pj.replace(system, **values)
    for i, spec in enumerate(specs):
        if spec.kind == "mu15":
            c = _mu15_bound(system)
            mu15 = (c * jnp.tanh(xi[i]) - system.K1) / (system.mass * system.z_store)
            system = pj.replace(system, mu15=mu15)
            values["mu15"] = mu15
    return system, values


def physical_to_internal(system, specs: Sequence[ParameterSpec],
                         values: Mapping[str, float]) -> np.ndarray:
    """Internal coordinates of physical ``values`` (the inverse of :func:`apply_physical`).

    Raises:
        FitError: a value outside the admissible set (a ratio <= 0 on a log scale, a ``mu15``
            that breaks positive definiteness)."""
    import paradyn_jax as pj
    xi = np.zeros(len(specs))
    plain = {s.name: float(values[s.name]) for s in specs if s.kind != "mu15"}
    for i, spec in enumerate(specs):
        v = float(values[spec.name])
        if not math.isfinite(v):
            raise FitError(f"{spec.name}: first guess must be finite, got {v!r}")
        if spec.kind == "log":
            if not v > 0:
                raise FitError(f"{spec.name}: first guess must be > 0 (it is fitted on a log "
                               f"scale), got {v!r}")
            xi[i] = math.log(v)
        elif spec.kind == "identity":
            xi[i] = v
    for i, spec in enumerate(specs):
        if spec.kind == "mu15":
            s = pj.replace(system, **plain) if plain else system
            c = float(_mu15_bound(s))
            ratio = (float(values["mu15"]) * float(s.mass) * float(s.z_store)
                     + float(s.K1)) / c
            if not abs(ratio) < 1:
                raise FitError(f"mu15: first guess {values['mu15']!r} makes M_B + A "
                               f"indefinite")
            xi[i] = math.atanh(ratio)
    return xi


def parameter_scale(spec: ParameterSpec, value: float) -> float:
    """Scale of the internal coordinate for the identifiability measure: 1 for log and
    ``mu15`` coordinates (a relative change), ``max(|value|, floor)`` for identity ones."""
    if spec.kind != "identity":
        return 1.0
    floor = _SCALE_FLOOR.get(spec.name, 0.1)
    return max(abs(value), floor)


# -- quaternions --------------------------------------------------------------------------

def quat_multiply(a, b):
    """Hamilton product ``a (x) b`` of scalar-first quaternions (jax or NumPy arrays)."""
    import jax.numpy as jnp
    xp = jnp if not isinstance(a, np.ndarray) or not isinstance(b, np.ndarray) else np
    a0, a1, a2, a3 = a[0], a[1], a[2], a[3]
    b0, b1, b2, b3 = b[0], b[1], b[2], b[3]
    return xp.stack([a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
                     a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                     a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
                     a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0])


def _quat_from_euler_np(psi, theta, phi) -> np.ndarray:
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    return np.array([cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
                     cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr])


def _rotation_np(q) -> np.ndarray:
    q0, q1, q2, q3 = np.asarray(q) / np.linalg.norm(q)
    return np.array([
        [q0**2 + q1**2 - q2**2 - q3**2, 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)],
        [2 * (q1 * q2 + q0 * q3), q0**2 - q1**2 + q2**2 - q3**2, 2 * (q2 * q3 - q0 * q1)],
        [2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), q0**2 - q1**2 - q2**2 + q3**2]])


def initial_state_from_nuisance(eta, q_ref):
    """The (13,) state at the first sample from a nuisance vector ``eta`` (15,) and the
    reference attitude ``q_ref`` (4,): ``(u, v, w, p, q, r, q0..q3, x, y, z)``."""
    import jax.numpy as jnp
    half = 0.5 * eta[ATT]
    dq = jnp.concatenate([jnp.ones((1,), eta.dtype), half])
    q = quat_multiply(q_ref, dq)
    q = q / jnp.sqrt(jnp.sum(q**2))
    return jnp.concatenate([eta[VEL], eta[RATES], q, eta[POS]])


# -- preparing one drop -------------------------------------------------------------------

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
    q_ref = _quat_from_euler_np(ps, th, ph)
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
    R = _rotation_np(q_ref)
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
        wanted = [s for s in signals]
        for s in wanted:
            if s not in KNOWN_SIGNALS:
                raise FitError(f"signal {s!r}: unknown (known: {', '.join(KNOWN_SIGNALS)})")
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
        arr = np.broadcast_to(np.asarray(s, dtype=np.float64), (ncol,)).copy()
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


# -- the problem --------------------------------------------------------------------------

@dataclass
class _Group:
    """Drops that share a system structure (one ``vmap``)."""

    members: list           # indices into Problem.drops
    names: tuple            # union of the fitted signals
    n_max: int              # padded sample count
    rows: int               # residuals per drop (padded layout)
    data: dict              # stacked arrays (jax-ready NumPy)
    systems: Any            # stacked System pytree
    gather: np.ndarray      # (K, P + 15) index into x_ext, or -1 for a fixed entry
    basis: np.ndarray       # (K, P + 15, L) one-hot columns of the free entries
    columns: np.ndarray     # (K, L) global column of each local column (n_x for padding)


class Problem:
    """The fit of shared physical parameters and per-drop nuisance parameters.

    Args:
        drops: :class:`fit.droptest.DropTest` objects or paths (or :class:`PreparedDrop`).
        free: names of the shared physical parameters (``paradyn_jax.replace`` names).
        guess: name -> first guess (default: the first drop's configuration).
        signals, sigma, wind, refine_initial: see :func:`prepare_drop`.
        rtol, atol, solver, max_steps: of the simulations (``paradyn_jax.simulate``).

    Attributes:
        specs: the :class:`ParameterSpec` of each free name.
        drops: the :class:`PreparedDrop` list.
        x0: (n_x,) internal start: the P physical coordinates, then each drop's free nuisance
            entries in :data:`NUISANCE_NAMES` order.
        nuisance_columns: per drop, the global indices of its free nuisance entries.
        n_data: number of measured (finite) samples times columns, the length of the active
            residual vector over the full record.
    """

    def __init__(self, drops, free: Sequence[str] = ("mu11", "mu33"), *,
                 guess: Mapping[str, float] | None = None,
                 signals: Iterable[str] | None = None, sigma: Mapping[str, Any] | None = None,
                 wind: bool = False, refine_initial: bool = False, rtol: float = 1e-6,
                 atol: float = 1e-8, solver: str = "tsit5", max_steps: int = 20_000,
                 labels: Sequence[str] | None = None):
        import jax
        if not jax.config.jax_enable_x64:
            raise FitError("the fit computes in float64: call "
                           "jax.config.update('jax_enable_x64', True) first")
        drops = list(drops)
        if not drops:
            raise FitError("no drop to fit")
        free = [f for f in free]
        if len(set(free)) != len(free):
            raise FitError(f"free: duplicate names in {', '.join(free)}")
        if not free:
            raise FitError("free: at least one physical parameter is needed")
        prepared = []
        seen = {}
        for k, d in enumerate(drops):
            if isinstance(d, PreparedDrop):
                prepared.append(d)
                continue
            lab = labels[k] if labels is not None else None
            p = prepare_drop(d, label=lab, signals=signals, sigma=sigma, wind=wind,
                             refine_initial=refine_initial)
            if p.file is None and lab is None:
                p.label = f"drop{k + 1}"
            if p.label in seen:
                seen[p.label] += 1
                p.label = f"{p.label}#{seen[p.label]}"
            else:
                seen[p.label] = 1
            prepared.append(p)
        self.drops: list[PreparedDrop] = prepared
        base = prepared[0].system
        self.specs = [ParameterSpec.of(name, base) for name in free]
        self.names = list(free)
        nominal = {}
        for name in free:
            nominal[name] = _system_value(base, name)
        self.nominal = nominal
        self.guess = dict(nominal)
        for key, value in (guess or {}).items():
            if key not in free:
                raise FitError(f"guess {key!r}: not a free parameter ({', '.join(free)})")
            self.guess[key] = float(value)
        self.rtol, self.atol, self.solver, self.max_steps = rtol, atol, solver, int(max_steps)
        P = len(self.specs)
        self.n_phys = P
        # Global layout: physical first, then each drop's free nuisance entries.
        cols, offset = [], P
        for p in prepared:
            n = int(p.free.sum())
            cols.append(np.arange(offset, offset + n))
            offset += n
        self.nuisance_columns = cols
        self.n_x = offset
        xi0 = physical_to_internal(base, self.specs, self.guess)
        self.x0 = np.concatenate([xi0] + [p.eta0[p.free] for p in prepared])
        self.n_data = int(sum(_count_finite(p) for p in prepared))
        self._build_groups()
        self._arrays_device = None

    # -- layout ---------------------------------------------------------------------------
    def x_from(self, phys: Mapping[str, float] | None = None,
               etas: Sequence[np.ndarray] | None = None) -> np.ndarray:
        """An internal vector from physical values (missing: the guess) and per-drop nuisance
        vectors (15,) (missing: the drops' start estimates)."""
        values = dict(self.guess)
        values.update(phys or {})
        parts = [physical_to_internal(self.drops[0].system, self.specs, values)]
        for k, p in enumerate(self.drops):
            eta = p.eta0 if etas is None or etas[k] is None else np.asarray(etas[k])
            parts.append(eta[p.free])
        return np.concatenate(parts)

    def nuisance(self, x: np.ndarray, k: int) -> np.ndarray:
        """Drop ``k``'s full nuisance vector (15,) at the internal point ``x``."""
        p = self.drops[k]
        eta = p.eta0.copy()
        eta[p.free] = np.asarray(x)[self.nuisance_columns[k]]
        return eta

    def initial_state(self, x: np.ndarray, k: int) -> np.ndarray:
        """Drop ``k``'s (13,) initial state at the internal point ``x``."""
        import jax.numpy as jnp
        eta = self.nuisance(x, k)
        return np.asarray(initial_state_from_nuisance(jnp.asarray(eta),
                                                      jnp.asarray(self.drops[k].q_ref)))

    def physical(self, x: np.ndarray) -> dict:
        """name -> physical value at the internal point ``x``."""
        import jax.numpy as jnp
        _, vals = apply_physical(self.drops[0].system, self.specs,
                                 jnp.asarray(np.asarray(x)[:self.n_phys]))
        return {k: float(v) for k, v in vals.items()}

    def physical_jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d(physical values)/d(internal physical coordinates)`` (P, P) at ``x``."""
        import jax
        import jax.numpy as jnp

        def f(xi):
            _, vals = apply_physical(self.drops[0].system, self.specs, xi)
            return jnp.stack([vals[s.name] for s in self.specs])
        return np.asarray(jax.jacfwd(f)(jnp.asarray(np.asarray(x)[:self.n_phys])))

    @property
    def duration(self) -> float:
        """The longest record, s from its first sample."""
        return max(p.drop.duration for p in self.drops)

    def _build_groups(self):
        import jax
        import jax.numpy as jnp
        P = self.n_phys
        by_struct: dict = {}
        for k, p in enumerate(self.drops):
            treedef = jax.tree_util.tree_structure(p.system)
            key = (str(treedef), tuple(np.shape(leaf) for leaf in jax.tree.leaves(p.system)))
            by_struct.setdefault(key, []).append(k)
        self.groups = []
        for members in by_struct.values():
            names = tuple(n for n in KNOWN_SIGNALS
                          if any(n in self.drops[k].names for k in members))
            n_max = max(self.drops[k].drop.n_samples for k in members)
            K = len(members)
            time = np.zeros((K, n_max))
            data = {"time": time, "q_ref": np.zeros((K, 4)),
                    "eta0": np.zeros((K, NUISANCE_SIZE))}
            for name in names:
                shape = (K, n_max) if columns_of(name) is None else (K, n_max, 3)
                data[f"y_{name}"] = np.zeros(shape)
                data[f"w_{name}"] = np.zeros(shape)
            L = P + max(int(self.drops[k].free.sum()) for k in members)
            gather = -np.ones((K, P + NUISANCE_SIZE), dtype=np.int64)
            basis = np.zeros((K, P + NUISANCE_SIZE, L))
            columns = np.full((K, L), self.n_x, dtype=np.int64)
            for i, k in enumerate(members):
                p = self.drops[k]
                n = p.drop.n_samples
                time[i, :n] = p.time
                time[i, n:] = p.time[-1]
                data["q_ref"][i] = p.q_ref
                data["eta0"][i] = p.eta0
                for name in p.names:
                    y = p.values(name)
                    ok = np.isfinite(y)
                    w = np.where(ok, 1.0, 0.0)
                    w = w / (p.sigma[name] if y.ndim == 2 else p.sigma[name][0])
                    data[f"y_{name}"][i, :n] = np.where(ok, y, 0.0)
                    data[f"w_{name}"][i, :n] = w
                local = list(range(P)) + [P + j for j in np.flatnonzero(p.free)]
                glob = list(range(P)) + list(self.nuisance_columns[k])
                for l, (j, g) in enumerate(zip(local, glob)):
                    gather[i, j] = g
                    basis[i, j, l] = 1.0
                    columns[i, l] = g
            rows = sum(n_max * (columns_of(n) or 1) for n in names)
            systems = jax.tree.map(lambda *leaves: jnp.stack(leaves),
                                   *[self.drops[k].system for k in members])
            self.groups.append(_Group(members=members, names=names, n_max=n_max, rows=rows,
                                      data=data, systems=systems, gather=gather, basis=basis,
                                      columns=columns))

    # -- the model ------------------------------------------------------------------------
    @property
    def layout(self) -> "_Layout":
        """The static description of the problem (hashable): equal layouts share one
        compiled program, whatever the data."""
        return _Layout(specs=tuple(self.specs), n_phys=self.n_phys, n_x=self.n_x,
                       groups=tuple((g.names, g.n_max) for g in self.groups),
                       rtol=float(self.rtol), atol=float(self.atol), solver=self.solver,
                       max_steps=self.max_steps)

    @property
    def arrays(self) -> list:
        """The data of the problem, a pytree of arrays (one dict per group)."""
        return [{"data": g.data, "systems": g.systems, "gather": g.gather, "basis": g.basis,
                 "columns": g.columns} for g in self.groups]

    def _horizon(self, horizon):
        return self.duration + 1.0 if horizon is None else float(horizon)

    def evaluate(self, x, horizon: float | None = None) -> dict:
        """Residuals and Gauss-Newton quantities at the internal point ``x`` over the first
        ``horizon`` seconds of each drop (default: the whole record), from one jit-compiled
        program, shared by every problem of the same :attr:`layout` (compiled on first use).

        Returns a dict of NumPy arrays: ``value`` (the normalised cost ``chi2 / (2 n)``),
        ``grad`` (its gradient ``J^T r / n``, (n_x,)), ``chi2 = sum r^2``, ``n_active``
        (samples in the horizon, ``n``), ``r`` (residuals, padded layout), ``JtJ``
        ((n_x, n_x), the Gauss-Newton matrix = Fisher information), ``Jtr``, ``ok`` (per
        drop, in :meth:`drop_order`), ``used`` (which residual rows carry data), ``pred``
        (per group, name -> (K, N[, 3]) predictions), ``J`` (per group, the local Jacobians
        (K, rows, L); :meth:`jacobian` assembles the global one)."""
        import jax
        import jax.numpy as jnp
        if self._arrays_device is None:
            self._arrays_device = jax.tree.map(jnp.asarray, self.arrays)
        out = _evaluate_jit(self.layout, self._arrays_device,
                            jnp.asarray(x, dtype=jnp.float64),
                            jnp.asarray(self._horizon(horizon), jnp.float64))
        return jax.tree.map(np.asarray, out)

    def jacobian(self, out: Mapping) -> np.ndarray:
        """The global Jacobian ``dr/dx`` (rows of ``out["r"]``, n_x) from :meth:`evaluate`'s
        per-drop blocks."""
        blocks = []
        for gi, g in enumerate(self.groups):
            J = np.asarray(out["J"][gi])                       # (K, M, L)
            K, M, L = J.shape
            full = np.zeros((K, M, self.n_x + 1))
            for i in range(K):
                full[i][:, g.columns[i]] += J[i]
            blocks.append(full[:, :, :self.n_x].reshape(K * M, self.n_x))
        return np.concatenate(blocks, axis=0)

    def residual_fn(self, horizon: float | None = None):
        """A jax function ``x -> r`` (residuals only, padded layout; for checks). Not
        jitted."""
        import jax.numpy as jnp
        layout, arrays = self.layout, self.arrays
        h = jnp.asarray(self._horizon(horizon))

        def fn(x):
            x_ext = jnp.concatenate([x, jnp.zeros((1,), x.dtype)])
            return jnp.concatenate([
                _group_eval(layout, gi, arrays[gi], x_ext, h, False)[0].reshape(-1)
                for gi in range(len(layout.groups))])
        return fn

    def drop_order(self) -> list[int]:
        """Drop indices in the order their rows appear in ``r`` / ``J`` and ``ok``."""
        return [k for g in self.groups for k in g.members]

    def row_blocks(self) -> list[tuple[int, slice]]:
        """``(drop index, rows)`` for each drop's block of the residual vector."""
        out, start = [], 0
        for g in self.groups:
            for k in g.members:
                out.append((k, slice(start, start + g.rows)))
                start += g.rows
        return out

    def unpack_rows(self, k: int, rows: np.ndarray) -> dict:
        """Split drop ``k``'s block of a residual-layout vector into name -> (N,) / (N, 3)."""
        for g in self.groups:
            if k in g.members:
                out, start = {}, 0
                n = self.drops[k].drop.n_samples
                for name in g.names:
                    c = columns_of(name)
                    size = g.n_max * (c or 1)
                    block = np.asarray(rows[start:start + size])
                    block = block.reshape((g.n_max,) if c is None else (g.n_max, c))[:n]
                    if name in self.drops[k].names:
                        out[name] = block
                    start += size
                return out
        raise IndexError(k)

    def predictions(self, out: Mapping, k: int) -> dict:
        """Drop ``k``'s predicted signals (name -> (N,) / (N, 3)) from :meth:`evaluate`."""
        for gi, g in enumerate(self.groups):
            if k in g.members:
                i = g.members.index(k)
                n = self.drops[k].drop.n_samples
                return {name: np.asarray(out["pred"][gi][name][i][:n])
                        for name in self.drops[k].names}
        raise IndexError(k)


@dataclass(frozen=True)
class _Layout:
    """Static (hashable) description of a problem: the jit cache key of :func:`_evaluate`."""

    specs: tuple
    n_phys: int
    n_x: int
    groups: tuple          # per group: (signal names, padded sample count)
    rtol: float
    atol: float
    solver: str
    max_steps: int


def _drop_residual(layout: _Layout, names: tuple, z, data, system, horizon):
    """Weighted residuals of one drop (rows,) and ``(ok, used, predictions)`` at the full
    local vector ``z = (physical internal (P), nuisance (15))``, over ``horizon`` s."""
    import diffrax
    import jax.numpy as jnp
    import paradyn_jax as pj
    from .signals import model_signals
    P = layout.n_phys
    system, _ = apply_physical(system, layout.specs, z[:P])
    eta = z[P:]
    system = pj.replace(system, wind_ned=eta[WIND])
    y0 = initial_state_from_nuisance(eta, data["q_ref"])
    t = data["time"]
    t_end = t[0] + horizon
    ts = jnp.minimum(t, t_end)
    sol = pj.simulate(system, y0, ts, rtol=layout.rtol, atol=layout.atol,
                      solver=layout.solver, max_steps=layout.max_steps, throw=False,
                      adjoint=diffrax.ForwardMode())
    pred = model_signals(system, sol.ys, names)
    active = t <= t_end
    parts, weights = [], []
    for name in names:
        w = data[f"w_{name}"]
        a = active if w.ndim == 1 else active[:, None]
        w = jnp.where(a, w, 0.0)
        d = data[f"y_{name}"] - pred[name]
        if name in ANGLE_SIGNALS:
            d = jnp.arctan2(jnp.sin(d), jnp.cos(d))
        used = w > 0
        parts.append(jnp.where(used, d * w, 0.0).ravel())
        weights.append(used.ravel())
    r = jnp.concatenate(parts)
    used = jnp.concatenate(weights)
    ok = sol.ok & jnp.all(jnp.isfinite(r))
    r = jnp.where(ok, r, jnp.where(used, FAIL_RESIDUAL, 0.0))
    return r, (ok, used, pred)


def _group_eval(layout: _Layout, gi: int, arrays, x_ext, horizon, jacobian: bool):
    """Residuals (K, rows) and, when ``jacobian``, local Jacobians (K, rows, L) of the drops of
    group ``gi`` (forward mode: ``jax.jacfwd`` over the drop's free columns)."""
    import jax
    import jax.numpy as jnp
    names = layout.groups[gi][0]
    gather = arrays["gather"]
    base = jnp.concatenate([jnp.zeros((gather.shape[0], layout.n_phys), x_ext.dtype),
                            arrays["data"]["eta0"]], axis=1)
    Z = jnp.where(gather >= 0, x_ext[jnp.maximum(gather, 0)], base)

    def one(a):
        z, basis, d, system = a

        def f(c):
            r, aux = _drop_residual(layout, names, z + basis @ c, d, system, horizon)
            return r, (r, aux)
        if jacobian:
            J, (r, aux) = jax.jacfwd(f, has_aux=True)(jnp.zeros(basis.shape[1], z.dtype))
            J = jnp.where(aux[0] & jnp.isfinite(J), J, 0.0)
        else:
            r, (_, aux) = f(jnp.zeros(basis.shape[1], z.dtype))
            J = None
        return r, J, aux

    # lax.map, not vmap: under vmap the solver's while loop would get a batched predicate
    # and select over every carry (the whole save buffer) at each step.
    return jax.lax.map(one, (Z, arrays["basis"], arrays["data"], arrays["systems"]))


def _evaluate(layout: _Layout, arrays, x, horizon):
    """All residuals, the Gauss-Newton matrix ``J^T J``, ``J^T r``, the normalised cost
    ``chi2 / (2 n)`` and its gradient. The global Jacobian is never formed: drop ``k`` adds
    ``E_k^T (J_k^T J_k) E_k`` with ``E_k`` the one-hot map of its local columns."""
    import jax.numpy as jnp
    n1 = layout.n_x + 1
    x_ext = jnp.concatenate([x, jnp.zeros((1,), x.dtype)])
    F = jnp.zeros((n1, n1), x.dtype)
    b = jnp.zeros((n1,), x.dtype)
    rs, oks, useds, preds, Js = [], [], [], [], []
    for gi in range(len(layout.groups)):
        r, J, (ok, used, pred) = _group_eval(layout, gi, arrays[gi], x_ext, horizon, True)
        Js.append(J)
        cols = arrays[gi]["columns"]                               # (K, L)
        JtJ = jnp.einsum("kml,kmn->kln", J, J)
        Jtr = jnp.einsum("kml,km->kl", J, r)
        F = F.at[cols[:, :, None], cols[:, None, :]].add(JtJ)
        b = b.at[cols].add(Jtr)
        rs.append(r.reshape(-1))
        oks.append(ok)
        useds.append(used.reshape(-1))
        preds.append(pred)
    r = jnp.concatenate(rs)
    used = jnp.concatenate(useds)
    n_active = jnp.maximum(jnp.sum(used), 1)
    chi2 = jnp.sum(r**2)
    return {"value": 0.5 * chi2 / n_active, "grad": b[:-1] / n_active, "chi2": chi2,
            "n_active": n_active, "r": r, "JtJ": F[:-1, :-1], "Jtr": b[:-1],
            "ok": jnp.concatenate(oks), "used": used, "pred": preds, "J": Js}


class _LazyJit:
    """``jax.jit(_evaluate, static_argnums=0)``, built on first use (importing this module
    does not import jax)."""

    def __init__(self):
        self._fn = None

    def __call__(self, *args):
        if self._fn is None:
            import jax
            self._fn = jax.jit(_evaluate, static_argnums=0)
        return self._fn(*args)


_evaluate_jit = _LazyJit()


def _count_finite(p: PreparedDrop) -> int:
    return int(sum(np.isfinite(p.values(n)).sum() for n in p.names))


def _system_value(system, name: str) -> float:
    """The current value of a :func:`paradyn_jax.replace` name in ``system``."""
    if hasattr(system, name) and name in ("mu11", "mu33", "mu55", "mu15", "mu66", "D0", "Cmq",
                                          "z_cp", "rho", "g"):
        return float(getattr(system, name))
    body, _, quantity = name.rpartition("_")
    i = system.body_names.index(body)
    return float(getattr(system, f"body_{quantity}")[i])
