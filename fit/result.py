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
        whiteness: name -> the whiteness of the normalised residuals
            (:func:`fit.statistics.whiteness`: ``lag1``, ``runs_z``, ``n``, ``white``;
            lists of 3 for a (N, 3) signal).
        nuisance: name (:data:`fit.parameters.NUISANCE_NAMES`) -> ``{"value", "std",
            "units"}`` for each fitted nuisance entry (the initial attitude as a rotation
            from the start, rad, NED axes, ``att_d`` a yaw change; rates, velocity,
            position, wind, the ``gyro`` and ``accel`` biases, the time offset).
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
    whiteness: dict = field(default_factory=dict)
    nuisance: dict = field(default_factory=dict)

    def not_white(self) -> list[tuple[str, float]]:
        """``(signal[column], lag-1 autocorrelation)`` of each residual series that is not
        white, worst first."""
        out = []
        for name, w in self.whiteness.items():
            if isinstance(w["white"], list):
                for c, (ok, a) in enumerate(zip(w["white"], w["lag1"])):
                    if not ok:
                        out.append((f"{name}[{'xyz'[c] if name in _BODY else 'NED'[c]}]", a))
            elif not w["white"]:
                out.append((name, w["lag1"]))
        return sorted(out, key=lambda t: -t[1])


#: (N, 3) signals in body axes (columns x, y, z); the others are NED.
_BODY = ("gyro", "accel")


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
        condition_number: of the normalised Fisher information of the free physical set
            (the nuisance marginalised; :mod:`fit.statistics`).
        identifiable: whether the data determine the free set (:mod:`fit.statistics`).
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
        eigenvalues: of the normalised Fisher information (ascending).
        weak_direction: name -> component of its unit eigenvector of the smallest eigenvalue:
            the combination of the free parameters the data determine least (normalised
            coordinates: relative changes for ratios and scales); ``weak_combination``: the
            same as text (``"0.71 mu11 - 0.70 mu33"``); ``weak_rel_std``: its standard
            deviation in those coordinates (0.1: 10 %).
        model_error: the residuals show model error (reduced chi2 well above 1 or
            residuals that are not white; the warnings say which and what to try).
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
    eigenvalues: list = field(default_factory=list)
    weak_direction: dict = field(default_factory=dict)
    weak_combination: str = ""
    weak_rel_std: float = math.nan
    model_error: bool = False

    def to_json(self) -> dict:
        """The ``paradyn-fit --json`` object (docs/interface.md): plain JSON values,
        non-finite numbers as ``None`` (:func:`paradyn_jax.io.json_safe`).

        Documented keys: ``parameters`` (name -> ``{"value", "std"}``), ``correlation``
        (P x P, in the order of ``parameters``), ``cost`` (chi2 = sum of squared
        sigma-weighted residuals), ``converged``, ``drops`` (per drop ``file``, ``rms`` name
        -> rms residual in the signal's units, ``fit_percent`` name -> NRMSE fit %). Extras:
        ``free``, ``guess``, ``n``, ``n_parameters``, ``chi2_per_n``, ``reduced_chi2``,
        ``condition_number``, ``identifiable``, ``warnings``, ``stages``, ``starts``,
        ``tried``, ``evaluations``, ``seconds``, ``compile_seconds``, ``identifiability``
        (``condition_number``, ``correlation``, ``eigenvalues``, ``weak_combination``,
        ``weak_direction``, ``weak_rel_std``), ``model_error``, and per drop ``chi2``, ``n``,
        ``initial_state`` (13,), ``initial_from``, ``wind_ned``, ``sigma``, ``ok``,
        ``nuisance`` (name -> ``{"value", "std", "units"}``) and ``whiteness`` (name ->
        ``{"lag1", "runs_z", "n", "white"}``).
        """
        from paradyn_jax.io import json_safe
        params = {name: {"value": self.values[name], "std": self.std[name],
                         "guess": self.guess.get(name)} for name in self.names}
        drops = [{"file": d.file if d.file is not None else d.label, "label": d.label,
                  "rms": d.rms, "fit_percent": d.fit_percent, "chi2": d.chi2, "n": d.n,
                  "initial_state": d.initial_state, "initial_from": d.initial_from,
                  "wind_ned": d.wind_ned, "wind_fitted": d.wind_fitted, "sigma": d.sigma,
                  "ok": d.ok, "notes": d.notes, "nuisance": d.nuisance,
                  "whiteness": d.whiteness} for d in self.drops]
        return json_safe({
            "parameters": params, "correlation": self.correlation, "cost": self.cost,
            "converged": self.converged, "drops": drops, "free": self.names, "n": self.n,
            "n_parameters": self.n_parameters, "chi2_per_n": self.chi2_per_n,
            "reduced_chi2": self.reduced_chi2, "condition_number": self.condition_number,
            "identifiable": self.identifiable, "warnings": self.warnings,
            "stages": self.stages, "starts": self.starts, "tried": self.tried,
            "evaluations": self.evaluations, "seconds": self.seconds,
            "compile_seconds": self.compile_seconds,
            "identifiability": {"condition_number": self.condition_number,
                                "correlation": self.correlation,
                                "eigenvalues": self.eigenvalues,
                                "weak_combination": self.weak_combination,
                                "weak_direction": self.weak_direction,
                                "weak_rel_std": self.weak_rel_std},
            "model_error": self.model_error})

    def summary(self) -> str:
        """A few lines: the estimates with standard deviations, chi2, convergence, the
        identifiability (correlations, condition number, the least-determined combination),
        the fit of each drop with its nuisance estimates and the residuals that are not
        white, the warnings."""
        lines = []
        for name in self.names:
            v, s = self.values[name], self.std[name]
            lines.append(f"  {name:>10s} = {v:.6g} +- {s:.3g}" if math.isfinite(s)
                         else f"  {name:>10s} = {v:.6g} (not determined)")
        lines.append(f"  chi2 = {self.cost:.6g}, n = {self.n}, chi2/n = "
                     f"{self.chi2_per_n:.4g}, reduced chi2 = {self.reduced_chi2:.4g}, "
                     f"condition number = {self.condition_number:.3g}, "
                     f"converged = {self.converged}")
        corr = np.asarray(self.correlation, dtype=np.float64)
        if len(self.names) > 1 and corr.shape == (len(self.names),) * 2:
            width = max(len(n) for n in self.names)
            lines.append("  correlation:" + "".join(f" {n:>{max(width, 6)}s}"
                                                    for n in self.names))
            for i, n in enumerate(self.names):
                lines.append(f"  {n:>11s}:" + "".join(
                    f" {corr[i, j]:>{max(width, 6)}.3f}" for j in range(len(self.names))))
        if self.weak_combination and len(self.names) > 1:
            std = (f"{self.weak_rel_std:.3g}" if math.isfinite(self.weak_rel_std)
                   else "inf")
            lines.append(f"  least determined: {self.weak_combination} (relative std {std})")
        for d in self.drops:
            fits = " ".join(f"{k} {v:.1f}%" for k, v in d.fit_percent.items()
                            if v is not None and math.isfinite(v))
            lines.append(f"  {d.label}: fit {fits}")
            lines += [f"    {line}" for line in _nuisance_lines(d.nuisance)]
            bad = d.not_white()
            if bad:
                lines.append("    residuals not white (lag-1 autocorrelation): " + ", ".join(
                    f"{n} {a:.2f}" for n, a in bad))
        for w in self.warnings:
            lines.append(f"  warning: {w}")
        return "\n".join(lines)


