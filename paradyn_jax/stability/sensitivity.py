"""Exact sensitivities of the pendulum mode and of the large-disturbance metrics.

:func:`sensitivities`: ``d zeta / d p`` and ``d T / d p`` of the pendulum mode by forward-mode
autodiff through the trim (implicit), the Jacobian and the eigenvalue
(:func:`paradyn_jax.stability.modal.eigvals`); :func:`finite_difference_sensitivities` is
its check by central differences. :func:`large_disturbance_sensitivities`: the derivatives of the
Table 1 mean damping ratio and period (docs/model.md section 9) by reverse-mode autodiff
through the integration.

Parameters are named as for :func:`paradyn_jax.replace` and read by
:func:`paradyn_jax.system.value`; only scalar values can be differentiated here.
"""

from __future__ import annotations

import math
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..assessment import assess_arrays, to_python
from ..cache import cacheable_errors
from ..compiled import filter_jit
from ..errors import ParadynError, finite_number, positive_number
from ..solver_config import TRAJECTORY, SolverConfig, resolve
from ..system import System, replace, scalar_names, value
from .equilibrium import alpha_guess_array
from .modal import PendulumMode, pendulum_mode

#: Default parameters of :func:`sensitivities` (body masses where the system has them).
SENSITIVITY_PARAMETERS = ("mu11", "mu33", "mu55", "mu15", "Cmq", "z_cp",
                          "canopy_mass", "lines_mass", "store_mass")


def default_parameters(system: System) -> tuple[str, ...]:
    """:data:`SENSITIVITY_PARAMETERS` that ``system`` has (body masses by body name)."""
    known = set(scalar_names(system))
    return tuple(n for n in SENSITIVITY_PARAMETERS if n in known)


def parameter_names(system: System, names: Sequence[str] | None = None) -> tuple[str, ...]:
    """``names`` as a tuple (default :func:`default_parameters`), each a scalar value of
    ``system`` (:func:`paradyn_jax.system.scalar_names`); any other name is refused with a
    :class:`paradyn_jax.errors.ParadynError`."""
    names = default_parameters(system) if names is None else tuple(names)
    known = scalar_names(system)
    for n in names:
        if n not in known:
            raise ParadynError(f"sensitivity parameter {n!r}: not a scalar system value; "
                               f"known: {', '.join(known)}")
    return names


def _values(system: System, names: tuple[str, ...]) -> Array:
    return jnp.stack([jnp.asarray(value(system, n)) for n in names])


def _differentiated_names(system: System, names: Sequence[str]) -> tuple[str, ...]:
    """The parameters a sensitivity program differentiates for ``names``: every
    :func:`default_parameters` name, then the other names asked for. So one compiled program
    serves every choice of ``names`` among the defaults (a new choice compiles nothing); the
    requested columns are read out of its Jacobian."""
    defaults = default_parameters(system)
    return defaults + tuple(n for n in dict.fromkeys(names) if n not in defaults)


def _columns(names: Sequence[str], among: tuple[str, ...]) -> list[int]:
    return [among.index(n) for n in names]


# ------------------------------------------------------------------ pendulum mode ----
def _pendulum_metrics(values: Array, system: System, names: tuple, alpha_guess_deg):
    """``(zeta, T)`` of the pendulum mode with the named parameters set to ``values``, and
    ``(metrics, mode)`` as aux (so ``jax.jacfwd(..., has_aux=True)`` returns both)."""
    s = replace(system, **{n: values[i] for i, n in enumerate(names)})
    mode = pendulum_mode(s, alpha_guess_deg)
    metrics = jnp.stack([mode.damping_ratio, mode.period_s])
    return metrics, (metrics, mode)


@filter_jit
def _pendulum_jacobian(values, system, names, alpha_guess_deg):
    # One program per system structure and parameter list (``names`` is static:
    # _differentiated_names, the same for every choice among the defaults); the start of the
    # trim search is traced (NaN: the default start).
    return jax.jacfwd(_pendulum_metrics, has_aux=True)(values, system, names, alpha_guess_deg)


def _sensitivity_table(names, values, metrics, J) -> dict:
    zeta, T = float(metrics[0]), float(metrics[1])
    out = {"damping_ratio": zeta, "period_s": T, "parameters": {}}
    for i, n in enumerate(names):
        p = float(values[i])
        dz, dT = float(J[0, i]), float(J[1, i])
        out["parameters"][n] = {
            "value": p, "dzeta": dz, "dT": dT,
            "normalised_dzeta": p / zeta * dz if zeta != 0 else math.nan,
            "normalised_dT": p / T * dT if math.isfinite(T) and T != 0 else math.nan,
        }
    return out


def sensitivities_with_mode(system: System, names: Sequence[str] | None = None,
                            alpha_guess_deg=None) -> tuple[dict, PendulumMode]:
    """:func:`sensitivities` and the :class:`PendulumMode` they were taken at, from one
    compiled program and one solve."""
    names = parameter_names(system, names)
    among = _differentiated_names(system, names)
    values = _values(system, among)
    J, (metrics, mode) = _pendulum_jacobian(values, system, among,
                                            alpha_guess_array(system, alpha_guess_deg))
    cols = _columns(names, among)
    return _sensitivity_table(names, np.asarray(values)[cols], metrics,
                              np.asarray(J)[:, cols]), mode


