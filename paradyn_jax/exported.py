"""Stored programs: a one-off command's traced and lowered program kept on disk, so that a
later process neither traces nor compiles it.

JAX's persistent compilation cache (:mod:`paradyn_jax.cache`) saves the XLA compile of a
program, but every new process still traces it first: for ``paradyn simulate`` the trace of
the release, the diffrax solve and the angles costs about 2 s, more than the integration.
:func:`call_stored` keeps each such program as a serialised :mod:`jax.export` artefact beside
the compilation cache. The first process traces, exports and stores it; a later one reads it
back and calls it (the compile then comes from the persistent cache), with no Python trace of
the model at all.

A stored program is found again only for exactly the same program: its name, the tree
structure and non-array parts of its arguments, every array's shape and dtype, the static
arguments, the versions of JAX, jaxlib and this package, the source of this package (any
edit makes a new program) and the backend. Anything unreadable is traced anew and
overwritten; nothing fails because of the store. It is used only where the compilation cache
is on (the command lines, by default; ``PARADYN_COMPILATION_CACHE=0`` turns both off).
"""

from __future__ import annotations

import functools
import hashlib
import os
from collections.abc import Callable
from typing import Any

#: Sub-folder of the compilation-cache folder that holds the stored programs.
SUBFOLDER = "paradyn-exported"

#: The programs this process has stored or read back, by key: each is read once.
_LOADED: dict[str, Callable] = {}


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


def _key(name: str, treedef, others, leaves, static) -> str:
    import jax
    import jaxlib

    from . import __version__

    parts = [name, str(treedef), repr(others), repr(static),
             repr([(tuple(x.shape), str(x.dtype)) for x in leaves]),
             jax.__version__, jaxlib.__version__, __version__, source_fingerprint(),
             jax.default_backend(), str(jax.config.jax_enable_x64)]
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

    if folder is None:
        return jax.jit(flat)(*leaves)
    key = _key(name, treedef, others, leaves, static)
    if key in _LOADED:
        return _LOADED[key](*leaves)
    # The source fingerprint leads the file name so that programs of older code can go.
    prefix = f"{name}-{source_fingerprint()[:12]}-"
    path = os.path.join(folder, f"{prefix}{key[:40]}.jaxexport")
    exported = None
    if os.path.exists(path):
        try:
            with open(path, "rb") as f:
                exported = jax.export.deserialize(bytearray(f.read()))
        except Exception:  # noqa: BLE001 - a damaged or foreign file: trace anew
            exported = None
    if exported is None:
        try:
            exported = jax.export.export(jax.jit(flat))(*leaves)
        except NotImplementedError:  # e.g. a host callback: cannot be stored, only run
            _LOADED[key] = call = jax.jit(flat)
            return call(*leaves)
        _store(exported, folder, path)
        _remove_stale(folder, name, prefix)
    _LOADED[key] = call = jax.jit(exported.call)
    return call(*leaves)


def _store(exported, folder: str, path: str) -> None:
    """Write ``exported`` to ``path`` atomically; a disk that refuses it (read-only, full) or
    a JAX without serialisation only means nothing is stored."""
    tmp = f"{path}.{os.getpid()}.tmp"
    try:
        data = exported.serialize()
        os.makedirs(folder, exist_ok=True)
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except Exception:  # noqa: BLE001 - storing is an optimisation, never a failure
        try:
            os.remove(tmp)
        except OSError:
            pass


def _remove_stale(folder: str, name: str, prefix: str) -> None:
    """Remove the stored programs called ``name`` that older code traced."""
    try:
        for entry in os.listdir(folder):
            if (entry.startswith(f"{name}-") and entry.endswith(".jaxexport")
                    and not entry.startswith(prefix) and entry.count("-") == name.count("-") + 2):
                os.remove(os.path.join(folder, entry))
    except OSError:
        pass
