"""``paradyn demo [--out DIR] [--quick]``: the whole story in one command.

1. The paper's Table 1 in this model, both formulations, beside the printed values, with a
   per-row verdict, the count, and the theta(t) figures.
2. A sweep of the flat circular canopy over the added-mass ratios (mu11 = A11/m,
   mu33 = A33/m) at Cmq = -0.08, with heatmaps in which the cases that cannot be measured are
   hatched (:func:`paradyn_jax.report.map_flags`), and the paper's four trend statements
   checked on the measured cases.
3. Trim, every linear mode and the exact sensitivities of the baseline case, and (not in
   ``--quick``) its bifurcation diagram along mu33: the Hopf points of the steady descent and
   the planar cycle branch that the 30 deg release settles on, with its fold of cycles
   (``DIR/bifurcation.png`` and ``.json``, :mod:`paradyn_jax.cli.bifurcation`).
4. The identification of mu11 and mu33 from the sample drops in ``data/drops`` (run through
   the ``paradyn-fit`` command, so the simulator package never imports the fitting layer).
5. ``DIR/report.md`` linking everything, and a one-screen summary on the terminal.

The report's wording and number formats are :mod:`paradyn_jax.report` (one damping symbol,
zeta; no ``-0``).
"""

from __future__ import annotations

import glob
import json
import os
import subprocess
import sys
import time

import numpy as np

from ..errors import CommandError
from .common import enable_x64

BASELINE = {"mu11": 0.2, "mu33": 0.4, "Cmq": -0.08}
#: The demo's bifurcation diagram (report section 4): the baseline continued in ``name`` over
#: ``[lo, hi]``, with the planar cycle branch that the ``theta0_deg`` release settles on at
#: ``name = release_cycle``, followed both ways for at most ``cycle_points`` orbits each (enough
#: to pass its fold of cycles near mu33 0.459). The branches born at the Hopf points are left
#: to ``paradyn bifurcation``: on the baseline they need many more orbits to reach a fold.
BIFURCATION = {"name": "mu33", "lo": 0.0, "hi": 1.0, "release_cycle": 0.6, "theta0_deg": 30.0,
               "cycle_points": 12}


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the whole story: Table 1, a sweep, stability, a fit",
                       description="The whole story in one command: the paper's Table 1, a "
                                   "(mu11, mu33) sweep with the paper's trends checked, trim, "
                                   "modes and sensitivities of the baseline, and the "
                                   "identification of the sample drops; DIR/report.md links "
                                   "everything.")
    p.add_argument("--out", default="demo-out", help="output folder (default demo-out)")
    p.add_argument("--quick", action="store_true",
                   help="a short version: short records, a 9x9 sweep, no Hopf points, no fit")
    p.add_argument("--drops", default=None,
                   help="a drop-test file or a glob pattern of them for step 4 (default: "
                        "data/drops/*.h5 of the checkout)")
    p.set_defaults(run=run)


class _Steps:
    """Numbered progress lines with elapsed times."""

    def __init__(self, total):
        self.total, self.k, self.t0 = total, 0, time.perf_counter()

    def start(self, text):
        self.k += 1
        self.t_step = time.perf_counter()
        print(f"[{self.k}/{self.total}] {text} ...", flush=True)

    def done(self, text=""):
        dt = time.perf_counter() - self.t_step
        print(f"      done in {dt:.1f} s{': ' + text if text else ''}", flush=True)


def _default_drops() -> list[str]:
    here = os.path.dirname(os.path.abspath(__file__))
    for root in (os.getcwd(), os.path.abspath(os.path.join(here, "..", ".."))):
        files = sorted(glob.glob(os.path.join(root, "data", "drops", "*.h5")))
        if files:
            return files
    return []


#: The inertial-unit sample drop the demo fits as a real drop is flown (IMU + GPS, no
#: attitude, no initial state, unknown wind, sensor biases).
IMU_DROP = "imu_gps_calm.h5"


