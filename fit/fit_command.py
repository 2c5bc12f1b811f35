"""``paradyn-fit DROP.h5 ... --free NAME,NAME [--json FILE] [--plot FILE]``: identify
parameters from drop tests (:func:`fit.identify.identify`).

:mod:`fit.cli` builds the parser with :func:`register_fit_arguments` and calls
:func:`run_fit`; a bad file or argument raises a ``ValueError`` (``DropTestError``,
``FitError``) that the command line prints as one line with a non-zero exit status.
"""

from __future__ import annotations

import json
import math
import os
import sys


def _assignments(items, what: str) -> dict:
    """``NAME=VALUE`` items (each may be a comma-separated list of them) -> dict of floats."""
    out = {}
    for item in items or ():
        for part in str(item).split(","):
            part = part.strip()
            if not part:
                continue
            name, sep, value = part.partition("=")
            if not sep or not name.strip():
                raise ValueError(f"{what} {part!r}: must be NAME=VALUE")
            try:
                v = float(value)
            except ValueError:
                raise ValueError(f"{what} {part!r}: VALUE must be a number") from None
            if not math.isfinite(v):
                raise ValueError(f"{what} {part!r}: VALUE must be finite")
            out[name.strip()] = v
    return out


def register_fit_arguments(parser) -> None:
    """Add the fitting command's arguments to ``parser`` (an ``argparse`` parser)."""
    parser.add_argument("files", nargs="+", metavar="DROP.h5",
                        help="drop-test files (docs/droptest.md); the physical parameters are "
                             "shared by all of them")
    parser.add_argument("--free", default="mu11,mu33",
                        help="comma-separated parameters to fit (paradyn_jax.replace names: "
                             "mu11 mu33 mu55 mu15 mu66 Cmq z_cp D0 <body>_mass ...; default "
                             "mu11,mu33)")
    parser.add_argument("--json", metavar="FILE",
                        help="write the result as JSON (docs/interface.md)")
    parser.add_argument("--plot", metavar="FILE",
                        help="measured vs fitted signals and residuals (PNG, PDF, SVG by "
                             "extension); with several drops FILE gets a suffix per drop")
    parser.add_argument("--guess", action="append", metavar="NAME=VALUE[,...]",
                        help="first guess of a free parameter (default: the first file's "
                             "/system configuration); repeatable")
    parser.add_argument("--signals", metavar="NAME,...",
                        help="fit only these signals (default: every known signal measured)")
    parser.add_argument("--sigma", action="append", metavar="NAME=VALUE[,...]",
                        help="1-sigma noise of a signal in its units, overriding the files' "
                             "(default when a file has none: fit.signals.DEFAULT_SIGMA)")
    parser.add_argument("--wind", action="store_true",
                        help="also fit a steady wind per drop (needs vel_ned or pos_ned)")
    parser.add_argument("--refine-initial", action="store_true",
                        help="also fit the initial state of files that give one")
    parser.add_argument("--horizon", type=float, default=5.0, metavar="S",
                        help="first horizon of the continuation, s (default 5)")
    parser.add_argument("--growth", type=float, default=2.0,
                        help="horizon growth factor per stage (default 2)")
    parser.add_argument("--method", choices=("lbfgs", "lm"), default="lbfgs",
                        help="optimiser of the continuation stages (default lbfgs: optax "
                             "L-BFGS then Levenberg-Marquardt; the final polish is always "
                             "Levenberg-Marquardt)")
    parser.add_argument("--starts", type=int, default=2,
                        help="how many of the best first-horizon scan points start the fit "
                             "(multi-start; default 2)")
    parser.add_argument("--no-scan", action="store_true",
                        help="start from the first guess only, without the first-horizon "
                             "scan of the search box")
    parser.add_argument("--rtol", type=float, default=1e-6,
                        help="relative tolerance of the simulations (default 1e-6)")
    parser.add_argument("--atol", type=float, default=1e-8,
                        help="absolute tolerance of the simulations (default 1e-8)")
    parser.add_argument("--solver", default="tsit5",
                        help="explicit Runge-Kutta solver: tsit5, dopri5, dopri8 "
                             "(default tsit5)")
    parser.add_argument("--max-steps", type=int, default=20_000,
                        help="most solver steps per simulation (default 20000)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress display")


def _write_json(path: str, obj: dict) -> None:
    from paradyn_jax.io import atomic_path
    with atomic_path(path) as tmp:
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=2, allow_nan=False)
            f.write("\n")


def run_fit(args) -> int:
    """Run the fit of ``args`` (from :func:`register_fit_arguments`); returns the exit
    status (0, with warnings on stderr when the fit is poor or not identifiable)."""
    from .droptest import read_droptest
    from .identify import identify
    from .signals import KNOWN_SIGNALS

    for name in ("horizon", "growth", "rtol", "atol"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"--{name.replace('_', '-')}: must be a finite number > 0")
    if not args.growth > 1:
        raise ValueError("--growth: must be > 1")
    if args.max_steps < 1:
        raise ValueError("--max-steps: must be >= 1")
    if args.starts < 1:
        raise ValueError("--starts: must be >= 1")
    if args.json and os.path.isdir(args.json):
        raise ValueError(f"--json {args.json}: is a folder")
    free = [f.strip() for f in args.free.split(",") if f.strip()]
    if not free:
        raise ValueError("--free: name at least one parameter")
    signals = None
    if args.signals:
        signals = [s.strip() for s in args.signals.split(",") if s.strip()]
        for s in signals:
            if s not in KNOWN_SIGNALS:
                raise ValueError(f"--signals {s}: unknown (known: {', '.join(KNOWN_SIGNALS)})")
    guess = _assignments(args.guess, "--guess")
    sigma = _assignments(args.sigma, "--sigma")
    drops = [read_droptest(p) for p in args.files]       # DropTestError: one line, exit 2
    result = identify(drops, free, guess=guess or None, signals=signals, sigma=sigma or None,
                      wind=args.wind, refine_initial=args.refine_initial,
                      first_horizon=args.horizon, growth=args.growth, method=args.method,
                      starts=args.starts, scan=not args.no_scan, rtol=args.rtol,
                      atol=args.atol, solver=args.solver, max_steps=args.max_steps,
                      progress=not args.quiet,
                      labels=[os.path.basename(p) for p in args.files])
    print(result.summary())
    for w in result.warnings:
        print(f"paradyn-fit: warning: {w}", file=sys.stderr)
    if args.json:
        obj = result.to_json()
        for d, path in zip(obj["drops"], args.files):
            d["file"] = path
        _write_json(args.json, obj)
        print(f"wrote {args.json}")
    if args.plot:
        from .plots import plot_fit
        for p in plot_fit(result, args.plot):
            print(f"wrote {p}")
    return 0
