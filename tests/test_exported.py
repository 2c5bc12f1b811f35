"""Stored programs (paradyn_jax.exported): a program traced once is read back from disk by a
later call with no trace (its compiled executable, or else its exported form), gives the same
numbers as the jitted function, and anything wrong with the store (a damaged file, an
executable that cannot be loaded, programs of older code, no folder) costs a trace or a
compile, never a failure."""

import json
import os
import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import paradyn_jax as pj
import paradyn_jax.exported as exported
from paradyn_jax.exported import call_stored

TRACES = []


def rates(system, y, scale):
    """A small program of a system (arrays and static fields) and a state."""
    TRACES.append(1)  # runs once per trace, never when a stored program runs
    return {"dy": scale * pj.vector_field(0.0, y, system), "D0": system.D0}


@pytest.fixture()
def fresh(monkeypatch):
    """No program read in this process yet."""
    monkeypatch.setattr(exported, "_LOADED", {})
    TRACES.clear()


@pytest.fixture(scope="module")
def case():
    system = pj.personnel("flat_circular", mu11=0.3)
    return system, pj.initial_state(system, 25.0)


def test_a_stored_program_runs_without_a_trace_and_agrees(fresh, case, tmp_path, monkeypatch):
    system, y = case
    direct = rates(system, y, 2.0)
    TRACES.clear()
    first = call_stored("rates", rates, (system, y), (2.0,), folder=str(tmp_path))
    assert len(TRACES) == 1
    files = os.listdir(tmp_path)
    assert len(files) == 1 and files[0].startswith("rates-") and files[0].endswith(exported.SUFFIX)
    # A new process in effect: nothing loaded, the program comes from the file.
    monkeypatch.setattr(exported, "_LOADED", {})
    again = call_stored("rates", rates, (system, y), (2.0,), folder=str(tmp_path))
    assert len(TRACES) == 1
    for out in (first, again):
        np.testing.assert_allclose(out["dy"], direct["dy"], rtol=1e-14, atol=1e-14)
        assert float(out["D0"]) == float(system.D0)
    # New values of the same shapes run the same program; the numbers follow them.
    other = pj.replace(system, mu11=0.45)
    out = call_stored("rates", rates, (other, y), (2.0,), folder=str(tmp_path))
    assert len(TRACES) == 1
    np.testing.assert_allclose(out["dy"], rates(other, y, 2.0)["dy"], rtol=1e-14, atol=1e-14)


def test_a_different_program_is_not_confused_with_a_stored_one(fresh, case, tmp_path):
    system, y = case
    call_stored("rates", rates, (system, y), (2.0,), folder=str(tmp_path))
    # Another static argument, another static field, another dtype: three new programs.
    call_stored("rates", rates, (system, y), (3.0,), folder=str(tmp_path))
    tory = pj.personnel("flat_circular", mu11=0.3, formulation="tory_ayres")
    out = call_stored("rates", rates, (tory, y), (2.0,), folder=str(tmp_path))
    direct = rates(tory, y, 2.0)["dy"]
    assert np.max(np.abs(direct - rates(system, y, 2.0)["dy"])) > 1e-6
    np.testing.assert_allclose(out["dy"], direct, rtol=1e-14, atol=1e-14)
    call_stored("rates", rates, (system, y.astype(jnp.float32)), (2.0,), folder=str(tmp_path))
    assert len(os.listdir(tmp_path)) == 4
    assert len(TRACES) == 6  # four programs traced, two direct calls


def test_a_damaged_file_is_traced_anew_and_replaced(fresh, case, tmp_path, monkeypatch):
    system, y = case
    call_stored("rates", rates, (system, y), (2.0,), folder=str(tmp_path))
    (path,) = [tmp_path / n for n in os.listdir(tmp_path)]
    path.write_bytes(b"not a program")
    monkeypatch.setattr(exported, "_LOADED", {})
    out = call_stored("rates", rates, (system, y), (2.0,), folder=str(tmp_path))
    assert len(TRACES) == 2
    np.testing.assert_allclose(out["dy"], rates(system, y, 2.0)["dy"], rtol=1e-14, atol=1e-14)
    assert path.read_bytes() != b"not a program"


def test_programs_of_older_code_are_removed(fresh, case, tmp_path):
    system, y = case
    stale = tmp_path / ("rates-" + "0" * 12 + "-" + "1" * 40 + exported.SUFFIX)
    stale.write_bytes(b"old")
    keep = tmp_path / ("rates-fold-" + "0" * 12 + "-" + "1" * 40 + exported.SUFFIX)
    keep.write_bytes(b"another program's name")
    call_stored("rates", rates, (system, y), (2.0,), folder=str(tmp_path))
    names = os.listdir(tmp_path)
    assert stale.name not in names and keep.name in names and len(names) == 2


def test_without_a_folder_the_function_is_only_jitted(fresh, case, monkeypatch):
    system, y = case
    monkeypatch.setattr(exported, "store_folder", lambda: None)
    out = call_stored("rates", rates, (system, y), (2.0,))
    np.testing.assert_allclose(out["dy"], rates(system, y, 2.0)["dy"], rtol=1e-14, atol=1e-14)


