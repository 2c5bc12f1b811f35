"""Synthetic drop tests: simulate a system tightly, sample it, add measurement noise and
dropouts, and record the truth (docs/droptest.md).

The noise is reproducible: each signal draws from its own stream seeded by ``(seed, the
signal's index in KNOWN_SIGNALS, purpose)``, so the noise of ``theta`` for a given seed does
not depend on which other signals are requested, and the dropout pattern does not depend on
the noise level.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any, Iterable, Mapping

import numpy as np

from paradyn_jax.errors import SolveError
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

_NOISE, _DROPOUT = 0, 1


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
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise FitError(f"{name}: must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise FitError(f"{name}: must be finite, got {value!r}")
    if positive and not x > 0:
        raise FitError(f"{name}: must be > 0, got {value!r}")
    return x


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
        t1: duration, s. rate: sample rate, Hz (N = round(t1 rate) + 1 samples).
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
        true system).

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
    true_config = pj.to_config(system, name=name)
    file_config = _nominal_config(true_config, nominal)

    ts = np.arange(n, dtype=np.float64) / rate
    y0 = pj.initial_state(system, theta0, phi0_deg=phi0, psi0_deg=psi0, omega_B=omega)
    sol = pj.simulate(system, y0, ts, config=config, throw=False)
    if not bool(sol.ok):
        raise SolveError(f"synthesize: the solve failed ({sol.status}); try a shorter t1 or "
                         f"looser tolerances")
    ys = np.asarray(sol.ys, dtype=np.float64)
    if not np.all(np.isfinite(ys)):
        raise SolveError("synthesize: the trajectory is not finite")
    clean = {k: np.asarray(v, dtype=np.float64) for k, v in model_signals(system, ys,
                                                                            names).items()}

    out: dict[str, Signal] = {}
    for name in names:
        index = list(KNOWN_SIGNALS).index(name)
        noise_rng = np.random.default_rng([int(seed), index, _NOISE])
        drop_rng = np.random.default_rng([int(seed), index, _DROPOUT])
        values = clean[name].copy()
        s = sigmas[name]
        noisy = np.any(np.asarray(s) > 0)
        if noisy:
            values = values + np.asarray(s) * noise_rng.standard_normal(values.shape)
            if name in WRAPPED_SIGNALS:
                values = np.array(wrap_angle(values), dtype=np.float64)
        k = int(round(dropout * n))
        if k:
            values[drop_rng.choice(n, size=k, replace=False)] = np.nan
        out[name] = Signal.of(name, values, s if noisy else None)

    am = true_config["added_mass"]
    truth = {key: float(am[key]) for key in ("mu11", "mu33", "mu55", "mu15", "mu66")}
    truth.update(
        Cmq=float(true_config["canopy"]["Cmq"]), z_cp=float(true_config["canopy"]["z_cp"]),
        formulation=true_config["formulation"], initial_state=np.asarray(y0, np.float64),
        theta0_deg=theta0, phi0_deg=phi0, psi0_deg=psi0, omega_B=omega, seed=int(seed),
        dropout=dropout, rtol=float(config.rtol), atol=float(config.atol),
        solver=config.solver_name,
        config=json.dumps(true_config))
    if title is None:
        title = (f"synthetic drop of a system: theta0 {theta0:g} deg, "
                 f"phi0 {phi0:g} deg, psi0 {psi0:g} deg, {t1:g} s at {rate:g} Hz, seed {seed}")
    drop = DropTest(time=ts, signals=out, config=file_config,
                    initial_state=np.asarray(y0, np.float64) if include_initial_state else None,
                    truth=truth, title=title, source="synthetic", created=created)
    return (drop, clean) if return_clean else drop


def synthesize_to_file(path: str | os.PathLike, system, **kwargs) -> DropTest:
    """:func:`synthesize` and write the result with :func:`fit.droptest.write_droptest`."""
    from .droptest import write_droptest
    drop = synthesize(system, **kwargs)
    write_droptest(path, drop)
    return drop
