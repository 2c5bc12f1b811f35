"""Library helpers that run as one compiled program when called on values.

Why: outside ``jax.jit`` every ``jax.numpy`` operation is compiled on its first use in a
process (20-50 ms each on a CPU). A helper of forty operations, such as the release state
(the Euler quaternion, the descent speed from the interpolated ``C_T`` table, the rotation
into body axes), cost a fresh process's first call one to two seconds, more than the
integration after it. A helper decorated with :func:`one_program` is compiled whole instead:
one compilation (about 0.1 s), then one dispatch a call. Inside a trace (``jax.jit``,
``jax.grad``, ``jax.vmap``) it is traced as written, so the programs that contain it are the
same as without the decorator.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax

from .errors import known_now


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
    program = jax.jit(fn, static_argnames=static_argnames)

    @functools.wraps(fn)
    def call(*args, **kwargs):
        if known_now((args, kwargs)):
            return program(*args, **kwargs)
        return fn(*args, **kwargs)

    call.program = program
    return call