def _split_drops(files: list[str]) -> tuple[list[str], list[str]]:
    """Attitude drops (format version 1: one system, mu11 and mu33 fitted together) and the
    inertial-unit drop (fitted apart: another truth, more parameters)."""
    imu = [f for f in files if os.path.basename(f) == IMU_DROP]
    attitude = []
    import h5py
    for f in files:
        try:
            with h5py.File(f, "r") as h:
                version = int(h.attrs.get("format_version", 1))
        except (OSError, ValueError):
            version = 1  # paradyn-fit reports an unreadable file in its own words
        if version == 1:
            attitude.append(f)
    return attitude, imu


def _run_fit(drops, out_dir, free=("mu11", "mu33"), extra=(), stem="fit") -> dict:
    """``paradyn-fit`` on the drops; returns its JSON with the truth of each file added."""
    import h5py

    fit_json = os.path.join(out_dir, f"{stem}.json")
    fit_plot = os.path.join(out_dir, f"{stem}.png")
    cmd = [sys.executable, "-m", "fit.cli", *drops, "--free", ",".join(free), *extra,
           "--json", fit_json, "--plot", fit_plot]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no message"])[-1]
        return {"error": f"paradyn-fit exited {proc.returncode}: {last}"}
    with open(fit_json, encoding="utf-8") as f:
        result = json.load(f)
    truth = {}
    for path in drops:
        with h5py.File(path, "r") as f:
            if "truth" in f:
                truth = {k: float(f["truth"].attrs[k]) for k in free
                         if k in f["truth"].attrs}
    result["truth"] = truth
    result["plots"] = sorted(os.path.basename(p) for p in
                             glob.glob(os.path.join(out_dir, f"{stem}*.png"))
                             if os.path.basename(p).startswith(stem + ".")
                             or os.path.basename(p).startswith(stem + "_"))
    return result


