"""The ``paradyn`` command line. Each subcommand lives in its own module with a
``register(subparsers)`` function. Bad input (a :class:`paradyn_jax.errors.ParadynError`) is
one line on stderr and exit status 2; anything else is a bug and shows its traceback
(:func:`paradyn_jax.cli.common.run_command`)."""

from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import CommandError as CommandError  # noqa: F401  (kept for the subcommands)
from .common import VersionAction, run_command

#: Subcommand modules of this package, in the order ``--help`` lists them.
COMMAND_MODULES = ("simulate", "stability", "sweep", "bifurcation", "demo")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="paradyn",
        description="Six-degree-of-freedom parachute dynamics with added mass (Eaton 1982).")
    parser.add_argument("--version", action=VersionAction)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_command(f"paradyn {args.command}", lambda: args.run(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
