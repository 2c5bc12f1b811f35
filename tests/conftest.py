"""Tests compute in float64 (the library never enables it on import)."""

import atexit
import ctypes
import gc
import json
import os
import pathlib
import shutil
import tempfile

import jax
import pytest

jax.config.update("jax_enable_x64", True)

#: XLA's CPU compiler set for speed of compilation, for this process and the command lines
#: and examples it starts (they inherit the environment). The suite's time is mostly
#: compilation:
#: - the loop emitters instead of the newer fusion emitters compile the filter's
#:   reverse-mode gradient in 35 instead of 60 CPU-s (it then runs 1.15x slower); the
#:   library gives its own programs this option anyway (paradyn_jax.compiled), the flag
#:   reaches the tests' own programs too;
#: - LLVM at level 0 instead of 3 (no optimisation of the generated code) takes
#:   tests/test_adjoint.py alone from 96 to 68 CPU-s, and a fresh run of the suite from 1109
#:   to 968 CPU-s (2026-12-25). Level 0 forms no fused multiply-adds, so two programs of the
#:   same solve round apart further than at level 3: the tests that compare two programs
#:   hold them to what rounding grows to over a solve, and the sweep's pool program keeps
#:   level 3 in its own options (paradyn_jax.batch.engine._POOL_COMPILER_OPTIONS), so sweeps
#:   are tested with the code users run and its tail and whole-loop forms stay bit for bit.
#: (Level 1 compiles no faster than 3.) Set before the backend starts; a caller's own
#: XLA_FLAGS are kept.
FAST_COMPILE_XLA_FLAGS = ("--xla_cpu_use_fusion_emitters=false",
                          "--xla_backend_optimization_level=0")
for _flag in FAST_COMPILE_XLA_FLAGS:
    if _flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_flag}".strip()

# One persistent compilation cache for the whole run: the command lines started as
# subprocesses, the examples and both pytest-xdist workers compile many of the same programs,
# and each is compiled once. It is kept between runs (a later run loads what an earlier one
# compiled; the cache's key is the program, its options and JAX's version, so an edit
# compiles anew only what it changed) in a folder of the user's cache, never the CLI's own
# (TEST_CACHE_FOLDER, chosen at the end of this file). ``PARADYN_TEST_CACHE=fresh`` gives the
# run a new, temporary folder (as CI's fresh machine has), ``pytest --cache-clear`` empties
# the kept one, and a caller's own JAX_COMPILATION_CACHE_DIR is used as it is. The first
# process (the xdist controller, or plain pytest) chooses the folder; the workers inherit it.
TEST_CACHE_ENV = "PARADYN_TEST_CACHE"
#: Beyond this size the kept folder loses its oldest files at the start of a run.
TEST_CACHE_MAX_BYTES = 1.0e9


def _prune(folder: str, max_bytes: float) -> None:
    """Remove the folder's oldest files (by modification time) until it holds at most half
    of ``max_bytes``, once it holds more than ``max_bytes``."""
    files = []
    for root, _, names in os.walk(folder):
        for name in names:
            path = os.path.join(root, name)
            try:
                st = os.stat(path)
            except OSError:
                continue
            files.append((st.st_mtime, st.st_size, path))
    total = sum(size for _, size, _ in files)
    if total <= max_bytes:
        return
    for _, size, path in sorted(files):
        if total <= max_bytes / 2:
            break
        try:
            os.remove(path)
            total -= size
        except OSError:
            pass


def _kept_folder(folder: str) -> str | None:
    """``folder``, pruned, or None where it cannot be made."""
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return None
    _prune(folder, TEST_CACHE_MAX_BYTES)
    return folder

DATA = pathlib.Path(__file__).parent / "data"

#: The modules that take longest (mostly compilation), slowest first. pytest-xdist's
#: ``--dist loadfile --no-loadscope-reorder`` (``pyproject.toml``) hands whole modules to the
#: workers in collection order, so these start first and the short ones fill in at the end:
#: neither worker idles while the other still runs a long module. (Without
#: ``--no-loadscope-reorder``, xdist 3.8 and later order the modules by their number of tests
#: instead.) Every other module keeps its place after them.
SLOWEST_MODULES = ("test_sweep.py", "test_adjoint.py", "test_forward_mode.py",
                   "test_identify_imu.py", "test_examples.py", "test_kalman.py",
                   "test_stability.py", "test_identify.py", "test_demo.py",
                   "test_filter_error.py", "test_distributed.py", "test_gradients.py",
                   "test_identifiability.py", "test_conservation.py", "test_cache.py",
                   "test_table1.py", "test_design.py", "test_synth.py", "test_aero.py",
                   "test_imu_signals.py", "test_cycle_folds.py", "test_cli_sweep.py",
                   "test_logger_import.py", "test_bifurcation.py", "test_cli_simulate.py",
                   "test_example_logged_drop.py", "test_wheel.py")

#: A worker whose resident memory is above this after a module drops JAX's compiled programs
#: (the next module that needs one compiles it again, or loads it from the persistent cache).
CLEAR_CACHES_ABOVE_BYTES = 1.0e9

