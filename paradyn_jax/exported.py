"""Stored programs: a one-off command's program kept on disk, traced, lowered and compiled,
so that a later process does none of that.

JAX's persistent compilation cache (:mod:`paradyn_jax.cache`) saves the XLA compile of a
program, but every new process still traces and lowers it first: for ``paradyn simulate``
the trace of the release, the diffrax solve and the angles costs about 2 s, more than the
integration. :func:`call_stored` keeps each such program in one file beside the compilation
cache: its :mod:`jax.export` artefact (the traced, lowered program, which any later process
of the same JAX can compile) and, where the backend can serialise it, the compiled
executable of that artefact. A later process loads the executable and runs it: no trace, no
lowering, no compile, and none of the imports a trace needs (diffrax, the model's modules).
If the executable cannot be loaded (another device set, a JAX that refuses it), the artefact
is compiled instead (from the persistent cache when it is there).

A stored program is found again only for exactly the same program: its name, the tree
structure and non-array parts of its arguments, every array's shape and dtype, the static
arguments, the versions of JAX and jaxlib, the source of this package (any edit makes a new
program), the backend and the kind of its devices (the devices a program runs on are part of
its inputs' shardings; how many the process has is not), and the host's processor (a
compiled CPU program uses the instructions of the processor it was compiled on). Anything
unreadable is traced anew and overwritten; nothing fails because of the store. Like the
compilation cache, the folder is trusted: a stored executable is machine code this user's
processes wrote. It is used only where the compilation cache is on (the command lines, by
default; ``PARADYN_COMPILATION_CACHE=0`` turns both off).

:func:`compiled_stored` keeps the executable alone of a program that its caller lowers and
compiles itself (the sweep's lane pool: its own XLA options, inputs sharded over several
devices, a donated input), once its serialised copy has reproduced it bit for bit on the
caller's small run.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import pickle
import platform
import time
import zlib
from collections.abc import Callable
from typing import Any

#: Sub-folder of the compilation-cache folder that holds the stored programs.
SUBFOLDER = "paradyn-exported"
#: A stored program's file name ends with this.
SUFFIX = ".jaxprog"
#: A stored executable's (:func:`compiled_stored`) file name ends with this.
EXECUTABLE_SUFFIX = ".jaxexe"

#: The programs this process has stored or read back, by key: each is read once.
_LOADED: dict[str, Callable] = {}
#: How long, s, a process waits for another that compiles the same :func:`compiled_stored`
#: program (a sweep's engine takes 10-40 s) before it compiles the program itself.
COMPILE_WAIT_S = 300.0


@functools.lru_cache(maxsize=1)
def source_fingerprint() -> str:
    """SHA-256 of this package's Python sources (paths and contents): a stored program is
    found again only with the code it was traced from."""
    root = os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha256()
    for folder, dirs, files in sorted(os.walk(root)):
        dirs.sort()
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                h.update(os.path.relpath(path, root).encode())
                with open(path, "rb") as f:
                    h.update(f.read())
    return h.hexdigest()


def store_folder() -> str | None:
    """The folder of stored programs, or None when the compilation cache is off."""
    import jax

    base = jax.config.jax_compilation_cache_dir
    return os.path.join(base, SUBFOLDER) if base else None


@functools.lru_cache(maxsize=1)
def host_processor() -> str:
    """The host's processor as a compiled CPU program depends on it: the machine and, on
    Linux, the model name and instruction-set flags of ``/proc/cpuinfo``."""
    parts = [platform.machine(), platform.system()]
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("model name", "flags", "Features")):
                    parts.append(line.strip())
                elif not line.strip():
                    break  # the first processor's entry is enough
    except OSError:
        pass
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _device_kinds() -> str:
    """The kinds of this process's devices, not their number: a program of one device (or
    of the devices a stored program names) is the same executable in a process that has
    more, so a Dask worker with one CPU device loads what its client compiled for the first
    of its two."""
    import jax

    return repr(sorted({(d.platform, d.device_kind) for d in jax.devices()}))


def _key(name: str, treedef, others, leaves, static) -> str:
    import jax
    import jaxlib

    # The package's source stands for its version (reading the installed version costs
    # 0.1 s of metadata parsing per process).
    parts = [name, str(treedef), repr(others), repr(static),
             repr([(tuple(x.shape), str(x.dtype)) for x in leaves]),
             jax.__version__, jaxlib.__version__, source_fingerprint(),
             jax.default_backend(), _device_kinds(), host_processor(),
             str(jax.config.jax_enable_x64)]
    return hashlib.sha256("\x00".join(parts).encode()).hexdigest()


def call_stored(name: str, fn: Callable, args: tuple, static: tuple = (),
                folder: str | None = None) -> Any:
    """``fn(*args, *static)`` through a stored program (see the module docstring).

    Args:
        name: a name for the program (part of the file name and the key).
        fn: a jittable function of ``args`` (pytrees; their array leaves are the program's
            inputs, everything else is baked in) followed by ``static`` (hashable Python
            values baked into the program). Its output must be built of arrays in tuples,
            lists and dicts (what :func:`jax.export.deserialize` rebuilds).
        args, static: as above.
        folder: where programs are stored (default :func:`store_folder`); with none, ``fn``
            is simply jitted and called.

    Returns:
        ``fn``'s output.
    """
    import equinox as eqx
    import jax

    folder = store_folder() if folder is None else folder
    arrays, others = eqx.partition(args, eqx.is_array)
    leaves, treedef = jax.tree.flatten(arrays)

    def flat(*leaves):
        return fn(*eqx.combine(jax.tree.unflatten(treedef, leaves), others), *static)

    from .compiled import jit

    if folder is None:
        return jit(flat)(*leaves)
    key = _key(name, treedef, others, leaves, static)
    if key in _LOADED:
        return _LOADED[key](*leaves)
    # The source fingerprint leads the file name so that programs of older code can go.
    prefix = f"{name}-{source_fingerprint()[:12]}-"
    path = os.path.join(folder, f"{prefix}{key[:40]}{SUFFIX}")
    stored = _read(path)
    call = _load_executable(stored, len(leaves)) if stored else None
    if call is not None:
        try:
            out = jax.block_until_ready(call(*leaves))
            _LOADED[key] = call
            return out
        except Exception:  # noqa: BLE001 - an executable that does not run here: rebuild
            call = None
    exported = None
    if stored:
        try:
            exported = jax.export.deserialize(bytearray(stored["export"]))
        except Exception:  # noqa: BLE001 - a damaged or foreign file: trace anew
            exported = stored = None
    if exported is None:
        try:
            exported = jax.export.export(jax.jit(flat))(*leaves)
        except NotImplementedError:  # e.g. a host callback: cannot be stored, only run
            _LOADED[key] = call = jit(flat)
            return call(*leaves)
    if stored:  # a readable export whose executable was not stored or does not load here:
        # compile it (from the persistent cache when there), keep the file as it is
        _LOADED[key] = call = jit(exported.call)
        return call(*leaves)
    compiled = _compile_for_storing(jax.jit(exported.call).lower(*leaves))
    out = compiled(*leaves)
    _write(path, exported, compiled, leaves, out)
    _remove_stale(folder, name, prefix)
    _LOADED[key] = compiled
    return out


def compiled_stored(name: str, signature: str, args: tuple, build: Callable,
                    probe: Callable, devices=None, folder: str | None = None):
    """A compiled program (:class:`jax.stages.Compiled`) kept on disk as its executable
    alone, for a program its caller lowers and compiles itself (its own XLA options, inputs
    sharded over several devices, donated buffers), where :func:`call_stored` does not fit.

    A later process with the same ``signature`` (and the parts of every key: JAX, jaxlib,
    this package's source, backend and kind of devices, processor, x64; the devices it runs
    on, not how many the process has) loads the executable onto ``devices`` and neither
    traces, lowers nor compiles. Processes that ask for a program not yet stored compile it
    one at a time (a lock file beside it; :data:`COMPILE_WAIT_S`): the first builds it, the
    others then load its copy. The executable is stored compressed (zlib: a sweep pool's
    6.5 MB become 1.3 MB, read back in 0.03 s).
    Where its serialised copy does not reproduce the program (an executable the persistent
    cache gave back serialises incompletely, so the program to be stored is compiled past
    the cache), a marker is stored instead and later processes compile it through the
    cache as usual.

    Args:
        name: the program's name (part of the file name and the key).
        signature: everything the program depends on beyond its inputs' shapes, dtypes and
            shardings (which are read from ``args``), as a string.
        args: the program's positional inputs, as it will be called (pytrees of arrays).
        build: ``build(compile)``: the program compiled, where ``compile(lowered, **options)``
            is the compile to use (it keeps a program to be stored out of the persistent
            cache, see :func:`_compile_for_storing`).
        probe: ``probe()``: fresh inputs of a small run (fresh each call: inputs may be
            donated); the serialised copy is stored only if it reproduces the compiled
            program's outputs there bit for bit.
        devices: the devices the program runs on (default: the default device).
        folder: as for :func:`call_stored`; with none, ``build`` compiles as usual.

    Returns:
        The compiled program, loaded or built.
    """
    import jax

    folder = store_folder() if folder is None else folder
    if folder is None:
        return build(lambda lowered, **options: lowered.compile(**options))
    leaves, treedef = jax.tree.flatten(args)
    devices = list(devices) if devices is not None else jax.devices()[:1]
    signature = "\x00".join([signature, str(treedef), repr(_layout(leaves)),
                             repr([d.id for d in devices])])
    key = _key(name, None, None, (), signature)
    prefix = f"{name}-{source_fingerprint()[:12]}-"
    path = os.path.join(folder, f"{prefix}{key[:40]}{EXECUTABLE_SUFFIX}")
    in_tree = jax.tree.structure((args, {}))
    stored = _read(path, "executable")
    if stored is None or stored["executable"] is None:
        # Processes that need the same program at once (the workers of one machine) compile
        # it one at a time: the others wait for the first, then find its copy.
        with _compiling_alone(path):
            return _load_or_build(path, _read(path, "executable"), in_tree, devices, build,
                                  probe, folder, name, prefix)
    return _load_or_build(path, stored, in_tree, devices, build, probe, folder, name, prefix)


@contextlib.contextmanager
def _compiling_alone(path: str, wait_s: float | None = None):
    """Hold an exclusive lock on ``path + ".lock"`` (``fcntl.flock``, which the system
    releases if the holder dies) for as long as the block runs, waiting at most ``wait_s``
    (default :data:`COMPILE_WAIT_S`) for another holder. Where there is no ``fcntl``, the
    file system refuses locks or the lock cannot be had in time, the block runs anyway: at
    worst a program is compiled twice, as without the lock.
    The holder removes the file before it lets go, so the folder keeps no lock files."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not a POSIX system
        yield
        return
    wait_s = COMPILE_WAIT_S if wait_s is None else wait_s
    lock = f"{path}.lock"
    try:
        os.makedirs(os.path.dirname(lock), exist_ok=True)
        fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o644)
    except OSError:
        yield
        return
    held = False
    try:
        deadline = time.monotonic() + wait_s
        while not held:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                held = True
            except BlockingIOError:  # another process holds it: wait for its copy
                if time.monotonic() > deadline:
                    break
                time.sleep(0.05)
            except OSError:  # a file system without locks: go on alone
                break
        yield
    finally:
        if held:
            with contextlib.suppress(OSError):
                os.remove(lock)
            fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _load_or_build(path, stored, in_tree, devices, build, probe, folder, name, prefix):
    """The rest of :func:`compiled_stored`: load ``stored``, or build the program and store
    its executable (or a marker where its copy is found wanting)."""
    import jax

    if stored is not None and stored["executable"] is None:
        # This program's copy was found wanting once: the persistent cache serves it.
        return build(lambda lowered, **options: lowered.compile(**options))
    if stored is not None:
        loaded = _load_compiled(stored, in_tree, devices)
        if loaded is not None:
            return loaded
    compiled = build(_compile_for_storing)
    kept = {"executable": None, "inputs": None, "outputs": None}
    try:
        from jax.experimental.serialize_executable import serialize

        data, _, out_tree = serialize(compiled)
        candidate = {"executable": zlib.compress(data, 1), "inputs": in_tree.num_leaves,
                     "outputs": jax.tree.unflatten(out_tree, [0] * out_tree.num_leaves)}
        copy = _load_compiled(candidate, in_tree, devices)
        if copy is not None and _same_outputs(compiled(*probe()), copy(*probe())):
            kept = candidate
    except Exception:  # noqa: BLE001 - storing is an optimisation, never a failure
        pass
    # A copy that does not serialise or reproduce the program leaves a marker instead, so
    # that later processes compile it through the persistent cache and stop trying.
    _write_file(path, kept)
    _remove_stale(folder, name, prefix, EXECUTABLE_SUFFIX)
    return compiled


