"""The project's errors: every failure that is the user's input, not the code's.

One base, :class:`ParadynError`, for bad input and failed solves. The command lines catch
only this base and print its message in one line; any other exception is a bug and shows its
traceback. ``ParadynError`` is a ``ValueError`` so that code written against the first
release (``except ValueError``) keeps working.

Messages name what is wrong and where: a configuration key path
(``added_mass.mu33: must be a finite number, got "0.4x"``), a file and dataset
(``drop.h5: dataset /signals/theta: ...``), or a command-line flag.
"""

from __future__ import annotations


class ParadynError(ValueError):
    """Bad input or a failed solve, told to the user in one line."""


class ConfigError(ParadynError):
    """A system configuration (docs/model.md section 8) that cannot be used; the message
    starts with the key path (and the file, when there is one)."""


class SolveError(ParadynError):
    """A solve that failed (too many steps, a non-finite state) where a result was needed."""


class SweepFileError(ParadynError):
    """A sweep file that is not one, or that does not match the sweep asked for."""


class CommandError(ParadynError):
    """A command-line option that cannot be used (the flag is named in the message)."""


def positive_number(name: str, value, error: type = ParadynError) -> float:
    """``value`` as a finite float > 0, or ``error("NAME: must be ...")``: the check of every
    tolerance, step size and scale an option takes."""
    import math

    try:
        v = float(value)
    except (TypeError, ValueError):
        raise error(f"{name}: must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise error(f"{name}: must be a finite number > 0, got {value!r}")
    return v


def finite_number(name: str, value, error: type = ParadynError) -> float:
    """``value`` as a finite float, or ``error("NAME: must be ...")``: the check of every
    angle and other number that may have either sign."""
    import math

    try:
        v = float(value)
    except (TypeError, ValueError):
        raise error(f"{name}: must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise error(f"{name}: must be finite, got {value!r}")
    return v


def known_now(tree) -> bool:
    """Whether every leaf of ``tree`` has its value now: none is traced by ``jax.jit``,
    ``jax.grad`` or ``jax.vmap``. The checks of values run only then (shapes always)."""
    import jax

    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(tree))


def one_line(text) -> str:
    """``text`` with its whitespace runs (newlines included) folded to single spaces."""
    return " ".join(str(text).split())
