"""Sweeps on a Dask cluster (LocalCluster of two single-threaded worker processes on
loopback): the same file as a local sweep, a lost worker loses no case, a killed client
resumes, one compile per worker, the planning of chunks, and the command-line errors.

The workers have one CPU device each, and the one- and two-device programs are compiled
apart and may round differently (tests/test_sweep.py), so the local reference is a
``paradyn sweep --devices 1`` run in its own process: then the files are bit-identical.
The reference process and the workers share a JAX persistent compilation cache in a
temporary folder, so the engine is compiled once for the module (the workers load it).
"""

import os
import signal
import subprocess
import sys

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

import paradyn_jax as pj  # noqa: E402
from conftest import kill_after_first_chunk  # noqa: E402
from paradyn_jax.cli import main  # noqa: E402
from paradyn_jax.batch import DaskExecutor  # noqa: E402
from paradyn_jax.batch.engine import MAX_LANES, MIN_LANES  # noqa: E402
from paradyn_jax.batch.dask import MISSING_EXTRA, plan, worker_status  # noqa: E402
from paradyn_jax.batch.file import read  # noqa: E402

N = 32
ARGS = ["--grid", "mu11=0:0.5:8", "--grid", "mu33=0.2:1:4", "--t1", "30", "--lanes", "4",
        "--chunk", "4"]
SETTINGS = dict(theta0_deg=30.0, t1=30.0)  # the same, for pj.sweep (lanes 4, chunks of 4)


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    cache = str(tmp_path_factory.mktemp("jax-cache"))
    return dict(os.environ, JAX_COMPILATION_CACHE_DIR=cache, PYTHONUNBUFFERED="1")


@pytest.fixture(scope="module")
def config(flat_circular_config):
    return flat_circular_config


@pytest.fixture(scope="module")
def reference(config, env, tmp_path_factory):
    """The local sweep, on one device in its own process."""
    out = str(tmp_path_factory.mktemp("reference") / "local.h5")
    subprocess.run([sys.executable, "-m", "paradyn_jax.cli", "sweep", config, *ARGS,
                    "--devices", "1", "--out", out, "--quiet"], env=env, check=True,
                   stdout=subprocess.DEVNULL)
    return read(out)


@pytest.fixture(scope="module")
def client(reference, env):
    # After the reference, so that the workers find its compiled engine in the cache.
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=":0", env={"JAX_COMPILATION_CACHE_DIR":
                                     env["JAX_COMPILATION_CACHE_DIR"]})
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def assert_same_results(ref, res):
    for key in ref:
        if key != "attrs":
            np.testing.assert_array_equal(res[key], ref[key], err_msg=key)


def test_cluster_file_equals_local_file(config, reference, client, tmp_path, capsys):
    out = str(tmp_path / "cluster.h5")
    address = client.scheduler.address
    assert main(["sweep", config, *ARGS, "--scheduler", address, "--out", out,
                 "--quiet"]) == 0
    assert f"chunk written: {N}/{N} cases ({N // 4} chunks)" in capsys.readouterr().out
    res = read(out)
    assert res["done"].all()
    assert len(set(res["class"])) >= 2
    assert_same_results(reference, res)
    assert res["attrs"] == reference["attrs"]
    # Every worker: one device, float64, one system and one engine, whose one pool program
    # (compiled, or loaded from the program store beside the workers' compilation cache)
    # serves all the chunks it ran.
    status = client.run(worker_status)
    assert sum(s["chunks"] for s in status.values()) == N // 4
    for s in status.values():
        assert s["devices"] == 1 and s["x64"]
        assert s["systems"] == 1 and s["engines"] == 1
        if s["chunks"]:
            assert s["pool_programs"] == 1 and s["compiles"].get("jit(_pool)", 0) <= 1, s