#: How the nuisance entries are grouped in the summary: (label, names, scale, units shown).
_NUISANCE_GROUPS = (
    ("attitude", ("att_n", "att_e", "att_d"), 180.0 / math.pi, "deg"),
    ("rates", ("p0", "q0", "r0"), 1.0, "rad/s"),
    ("velocity", ("u0", "v0", "w0"), 1.0, "m/s"),
    ("position", ("x0", "y0", "z0"), 1.0, "m"),
    ("wind", ("wind_n", "wind_e", "wind_d"), 1.0, "m/s"),
    ("gyro bias", ("gyro_bias_x", "gyro_bias_y", "gyro_bias_z"), 1.0, "rad/s"),
    ("accel bias", ("accel_bias_x", "accel_bias_y", "accel_bias_z"), 1.0, "m/s^2"),
    ("time offset", ("time_offset",), 1.0, "s"),
)


def _nuisance_lines(nuisance: dict) -> list[str]:
    """The fitted nuisance of a drop, one line per group, ``label: (v +- s, ...) units``;
    the attitude is the fitted rotation from the start estimate."""
    parts = []
    for label, names, k, units in _NUISANCE_GROUPS:
        items = [nuisance[n] for n in names if n in nuisance]
        if not items:
            continue
        vals = ", ".join(f"{it['value'] * k:.4g} +- {it['std'] * k:.2g}"
                         if math.isfinite(it["std"]) else f"{it['value'] * k:.4g}"
                         for it in items)
        parts.append(f"{label + ':':<12s} ({vals}) {units}")
    return parts
