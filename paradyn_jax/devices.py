"""Every core by default: one JAX CPU device per core this process may use.

JAX runs a CPU program on one host device, and a device runs this model's small kernels on
one core; the sweep engine shards its lanes over the local devices, so it uses as many cores
as there are devices. JAX starts with one CPU device unless told otherwise, and the number
can only be set before its backend starts (the first array, the first ``jax.devices()``).

The rule (:func:`use_all_cores`, applied when ``paradyn_jax`` is imported):

- if the backend has not started and nobody chose the number of CPU devices
  (``jax_num_cpu_devices`` is unset, ``XLA_FLAGS`` has no
  ``--xla_force_host_platform_device_count``), paradyn-jax asks for one CPU device per core
  of the process's CPU affinity mask;
- ``PARADYN_CPU_DEVICES=N`` asks for N instead, ``PARADYN_CPU_DEVICES=0`` leaves JAX alone;
- inside a Dask worker nothing is changed: a worker thread is one core (docs/cluster.md);
- if the backend has already started (JAX arrays were made before ``import paradyn_jax``),
  nothing can be changed: :func:`status` says so, and sweeps run on the devices JAX has.
  Import paradyn_jax first, or set ``jax.config.update("jax_num_cpu_devices", N)`` yourself.

Only the number of CPU devices changes: computations still run on the first device unless
they are sharded (the sweep), and GPU devices are not touched.
"""

from __future__ import annotations

import os
import sys

ENV = "PARADYN_CPU_DEVICES"

#: What :func:`use_all_cores` did in this process (``status()``).
_STATUS = {"requested": None, "reason": "not applied"}


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity mask; ``os.cpu_count()`` where the
    platform has no mask)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


def _in_dask_worker() -> bool:
    worker = sys.modules.get("distributed.worker")
    cls = getattr(worker, "Worker", None)
    return bool(getattr(cls, "_instances", ()))


def _backend_started() -> bool:
    """Whether JAX's backend has started in this process (the device count is fixed)."""
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except Exception:  # pragma: no cover - a JAX without this probe: assume started
        return True


def use_all_cores() -> int | None:
    """Apply the rule of this module; returns the number of CPU devices asked for, or None
    where nothing was changed (``status()["reason"]`` says why)."""
    import jax

    wanted = os.environ.get(ENV, "").strip()
    if wanted in ("0", "off", "no"):
        return _done(None, f"{ENV}={wanted}: left as JAX has it")
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return _done(None, "XLA_FLAGS sets the host device count")
    if int(jax.config.jax_num_cpu_devices) > 0:
        return _done(None, f"jax_num_cpu_devices = {jax.config.jax_num_cpu_devices} was set "
                           "by the caller")
    if _in_dask_worker():
        return _done(None, "a Dask worker: one device per worker thread")
    if _backend_started():
        return _done(None, "JAX's backend had started before paradyn_jax was imported; "
                           "sweeps use the devices it has")
    try:
        n = int(wanted) if wanted else available_cores()
    except ValueError:
        return _done(None, f"{ENV}={wanted!r} is not a number: left as JAX has it")
    if n < 1:
        return _done(None, f"{ENV}={wanted}: left as JAX has it")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError as e:  # pragma: no cover - started between the probe and here
        return _done(None, f"JAX refused: {e}")
    return _done(n, f"{n} CPU devices (one per core)" if not wanted
                 else f"{n} CPU devices ({ENV})")


def _done(n, reason):
    _STATUS.update(requested=n, reason=reason)
    return n


def status() -> dict:
    """What the rule did in this process: ``{"requested": N or None, "reason": text,
    "devices": the JAX devices now}`` (asking for the devices starts the backend)."""
    import jax

    return {**_STATUS, "devices": [str(d) for d in jax.devices()]}
