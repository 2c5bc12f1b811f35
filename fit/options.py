"""How :func:`fit.identify` runs: one immutable object, passed whole.

:class:`FitOptions` holds what the nuisance parameters include (each per-drop nuisance can be
switched off: the wind, the initial state of files that give one, the gyro and accelerometer
biases, the inertial unit's time offset), the yaw multi-start, the horizon continuation,
the optimisers' limits and tolerances, the first-horizon scan and multi-start, and the
:class:`paradyn_jax.SolverConfig` of every simulation (default
:data:`paradyn_jax.solver_config.FIT`)::

    opts = fit.FitOptions(wind=True, method="lm")
    opts = opts.replace(solver_config=FIT.replace(rtol=1e-8))   # a copy, one setting changed
    result = fit.identify(drops, ["mu11", "mu33"], options=opts)

The loose keywords of the first release (``identify(drops, method="lm", rtol=1e-7)``) still
work for one release: :func:`fold_legacy` folds them in and warns.
"""

from __future__ import annotations

import dataclasses
import math
import types
import warnings
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from paradyn_jax.errors import positive_number
from paradyn_jax.solver_config import FIT, SolverConfig

from .errors import FitError

#: Default search box of the first-horizon scan (physical values). Names not listed: the
#: guess times [1/3, 3] on a log scale, or the guess +- max(|guess|, 0.1) on a linear one.
SEARCH_BOX = types.MappingProxyType({
    "mu11": (0.02, 1.0), "mu33": (0.05, 1.5), "mu55": (0.002, 0.1), "mu66": (0.01, 1.0),
    "Cmq": (-0.3, 0.05), "z_cp": (-2.0, 2.0), "CN_scale": (0.5, 2.0),
    "CT_scale": (0.7, 1.4)})

#: The loose solver keywords of the first release, folded into ``solver_config``.
SOLVER_KEYWORDS = ("rtol", "atol", "solver", "max_steps")