def run(args) -> int:
    enable_x64()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import paradyn_jax as pj

    from .. import report as rp
    from ..assessment import CLASSES
    from ..batch import file as sweep_file
    from ..io import atomic_path, write_json
    from ..solver_config import SWEEP
    from .bifurcation import plain
    from .bifurcation import plot as plot_bifurcation
    from .stability import _trajectories, analyse, run_table1_cases

    out = args.out
    if os.path.exists(out) and not os.path.isdir(out):
        raise CommandError(f"--out {out}: exists and is not a folder")
    os.makedirs(out, exist_ok=True)
    quick = args.quick
    drops = [args.drops] if args.drops else _default_drops()
    if args.drops:
        drops = sorted(glob.glob(args.drops)) or [args.drops]
    attitude_drops, imu_drops = _split_drops(drops)
    if args.drops:
        attitude_drops, imu_drops = drops, []
    bifurcation = not quick  # a continuation of tens of seconds: the full run only
    steps = _Steps((4 if quick else (6 if imu_drops else 5)) + int(bifurcation))
    t_start = time.perf_counter()
    t1 = 30.0 if quick else 60.0
    summary: dict = {"quick": quick, "t1": t1}

    # 1. Table 1 ------------------------------------------------------------------------
    steps.start(f"Table 1: the paper's 11 cases, both formulations, t1 = {t1:g} s")
    rows = run_table1_cases(30.0, t1)
    write_json(os.path.join(out, "table1.json"), rows, indent=1)
    table_text = "\n".join(rp.table1_markdown(rows))
    with atomic_path(os.path.join(out, "table1.txt")) as tmp, \
            open(tmp, "w", encoding="utf-8") as f:
        f.write(table_text + "\n")
    figures = rp.plot_table1_figures(rows, _trajectories(rows, 30.0, t1),
                                     os.path.join(out, "table1"), 30.0)
    agree = sum(rp.class_matches(r) for r in rows)
    summary["table1"] = {"agree": agree, "cases": len(rows),
                         "matches": {r["case"]: rp.class_matches(r) for r in rows},
                         "amplitudes": rp.amplitude_ranges(rows)}
    steps.done(f"{agree}/{len(rows)} classes as printed, {len(figures)} figures")

    # 2. Sweep --------------------------------------------------------------------------
    n = 9 if quick else 41
    steps.start(f"sweep: flat circular, {n} x {n} cases of the added-mass ratios "
                f"(mu11 = A11/m, mu33 = A33/m), Cmq = {BASELINE['Cmq']:g}")
    system = pj.personnel("flat_circular", **BASELINE)
    g11, g33 = np.meshgrid(np.linspace(0, 0.5, n), np.linspace(0, 1, n), indexing="ij")
    values = {"mu11": g11.reshape(-1), "mu33": g33.reshape(-1)}
    grid = {"axes": [{"name": "mu11", "start": 0.0, "stop": 0.5, "n": n},
                     {"name": "mu33", "start": 0.0, "stop": 1.0, "n": n}], "shape": [n, n]}
    settings = sweep_file.sweep_settings(30.0, t1, SWEEP)
    sweep_path = os.path.join(out, "sweep.h5")
    sweep_file.create(sweep_path, values, config=pj.to_config(system), grid=grid,
                      settings=settings)
    writer = sweep_file.Writer(sweep_path)
    t_sw = time.perf_counter()
    try:
        pj.sweep(system, values, theta0_deg=30.0, t1=t1, config=SWEEP,
                 on_chunk=writer.write, progress=True)
    finally:
        writer.close()
    sweep_time = time.perf_counter() - t_sw
    res = sweep_file.read(sweep_path)
    flags = rp.map_flags(res, (n, n))
    fig = rp.plot_sweep_map(res, "mu11", "mu33", (n, n), CLASSES, flags, BASELINE["Cmq"],
                            res["attrs"]["config"].get("name") or "flat circular canopy")
    with atomic_path(os.path.join(out, "sweep.png")) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    checks = rp.trend_checks(res, (n, n), BASELINE, flags["shown"])
    summary["sweep"] = {"cases": n * n, "seconds": sweep_time, "checks": checks,
                        "classes": {c: int(np.sum(res["class"] == c)) for c in CLASSES
                                    if np.any(res["class"] == c)},
                        "flags": {"min_cycles": rp.MIN_CYCLES,
                                  "isolated_tolerance": rp.ISOLATED_TOLERANCE,
                                  "few_cycles": np.flatnonzero(flags["few_cycles"]).tolist(),
                                  "isolated": np.flatnonzero(flags["isolated"]).tolist()}}
    steps.done(f"{n * n} cases in {sweep_time:.1f} s ({n * n / sweep_time:.0f} cases/s "
               f"with compile); {int(flags['few_cycles'].sum())} with fewer than "
               f"{rp.MIN_CYCLES} cycles, {int(flags['isolated'].sum())} isolated; trends "
               f"{sum(c['pass'] for c in checks)}/4 as in the paper")

    # 3. Stability ----------------------------------------------------------------------
    steps.start("stability of the baseline (mu11 0.2, mu33 0.4, Cmq -0.08): trim, modes, "
                "sensitivities")
    report = analyse(system, large_disturbance=False)
    write_json(os.path.join(out, "stability.json"), report, indent=1)
    pend = report["pendulum"]
    summary["stability"] = {"trim": report["trim"], "pendulum": pend,
                            "modes": report["modes"],
                            "sensitivities": report.get("sensitivities", {})}
    unstable = rp.unstable_modes(report["modes"])
    steps.done(f"trim alpha {report['trim']['alpha_deg']:.2f} deg, pendulum zeta "
               f"{pend['damping_ratio']:.3f}, T {pend['period_s']:.2f} s; "
               f"{len(report['modes'])} modes, {len(unstable)} unstable")

    # Bifurcation -----------------------------------------------------------------------
    # The Hopf points of the baseline's steady descent along mu33 and the cycle branch of the
    # 30 deg release with its fold (report section 4).
    if bifurcation:
        b = BIFURCATION
        steps.start(f"bifurcation diagram of the baseline along {b['name']} = {b['lo']:g}.."
                    f"{b['hi']:g}: Hopf points, the cycles of the {b['theta0_deg']:g} deg "
                    f"release at {b['name']} {b['release_cycle']:g} and their fold")
        t_bif = time.perf_counter()
        diagram = _bifurcation_diagram(system)
        write_json(os.path.join(out, "bifurcation.json"), plain(diagram))
        plot_bifurcation(diagram, os.path.join(out, "bifurcation.png"))
        folds = rp.cycle_folds(diagram)
        summary["bifurcation"] = {
            "name": b["name"], "lo": b["lo"], "hi": b["hi"],
            "release_cycle": b["release_cycle"], "theta0_deg": b["theta0_deg"],
            "points": [{k: h[k] for k in ("value", "omega_rad_s", "period_s", "mode",
                                          "plane", "unstable_side", "crossing_speed")}
                       | {"alpha_deg": h["trim"]["alpha_deg"]}
                       for h in diagram["hopf_points"]],
            "cycle_folds": folds, "orbits": sum(len(c["points"]) for c in diagram["cycles"]),
            "figure": "bifurcation.png", "data": "bifurcation.json",
            "timings": diagram["timings"], "seconds": time.perf_counter() - t_bif,
            "limit_cycle_from": _limit_cycle_onset(res, (n, n), "mu33")}
        steps.done("; ".join(
            [f"Hopf ({h['mode']}) at {b['name']} {h['value']:.4f}"
             for h in diagram["hopf_points"]]
            + [f"fold of cycles at {b['name']} {f['value']:.4f}" for f in folds]) or "none")

    # 4. Fit ----------------------------------------------------------------------------
    if not quick:
        steps.start(f"identification of mu11, mu33 from {len(attitude_drops)} drop(s)")
        if not attitude_drops:
            summary["fit"] = {"error": "no drop-test files found (data/drops/*.h5)"}
        else:
            summary["fit"] = _run_fit(attitude_drops, out)
        fit = summary["fit"]
        steps.done(fit.get("error") or ", ".join(
            f"{k} {v['value']:.4f} +- {v['std']:.4f}" for k, v in fit["parameters"].items()))
        if imu_drops:
            steps.start("identification of mu11, mu33, Cmq from an inertial-unit drop "
                        "(gyro, accel, 5 Hz GPS; no attitude, no initial state, unknown wind)")
            summary["fit_imu"] = _run_fit(imu_drops, out, ("mu11", "mu33", "Cmq"), ["--wind"],
                                          stem="fit-imu")
            fit = summary["fit_imu"]
            steps.done(fit.get("error") or ", ".join(
                f"{k} {v['value']:.4f} +- {v['std']:.4f}"
                for k, v in fit["parameters"].items()))

    # 5. Report -------------------------------------------------------------------------
    steps.start("report")
    summary["seconds"] = time.perf_counter() - t_start
    text = _summary_text(summary)
    with atomic_path(os.path.join(out, "report.md")) as tmp, \
            open(tmp, "w", encoding="utf-8") as f:
        f.write(_report_md(summary, rows, report, figures, out))
    write_json(os.path.join(out, "summary.json"), summary, indent=1)
    steps.done(os.path.join(out, "report.md"))
    print()
    print(text)
    return 0


