"""The sweep front end: check the cases, run them on an executor, collect the results."""

from __future__ import annotations

from typing import Callable, Mapping

import numpy as np

from .. import solver_config as _configs
from ..assessment import CLASSES, DIVERGENT
from ..errors import ParadynError, finite_number, positive_number
from ..progress import ProgressBar
from ..system import System
from .cases import (FLOAT_OUTPUTS, INT_OUTPUTS, INVALID, STATUSES, base_value, case_arrays,
                    case_validity)
from .executors import LanesExecutor, VmapExecutor

#: The executor options of the first release, now fields of an executor.
_EXECUTOR_KEYWORDS = ("method", "lanes", "chunk_size", "devices", "dt", "client")


def sweep(system: System, cases: Mapping, *, theta0_deg: float = 30.0, t1: float = 60.0,
          config=None, executor=None, rtol: float | None = None, atol: float | None = None,
          on_chunk: Callable[[dict], None] | None = None, progress: bool = False,
          **deprecated) -> dict:
    """Large-disturbance metrics (docs/model.md section 9) of many parameter cases.

    Args:
        system: the base system; every case starts from it.
        cases: name -> 1-D array, all of one length N. Names: ``mu11 mu33 mu55 mu15 mu66 D0
            Cmq z_cp rho g``, per body ``<body>_mass``, ``<body>_z``, ``<body>_Ixx``,
            ``<body>_Izz`` (e.g. ``store_mass``), and ``theta0_deg`` (alias ``theta0``).
        theta0_deg: release pitch (deg) of cases that do not set their own.
        t1: end of each record, s.
        config: the :class:`paradyn_jax.SolverConfig` of every case (``max_steps`` per case);
            default :data:`paradyn_jax.solver_config.SWEEP` (Dopri5, rtol 1e-6, atol 1e-8, a
            PI controller: ~7 % fewer steps than the I controller here, smaller median
            errors of the metrics; benchmarks/README.md). ``rtol``, ``atol``: shorthand for
            ``config.replace(rtol=..., atol=...)``.
        executor: where the cases run (:mod:`paradyn_jax.batch.executors`): default
            :class:`~paradyn_jax.batch.LanesExecutor` (the lane engine on all local devices);
            :class:`~paradyn_jax.batch.VmapExecutor` (the plain reference);
            :class:`~paradyn_jax.batch.DaskExecutor` (a Dask cluster; the ``cluster``
            extra).
        on_chunk: called as results arrive with ``{"index": case indices, <output>: values}``
            (the command line writes them to the sweep file as they come).
        progress: show a progress bar (tqdm when installed) with cases/s and ETA.
        **deprecated: the first release's ``method``, ``lanes``, ``chunk_size``, ``devices``,
            ``dt``, ``client`` (now executor fields) and ``solver``, ``max_steps``, ``dt0``,
            ``pcoeff``, ``icoeff`` (now ``config``), with a ``DeprecationWarning``.

    Returns:
        dict of NumPy arrays (N,): ``damping_ratio``, ``period_s``, ``amplitude_deg``,
        ``class`` (names from :data:`paradyn_jax.CLASSES`), ``status`` (names from
        :data:`paradyn_jax.batch.STATUSES`), ``steps``, ``cycles``, ``final_alpha_deg``,
        ``descent_speed``. A case that fails (too many steps, a non-finite state,
        non-physical parameters) is recorded with its status; the sweep goes on.
    """
    executor = _executor(executor, {k: deprecated.pop(k) for k in _EXECUTOR_KEYWORDS
                                    if k in deprecated})
    unknown = sorted(set(deprecated) - set(_configs.SETTINGS))
    if unknown:
        raise TypeError(f"sweep() got an unexpected keyword argument {unknown[0]!r}")
    config = _configs.resolve(config, _configs.SWEEP, "sweep", rtol=rtol, atol=atol,
                              **deprecated)
    t1 = positive_number("sweep: t1", t1)
    finite_number("sweep: theta0_deg", theta0_deg)
    values, n = case_arrays(system, cases)
    valid = case_validity(system, values, n)
    if "theta0_deg" not in values:
        values["theta0_deg"] = np.full(n, float(theta0_deg))
    # Non-physical cases are computed with the base values, then marked invalid.
    safe = {k: np.where(valid, v, base_value(system, k, theta0_deg)) for k, v in values.items()}
    result = {k: np.full(n, np.nan) for k in FLOAT_OUTPUTS}
    result.update({k: np.zeros(n, np.int64) for k in INT_OUTPUTS})
    result["class"] = np.full(n, DIVERGENT, np.int64)
    result["status"] = np.full(n, INVALID, np.int64)
    bar = ProgressBar(n, enabled=progress, unit="case")

    def deliver(idx, chunk):
        bad = idx[~valid[idx]]
        for k in result:
            result[k][idx] = chunk[k]
        result["class"][bad] = DIVERGENT
        result["status"][bad] = INVALID
        for k in FLOAT_OUTPUTS:
            result[k][bad] = np.nan
        for k in INT_OUTPUTS:
            result[k][bad] = 0
        if on_chunk is not None:
            chunk_out = {k: result[k][idx] for k in result}
            chunk_out["index"] = idx
            on_chunk(named(chunk_out))
        bar.update(len(idx))

    kw = dict(t1=float(t1), config=config, theta0_deg=float(theta0_deg))
    if hasattr(executor, "client"):
        kw["progress"] = bar
    with bar:
        executor.run(system, safe, n, deliver, **kw)
    return named(result)


def named(res: dict) -> dict:
    """``class`` and ``status`` codes as their names (object arrays)."""
    out = dict(res)
    if "class" in out:
        out["class"] = np.asarray(CLASSES, dtype=object)[np.asarray(out["class"], int)]
    if "status" in out:
        out["status"] = np.asarray(STATUSES, dtype=object)[np.asarray(out["status"], int)]
    return out


def _executor(executor, legacy: dict):
    if not legacy:
        return LanesExecutor() if executor is None else executor
    if executor is not None:
        raise ParadynError(f"sweep: give the executor or {', '.join(sorted(legacy))}, "
                           "not both")
    import warnings

    warnings.warn(f"sweep: the keywords {', '.join(sorted(legacy))} are deprecated; pass "
                  "executor=paradyn_jax.batch.LanesExecutor(lanes=..., chunk_size=..., "
                  "devices=...), VmapExecutor(chunk_size=..., dt=...) or "
                  "DaskExecutor(client, chunk_size=..., lanes=...)",
                  DeprecationWarning, stacklevel=3)
    method = legacy.get("method", "lanes")
    if legacy.get("client") is not None:
        from .dask import DaskExecutor
        return DaskExecutor(legacy["client"], chunk_size=legacy.get("chunk_size"),
                            lanes=legacy.get("lanes"))
    if method == "lanes":
        devices = legacy.get("devices")
        return LanesExecutor(lanes=legacy.get("lanes"), chunk_size=legacy.get("chunk_size"),
                             devices=None if devices is None else tuple(devices))
    if method == "vmap":
        return VmapExecutor(chunk_size=legacy.get("chunk_size") or 256,
                            dt=legacy.get("dt") or 0.01)
    raise ParadynError(f"method: must be 'lanes' or 'vmap', got {method!r}")
