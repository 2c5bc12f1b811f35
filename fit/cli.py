"""The ``paradyn-fit`` command line.

::

    paradyn-fit info DROP.h5 ...                 summary of drop-test files
    paradyn-fit synth CONFIG --out DROP.h5 ...   a synthetic drop test, truth recorded
    paradyn-fit import LOG.csv [GPS.csv] --out DROP.h5 --config CONFIG ...
                                                 a drop test from flight-logger CSV files
    paradyn-fit DROP.h5 ... --free NAME,NAME     identify parameters (fit.fit_command)

Bad input is one line on stderr and exit status 2; any other exception is a bug and shows
its traceback (:func:`paradyn_jax.cli.common.run_command`). Output files are written
atomically. The command line computes in float64.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

from paradyn_jax.cli.common import VersionAction, enable_x64, parse_assignments, run_command
from paradyn_jax.errors import CommandError, one_line as _one_line

PROG = "paradyn-fit"
SUBCOMMANDS = ("info", "synth", "design", "import")

USAGE = f"""usage: {PROG} DROP.h5 [DROP.h5 ...] --free NAME,NAME [--json FILE] [--plot FILE]
       {PROG} info DROP.h5 [DROP.h5 ...]
       {PROG} synth CONFIG --out DROP.h5 [--seed N] [--t1 S] [--rate HZ] ...
       {PROG} design CONFIG (--from-fit FIT.json | --estimate NAME=V,... --std NAME=S,...)
       {PROG} import LOG.csv [GPS.csv] --out DROP.h5 --config CONFIG [--mapping MAP.toml] ...

Parameter identification from parachute drop tests (HDF5, docs/droptest.md).

commands:
  (none)   fit the parameters named by --free to one or more drop tests
  info     print a summary of drop-test files
  synth    write a synthetic drop test with noise, the truth recorded
  design   rank candidate drops by how much each would shrink the estimate's covariance
  import   write a drop test from a flight logger's CSV files (docs/logger-import.md)