def _summary_text(s: dict) -> str:
    """The one-screen terminal summary (ASCII: the damping ratio is ``zeta``)."""
    from .. import report as rp
    from ..report import fmt

    lines = ["paradyn-jax demo" + (" (quick)" if s["quick"] else "")
             + f": {s['seconds']:.0f} s", ""]
    t = s["table1"]
    lines.append(f"Table 1: {t['agree']} of {t['cases']} classes match the paper (trends, not "
                 "numbers, are expected to match: representative aerodynamic tables)")
    sw = s["sweep"]
    fl = sw["flags"]
    lines.append(f"Sweep: {sw['cases']} cases in {sw['seconds']:.1f} s; classes "
                 + ", ".join(f"{k} {v}" for k, v in sw["classes"].items())
                 + f"; not shown: {len(fl['few_cycles'])} with fewer than "
                 f"{fl['min_cycles']} cycles, {len(fl['isolated'])} isolated")
    for c in sw["checks"]:
        lines.append(f"  [{'PASS' if c['pass'] else 'FAIL'}] {c['statement']} "
                     f"(slope {fmt(c['slope'], '+.3g')})")
    st = s["stability"]
    tr, p = st["trim"], st["pendulum"]
    lines.append(f"Trim: {tr['kind']} at alpha {fmt(tr['alpha_deg'], '.3f')} deg, "
                 f"{fmt(tr['speed'], '.3f')} m/s"
                 + (f" (C_N zero {fmt(tr['cn_zero_deg'], '.3f')} deg; Munk shift "
                    f"{fmt(tr['alpha_shift_deg'], '+.3f')} deg)" if tr.get("cn_zero_deg")
                    else ""))
    lines.append(f"Pendulum mode: zeta {fmt(p['damping_ratio'], '.4f')}, period "
                 f"{fmt(p['period_s'], '.3f')} s")
    for m in st.get("modes", []):
        if m["stable"] is False:
            re, im = m["eigenvalue"]
            lines.append(f"  unstable: {m['name']} ({m['plane']}), eigenvalue "
                         f"{fmt(re, '+.4f')}" + (f" +- {fmt(abs(im), '.4f')}j" if im else "")
                         + f", zeta {fmt(m['damping_ratio'], '.3f')}")
    sens = st.get("sensitivities") or {}
    for name in ("mu11", "mu33"):
        if name in sens:
            d = sens[name]
            lines.append(f"  d/d{name}: dzeta {fmt(d['dzeta'], '+.4f')}, dT "
                         f"{fmt(d['dT'], '+.4f')} s")
    b = s.get("bifurcation")
    if b is not None:
        lines.append(f"Bifurcation along {b['name']} {b['lo']:g}..{b['hi']:g} "
                     f"({b['seconds']:.0f} s, {b['orbits']} orbits):")
        for h in b["points"]:
            lines.append(f"  Hopf ({h['mode']}, {h['plane']}) at {b['name']} "
                         f"{fmt(h['value'], '.4f')}, omega {fmt(h['omega_rad_s'], '.4f')} "
                         f"rad/s, unstable {h['unstable_side']}")
        for f in b["cycle_folds"]:
            lines.append(f"  fold of cycles at {b['name']} {fmt(f['value'], '.4f')}, "
                         f"amplitude {fmt(f['amplitude_deg'], '.2f')} deg, period "
                         f"{fmt(f['period_s'], '.2f')} s")
        both = rp.coexistence(b["points"], b["cycle_folds"])
        if both is not None:
            lines.append(f"  stable trim and stable planar cycle coexist for {b['name']} "
                         f"{fmt(both[0], '.4f')}..{fmt(both[1], '.4f')}")
    if "fit" not in s:
        lines.append("Fit: skipped in --quick")
    for key, title in (("fit", "Fit"), ("fit_imu", "Fit, inertial-unit drop")):
        if key not in s:
            continue
        f = s[key]
        if "error" in f:
            lines.append(f"{title}: {f['error']}")
            continue
        truth = f.get("truth", {})
        lines.append(f"{title} (" + ("converged" if f.get("converged") else "NOT converged")
                     + f"), chi2/n {fmt(f.get('chi2_per_n'), '.3f')}:")
        for k, v in f["parameters"].items():
            tv = truth.get(k)
            z = (v["value"] - tv) / v["std"] if tv is not None and v["std"] else float("nan")
            lines.append(f"  {k} = {fmt(v['value'], '.4f')} +- {fmt(v['std'], '.4f')}"
                         + (f"  (truth {tv:g}, {fmt(z, '+.1f')} sigma)" if tv is not None
                            else ""))
    return "\n".join(lines)