def _layout(leaves) -> list:
    """Shape, dtype and sharding of each input leaf (a Python scalar has no sharding)."""
    import numpy as np

    return [(tuple(np.shape(x)), str(getattr(x, "dtype", np.asarray(x).dtype)),
             repr(getattr(x, "sharding", None))) for x in leaves]


def _load_compiled(stored: dict, in_tree, devices):
    """The (compressed) executable of ``stored`` loaded onto ``devices``, or None where it
    cannot be."""
    if stored.get("inputs") != in_tree.num_leaves:
        return None
    try:
        data = zlib.decompress(stored["executable"])
    except Exception:  # noqa: BLE001 - damaged: build anew
        return None
    return _deserialize(data, in_tree, stored["outputs"], devices)


def _deserialize(data: bytes, in_tree, outputs, devices):
    """A serialised executable loaded onto ``devices`` (``outputs``: a skeleton of its
    output tree), or None where it cannot be (another device set or JAX)."""
    import jax

    try:
        from jax.experimental.serialize_executable import deserialize_and_load

        return deserialize_and_load(data, in_tree, jax.tree.structure(outputs),
                                    execution_devices=devices)
    except Exception:  # noqa: BLE001 - build or compile anew
        return None


def _same_outputs(a, b) -> bool:
    """Whether two programs' outputs are the same bit for bit (NaNs in the same places)."""
    import jax
    import numpy as np

    la, lb = jax.tree.leaves(jax.device_get(a)), jax.tree.leaves(jax.device_get(b))
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y),
                                                     equal_nan=True) for x, y in zip(la, lb))


