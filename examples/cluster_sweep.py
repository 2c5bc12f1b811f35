# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # A sweep on a Dask cluster, stopped and resumed from its file
#
# `pj.sweep(..., executor=DaskExecutor(client))` cuts the cases into chunks and runs each
# chunk as one Dask task; a task runs the usual lane engine on its worker and sends NumPy
# arrays back, and only this process (the client) writes the results file
# (`docs/cluster.md`). This example
#
# 1. sweeps the cases once on this machine, on one device, as the reference;
# 2. starts a `LocalCluster` of two single-threaded worker processes (on many machines,
#    `Client("tcp://SCHEDULER:8786")` takes its place and nothing else changes);
# 3. runs the same cases on the cluster into a resumable sweep file, stops the client after
#    the first chunk has been written (as if it had been killed), and resumes the file: only
#    the cases not marked done are computed again;
# 4. checks that the cluster's results are the reference's, to the bit, and draws the map.
#
# Run it with `python examples/cluster_sweep.py` (the `cluster` extra:
# `pip install 'paradyn-jax[cluster]'`). The figures go to `$PARADYN_EXAMPLE_OUT` (default
# `./example-output/cluster_sweep`); `PARADYN_EXAMPLE_QUICK=1` sweeps 16 cases in chunks of
# 8 instead of 4096 in chunks of 512.
#
# **Why the `__name__` guards.** Dask starts worker processes by `spawn`, which runs this
# file again in each of them (as `__mp_main__`). Everything that computes, and the import of
# paradyn_jax (which would give each worker one CPU device per core instead of one per
# worker thread), happens only in the main process. In a notebook `__name__` is
# `"__main__"` too, so the cells run as they stand.

# %%
import json
import os
import time

import numpy as np

QUICK = os.environ.get("PARADYN_EXAMPLE_QUICK", "") not in ("", "0")
OUT = os.environ.get("PARADYN_EXAMPLE_OUT") or os.path.join("example-output", "cluster_sweep")
N_SIDE = 4 if QUICK else 64        # an N_SIDE x N_SIDE grid of (mu11, mu33)
CHUNK = 8 if QUICK else 512        # cases per Dask task (and per file write)
LANES = 8 if QUICK else 64         # lanes per worker device
T1 = 30.0 if QUICK else 60.0       # s, record length of every case
THETA0 = 30.0                      # deg, release pitch
WORKERS = 2

if __name__ == "__main__":
    import jax

    jax.config.update("jax_enable_x64", True)
    import matplotlib.pyplot as plt

    import paradyn_jax as pj
    from paradyn_jax.batch import DaskExecutor, LanesExecutor
    from paradyn_jax.batch import file as sweep_file
    from paradyn_jax.batch.dask import worker_status
    from paradyn_jax.cli.sweep import plot_sweep_figure
    from paradyn_jax.solver_config import SWEEP

# %% [markdown]
# ## The cases and the reference on this machine
#
# The persistent compilation cache is shared with the workers (their environment names the
# same folder), and the reference runs first: the workers then load its compiled engine
# instead of compiling it. The reference runs on one device with the cluster's lanes and
# chunk size, so it is the same compiled program as a worker's (each worker has one device).

# %%
if __name__ == "__main__":
    os.makedirs(OUT, exist_ok=True)
    cache = pj.enable_compilation_cache()
    system = pj.personnel("flat_circular", mu11=0.2, mu33=0.4, Cmq=-0.08)
    axes = [{"name": "mu11", "start": 0.0, "stop": 0.5, "n": N_SIDE},
            {"name": "mu33", "start": 0.0, "stop": 1.0, "n": N_SIDE}]
    mesh = np.meshgrid(*[np.linspace(a["start"], a["stop"], a["n"]) for a in axes],
                       indexing="ij")
    cases = {a["name"]: m.reshape(-1) for a, m in zip(axes, mesh)}
    grid = {"axes": axes, "shape": [N_SIDE, N_SIDE]}
    n = N_SIDE * N_SIDE

    t0 = time.perf_counter()
    reference = pj.sweep(system, cases, theta0_deg=THETA0, t1=T1, config=SWEEP,
                         executor=LanesExecutor(lanes=LANES, chunk_size=CHUNK,
                                                devices=tuple(jax.devices()[:1])))
    local_seconds = time.perf_counter() - t0
    print(f"reference: {n} cases on one device in {local_seconds:.1f} s (compile included)")

# %% [markdown]
# ## The cluster
#
# Two worker processes with one thread each: a worker thread is one core, and a task uses
# the devices of its worker (one CPU device). `JAX_COMPILATION_CACHE_DIR` in their
# environment points them at the cache.

# %%
if __name__ == "__main__":
    import distributed

    env = {"JAX_COMPILATION_CACHE_DIR": cache} if cache else {}
    cluster = distributed.LocalCluster(n_workers=WORKERS, threads_per_worker=1,
                                       processes=True, host="127.0.0.1",
                                       dashboard_address=":0", env=env)
    client = distributed.Client(cluster)
    print(client)

