"""Stability subcommands:

- ``paradyn stability CONFIG [--json FILE]``: trim, linear modes and exact sensitivities of
  the pendulum mode (and of the large-disturbance mean damping ratio);
- ``paradyn assess CONFIG [--theta0 DEG] [--t1 S] [--json FILE]``: the large-disturbance
  metrics and class of docs/model.md section 9;
- ``paradyn table1 [--json FILE] [--plots DIR]``: the paper's Table 1 cases beside the
  printed values, with a figure of theta(t) for every case.
"""

from __future__ import annotations

import json
import math
import os

from ..cache import cacheable_errors
from ..errors import CommandError, ParadynError, finite_number
from ..io import json_safe, write_json
from .common import add_solver_args, enable_x64, solver_config, solver_record


# ------------------------------------------------------------------------ helpers ----
def _check_release(args) -> None:
    finite_number("--theta0", args.theta0, CommandError)
    finite_number("--t1", args.t1, CommandError)
    if not args.t1 > 0:
        raise CommandError(f"--t1: must be > 0, got {args.t1:g}")
    if not abs(args.theta0) < 90:
        raise CommandError(f"--theta0: must be within (-90, 90) deg, got {args.theta0:g}")


def _check_out(path: str | None, flag: str = "--json") -> None:
    """Refuse an output path whose folder is missing before any work is done."""
    if path is None:
        return
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise CommandError(f"{flag} {path}: folder {folder} does not exist")
    if os.path.isdir(path):
        raise CommandError(f"{flag} {path}: is a folder")


def _fmt(x, spec=".4g", none="-"):
    if x is None:
        return none
    if isinstance(x, float) and not math.isfinite(x):
        return none
    return format(x, spec)


def _add_release_args(p) -> None:
    p.add_argument("--theta0", type=float, default=30.0,
                   help="release pitch, deg (default 30; docs/model.md section 9)")
    p.add_argument("--t1", type=float, default=60.0, help="end time, s (default 60)")
    add_solver_args(p, "TRAJECTORY")


# ------------------------------------------------------------------------ register ----
def register(sub) -> None:
    p = sub.add_parser(
        "stability", help="trim, linear modes and exact sensitivities of the pendulum mode",
        description="Trim the system (vertical descent, or the steady glide of a canopy "
                    "unstable at alpha = 0), linearise about it, list the modes and the "
                    "exact derivatives of the pendulum mode's damping ratio and period, and "
                    "of the large-disturbance mean damping ratio (docs/model.md section 9).")
    p.add_argument("config", help="system configuration (JSON, docs/model.md section 8)")
    p.add_argument("--json", metavar="FILE", help="write the full report as JSON")
    p.add_argument("--alpha-guess", type=float, default=None, metavar="DEG",
                   help="starting angle of attack of the trim search, deg (default: 0 for a "
                        "canopy stable at alpha = 0, else the zero of C_N)")
    p.add_argument("--params", default=None, metavar="NAME,NAME",
                   help="sensitivity parameters (default mu11,mu33,mu55,mu15,Cmq,z_cp and "
                        "the body masses)")
    p.add_argument("--no-large", action="store_true",
                   help="skip the large-disturbance mean damping and its gradient (the "
                        "slow part: a reverse-mode pass through a 60 s integration)")
    p.add_argument("--check", action="store_true",
                   help="also compare the linear sensitivities with central finite "
                        "differences")
    _add_release_args(p)
    p.set_defaults(run=run_stability)

    p = sub.add_parser("assess", help="large-disturbance metrics and class (docs/model.md section 9)",
                       description="Release the system pitched by --theta0 with vertical "
                                   "air-relative velocity V_e, integrate to --t1 and report "
                                   "the mean damping ratio, period, limit-cycle amplitude "
                                   "and class (the paper's Table 1 procedure).")
    p.add_argument("config", help="system configuration (JSON, docs/model.md section 8)")
    _add_release_args(p)
    p.add_argument("--json", metavar="FILE", help="write the result as one JSON object")
    p.set_defaults(run=run_assess)

    p = sub.add_parser("table1", help="the paper's 11 Table 1 cases beside the printed values",
                       description="Run the 11 cases of the paper's Table 1 (personnel "
                                   "system; mu55 = 0.01, mu15 = 0) through the docs/model.md "
                                   "section 9 assessment and show them beside the printed "
                                   "values. The presets are representative tables, not "
                                   "Eaton's data: compare trends, not numbers.")
    p.add_argument("--json", metavar="FILE", help="write the list of cases as JSON")
    p.add_argument("--plots", metavar="DIR",
                   help="write theta(t) of every case to DIR/case01.png ... and an overview "
                        "DIR/table1.png (created if missing)")
    _add_release_args(p)
    p.set_defaults(run=run_table1)


