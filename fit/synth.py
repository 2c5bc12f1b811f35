"""Synthetic drop tests: simulate a system tightly, sample it, add measurement noise and
dropouts, and record the truth (docs/droptest.md).

The noise is reproducible: each signal draws from its own stream seeded by ``(seed, the
signal's index in KNOWN_SIGNALS, purpose)``, so the noise of ``theta`` for a given seed does
not depend on which other signals are requested, and the dropout pattern does not depend on
the noise level.

Drops as they are really flown (format version 2): an inertial unit (``gyro``, ``accel`` at a
lever arm, each with a constant bias), a GPS (``pos_ned``, ``vel_ned``) at a lower rate, a
steady wind the file's ``/system`` does not know, and turbulence: a smooth random force and
moment on the body (:class:`Turbulence`), integrated by :func:`forced_vector_field`.
"""

from __future__ import annotations

import json
import os
from typing import Any, Iterable, Mapping

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from paradyn_jax.compiled import one_program
from paradyn_jax.eom import prepare_system, vector_field
from paradyn_jax.errors import SolveError, finite_number, positive_number
from paradyn_jax.kinematics import wrap_angle
from paradyn_jax.solver_config import REFERENCE, SolverConfig, resolve

from .droptest import DropTest, Signal
from .errors import FitError
from .signals import (DEFAULT_SIGMA, KNOWN_SIGNALS, WRAPPED_SIGNALS, check_names, columns_of,
                      model_signals)

#: Signals of a synthetic drop unless told otherwise.
DEFAULT_SIGNALS = ("theta", "phi", "psi", "p", "q", "r", "pos_ned", "vel_ned")

#: Names that ``nominal`` may set in the ``/system`` configuration (the first guess).
NOMINAL_KEYS = {"mu11": "added_mass", "mu33": "added_mass", "mu55": "added_mass",
                "mu15": "added_mass", "mu66": "added_mass", "Cmq": "canopy",
                "z_cp": "canopy"}

#: Signals a GPS records: sampled at ``gps_rate`` when one is given.
GPS_SIGNALS = ("pos_ned", "vel_ned")

#: Signals of an inertial unit, each with a constant bias (``gyro_bias``, ``accel_bias``).
IMU_SIGNALS = ("gyro", "accel")

_NOISE, _DROPOUT, _BIAS = 0, 1, 2
_TURBULENCE_STREAM = 1000     # the turbulence's stream: (seed, 1000), apart from every signal


class Turbulence(eqx.Module):
    """A smooth random generalised force on the body: body axes, moments about O.

    Each of the six components ``tau_i(t)`` (``F_x, F_y, F_z, M_x, M_y, M_z``) is a sum of
    ``K`` random sinusoids (random Fourier features of a Gaussian correlation)::

        tau_i(t) = a_i sqrt(2 / K) sum_k cos(omega_ik t + phase_ik),
        omega_ik ~ N(0, 1 / T^2),   phase_ik ~ U(0, 2 pi),

    a stationary process of RMS ``a_i`` whose correlation over the draws is
    ``exp(-tau^2 / (2 T^2))`` (``T`` the correlation time); infinitely differentiable in ``t``,
    so an adaptive solver steps over it like over the rest of the vector field.

    Attributes:
        amplitude: (6,) RMS of each component, N (force) and N m (moment).
        omega: (6, K) angular frequencies, rad/s.  phase: (6, K) phases, rad.
    """

    amplitude: Array
    omega: Array
    phase: Array

    @classmethod
    def random(cls, force: float, moment: float, time: float, modes: int, seed: int
               ) -> "Turbulence":
        """Draw one with force RMS ``force`` (N) along each body axis, moment RMS ``moment``
        (N m) about ``x_B`` and ``y_B`` and none about the symmetry axis (an axisymmetric
        canopy feels no gust torque about it), correlation time ``time`` (s), ``modes``
        sinusoids per component, from the stream ``(seed, 1000)``."""
        rng = np.random.default_rng([int(seed), _TURBULENCE_STREAM])
        omega = rng.standard_normal((6, int(modes))) / float(time)
        phase = rng.uniform(0.0, 2.0 * np.pi, (6, int(modes)))
        amplitude = np.array([force, force, force, moment, moment, 0.0], dtype=np.float64)
        return cls(jnp.asarray(amplitude), jnp.asarray(omega), jnp.asarray(phase))

    def __call__(self, t) -> Array:
        """``tau(t)``, (6,): force (N) and moment about O (N m), body axes."""
        k = self.omega.shape[-1]
        waves = jnp.cos(self.omega * t + self.phase)
        return self.amplitude * jnp.sqrt(2.0 / k) * jnp.sum(waves, axis=-1)


