"""Batched sweeps: many parameter cases of the section 9 assessment (docs/model.md).

- :mod:`~paradyn_jax.batch.cases`: which values a case may set, the case arrays, which
  cases are physical, the per-case statuses;
- :mod:`~paradyn_jax.batch.engine`: the lane engine (cases stepped at their own pace);
- :mod:`~paradyn_jax.batch.executors`: where cases run (the lane engine here, the plain
  ``vmap`` reference); :mod:`~paradyn_jax.batch.dask`: on a Dask cluster;
- :mod:`~paradyn_jax.batch.sweep`: the front end, :func:`paradyn_jax.sweep`;
- :mod:`~paradyn_jax.batch.file`: the resumable HDF5 sweep file.
"""

from .cases import METRICS as METRICS
from .cases import STATUSES as STATUSES
from .cases import sweepable_names as sweepable_names
from .dask import DaskExecutor as DaskExecutor
from .engine import default_lanes as default_lanes
from .executors import LanesExecutor as LanesExecutor
from .executors import VmapExecutor as VmapExecutor
from .sweep import sweep as sweep


__all__ = ["sweep", "STATUSES", "METRICS", "sweepable_names", "default_lanes",
           "LanesExecutor", "VmapExecutor", "DaskExecutor"]
