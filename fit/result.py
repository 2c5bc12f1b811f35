"""The result of a fit: the estimates with their uncertainties and the fit of each drop, the
``paradyn-fit --json`` object (docs/interface.md) and a text summary."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class DropFit:
    """The fit of one drop.

    Attributes:
        label: the file name or ``drop<k>``; ``file``: its path or ``None``.
        names: the signals fitted.
        rms: name -> rms of the residuals, in the signal's units.
        fit_percent: name -> NRMSE fit ``100 (1 - |y - yhat| / |y - mean y|)``, %.
        chi2: this drop's part of the cost; ``n``: its measured samples (times columns).
        initial_state: (13,) fitted (or given) state at the first sample.
        initial_from: ``"file"``, ``"estimated"`` (and fitted) or ``"file, refined"``.
        wind_ned: (3,) steady wind used, m/s; ``wind_fitted``: whether it was fitted.
        time: (N,) s; ``measured`` and ``predicted``: name -> (N,) or (N, 3) arrays.
        residuals: name -> ``y - yhat`` in the signal's units (as
            :func:`fit.signals.signal_residual` gives it), NaN where not measured.
        sigma: name -> the 1-sigma noise used as weight (a number, or 3 for a (N, 3) signal).
        ok: whether the final simulation succeeded.
        notes: how the start was estimated.
    """

    label: str
    file: str | None
    names: tuple
    rms: dict
    fit_percent: dict
    chi2: float
    n: int
    initial_state: np.ndarray
    initial_from: str
    wind_ned: np.ndarray
    wind_fitted: bool
    time: np.ndarray
    measured: dict
    predicted: dict
    residuals: dict
    sigma: dict
    ok: bool
    notes: list = field(default_factory=list)


@dataclass
class FitResult:
    """The result of :func:`fit.identify`.

    Attributes:
        names: the free physical parameters.
        values: name -> estimate; ``std``: name -> standard deviation (``nan`` when not
            determined); ``covariance``, ``correlation``: (P, P) in the order of ``names``.
        guess: name -> first guess used.
        cost: ``chi2 = sum r^2`` at the estimate (dimensionless, residuals in sigma units).
        n: number of measured samples (times columns); ``n_parameters``: number of fitted
            numbers (physical and nuisance).
        chi2_per_n: ``chi2 / n``; ``reduced_chi2``: ``chi2 / (n - n_parameters)``.
        condition_number: of the normalised Fisher information of the free physical set.
        identifiable: whether the data determine the free set (see the module docstring).
        converged: the final Levenberg-Marquardt polish met its tolerance and every simulation
            succeeded.
        warnings: messages (identifiability, convergence...).
        drops: the :class:`DropFit` of each drop.
        stages: per stage of the kept fit: horizon (s), iterations, evaluations, chi2,
            parameters, seconds.
        starts: the first-stage starts (multi-start) with their first-stage chi2/n.
        scan: the scored points of the first horizon, best first (parameters, chi2).
        tried: the continuations run (start, final reduced chi2).
        evaluations: residual-and-Jacobian evaluations of the whole fit.
        seconds: wall time of the fit, s; ``compile_seconds``: of the first evaluation.
        x: the internal optimum (for :class:`fit.problem.Problem`).
    """

    names: list
    values: dict
    std: dict
    covariance: np.ndarray
    correlation: np.ndarray
    guess: dict
    cost: float
    n: int
    n_parameters: int
    chi2_per_n: float
    reduced_chi2: float
    condition_number: float
    identifiable: bool
    converged: bool
    warnings: list
    drops: list
    stages: list
    starts: list
    scan: list
    tried: list
    evaluations: int
    seconds: float
    compile_seconds: float
    x: np.ndarray

    def to_json(self) -> dict:
        """The ``paradyn-fit --json`` object (docs/interface.md): plain JSON values,
        non-finite numbers as ``None`` (:func:`paradyn_jax.io.json_safe`).

        Documented keys: ``parameters`` (name -> ``{"value", "std"}``), ``correlation``
        (P x P, in the order of ``parameters``), ``cost`` (chi2 = sum of squared
        sigma-weighted residuals), ``converged``, ``drops`` (per drop ``file``, ``rms`` name
        -> rms residual in the signal's units, ``fit_percent`` name -> NRMSE fit %). Extras:
        ``free``, ``guess``, ``n``, ``n_parameters``, ``chi2_per_n``, ``reduced_chi2``,
        ``condition_number``, ``identifiable``, ``warnings``, ``stages``, ``starts``,
        ``tried``, ``evaluations``, ``seconds``, ``compile_seconds``, and per drop ``chi2``,
        ``n``, ``initial_state`` (13,), ``initial_from``, ``wind_ned``, ``sigma``, ``ok``.
        """
        from paradyn_jax.io import json_safe
        params = {name: {"value": self.values[name], "std": self.std[name],
                         "guess": self.guess.get(name)} for name in self.names}
        drops = [{"file": d.file if d.file is not None else d.label, "label": d.label,
                  "rms": d.rms, "fit_percent": d.fit_percent, "chi2": d.chi2, "n": d.n,
                  "initial_state": d.initial_state, "initial_from": d.initial_from,
                  "wind_ned": d.wind_ned, "wind_fitted": d.wind_fitted, "sigma": d.sigma,
                  "ok": d.ok, "notes": d.notes} for d in self.drops]
        return json_safe({
            "parameters": params, "correlation": self.correlation, "cost": self.cost,
            "converged": self.converged, "drops": drops, "free": self.names, "n": self.n,
            "n_parameters": self.n_parameters, "chi2_per_n": self.chi2_per_n,
            "reduced_chi2": self.reduced_chi2, "condition_number": self.condition_number,
            "identifiable": self.identifiable, "warnings": self.warnings,
            "stages": self.stages, "starts": self.starts, "tried": self.tried,
            "evaluations": self.evaluations, "seconds": self.seconds,
            "compile_seconds": self.compile_seconds})

    def summary(self) -> str:
        """A few lines: the estimates with standard deviations, chi2, convergence, the fit
        of each drop, the warnings."""
        lines = []
        for name in self.names:
            v, s = self.values[name], self.std[name]
            lines.append(f"  {name:>10s} = {v:.6g} +- {s:.3g}" if math.isfinite(s)
                         else f"  {name:>10s} = {v:.6g} (not determined)")
        lines.append(f"  chi2 = {self.cost:.6g}, n = {self.n}, chi2/n = "
                     f"{self.chi2_per_n:.4g}, reduced chi2 = {self.reduced_chi2:.4g}, "
                     f"condition number = {self.condition_number:.3g}, "
                     f"converged = {self.converged}")
        for d in self.drops:
            fits = " ".join(f"{k} {v:.1f}%" for k, v in d.fit_percent.items()
                            if v is not None and math.isfinite(v))
            lines.append(f"  {d.label}: fit {fits}")
        for w in self.warnings:
            lines.append(f"  warning: {w}")
        return "\n".join(lines)