def sensitivities(system: System, names: Sequence[str] | None = None,
                  alpha_guess_deg=None) -> dict:
    """Exact derivatives of the pendulum mode's damping ratio and period (forward-mode autodiff
    through trim, Jacobian and eigenvalue).

    Args:
        system: the :class:`paradyn_jax.System`.
        names: :func:`paradyn_jax.replace` names of scalar values; default
            :func:`default_parameters`. An unknown name raises
            :class:`paradyn_jax.errors.ParadynError`. The program differentiates every
            default parameter (and any other name given), so one compiled program serves
            every choice of ``names`` among the defaults.
        alpha_guess_deg: passed to :func:`paradyn_jax.stability.trim`.

    Returns:
        ``{"damping_ratio", "period_s", "parameters": {name: {"value", "dzeta", "dT",
        "normalised_dzeta", "normalised_dT"}}}`` where ``dzeta = d zeta / d p`` (1/unit of p),
        ``dT = d T / d p`` (s/unit of p) and the normalised forms are ``p/zeta dzeta/dp`` and
        ``p/T dT/dp`` (dimensionless; 0 where ``p = 0``; NaN where ``zeta`` or ``T`` is 0 or
        ``T`` is infinite).
    """
    return sensitivities_with_mode(system, names, alpha_guess_deg)[0]


def finite_difference_sensitivities(system: System, names: Sequence[str] | None = None,
                                    alpha_guess_deg=None, rel_step: float = 1e-5) -> dict:
    """Central finite differences of the pendulum damping ratio and period, the check of
    :func:`sensitivities`: ``{name: (dzeta, dT, step)}``, step ``rel_step * max(|p|, 1)``.

    The values come from the same compiled program as :func:`sensitivities` (its primal
    output), so the check costs no compilation of its own."""
    names = parameter_names(system, names)
    among = _differentiated_names(system, names)
    values = _values(system, among)
    base = np.asarray(values, dtype=float)
    steps = rel_step * np.maximum(np.abs(base), 1.0)
    guess = alpha_guess_array(system, alpha_guess_deg)

    def f(v):
        _, (metrics, _) = _pendulum_jacobian(jnp.asarray(v, values.dtype), system, among, guess)
        return np.asarray(metrics, dtype=float)

    out = {}
    for name, i in zip(names, _columns(names, among)):
        e = np.zeros_like(base)
        e[i] = steps[i]
        d = (f(base + e) - f(base - e)) / (2 * steps[i])
        out[name] = (float(d[0]), float(d[1]), float(steps[i]))
    return out


# -------------------------------------------------------------- large disturbance ----
def _assess_metrics(values, theta0_deg, system, names, t1, config):
    s = replace(system, **{n: values[i] for i, n in enumerate(names)})
    out = assess_arrays(s, theta0_deg, t1, config=config)
    return jnp.stack([out["damping_ratio"], out["period_s"]]), out


@filter_jit
def _assess_jacobian(values, theta0_deg, system, names, t1, config):
    # ``names`` (_differentiated_names: the same for every choice among the defaults), ``t1``
    # (a Python float) and the configuration's static parts select the program; the values,
    # the release angle and the system are traced. Traced inside
    # paradyn_jax.cache.cacheable_errors (no host callback: the persistent compilation
    # cache can keep it).
    return jax.jacrev(_assess_metrics, has_aux=True)(values, theta0_deg, system, names, t1,
                                                     config)


def large_disturbance_sensitivities(system: System, names: Sequence[str] | None = None, *,
                                    theta0_deg: float = 30.0, t1: float = 60.0,
                                    config: SolverConfig | None = None,
                                    rtol: float | None = None,
                                    atol: float | None = None) -> dict:
    """Derivatives of the large-disturbance **mean damping ratio** and **period** of
    docs/model.md section 9 (the paper's Table 1 procedure, :func:`paradyn_jax.assess`) with
    respect to system values, by reverse-mode autodiff through the integration (diffrax) and
    the extremum tracker.

    The mean is over the resolved cycles, so it is piecewise smooth: the derivative holds
    while the set of resolved cycles does not change (it is meaningful for a convergent run;
    for a limit cycle or divergence the mean is ~0 or undefined).

    Args:
        system: the :class:`paradyn_jax.System`.
        names: as for :func:`sensitivities`.
        theta0_deg: release pitch, deg; t1: end time, s.
        config: the :class:`paradyn_jax.SolverConfig` of the integration (default
            :data:`paradyn_jax.solver_config.TRAJECTORY`, as :func:`paradyn_jax.assess`);
            ``rtol``, ``atol``: shorthand for ``config.replace(rtol=..., atol=...)``.

    Returns:
        ``{"class", "damping_ratio", "period_s", "cycles", "parameters": {name: {"value",
        "dxi", "dT"}}}``: the metrics as :func:`paradyn_jax.assess` gives them (None where
        undefined), ``dxi = d xi_mean / d p`` and ``dT = d T_mean / d p`` (s per unit of p;
        NaN where the mean is undefined).
    """
    t1 = positive_number("large_disturbance_sensitivities: t1", t1)
    finite_number("large_disturbance_sensitivities: theta0_deg", theta0_deg)
    config = resolve(config, TRAJECTORY, "large_disturbance_sensitivities", rtol=rtol,
                     atol=atol)
    names = parameter_names(system, names)
    among = _differentiated_names(system, names)
    values = _values(system, among)
    with cacheable_errors():   # the metrics (NaN where undefined) are the check
        J, out = _assess_jacobian(values, jnp.asarray(theta0_deg, values.dtype), system,
                                  among, float(t1), config)
    J = np.asarray(J, dtype=float)
    metrics = to_python(out)
    result = {k: metrics[k] for k in ("class", "damping_ratio", "period_s", "cycles")}
    result["parameters"] = {n: {"value": float(values[i]), "dxi": float(J[0, i]),
                                "dT": float(J[1, i])}
                            for n, i in zip(names, _columns(names, among))}
    return result