# %% [markdown]
# ## A sweep file, a client that stops, and the resume
#
# The file is created whole before the first case (every dataset allocated, a `done` flag
# per case). Each chunk's results are written, then its `done` flags. Here the client
# stops right after the first chunk is written; whatever the cluster was still running is
# cancelled.

# %%
if __name__ == "__main__":
    class ClientStopped(Exception):
        """Raised by the first write, to stop the sweep as a killed client would."""

    path = os.path.join(OUT, "sweep.h5")
    config = pj.to_config(system, name="flat circular, Cmq -0.08")
    settings = sweep_file.sweep_settings(THETA0, T1, SWEEP)
    executor = DaskExecutor(client, chunk_size=CHUNK, lanes=LANES)
    sweep_file.create(path, cases, config=config, grid=grid, settings=settings)

    writer = sweep_file.Writer(path)

    def write_then_stop(chunk):
        writer.write(chunk)
        raise ClientStopped

    t0 = time.perf_counter()
    try:
        pj.sweep(system, cases, theta0_deg=THETA0, t1=T1, config=SWEEP, executor=executor,
                 on_chunk=write_then_stop)
    except ClientStopped:
        pass
    finally:
        writer.close()
    done_before = int(sweep_file.read(path)["done"].sum())
    print(f"stopped: {done_before}/{n} cases in the file")

# %% [markdown]
# The resume: `check_compatible` refuses a file written by another sweep (other system,
# grid or settings) and returns the `done` mask; only the other cases are sent to the
# cluster, and their results go to their own places in the file (`paradyn sweep --resume`
# does the same).

# %%
if __name__ == "__main__":
    done = sweep_file.check_compatible(path, config=config, grid=grid, settings=settings)
    todo = np.flatnonzero(~done)
    writer = sweep_file.Writer(path)

    def write_in_place(chunk):
        writer.write({**chunk, "index": todo[np.asarray(chunk["index"])]})

    try:
        pj.sweep(system, {k: v[todo] for k, v in cases.items()}, theta0_deg=THETA0, t1=T1,
                 config=SWEEP, executor=executor, on_chunk=write_in_place)
    finally:
        writer.close()
    cluster_seconds = time.perf_counter() - t0
    res = sweep_file.read(path)
    print(f"resumed: {todo.size} cases computed now, {int(res['done'].sum())}/{n} done")
    workers = client.run(worker_status)
    for address, s in sorted(workers.items()):
        print(f"  worker {address}: {s['chunks']} chunks, {s['cases']} cases, "
              f"{s['devices']} device, pool programs {s['pool_programs']} "
              f"(compiled here: {s['compiles'].get('jit(_pool)', 0)})")

# %% [markdown]
# ## The same results as on this machine
#
# A case's results do not depend on the worker that ran it, on the chunking, or on how
# often it ran: every output is equal to the reference's, to the bit.

# %%
if __name__ == "__main__":
    outputs = ("damping_ratio", "period_s", "amplitude_deg", "final_alpha_deg",
               "descent_speed", "cycles", "steps", "class", "status")
    identical = {k: bool(np.array_equal(res[k], reference[k], equal_nan=k not in
                                        ("class", "status"))) for k in outputs}
    differences = {k: float(np.nanmax(np.abs(res[k] - reference[k])))
                   for k in ("damping_ratio", "period_s", "amplitude_deg")}
    print("identical to the reference:", all(identical.values()), identical)

    fig = plot_sweep_figure(res, "mu11", "mu33", plt, pj.CLASSES, res["attrs"]["grid"])
    fig.savefig(os.path.join(OUT, "maps.png"), dpi=110)
    fig, ax = plt.subplots(figsize=(5, 5), constrained_layout=True)
    ax.plot(reference["damping_ratio"], res["damping_ratio"], "o")
    ax.axline((0, 0), slope=1, color="k", lw=0.8)
    ax.set_xlabel("mean damping ratio, this machine")
    ax.set_ylabel("mean damping ratio, the cluster (stopped, resumed)")
    fig.savefig(os.path.join(OUT, "cluster_vs_local.png"), dpi=110)

    summary = {"cases": n, "chunk": CHUNK, "lanes": LANES, "workers": WORKERS,
               "done_before_resume": done_before, "resumed": int(todo.size),
               "done": int(res["done"].sum()), "identical": identical,
               "max_abs_difference": differences, "local_seconds": local_seconds,
               "cluster_seconds": cluster_seconds,
               "worker_chunks": {a: s["chunks"] for a, s in workers.items()},
               "worker_pool_compiles": {a: s["compiles"].get("jit(_pool)", 0)
                                        for a, s in workers.items()},
               "figures": ["maps.png", "cluster_vs_local.png"], "sweep_file": "sweep.h5"}
    with open(os.path.join(OUT, "summary.json"), "w", encoding="utf-8") as f:
        json.dump(summary, f, indent=1)
    client.close()
    cluster.close()
    print("wrote", OUT)
