"""The command lines keep their compiled programs in JAX's persistent compilation cache (a
second run loads them) and their traced ones beside it (paradyn_jax.exported: a second run
does not trace), the largest one included (its runtime checks traced without a host
callback); PARADYN_COMPILATION_CACHE=0 turns both off."""

import os
import subprocess
import sys

import pytest


def simulate(config, out, home, **env):
    """``paradyn simulate`` in a fresh process whose user cache folder is ``home``."""
    base = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    return subprocess.run(
        [sys.executable, "-m", "paradyn_jax.cli", "simulate", config, "--t1", "2",
         "--out", str(out)], capture_output=True, text=True, check=True,
        env={**base, "XDG_CACHE_HOME": str(home), **env})


@pytest.fixture(scope="module")
def first_run(flat_circular_config, tmp_path_factory):
    home = tmp_path_factory.mktemp("home")
    simulate(flat_circular_config, home / "a.h5", home)
    return home / "paradyn-jax" / "xla"


def test_the_trajectory_program_is_cached(first_run):
    import pickle

    from paradyn_jax.exported import SUFFIX

    # The stored trajectory program (with the release check of the configuration's
    # loading), each with its compiled executable, or else its compile in the cache.
    stored = os.listdir(first_run / "paradyn-exported")
    for name in ("simulate-", "release-check-"):
        (file,) = [n for n in stored if n.startswith(name) and n.endswith(SUFFIX)]
        with open(first_run / "paradyn-exported" / file, "rb") as f:
            executable = pickle.load(f)["executable"]
        assert executable is not None or any(n.startswith("jit_call-")
                                             for n in os.listdir(first_run)), file


def test_a_second_run_gives_the_same_file(first_run, flat_circular_config, tmp_path):
    import h5py
    import numpy as np

    simulate(flat_circular_config, tmp_path / "b.h5", first_run.parent.parent)
    with h5py.File(first_run.parent.parent / "a.h5") as a, h5py.File(tmp_path / "b.h5") as b:
        np.testing.assert_array_equal(a["state"][...], b["state"][...])


def test_the_cache_can_be_turned_off(flat_circular_config, tmp_path):
    simulate(flat_circular_config, tmp_path / "c.h5", tmp_path, PARADYN_COMPILATION_CACHE="0")
    assert not (tmp_path / "paradyn-jax").exists()