# ----------------------------------------------------------------------- stability ----
def analyse(system, alpha_guess_deg=None, sensitivity_names=None,
            with_sensitivities: bool = True, large_disturbance: bool = False,
            theta0_deg: float = 30.0, t1: float = 60.0, config=None) -> dict:
    """Trim, modes and pendulum sensitivities of ``system`` as one JSON-ready dictionary
    (the ``paradyn stability --json`` report; :func:`paradyn_jax.io.json_safe`, so undefined
    numbers are None): ``trim``, ``pendulum``, ``modes`` (see
    :func:`paradyn_jax.stability.modes`), ``state_names``, ``A`` (9x9,
    :data:`paradyn_jax.stability.STATE_NAMES`), ``sensitivities`` (the ``parameters`` of
    :func:`paradyn_jax.stability.sensitivities`) and, with ``large_disturbance``,
    ``large_disturbance`` (:func:`paradyn_jax.stability.large_disturbance_sensitivities` from
    a ``theta0_deg`` release integrated to ``t1`` s with the solver ``config``, default
    :data:`paradyn_jax.solver_config.TRAJECTORY`)."""
    import numpy as np

    from .. import stability as st
    from ..compiled import filter_jit

    if with_sensitivities:
        sens, mode = st.sensitivities_with_mode(system, sensitivity_names, alpha_guess_deg)
    else:
        mode = filter_jit(st.pendulum_mode)(system,
                                            st.alpha_guess_array(system, alpha_guess_deg))
    tr = mode.trim
    alpha = float(tr.alpha_deg)
    glide = alpha > 1e-6
    cn0 = float(filter_jit(st.cn_zero_deg)(system, tr.alpha_deg)) if glide else math.nan
    start = (float(filter_jit(st.default_alpha_guess_deg)(system))
             if alpha_guess_deg is None else float(alpha_guess_deg))
    report = {
        "trim": {
            "kind": "steady_glide" if glide else "vertical_descent",
            "alpha_deg": alpha,
            "speed": float(tr.speed),
            "theta_deg": float(tr.theta_deg),
            "glide_angle_deg": float(tr.glide_angle_deg),
            "u": float(tr.state[0]), "w": float(tr.state[2]),
            "state": np.asarray(tr.state, dtype=float),
            "cn_zero_deg": cn0,
            "alpha_shift_deg": alpha - cn0,
            "start_alpha_deg": start,
            "converged": bool(tr.converged),
            "residual": float(tr.residual),
            "iterations": int(tr.iterations),
        },
        "pendulum": {
            "eigenvalue": [float(mode.eigenvalue.real), float(mode.eigenvalue.imag)],
            "damping_ratio": float(mode.damping_ratio),
            "period_s": float(mode.period_s),
            "oscillatory": bool(mode.oscillatory),
        },
        "modes": st.modes(system, tr, mode.A),
        "state_names": list(st.STATE_NAMES),
        "A": np.asarray(mode.A, dtype=float),
    }
    if with_sensitivities:
        report["sensitivities"] = sens["parameters"]
    if large_disturbance:
        report["large_disturbance"] = st.large_disturbance_sensitivities(
            system, sensitivity_names, theta0_deg=theta0_deg, t1=t1, config=config)
        report["large_disturbance"].update(theta0_deg=float(theta0_deg), t1=float(t1))
    return json_safe(report)