def _compile_for_storing(lowered, **options):
    """``lowered.compile(**options)`` for a stored executable (with the library's XLA
    options where ``options`` has none, :func:`paradyn_jax.compiled.compile_lowered`), kept
    out of the persistent compilation cache: an executable that the cache gives back
    serialises without some of its compiled functions (it then fails when run), so the
    program to be stored must never be found there. (Only its write can be refused per
    compile: JAX decides once per process whether the cache is read.)"""
    import jax

    from .compiled import compile_lowered

    was = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float("inf"))
    try:
        return compile_lowered(lowered, **options)
    finally:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", was)


def _read(path: str, field: str = "export") -> dict | None:
    """The stored program at ``path`` (a dict: ``export`` bytes, ``executable`` bytes or
    None, ``inputs`` count, ``outputs`` skeleton; a :func:`compiled_stored` file has no
    ``export``, so it is read with ``field="executable"``), or None if there is none, it is
    unreadable or lacks ``field``."""
    try:
        with open(path, "rb") as f:
            stored = pickle.load(f)
        return stored if isinstance(stored, dict) and field in stored else None
    except Exception:  # noqa: BLE001 - missing, damaged or foreign: trace anew
        return None


def _load_executable(stored: dict, n_inputs: int):
    """The compiled program of ``stored``, loaded onto the default device, or None where it
    has none or it cannot be loaded here."""
    import jax

    if stored.get("executable") is None or stored.get("inputs") != n_inputs:
        return None
    in_tree = jax.tree.structure((tuple(range(n_inputs)), {}))
    return _deserialize(stored["executable"], in_tree, stored["outputs"], jax.devices()[:1])