def _bifurcation_diagram(system, log=None) -> dict:
    """The :data:`BIFURCATION` diagram of ``system`` in the layout of
    :func:`paradyn_jax.cli.bifurcation.bifurcation` (``plot`` and ``plain`` read it).

    The branch, its Hopf points and folds come from ``bifurcation(..., cycles=False)``; the
    one cycle branch is then the release's
    (:func:`paradyn_jax.cli.bifurcation.release_cycles`, both ways from the orbit shot at
    ``release_cycle``), with its folds of cycles located exactly
    (:func:`paradyn_jax.cli.bifurcation.located_fold`; ``cycles=True`` would also follow
    the branches born at the Hopf points, the slow part).

    Args:
        system: the :class:`paradyn_jax.System` (the baseline).
        log: where progress lines go (default: indented under the step's line).

    Returns:
        dict: ``param``, ``equilibria``, ``branch``, ``hopf_points``, ``folds``, ``cycles``
        (one entry: ``from_release``, ``theta0_deg``, ``points``, ``folds``), ``timings``
        (s) and ``config``.
    """
    import paradyn_jax as pj

    from .bifurcation import FOLD_KEYS, bifurcation, located_fold, release_cycles

    b = BIFURCATION
    log = log or (lambda line: print("      " + line.strip(), flush=True))
    name, lo, hi = b["name"], b["lo"], b["hi"]
    result = bifurcation(system, name, lo, hi, cycles=False, log=log)
    t = time.perf_counter()
    entry, _orbit = release_cycles(system, name, lo, hi, b["release_cycle"],
                                   theta0_deg=b["theta0_deg"], cycle_points=b["cycle_points"],
                                   log=log)
    entry["folds"] = [{k: v for k, v in located_fold(system, name, f, log=log).items()
                       if k in FOLD_KEYS} for f in entry["folds"]]
    result["cycles"].append(entry)
    result["timings"]["cycles_s"] = time.perf_counter() - t
    result["config"] = pj.to_config(system)
    log(f"cycles of the release: {result['timings']['cycles_s']:.1f} s")
    return result


