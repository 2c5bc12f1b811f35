"""What every command line shares: float64, the solver flags, the error rule, JSON output.

The error rule: a :class:`paradyn_jax.errors.ParadynError` (bad input, a failed solve) is
printed as one line ``PROG: error: MESSAGE`` with exit status 2; any other exception is a bug
and raises with its traceback.
"""

from __future__ import annotations

import argparse
import sys
from typing import Callable

from ..errors import CommandError, ParadynError, one_line
from ..io import write_json as write_json  # noqa: F401  (the commands' JSON writer)


def enable_x64() -> None:
    """The command lines compute in float64 (the library itself never flips this)."""
    import jax
    jax.config.update("jax_enable_x64", True)


class VersionAction(argparse.Action):
    """``--version``: print ``PROG VERSION`` and exit, the version read only when asked (it
    costs a parse of the installed metadata)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="show the version and exit"):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from .. import __version__

        print(f"{parser.prog} {__version__}")  # on stdout, as argparse's "version" action
        parser.exit()


def run_command(label: str, fn: Callable[[], int | None]) -> int:
    """Run ``fn`` under the error rule of this module, with JAX's persistent compilation
    cache on when the command starts the process's JAX (a console script, ``python -m``:
    :func:`paradyn_jax.cache.enable_compilation_cache`, so a second run loads its programs
    instead of compiling them; ``PARADYN_COMPILATION_CACHE=0`` turns it off). Called from a
    program that already runs JAX, it leaves that program's settings alone. Returns the exit
    status."""
    from ..cache import enable_compilation_cache
    from ..devices import _backend_started

    if not _backend_started():  # a fresh process: the command is the program
        enable_compilation_cache()
    try:
        return int(fn() or 0)
    except ParadynError as e:
        print(f"{label}: error: {one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{label}: interrupted", file=sys.stderr)
        return 130


def add_solver_args(parser, default) -> None:
    """``--rtol --atol --solver --max-steps --pcoeff --icoeff`` with the defaults of
    ``default``: the name of a default configuration (``"TRAJECTORY"``, ``"SWEEP"``:
    :data:`paradyn_jax.solver_config.DEFAULT_SETTINGS`, read without importing diffrax) or a
    :class:`paradyn_jax.SolverConfig`. :func:`solver_record` and :func:`solver_config` read
    them back."""
    from ..solver_config import DEFAULT_SETTINGS

    s = DEFAULT_SETTINGS[default] if isinstance(default, str) else default.settings()
    parser.add_argument("--rtol", type=float, default=s["rtol"],
                        help=f"relative tolerance (default {s['rtol']:g})")
    parser.add_argument("--atol", type=float, default=s["atol"],
                        help=f"absolute tolerance (default {s['atol']:g})")
    parser.add_argument("--solver", default=s["solver"],
                        help=f"explicit Runge-Kutta solver: tsit5, dopri5, dopri8 "
                             f"(default {s['solver']})")
    parser.add_argument("--max-steps", type=int, default=s["max_steps"],
                        help=f"most solver steps per solve (default {s['max_steps']})")
    parser.add_argument("--pcoeff", type=float, default=s["pcoeff"],
                        help=f"PID controller: proportional gain (default {s['pcoeff']:g})")
    parser.add_argument("--icoeff", type=float, default=s["icoeff"],
                        help=f"PID controller: integral gain (default {s['icoeff']:g}; "
                             "pcoeff 0, icoeff 1 is the I controller)")


def solver_record(args) -> dict:
    """The flags of :func:`add_solver_args` as a checked plain record
    (:meth:`paradyn_jax.SolverConfig.to_record`'s form), with a refusal that names the flag;
    no diffrax object is built (a stored program needs none)."""
    from ..solver_config import check_record

    record = dict(solver=args.solver, rtol=args.rtol, atol=args.atol, pcoeff=args.pcoeff,
                  icoeff=args.icoeff, max_steps=args.max_steps, dt0=None)
    try:
        return check_record(record, label=lambda name: f"--{name.replace('_', '-')}")
    except ParadynError as e:
        raise CommandError(one_line(e)) from None


def solver_config(args):
    """The :class:`paradyn_jax.SolverConfig` of the flags of :func:`add_solver_args`."""
    from ..solver_config import SolverConfig

    return SolverConfig.from_record(solver_record(args))


def finite_float(text: str, where: str) -> float:
    """``text`` as a finite float, or a refusal ``WHERE: ... is not a number / finite``."""
    import math

    try:
        v = float(text)
    except ValueError:
        raise CommandError(f"{where}: {text.strip()!r} is not a number") from None
    if not math.isfinite(v):
        raise CommandError(f"{where}: must be finite, got {text.strip()}")
    return v


def parse_assignments(items, what: str) -> dict:
    """``NAME=VALUE`` items to a dict: the one grammar of ``--sigma``, ``--guess``, ``--set``.

    Items may be given as separate arguments or joined by commas; a comma-separated part
    without ``=`` continues the value before it, which then is a vector
    (``--sigma theta=0.01,pos_ned=1,1,2`` gives ``theta: 0.01`` and ``pos_ned: (1, 1, 2)``).
    Values are floats (tuples of floats for vectors); a name given twice, a missing ``=``, a
    non-number or a non-finite number is refused naming ``what`` (the flag).
    """
    out: dict = {}
    last = None
    for item in items or ():
        for part in str(item).split(","):
            part = part.strip()
            if not part:
                continue
            name, sep, text = part.partition("=")
            if sep:
                name = name.strip()
                if not name:
                    raise CommandError(f"{what} {part}: expected NAME=VALUE")
                if name in out:
                    raise CommandError(f"{what} {name}: given twice")
                last = name
            elif last is None:
                raise CommandError(f"{what} {part}: expected NAME=VALUE")
            else:
                text = part
            v = finite_float(text, f"{what} {last}")
            if sep:
                out[last] = v
            else:
                prev = out[last]
                out[last] = (prev if isinstance(prev, tuple) else (prev,)) + (v,)
    return out
