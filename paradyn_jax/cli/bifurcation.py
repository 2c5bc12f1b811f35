"""``paradyn bifurcation CONFIG --param NAME=LO:HI [--param2 NAME=LO:HI] --json OUT --plot OUT``:
the bifurcation diagram of the steady descent in one value (its branch, eigenvalues, Hopf
points and folds; the planar cycle branches born at the Hopf points with their folds) and,
with ``--param2``, the stability map with its exact boundaries (docs/stability-maps.md)."""

from __future__ import annotations

import math
import os
import time

import numpy as np

from ..errors import CommandError, ParadynError
from .common import add_solver_args, enable_x64, finite_float, solver_config


def register(sub) -> None:
    p = sub.add_parser(
        "bifurcation", help="bifurcation diagram and stability map (Hopf points, folds, cycles)",
        description="Continue the steady descent of CONFIG in --param (pseudo-arclength), "
                    "locate its Hopf points and folds exactly, follow the planar limit cycles "
                    "born at the Hopf points (shooting, Floquet multipliers, folds of "
                    "cycles) and, with --param2, trace the Hopf curves and the fold-of-cycles "
                    "curve in the plane of both values over the trim's linear stability.")
    p.add_argument("config", help="system configuration (JSON, docs/model.md section 8)")
    p.add_argument("--param", required=True, metavar="NAME=LO:HI",
                   help="the continuation value and its range, e.g. mu33=0:1")
    p.add_argument("--param2", default=None, metavar="NAME=LO:HI",
                   help="a second value for the two-parameter map, e.g. mu11=0:0.5")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
    p.add_argument("--plot", metavar="FILE", help="write the figure (.png, .pdf, .svg)")
    p.add_argument("--no-cycles", action="store_true",
                   help="equilibria, Hopf points and folds only (no periodic orbits)")
    p.add_argument("--release-cycle", type=float, default=None, metavar="VALUE",
                   help="also follow, both ways, the planar cycle that the --theta0 release "
                        "settles on at --param = VALUE (e.g. the stable branch of a "
                        "subcritical Hopf point, with its fold of cycles)")
    p.add_argument("--theta0", type=float, default=30.0,
                   help="release pitch of --release-cycle, deg (default 30)")
    p.add_argument("--cycle-points", type=int, default=60, metavar="N",
                   help="most orbits per cycle branch and direction (default 60)")
    p.add_argument("--grid", type=int, default=21, metavar="N",
                   help="with --param2: N x N grid of the trim's linear stability behind the "
                        "boundaries (default 21)")
    p.add_argument("--fold-points", type=int, default=40, metavar="N",
                   help="with --param2: most points of the fold-of-cycles curve each way "
                        "from its start, traced by continuation (default 40; 0: no curve)")
    p.add_argument("--fold-slices", type=int, default=None, metavar="N",
                   help="former flag of the slice-by-slice fold tracking: 0 leaves the "
                        "fold-of-cycles curve out, any other N traces it (--fold-points)")
    add_solver_args(p, "SHOOTING")
    p.set_defaults(run=run_bifurcation)


def parse_range(spec: str | None, flag: str) -> tuple[str, float, float] | None:
    """``NAME=LO:HI`` as ``(name, lo, hi)`` with ``lo < hi`` finite, or a one-line refusal."""
    if spec is None:
        return None
    name, eq, rest = spec.partition("=")
    parts = rest.split(":")
    if not eq or not name.strip() or len(parts) != 2:
        raise CommandError(f"{flag} {spec}: expected NAME=LO:HI")
    lo = finite_float(parts[0], f"{flag} {spec}: LO")
    hi = finite_float(parts[1], f"{flag} {spec}: HI")
    if not lo < hi:
        raise CommandError(f"{flag} {spec}: LO must be below HI")
    return name.strip(), lo, hi


def _check_out(path: str | None, flag: str) -> None:
    if path is None:
        return
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise CommandError(f"{flag} {path}: folder {folder} does not exist")
    if os.path.isdir(path):
        raise CommandError(f"{flag} {path}: is a folder")


def _pairs(z) -> list:
    z = np.asarray(z)
    return np.stack([z.real, z.imag], axis=-1)


