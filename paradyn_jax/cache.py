"""JAX's persistent compilation cache, for one-off runs that would otherwise compile anew.

A command such as ``paradyn simulate`` spends most of its time compiling programs that are the
same on every run. With the cache, the second run loads them from disk. The command lines turn
it on (:func:`enable_compilation_cache`). ``PARADYN_COMPILATION_CACHE=0`` turns it off, and
``JAX_COMPILATION_CACHE_DIR`` chooses the folder. Python users opt in with one line::

    import paradyn_jax as pj
    pj.enable_compilation_cache()            # ~/.cache/paradyn-jax/xla, or a folder given
"""

from __future__ import annotations

import contextlib
import os
import threading

ENV = "PARADYN_COMPILATION_CACHE"
#: Programs that compile faster than this are not written. 0: a one-off command compiles
#: about a hundred small programs (eager operations), and together they cost seconds.
MIN_COMPILE_SECONDS = 0.0


def cache_home() -> str:
    """The project's folder in the user's cache: ``$XDG_CACHE_HOME/paradyn-jax``
    (``~/.cache`` when unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "paradyn-jax")


def default_folder() -> str:
    """``$JAX_COMPILATION_CACHE_DIR``, else ``xla`` in :func:`cache_home`."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    return os.path.join(cache_home(), "xla")


def enable_compilation_cache(folder: str | os.PathLike | None = None) -> str | None:
    """Keep compiled XLA programs in ``folder`` (default :func:`default_folder`) and load them
    from there in later processes. Call it before the first compilation. Returns the folder,
    or None when ``PARADYN_COMPILATION_CACHE=0`` or the folder cannot be created (then
    nothing is cached and nothing fails)."""
    import jax

    if os.environ.get(ENV, "").strip().lower() in ("0", "off", "no", "false"):
        return None
    path = os.fspath(folder) if folder is not None else default_folder()
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return path


#: Guards :func:`cacheable_errors`'s switch: threads inside it at once share one setting,
#: and the last to leave restores the one found by the first.
_ERRORS_LOCK = threading.Lock()
_errors_depth = 0
_errors_saved = None


@contextlib.contextmanager
def cacheable_errors():
    """Trace with equinox's runtime checks returning NaN instead of raising through a host
    callback. A program that holds a Python callback cannot be written to the persistent
    cache, and diffrax's solve holds one for its runtime checks, so without this the
    largest program of a command is compiled anew on every run (about 3 s of a 60 s
    ``paradyn simulate``). Only for callers that check the results themselves (the command
    lines solve with ``throw=False`` and refuse non-finite output; the library's
    :func:`paradyn_jax.assess`, vmap sweep, large-disturbance sensitivities and the fit's
    residual program check the solve's status): inside this context a failed check gives
    NaN, not an exception. Outside it nothing changes. Safe across threads: the setting is
    equinox's, for the whole process, so while any thread is inside, every trace is made
    with it, and the last thread to leave restores the setting the first one found."""
    global _errors_depth, _errors_saved
    try:
        from equinox import _errors
    except ImportError:  # pragma: no cover - an equinox without this module
        yield
        return
    if getattr(_errors, "EQX_ON_ERROR", None) is None:  # pragma: no cover
        yield
        return
    with _ERRORS_LOCK:
        if _errors_depth == 0:
            _errors_saved = _errors.EQX_ON_ERROR
            _errors.EQX_ON_ERROR = "nan"
        _errors_depth += 1
    try:
        yield
    finally:
        with _ERRORS_LOCK:
            _errors_depth -= 1
            if _errors_depth == 0:
                _errors.EQX_ON_ERROR = _errors_saved