def forced_vector_field(t, y: Array, args) -> Array:
    """``dy/dt`` of docs/model.md with an extra generalised force ``tau_extra(t)`` on the body.

    ``args = (prepared, tau_extra)``: the :class:`paradyn_jax.eom.PreparedSystem` and a
    function of time giving (6,) force and moment about O, body axes (a :class:`Turbulence`).
    The force enters the equations of motion linearly, ``(M_B + A) nu_dot = ... + tau_extra``,
    so ``dy/dt = vector_field(t, y) + [(M_B + A)^-1 tau_extra(t); 0]``, in every formulation.
    """
    prepared, tau_extra = args
    nu_dot = prepared.inverse.matvec(tau_extra(t))
    return vector_field(t, y, prepared) + jnp.concatenate([nu_dot, jnp.zeros(7, y.dtype)])


@one_program
def _forced_rates(prepared, gust, ts: Array, ys: Array) -> Array:
    """:func:`forced_vector_field` at every saved state ``ys`` (T, 13) at times ``ts``."""
    return jax.vmap(lambda t, y: forced_vector_field(t, y, (prepared, gust)))(ts, ys)


def _vector3(name: str, value: Any) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise FitError(f"{name}: must be 3 finite numbers, got {value!r}")
    return arr


def _solver_keywords(deprecated: Mapping[str, Any]) -> dict:
    """The first release's ``solver``/``max_steps`` keywords (anything else is a
    ``TypeError``, as Python says of an unknown keyword)."""
    for key in deprecated:
        if key not in ("solver", "max_steps"):
            raise TypeError(f"synthesize() got an unexpected keyword argument {key!r}")
    return dict(deprecated)


def _config_name(source) -> str:
    """The ``name`` of a configuration dict or JSON file (``""`` when it has none or cannot
    be read; :func:`paradyn_jax.load_system` then says why)."""
    if isinstance(source, Mapping):
        return str(source.get("name", ""))
    try:
        with open(source, encoding="utf-8") as f:
            config = json.load(f)
    except (OSError, ValueError, RecursionError):
        return ""
    return str(config.get("name", "")) if isinstance(config, dict) else ""


def _finite(name: str, value: Any, *, positive: bool = False) -> float:
    """``value`` as a finite float (> 0 with ``positive``), or a one-line ``FitError``."""
    check = positive_number if positive else finite_number
    return check(name, value, FitError)


def _sigmas(names: tuple[str, ...], sigma: Mapping[str, Any] | None) -> dict[str, Any]:
    out: dict[str, Any] = {n: DEFAULT_SIGMA[n] for n in names}
    for key, value in (sigma or {}).items():
        if key not in KNOWN_SIGNALS:
            raise FitError(f"sigma {key!r}: unknown signal (known: "
                             f"{', '.join(KNOWN_SIGNALS)})")
        if key not in names:
            raise FitError(f"sigma {key!r}: not among the requested signals "
                             f"({', '.join(names)})")
        arr = np.asarray(value, dtype=np.float64)
        ncol = columns_of(key)
        if not (arr.ndim == 0 or (ncol is not None and arr.shape == (ncol,))):
            raise FitError(f"sigma {key!r}: must be a number"
                             + (f" or {ncol} numbers" if ncol else "") + f", got {value!r}")
        if not (np.all(np.isfinite(arr)) and np.all(arr >= 0)):
            raise FitError(f"sigma {key!r}: must be finite and >= 0, got {value!r}")
        out[key] = float(arr) if arr.ndim == 0 else arr
    return out


def _nominal_config(config: dict, nominal: Mapping[str, Any] | None) -> dict:
    config = json.loads(json.dumps(config))
    for key, value in (nominal or {}).items():
        if key not in NOMINAL_KEYS:
            raise FitError(f"nominal {key!r}: unknown (known: {', '.join(NOMINAL_KEYS)})")
        config[NOMINAL_KEYS[key]][key] = _finite(f"nominal {key}", value)
    return config


