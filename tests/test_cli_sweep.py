"""`paradyn sweep` and `paradyn plot-sweep`: the HDF5 layout, kill-and-resume, errors."""

import json
import os
import sys

import h5py
import numpy as np
import pytest

from conftest import kill_after_first_chunk
from paradyn_jax.cli import main
from paradyn_jax.batch.file import read

# 64 cases in four chunks, with the lanes and chunk size of tests/test_sweep.py's sweeps (the
# same flat circular system, names and solver): the same pool program, so the program store
# of the run's cache serves it to this module and its killed subprocess instead of a compile.
ARGS = ["--grid", "mu11=0:0.5:8", "--grid", "mu33=0.2:1:8", "--t1", "30", "--devices", "2",
        "--lanes", "8", "--chunk", "16"]


@pytest.fixture(scope="module")
def config(flat_circular_config):
    return flat_circular_config


@pytest.fixture(scope="module")
def full(config, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("full") / "full.h5")
    assert main(["sweep", config, *ARGS, "--out", out, "--quiet"]) == 0
    return out


def test_layout(full):
    with h5py.File(full, "r") as f:
        assert json.loads(f.attrs["grid"])["shape"] == [8, 8]
        assert json.loads(f.attrs["config"])["canopy"]["Cmq"] == -0.08
        for name in ("mu11", "mu33", "damping_ratio", "period_s", "amplitude_deg", "class",
                     "status", "steps", "done"):
            assert f[name].shape == (64,), name
        np.testing.assert_allclose(f["mu11"][...].reshape(8, 8)[:, 0], np.linspace(0, 0.5, 8))
    res = read(full)
    assert res["done"].all() and set(res["status"]) == {"successful"}
    assert set(res["class"]) <= {"convergent", "limit_cycle", "steady_glide",
                                 "critically_damped", "divergent"}


def test_kill_and_resume_gives_the_same_file(config, full, tmp_path):
    out = str(tmp_path / "killed.h5")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    kill_after_first_chunk([sys.executable, "-m", "paradyn_jax.cli", "sweep", config, *ARGS,
                            "--out", out, "--quiet"], env)
    partial = read(out)
    assert 0 < partial["done"].sum() < 64  # killed part-way
    assert main(["sweep", config, *ARGS, "--out", out, "--resume", "--quiet"]) == 0
    a, b = read(full), read(out)
    for key in a:
        if key != "attrs":
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert a["attrs"] == b["attrs"]


def test_resume_refuses_a_different_sweep(config, full, capsys):
    assert main(["sweep", config, "--grid", "mu11=0:0.5:3", "--out", full, "--resume"]) == 2
    assert "attribute 'grid' differs" in capsys.readouterr().err
    assert main(["sweep", config, *ARGS, "--out", full]) == 2
    assert "exists; use --resume" in capsys.readouterr().err


def test_plot_sweep(full, tmp_path):
    png = tmp_path / "maps.png"
    assert main(["plot-sweep", full, "--x", "mu11", "--y", "mu33", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args, message", [
    (["--grid", "mu11=0:0.5"], "expected NAME=START:STOP:N"),
    (["--grid", "mu12=0:0.5:3"], "cases.mu12: unknown sweep value"),
    (["--random", "mu11=0:1"], "--random needs --cases N"),
    ([], "nothing to sweep"),
    (["--grid", "mu11=0:0.5:3", "--t1", "-1"], "--t1: must be a finite number > 0, got -1.0"),
    (["--grid", "mu11=0:0.5:3", "--t1", "nan"], "--t1: must be a finite number > 0"),
    (["--grid", "mu11=0:0.5:3", "--theta0", "inf"], "--theta0: must be finite, got inf"),
])
def test_bad_sweep_arguments(config, tmp_path, capsys, args, message):
    out = tmp_path / "x.h5"
    assert main(["sweep", config, *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_file_records_the_solver_configuration(config, full, capsys):
    # The settings are the release, the record length and SolverConfig.to_record(): the
    # file says how it was computed, and a resume with another solve is refused.
    from paradyn_jax.solver_config import SWEEP, SolverConfig

    settings = read(full)["attrs"]["settings"]
    assert settings == {"theta0_deg": 30.0, "t1": 30.0, **SWEEP.to_record()}
    assert SolverConfig.from_record(settings) == SWEEP
    assert main(["sweep", config, *ARGS, "--rtol", "1e-7", "--out", full, "--resume"]) == 2
    assert "attribute 'settings' differs" in capsys.readouterr().err