def _limit_cycle_onset(res: dict, shape, name: str):
    """The smallest ``name`` at which the 30 deg release reaches a limit cycle on the sweep's
    slice through the baseline mu11 (None if nowhere)."""
    mu11 = res["mu11"].reshape(shape)
    i = int(np.argmin(np.abs(mu11[:, 0] - BASELINE["mu11"])))
    vals = res[name].reshape(shape)[i]
    lc = np.asarray(res["class"]).reshape(shape)[i] == "limit_cycle"
    return float(vals[lc].min()) if lc.any() else None


def _bifurcation_md(s: dict) -> list[str]:
    from .. import report as rp

    b = s.get("bifurcation")
    parts = ["## 4. Bifurcation diagram of the baseline along μ33", ""]
    if b is None:
        return parts + ["Not computed in --quick (the continuation takes tens of seconds).", ""]
    if b.get("figure"):
        parts += [f"![bifurcation diagram]({b['figure']})", ""]
    parts += [(f"The steady descent of the baseline (μ11 {BASELINE['mu11']:g}, Cmq "
              f"{rp.fmt(BASELINE['Cmq'], 'g')}) continued in μ33 from {b['lo']:g} to "
              f"{b['hi']:g}; a Hopf point is where a complex pair of the linearisation "
              "crosses the imaginary axis (located by Newton on Re λ = 0)."), "",
              ("| μ33 | mode | plane | ω, rad/s | period, s | trim α, deg | "
              "∂(Re λ)/∂μ33, 1/s | unstable side |"), "|---" * 8 + "|"]
    for h in b["points"]:
        parts.append(f"| {rp.fmt(h['value'], '.4f')} | {h['mode']} | {h['plane']} | "
                     f"{rp.fmt(h['omega_rad_s'], '.4f')} | {rp.fmt(h['period_s'], '.3f')} | "
                     f"{rp.fmt(h['alpha_deg'], '.2f')} | {rp.fmt(h['crossing_speed'], '.3g')} | "
                     f"{h['unstable_side']} |")
    folds = b.get("cycle_folds") or []
    if "release_cycle" in b:
        parts += ["", (f"The planar cycle that the {b['theta0_deg']:g}° release settles on at "
                  f"μ33 {b['release_cycle']:g} is followed both ways by shooting (Floquet "
                  "multipliers give its stability in the plane; stable solid, unstable "
                  "dashed); its fold of cycles is where the branch turns back:"), ""]
        parts += (rp.cycle_folds_markdown(folds, "mu33") if folds
                  else ["No fold of cycles on the computed branch."])
    pend = [h for h in b["points"] if h["plane"] == "longitudinal"]
    lateral = [h for h in b["points"] if h["plane"] == "lateral"
               and h["unstable_side"] == "above"]
    both = rp.coexistence(b["points"], folds)
    onset = b.get("limit_cycle_from")
    if both is not None:
        parts += ["", (f"Between the fold of cycles at μ33 {rp.fmt(both[0], '.4f')} and the "
                  f"pendulum Hopf point at {rp.fmt(both[1], '.4f')} a stable trim and a stable "
                  "planar cycle coexist: a small disturbance decays to the trim and a large "
                  "release lands on the cycle; below the fold the cycle does not exist, "
                  "above the Hopf point the trim is unstable in the plane."
                  + (f" The sweep's 30° releases on the slice μ11 {BASELINE['mu11']:g} reach "
                     f"a limit cycle from μ33 {rp.fmt(onset, '.3f')}"
                     # within a few grid steps: the same edge, seen by 60 s runs
                     + (", the grid's view of the same fold." if abs(onset - both[0]) <= 0.05
                        else ".") if onset is not None else "")
                  + (f" Both are statements about the plane: above the lateral Hopf point "
                     f"at {rp.fmt(lateral[0]['value'], '.4f')} the trim is laterally "
                     "unstable." if lateral else ""))]
    elif pend and onset is not None and onset < pend[0]["value"]:
        parts += ["", (f"The 30° release reaches a limit cycle from μ33 "
                  f"{rp.fmt(onset, '.3f')} on the map's slice at μ11 "
                  f"{BASELINE['mu11']:g}, below the pendulum Hopf point at "
                  f"{rp.fmt(pend[0]['value'], '.4f')}: between them the trim is stable to "
                  "small planar disturbances and a large one lands on a cycle, so a stable "
                  "trim and a stable cycle coexist.")]
    if b.get("data"):
        parts += ["", (f"Data: `{b['data']}` (the `paradyn bifurcation` layout: the branch "
                  "with its eigenvalues, the Hopf points, every orbit with its Floquet "
                  "multipliers); the branches born at the Hopf points are "
                  "`paradyn bifurcation`'s (docs/stability-maps.md).")]
    return parts + [""]