def synthesize(system, *, t1: float = 40.0, rate: float = 50.0, theta0_deg: float = 30.0,
               phi0_deg: float = 0.0, psi0_deg: float = 0.0,
               omega_B: Iterable[float] = (0.0, 0.0, 0.0),
               sigma: Mapping[str, Any] | None = None, dropout: float = 0.0,
               signals: Iterable[str] = DEFAULT_SIGNALS, seed: int = 0,
               include_initial_state: bool = True, nominal: Mapping[str, Any] | None = None,
               sensor_position: Iterable[float] | None = None,
               gyro_bias: Iterable[float] | None = None,
               accel_bias: Iterable[float] | None = None, gps_rate: float | None = None,
               wind_ned: Iterable[float] | None = None, turbulence: float = 0.0,
               turbulence_force: float | None = None, turbulence_moment: float | None = None,
               turbulence_time: float = 2.0, turbulence_modes: int = 8,
               title: str | None = None, created: str | None = None,
               config: SolverConfig | None = None, return_clean: bool = False,
               rtol: float | None = None, atol: float | None = None, **deprecated):
    """A synthetic drop test of ``system``.

    The release state is docs/model.md section 9 (air-relative velocity of O vertical at the
    steady descent speed), with attitude ``psi0, theta0, phi0`` (3-2-1 Euler, deg) and body rates
    ``omega_B`` (rad/s). The motion is integrated with tight tolerances, sampled at ``rate``
    from t = 0 to ``t1``, and each signal gets independent Gaussian noise of its ``sigma``
    (angles: on the angle itself, ``psi`` and ``phi`` then wrapped to (-pi, pi]). A fraction
    ``dropout`` of the samples of each signal (whole rows of a (N, 3) signal) is replaced by
    NaN, chosen at random per signal.

    Args:
        system: a :class:`paradyn_jax.System`, a configuration dict or a JSON path: the truth.
            A configuration's ``name`` is kept in the file's ``/system`` (a System has none).
        t1: duration, s.
        rate: sample rate, Hz (N = round(t1 rate) + 1 samples).
        theta0_deg, phi0_deg, psi0_deg: release attitude, deg.
        omega_B: release body rates (p, q, r), rad/s.
        sigma: name -> 1-sigma noise in the signal's units (a number, or 3 numbers for
            ``pos_ned`` / ``vel_ned``); overrides :data:`fit.signals.DEFAULT_SIGMA` (angles
            0.005 rad, rates 0.01 rad/s, position 0.5 m, velocity 0.1 m/s). 0 means no noise,
            and then the file records no sigma for that signal.
        dropout: fraction in [0, 1) of the samples of each signal set to NaN.
        signals: names from :data:`fit.signals.KNOWN_SIGNALS`.
        seed: non-negative integer seed of the noise and the dropouts.
        include_initial_state: write the true release state as ``/initial_state``.
        nominal: first-guess values written into the ``/system`` configuration in place of
            the truth (``mu11 mu33 mu55 mu15 mu66 Cmq z_cp``); default: ``/system`` is the true
            system.
        sensor_position: (3,) position of the accelerometer from O, body axes, m (default the
            store's, ``(0, 0, z_store)``); only with ``accel``.
        gyro_bias, accel_bias: (3,) constant biases of the inertial unit, rad/s and m/s^2,
            added to ``gyro`` / ``accel`` (default: random, each column one noise sigma times a
            standard normal draw of the stream ``(seed, index, 2)``; 0 for an exact signal).
        gps_rate: rate of the GPS signals ``pos_ned``, ``vel_ned``, Hz: a fix every
            ``rate / gps_rate`` samples (a whole number) from t = 0, NaN between fixes; the
            dropouts then take a fraction ``dropout`` of the fixes. Default: every sample.
        wind_ned: the steady wind of the simulation, NED, m/s (default the system's own).
            It is recorded in ``/truth`` but not in ``/system``, which keeps the system's own
            wind (a fit estimates it).
        turbulence: level of the turbulence, dimensionless: force RMS ``turbulence * m g``
            along each body axis and moment RMS ``turbulence * m g * D0 / 2`` about each
            lateral axis (0: none; 0.05 is moderate).
        turbulence_force, turbulence_moment: the RMS force (N) and moment (N m) directly, in
            place of what ``turbulence`` gives.
        turbulence_time: its correlation time, s.
        turbulence_modes: sinusoids per component (:class:`Turbulence`).
        title, created: file attributes (defaults: a description; now).
        config: the :class:`paradyn_jax.SolverConfig` of the integration (default
            :data:`paradyn_jax.solver_config.REFERENCE`: rtol 1e-10, atol 1e-12, 10^6 steps).
        return_clean: also return the noise-free signals.
        rtol, atol: shorthand for ``config.replace(rtol=..., atol=...)``.
        **deprecated: ``solver``, ``max_steps`` (the first release's keywords), folded into
            ``config`` with a ``DeprecationWarning``.

    Returns:
        the :class:`fit.droptest.DropTest`, or ``(drop, clean)`` with ``clean`` a dict
        name -> noise-free float64 array (no dropouts) when ``return_clean``. The truth
        (``drop.truth``) holds ``mu11 mu33 mu55 mu15 mu66 Cmq z_cp`` and ``formulation`` of
        the true system, ``initial_state`` (13,), the release ``theta0_deg phi0_deg psi0_deg
        omega_B``, ``seed``, ``dropout``, ``rtol atol solver`` and ``config`` (JSON of the
        true system, its wind the true one). A drop that uses any of the inertial-unit
        options (an IMU signal, ``gps_rate``, ``wind_ned``, turbulence) also records
        ``wind_ned`` (3,), ``rate``, ``gps_rate`` (0: every sample), ``turbulence_force``,
        ``turbulence_moment``, ``turbulence_time``, ``turbulence_modes`` (with turbulence also
        its draws ``turbulence_omega``, ``turbulence_phase`` (6, K), so that
        :func:`turbulence_of` rebuilds it exactly), ``sensor_position`` with ``accel``,
        ``gyro_bias`` with ``gyro`` and ``accel_bias`` with ``accel``. The measured IMU
        signals are the clean ones plus the bias plus the noise.

    Raises:
        fit.errors.FitError: a bad argument.
        paradyn_jax.errors.SolveError: a failed or non-finite solve.
    """
    import jax
    import paradyn_jax as pj

    if not jax.config.jax_enable_x64:
        raise FitError("synthesize computes in float64: call "
                         "jax.config.update('jax_enable_x64', True) first")
    config = resolve(config, REFERENCE, "synthesize", rtol=rtol, atol=atol,
                     **_solver_keywords(deprecated))
    name = ""
    if not isinstance(system, pj.System):
        name = _config_name(system)
        system = pj.load_system(system)
    t1 = _finite("t1", t1, positive=True)
    rate = _finite("rate", rate, positive=True)
    n = int(round(t1 * rate)) + 1
    if n < 10:
        raise FitError(f"t1 * rate: gives {n} samples, a drop needs at least 10")
    theta0 = _finite("theta0_deg", theta0_deg)
    phi0 = _finite("phi0_deg", phi0_deg)
    psi0 = _finite("psi0_deg", psi0_deg)
    omega = np.asarray(omega_B, dtype=np.float64)
    if omega.shape != (3,) or not np.all(np.isfinite(omega)):
        raise FitError(f"omega_B: must be 3 finite numbers (p, q, r) in rad/s, got "
                         f"{omega_B!r}")
    dropout = _finite("dropout", dropout)
    if not 0.0 <= dropout < 1.0:
        raise FitError(f"dropout: must be in [0, 1), got {dropout!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise FitError(f"seed: must be a non-negative integer, got {seed!r}")
    if isinstance(signals, str):
        signals = [s for s in signals.split(",") if s]
    names = check_names(signals)
    if not names:
        raise FitError("signals: at least one signal is needed")
    if len(set(names)) != len(names):
        raise FitError(f"signals: duplicate names in {', '.join(names)}")
    sigmas = _sigmas(names, sigma)

    # -- the inertial-unit options ---------------------------------------------------------
    if gps_rate is not None:
        gps_rate = _finite("gps_rate", gps_rate, positive=True)
        step = rate / gps_rate
        if gps_rate > rate or abs(step - round(step)) > 1e-9 * step:
            raise FitError(f"gps_rate: must divide rate = {rate:g} Hz a whole number of "
                           f"times, got {gps_rate:g} Hz")
        gps_step = int(round(step))
    else:
        gps_step = 1
    if "accel" in names:
        r_sensor = (np.array([0.0, 0.0, float(system.z_store)]) if sensor_position is None
                    else _vector3("sensor_position", sensor_position))
    elif sensor_position is not None:
        raise FitError("sensor_position: only with the accel signal")
    biases = {}
    for key, value in (("gyro", gyro_bias), ("accel", accel_bias)):
        if key in names:
            if value is None:
                rng = np.random.default_rng([int(seed), list(KNOWN_SIGNALS).index(key), _BIAS])
                value = np.broadcast_to(np.asarray(sigmas[key], np.float64), (3,)) * \
                    rng.standard_normal(3)
            biases[key] = _vector3(f"{key}_bias", value)
        elif value is not None:
            raise FitError(f"{key}_bias: only with the {key} signal")
    wind = None if wind_ned is None else _vector3("wind_ned", wind_ned)
    level = _finite("turbulence", turbulence)
    if level < 0:
        raise FitError(f"turbulence: must be >= 0, got {turbulence!r}")
    weight = float(system.mass * system.g)
    force = level * weight if turbulence_force is None else _finite("turbulence_force",
                                                                     turbulence_force)
    moment = (level * weight * float(system.D0) / 2 if turbulence_moment is None
              else _finite("turbulence_moment", turbulence_moment))
    if force < 0 or moment < 0:
        raise FitError(f"turbulence_force, turbulence_moment: must be >= 0, got {force!r}, "
                       f"{moment!r}")
    t_corr = _finite("turbulence_time", turbulence_time, positive=True)
    if (isinstance(turbulence_modes, bool) or not isinstance(turbulence_modes, (int, np.integer))
            or turbulence_modes < 1):
        raise FitError(f"turbulence_modes: must be a whole number >= 1, got "
                       f"{turbulence_modes!r}")
    turbulent = force > 0 or moment > 0
    extended = (bool(biases) or gps_rate is not None or wind is not None or turbulent
                or any(n in IMU_SIGNALS for n in names))

    file_system = system
    if wind is not None:
        system = pj.replace(system, wind_ned=wind)
    true_config = pj.to_config(system, name=name)
    file_config = _nominal_config(pj.to_config(file_system, name=name), nominal)

    ts = np.arange(n, dtype=np.float64) / rate
    y0 = pj.initial_state(system, theta0, phi0_deg=phi0, psi0_deg=psi0, omega_B=omega)
    gust = (Turbulence.random(force, moment, t_corr, int(turbulence_modes), seed)
            if turbulent else None)
    if gust is None:
        sol = pj.simulate(system, y0, ts, config=config, throw=False)
        ok, status, ys = bool(sol.ok), sol.status, sol.ys
        dys = None
    else:
        ys, ok, status = _solve_forced(system, gust, y0, ts, config)
        dys = _forced_rates(prepare_system(system), gust, jnp.asarray(ts), jnp.asarray(ys))
    if not ok:
        raise SolveError(f"synthesize: the solve failed ({status}); try a shorter t1 or "
                         f"looser tolerances")
    ys = np.asarray(ys, dtype=np.float64)
    if not np.all(np.isfinite(ys)):
        raise SolveError("synthesize: the trajectory is not finite")
    clean = {k: np.asarray(v, dtype=np.float64) for k, v in model_signals(
        system, ys, names, dys=dys,
        sensor_position=jnp.asarray(r_sensor) if "accel" in names else None).items()}

    out: dict[str, Signal] = {}
    for name in names:
        index = list(KNOWN_SIGNALS).index(name)
        noise_rng = np.random.default_rng([int(seed), index, _NOISE])
        drop_rng = np.random.default_rng([int(seed), index, _DROPOUT])
        values = clean[name].copy()
        if name in biases:
            values = values + biases[name]
        s = sigmas[name]
        noisy = np.any(np.asarray(s) > 0)
        if noisy:
            values = values + np.asarray(s) * noise_rng.standard_normal(values.shape)
            if name in WRAPPED_SIGNALS:
                values = np.array(wrap_angle(values), dtype=np.float64)
        if name in GPS_SIGNALS and gps_step > 1:
            fixes = np.arange(0, n, gps_step)
            values[np.setdiff1d(np.arange(n), fixes)] = np.nan
            k = int(round(dropout * fixes.size))
            if k:
                values[drop_rng.choice(fixes, size=k, replace=False)] = np.nan
        else:
            k = int(round(dropout * n))
            if k:
                values[drop_rng.choice(n, size=k, replace=False)] = np.nan
        out[name] = Signal.of(name, values, s if noisy else None,
                              sensor_position=r_sensor if name == "accel" else None)

    am = true_config["added_mass"]
    truth = {key: float(am[key]) for key in ("mu11", "mu33", "mu55", "mu15", "mu66")}
    truth.update(
        Cmq=float(true_config["canopy"]["Cmq"]), z_cp=float(true_config["canopy"]["z_cp"]),
        formulation=true_config["formulation"], initial_state=np.asarray(y0, np.float64),
        theta0_deg=theta0, phi0_deg=phi0, psi0_deg=psi0, omega_B=omega, seed=int(seed),
        dropout=dropout, rtol=float(config.rtol), atol=float(config.atol),
        solver=config.solver_name,
        config=json.dumps(true_config))
    if extended:
        truth.update(
            wind_ned=np.asarray(system.wind_ned, np.float64), rate=rate,
            gps_rate=0.0 if gps_rate is None else gps_rate,
            turbulence_force=force, turbulence_moment=moment, turbulence_time=t_corr,
            turbulence_modes=int(turbulence_modes) if turbulent else 0)
        if gust is not None:
            truth.update(turbulence_omega=np.asarray(gust.omega, np.float64),
                         turbulence_phase=np.asarray(gust.phase, np.float64))
        if "accel" in names:
            truth["sensor_position"] = r_sensor
        for key, bias in biases.items():
            truth[f"{key}_bias"] = bias
    if title is None:
        title = (f"synthetic drop of a system: theta0 {theta0:g} deg, "
                 f"phi0 {phi0:g} deg, psi0 {psi0:g} deg, {t1:g} s at {rate:g} Hz, seed {seed}")
    drop = DropTest(time=ts, signals=out, config=file_config,
                    initial_state=np.asarray(y0, np.float64) if include_initial_state else None,
                    truth=truth, title=title, source="synthetic", created=created)
    return (drop, clean) if return_clean else drop


def _solve_forced(system, gust: Turbulence, y0, ts, config: SolverConfig):
    """Integrate :func:`forced_vector_field` from ``y0`` at ``ts[0]``, saved at ``ts``, with
    the configuration's solver, step-size controller and step limit (``diffrax.diffeqsolve``
    directly: :func:`paradyn_jax.simulate` knows no extra force). Returns ``(ys, ok, status)``."""
    from paradyn_jax.simulate import result_name

    ts = jnp.asarray(ts)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(forced_vector_field), config.solver, t0=ts[0], t1=ts[-1],
        dt0=config.dt0, y0=jnp.asarray(y0), args=(prepare_system(system), gust),
        saveat=diffrax.SaveAt(ts=ts), stepsize_controller=config.stepsize_controller,
        max_steps=config.max_steps, throw=False)
    ok = bool(sol.result == diffrax.RESULTS.successful)
    return sol.ys, ok, result_name(sol.result)


def turbulence_of(truth: Mapping[str, Any]) -> Turbulence | None:
    """The :class:`Turbulence` a synthetic drop was flown in, from its ``/truth`` (``None``
    for a calm drop)."""
    if not truth.get("turbulence_modes"):
        return None
    force, moment = float(truth["turbulence_force"]), float(truth["turbulence_moment"])
    amplitude = np.array([force, force, force, moment, moment, 0.0])
    return Turbulence(jnp.asarray(amplitude), jnp.asarray(truth["turbulence_omega"]),
                      jnp.asarray(truth["turbulence_phase"]))


def synthesize_to_file(path: str | os.PathLike, system, **kwargs) -> DropTest:
    """:func:`synthesize` and write the result with :func:`fit.droptest.write_droptest`."""
    from .droptest import write_droptest
    drop = synthesize(system, **kwargs)
    write_droptest(path, drop)
    return drop
