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


def test_library_programs_with_a_solve_can_be_kept(caplog):
    """``pj.assess``, ``pj.simulate`` called on values and the fit's residual program trace
    their solves without equinox's host-callback checks (paradyn_jax.cache.cacheable_errors;
    the status, the result and the per-drop ``ok`` are the checks), so that JAX's
    persistent compilation cache (on in this test process, tests/conftest.py) writes them or
    finds them there: a later process with ``pj.enable_compilation_cache()`` does not
    compile them again."""
    import logging

    import numpy as np

    import paradyn_jax as pj
    from fit.droptest import DropTest, Signal
    from fit.problem import Problem

    caplog.set_level(logging.DEBUG, logger="jax._src.compiler")
    system = pj.personnel("flat_circular", Cmq=-0.08)
    pj.assess(system, t1=2.25)   # a record length no other test uses: a program of its own
    pj.simulate(system, pj.initial_state(system, 30.0), np.linspace(0.0, 2.25, 7))
    # A drop of ten GPS positions (any finite values serve: the program is what is checked).
    t = np.arange(10) / 10.0
    drop = DropTest(time=t, signals={"pos_ned": Signal.of(
        "pos_ned", np.stack([0 * t, 0 * t, 5.0 * t], axis=1), 0.5)},
        config=pj.to_config(system), initial_state=np.asarray(pj.initial_state(system, 0.0)))
    problem = Problem([drop], ("mu11",))
    assert np.isfinite(problem.evaluate(problem.x0)["value"])
    for module in ("jit__assess_jit", "jit__checked_solve", "jit_evaluate"):
        assert (f"cache hit for '{module}'" in caplog.text
                or f"'{module}' took at least" in caplog.text), module
        assert f"entry for '{module}' because it uses host" not in caplog.text, module


def test_cacheable_errors_restores_the_setting_when_threads_overlap():
    """Two threads inside ``cacheable_errors`` at once, the first leaving first: both trace
    with NaN checks while inside, and equinox's setting is the original after both."""
    import threading

    from equinox import _errors

    from paradyn_jax.cache import cacheable_errors

    original = _errors.EQX_ON_ERROR
    second_inside, first_left = threading.Event(), threading.Event()
    seen = []

    def first():
        with cacheable_errors():
            second_inside.wait(5)
            seen.append(_errors.EQX_ON_ERROR)
        first_left.set()

    def second():
        with cacheable_errors():
            second_inside.set()
            first_left.wait(5)
            seen.append(_errors.EQX_ON_ERROR)

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert seen == ["nan", "nan"]
    assert _errors.EQX_ON_ERROR == original