def test_lost_worker_loses_no_case(config, reference, client):
    system = pj.load_system(config)
    cases = {"mu11": reference["mu11"], "mu33": reference["mu33"]}
    killed = []

    def on_chunk(chunk):
        if killed:
            return
        busy = {w: keys for w, keys in client.processing().items() if keys}
        worker = sorted(busy)[0]
        pid = client.run(os.getpid, workers=[worker])[worker]
        killed.append((worker, busy[worker]))
        os.kill(pid, signal.SIGKILL)

    out = pj.sweep(system, cases, executor=DaskExecutor(client, chunk_size=4, lanes=4),
                   on_chunk=on_chunk, **SETTINGS)
    assert killed and killed[0][1]  # the killed worker held at least one chunk
    for key in ("damping_ratio", "period_s", "amplitude_deg", "final_alpha_deg",
                "descent_speed", "cycles", "steps", "class", "status"):
        np.testing.assert_array_equal(out[key], reference[key], err_msg=key)
    client.wait_for_workers(2, timeout=120)  # the nanny has started a new worker


def test_killed_client_resumes_to_the_same_file(config, reference, client, env, tmp_path):
    out = str(tmp_path / "killed.h5")
    address = client.scheduler.address
    kill_after_first_chunk([sys.executable, "-m", "paradyn_jax.cli", "sweep", config, *ARGS,
                            "--scheduler", address, "--out", out, "--quiet"], env)
    partial = read(out)
    assert 0 < partial["done"].sum() < N  # killed part-way
    assert main(["sweep", config, *ARGS, "--scheduler", address, "--out", out, "--resume",
                 "--quiet"]) == 0
    res = read(out)
    assert_same_results(reference, res)
    assert res["attrs"] == reference["attrs"]


def test_scheduler_local_n(config, reference, env, tmp_path, monkeypatch):
    # A one-worker LocalCluster for the run; its worker inherits the module's compilation
    # cache (connect() sets up a temporary one only when none is configured).
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", env["JAX_COMPILATION_CACHE_DIR"])
    out = str(tmp_path / "local1.h5")
    grid = ["--grid", "mu11=0:0.5:8", "--grid", "mu33=0.2:0.2:1", *ARGS[4:]]
    assert main(["sweep", config, *grid, "--scheduler", "local:1", "--out", out,
                 "--quiet"]) == 0
    res = read(out)
    rows = np.arange(0, N, 4)  # mu33 = 0.2 in the reference grid
    np.testing.assert_array_equal(res["mu11"], reference["mu11"][rows])
    for key in ("damping_ratio", "period_s", "amplitude_deg", "steps", "class", "status"):
        np.testing.assert_array_equal(res[key], reference[key][rows], err_msg=key)


def test_plan():
    for n, workers in ((10_000, 2), (1_000_000, 64), (4096, 2), (1024, 2), (300, 8)):
        bounds, lanes, call = plan(n, workers)
        sizes = np.diff(bounds)
        assert bounds[0] == 0 and bounds[-1] == n
        assert sizes.max() - sizes.min() <= 1 and sizes.max() <= 4096
        assert len(sizes) % workers == 0  # whole rounds: every worker gets a chunk
        assert call <= sizes.min() and MIN_LANES <= lanes <= MAX_LANES
    # Large chunks get the engine's full lane count (the one rule, batch.default_lanes).
    assert plan(10_000, 2)[1] == MAX_LANES
    assert len(plan(1_000_000, 64)[0]) - 1 == 256
    bounds, lanes, call = plan(10, 4, chunk_size=4, lanes=4)  # as given
    assert list(np.diff(bounds)) == [4, 3, 3] and lanes == 4 and call == 3


def test_missing_extra_is_one_line(config, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    out = tmp_path / "x.h5"
    assert main(["sweep", config, *ARGS, "--scheduler", "local:2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"paradyn sweep: error: {MISSING_EXTRA}\n"
    assert not out.exists()


def test_bad_scheduler_is_one_line(config, tmp_path, capsys):
    out = tmp_path / "x.h5"
    assert main(["sweep", config, *ARGS, "--scheduler", "local:0", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--scheduler local:0: expected local:N with N >= 1" in err and err.count("\n") == 1
    assert not out.exists()
