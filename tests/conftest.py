"""Tests compute in float64 (the library never enables it on import)."""

import atexit
import json
import os
import pathlib
import shutil
import tempfile

import jax
import pytest

jax.config.update("jax_enable_x64", True)

# One persistent compilation cache for the whole run, kept out of the user's ~/.cache: the
# command lines started as subprocesses, the examples and both pytest-xdist workers compile
# many of the same programs, and each is compiled once. The first process (the xdist
# controller, or plain pytest) makes the folder; the workers inherit it and leave it alone.
if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    _CACHE = tempfile.mkdtemp(prefix="paradyn-test-xla-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
    atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])

DATA = pathlib.Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def reference_vector_field():
    """Independent NumPy answers of docs/model.md: 35 ``{config, t, y, dy}`` cases."""
    return json.loads((DATA / "vector_field.json").read_text())["cases"]


@pytest.fixture(scope="session")
def reference_trajectories():
    """Two 20 s trajectories of docs/model.md integrated with DOP853 at rtol = atol = 1e-11."""
    return json.loads((DATA / "trajectories.json").read_text())["trajectories"]

@pytest.fixture(scope="module")
def flat_circular_config(tmp_path_factory):
    """A configuration file of the flat circular personnel parachute (Cmq -0.08)."""
    from paradyn_jax.presets import personnel_config

    path = tmp_path_factory.mktemp("config") / "system.json"
    path.write_text(json.dumps(personnel_config("flat_circular", Cmq=-0.08)))
    return str(path)


def kill_after_first_chunk(cmd, env) -> None:
    """Run a ``paradyn sweep ... --quiet`` command and SIGKILL it as soon as it reports its
    first written chunk (the sweep file then holds some, not all, cases)."""
    import signal
    import subprocess

    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    for line in proc.stdout:
        if line.startswith("chunk written"):
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait()


# Two host devices, so that sharded code (the sweep) is exercised as on a multi-device
# machine; everything else runs on the first device as usual.
jax.config.update("jax_num_cpu_devices", 2)
