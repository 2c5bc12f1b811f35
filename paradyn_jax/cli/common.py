"""Helpers shared by the subcommands."""

from __future__ import annotations

import jax


def enable_x64() -> None:
    """The command line computes in float64 (the library itself never flips this)."""
    jax.config.update("jax_enable_x64", True)


def add_tolerance_args(parser, rtol=1e-8, atol=1e-10) -> None:
    parser.add_argument("--rtol", type=float, default=rtol, help=f"relative tolerance (default {rtol:g})")
    parser.add_argument("--atol", type=float, default=atol, help=f"absolute tolerance (default {atol:g})")
    parser.add_argument("--solver", default="tsit5",
                        help="explicit Runge-Kutta solver: tsit5, dopri5, dopri8 (default tsit5)")