def plain(obj):
    """``obj`` with complex numbers and arrays as ``[re, im]`` pairs (what JSON can hold);
    the rest is left to :func:`paradyn_jax.io.json_safe`."""
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, complex) or (isinstance(obj, np.ndarray) and obj.dtype.kind == "c"):
        return _pairs(obj)
    if isinstance(obj, np.generic) and np.iscomplexobj(obj):
        return _pairs(obj)
    return obj


def _strip_modes(entry: dict) -> dict:
    return {k: v for k, v in entry.items() if k not in ("A",)}


def bifurcation(system, name: str, lo: float, hi: float, *, second=None, cycles: bool = True,
                release_cycle: float | None = None, theta0_deg: float = 30.0,
                cycle_points: int = 60, grid: int = 21, fold_points: int = 40, config=None,
                log=print, fold_slices: int | None = None) -> dict:
    """The ``paradyn bifurcation`` results as one dictionary (plain values and arrays).

    Args:
        system: the :class:`paradyn_jax.System`.
        name, lo, hi: the continuation value and its range.
        second: ``(name2, lo2, hi2)`` for the two-parameter map, or None.
        cycles: also follow the planar cycles born at the longitudinal Hopf points.
        release_cycle: also follow, both ways, the planar cycle that the ``theta0_deg``
            release (docs/model.md section 9) settles on at ``name = release_cycle``.
        cycle_points: most orbits per cycle branch (and per direction).
        grid: points per axis of the trim-stability grid of the map.
        fold_points: most points of the fold-of-cycles curve each way from its start
            (0: no curve).
        config: shooting settings (default :data:`paradyn_jax.stability.periodic.SHOOTING`).
        log: where progress lines go.
        fold_slices: the former name of ``fold_points`` (0 still leaves the curve out).

    Every fold of cycles is located exactly
    (:func:`paradyn_jax.stability.cycle_folds.locate_cycle_fold`) and carries
    ``fold_residual`` and ``sensitivities``: ``{q: d value*/d q}`` by the implicit function
    theorem for the default sensitivity parameters and ``name2``.
    """
    from .. import stability as st
    from ..stability import boundaries, periodic
    from ..stability import cycle_folds as cycle_folds_mod
    from ..stability.points import check_name, with_value

    config = periodic.SHOOTING if config is None else config
    fold_names = tuple(q for q in st.default_parameters(system) if q != name)
    if second and second[0] not in fold_names:
        fold_names += (second[0],)
    for flag, n in (("--param", name),) + ((("--param2", second[0]),) if second else ()):
        try:
            check_name(system, n)
        except ParadynError as e:
            raise CommandError(f"{flag}: {e}") from None
    if second and second[0] == name:
        raise CommandError(f"--param2: {name} is already --param")
    if fold_slices is not None:
        fold_points = fold_points if fold_slices else 0
    timings = {}
    t = time.perf_counter()
    eqs = st.equilibria(system)
    branch = st.continue_equilibria(system, name, lo, hi)
    hopf = st.hopf_points(system, name, lo, hi, branch=branch)
    timings["branch_and_hopf_s"] = time.perf_counter() - t
    log(f"steady descent in {name} over [{lo:g}, {hi:g}]: {len(branch['values'])} points, "
        f"{len(hopf)} Hopf points, {len(branch['folds'])} folds "
        f"({timings['branch_and_hopf_s']:.1f} s)")
    for h in hopf:
        log(f"  Hopf at {name} = {h['value']:.6f}: {h['mode']} ({h['plane']}), omega "
            f"{h['omega_rad_s']:.4f} rad/s (period {h['period_s']:.3f} s), unstable "
            f"{h['unstable_side']}")
    for f in branch["folds"]:
        log(f"  fold at {name} = {f['value']:.6f}")
    out = {
        "param": {"name": name, "lo": lo, "hi": hi},
        "equilibria": [_strip_modes(e) for e in eqs],
        "branch": {"values": branch["values"], "alpha_deg": branch["alpha_deg"],
                   "theta_deg": branch["theta_deg"], "stable": branch["stable"],
                   "stable_longitudinal": [bool(np.all(e.real < 1e-12)) for e in
                                           branch["eigenvalues"]["longitudinal"]],
                   "eigenvalues": {k: _pairs(v) for k, v in branch["eigenvalues"].items()}},
        "hopf_points": [{k: v for k, v in h.items() if k != "modes"} for h in hopf],
        "folds": branch["folds"], "cycles": [], "timings": timings,
    }
    if cycles:
        t = time.perf_counter()
        for h in hopf:
            if h["plane"] != "longitudinal":
                continue
            start = periodic.cycle_from_hopf(system, h, config=config)
            at = with_value(system, name, h["value"])
            br = periodic.continue_cycles(at, name, lo, hi, start, config=config,
                                          theta_ref=h["trim"]["x"][2],
                                          max_points=cycle_points)
            # Subcritical: the small cycles lie on the side where the trim is stable.
            near = br["points"][min(2, len(br["points"]) - 1)]["value"]
            below = near < h["value"]
            kind = ("subcritical" if below == (h["unstable_side"] == "above")
                    else "supercritical")
            h["criticality"] = kind
            out["hopf_points"][hopf.index(h)]["criticality"] = kind
            out["cycles"].append({"from_hopf": h["value"], "points": br["points"],
                                  "folds": br["folds"]})
            log(f"  cycles from the Hopf point at {h['value']:.6f} ({kind}): "
                f"{len(br['points'])} orbits, folds at "
                + (", ".join(f"{f['value']:.6f} (amplitude {f['amplitude_deg']:.2f} deg)"
                             for f in br["folds"]) or "none"))
        if release_cycle is not None:
            entry, _orbit = release_cycles(system, name, lo, hi, release_cycle,
                                           theta0_deg=theta0_deg, cycle_points=cycle_points,
                                           config=config, log=log)
            out["cycles"].append(entry)
        for c in out["cycles"]:
            c["folds"] = [located_fold(system, name, f, fold_names, config=config, log=log)
                          for f in c["folds"]]
        timings["cycles_s"] = time.perf_counter() - t
    if second:
        name2, lo2, hi2 = second
        t = time.perf_counter()
        curves = boundaries.hopf_curves(system, name, (lo, hi), name2, (lo2, hi2))
        v1, v2 = np.linspace(lo, hi, grid), np.linspace(lo2, hi2, grid)
        stab = boundaries.trim_stability_grid(system, name, v1, name2, v2)
        folds_curve = None
        # The fold of the branch a release settles on first (the edge of coexistence).
        cycle_folds = ([f for c in out["cycles"] if "from_release" in c for f in c["folds"]]
                       + [f for c in out["cycles"] if "from_hopf" in c for f in c["folds"]])
        cycle_folds = [f for f in cycle_folds if "w_dot_dp" in f]
        t_fold = time.perf_counter()
        if cycle_folds and fold_points > 0:
            p2 = float(np.clip(float(st.parameter_value(system, name2)), lo2, hi2))
            base = with_value(system, name2, p2)
            start = cycle_folds[0]
            if p2 != float(st.parameter_value(system, name2)):
                start = cycle_folds_mod.locate_cycle_fold(base, name, start, config=config)
            folds_curve = boundaries.fold_of_cycles_curve(
                base, name, (lo, hi), name2, (lo2, hi2), start, config=config,
                sensitivities=tuple(q for q in fold_names if q != name2),
                max_points=fold_points, log=log)
        timings["map_s"] = time.perf_counter() - t
        out["map"] = {"param2": {"name": name2, "lo": lo2, "hi": hi2},
                      "hopf_curves": curves, "trim_stability": stab,
                      "fold_of_cycles": folds_curve}
        if folds_curve is not None:
            timings["fold_curve_s"] = time.perf_counter() - t_fold
        log(f"map in ({name}, {name2}): {len(curves)} Hopf curves"
            + (f", fold-of-cycles curve of {len(folds_curve['points'])} points (its ends: "
               f"{', '.join(folds_curve['ends'])})" if folds_curve else "") + f" ({timings['map_s']:.1f} s)")
    for c in out["cycles"]:
        c["folds"] = [{k: f[k] for k in FOLD_KEYS if k in f} for f in c["folds"]]
    return out