#: The same check before each test, at a higher mark: a few modules compile several large
#: gradient programs (one takes ~0.6 GB while XLA compiles it), so a worker could pass 2 GB
#: inside a module (2.04 GB in test_forward_mode.py). Dropping the compiled programs
#: mid-module costs a recompile where a later test of that module calls the same program
#: (the small ones too come back from the persistent cache, see the end of this file); at
#: 1.2 GB this happened 17 times in a run and cost more time than it saved memory.
CLEAR_CACHES_BEFORE_A_TEST_ABOVE_BYTES = 1.4e9


def pytest_configure(config):
    """``pytest --cache-clear`` empties the kept compilation cache too (in the first process
    only, before any test compiles)."""
    folder = os.environ["JAX_COMPILATION_CACHE_DIR"]
    if (config.getoption("cacheclear", False) and not hasattr(config, "workerinput")
            and os.path.realpath(folder) == os.path.realpath(TEST_CACHE_FOLDER)):
        shutil.rmtree(folder, ignore_errors=True)
        os.makedirs(folder, exist_ok=True)


def pytest_collection_modifyitems(session, config, items):
    """Run the slowest modules first (:data:`SLOWEST_MODULES`); the order of the tests within
    a module and of the other modules is kept (the sort is stable)."""
    rank = {name: i for i, name in enumerate(SLOWEST_MODULES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def _resident_bytes() -> float | None:
    """This process's resident memory in bytes, or None where it cannot be read."""
    try:
        import psutil
    except ImportError:  # pragma: no cover - psutil comes with the test extra's distributed
        return None
    return float(psutil.Process().memory_info().rss)


def _return_freed_memory() -> None:
    """Hand the heap's free pages back to the system (glibc keeps them otherwise, so a
    process that once held many compiled programs stays that large)."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: nothing to do
        pass


def _drop_compiled_programs() -> None:
    """Drop JAX's compiled programs and collect all garbage, the frozen objects included
    (:func:`bounded_memory`); they are frozen again after."""
    jax.clear_caches()
    frozen = gc.get_freeze_count()
    gc.unfreeze()
    gc.collect()
    if frozen:
        gc.freeze()
    _return_freed_memory()


#: Python's cyclic garbage collector in the workers. A worker's heap grows to millions of
#: objects (JAX's traces, jaxprs and caches) and the collector's full collections scan all of
#: them: in a fresh run they took 31 of each worker's 370 CPU-s (2026-12-25). So each module
#: freezes what is alive when it starts (``gc.freeze``: the collections scan only what the
#: module makes), and the youngest generation is collected after 10,000 new objects instead
#: of 700 (fewer short-lived objects reach the old generations). Together: 12-15 s of
#: collection per worker, the same peak memory. Everything frozen is collected again, in full,
#: whenever a worker drops its compiled programs (a module ending above
#: :data:`CLEAR_CACHES_ABOVE_BYTES`, a test starting above
#: :data:`CLEAR_CACHES_BEFORE_A_TEST_ABOVE_BYTES`), so garbage held among frozen objects
#: stays bounded.
GC_THRESHOLDS = (10_000, 10, 10)
gc.set_threshold(*GC_THRESHOLDS)


@pytest.fixture(scope="module", autouse=True)
def bounded_memory():
    """After each module (its own module fixtures are torn down first), collect its garbage
    and return the freed memory; if the worker is still above
    :data:`CLEAR_CACHES_ABOVE_BYTES`, drop JAX's compiled programs and collect in full. This
    bounds a worker's memory over the whole run. While the module runs, what was alive at
    its start is frozen out of the collector (:data:`GC_THRESHOLDS`)."""
    gc.freeze()
    yield
    gc.collect()
    _return_freed_memory()
    rss = _resident_bytes()
    if rss is None or rss > CLEAR_CACHES_ABOVE_BYTES:
        _drop_compiled_programs()


@pytest.fixture(autouse=True)
def bounded_memory_within_a_module():
    """Before each test, drop JAX's compiled programs if the worker is above
    :data:`CLEAR_CACHES_BEFORE_A_TEST_ABOVE_BYTES` (the module's fixtures keep their
    values; only compiled code goes)."""
    rss = _resident_bytes()
    if rss is not None and rss > CLEAR_CACHES_BEFORE_A_TEST_ABOVE_BYTES:
        _drop_compiled_programs()
    yield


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

# Every program goes to the run's compilation cache, the small ones too, as the command lines
# do (paradyn_jax.cache.MIN_COMPILE_SECONDS): a worker that drops its compiled programs
# (bounded_memory) loads the eager operations and small programs back from disk. Imported
# after the device count is set, as the test modules import paradyn_jax.
from paradyn_jax.cache import MIN_COMPILE_SECONDS, cache_home  # noqa: E402

#: The compilation cache kept between runs (see the top of this file): ``test-xla`` in the
#: project's user cache folder, beside the command lines' ``xla``.
TEST_CACHE_FOLDER = os.path.join(cache_home(), "test-xla")
if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    _CACHE = None
    if os.environ.get(TEST_CACHE_ENV, "").strip().lower() != "fresh":
        _CACHE = _kept_folder(TEST_CACHE_FOLDER)
    if _CACHE is None:
        _CACHE = tempfile.mkdtemp(prefix="paradyn-test-xla-")
        atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