@dataclass(frozen=True)
class FitOptions:
    """The settings of :func:`fit.identify` (the procedure is described there).

    Attributes:
        wind: also fit a steady wind per drop (needs ``vel_ned`` or ``pos_ned``).
        refine_initial: also fit the initial state of drops whose file gives one (a drop
            without one always has its initial state estimated and fitted).
        gyro_bias: fit a constant bias (3, rad/s) of the ``gyro`` signal per drop that has
            one (default True).
        accel_bias: fit a constant bias (3, m/s^2) of the ``accel`` signal per drop that has
            one (default True).
        time_offset: fit the time offset (s) of the inertial unit (``gyro``, ``accel``)
            against the GPS (``pos_ned``, ``vel_ned``) per drop that has both (default False).
        yaw_starts: when the data cannot tell a drop's initial yaw (no attitude signal and
            too little horizontal acceleration at release, :func:`fit.prepare.align_attitude`),
            the first horizon is scored from this many yaw values, evenly spaced, and each
            such drop starts from its best (default 4; 1: no multi-start).
        horizons: the continuation stages, s (default ``None``: ``first_horizon``,
            ``first_horizon * growth``, ... below the record's length); the last stage is
            always the whole record.
        first_horizon: the first horizon ``T_1``, s (default 5).
        growth: the horizon's growth factor per stage, > 1 (default 2).
        growth_limit, min_horizon_step: adaptive continuation: when the next horizon's
            chi2/n at the current estimate exceeds ``max(growth_limit q, q + 1)`` (``q`` the
            chi2/n at the end of the last stage), the midpoint horizon is inserted first,
            down to steps of ``min_horizon_step`` s (defaults 2 and 1 s).
        method: the optimiser of the stages before the last: ``"lm"`` (Levenberg-Marquardt
            only; the default) or ``"lbfgs"`` (``optax.lbfgs``, preconditioned, then
            Levenberg-Marquardt). Levenberg-Marquardt is the default since 0.2: on the three
            attitude drops of ``data/drops`` it gives the same estimates in 67 evaluations
            against L-BFGS's 101, and on drops measured by an inertial unit and a GPS, whose
            lateral motion is unstable (the tilt columns of the Jacobian grow by 1e7 over
            40 s), the L-BFGS line searches leave the basin of the truth where
            Levenberg-Marquardt's damped steps keep it (3 drops of 40 s: 72 evaluations and the
            global minimum, against 265 and a local one).
        lbfgs_iterations, stage_lm_iterations: the most iterations of L-BFGS and then of
            Levenberg-Marquardt on each horizon before the last (defaults 12 and 15).
        stage_tol: a stage ends when the Gauss-Newton step would lower chi2 by less than this
            (chi2 units), or L-BFGS lowers it by less twice in a row (default 1).
        lm_iterations: the most iterations of the final polish (default 30).
        tol: the final polish's convergence test, as ``stage_tol`` (default 0.05).
        scan: score the search grid before the first stage (default True; else start from
            the guess only).
        search: name -> (low, high) overriding :data:`SEARCH_BOX`.
        scan_points: grid values per parameter (default ``None``: 5 for up to two
            parameters, 3 for three; four or more take 27 quasi-random points).
        starts: how many of the best scan points start the first stage (default 2).
        restart_chi2: reduced chi2 above which the continuation is retried from the other
            starts (default 2).
        nuisance_first: before the scan, fit the nuisance entries alone on the first
            horizon with the physical parameters at the guess, and start every drop from
            the result, where some drop's wind is fitted or its attitude was aligned from
            the inertial unit (default True).
        solver_config: the :class:`paradyn_jax.SolverConfig` of the simulations (default
            :data:`paradyn_jax.solver_config.FIT`: Tsit5, rtol 1e-6, atol 1e-8, 20 000
            steps); the residuals solve it in forward mode whatever its adjoint.
        process_noise: fit by the filter-error method instead (:mod:`fit.filter_error`: an
            extended Kalman filter with an estimated random force as process noise, for drops
            in turbulence); of the settings above it reads ``wind``, ``gyro_bias`` and
            ``accel_bias`` (default False: the output-error method, for calm air).
        filter_error: the :class:`fit.filter_error.FilterErrorOptions` of that method
            (default ``None``: its defaults).

    Raises:
        FitError: a setting out of its range, naming it.
    """

    wind: bool = False
    refine_initial: bool = False
    gyro_bias: bool = True
    accel_bias: bool = True
    time_offset: bool = False
    yaw_starts: int = 4
    horizons: tuple[float, ...] | None = None
    first_horizon: float = 5.0
    growth: float = 2.0
    growth_limit: float = 2.0
    min_horizon_step: float = 1.0
    method: str = "lm"
    lbfgs_iterations: int = 12
    stage_lm_iterations: int = 15
    stage_tol: float = 1.0
    lm_iterations: int = 30
    tol: float = 0.05
    scan: bool = True
    search: Mapping[str, tuple[float, float]] | None = None
    scan_points: int | None = None
    starts: int = 2
    restart_chi2: float = 2.0
    nuisance_first: bool = True
    solver_config: SolverConfig = FIT
    process_noise: bool = False
    filter_error: Any = None

    def __post_init__(self):
        set_ = object.__setattr__
        if self.method not in ("lbfgs", "lm"):
            raise FitError(f"method: must be 'lbfgs' or 'lm', got {self.method!r}")
        for name in ("wind", "refine_initial", "scan", "gyro_bias", "accel_bias",
                     "time_offset", "process_noise", "nuisance_first"):
            set_(self, name, bool(getattr(self, name)))
        for name in ("first_horizon", "stage_tol", "tol", "restart_chi2", "growth_limit",
                     "min_horizon_step"):
            set_(self, name, _positive(name, getattr(self, name)))
        set_(self, "growth", _positive("growth", self.growth))
        if not self.growth > 1:
            raise FitError(f"growth: must be > 1, got {self.growth!r}")
        for name in ("lbfgs_iterations", "stage_lm_iterations", "lm_iterations"):
            set_(self, name, _count(name, getattr(self, name), 0))
        set_(self, "starts", _count("starts", self.starts, 1))
        set_(self, "yaw_starts", _count("yaw_starts", self.yaw_starts, 1))
        if self.scan_points is not None:
            set_(self, "scan_points", _count("scan_points", self.scan_points, 1))
        if self.horizons is not None:
            set_(self, "horizons", tuple(_positive("horizons", h) for h in self.horizons))
        if self.search is not None:
            set_(self, "search", types.MappingProxyType(
                {str(k): _interval(k, v) for k, v in dict(self.search).items()}))
        if not isinstance(self.solver_config, SolverConfig):
            raise FitError(f"solver_config: must be a paradyn_jax.SolverConfig, got "
                           f"{type(self.solver_config).__name__}")
        if self.filter_error is not None:
            from .filter_error import FilterErrorOptions
            if not isinstance(self.filter_error, FilterErrorOptions):
                raise FitError(f"filter_error: must be a fit.filter_error.FilterErrorOptions, "
                               f"got {type(self.filter_error).__name__}")

    def replace(self, **changes) -> "FitOptions":
        """A copy with the named settings changed (checked as on construction)."""
        unknown = sorted(set(changes) - set(option_names()))
        if unknown:
            raise FitError(f"{unknown[0]}: not a fit option (known: "
                           f"{', '.join(option_names())})")
        return dataclasses.replace(self, **changes)