def test_the_compiled_executable_is_loaded_without_lowering(fresh, case, tmp_path, monkeypatch):
    """A later process runs the stored executable: neither the exported form is read nor
    anything lowered or compiled. (A program of its own: an executable compiled again in the
    process that compiled it first can serialise incomplete, and is then not stored.)"""
    system, y = case
    call_stored("rates", rates, (system, y), (5.0,), folder=str(tmp_path))
    (path,) = [tmp_path / n for n in os.listdir(tmp_path)]
    with open(path, "rb") as f:
        assert pickle.load(f)["executable"] is not None
    monkeypatch.setattr(exported, "_LOADED", {})

    def refuse(*args, **kwargs):
        raise AssertionError("the exported form was read or a program lowered")

    monkeypatch.setattr(jax.export, "deserialize", refuse)
    monkeypatch.setattr(exported, "_compile_for_storing", refuse)
    out = call_stored("rates", rates, (system, y), (5.0,), folder=str(tmp_path))
    assert len(TRACES) == 1
    np.testing.assert_allclose(out["dy"], rates(system, y, 5.0)["dy"], rtol=1e-14, atol=1e-14)


def test_an_executable_that_cannot_be_loaded_falls_back_to_the_export(fresh, case, tmp_path,
                                                                        monkeypatch):
    system, y = case
    call_stored("rates", rates, (system, y), (7.0,), folder=str(tmp_path))
    (path,) = [tmp_path / n for n in os.listdir(tmp_path)]
    with open(path, "rb") as f:
        stored = pickle.load(f)
    stored["executable"] = b"not an executable"
    with open(path, "wb") as f:
        pickle.dump(stored, f)
    monkeypatch.setattr(exported, "_LOADED", {})
    out = call_stored("rates", rates, (system, y), (7.0,), folder=str(tmp_path))
    assert len(TRACES) == 1  # compiled from the stored export: no trace
    np.testing.assert_allclose(out["dy"], rates(system, y, 7.0)["dy"], rtol=1e-14, atol=1e-14)
    TRACES.clear()
    monkeypatch.setattr(exported, "_LOADED", {})
    again = call_stored("rates", rates, (system, y), (7.0,), folder=str(tmp_path))
    assert not TRACES  # still no trace: the stored export serves every later call
    np.testing.assert_array_equal(again["dy"], out["dy"])


def test_the_host_processor_is_part_of_the_key():
    key = exported.host_processor()
    assert len(key) == 64 and key == exported.host_processor()


# -- compiled_stored: executables a caller compiles itself (the sweep's pool) --------------


def _sharded_program(scale: float):
    """A small program over both host devices with a donated input, compiled with an XLA
    option, as the sweep's pool is; ``scale`` is baked in, so each test has its own."""
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    mesh = Mesh(np.array(jax.devices()[:2]), ("cases",))
    sharding = NamedSharding(mesh, P("cases"))
    jitted = jax.jit(lambda x, y: (x * scale + jnp.sin(y), jnp.sum(x)), donate_argnums=(0,))
    builds = []

    def args():
        x = jax.device_put(jnp.arange(8.0), sharding)
        return x, jax.device_put(jnp.linspace(0.0, 1.0, 8), sharding)

    def build(compile):
        builds.append(compile)
        return compile(jitted.lower(*args()),
                       compiler_options={"xla_cpu_use_fusion_emitters": False})

    def probe():
        probes.append(1)
        return args()

    probes = []
    return args, build, probe, builds, probes, list(mesh.devices.flat)


def _expected(scale):
    x, y = np.arange(8.0), np.linspace(0.0, 1.0, 8)
    return x * scale + np.sin(y), x.sum()


def test_a_stored_executable_is_loaded_onto_its_devices_without_a_compile(tmp_path):
    args, build, probe, builds, probes, devices = _sharded_program(11.0)
    first = exported.compiled_stored("prog", "sig", args(), build, probe, devices=devices,
                                     folder=str(tmp_path))
    (name,) = os.listdir(tmp_path)
    assert name.startswith("prog-") and name.endswith(exported.EXECUTABLE_SUFFIX)
    # Compiled past the cache, then the program and its copy each run once on the probe.
    assert builds == [exported._compile_for_storing] and len(probes) == 2
    again = exported.compiled_stored("prog", "sig", args(), build, probe, devices=devices,
                                     folder=str(tmp_path))
    assert len(builds) == 1 and len(probes) == 2  # loaded: no build, no check
    for program in (first, again):
        out, total = program(*args())
        assert {d.id for d in out.sharding.device_set} == {d.id for d in devices}
        np.testing.assert_array_equal(out, _expected(11.0)[0])
        assert float(total) == _expected(11.0)[1]
    # Another signature is another program, in a file of its own.
    exported.compiled_stored("prog", "other", args(), build, probe, devices=devices,
                             folder=str(tmp_path))
    assert len(builds) == 2 and len(os.listdir(tmp_path)) == 2


