"""The ``paradyn`` command line. Each subcommand lives in its own module with a
``register(subparsers)`` function; errors are one line on stderr and a non-zero exit."""

from __future__ import annotations

import argparse
import importlib
import sys

#: Subcommand modules of this package, in the order ``--help`` lists them.
COMMAND_MODULES = ("simulate", "stability", "sweep", "demo")


class CommandError(Exception):
    """A user-facing failure: printed as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="paradyn",
        description="Six-degree-of-freedom parachute dynamics with added mass (Eaton 1982).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except (CommandError, ValueError, OSError) as e:
        print(f"paradyn {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"paradyn {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