#: Keys of a located fold of cycles that the results carry (the rest is the Newton's own).
FOLD_KEYS = ("value", "period_s", "amplitude_deg", "x0", "floquet_multipliers",
             "fold_residual", "shooting_residual", "iterations", "sensitivities")


def located_fold(system, name: str, fold: dict, others=(), *, config=None, log=print) -> dict:
    """A fold of cycles of :func:`paradyn_jax.stability.continue_cycles` located exactly
    (:func:`paradyn_jax.stability.cycle_folds.locate_cycle_fold` from its secant estimate),
    with ``sensitivities``: ``{q: d value*/d q}`` for each name of ``others`` (the implicit
    function theorem). The estimate is kept, with ``fold_residual`` None, where Newton
    fails.

    Returns:
        dict: the keys :data:`FOLD_KEYS`, and ``w_dot_dp``, ``left_null_vector``,
        ``shooting_jacobian`` and ``shooting_dp`` (what continuing the fold needs).
    """
    from ..stability import cycle_folds
    from ..stability.periodic import SHOOTING

    config = SHOOTING if config is None else config
    try:
        f = cycle_folds.locate_cycle_fold(system, name, fold, config=config)
    except ParadynError as e:
        log(f"  fold of cycles near {name} = {fold['value']:.6f}: not located exactly ({e})")
        return dict(fold, fold_residual=None, sensitivities={})
    f["sensitivities"] = cycle_folds.fold_sensitivities(system, f, others, config=config)
    log(f"  fold of cycles at {name} = {f['value']:.6f} (fold condition |g| "
        f"{f['fold_residual']:.1e})"
        + "".join(f"{', ' if i else ': '}d/d{q} {d:+.4g}"
                  for i, (q, d) in enumerate(f["sensitivities"].items())))
    return f