def _sweep_md(s: dict) -> list[str]:
    from .. import report as rp

    sw = s["sweep"]
    fl = sw["flags"]
    parts = ["![sweep heatmaps](sweep.png)", "",
             (f"Axes: the added-mass ratios {rp.PARAMETER_LABELS['mu11']} and "
             f"{rp.PARAMETER_LABELS['mu33']} (docs/model.md section 3; m the mass of the "
             f"solid bodies), at Cmq = {rp.fmt(BASELINE['Cmq'], 'g')} (the paper's l_p), "
             f"μ55 = 0.01, μ15 = 0; {sw['cases']} cases, each a {s['t1']:g} s run from a "
             "30° planar release (the Table 1 procedure, docs/model.md section 9)."), "",
             ("**What the map leaves out.** Hatched cells have their ζ and period left out "
             "(the numbers stay in `sweep.h5`):"), "",
             (f"- `//` fewer than {fl['min_cycles']} resolved cycles "
             f"({len(fl['few_cycles'])} cases): a single logarithmic decrement of the swing "
             "that leaves the release is not a mean;"),
             (f"- `xx` isolated ({len(fl['isolated'])} cases): ζ or period differs from the "
             "mean of its two neighbours (same class) along every grid axis, on the same "
             "side, by more than "
             f"{rp.fmt(fl['isolated_tolerance']['damping_ratio'], 'g')} in ζ or "
             f"{rp.fmt(fl['isolated_tolerance']['period_s'], 'g')} s in period."), "",
             ("Why isolated cells exist: the flat circular canopy is unstable in vertical "
             "descent and settles into one of two mirror-image glides. Which one depends on "
             "the parameters, and across lines of the map the side flips; a release close to "
             "such a line passes near the unstable vertical descent, lingers there for one "
             "long half-swing and loses (or gains) a pair of turning points of θ, so its few "
             "resolved cycles are not the cycles its neighbours measure (for example "
             "μ11 0.4625, μ33 0.45: ζ 0.41 over 2 cycles with half-swings of 3.0 s and 3.7 s "
             "against 2.7 s beside it). The motion itself differs there; the measurement "
             "is right about it, but it is not a damping ratio of the oscillation. Away from "
             "those lines the metrics vary smoothly; the speckle of the period panel in the "
             "convergent band beside the class boundary is the same effect, smaller than the "
             "tolerance. Limit cycles (ζ about 0.005) run many cycles (18 or more on the "
             "demo's 41 x 41 map) and are not flagged."), "",
             ("The paper's statements, as least-squares slopes along the slices through the "
             "baseline (μ11 0.2, μ33 0.4), over the cases shown:"), "",
             "| statement of the paper | slope | cases | |", "|---|---|---|---|"]
    for c in sw["checks"]:
        parts.append(f"| {c['statement']} | {rp.fmt(c['slope'], '+.4g')} | {c['cases']} | "
                     f"{'PASS' if c['pass'] else 'FAIL'} |")
    parts += ["", ("Data: `sweep.h5` (the `paradyn sweep` file layout; `cycles` is the count "
              "of resolved cycles of each case).")]
    return parts


