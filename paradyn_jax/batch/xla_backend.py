"""XLA CPU backend options for one program: the sweep pool compiled as whole loops.

XLA's CPU runtime runs a program as a graph of *thunks*, one compiled kernel per fusion, and
dispatches each one: the lane engine's step is about 200 kernels, so at 128 lanes a third or
more of a step is dispatch, not arithmetic (``benchmarks/README.md``). XLA also has a pass
that compiles a small ``while`` loop, body and all, into one kernel: the loops whose buffers
are under ``xla_cpu_small_while_loop_byte_threshold`` bytes (a key of the debug option
``xla_backend_extra_options``). Raised for the pool program, it compiles the pool's bursts
as whole loops, about twice as fast, with the same results bit for bit where every burst is
at least :data:`HOISTED_MIN_LANES` lanes wide.

The option is a map, which ``jax.jit(...).lower(...).compile(compiler_options=...)`` cannot
set (it takes scalars), and ``XLA_FLAGS`` would set it for every program of the process:
gradient programs then compile 1.5-2.5x slower, and some loops of long unrolled bodies do not
compile in minutes. So :func:`backend_extra_options` adds it to the compile options of the
programs compiled inside it, and only those, on this thread. Where this JAX builds its compile
options differently, the programs compile with the defaults (:func:`available` says which).
``PARADYN_WHOLE_LOOPS=0`` in the environment (read when a pool is first compiled) compiles
the pool kernel by kernel, as before.
"""

from __future__ import annotations

import contextlib
import os
import threading

#: The backend option that compiles small while loops whole, and the value the pool uses:
#: 1 GiB, so that every loop of the pool program qualifies whatever its lane count.
SMALL_WHILE_LOOP_BYTES = "xla_cpu_small_while_loop_byte_threshold"
POOL_BACKEND_OPTIONS = {SMALL_WHILE_LOOP_BYTES: str(1 << 30)}

#: The narrowest burst that the pool compiles as whole loops. A burst of at most one vector
#: of lanes (8 doubles with AVX-512) compiled whole rounds unlike a wider one (6 of 24
#: cases differ at 8 lanes, 13 at 4; most likely LLVM unrolls such loops fully and then
#: contracts multiplies and adds across what were separate kernels); from 12 lanes on, the
#: results are those of the kernel-by-kernel program bit for bit (measured at 12 to 128
#: lanes, and with the code held to AVX2).
HOISTED_MIN_LANES = 16

#: ``PARADYN_WHOLE_LOOPS=0`` (or ``off``, ``no``): the pool compiled kernel by kernel.
WHOLE_LOOPS_ENV = "PARADYN_WHOLE_LOOPS"

# Field numbers of XLA's CompileOptionsProto.executable_build_options (3),
# ExecutableBuildOptionsProto.debug_options (3) and DebugOptions.xla_backend_extra_options
# (500, a map<string, string>: a repeated entry of key 1 and value 2).
_EXECUTABLE_BUILD_OPTIONS, _DEBUG_OPTIONS, _BACKEND_EXTRA_OPTIONS = 3, 3, 500

_local = threading.local()
_installed = False
_install_lock = threading.Lock()


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        low, n = n & 0x7F, n >> 7
        out.append(low | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _field(number: int, payload: bytes) -> bytes:
    """One length-delimited protobuf field."""
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _options_suffix(options: dict[str, str]) -> bytes:
    """Serialised compile options that hold only these backend extra options: appended to
    a serialised CompileOptionsProto, the parser merges them into its debug options (a
    repeated field's entries are added, a singular message is merged)."""
    entries = b"".join(_field(_BACKEND_EXTRA_OPTIONS,
                              _field(1, key.encode()) + _field(2, value.encode()))
                       for key, value in options.items())
    return _field(_EXECUTABLE_BUILD_OPTIONS, _field(_DEBUG_OPTIONS, entries))


def with_backend_extra_options(compile_options, options: dict[str, str]):
    """A copy of ``compile_options`` (``xla_client.CompileOptions``) with ``options`` added to
    its debug options' ``xla_backend_extra_options``."""
    return type(compile_options).ParseFromString(compile_options.SerializeAsString()
                                                 + _options_suffix(options))


def _install() -> bool:
    """Wrap JAX's ``get_compile_options`` once so that it adds this thread's current extra
    options (none outside :func:`backend_extra_options`: then it is JAX's own)."""
    global _installed
    with _install_lock:
        if _installed:
            return True
        try:
            from jax._src import compiler
            from jax._src.lib import xla_client

            original = compiler.get_compile_options
            probe = with_backend_extra_options(xla_client.CompileOptions(),
                                               {SMALL_WHILE_LOOP_BYTES: "1"})
            if SMALL_WHILE_LOOP_BYTES.encode() not in probe.SerializeAsString():
                return False
        except Exception:  # noqa: BLE001 - another JAX: compile with the defaults
            return False

        def get_compile_options(*args, **kwargs):
            compile_options = original(*args, **kwargs)
            extra = getattr(_local, "options", None)
            return compile_options if not extra else with_backend_extra_options(
                compile_options, extra)

        get_compile_options.__wrapped__ = original
        compiler.get_compile_options = get_compile_options
        _installed = True
        return True


def whole_loops_wanted() -> bool:
    """Whether the environment leaves whole-loop compilation on (:data:`WHOLE_LOOPS_ENV`)."""
    return os.environ.get(WHOLE_LOOPS_ENV, "").strip().lower() not in ("0", "off", "no")


def available() -> bool:
    """Whether programs compiled inside :func:`backend_extra_options` get the options."""
    return _install()


@contextlib.contextmanager
def backend_extra_options(options: dict[str, str] | None):
    """The programs compiled inside this block, on this thread, get ``options`` as XLA
    backend extra options (``None`` or ``{}``: nothing changes). A program JAX has already
    compiled with the same inputs and ``compiler_options`` comes from JAX's own cache
    unchanged, so give such a program ``compiler_options`` of its own."""
    if not options or not _install():
        yield
        return
    previous = getattr(_local, "options", None)
    _local.options = {**(previous or {}), **options}
    try:
        yield
    finally:
        _local.options = previous