def _write(path: str, exported, compiled, leaves, out) -> None:
    """Store ``exported`` and, where it serialises and its copy reproduces ``out`` from
    ``leaves`` (a serialised CPU executable can lack some of its compiled functions), the
    ``compiled`` executable at ``path`` atomically. A disk that refuses it (read-only, full)
    or a JAX without serialisation only means less is stored."""
    import jax

    try:
        stored = {"export": bytes(exported.serialize()), "executable": None, "inputs": None,
                  "outputs": None}
    except Exception:  # noqa: BLE001 - storing is an optimisation, never a failure
        return
    try:
        from jax.experimental.serialize_executable import serialize

        data, in_tree, out_tree = serialize(compiled)
        candidate = dict(stored, executable=data, inputs=in_tree.num_leaves,
                         outputs=jax.tree.unflatten(out_tree, [0] * out_tree.num_leaves))
        copy = _load_executable(candidate, len(leaves))
        if _same_outputs(copy(*leaves), out):
            stored = candidate
    except Exception:  # noqa: BLE001 - the export alone still saves the trace
        pass
    _write_file(path, stored)


def _write_file(path: str, stored: dict) -> None:
    """Pickle ``stored`` to ``path`` atomically; a disk that refuses it (read-only, full)
    only means nothing is stored."""
    tmp = f"{path}.{os.getpid()}.tmp"
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(tmp, "wb") as f:
            pickle.dump(stored, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except Exception:  # noqa: BLE001
        try:
            os.remove(tmp)
        except OSError:
            pass


def _remove_stale(folder: str, name: str, prefix: str, suffix: str = SUFFIX) -> None:
    """Remove the stored programs called ``name`` that older code traced."""
    try:
        for entry in os.listdir(folder):
            if (entry.startswith(f"{name}-") and entry.endswith(suffix)
                    and not entry.startswith(prefix) and entry.count("-") == name.count("-") + 2):
                os.remove(os.path.join(folder, entry))
    except OSError:
        pass