def _sensitivity_lines(report: dict) -> list[str]:
    """The table of exact derivatives, one row per parameter; the large-disturbance and
    finite-difference columns where the report has them."""
    large, check = report.get("large_disturbance"), report.get("check")
    columns = [("value", 10, lambda n, d: format(d["value"], ".4g")),
               ("dzeta/dp", 12, lambda n, d: _fmt(d["dzeta"], ".5g")),
               ("dT/dp", 12, lambda n, d: _fmt(d["dT"], ".5g")),
               ("p/zeta dzeta/dp", 16, lambda n, d: _fmt(d["normalised_dzeta"], ".4f")),
               ("p/T dT/dp", 10, lambda n, d: _fmt(d["normalised_dT"], ".4f"))]
    if large:
        columns.append(("dxi_mean/dp", 12,
                        lambda n, d: _fmt(large["parameters"][n]["dxi"], ".5g")))
    if check:
        columns.append(("fd rel err", 10, lambda n, d: _fmt(check[n]["max_rel_err"], ".1e")))
    lines = [f"  {'parameter':12s}" + "".join(f" {head:>{width}s}" for head, width, _ in columns)]
    for name, d in report["sensitivities"].items():
        lines.append(f"  {name:12s}" + "".join(f" {cell(name, d):>{width}s}"
                                               for _, width, cell in columns))
    return lines


def _stability_text(report: dict, label: str, formulation: str) -> str:
    tr = report["trim"]
    lines = [f"{label} ({formulation})"]
    if tr["kind"] == "vertical_descent":
        lines.append(f"trim: vertical descent at {tr['speed']:.4f} m/s "
                     f"(residual {tr['residual']:.1e})")
    else:
        cn = tr["cn_zero_deg"]
        shift = (f" (C_N = 0 at {cn:.3f} deg; shift {tr['alpha_shift_deg']:+.3f} deg)"
                 if cn is not None else "")
        lines.append(f"trim: steady glide at alpha {tr['alpha_deg']:.3f} deg{shift}, "
                     f"speed {tr['speed']:.4f} m/s, theta {tr['theta_deg']:.3f} deg, "
                     f"path {tr['glide_angle_deg']:.3f} deg from vertical "
                     f"(residual {tr['residual']:.1e}, {tr['iterations']} Newton steps)")
    lines.append("modes (states u v w p q r phi theta psi; position is neutral and left out):")
    lines.append(f"  {'mode':26s} {'plane':12s} {'eigenvalue 1/s':>22s} {'zeta':>8s} "
                 f"{'period s':>9s} {'t_1/2 s':>8s}  dominant")
    for m in report["modes"]:
        re, im = m["eigenvalue"]
        eig = f"{re:+.4f}" + (f" {im:+.4f}j" if im else "")
        lines.append(f"  {m['name']:26s} {m['plane']:12s} {eig:>22s} "
                     f"{_fmt(m['damping_ratio'], '.4f'):>8s} {_fmt(m['period_s'], '.3f'):>9s} "
                     f"{_fmt(m['time_to_half_s'], '.3g'):>8s}  {' '.join(m['dominant'])}")
    pend = report["pendulum"]
    if report.get("sensitivities"):
        lines.append(f"pendulum mode: zeta {pend['damping_ratio']:.5f}, period "
                     f"{_fmt(pend['period_s'], '.4f')} s; exact derivatives (autodiff):")
        lines += _sensitivity_lines(report)
    large = report.get("large_disturbance")
    if large:
        lines.append(f"large disturbance (theta0 {large['theta0_deg']:g} deg, t1 "
                     f"{large['t1']:g} s): {large['class']}, mean damping ratio "
                     f"{_fmt(large['damping_ratio'], '.4f')}, period "
                     f"{_fmt(large['period_s'], '.3f')} s over {large['cycles']} cycles")
    return "\n".join(lines)


