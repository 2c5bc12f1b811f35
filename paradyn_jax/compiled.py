"""Library helpers that run as one compiled program when called on values.

Why: outside ``jax.jit`` every ``jax.numpy`` operation is compiled on its first use in a
process (20-50 ms each on a CPU). A helper of forty operations, such as the release state
(the Euler quaternion, the descent speed from the interpolated ``C_T`` table, the rotation
into body axes), cost a fresh process's first call one to two seconds, more than the
integration after it. A helper decorated with :func:`one_program` is compiled whole instead:
one compilation (about 0.1 s), then one dispatch a call. Inside a trace (``jax.jit``,
``jax.grad``, ``jax.vmap``) it is traced as written, so the programs that contain it are the
same as without the decorator.

Every program of the library is compiled through :func:`jit` or :func:`filter_jit` (drop-in
for ``jax.jit`` and ``equinox.filter_jit``), which add :func:`compiler_options`: on the CPU,
XLA's loop emitters instead of its newer fusion emitters. This model's programs are many
small elementwise kernels, which the loop emitters compile in about 60 % of the time with
the same run time (2026-12-25, jaxlib 0.10.2, a 2-core machine, fresh processes without the
compilation cache: the first ``pj.simulate`` of 60 s, the preset and release included, 2.9
instead of 3.9 s; the first ``pj.assess`` 2.3 instead of 3.4 s; a fit's first residual
evaluation 5.5 instead of 8.2 s, ``benchmarks/bench_first_calls.py``; the filter-error fit
of the shipped turbulent drop, mu11, mu33, Cmq and the wind free, 78-85 instead of
98-124 s). The results differ from the fusion emitters' by rounding, which the adaptive
steps grow to about 1e-7 over a 60 s record. ``PARADYN_LOOP_EMITTERS=0`` keeps XLA's
defaults; where XLA does not know the option (it refuses the first program compiled with
it), the programs are compiled without it from then on.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable

import jax

from .errors import known_now

#: The XLA options of the library's programs on the CPU (see the module docstring).
CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
#: ``PARADYN_LOOP_EMITTERS=0``: compile the library's programs with XLA's default options.
LOOP_EMITTERS_ENV = "PARADYN_LOOP_EMITTERS"


#: Set once XLA has refused :data:`CPU_COMPILER_OPTIONS` (an XLA without the option).
_REFUSED = [False]


def compiler_options() -> dict:
    """The XLA options the library compiles its programs with: :data:`CPU_COMPILER_OPTIONS`
    where the default backend is the CPU, else ``{}`` (a GPU; ``PARADYN_LOOP_EMITTERS=0``;
    an XLA that has refused them once, :func:`refused`). Its first call starts JAX's
    backend: call it only where a program is about to be compiled."""
    if _REFUSED[0] or os.environ.get(LOOP_EMITTERS_ENV, "").strip() == "0":
        return {}
    if jax.default_backend() != "cpu":
        return {}
    return dict(CPU_COMPILER_OPTIONS)


def refused(error: BaseException) -> bool:
    """Whether ``error`` is XLA refusing an option it does not know; if so, the library's
    programs are compiled without options from now on (:func:`compiler_options`)."""
    if "No such compile option" in str(error):
        _REFUSED[0] = True
        return True
    return False


def compile_lowered(lowered, **options):
    """``lowered.compile(compiler_options=...)`` with :func:`compiler_options` (and any
    further ``options`` of ``Lowered.compile``); without them where XLA refuses them. A
    caller's own ``compiler_options`` are used as they are, alone."""
    if "compiler_options" in options:
        return lowered.compile(**options)
    chosen = compiler_options()
    try:
        return lowered.compile(compiler_options=chosen or None, **options)
    except Exception as error:  # noqa: BLE001 - only a refused option is retried
        if not (chosen and refused(error)):
            raise
        return lowered.compile(**options)


def _outside_any_trace(args, kwargs) -> bool:
    """Whether a call happens outside every JAX trace, on values: only there may a jitted
    function carry compiler options (JAX refuses them on a nested ``jax.jit``)."""
    try:
        from jax._src import core
        clean = core.trace_state_clean()
    except Exception:  # noqa: BLE001 - a JAX without it: the arguments decide
        clean = True
    return clean and known_now((args, kwargs))


class _Deferred:
    """A jitted function built at its first use, when :func:`compiler_options` can be
    decided (not at import: the backend must not start before :mod:`paradyn_jax.devices`
    has set the number of CPU devices). Called on values it is its own program, compiled
    with the options; inside a trace (``jax.jit``, ``jax.grad``, ``jax.vmap``) it is the
    same function jitted without them, as JAX requires of a nested ``jax.jit``. Attributes
    (``lower``, ...) are the program's."""

    def __init__(self, fn: Callable, make: Callable):
        functools.update_wrapper(self, fn)
        self._make = make
        self._top = self._nested = None

    def _program(self):
        if self._top is None:
            self._top = self._make(compiler_options() or None)
        return self._top

    def __call__(self, *args, **kwargs):
        if _outside_any_trace(args, kwargs):
            try:
                return self._program()(*args, **kwargs)
            except Exception as error:  # noqa: BLE001 - only these two are retried
                if refused(error):
                    self._top = self._make(None)
                    return self._top(*args, **kwargs)
                if "top-level" not in str(error):   # a trace JAX's trace state missed
                    raise
        if self._nested is None:
            self._nested = self._make(None)
        return self._nested(*args, **kwargs)

    def __getattr__(self, name):
        if name.startswith("__") or name in ("_make", "_top", "_nested"):
            raise AttributeError(name)
        return getattr(self._program(), name)


def jit(fn: Callable | None = None, **jit_kwargs) -> Callable:
    """``jax.jit(fn, **jit_kwargs)`` with the library's :func:`compiler_options`."""
    if fn is None:
        return functools.partial(jit, **jit_kwargs)
    return _Deferred(fn, lambda options: jax.jit(fn, compiler_options=options, **jit_kwargs))


def filter_jit(fn: Callable | None = None, **jit_kwargs) -> Callable:
    """``equinox.filter_jit(fn, **jit_kwargs)`` with the library's :func:`compiler_options`
    (equinox passes them on to ``jax.jit``)."""
    if fn is None:
        return functools.partial(filter_jit, **jit_kwargs)
    import equinox as eqx

    return _Deferred(fn, lambda options: eqx.filter_jit(fn, compiler_options=options,
                                                         **jit_kwargs))


def one_program(fn: Callable | None = None, *, static_argnames: tuple = ()) -> Callable:
    """``fn`` compiled whole (``jax.jit``: every array and number argument traced, so new
    values do not recompile; ``static_argnames`` baked in) where no argument is traced;
    ``fn`` itself inside a trace. As a decorator: ``@one_program`` or
    ``@one_program(static_argnames=(...))``.

    Only for functions of arrays, numbers and pytrees of them (a :class:`paradyn_jax.System`
    included: its static fields are part of its structure) whose Python control flow does
    not depend on values."""
    if fn is None:
        return functools.partial(one_program, static_argnames=static_argnames)
    program = jit(fn, static_argnames=static_argnames)

    @functools.wraps(fn)
    def call(*args, **kwargs):
        if known_now((args, kwargs)):
            return program(*args, **kwargs)
        return fn(*args, **kwargs)

    call.program = program
    return call