def release_cycles(system, name: str, lo: float, hi: float, at_value: float, *,
                   theta0_deg: float = 30.0, cycle_points: int = 60, config=None,
                   log=print) -> dict:
    """The planar cycle branch through the cycle that the ``theta0_deg`` release
    (docs/model.md section 9) settles on at ``name = at_value``, followed both ways
    (:func:`paradyn_jax.stability.continue_cycles`).

    Returns:
        ``(entry, orbit)``: the ``cycles`` entry (``from_release``: ``at_value``,
        ``theta0_deg``, ``points`` in increasing arclength through the start, ``folds``:
        the secant estimates) and the :class:`paradyn_jax.stability.PeriodicOrbit` at the
        start.
    """
    from ..stability import periodic
    from ..stability.points import with_value

    config = periodic.SHOOTING if config is None else config
    at = with_value(system, name, at_value)
    orbit = periodic.periodic_orbit(at, theta0_deg=theta0_deg, config=config)
    points, folds = [], []
    for direction in (-1, 1):
        br = periodic.continue_cycles(at, name, lo, hi, orbit, direction=direction,
                                      config=config, max_points=cycle_points)
        # Downwards reversed so that the list runs through the start in increasing order.
        points = br["points"][::-1] if direction < 0 else points + br["points"][1:]
        folds += br["folds"]
    log(f"  cycles from the {theta0_deg:g} deg release at {name} = {at_value:g} "
        f"(period {orbit.period_s:.4f} s, amplitude {orbit.amplitude_deg:.3f} deg): "
        f"{len(points)} orbits, folds near "
        + (", ".join(f"{f['value']:.6f} (amplitude {f['amplitude_deg']:.2f} deg)"
                     for f in folds) or "none"))
    return {"from_release": at_value, "theta0_deg": theta0_deg, "points": points,
            "folds": folds}, orbit