def run_stability(args) -> int:
    enable_x64()
    import paradyn_jax as pj
    from .. import stability as st

    _check_release(args)
    _check_out(args.json)
    if args.alpha_guess is not None:
        finite_number("--alpha-guess", args.alpha_guess, CommandError)
        if not 0 <= args.alpha_guess < 90:
            raise CommandError(f"--alpha-guess: must be in [0, 90) deg, got {args.alpha_guess:g}")
    system = pj.load_system(args.config)
    names = None
    if args.params is not None:
        names = tuple(n.strip() for n in args.params.split(",") if n.strip())
        if not names:
            raise CommandError("--params: give at least one name")
        try:
            names = st.parameter_names(system, names)
        except ParadynError as e:
            raise CommandError(f"--params: {e}") from None
    report = analyse(system, args.alpha_guess, names, large_disturbance=not args.no_large,
                     theta0_deg=args.theta0, t1=args.t1, config=solver_config(args))
    if not report["trim"]["converged"]:
        raise CommandError(f"{args.config}: the trim did not converge (residual "
                           f"{report['trim']['residual']:.3g}); try another --alpha-guess")
    if args.check:
        fd = st.finite_difference_sensitivities(system, names, args.alpha_guess)
        check = {}
        for n, (dz, dT, h) in fd.items():
            a = report["sensitivities"][n]
            errs = [abs(x - y) / max(abs(y), 1e-12) for x, y in ((a["dzeta"], dz), (a["dT"], dT))
                    if x is not None]
            check[n] = {"dzeta_fd": dz, "dT_fd": dT, "step": h,
                        "max_rel_err": max(errs) if errs else None}
        report["check"] = json_safe(check)
    report["config"] = pj.to_config(system)
    print(_stability_text(report, args.config, system.formulation))
    if args.json:
        write_json(args.json, report)
        print(f"wrote {args.json}")
    return 0


# -------------------------------------------------------------------------- assess ----
def _assess_line(r: dict) -> str:
    parts = [r["class"]]
    if r.get("damping_ratio") is not None:
        parts.append(f"mean damping ratio {r['damping_ratio']:.4f}")
    if r.get("period_s") is not None:
        parts.append(f"period {r['period_s']:.3f} s")
    if r["class"] == "limit_cycle" and r.get("amplitude_deg") is not None:
        parts.append(f"amplitude {r['amplitude_deg']:.2f} deg")
    parts.append(f"{r['cycles']} cycles")
    if r.get("descent_speed") is not None:
        parts.append(f"descent {r['descent_speed']:.3f} m/s")
    if r.get("final_alpha_deg") is not None:
        parts.append(f"final alpha {r['final_alpha_deg']:.2f} deg")
    return ", ".join(parts)


#: Sampling interval of ``paradyn assess``, s (pj.assess's default).
ASSESS_DT = 0.01


def _assess_program(system, theta0_deg, t1, dt, solver_items):
    """:func:`paradyn_jax.assess` as arrays (the program ``paradyn assess`` runs), with the
    solver given as the items of its plain record (:func:`.common.solver_record`: a stored
    program's key needs no diffrax object)."""
    from ..assessment import assess_arrays
    from ..solver_config import SolverConfig

    config = SolverConfig.from_record(dict(solver_items))
    return assess_arrays(system, theta0_deg, t1, dt=dt, config=config)


def run_assess(args) -> int:
    enable_x64()
    import paradyn_jax as pj

    _check_release(args)
    _check_out(args.json)
    system = pj.load_system(args.config)
    import numpy as np

    from ..assessment import to_python
    from ..exported import call_stored

    theta0 = np.asarray(args.theta0, system.D0.dtype)
    with cacheable_errors():  # the result is checked: a failed solve is "divergent"
        # pj.assess as a stored program (paradyn_jax.exported): no trace on a second run.
        result = to_python(call_stored("assess", _assess_program, (system, theta0),
                                       (float(args.t1), ASSESS_DT,
                                        tuple(solver_record(args).items()))))
    print(f"{args.config}: {_assess_line(result)}")
    if args.json:
        write_json(args.json, result)
        print(f"wrote {args.json}")
    return 0


# -------------------------------------------------------------------------- table1 ----
def load_table1() -> dict:
    """The paper's printed Table 1 (``paradyn_jax/data/table1.json``)."""
    from importlib import resources

    text = resources.files("paradyn_jax").joinpath("data/table1.json").read_text("utf-8")
    return json.loads(text)


def table1_system(case: dict, table: dict | None = None):
    """The personnel system of one Table 1 case (canopy, formulation, mu11, mu33,
    ``Cmq = l_p``; ``mu55 = 0.01``, ``mu15 = 0``)."""
    import paradyn_jax as pj

    table = load_table1() if table is None else table
    return pj.personnel(case["canopy"], mu11=case["mu11"], mu33=case["mu33"],
                        mu55=table["mu55"], mu15=table["mu15"], Cmq=case["l_p"],
                        formulation=case["formulation"])


