"""Reports of a fit: the ``paradyn-fit --json`` object (docs/interface.md) and a text summary."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def _num(x: Any):
    """A JSON number, or ``None`` for a non-finite one (JSON has no NaN or infinity)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _nums(a) -> list:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 0:
        return _num(arr)
    return [_nums(v) for v in arr]


def result_to_json(result) -> dict:
    """The JSON object of a :class:`fit.identify.FitResult`.

    Documented keys (docs/interface.md): ``parameters`` (name -> ``{"value", "std"}``),
    ``correlation`` (P x P, in the order of ``parameters``), ``cost`` (chi2 = sum of squared
    sigma-weighted residuals), ``converged``, ``drops`` (per drop ``file``, ``rms`` name -> rms
    residual in the signal's units, ``fit_percent`` name -> NRMSE fit %). Extras: ``free``,
    ``guess``, ``n``, ``n_parameters``, ``chi2_per_n``, ``reduced_chi2``,
    ``condition_number``, ``identifiable``, ``warnings``, ``stages``, ``starts``, ``tried``,
    ``evaluations``, ``seconds``,
    ``compile_seconds``, and per drop ``chi2``, ``n``, ``initial_state`` (13,),
    ``initial_from``, ``wind_ned``, ``sigma``, ``ok``. Non-finite numbers are ``null``.
    """
    params = {name: {"value": _num(result.values[name]), "std": _num(result.std[name]),
                     "guess": _num(result.guess.get(name))} for name in result.names}
    drops = []
    for d in result.drops:
        drops.append({
            "file": d.file if d.file is not None else d.label,
            "label": d.label,
            "rms": {k: _num(v) for k, v in d.rms.items()},
            "fit_percent": {k: _num(v) for k, v in d.fit_percent.items()},
            "chi2": _num(d.chi2), "n": int(d.n),
            "initial_state": _nums(d.initial_state), "initial_from": d.initial_from,
            "wind_ned": _nums(d.wind_ned), "wind_fitted": bool(d.wind_fitted),
            "sigma": d.sigma, "ok": bool(d.ok), "notes": list(d.notes),
        })
    return {
        "parameters": params,
        "correlation": _nums(result.correlation),
        "cost": _num(result.cost),
        "converged": bool(result.converged),
        "drops": drops,
        "free": list(result.names),
        "n": int(result.n),
        "n_parameters": int(result.n_parameters),
        "chi2_per_n": _num(result.chi2_per_n),
        "reduced_chi2": _num(result.reduced_chi2),
        "condition_number": _num(result.condition_number),
        "identifiable": bool(result.identifiable),
        "warnings": list(result.warnings),
        "stages": [{k: (_num(v) if isinstance(v, (int, float)) and not isinstance(v, bool)
                        else ({kk: _num(vv) for kk, vv in v.items()} if isinstance(v, dict)
                              else v)) for k, v in s.items()} for s in result.stages],
        "starts": [{"guess": {k: _num(v) for k, v in s["guess"].items()},
                    "first_stage_chi2_per_n": _num(s["first_stage_chi2_per_n"])}
                   for s in result.starts],
        "tried": [{"start": {k: _num(v) for k, v in t["start"].items()},
                   "reduced_chi2": _num(t["reduced_chi2"])} for t in result.tried],
        "evaluations": int(result.evaluations),
        "seconds": _num(result.seconds),
        "compile_seconds": _num(result.compile_seconds),
    }


def summary(result) -> str:
    """A few lines: the estimates with standard deviations, chi2, convergence, per drop fit."""
    lines = []
    for name in result.names:
        v, s = result.values[name], result.std[name]
        lines.append(f"  {name:>10s} = {v:.6g} +- {s:.3g}" if math.isfinite(s)
                     else f"  {name:>10s} = {v:.6g} (not determined)")
    lines.append(f"  chi2 = {result.cost:.6g}, n = {result.n}, chi2/n = "
                 f"{result.chi2_per_n:.4g}, reduced chi2 = {result.reduced_chi2:.4g}, "
                 f"condition number = {result.condition_number:.3g}, "
                 f"converged = {result.converged}")
    for d in result.drops:
        fits = " ".join(f"{k} {v:.1f}%" for k, v in d.fit_percent.items()
                        if v is not None and math.isfinite(v))
        lines.append(f"  {d.label}: fit {fits}")
    for w in result.warnings:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)