def _report_md(s: dict, rows: list[dict], stability: dict, figures, out) -> str:
    from .. import report as rp

    rel = lambda p: os.path.relpath(p, out)
    parts = ["# paradyn-jax demo report", "",
             f"Wall time {s['seconds']:.0f} s" + (" (quick run)." if s["quick"] else "."), "",
             (f"The damping ratio is written {rp.DAMPING} throughout; Cmq is the paper's "
             "pitch-damping term l_p; μ11 and μ33 are the added-mass ratios A11/m and "
             "A33/m."), "",
             "## 1. Table 1 of Eaton (1982) in this model", ""]
    parts += rp.table1_markdown(rows) + [""]
    parts += rp.amplitude_explanation(rows) + [""]
    parts += ["Figures (θ(t) of every case): " + ", ".join(
        f"[{os.path.basename(p)}]({rel(p)})" for p in figures), "",
        "## 2. Sweep of the flat circular canopy over the added-mass ratios", ""]
    parts += _sweep_md(s) + [""]
    parts += ["## 3. Stability of the baseline (μ11 0.2, μ33 0.4, Cmq -0.08)", ""]
    parts += rp.stability_markdown(stability)
    parts += ["", "All of it, with the 9 x 9 system matrix: `stability.json`.", ""]
    parts += _bifurcation_md(s)
    for key, title in (("fit", "## 5. Identification from drop tests"),
                       ("fit_imu", ("## 6. Identification from a drop as it is flown "
                                   "(gyro, accel, GPS; no attitude, no initial state, "
                                   "unknown wind)"))):
        if key not in s:
            continue
        parts += [title, ""]
        f = s[key]
        if "error" in f:
            parts.append(f["error"])
        else:
            parts.append("| parameter | estimate | std | truth |")
            parts.append("|---|---|---|---|")
            for k, v in f["parameters"].items():
                parts.append(f"| {k} | {rp.fmt(v['value'], '.4f')} | "
                             f"{rp.fmt(v['std'], '.4f')} | "
                             f"{rp.fmt(f.get('truth', {}).get(k), 'g')} |")
            parts += ["", ("In the figures a signal whose fitted model stays within "
                      "2 sigma of its mean is marked \"noise only\" (its fit per cent would "
                      "mean nothing); every residual is given in sigma.")]
            parts += [""] + [f"![fit]({p})" for p in f.get("plots", [])]
        parts.append("")
    return "\n".join(parts)
