"""Sweeps on a Dask cluster: :class:`DaskExecutor` (``pj.sweep(..., executor=
DaskExecutor(client))``, ``paradyn sweep --scheduler``).

The case list is cut into chunks and every chunk is one Dask task. A task runs the lane
engine (:func:`paradyn_jax.batch.engine.run_lanes`, directly: the cases were checked once,
by the front end) on its worker's local devices, in float64, and returns plain NumPy arrays;
the client hands each chunk to the sweep's ``deliver`` as it completes
(``distributed.as_completed``), so only the client writes results. Dask reschedules the tasks
of a lost worker; a task that raises is retried (``retries``). A chunk's results do not depend
on which worker ran it, or how often.

Compile once per worker: the task keeps the system it rebuilt from the configuration (one
per configuration), so every chunk a worker process runs finds the same cached engine
(keyed by the system's structure and the settings). All chunks of one sweep are given the
same lane count and the same engine call size (no larger than the smallest chunk), so the
engine's input shapes, and with them its compiled program, are the same for every chunk.

Dask is imported only here, and only when a cluster is used.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import threading
import time
import uuid
from contextlib import nullcontext

import dataclasses

import numpy as np

from ..errors import CommandError, ParadynError
from .cases import FLOAT_OUTPUTS as _FLOAT_OUT
from .cases import INT_OUTPUTS as _INT_OUT
from .engine import BURST, default_lanes

MISSING_EXTRA = "--scheduler needs the cluster extra: pip install 'paradyn-jax[cluster]'"

#: Default largest chunk (cases per task).
MAX_CHUNK = 4096
#: Default smallest chunk, unless that leaves workers without one: a task has a fixed cost
#: (host-side tracing and a small compile, the pool's drain at the end of the chunk), and
#: on CPUs the lane engine runs best with 64 lanes a device, 8 or more cases each.
MIN_CHUNK = 2048
#: Retries of a task that raises (a lost worker's tasks are rescheduled regardless).
RETRIES = 2


def _distributed():
    try:
        import distributed
    except ImportError:
        raise CommandError(MISSING_EXTRA) from None
    return distributed


# -- planning ----------------------------------------------------------------------------


def plan(n: int, n_workers: int, chunk_size: int | None = None, lanes: int | None = None):
    """How a sweep of ``n`` cases is cut for ``n_workers`` worker threads.

    Returns ``(bounds, lanes, call_size)``: chunk ``i`` is cases ``bounds[i]:bounds[i+1]``
    (chunks differ in size by at most one case and are never larger than ``chunk_size``;
    by default their number is a multiple of ``n_workers`` once there are more of them),
    the lanes per device, and the cases per engine call inside a task (no larger than the
    smallest chunk, so every engine call of every chunk has the same shape).
    """
    if n < 1:
        raise ParadynError("a sweep needs at least one case")
    w = max(1, int(n_workers))
    if chunk_size is None:
        chunk_size = min(MAX_CHUNK, max(MIN_CHUNK, math.ceil(n / (4 * w))), math.ceil(n / w))
        k = math.ceil(n / chunk_size)
        if k > w:  # whole rounds of chunks, so that no worker runs a last one alone
            k = min(n, math.ceil(k / w) * w)
    else:
        chunk_size = int(chunk_size)
        if chunk_size < 1:
            raise ParadynError(f"chunk_size: must be >= 1, got {chunk_size}")
        k = math.ceil(n / chunk_size)
    sizes = np.full(k, n // k, np.int64)
    sizes[: n % k] += 1
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    smallest = int(sizes.min())
    lanes = default_lanes(smallest) if lanes is None else int(lanes)
    call_size = max(1, min(smallest, BURST * lanes))
    return bounds, lanes, call_size


# -- the worker side ---------------------------------------------------------------------

_SYSTEMS: dict = {}
_WARM: set = set()
_FIRST = threading.Lock()
_STATS = {"chunks": 0, "cases": 0, "busy_s": 0.0, "busy_cpu_s": 0.0}
_COMPILES: dict = {}
_LISTENING = []


def _count_compiles() -> None:
    """Count this process's XLA compilations per function (persistent-cache loads
    included), for :func:`worker_status`."""
    if _LISTENING:
        return
    import jax

    def listener(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            name = str(kw.get("fun_name", "?"))
            count, seconds = _COMPILES.get(name, (0, 0.0))
            _COMPILES[name] = (count + 1, seconds + float(duration))

    jax.monitoring.register_event_duration_secs_listener(listener)
    _LISTENING.append(listener)


def _system(config_json: str):
    """The system of a configuration, built once per worker process (so its leaves, and
    with them the engine cache key, are the same for every chunk)."""
    system = _SYSTEMS.get(config_json)
    if system is None:
        import jax.numpy as jnp

        from ..config import load_system
        system = _SYSTEMS[config_json] = load_system(json.loads(config_json),
                                                     dtype=jnp.float64)
    return system


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def run_chunk(config_json: str, values: dict, settings: dict) -> dict:
    """One task: the lane engine over one chunk of (checked) cases on this worker's local
    devices. ``settings``: ``t1``, ``theta0_deg``, ``lanes``, ``chunk_size`` and ``solver``
    (a :meth:`paradyn_jax.SolverConfig.to_record`).

    Returns the per-case outputs as NumPy arrays, ``class`` and ``status`` as integer
    codes (indices into :data:`paradyn_jax.CLASSES` and
    :data:`paradyn_jax.batch.cases.STATUSES`), in the order of the chunk's cases.
    """
    import jax
    jax.config.update("jax_enable_x64", True)
    _count_compiles()
    from ..solver_config import SolverConfig
    from .engine import run_lanes

    key = (config_json, json.dumps(settings, sort_keys=True))
    n = len(next(iter(values.values())))
    res = {k: np.full(n, np.nan) for k in _FLOAT_OUT}
    res.update({k: np.zeros(n, np.int64) for k in _INT_OUT + ("class", "status")})

    def deliver(idx, chunk):
        for k in res:
            res[k][idx] = chunk[k]

    # The first chunk of a kind compiles the engine; worker threads that get one at the
    # same moment wait for it instead of compiling it again.
    with nullcontext() if key in _WARM else _FIRST:
        t0, c0 = time.perf_counter(), _cpu_s()
        system = _system(config_json)
        run_lanes(system, values, n, deliver, t1=settings["t1"],
                  config=SolverConfig.from_record(settings["solver"]),
                  theta0_deg=settings["theta0_deg"], lanes=settings["lanes"],
                  chunk_size=settings["chunk_size"])
        _WARM.add(key)
        _STATS["busy_s"] += time.perf_counter() - t0
        _STATS["busy_cpu_s"] += _cpu_s() - c0
    _STATS["chunks"] += 1
    _STATS["cases"] += n
    return res


def worker_status() -> dict:
    """What this worker process holds (run it with ``client.run(worker_status)``): its
    pid, JAX devices, whether float64 is on, the systems and engines it keeps, the chunks
    and cases it has run, the wall and process CPU seconds spent in them (``busy_s``,
    ``busy_cpu_s``), the lane-pool programs its engines hold (``pool_programs``: compiled
    here or loaded from the program store, once per worker and sweep settings), and its XLA
    compilations (counts and seconds) per function since its first chunk
    (``compiles["jit(_pool)"]`` is the lane pool compiled, at most once; none where the
    program store served it)."""

    import jax

    from .engine import engine_count, pool_program_count
    return {"pid": os.getpid(), "devices": len(jax.local_devices()),
            "x64": bool(jax.config.jax_enable_x64), "systems": len(_SYSTEMS),
            "engines": engine_count(), "pool_programs": pool_program_count(), **_STATS,
            "compiles": {k: v[0] for k, v in _COMPILES.items()},
            "compile_s": {k: round(v[1], 3) for k, v in _COMPILES.items()}}


# -- the client side ---------------------------------------------------------------------


def _check_round_trip(system, config) -> None:
    import jax

    from ..config import load_system
    other = load_system(config)
    a, b = jax.tree.leaves(system), jax.tree.leaves(other)
    same = jax.tree.structure(system) == jax.tree.structure(other) and all(
        np.array_equal(np.asarray(x, np.float64), np.asarray(y, np.float64))
        for x, y in zip(a, b))
    if not same:
        raise ParadynError("system: does not round-trip through its configuration "
                           "(to_config/load_system); a cluster sweep rebuilds it on the "
                           "workers from the configuration")


def _worker_threads(client) -> int:
    try:
        return int(sum(client.nthreads().values()))
    except Exception:  # pragma: no cover - a scheduler that does not answer this
        return 1


@dataclasses.dataclass(frozen=True)
class DaskExecutor:
    """Run a sweep's chunks as Dask tasks on ``client``'s cluster.

    Attributes:
        client: a ``distributed.Client``.
        chunk_size: cases per task (default: 2048 to 4096 cases, about four tasks per
            worker thread, and at least one task per worker thread while each has 1 case).
        lanes: lanes per worker device (default from the chunk size,
            :func:`paradyn_jax.batch.engine.default_lanes`).
        retries: reruns of a task that raises.
    """

    client: object
    chunk_size: int | None = None
    lanes: int | None = None
    retries: int = RETRIES

    def run(self, system, values, n, deliver, *, t1, config, theta0_deg, progress=None):
        """The executor interface (:mod:`paradyn_jax.batch.executors`); ``progress``: a
        :class:`paradyn_jax.progress.ProgressBar` whose note shows the chunks done."""
        distributed = _distributed()
        from ..config import to_config

        client = self.client
        cfg = to_config(system)
        _check_round_trip(system, cfg)
        config_json = json.dumps(cfg, sort_keys=True)
        n_workers = _worker_threads(client)
        bounds, lanes, call_size = plan(n, n_workers, self.chunk_size, self.lanes)
        settings = dict(t1=float(t1), theta0_deg=float(theta0_deg), lanes=lanes,
                        chunk_size=call_size, solver=config.to_record())
        names = sorted(values)
        token = uuid.uuid4().hex[:10]
        pending, span = {}, {}
        for i, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
            part = {k: np.ascontiguousarray(values[k][a:b], np.float64) for k in names}
            fut = client.submit(run_chunk, config_json, part, settings,
                                key=f"paradyn-sweep-{token}-{i}", pure=False,
                                retries=self.retries)
            pending[fut.key] = fut
            span[fut.key] = (int(a), int(b))
        n_chunks, done = len(pending), 0

        def note():
            if progress is not None:
                progress.note(f"chunk {done}/{n_chunks}, {n_workers} workers")

        note()
        try:
            for fut, chunk in distributed.as_completed(list(pending.values()),
                                                       with_results=True):
                a, b = span[fut.key]
                del pending[fut.key]
                done += 1
                note()
                deliver(np.arange(a, b, dtype=np.int64), chunk)
                fut.release()
        finally:
            if pending:
                client.cancel(list(pending.values()))


# -- connecting --------------------------------------------------------------------------


def connect(spec: str):
    """A client for ``--scheduler``: ``tcp://HOST:PORT`` (an existing scheduler) or
    ``local:N`` (a LocalCluster of N single-threaded worker processes on this machine,
    closed with the client). Returns ``(client, close)``."""
    distributed = _distributed()
    spec = spec.strip()
    if spec.startswith("local:"):
        try:
            n = int(spec[len("local:"):])
        except ValueError:
            n = 0
        if n < 1:
            raise CommandError(f"--scheduler {spec}: expected local:N with N >= 1 workers")
        # The workers share a JAX persistent compilation cache (a temporary one unless
        # JAX_COMPILATION_CACHE_DIR is set): later chunks then load, instead of compile, the
        # small programs that every sweep call builds again.
        env, cache = {}, None
        if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
            cache = tempfile.mkdtemp(prefix="paradyn-jax-cache-")
            env["JAX_COMPILATION_CACHE_DIR"] = cache
        try:
            cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1,
                                               processes=True, dashboard_address=":0", env=env)
            client = distributed.Client(cluster)
        except BaseException:
            if cache:
                shutil.rmtree(cache, ignore_errors=True)
            raise

        def close():
            try:
                client.close()
                cluster.close()
            finally:
                if cache:
                    shutil.rmtree(cache, ignore_errors=True)
        return client, close
    if not spec:
        raise CommandError("--scheduler: expected an address (tcp://HOST:PORT) or local:N")
    try:
        client = distributed.Client(spec)
    except (OSError, ValueError) as e:
        msg = (str(e).splitlines() or [type(e).__name__])[0]
        raise CommandError(f"--scheduler {spec}: cannot connect ({msg})") from None
    return client, client.close
