"""``paradyn-fit DROP.h5 ... --free NAME,NAME [--json FILE] [--plot FILE]``: identify
parameters from drop tests (:func:`fit.identify`).

:mod:`fit.cli` builds the parser with :func:`register_fit_arguments` and calls
:func:`run_fit`, which turns the flags into one :class:`fit.FitOptions` (the solver flags into
its :class:`paradyn_jax.SolverConfig`, default :data:`paradyn_jax.solver_config.FIT`). A bad
file or flag raises a :class:`paradyn_jax.errors.ParadynError` (``DropTestError``,
``FitError``, ``CommandError``) that the command line prints as one line with exit status 2.
"""

from __future__ import annotations

import math
import os
import sys

from paradyn_jax.cli.common import add_solver_args, parse_assignments, solver_config, write_json
from paradyn_jax.errors import CommandError
from paradyn_jax.solver_config import FIT

from .options import FitOptions

#: The documented defaults the flags show.
_DEFAULTS = FitOptions()


def register_fit_arguments(parser) -> None:
    """Add the fitting command's arguments to ``parser`` (an ``argparse`` parser)."""
    parser.add_argument("files", nargs="+", metavar="DROP.h5",
                        help="drop-test files (docs/droptest.md); the physical parameters are "
                             "shared by all of them")
    parser.add_argument("--free", default="mu11,mu33",
                        help="comma-separated parameters to fit: paradyn_jax.replace names "
                             "(mu11 mu33 mu55 mu15 mu66 Cmq z_cp D0 <body>_mass ...) and the "
                             "scale factors of the aerodynamic table, CN_scale (the normal-"
                             "force column) and CT_scale (the drag column), nominal 1; "
                             "default mu11,mu33")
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
                        help="also fit the initial state of files that give one (a file "
                             "without one always has it estimated and fitted: attitude from "
                             "the attitude signals, or else aligned from accel, gyro and GPS)")
    parser.add_argument("--no-biases", action="store_true",
                        help="do not fit the constant gyro and accel biases (fitted by "
                             "default, 3 + 3 per drop that has the signal)")
    parser.add_argument("--no-gyro-bias", action="store_true",
                        help="do not fit the gyro bias (the accel bias still is)")
    parser.add_argument("--no-accel-bias", action="store_true",
                        help="do not fit the accel bias (the gyro bias still is)")
    parser.add_argument("--time-offset", action="store_true",
                        help="also fit the time offset of the inertial unit (gyro, accel) "
                             "against the GPS (pos_ned, vel_ned) per drop, s")
    parser.add_argument("--yaw-starts", type=int, default=_DEFAULTS.yaw_starts, metavar="N",
                        help="yaw values tried for a drop whose data cannot tell its initial "
                             "yaw (no attitude signal, little sideways acceleration at "
                             f"release; default {_DEFAULTS.yaw_starts}; 1: none)")
    parser.add_argument("--horizon", type=float, default=_DEFAULTS.first_horizon,
                        metavar="S", help="first horizon of the continuation, s (default "
                                          f"{_DEFAULTS.first_horizon:g})")
    parser.add_argument("--growth", type=float, default=_DEFAULTS.growth,
                        help=f"horizon growth factor per stage (default {_DEFAULTS.growth:g})")
    parser.add_argument("--method", choices=("lm", "lbfgs"), default=_DEFAULTS.method,
                        help=f"optimiser of the continuation stages (default "
                             f"{_DEFAULTS.method}; lbfgs: optax L-BFGS then "
                             "Levenberg-Marquardt; the final polish is always "
                             "Levenberg-Marquardt)")
    parser.add_argument("--starts", type=int, default=_DEFAULTS.starts,
                        help="how many of the best first-horizon scan points start the fit "
                             f"(multi-start; default {_DEFAULTS.starts})")
    parser.add_argument("--no-scan", action="store_true",
                        help="start from the first guess only, without the first-horizon "
                             "scan of the search box")
    parser.add_argument("--process-noise", action="store_true",
                        help="fit by the filter-error method (an extended Kalman filter with "
                             "an estimated random force and moment as process noise, "
                             "fit.filter_error) for drops in turbulence; default: the "
                             "output-error method, for calm air")
    add_solver_args(parser, FIT)     # --rtol --atol --solver --max-steps --pcoeff --icoeff
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress display")


def options_from_args(args) -> FitOptions:
    """The :class:`fit.FitOptions` of the flags of :func:`register_fit_arguments` (the
    solver flags into its :class:`paradyn_jax.SolverConfig`)."""
    return FitOptions(wind=args.wind, refine_initial=args.refine_initial,
                      gyro_bias=not (args.no_biases or args.no_gyro_bias),
                      accel_bias=not (args.no_biases or args.no_accel_bias),
                      time_offset=args.time_offset, yaw_starts=args.yaw_starts,
                      first_horizon=args.horizon, growth=args.growth, method=args.method,
                      starts=args.starts, scan=not args.no_scan,
                      solver_config=solver_config(args),
                      process_noise=args.process_noise)


def run_fit(args) -> int:
    """Run the fit of ``args`` (from :func:`register_fit_arguments`); returns the exit
    status (0, with warnings on stderr when the fit is poor or not identifiable)."""
    from .droptest import read_droptest
    from .identify import identify
    from .signals import KNOWN_SIGNALS

    for flag, value in (("--horizon", args.horizon), ("--growth", args.growth)):
        if not (math.isfinite(value) and value > 0):
            raise CommandError(f"{flag}: must be a finite number > 0, got {value}")
    if not args.growth > 1:
        raise CommandError(f"--growth: must be > 1, got {args.growth}")
    if args.starts < 1:
        raise CommandError(f"--starts: must be >= 1, got {args.starts}")
    if args.yaw_starts < 1:
        raise CommandError(f"--yaw-starts: must be >= 1, got {args.yaw_starts}")
    if args.json and os.path.isdir(args.json):
        raise CommandError(f"--json {args.json}: is a folder")
    free = [f.strip() for f in args.free.split(",") if f.strip()]
    if not free:
        raise CommandError("--free: name at least one parameter")
    signals = None
    if args.signals:
        signals = [s.strip() for s in args.signals.split(",") if s.strip()]
        for s in signals:
            if s not in KNOWN_SIGNALS:
                raise CommandError(f"--signals {s}: unknown (known: "
                                   f"{', '.join(KNOWN_SIGNALS)})")
    guess = parse_assignments(args.guess, "--guess")
    for name, value in guess.items():
        if isinstance(value, tuple):
            raise CommandError(f"--guess {name}: must be one number, got {len(value)}")
    sigma = parse_assignments(args.sigma, "--sigma")
    options = options_from_args(args)
    drops = [read_droptest(p) for p in args.files]       # DropTestError: one line, exit 2
    result = identify(drops, free, options=options, guess=guess or None, signals=signals,
                      sigma=sigma or None, progress=not args.quiet,
                      labels=[os.path.basename(p) for p in args.files])
    print(result.summary())
    for w in result.warnings:
        print(f"paradyn-fit: warning: {w}", file=sys.stderr)
    if args.json:
        obj = result.to_json()
        for d, path in zip(obj["drops"], args.files):
            d["file"] = path
        write_json(args.json, obj)
        print(f"wrote {args.json}")
    if args.plot:
        from .plots import plot_fit
        for p in plot_fit(result, args.plot):
            print(f"wrote {p}")
    return 0