def option_names() -> tuple[str, ...]:
    """The names of the :class:`FitOptions` settings."""
    return tuple(f.name for f in dataclasses.fields(FitOptions))


def fold_legacy(options: FitOptions | None, legacy: Mapping[str, Any],
                where: str = "identify") -> FitOptions:
    """``options`` (default ``FitOptions()``) with the loose keywords of the first release
    folded in: the :class:`FitOptions` names, and ``rtol``, ``atol``, ``solver``,
    ``max_steps`` into its ``solver_config``. Every keyword but ``rtol`` and ``atol`` (the
    documented shorthand) warns with a ``DeprecationWarning``.

    Raises:
        TypeError: a keyword that is neither (as Python says of an unknown keyword).
        FitError: ``options`` that is not a :class:`FitOptions`, or a bad value.
    """
    if options is None:
        options = FitOptions()
    elif not isinstance(options, FitOptions):
        raise FitError(f"options: must be a fit.FitOptions, got {type(options).__name__}")
    if not legacy:
        return options
    names = set(option_names()) - {"solver_config"}
    for key in legacy:
        if key not in names and key not in SOLVER_KEYWORDS:
            raise TypeError(f"{where}() got an unexpected keyword argument {key!r}")
    loud = [k for k in legacy if k not in ("rtol", "atol")]
    if loud:
        warnings.warn(f"{where}: the keywords {', '.join(loud)} are deprecated; pass "
                      f"options=fit.FitOptions({', '.join(_new_form(k) for k in loud)}) "
                      f"instead", DeprecationWarning, stacklevel=3)
    changes = {k: v for k, v in legacy.items() if k in names}
    solver = {k: v for k, v in legacy.items() if k in SOLVER_KEYWORDS}
    if solver:
        changes["solver_config"] = options.solver_config.replace(**solver)
    return options.replace(**changes)


def _new_form(key: str) -> str:
    if key in SOLVER_KEYWORDS:
        return f"solver_config=FIT.replace({key}=...)"
    return f"{key}=..."


def _positive(name: str, value) -> float:
    return positive_number(name, value, FitError)


def _count(name: str, value, least: int) -> int:
    try:
        ok = not isinstance(value, bool) and int(value) == value and int(value) >= least
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise FitError(f"{name}: must be a whole number >= {least}, got {value!r}")
    return int(value)


def _interval(name, value: Sequence[float]) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise FitError(f"search {name}: must be (low, high), got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise FitError(f"search {name}: must be finite with low <= high, got {value!r}")
    return lo, hi