#: A one-device process (as a Dask worker is) asks the store for the program of
#: :func:`test_a_processs_device_count_is_not_part_of_the_key`; building it is an error.
ONE_DEVICE_LOADER = """
import json
import sys
import jax
jax.config.update("jax_num_cpu_devices", 1)
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import paradyn_jax.exported as exported
assert len(jax.devices()) == 1
def build(compile):
    sys.exit("compiled instead of loaded")
args = lambda: (jnp.arange(8.0),)
out = exported.compiled_stored("one", "sig", args(), build, args, folder=sys.argv[1])
print(json.dumps(out(*args()).tolist()))
"""


def test_a_processs_device_count_is_not_part_of_the_key(tmp_path):
    # Stored here (two host devices) for the first device; a process with one device, a
    # Dask worker's, loads it without compiling and gets the same numbers.
    import subprocess
    import sys

    (device,) = jax.devices()[:1]
    jitted = jax.jit(lambda x: jnp.sin(x) * 3.0 + x)
    args = lambda: (jax.device_put(jnp.arange(8.0), device),)  # noqa: E731
    program = exported.compiled_stored(
        "one", "sig", args(), lambda compile: compile(jitted.lower(*args())), args,
        devices=[device], folder=str(tmp_path))
    expected = np.asarray(program(*args())).tolist()
    run = subprocess.run([sys.executable, "-c", ONE_DEVICE_LOADER, str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert json.loads(run.stdout.strip().splitlines()[-1]) == expected


def test_callers_that_need_a_program_at_once_compile_it_once(tmp_path):
    # Two threads ask for the same program together (as the workers of one machine do); the
    # build takes long enough that the second asks while the first compiles. The second
    # waits for the first (a lock beside the stored file) and loads its copy; no lock file
    # is left behind.
    import threading
    import time

    args, build, probe, builds, _, devices = _sharded_program(23.0)

    def slow_build(compile):
        time.sleep(1.0)
        return build(compile)

    outs = []

    def ask():
        program = exported.compiled_stored("prog", "sig", args(), slow_build, probe,
                                           devices=devices, folder=str(tmp_path))
        outs.append(np.asarray(program(*args())[0]))

    threads = [threading.Thread(target=ask) for _ in range(2)]
    for t in threads:
        t.start()
        time.sleep(0.2)
    for t in threads:
        t.join(timeout=60)
    assert len(builds) == 1 and len(outs) == 2
    for out in outs:
        np.testing.assert_array_equal(out, _expected(23.0)[0])
    assert [n for n in os.listdir(tmp_path) if n.endswith(".lock")] == []


def test_a_copy_found_wanting_leaves_a_marker_and_the_cache_serves_later(tmp_path,
                                                                          monkeypatch):
    args, build, probe, builds, _, devices = _sharded_program(13.0)
    refused = []
    monkeypatch.setattr(exported, "_same_outputs", lambda a, b: refused.append(1) or False)
    out = exported.compiled_stored("prog", "sig", args(), build, probe, devices=devices,
                                   folder=str(tmp_path))
    np.testing.assert_array_equal(out(*args())[0], _expected(13.0)[0])
    (path,) = [tmp_path / n for n in os.listdir(tmp_path)]
    with open(path, "rb") as f:
        assert pickle.load(f)["executable"] is None
    again = exported.compiled_stored("prog", "sig", args(), build, probe, devices=devices,
                                     folder=str(tmp_path))
    # Built through the usual compile, not past the cache, and not checked again.
    assert len(builds) == 2 and builds[1] is not exported._compile_for_storing
    assert refused == [1]
    np.testing.assert_array_equal(again(*args())[0], _expected(13.0)[0])


def test_a_damaged_executable_is_built_anew_and_replaced(tmp_path):
    args, build, probe, builds, _, devices = _sharded_program(17.0)
    exported.compiled_stored("prog", "sig", args(), build, probe, devices=devices,
                             folder=str(tmp_path))
    (path,) = [tmp_path / n for n in os.listdir(tmp_path)]
    path.write_bytes(b"not an executable")
    out = exported.compiled_stored("prog", "sig", args(), build, probe, devices=devices,
                                   folder=str(tmp_path))
    assert len(builds) == 2
    np.testing.assert_array_equal(out(*args())[0], _expected(17.0)[0])
    with open(path, "rb") as f:
        assert pickle.load(f)["executable"] is not None


def test_without_a_folder_the_program_is_compiled_as_usual(monkeypatch):
    args, build, probe, builds, probes, devices = _sharded_program(19.0)
    monkeypatch.setattr(exported, "store_folder", lambda: None)
    out = exported.compiled_stored("prog", "sig", args(), build, probe, devices=devices)
    assert len(builds) == 1 and builds[0] is not exported._compile_for_storing and not probes
    np.testing.assert_array_equal(out(*args())[0], _expected(19.0)[0])
