"""The case table of a sweep: which values a case may set, their arrays, and which cases are
physical (docs/model.md section 9 over many parameter cases)."""

from __future__ import annotations

from typing import Mapping

import numpy as np

from ..added_mass import added_mass_components
from ..errors import ParadynError
from ..mass import definiteness_margins
from ..system import System, replace, scalar_names, value

#: Status of a case, by code (the ``status`` output holds the names).
STATUSES = ("successful", "max_steps_reached", "solver_failed", "stopped_tumbling",
            "invalid_parameters")
SUCCESSFUL, MAX_STEPS, SOLVER_FAILED, STOPPED_TUMBLING, INVALID = range(5)

#: Per-case float outputs (NaN where undefined), integer outputs, and named outputs.
FLOAT_OUTPUTS = ("damping_ratio", "period_s", "amplitude_deg", "final_alpha_deg",
                 "descent_speed")
INT_OUTPUTS = ("cycles", "steps")
NAMED_OUTPUTS = ("class", "status")
#: Per-case outputs of :func:`paradyn_jax.sweep` besides ``class`` and ``status``.
METRICS = FLOAT_OUTPUTS[:3] + ("cycles",) + FLOAT_OUTPUTS[3:] + ("steps",)

_ALIASES = {"theta0": "theta0_deg"}


def sweepable_names(system: System) -> list[str]:
    """Names a sweep case may set: every scalar value of :func:`paradyn_jax.replace`, plus
    ``theta0_deg`` (alias ``theta0``)."""
    return scalar_names(system) + ["theta0_deg"]


def case_arrays(system: System, cases: Mapping) -> tuple[dict, int]:
    """The cases as float64 arrays by canonical name, and their number; refuses unknown
    names, arrays that are not 1-D, and arrays of unequal length (``cases.<name>: ...``)."""
    names = sweepable_names(system)
    out = {}
    n = None
    for key, values in cases.items():
        name = _ALIASES.get(key, key)
        if name not in names:
            raise ParadynError(f"cases.{key}: unknown sweep value (known: {', '.join(names)})")
        try:
            arr = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise ParadynError(f"cases.{key}: must be an array of numbers") from None
        if arr.ndim != 1:
            raise ParadynError(f"cases.{key}: must be a 1-D array, has shape {arr.shape}")
        if n is not None and arr.shape[0] != n:
            raise ParadynError(f"cases.{key}: has {arr.shape[0]} entries, others have {n}")
        n = arr.shape[0]
        out[name] = arr
    if n is None or n == 0:
        raise ParadynError("cases: at least one non-empty array is needed")
    return out, n


def base_value(system: System, name: str, theta0_deg: float) -> float:
    """The base system's value of a sweepable name (``theta0_deg``: the sweep's default)."""
    if name == "theta0_deg":
        return float(theta0_deg)
    return float(np.asarray(value(system, name)))


def system_of(base: System, values: Mapping) -> System:
    """The system of one case: ``base`` with the case's values (all but ``theta0_deg``)."""
    return replace(base, **{k: v for k, v in values.items() if k != "theta0_deg"})


def case_validity(system: System, values: Mapping[str, np.ndarray], n: int) -> np.ndarray:
    """Which cases are physical, with the configuration loader's rules: finite numbers,
    non-negative masses, inertias and added-mass diagonals, ``D0 > 0``, ``rho >= 0``, ``mu15 =
    0`` for Tory-Ayres, and ``M_B + A`` positive definite
    (:func:`paradyn_jax.mass.definiteness_margins`). NumPy, all cases at once; (n,) bool."""
    ok = np.ones(n, bool)
    for v in values.values():
        ok &= np.isfinite(v)

    def col(name):
        return values[name] if name in values else np.full(n, base_value(system, name, 0.0))

    bodies = system.body_names
    mass = np.stack([col(f"{b}_mass") for b in bodies])
    z = np.stack([col(f"{b}_z") for b in bodies])
    Ixx_i = np.stack([col(f"{b}_Ixx") for b in bodies])
    Izz_i = np.stack([col(f"{b}_Izz") for b in bodies])
    ok &= np.all(mass >= 0, axis=0) & np.all(Ixx_i >= 0, axis=0) & np.all(Izz_i >= 0, axis=0)
    mu = {k: col(k) for k in ("mu11", "mu33", "mu55", "mu15", "mu66")}
    for k in ("mu11", "mu33", "mu55", "mu66"):
        ok &= mu[k] >= 0
    ok &= col("D0") > 0
    ok &= col("rho") >= 0
    if system.formulation == "tory_ayres":
        ok &= mu["mu15"] == 0
    with np.errstate(invalid="ignore", over="ignore"):
        m = mass.sum(0)
        ok &= m > 0
        K1 = (mass * z).sum(0)
        Ixx = (Ixx_i + mass * z**2).sum(0)
        Izz = Izz_i.sum(0)
        A = added_mass_components(mu["mu11"], mu["mu33"], mu["mu55"], mu["mu15"], mu["mu66"],
                                  m, z[system.store_index], Izz, system.formulation)
        for margin in definiteness_margins(m, K1, Ixx, Izz, *A).values():
            ok &= margin > 0
    return ok