def run_table1_cases(theta0_deg: float = 30.0, t1: float = 60.0,
                     config=None) -> list[dict]:
    """Every Table 1 case through :func:`paradyn_jax.assess` with the solver ``config``: a
    list of the assess dictionaries with ``case``, ``canopy``, ``model``, ``formulation``,
    ``mu11``, ``mu33``, ``l_p`` and the printed values under ``paper`` added."""
    import paradyn_jax as pj

    table = load_table1()
    rows = []
    for case in table["cases"]:
        system = table1_system(case, table)
        result = pj.assess(system, theta0_deg=theta0_deg, t1=t1, config=config)
        row = {"case": case["case"], "canopy": case["canopy"], "model": case["model"],
               "formulation": case["formulation"], "mu11": case["mu11"],
               "mu33": case["mu33"], "mu55": table["mu55"], "mu15": table["mu15"],
               "l_p": case["l_p"]}
        row.update(result)
        row["paper"] = dict(case["printed"])
        rows.append(json_safe(row))
    return rows


def _table1_text(rows: list[dict]) -> str:
    lines = [f"{'case':>4s} {'canopy':13s} {'model':10s} {'mu11':>5s} {'mu33':>5s} "
             f"{'l_p':>6s} | {'class':17s} {'xi':>6s} {'T s':>6s} {'amp':>6s} "
             f"{'alpha':>6s} | paper"]
    for r in rows:
        lines.append(
            f"{r['case']:>4d} {r['canopy']:13s} {r['model']:10s} {r['mu11']:>5.2f} "
            f"{r['mu33']:>5.2f} {r['l_p']:>6.2f} | {r['class']:17s} "
            f"{_fmt(r['damping_ratio'], '.3f'):>6s} {_fmt(r['period_s'], '.2f'):>6s} "
            f"{_fmt(r['amplitude_deg'], '.1f'):>6s} {_fmt(r['final_alpha_deg'], '.1f'):>6s} | "
            f"{r['paper']['class']}: {r['paper']['text']}")
    lines.append("xi: mean damping ratio; T: period; amp: limit-cycle amplitude, deg; alpha: "
                 "final angle of attack, deg. The presets are representative tables, not "
                 "Eaton's data: trends, not numbers, are expected to match.")
    return "\n".join(lines)


def _trajectories(rows, theta0_deg, t1, config=None):
    """theta(t) of every case, deg, sampled like the assessment (0.01 s)."""
    import numpy as np

    import paradyn_jax as pj
    from ..kinematics import pitch

    table = load_table1()
    n = int(round(t1 / 0.01)) + 1
    ts = np.linspace(0.0, t1, n)
    out = {}
    for case in table["cases"]:
        system = table1_system(case, table)
        sol = pj.simulate(system, pj.initial_state(system, theta0_deg), ts, config=config,
                          throw=False)
        th = np.degrees(np.asarray(pitch(sol.ys[:, 6:10])))
        out[case["case"]] = (ts, np.where(np.isfinite(th), th, np.nan))
    return out


def _plot_table1(rows, directory, theta0_deg, t1, config=None) -> list[str]:
    """The ``--plots`` figures: the demo report's (:func:`paradyn_jax.report.plot_table1_figures`)."""
    from ..report import plot_table1_figures

    if os.path.exists(directory) and not os.path.isdir(directory):
        raise CommandError(f"--plots {directory}: exists and is not a folder")
    return plot_table1_figures(rows, _trajectories(rows, theta0_deg, t1, config), directory,
                               theta0_deg)


def run_table1(args) -> int:
    enable_x64()
    _check_release(args)
    _check_out(args.json)
    if args.plots and os.path.exists(args.plots) and not os.path.isdir(args.plots):
        raise CommandError(f"--plots {args.plots}: exists and is not a folder")
    config = solver_config(args)
    with cacheable_errors():
        rows = run_table1_cases(args.theta0, args.t1, config)
    print(_table1_text(rows))
    if args.json:
        write_json(args.json, rows)
        print(f"wrote {args.json}")
    if args.plots:
        written = _plot_table1(rows, args.plots, args.theta0, args.t1, config)
        print(f"wrote {len(written)} figures to {args.plots}")
    return 0