def plot(result: dict, path: str) -> None:
    """The bifurcation diagram (and the map, with ``--param2``) to ``path`` (atomic)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io import atomic_path

    has_map = "map" in result
    fig, axes = plt.subplots(1, 2 if has_map else 1, figsize=(12 if has_map else 6.5, 4.8),
                             squeeze=False)
    ax = axes[0, 0]
    name = result["param"]["name"]
    br = result["branch"]
    P = np.asarray(br["values"])
    stable = np.asarray(br["stable_longitudinal"], dtype=bool)
    crossings = [h["value"] for h in result["hopf_points"] if h["plane"] == "longitudinal"] \
        + [f["value"] for f in result["folds"]]

    def trim_joint(i):
        # Stability is lost at the Hopf point (or fold) between the two branch points.
        inside = [v for v in crossings if min(P[i], P[i + 1]) <= v <= max(P[i], P[i + 1])]
        return (inside[0] if inside else 0.5 * (P[i] + P[i + 1])), 0.0

    xs, ys, fs = _split_at_changes(P, np.zeros_like(P), stable, trim_joint)
    for flag, style, label in ((True, "-", "trim, stable in the plane"),
                               (False, "--", "trim, unstable in the plane")):
        ax.plot(xs, np.where(fs == flag, ys, np.nan), style, color="k", lw=2, label=label)
    for c in result["cycles"]:
        pts = c["points"]
        v = np.array([q["value"] for q in pts])
        a = np.array([q["amplitude_deg"] for q in pts])
        s = np.array([q["stable"] for q in pts], dtype=bool)

        def cycle_joint(i, v=v, a=a, folds=c["folds"]):
            # A cycle branch changes stability at its fold: join the two parts there.
            lo_a, hi_a = min(a[i], a[i + 1]), max(a[i], a[i + 1])
            inside = [f for f in folds if lo_a <= f["amplitude_deg"] <= hi_a]
            if inside:
                return inside[0]["value"], inside[0]["amplitude_deg"]
            return 0.5 * (v[i] + v[i + 1]), 0.5 * (a[i] + a[i + 1])

        xs, ys, fs = _split_at_changes(v, a, s, cycle_joint)
        for flag, style, label in ((True, "-", "cycle, stable"), (False, "--", "cycle, unstable")):
            ax.plot(xs, np.where(fs == flag, ys, np.nan), style, color="C0", lw=1.8,
                    label=label)
        for f in c["folds"]:
            ax.plot(f["value"], f["amplitude_deg"], "v", color="C3", ms=9)
            ax.annotate(f"fold of cycles\n{f['value']:.4f}", (f["value"], f["amplitude_deg"]),
                        textcoords="offset points", xytext=(6, 6), fontsize=8)
    for h in result["hopf_points"]:
        color = "C1" if h["plane"] == "longitudinal" else "C2"
        ax.plot(h["value"], 0.0, "s", color=color, ms=8)
        ax.annotate(f"Hopf ({h['mode']})\n{h['value']:.4f}", (h["value"], 0.0),
                    textcoords="offset points", xytext=(4, 10), fontsize=8, color=color)
    for f in result["folds"]:
        ax.plot(f["value"], 0.0, "^", color="C4", ms=8)
    handles, labels = ax.get_legend_handles_labels()
    seen = {}
    for hnd, lab in zip(handles, labels):
        seen.setdefault(lab, hnd)
    ax.legend(seen.values(), seen.keys(), fontsize=8, loc="upper left")
    ax.set_xlabel(f"{name} (added-mass ratio)" if name.startswith("mu") else name)
    ax.set_ylabel("cycle amplitude, half peak-to-peak of theta (deg)")
    ax.set_title("Bifurcation diagram of the planar motion")
    ax.set_xlim(result["param"]["lo"], result["param"]["hi"])
    ax.grid(alpha=0.3)
    if has_map:
        m = result["map"]
        ax = axes[0, 1]
        st = m["trim_stability"]
        v1, v2 = np.asarray(st["values1"]), np.asarray(st["values2"])
        lon = np.asarray(st["max_real_longitudinal"], dtype=float)
        lat = np.asarray(st["max_real_lateral"], dtype=float)
        worst = np.fmax(lon, lat)
        lim = np.nanmax(np.abs(worst)) if np.any(np.isfinite(worst)) else 1.0
        im = ax.pcolormesh(v1, v2, worst, cmap="RdBu_r", vmin=-lim, vmax=lim, shading="auto")
        fig.colorbar(im, ax=ax, label="largest Re of an oscillatory trim mode (1/s)")
        for c in m["hopf_curves"]:
            pts = np.asarray(c["points"])
            if len(pts):
                color = "C1" if c["plane"] == "longitudinal" else "C2"
                ax.plot(pts[:, 0], pts[:, 1], color=color, lw=2.2,
                        label=f"Hopf: {c['mode']}")
        fc = m.get("fold_of_cycles")
        if fc is not None and len(fc["points"]):
            pts = np.asarray(fc["points"])
            ax.plot(pts[:, 0], pts[:, 1], "o-", color="C3", lw=2, ms=4,
                    label="fold of cycles (trim and cycle coexist on the Hopf side)")
        if np.any(np.isfinite(lon)):
            ax.contour(v1, v2, lon, levels=[0.0], colors="C1", linestyles=":", linewidths=1)
        if np.any(np.isfinite(lat)):
            ax.contour(v1, v2, lat, levels=[0.0], colors="C2", linestyles=":", linewidths=1)
        for (i, j), text in _region_labels(lon, lat).items():
            ax.text(v1[i], v2[j], text, fontsize=7, ha="center", va="center",
                    bbox={"boxstyle": "round", "fc": "white", "alpha": 0.7, "lw": 0})
        n2 = m["param2"]["name"]
        ax.set_xlabel(f"{name} (added-mass ratio)" if name.startswith("mu") else name)
        ax.set_ylabel(f"{n2} (added-mass ratio)" if n2.startswith("mu") else n2)
        ax.set_title("Stability map of the trim")
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    ext = os.path.splitext(path)[1].lstrip(".").lower() or "png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=ext, dpi=120)
    plt.close(fig)


def _split_at_changes(x, y, flags, joint):
    """The line ``(x, y)`` with a joint point inserted wherever ``flags`` changes between
    ``i`` and ``i + 1`` (``joint(i) -> (xj, yj)``), once at the end of the old run and once
    at the start of the new: ``(xs, ys, fs)``, so that each style's line
    (``np.where(fs == flag, ys, nan)``) reaches the joint."""
    xs, ys, fs = [], [], []
    for i in range(len(x)):
        xs.append(x[i])
        ys.append(y[i])
        fs.append(bool(flags[i]))
        if i + 1 < len(x) and bool(flags[i + 1]) != bool(flags[i]):
            xj, yj = joint(i)
            xs += [xj, xj]
            ys += [yj, yj]
            fs += [bool(flags[i]), bool(flags[i + 1])]
    return np.array(xs, dtype=float), np.array(ys, dtype=float), np.array(fs, dtype=bool)


def _region_labels(lon, lat) -> dict:
    """One label per kind of region of the grid, at its most interior cell."""
    from collections import defaultdict

    cells = defaultdict(list)
    for j in range(lon.shape[0]):
        for i in range(lon.shape[1]):
            a, b = lon[j, i], lat[j, i]
            if not (math.isfinite(a) or math.isfinite(b)):
                continue
            key = ("pendulum unstable" if a > 0 else "pendulum stable") + "\n" + \
                  ("lateral unstable" if b > 0 else "lateral stable")
            cells[key].append((i, j))
    out = {}
    for key, pts in cells.items():
        pts = np.array(pts)
        c = pts.mean(axis=0)
        k = int(np.argmin(np.sum((pts - c) ** 2, axis=1)))
        out[tuple(pts[k])] = key
    return out


def run_bifurcation(args) -> int:
    enable_x64()
    import paradyn_jax as pj

    from ..io import write_json

    first = parse_range(args.param, "--param")
    second = parse_range(args.param2, "--param2")
    _check_out(args.json, "--json")
    _check_out(args.plot, "--plot")
    if args.grid < 2:
        raise CommandError(f"--grid: must be >= 2, got {args.grid}")
    if args.cycle_points < 2:
        raise CommandError(f"--cycle-points: must be >= 2, got {args.cycle_points}")
    if args.fold_points < 0:
        raise CommandError(f"--fold-points: must be >= 0, got {args.fold_points}")
    if args.fold_slices is not None and args.fold_slices < 0:
        raise CommandError(f"--fold-slices: must be >= 0, got {args.fold_slices}")
    config = solver_config(args)
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise CommandError("--plot: needs matplotlib (pip install 'paradyn-jax[plot]')") \
                from None
    system = pj.load_system(args.config)
    if args.release_cycle is not None:
        v = finite_float(str(args.release_cycle), "--release-cycle")
        if not first[1] <= v <= first[2]:
            raise CommandError(f"--release-cycle {v:g}: outside --param {args.param}")
        if not abs(args.theta0) < 90:
            raise CommandError(f"--theta0: must be within (-90, 90) deg, got {args.theta0:g}")
    result = bifurcation(system, *first, second=second, cycles=not args.no_cycles,
                         release_cycle=None if args.no_cycles else args.release_cycle,
                         theta0_deg=args.theta0, cycle_points=args.cycle_points,
                         grid=args.grid, fold_points=args.fold_points,
                         fold_slices=args.fold_slices, config=config)
    result["config"] = pj.to_config(system)
    if args.json:
        write_json(args.json, plain(result))
        print(f"wrote {args.json}")
    if args.plot:
        plot(result, args.plot)
        print(f"wrote {args.plot}")
    return 0
