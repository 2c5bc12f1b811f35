"""The worked examples in ``examples/``, each run as a user runs it (``python
examples/NAME.py``, in its own process) in its quick mode (``PARADYN_EXAMPLE_QUICK=1``):
it exits 0, writes its figures, and its physical claim holds.

The examples of the selected tests start together (their compilations share the cores) and
share the session's persistent compilation cache (``JAX_COMPILATION_CACHE_DIR``, set by
``conftest.py``). ``examples/identify_logged_drop.py`` has its own test.
"""

import json
import os
import pathlib
import subprocess
import sys

import h5py
import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
#: The example each test runs.
EXAMPLE_OF = {"test_design_sweep_finds_the_papers_trends": "design_sweep",
              "test_stability_design_reaches_both_targets_by_simulation": "stability_design",
              "test_cluster_sweep_resumes_to_the_local_results": "cluster_sweep"}
TIMEOUT_S = 600


@pytest.fixture(scope="module")
def runs(request, tmp_path_factory):
    """``{name: (process, output folder, log file)}`` of the examples the selected tests of
    this module need, all started at once."""
    selected = {item.name for item in request.session.items
                if getattr(item, "module", None) is request.module}
    base = tmp_path_factory.mktemp("examples")
    started = {}
    for test, name in EXAMPLE_OF.items():
        if test not in selected:
            continue
        out = base / name
        env = dict(os.environ, PARADYN_EXAMPLE_QUICK="1", PARADYN_EXAMPLE_OUT=str(out),
                   MPLBACKEND="Agg", PYTHONUNBUFFERED="1")
        log = open(base / f"{name}.log", "w")
        proc = subprocess.Popen([sys.executable, str(ROOT / "examples" / f"{name}.py")],
                                cwd=base, env=env, stdout=log, stderr=subprocess.STDOUT)
        started[name] = (proc, out, log)
    yield started
    for proc, _, log in started.values():
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()


def finished(runs, name) -> tuple[pathlib.Path, dict]:
    """Wait for the example; assert it exited 0 and wrote its figures. Returns its output
    folder and its ``summary.json``."""
    proc, out, log = runs[name]
    try:
        code = proc.wait(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        code = proc.wait()
    log.flush()
    text = pathlib.Path(log.name).read_text()
    assert code == 0, f"examples/{name}.py exited {code}:\n{text[-4000:]}"
    summary = json.loads((out / "summary.json").read_text())
    for figure in summary["figures"]:
        path = out / figure
        assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", figure
    return out, summary


def test_design_sweep_finds_the_papers_trends(runs):
    out, summary = finished(runs, "design_sweep")
    with h5py.File(out / "sweep.h5", "r") as f:
        assert f["done"][...].all() and f["damping_ratio"].shape == (summary["cases"],)
    statements = {c["statement"]: c["pass"] for c in summary["checks"]}
    # Eaton's conclusions: damping and period increase with A11 and decrease with A33.
    assert statements == {"damping increases with A11": True, "damping decreases with A33": True,
                          "period increases with A11": True, "period decreases with A33": True}


def test_stability_design_reaches_both_targets_by_simulation(runs):
    _, summary = finished(runs, "stability_design")
    targets, simulated = summary["targets"], summary["simulated"]
    base = summary["history"][0]
    # The baseline misses both targets by far more than the tolerance below ...
    assert abs(base["zeta"] - targets["zeta"]) > 0.03
    assert abs(base["xi"] - targets["xi"]) > 0.03
    # ... and the design meets both, measured from simulated trajectories by the log
    # decrement of their extrema: a kick about the trim (the pendulum mode) and the 30 deg
    # release (the large-disturbance mean over the resolved cycles).
    assert abs(simulated["zeta"] - targets["zeta"]) < 0.01, simulated
    assert abs(simulated["xi"] - targets["xi"]) < 0.015, simulated
    assert np.ptp(simulated["zeta_cycles"]) < 0.005   # one damped mode, not a mixture
    assert summary["design"]["Cmq"] < summary["baseline"]["Cmq"]   # more pitch damping


def test_cluster_sweep_resumes_to_the_local_results(runs):
    out, summary = finished(runs, "cluster_sweep")
    n = summary["cases"]
    # The client stopped with part of the file written; the resume computed only the rest.
    assert 0 < summary["done_before_resume"] < n
    assert summary["resumed"] == n - summary["done_before_resume"]
    assert summary["done"] == n
    with h5py.File(out / "sweep.h5", "r") as f:
        assert f["done"][...].all()
        classes = {c.decode() for c in f["class"][...]}
    assert len(classes) >= 2   # the cases span more than one kind of motion
    # Every output of every case is the one-device local sweep's, to the bit.
    assert all(summary["identical"].values()), summary["identical"]
    assert sum(summary["worker_chunks"].values()) >= 2
    # The workers (one device each) loaded the engine the reference compiled for one device
    # of the client's two, from the shared program store: none compiled it.
    assert set(summary["worker_pool_compiles"].values()) == {0}, summary["worker_pool_compiles"]