'{PROG} COMMAND --help' describes each command.
"""


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message (``prog: error: ...``) and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see --help)\n")


# -- info ---------------------------------------------------------------------------------

def _fmt(x) -> str:
    if x is None:
        return "-"
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0:
        return f"{float(arr):.6g}"
    return "[" + ", ".join(f"{v:.6g}" for v in arr.ravel()) + "]"


def summary(path: str, drop) -> str:
    """A human-readable summary of one drop test (several lines)."""
    cfg = drop.config
    am = cfg.get("added_mass", {})
    canopy = cfg.get("canopy", {})
    aero = canopy.get("aero")
    aero = aero if isinstance(aero, str) else "user table"
    lines = [f"{path}: {drop.title or '(no title)'}",
             f"  source {drop.source}, format version {drop.format_version}, "
             f"created {drop.created or '-'}",
             f"  system {cfg.get('name') or '(unnamed)'}: {aero} canopy, "
             f"{cfg.get('formulation', 'kirchhoff')}, D0 {_fmt(canopy.get('D0'))} m, "
             f"Cmq {_fmt(canopy.get('Cmq', 0.0))}",
             "  added mass (nominal): " + ", ".join(
                 f"{k} {_fmt(am.get(k, d))}" for k, d in
                 (("mu11", None), ("mu33", None), ("mu55", 0.01), ("mu15", 0.0),
                  ("mu66", 0.0))),
             f"  time: {drop.n_samples} samples, {drop.time[0]:g} .. {drop.time[-1]:g} s "
             f"({drop.duration:g} s) at {drop.rate:.6g} Hz",
             "  signals:"]
    for name, sig in drop.signals.items():
        shape = "(N,)" if sig.values.ndim == 1 else f"(N, {sig.values.shape[1]})"
        line = (f"    {name:<8} {shape:<7} {sig.units:<6} sigma {_fmt(sig.sigma):<10} "
                f"NaN {100 * sig.nan_fraction:5.1f}%  at {drop.signal_rate(name):.4g} Hz")
        if sig.sensor_position is not None:
            line += f", sensor at {_fmt(sig.sensor_position)} m (body axes, from O)"
        lines.append(line)
    for name, sig in drop.extra_signals.items():
        values = np.asarray(sig.values)
        lines.append(f"    {name:<8} (not a known signal: carried through, never fitted; "
                     f"shape {values.shape}, dtype {values.dtype})")
    if drop.initial_state is None:
        lines.append("  initial state: absent (a fit estimates it)")
    else:
        lines.append("  initial state: present " + _fmt(drop.initial_state))
    if drop.truth is None:
        lines.append("  truth: absent")
    else:
        shown = [f"{k} {_fmt(drop.truth[k])}"
                 for k in ("mu11", "mu33", "mu55", "mu15", "mu66", "Cmq", "z_cp")
                 if isinstance(drop.truth.get(k), (int, float))
                 and not isinstance(drop.truth.get(k), bool)]
        lines.append("  truth: present (never read by a fit)"
                     + (": " + ", ".join(shown) if shown else ""))
        t = drop.truth
        extra = [f"{label} {_fmt(t[k])}{unit}" for k, label, unit in
                 (("wind_ned", "wind", " m/s NED"), ("sensor_position", "sensor", " m"),
                  ("gyro_bias", "gyro bias", " rad/s"),
                  ("accel_bias", "accel bias", " m/s^2")) if k in t]
        if t.get("turbulence_modes"):
            extra.append(f"turbulence {_fmt(t['turbulence_force'])} N, "
                         f"{_fmt(t['turbulence_moment'])} N m, "
                         f"{_fmt(t['turbulence_time'])} s")
        elif "turbulence_modes" in t:
            extra.append("no turbulence")
        if extra:
            lines.append("    " + ", ".join(extra))
    return "\n".join(lines)


def run_info(args) -> int:
    from .droptest import read_droptest
    from .errors import DropTestError

    failed = 0
    for i, path in enumerate(args.files):
        try:
            drop = read_droptest(path)
        except DropTestError as e:
            print(f"{PROG} info: error: {_one_line(e)}", file=sys.stderr)
            failed += 1
            continue
        if i:
            print()
        print(summary(path, drop))
    return 2 if failed else 0


# -- synth --------------------------------------------------------------------------------

def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise CommandError(f"{what} {text!r}: must be {n} comma-separated numbers") from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise CommandError(f"{what} {text!r}: must be {n} comma-separated finite numbers")
    return values


def run_synth(args) -> int:
    import paradyn_jax as pj

    from .droptest import write_droptest
    from .synth import synthesize

    if not args.out.endswith((".h5", ".hdf5")):
        raise CommandError(f"--out {args.out}: must end in .h5 or .hdf5")
    for name in ("t1", "rate", "theta0", "phi0", "psi0", "dropout", "gps_rate", "turbulence",
                 "turbulence_force", "turbulence_moment", "turbulence_time"):
        value = getattr(args, name)
        if value is not None and not math.isfinite(value):
            raise CommandError(f"--{name.replace('_', '-')}: must be finite")
    system = pj.load_system(args.config)
    rates = _floats(args.rates, 3, "--rates") if args.rates else (0.0, 0.0, 0.0)
    vectors = {key: _floats(getattr(args, key), 3, "--" + key.replace("_", "-"))
               for key in ("sensor_position", "gyro_bias", "accel_bias", "wind")
               if getattr(args, key) is not None}
    signals = [s.strip() for s in args.signals.split(",") if s.strip()]
    sigma = parse_assignments(args.sigma, "--sigma")
    nominal = parse_assignments(args.guess, "--guess")
    drop = synthesize(system, t1=args.t1, rate=args.rate, theta0_deg=args.theta0,
                      phi0_deg=args.phi0, psi0_deg=args.psi0, omega_B=rates, sigma=sigma,
                      dropout=args.dropout, signals=signals, seed=args.seed,
                      include_initial_state=not args.no_initial_state, nominal=nominal,
                      sensor_position=vectors.get("sensor_position"),
                      gyro_bias=vectors.get("gyro_bias"), accel_bias=vectors.get("accel_bias"),
                      gps_rate=args.gps_rate, wind_ned=vectors.get("wind"),
                      turbulence=args.turbulence or 0.0,
                      turbulence_force=args.turbulence_force,
                      turbulence_moment=args.turbulence_moment,
                      turbulence_time=args.turbulence_time, title=args.title)
    write_droptest(args.out, drop)
    noise = ", ".join(f"{k} {_fmt(s.sigma)}" for k, s in drop.signals.items())
    t = drop.truth
    extra = ""
    if "wind_ned" in t:
        extra = f", wind {_fmt(t['wind_ned'])} m/s"
        if t["turbulence_modes"]:
            extra += (f", turbulence {t['turbulence_force']:.4g} N, "
                      f"{t['turbulence_moment']:.4g} N m, {t['turbulence_time']:g} s")
        for key, unit in (("gyro_bias", "rad/s"), ("accel_bias", "m/s^2")):
            if key in t:
                extra += f", {key.replace('_', ' ')} {_fmt(t[key])} {unit}"
    print(f"wrote {args.out} (format version {drop.format_version}): {drop.n_samples} samples "
          f"over {drop.duration:g} s at {drop.rate:.6g} Hz; signals (sigma) {noise}; dropout "
          f"{args.dropout:g}; initial state {'absent' if args.no_initial_state else 'present'}; "
          f"truth mu11 {_fmt(t['mu11'])}, mu33 {_fmt(t['mu33'])}{extra}")
    return 0


# -- parsers ------------------------------------------------------------------------------

def _info_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=f"{PROG} info",
                description="Print a summary of drop-test files (docs/droptest.md): duration, "
                            "rate, signals with units, NaN fraction and sigma, the system and "
                            "its nominal added mass, whether an initial state and the truth "
                            "are present.")
    p.add_argument("files", nargs="+", metavar="DROP.h5", help="drop-test files")
    p.set_defaults(run=run_info, command="info")
    return p


def _synth_parser() -> argparse.ArgumentParser:
    from .signals import DEFAULT_SIGMA
    from .synth import DEFAULT_SIGNALS

    p = _Parser(prog=f"{PROG} synth",
                description="Simulate CONFIG tightly (rtol 1e-10, atol 1e-12) from the "
                            "docs/model.md section 9 release, sample it, add Gaussian noise "
                            "and dropouts, and write a drop-test file with the truth in /truth. "
                            "Drops as they are flown: --signals gyro,accel,pos_ned,vel_ned "
                            "(an inertial unit with biases at a lever arm, format version 2), "
                            "--gps-rate, --wind, --turbulence, --no-initial-state.")
    p.add_argument("config", help="system configuration (JSON, docs/model.md section 8): the "
                                  "truth")
    p.add_argument("--out", required=True, help="output drop-test file (.h5)")
    p.add_argument("--seed", type=int, default=0, help="seed of noise and dropouts (default 0)")
    p.add_argument("--t1", type=float, default=40.0, help="duration, s (default 40)")
    p.add_argument("--rate", type=float, default=50.0, help="sample rate, Hz (default 50)")
    p.add_argument("--theta0", type=float, default=30.0, help="release pitch, deg (default 30)")
    p.add_argument("--phi0", type=float, default=0.0, help="release roll, deg (default 0)")
    p.add_argument("--psi0", type=float, default=0.0, help="release yaw, deg (default 0)")
    p.add_argument("--rates", metavar="P,Q,R", help="release body rates, rad/s (default 0,0,0)")
    p.add_argument("--sigma", action="extend", nargs="+", metavar="NAME=VALUE",
                   help="1-sigma noise of a signal in its units, VALUE a number or 3 "
                        "comma-separated ones for pos_ned, vel_ned, gyro, accel (repeatable; "
                        "0 = exact; "
                        "defaults: " + ", ".join(f"{k} {v:g}" for k, v in DEFAULT_SIGMA.items())
                        + ")")
    p.add_argument("--dropout", type=float, default=0.0,
                   help="fraction of samples of each signal set to NaN, in [0, 1) (default 0)")
    p.add_argument("--signals", default=",".join(DEFAULT_SIGNALS),
                   help=f"comma-separated signal names (default {','.join(DEFAULT_SIGNALS)}; "
                        f"also: tilt, and the inertial unit's gyro, accel: format version 2)")
    p.add_argument("--sensor-position", metavar="X,Y,Z",
                   help="accelerometer position from O, body axes, m (default the store's, "
                        "0,0,z_store)")
    p.add_argument("--gyro-bias", metavar="BX,BY,BZ",
                   help="constant gyro bias, rad/s (default random, about one noise sigma)")
    p.add_argument("--accel-bias", metavar="BX,BY,BZ",
                   help="constant accelerometer bias, m/s^2 (default random, about one noise "
                        "sigma)")
    p.add_argument("--gps-rate", type=float, metavar="HZ",
                   help="rate of pos_ned and vel_ned (a divisor of --rate), NaN between fixes "
                        "(default: every sample)")
    p.add_argument("--wind", metavar="N,E,D",
                   help="steady wind of the simulation, NED, m/s, recorded in /truth only "
                        "(default the configuration's)")
    p.add_argument("--turbulence", type=float, metavar="LEVEL",
                   help="turbulence: a smooth random force (RMS LEVEL m g per body axis) and "
                        "moment (RMS LEVEL m g D0/2 about each lateral axis) on the body; "
                        "0.05 is moderate (default 0: none)")
    p.add_argument("--turbulence-force", type=float, metavar="N",
                   help="RMS turbulence force per body axis, N (instead of LEVEL's)")
    p.add_argument("--turbulence-moment", type=float, metavar="N*m",
                   help="RMS turbulence moment about each lateral axis, N m (instead of "
                        "LEVEL's)")
    p.add_argument("--turbulence-time", type=float, default=2.0, metavar="S",
                   help="correlation time of the turbulence, s (default 2)")
    p.add_argument("--no-initial-state", action="store_true",
                   help="do not write /initial_state (a fit must estimate it)")
    p.add_argument("--guess", action="extend", nargs="+", metavar="NAME=VALUE",
                   help="first guess written to /system in place of the truth (repeatable; "
                        "mu11 mu33 mu55 mu15 mu66 Cmq z_cp); default: /system is the truth")
    p.add_argument("--title", help="title attribute (default: a description)")
    p.set_defaults(run=run_synth, command="synth")
    return p


def _fit_parser(module) -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Identify parameters from drop tests "
                                       "(docs/droptest.md).",
                epilog=f"other commands: '{PROG} info DROP.h5 ...' (summary), "
                       f"'{PROG} synth CONFIG --out DROP.h5' (synthetic drop); "
                       f"each takes --help.")
    module.register_fit_arguments(p)
    p.add_argument("--version", action=VersionAction)
    p.set_defaults(run=module.run_fit, command="fit")
    return p


def _floats_list(text: str, what: str) -> list[float]:
    from paradyn_jax.cli.common import finite_float
    return [finite_float(v, what) for v in text.split(",") if v.strip()]


def _design_parser() -> argparse.ArgumentParser:
    from .design import SENSOR_SETS
    p = _Parser(prog=f"{PROG} design",
                description="Which drop to fly next: simulate candidate drops at the current "
                            "estimate, compute the Fisher information a fit of each would get "
                            "(the drop's own initial state, wind and sensor biases "
                            "marginalised) and rank them by how much they shrink the "
                            "covariance (D-optimal: det C_after / det C_now).")
    p.add_argument("config", help="system configuration (JSON, docs/model.md section 8)")
    p.add_argument("--from-fit", metavar="FIT.json",
                   help="the current estimate and covariance: a 'paradyn-fit --json' file")
    p.add_argument("--estimate", action="extend", nargs="+", metavar="NAME=VALUE",
                   help="the current values of the free parameters (instead of --from-fit)")
    p.add_argument("--std", action="extend", nargs="+", metavar="NAME=VALUE",
                   help="their standard deviations (uncorrelated; with --estimate)")
    p.add_argument("--theta0", default="10,20,30,45,60", metavar="DEG,...",
                   help="candidate release pitches, deg (default 10,20,30,45,60)")
    p.add_argument("--phi0", default="0,20", metavar="DEG,...",
                   help="candidate release rolls, deg (default 0,20)")
    p.add_argument("--rates", action="append", metavar="P,Q,R",
                   help="candidate release body rates, rad/s (repeat; default 0,0,0)")
    p.add_argument("--t1", type=float, default=20.0, help="duration of a drop, s (default 20)")
    p.add_argument("--rate", type=float, default=50.0, help="sample rate, Hz (default 50)")
    p.add_argument("--sensors", default="attitude", metavar="SET,...",
                   help=f"candidate sensor sets: {', '.join(SENSOR_SETS)} (default attitude)")
    p.add_argument("--wind", action="store_true", help="the fits also estimate a steady wind")
    p.add_argument("--top", type=int, default=10, help="candidates to print (default 10)")
    p.add_argument("--json", metavar="FILE", help="write the ranking as JSON")
    p.set_defaults(run=run_design, command="design")
    return p


def run_design(args) -> int:
    import json as _json

    from paradyn_jax.io import write_json

    from .design import SENSOR_SETS, candidate_grid, design

    if args.from_fit and (args.estimate or args.std):
        raise CommandError("--from-fit: give it, or --estimate and --std, not both")
    cov = std = None
    if args.from_fit:
        try:
            with open(args.from_fit, encoding="utf-8") as f:
                fitted = _json.load(f)
            params = fitted["parameters"]
            estimate = {k: float(v["value"]) for k, v in params.items()}
            sd = np.array([float(v["std"]) for v in params.values()])
            corr = np.asarray(fitted["correlation"], float)
            cov = corr * np.outer(sd, sd)
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise CommandError(f"--from-fit {args.from_fit}: not a paradyn-fit --json "
                               f"result ({_one_line(e)})") from None
    else:
        estimate = {k: float(v) for k, v in parse_assignments(args.estimate, "--estimate")
                    .items()}
        std = {k: float(v) for k, v in parse_assignments(args.std, "--std").items()}
        if not estimate:
            raise CommandError("give --from-fit FIT.json, or --estimate and --std")
    sensors = [s.strip() for s in args.sensors.split(",") if s.strip()]
    for s in sensors:
        if s not in SENSOR_SETS:
            raise CommandError(f"--sensors {s}: unknown (known: {', '.join(SENSOR_SETS)})")
    rates = [tuple(_floats_list(r, "--rates")) for r in (args.rates or ["0,0,0"])]
    if any(len(r) != 3 for r in rates):
        raise CommandError("--rates: three numbers P,Q,R")
    if not (args.t1 > 0 and args.rate > 0):
        raise CommandError("--t1 and --rate must be > 0")
    cands = candidate_grid(_floats_list(args.theta0, "--theta0"),
                           _floats_list(args.phi0, "--phi0"), rates, args.t1, args.rate,
                           sensors)
    res = design(args.config, estimate, std=std, covariance=cov, candidates=cands,
                 wind=args.wind, progress=True)
    shown = type(res)(res.names, res.prior_std, res.ranked[:max(1, args.top)])
    print(shown.summary())
    if args.json:
        write_json(args.json, res.to_json())
        print(f"wrote {args.json}")
    return 0


# -- import -------------------------------------------------------------------------------

def _import_parser() -> argparse.ArgumentParser:
    from .logger import UNITS
    p = _Parser(prog=f"{PROG} import",
                description="Write a drop-test file (docs/droptest.md, format version 2) from "
                            "a flight logger's CSV files: LOG.csv with the time, gyro and "
                            "accelerometer columns, and GPS.csv (optional) with the GPS on its "
                            "own time base, merged onto one /time with NaN where a signal has "
                            "no sample. The column map and units come from --mapping (JSON or "
                            "TOML, docs/logger-import.md) and/or the options below, which "
                            "override the file's.")
    p.add_argument("log", metavar="LOG.csv", help="the logger's CSV file (time and IMU)")
    p.add_argument("gps", nargs="?", metavar="GPS.csv",
                   help="the GPS's CSV file (default: the GPS columns are in LOG.csv)")
    p.add_argument("--out", required=True, help="output drop-test file (.h5), written "
                                                "atomically")
    p.add_argument("--config", required=True,
                   help="system configuration (JSON, docs/model.md section 8), written to "
                        "/system (its added mass the fit's first guess)")
    p.add_argument("--mapping", metavar="MAP.toml",
                   help="the column map and units (JSON or TOML, docs/logger-import.md)")
    p.add_argument("--time", metavar="COL", help="LOG.csv's time column")
    p.add_argument("--time-units", choices=tuple(UNITS["time"]),
                   help="its units (default s)")
    p.add_argument("--gyro", metavar="X,Y,Z", help="gyro columns (body p, q, r)")
    p.add_argument("--gyro-units", metavar="UNITS",
                   help=f"gyro units: {', '.join(UNITS['rate'])}")
    p.add_argument("--accel", metavar="X,Y,Z", help="accelerometer columns (body axes)")
    p.add_argument("--accel-units", metavar="UNITS",
                   help=f"accelerometer units: {', '.join(UNITS['acceleration'])} "
                        f"(g: standard gravity 9.80665 m/s^2)")
    p.add_argument("--sensor-position", metavar="X,Y,Z",
                   help="accelerometer position from O, body axes, m")
    p.add_argument("--gps-time", metavar="COL",
                   help="the GPS file's time column (default the same name as --time)")
    p.add_argument("--gps-time-units", choices=tuple(UNITS["time"]),
                   help="its units (default those of --time)")
    p.add_argument("--gps-time-offset", type=float, metavar="S",
                   help="added to the GPS time to put it on the LOG clock, s (default 0)")
    p.add_argument("--latlon", metavar="LAT,LON,ALT",
                   help="GPS latitude, longitude (deg) and altitude (m, up) columns "
                        "(WGS-84), converted to local NED")
    p.add_argument("--origin", metavar="LAT,LON,ALT",
                   help="the NED origin, deg, deg, m (default the first fix)")
    p.add_argument("--ned", metavar="N,E,D",
                   help="GPS position columns in local NED, m (instead of --latlon)")
    p.add_argument("--gps-velocity", metavar="VN,VE,VD",
                   help="GPS ground-velocity columns, NED, m/s")
    p.add_argument("--start", type=float, metavar="S",
                   help="keep samples from this LOG time on, s")
    p.add_argument("--end", type=float, metavar="S", help="keep samples up to this LOG time, s")
    p.add_argument("--title", help="title attribute (default the mapping's, else LOG.csv's "
                                   "name)")
    p.set_defaults(run=run_import, command="import")
    return p


def _mapping_of_args(args) -> dict:
    """The mapping file's settings (if any) with the options' overriding them."""
    from .logger import read_mapping

    d = read_mapping(args.mapping) if args.mapping else {}
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items()}

    def put(section: str, key: str, value) -> None:
        if value is not None:
            d.setdefault(section, {})[key] = value

    def triad(text, flag):
        if text is None:
            return None
        cols = [c.strip() for c in text.split(",")]
        if len(cols) != 3 or not all(cols):
            raise CommandError(f"{flag}: three comma-separated column names, got {text!r}")
        return cols

    put("time", "column", args.time)
    put("time", "units", args.time_units)
    put("gyro", "columns", triad(args.gyro, "--gyro"))
    put("gyro", "units", args.gyro_units)
    put("accel", "columns", triad(args.accel, "--accel"))
    put("accel", "units", args.accel_units)
    if args.sensor_position is not None:
        put("accel", "sensor_position", list(_floats(args.sensor_position, 3,
                                                     "--sensor-position")))
    put("gps", "time", args.gps_time)
    put("gps", "time_units", args.gps_time_units)
    put("gps", "time_offset", args.gps_time_offset)
    if args.latlon is not None:
        if args.ned is not None:
            raise CommandError("--latlon and --ned: give one GPS position, not both")
        for key, col in zip(("latitude", "longitude", "altitude"),
                            triad(args.latlon, "--latlon")):
            put("gps", key, col)
        d["gps"].pop("position", None)
    if args.ned is not None:
        put("gps", "position", triad(args.ned, "--ned"))
        for key in ("latitude", "longitude", "altitude", "origin"):
            d["gps"].pop(key, None)
    if args.origin is not None:
        put("gps", "origin", list(_floats(args.origin, 3, "--origin")))
    put("gps", "velocity", triad(args.gps_velocity, "--gps-velocity"))
    put("record", "start", args.start)
    put("record", "end", args.end)
    return d


def run_import(args) -> int:
    from .logger import LoggerMapping, import_logger

    if os.path.isdir(args.out):
        raise CommandError(f"--out {args.out}: is a folder")
    where = args.mapping or "the options"
    mapping = LoggerMapping.from_dict(_mapping_of_args(args), where)
    drop = import_logger(args.log, args.gps, mapping=mapping, config=args.config,
                         out=args.out, title=args.title)
    parts = []
    for name, sig in drop.signals.items():
        rate = drop.signal_rate(name)
        parts.append(f"{name} {rate:.4g} Hz ({100 * sig.nan_fraction:.0f} % NaN)")
    print(f"wrote {args.out} (format version {drop.format_version}): {drop.n_samples} samples "
          f"over {drop.duration:g} s; signals {', '.join(parts)}")
    return 0


def main(argv=None) -> int:
    """Entry point of ``paradyn-fit``; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SUBCOMMANDS:
        command = argv[0]
        parser = {"info": _info_parser, "synth": _synth_parser,
                  "design": _design_parser, "import": _import_parser}[command]()
        argv = argv[1:]
    else:
        command = "fit"
        from . import fit_command as module
        if not argv:
            print(USAGE, end="", file=sys.stderr)
            return 2
        parser = _fit_parser(module)
    args = parser.parse_args(argv)
    label = PROG if command == "fit" else f"{PROG} {command}"
    enable_x64()
    return run_command(label, lambda: args.run(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
