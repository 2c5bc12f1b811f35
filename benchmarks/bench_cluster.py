"""Benchmark: one sweep on this machine, locally (one process sharded over ``--devices`` host
devices) and on a Dask ``LocalCluster`` of ``--workers`` single-threaded worker processes
(one device each, started as ``paradyn sweep --scheduler local:N`` does), through
``pj.sweep(..., executor=DaskExecutor(client))``.

    python benchmarks/bench_cluster.py [--quick] [--json FILE] [--cases 1024] [--devices 2]
        [--workers 2] [--chunk 256 --chunk 512 ...]

Cases (as ``bench_sweep.py``: ``_common.parachute``, ``_common.sweep_cases``): the flat
circular personnel parachute, Cmq = -0.08, ``mu11`` uniform in [0, 0.5] and ``mu33`` uniform
in [0, 1] (seed 0), theta0 = 30 deg, t1 = 60 s, float64, the sweep default configuration
(``paradyn_jax.solver_config.SWEEP``: Tsit5, rtol 1e-6, atol 1e-8, PI controller), default
lanes.

Measured (cases/s): the first sweep (local: compile + run; cluster: worker start-up, import,
compile + run, the cluster itself already up) and warm sweeps (median of repeats, run
round-robin with the local one; "speed vs local" is the median over rounds of the local
wall time over the cluster's), for the cluster with the default chunking and every
``--chunk``. The results of the two paths are
compared (one- and multi-device programs may round differently: the largest difference of
the damping ratio and the share of equal classes). Beside wall-clock cases/s, cases per CPU
second (this process and every worker, user + system) and the load average are printed: on
a shared machine other processes take cores from both sides, and CPU seconds are the
steadier measure of the work each path does.
"""

from __future__ import annotations

import os
import statistics
import time

import _common
from _common import T1, THETA0, enable_x64, machine, parachute, repeats, sweep_cases, table

# Host devices must be set before JAX computes anything.
_N_DEV = _common.host_devices()
enable_x64()
import numpy as np  # noqa: E402

import paradyn_jax as pj  # noqa: E402
from paradyn_jax.batch import DaskExecutor  # noqa: E402
from paradyn_jax.solver_config import SWEEP  # noqa: E402


def cpu_s() -> float:
    """CPU seconds (user + system) of this process, all threads."""
    t = os.times()
    return t.user + t.system


def cpu_total(client) -> float:
    """CPU seconds of this process and, with a client, of every worker process."""
    return cpu_s() + (sum(client.run(cpu_s).values()) if client is not None else 0.0)


def one(system, c, executor=None):
    """One sweep on ``executor`` (default: this process's lane engine): wall and CPU
    seconds (with a Dask executor, its workers' too) and the result."""
    client = getattr(executor, "client", None)
    c0, t0 = cpu_total(client), time.perf_counter()
    out = pj.sweep(system, c, theta0_deg=THETA0, t1=T1, config=SWEEP, executor=executor)
    wall = time.perf_counter() - t0
    return wall, cpu_total(client) - c0, out


def summary(n, first, warm, load):
    wall = statistics.median(w for w, _ in warm)
    cpu = statistics.median(p for _, p in warm)
    return {"first_s": first[0], "first_cpu_s": first[1], "warm_s": wall,
            "warm_samples_s": [w for w, _ in warm], "warm_cpu_s": cpu,
            "first_cases_per_s": n / first[0], "warm_cases_per_s": n / wall,
            "warm_cases_per_cpu_s": n / cpu, "load_min": min(load), "load_max": max(load)}


def agreement(a, b):
    both = np.isfinite(a["damping_ratio"]) & np.isfinite(b["damping_ratio"])
    return {"max_abs_dxi": float(np.max(np.abs(a["damping_ratio"][both]
                                               - b["damping_ratio"][both]), initial=0.0)),
            "bit_identical_xi": bool(np.array_equal(a["damping_ratio"], b["damping_ratio"],
                                                    equal_nan=True)),
            "same_class": float(np.mean(a["class"] == b["class"]))}


def run(args) -> dict:
    from paradyn_jax.batch.dask import connect, plan

    system = parachute()
    c = sweep_cases(args.cases)
    n = args.cases
    reps = repeats(args, default=3, quick=1)
    r = {"machine": machine(), "cases": n, "devices": _N_DEV, "workers": args.workers,
         "settings": {"theta0_deg": THETA0, "t1": T1, "rtol": SWEEP.rtol, "atol": SWEEP.atol}}
    runs = {"local": None}  # name -> executor (None: the local lane engine)
    first = {}
    load = {}
    w, p, ref = one(system, c)
    first["local"], load["local"] = (w, p), [os.getloadavg()[0]]
    t0 = time.perf_counter()
    client, close = connect(f"local:{args.workers}")  # as `paradyn sweep --scheduler local:N`
    r["cluster_start_s"] = time.perf_counter() - t0
    outs = {}
    try:
        for chunk in [None] + list(args.chunk):
            bounds, lanes, call = plan(n, args.workers, chunk)
            name = f"chunk {np.diff(bounds).max()} x {len(bounds) - 1}, lanes {lanes}"
            runs[name] = DaskExecutor(client, chunk_size=chunk)
            w, p, outs[name] = one(system, c, runs[name])
            first[name], load[name] = (w, p), [os.getloadavg()[0]]
        # Warm runs round-robin, so that a change of the machine's load hits every variant.
        warm = {name: [] for name in runs}
        ratio = {name: [] for name in runs if name != "local"}
        for _ in range(reps):
            for name, executor in runs.items():
                w, p, _ = one(system, c, executor)
                warm[name].append((w, p))
                load[name].append(os.getloadavg()[0])
            for name in ratio:
                ratio[name].append(warm["local"][-1][0] / warm[name][-1][0])
    finally:
        close()
    r["local"] = summary(n, first["local"], warm["local"], load["local"])
    r["cluster"] = {}
    for name in ratio:
        m = summary(n, first[name], warm[name], load[name])
        m["speed_vs_local"] = statistics.median(ratio[name])
        m["agreement_with_local"] = agreement(outs[name], ref)
        r["cluster"][name] = m
    return r


def report(r) -> str:
    def row(name, m, speed, vs):
        return [name, f"{m['first_s']:.1f}", f"{m['warm_s']:.1f}",
                f"{m['warm_cases_per_s']:.1f}", f"{m['warm_cases_per_cpu_s']:.1f}", speed,
                f"{m['load_min']:.1f}-{m['load_max']:.1f}", vs]

    rows = [row(f"local, {r['devices']} devices, 1 process", r["local"], "1", "")]
    for label, m in r["cluster"].items():
        a = m["agreement_with_local"]
        rows.append(row(f"local:{r['workers']}, {label}", m, f"{m['speed_vs_local']:.2f}",
                        f"dxi {a['max_abs_dxi']:.1e}, class {100 * a['same_class']:.0f}%"))
    head = (f"{r['cases']} cases, {r['machine']['cpu']} ({r['machine']['cores']} cores); "
            f"cluster start-up {r['cluster_start_s']:.1f} s")
    return head + "\n" + table(rows, ["run", "first s", "warm s", "warm cases/s",
                                      "cases/cpu-s", "speed vs local", "load", "results"])


def main(argv=None) -> int:
    def arguments(p):
        p.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes")
        p.add_argument("--chunk", type=int, action="append", default=[],
                       help="also time the cluster with this chunk size (repeat)")

    return _common.main("cluster", __doc__, run, report, argv, configs={"sweep": SWEEP},
                        cases=(1024, 256), devices=True, arguments=arguments)


if __name__ == "__main__":
    raise SystemExit(main())
