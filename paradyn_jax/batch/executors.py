"""Where a sweep's cases run. An executor has one method,
``run(system, values, n, deliver, *, t1, config, theta0_deg)``, that computes the ``n``
(physical) cases and hands each finished batch to ``deliver(idx, chunk)`` (case indices and
outputs, ``class``/``status`` as integer codes). :func:`paradyn_jax.sweep` is the front end:
it checks the cases, picks an executor and collects what it delivers.

- :class:`LanesExecutor` (the default): the lane engine on this process's devices;
- :class:`VmapExecutor`: the plain reference, ``jax.vmap`` of the single-case assessment;
- :class:`paradyn_jax.batch.dask.DaskExecutor`: chunks as tasks on a Dask cluster, each task
  running the lane engine on its worker.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..assessment import DIVERGENCE_TILT_DEG, DIVERGENT, assess_arrays
from ..cache import cacheable_errors
from ..compiled import filter_jit
from ..solver_config import SolverConfig
from .cases import MAX_STEPS, SOLVER_FAILED, SUCCESSFUL, system_of
from .engine import run_lanes


@dataclasses.dataclass(frozen=True)
class LanesExecutor:
    """The lane engine (:mod:`paradyn_jax.batch.engine`) on this process's devices.

    Attributes:
        lanes: lanes per device (default :func:`paradyn_jax.batch.engine.default_lanes`).
        chunk_size: cases per engine call (default 16 lanes' worth over all devices); bounds
            memory and sets how often results are delivered (and written, by the CLI).
        devices: the devices to shard over (default: all local devices).
    """

    lanes: int | None = None
    chunk_size: int | None = None
    devices: tuple | None = None

    def run(self, system, values, n, deliver: Callable, *, t1: float, config: SolverConfig,
            theta0_deg: float) -> None:
        run_lanes(system, values, n, deliver, t1=t1, config=config, theta0_deg=theta0_deg,
                  lanes=self.lanes, chunk_size=self.chunk_size, devices=self.devices)


@dataclasses.dataclass(frozen=True)
class VmapExecutor:
    """The reference: ``jax.vmap`` of :func:`paradyn_jax.assessment.assess_arrays`
    (``diffeqsolve`` with samples every ``dt`` s) over chunks of ``chunk_size`` cases."""

    chunk_size: int = 256
    dt: float = 0.01

    def run(self, system, values, n, deliver: Callable, *, t1: float, config: SolverConfig,
            theta0_deg: float) -> None:
        chunk = int(self.chunk_size or 256)
        names = tuple(sorted(values))
        dtype = system.D0.dtype
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            idx = np.arange(start, stop)
            pad = np.concatenate([idx, np.full(chunk - len(idx), idx[-1])])
            vals = {k: jnp.asarray(values[k][pad], dtype) for k in names}
            with cacheable_errors():   # the status is the check; the program can be cached
                out = jax.device_get(_vmap_assess(system, vals, float(t1), float(self.dt),
                                                  config))
            m = {k: np.asarray(v)[: len(idx)] for k, v in out.items()}
            m["status"] = _vmap_status(m, config.max_steps)
            m["class"] = m["class"].astype(np.int64)
            deliver(idx, m)


@filter_jit
def _vmap_assess(system, values, t1, dt, config):
    def one(v):
        return assess_arrays(system_of(system, v), v["theta0_deg"], t1, dt=dt, config=config)
    return jax.vmap(one)(values)


def _vmap_status(m: dict, max_steps: int) -> np.ndarray:
    """Status codes of the reference's cases: ``assess_arrays`` marks a failed solve as
    divergent; a divergent case that tumbled with a finite state succeeded."""
    ok = np.isfinite(m["final_alpha_deg"])
    divergent = m["class"] == DIVERGENT
    status = np.where(divergent, SOLVER_FAILED, SUCCESSFUL)
    status = np.where(divergent & (m["max_tilt_deg"] >= DIVERGENCE_TILT_DEG) & ok, SUCCESSFUL,
                      status)
    return np.where(divergent & (m["steps"] >= max_steps), MAX_STEPS, status)
