"""The demo's report as an engineer reads it: numbers without ``-0``, the paper's Table 1 with
a per-row verdict, the stability of a trim with every mode and the sensitivities with their
units, and the sweep map with the cases that cannot be measured flagged instead of coloured.

Conventions of everything written here:

- one symbol for the damping ratio, ζ (``zeta`` where only ASCII will do); the paper's
  ``l_p`` is ``Cmq`` (docs/model.md section 5);
- added-mass ratios as docs/model.md section 3 defines them: ``mu11 = A11 / m``,
  ``mu33 = A33 / m`` (``m`` the mass of the solid bodies);
- a number that rounds to zero is written without its sign (:func:`fmt`).

Matplotlib is imported inside the plotting functions only.
"""

from __future__ import annotations

import math
import os

import numpy as np

#: The damping-ratio symbol of the report and its figures.
DAMPING = "ζ"
#: Fewest resolved cycles (docs/model.md section 9; :mod:`paradyn_jax.assessment`) for the
#: mean damping ratio and period of a case to be shown on the map. One resolved cycle is a
#: single logarithmic decrement of the swing that leaves the release: not a mean, and not
#: yet the free oscillation. Cases with fewer are hatched, their numbers left out.
MIN_CYCLES = 2
#: A case whose damping ratio or period stands above (or below) the mean of its two
#: neighbours along every grid axis (same class) by more than these, with the same sign on
#: every axis, and by at least as much as its neighbours do, is *isolated*: hatched, its
#: numbers left out (see :func:`map_flags` for why such cases exist).
ISOLATED_TOLERANCE = {"damping_ratio": 0.05, "period_s": 0.5}

#: Units of the parameters of :func:`paradyn_jax.stability.sensitivities` ("" for a ratio).
PARAMETER_UNITS = {"mu11": "", "mu33": "", "mu55": "", "mu15": "", "mu66": "", "Cmq": "",
                   "z_cp": "m", "D0": "m", "rho": "kg/m³"}
#: What each swept or differentiated parameter is, for labels.
PARAMETER_LABELS = {"mu11": "μ11 = A11 / m", "mu33": "μ33 = A33 / m",
                    "mu55": "μ55 = A55 / (m z_s²)", "mu15": "μ15 = A15 / (m z_s)",
                    "Cmq": "Cmq (the paper's l_p)", "z_cp": "z_cp, centre of pressure"}
_TEX_LABELS = {"mu11": r"$\mu_{11} = A_{11}/m$", "mu33": r"$\mu_{33} = A_{33}/m$"}


# ------------------------------------------------------------------------- numbers ----
def fmt(x, spec: str = ".3g", none: str = "-") -> str:
    """``format(x, spec)``, with ``none`` for None and non-finite numbers, and without the
    sign of a number that rounds to zero (``-0.0001`` at ``.2f`` reads ``0.00``, never
    ``-0.00``)."""
    if x is None:
        return none
    try:
        xf = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(xf):
        return none
    try:
        text = format(xf, spec)
    except ValueError:  # an integer presentation ("d") of an integer
        text = format(int(xf), spec) if xf == int(xf) else format(xf, "g")
    try:
        zero = float(text) == 0.0
    except ValueError:
        zero = False
    return text.lstrip("+-") if zero else text


def parameter_unit(name: str) -> str:
    """The unit of a sensitivity parameter (``kg`` for a body mass, ``""`` for a ratio)."""
    if name.endswith("_mass"):
        return "kg"
    return PARAMETER_UNITS.get(name, "")


# ------------------------------------------------------------------------- Table 1 ----
def class_matches(row: dict) -> bool:
    """Whether a Table 1 row's class here is the class the paper prints."""
    return row["class"] == row["paper"]["class"]


def amplitude_ranges(rows: list[dict]) -> dict:
    """The limit-cycle amplitudes (deg) here and in the paper: ``{"here": (lo, hi, cases),
    "paper": (lo, hi, cases)}`` over the rows each side classes as a limit cycle (None
    where there is none)."""
    def span(pairs):
        vals = [(c, a) for c, a in pairs if a is not None and math.isfinite(a)]
        if not vals:
            return None
        amps = [a for _, a in vals]
        return (min(amps), max(amps), [c for c, _ in vals])

    return {"here": span((r["case"], r["amplitude_deg"]) for r in rows
                         if r["class"] == "limit_cycle"),
            "paper": span((r["case"], r["paper"]["amplitude_deg"]) for r in rows
                          if r["paper"]["class"] == "limit_cycle")}


def table1_markdown(rows: list[dict]) -> list[str]:
    """Table 1 as Markdown lines: per case the class and metrics here, the paper's entry,
    whether the classes match, and the count under the table."""
    head = ("| case | canopy | model | μ11 | μ33 | Cmq | class here | ζ | period, s | "
            "amplitude, deg | final α, deg | paper | matches the paper |")
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        amp = r["amplitude_deg"] if r["class"] == "limit_cycle" else None
        lines.append(
            f"| {r['case']} | {r['canopy']} | {r['model']} | {fmt(r['mu11'], '.2f')} | "
            f"{fmt(r['mu33'], '.2f')} | {fmt(r['l_p'], '.2f')} | {r['class']} | "
            f"{fmt(r['damping_ratio'], '.3f')} | {fmt(r['period_s'], '.2f')} | "
            f"{fmt(amp, '.1f')} | {fmt(r['final_alpha_deg'], '.1f')} | "
            f"{r['paper']['class']}: {r['paper']['text']} | "
            f"{'yes' if class_matches(r) else 'no'} |")
    agree = sum(class_matches(r) for r in rows)
    lines += ["", (f"**{agree} of {len(rows)} classes match the paper.** ζ: mean damping "
              "ratio over the resolved cycles; period: their mean; amplitude: half the "
              "peak-to-peak swing of θ over the last cycle of a limit cycle; final α: the "
              "angle of attack at the end of the record (a glide settles near the zero of "
              "C_N). Cmq is the paper's l_p.")]
    return lines


def amplitude_explanation(rows: list[dict]) -> list[str]:
    """Why the limit-cycle amplitudes here differ from the paper's (Markdown lines)."""
    spans = amplitude_ranges(rows)
    here, paper = spans["here"], spans["paper"]
    if here is None or paper is None:
        return []
    cases = lambda c: ", ".join(str(k) for k in c)
    return [
        (f"**Limit-cycle amplitudes: {fmt(here[0], '.1f')}-{fmt(here[1], '.1f')} deg here "
        f"(cases {cases(here[2])}) against {fmt(paper[0], '.0f')}-{fmt(paper[1], '.0f')} deg "
        f"in the paper (cases {cases(paper[2])}).** Where the difference comes from:"),
        "",
        ("- *Aerodynamics.* The presets are representative tables, not Eaton's data "
        "(docs/model.md section 6). The flat circular C_N is negative (destabilising) only "
        "below its zero at 15 deg; the cycle straddles the vertical, driven inside that "
        "band and held by the restoring C_N outside it, so its size is of the order of the "
        "zero of C_N (15 deg in the preset, moved by the steady Munk moment). The paper's "
        "cycles come from its own C_N curve, which is not published."),
        ("- *Definition.* Here the amplitude is half the peak-to-peak swing of θ "
        "(docs/model.md section 9); the paper's footnote b says only \"amplitude in limit "
        "cycle\" and its procedure is in its Ref. 4. Read as peak-to-peak, the values "
        f"here would be {fmt(2 * here[0], '.0f')}-{fmt(2 * here[1], '.0f')} deg: the "
        "definition accounts for at most a factor of 2."),
        ("- *Release.* Both start from a planar 30 deg release at rest (docs/model.md "
        "section 9). Here the swing decays from 30 deg onto the cycle; the paper's cycles "
        f"({fmt(paper[0], '.0f')}-{fmt(paper[1], '.0f')} deg) exceed the release, so they "
        "grow out of it: a drive the representative C_N does not have."),
        ("- *Misprints.* The errata of docs/model.md concern Eqs. (1)-(4) and (10) and the "
        "Tory-Ayres paragraph, not Table 1; its values are used as printed "
        "(`paradyn_jax/data/table1.json`)."),
        "",
        ("The paper's trends (section 2) are the comparison the presets support; the "
        "numbers are not expected to match."),
    ]


def plot_table1_figures(rows: list[dict], trajectories: dict, directory: str,
                        theta0_deg: float) -> list[str]:
    """θ(t) of every Table 1 case (``directory/caseNN.png``) and an overview
    (``directory/table1.png``); ``trajectories`` maps a case number to ``(t s, θ deg)``.
    Returns the paths written."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import atomic_path

    os.makedirs(directory, exist_ok=True)

    def ours(r):
        text = f"{r['class']}, ζ {fmt(r['damping_ratio'], '.3f')}, T {fmt(r['period_s'], '.2f')} s"
        if r["class"] == "limit_cycle":
            text += f", amplitude {fmt(r['amplitude_deg'], '.1f')}°"
        return text

    written = []
    for r in rows:
        ts, th = trajectories[r["case"]]
        fig, ax = plt.subplots(figsize=(8, 3.8), layout="constrained")
        ax.plot(ts, th, lw=1.0)
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("θ [deg]")
        ax.set_title(f"case {r['case']}: {r['canopy']}, {r['model']}, μ11 {r['mu11']:g}, "
                     f"μ33 {r['mu33']:g}, Cmq {fmt(r['l_p'], 'g')}\nhere: {ours(r)}\n"
                     f"paper: {r['paper']['text']} "
                     f"(class {'matches' if class_matches(r) else 'differs'})", fontsize=8)
        ax.grid(True, lw=0.3)
        path = os.path.join(directory, f"case{r['case']:02d}.png")
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=110, format="png")
        plt.close(fig)
        written.append(path)
    fig, axes = plt.subplots(4, 3, figsize=(13, 11.5), sharex=True, layout="constrained")
    for ax, r in zip(axes.flat, rows):
        ts, th = trajectories[r["case"]]
        ax.plot(ts, th, lw=0.8, color="C0" if class_matches(r) else "C3")
        ax.axhline(0.0, color="0.6", lw=0.5)
        ax.set_title(f"{r['case']}: {r['canopy']} {r['model']} "
                     f"(μ11 {r['mu11']:g}, μ33 {r['mu33']:g}, Cmq {fmt(r['l_p'], 'g')})\n"
                     f"here {r['class']} | paper {r['paper']['class']}", fontsize=8)
        ax.grid(True, lw=0.3)
    ncols = axes.shape[1]
    for k, ax in enumerate(axes.flat):
        if k >= len(rows):
            ax.axis("off")
        elif k + ncols >= len(rows):  # the lowest axes of each column carry the time axis
            ax.xaxis.set_tick_params(labelbottom=True)
            ax.set_xlabel("t [s]")
    for ax in axes[:, 0]:
        ax.set_ylabel("θ [deg]")
    agree = sum(class_matches(r) for r in rows)
    fig.suptitle(f"Table 1 cases: θ(t) from a {theta0_deg:g}° release; {agree} of "
                 f"{len(rows)} classes as printed (red: differs)", fontsize=10)
    path = os.path.join(directory, "table1.png")
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    written.append(path)
    return written


# ----------------------------------------------------------------------- stability ----
def trim_markdown(trim: dict) -> list[str]:
    """The trim of a ``paradyn stability`` report as Markdown lines."""
    if trim["kind"] == "vertical_descent":
        return [(f"**Trim:** vertical descent at {fmt(trim['speed'], '.3f')} m/s "
                f"(residual {fmt(trim['residual'], '.1e')}).")]
    text = (f"**Trim:** steady glide at angle of attack α {fmt(trim['alpha_deg'], '.2f')} deg, "
            f"speed {fmt(trim['speed'], '.3f')} m/s, pitch θ {fmt(trim['theta_deg'], '.2f')} "
            f"deg, flight path {fmt(trim['glide_angle_deg'], '.2f')} deg from the vertical")
    if trim.get("cn_zero_deg") is not None:
        text += (f"; C_N is zero at {fmt(trim['cn_zero_deg'], '.2f')} deg and the steady Munk "
                 f"moment (A33 - A11) u w moves the trim by "
                 f"{fmt(trim['alpha_shift_deg'], '+.2f')} deg")
    text += (f" ({'converged' if trim.get('converged') else 'NOT converged'}, residual "
             f"{fmt(trim['residual'], '.1e')}).")
    return [text]


def modes_markdown(modes: list[dict]) -> list[str]:
    """Every small-disturbance mode (:func:`paradyn_jax.stability.modes`) as a Markdown
    table: eigenvalue, stability, ζ, period, time to half (or double) amplitude, dominant
    states."""
    lines = [("| mode | plane | eigenvalue λ, 1/s | stable | ζ | period, s | "
             "time to half (double), s | dominant states |"), "|---" * 8 + "|"]
    for m in modes:
        re, im = m["eigenvalue"]
        eig = fmt(re, "+.4f") + (f" ± {fmt(abs(im), '.4f')}j" if im else "")
        stable = {True: "yes", False: "**no**", None: "neutral"}[m["stable"]]
        t_half = m["time_to_half_s"]
        half = "-" if t_half is None else (fmt(t_half, ".3g") if m["stable"]
                                           else f"({fmt(t_half, '.3g')})")
        lines.append(f"| {m['name']} | {m['plane']} | {eig} | {stable} | "
                     f"{fmt(m['damping_ratio'], '.3f')} | {fmt(m['period_s'], '.2f')} | "
                     f"{half} | {' '.join(m['dominant'])} |")
    return lines


def unstable_modes(modes: list[dict]) -> list[dict]:
    """The modes with a positive real part."""
    return [m for m in modes if m["stable"] is False]


def sensitivities_markdown(sens: dict) -> list[str]:
    """The exact derivatives of the pendulum mode (the ``parameters`` of
    :func:`paradyn_jax.stability.sensitivities`) as a Markdown table with units."""
    lines = [("| parameter | value | unit | ∂ζ/∂p, 1/unit | ∂T/∂p, s/unit | "
             "(p/ζ) ∂ζ/∂p | (p/T) ∂T/∂p |"), "|---" * 7 + "|"]
    for name, d in sens.items():
        unit = parameter_unit(name)
        label = PARAMETER_LABELS.get(name, name)
        lines.append(f"| {label} | {fmt(d['value'], '.4g')} | {unit or 'dimensionless'} | "
                     f"{fmt(d['dzeta'], '.4g')} | {fmt(d['dT'], '.4g')} | "
                     f"{fmt(d['normalised_dzeta'], '.3g')} | "
                     f"{fmt(d['normalised_dT'], '.3g')} |")
    lines += ["", ("The two last columns are *normalised* (logarithmic) sensitivities, "
              "(p/ζ) ∂ζ/∂p = ∂ ln ζ / ∂ ln p: the per-cent change of ζ (or T) for a 1 % "
              "change of the parameter, dimensionless, so parameters of different units "
              "compare. They are 0 where the parameter is 0 at the baseline (μ15, z_cp) "
              "though the derivative itself is not: read the derivative columns there. "
              "Derivatives by forward-mode autodiff through the trim, the Jacobian and the "
              "eigenvalue.")]
    return lines


def stability_markdown(report: dict) -> list[str]:
    """Trim, every mode and the sensitivities of a ``paradyn stability`` report."""
    pend = report["pendulum"]
    lines = trim_markdown(report["trim"]) + [""]
    lines.append(f"**Pendulum mode** (longitudinal, moves θ, q and u together): "
                 f"ζ {fmt(pend['damping_ratio'], '.3f')}, period "
                 f"{fmt(pend['period_s'], '.2f')} s.")
    bad = unstable_modes(report["modes"])
    if bad:
        names = "; ".join(f"{m['name']} ({m['plane']}), λ = {fmt(m['eigenvalue'][0], '+.3f')}"
                          + (f" ± {fmt(abs(m['eigenvalue'][1]), '.3f')}j"
                             if m["eigenvalue"][1] else "") for m in bad)
        lines.append(f"**Unstable:** {names}. A planar Table 1 run (release in pitch "
                     "only) cannot excite a lateral mode; a spatial disturbance grows along "
                     "it.")
    lines += ["", ("Every small-disturbance mode about the trim (states u v w p q r φ θ ψ; "
              "position is neutral and left out; eigenvector components compared with "
              "velocities divided by the speed and rates by |λ|):"), ""]
    lines += modes_markdown(report["modes"])
    sens = report.get("sensitivities") or {}
    if sens:
        lines += ["", "Exact sensitivities of the pendulum mode:", ""]
        lines += sensitivities_markdown(sens)
    return lines


# ---------------------------------------------------------------------- sweep map ----
def map_flags(res: dict, shape: tuple[int, int] | None = None) -> dict:
    """Cases of a sweep whose mean damping ratio and period are not shown on the map.

    - ``few_cycles``: a damping ratio exists but the tracker resolved fewer than
      :data:`MIN_CYCLES` cycles.
    - ``isolated`` (regular grids of ``shape`` only): along each grid axis where both
      neighbours have the same class and finite values, the damping ratio or the period
      departs from their mean by more than :data:`ISOLATED_TOLERANCE`, with the same sign on
      every such axis (at least one), and by at least as much as any of its axis neighbours
      of the same class: a spike, not a slope. On the flat circular canopy
      these are releases that pass close to the unstable vertical descent on their way into
      one of the two mirror-image glides: the side of the final glide flips across lines of
      the map, one half-swing lingers near the vertical (longer the closer the pass), and a
      pair of turning points of theta appears or vanishes, so the few resolved cycles are
      not the same cycles as in the neighbours. The motion itself changes there, not the
      measurement.

    Returns ``{"few_cycles": bool (N,), "isolated": bool (N,), "shown": bool (N,)}``
    (``shown``: the damping ratio is finite and neither flag is set).
    """
    z = np.asarray(res["damping_ratio"], dtype=float)
    cycles = np.asarray(res["cycles"])
    cls = np.asarray(res["class"]).astype(str)
    done = np.asarray(res.get("done", np.ones(z.shape, bool)), bool)
    few = done & np.isfinite(z) & (cycles < MIN_CYCLES)
    isolated = np.zeros(z.shape, bool)
    if shape is not None and len(shape) == 2 and int(np.prod(shape)) == z.size:
        for key, tol in ISOLATED_TOLERANCE.items():
            isolated |= _spikes(np.asarray(res[key], dtype=float), cls, done & ~few,
                                tuple(shape), tol)
    shown = np.isfinite(z) & ~few & ~isolated
    return {"few_cycles": few, "isolated": isolated, "shown": shown}


def _spikes(values, cls, usable, shape, tol) -> np.ndarray:
    """bool (N,): the spikes of a field on a regular grid.

    A case's *departure* is the smallest, over the grid axes where both its neighbours have
    its class and finite values, of ``|v - mean(neighbours)|``, and 0 unless the sign is the
    same on every such axis. A spike departs by more than ``tol`` and by at least as much as
    each of its axis neighbours (so the neighbours of a spike, which depart by half as much
    the other way, are not spikes themselves); on a smooth slope the departure is ~0."""
    V = np.where(usable, values, np.nan).reshape(shape)
    C = cls.reshape(shape)
    n0, n1 = shape
    score = np.zeros(shape)
    for i in range(n0):
        for j in range(n1):
            if not np.isfinite(V[i, j]):
                continue
            devs = []
            for p, q in (((i - 1, j), (i + 1, j)), ((i, j - 1), (i, j + 1))):
                if min(p + q) < 0 or max(p[0], q[0]) >= n0 or max(p[1], q[1]) >= n1:
                    continue
                if C[p] != C[i, j] or C[q] != C[i, j] or not np.isfinite(V[p] + V[q]):
                    continue
                devs.append(V[i, j] - 0.5 * (V[p] + V[q]))
            if devs and len({bool(d > 0) for d in devs}) == 1:
                score[i, j] = min(abs(d) for d in devs)
    out = score > tol
    for i, j in zip(*np.nonzero(out)):
        for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)):
            if 0 <= a < n0 and 0 <= b < n1 and C[a, b] == C[i, j] and score[a, b] > score[i, j]:
                out[i, j] = False
    return out.reshape(-1)


def axis_label(name: str) -> str:
    """The label of a swept value on a figure (added-mass ratios spelled out)."""
    return _TEX_LABELS.get(name, name)


def plot_sweep_map(res: dict, xname: str, yname: str, shape: tuple[int, int], classes,
                   flags: dict, cmq: float, title: str = ""):
    """Four panels over a regular grid: mean damping ratio ζ, period, limit-cycle amplitude
    and class; the cases of :func:`map_flags` grey and hatched (``//`` too few cycles,
    ``xx`` isolated) in the ζ and period panels. ``res[xname]`` varies along the first axis
    of ``shape``. Returns the figure."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch, Rectangle

    X = np.asarray(res[xname], float).reshape(shape)
    Y = np.asarray(res[yname], float).reshape(shape)
    done = np.asarray(res.get("done", np.ones(X.size, bool)), bool)
    cls_idx = np.array([classes.index(c) if c in classes else -1
                        for c in np.asarray(res["class"]).astype(str)], float)
    cls_idx[~done] = np.nan
    dx = (X[1, 0] - X[0, 0]) if shape[0] > 1 else 1.0
    dy = (Y[0, 1] - Y[0, 0]) if shape[1] > 1 else 1.0
    hidden = ~flags["shown"]
    panels = [("damping_ratio", f"mean damping ratio {DAMPING}", "viridis", True),
              ("period_s", "mean period [s]", "magma", True),
              ("amplitude_deg", "limit-cycle amplitude [deg]", "cividis", False),
              ("class", "class", None, False)]
    fig, axs = plt.subplots(2, 2, figsize=(11.5, 9), layout="constrained")
    for ax, (key, label, cmap, masked) in zip(axs.flat, panels):
        if key == "class":
            z = cls_idx
            kw = {"cmap": ListedColormap(["tab:green", "tab:blue", "tab:orange",
                                           "tab:purple", "tab:red"]),
                      "norm": BoundaryNorm(np.arange(-0.5, 5.5), 5)}
        else:
            z = np.where(done, np.asarray(res[key], float), np.nan)
            if masked:
                z = np.where(hidden, np.nan, z)
            if key == "amplitude_deg":
                z = np.where(np.asarray(res["class"]).astype(str) == "limit_cycle", z, np.nan)
            kw = {"cmap": matplotlib.colormaps[cmap].with_extremes(bad="0.85")}
        im = ax.pcolormesh(X, Y, z.reshape(shape), shading="nearest", **kw)
        cb = fig.colorbar(im, ax=ax)
        if key == "class":
            cb.set_ticks(range(len(classes)))
            cb.set_ticklabels(list(classes))
        if masked:
            for flag, hatch in (("few_cycles", "//"), ("isolated", "xx")):
                for k in np.flatnonzero(flags[flag]):
                    i, j = np.unravel_index(k, shape)
                    cell = Rectangle((X[i, j] - dx / 2, Y[i, j] - dy / 2), dx, dy,
                                     fill=False, hatch=hatch, lw=0, edgecolor="k")
                    if hasattr(cell, "set_hatch_linewidth"):
                        cell.set_hatch_linewidth(1.2)
                    ax.add_patch(cell)
        ax.set_xlabel(axis_label(xname))
        ax.set_ylabel(axis_label(yname))
        ax.set_title(label, fontsize=10)
    handles = [Patch(facecolor="0.85", hatch="//", edgecolor="0.3",
                     label=f"fewer than {MIN_CYCLES} resolved cycles"),
               Patch(facecolor="0.85", hatch="xx", edgecolor="0.3",
                     label="isolated (release captured by the other glide)"),
               Patch(facecolor="0.85", edgecolor="0.3",
                     label="not defined (no resolved cycle; amplitude: not a limit cycle)")]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=8,
               frameon=False)
    fig.suptitle(f"{title}: added-mass ratios swept, Cmq = {fmt(cmq, 'g')} (the paper's "
                 f"l_p), 30° planar release", fontsize=11)
    return fig


def trend_checks(res: dict, shape, baseline: dict, shown=None) -> list[dict]:
    """The paper's four statements (damping rises with A11 and falls with A33, and so does
    the period), checked on the slices of a (mu11, mu33) grid sweep through ``baseline``.

    Args:
        res: the sweep's outputs (``mu11``, ``mu33``, ``damping_ratio``, ``period_s``; (N,)
            each, the grid in C order with mu11 the slow axis).
        shape: the grid's shape ``(n_mu11, n_mu33)``.
        baseline: the values the slices pass through, ``{"mu11": ..., "mu33": ...}``.
        shown: bool (N,), the cases to use (default all; e.g. :func:`map_flags`'s
            ``"shown"``).

    Returns:
        One dict per statement: ``statement``, ``slope`` (least-squares slope of the metric
        along the slice, over the cases where it is finite; per unit ratio), ``pass`` and
        ``cases``.
    """
    mu11 = res["mu11"].reshape(shape)
    mu33 = res["mu33"].reshape(shape)
    i = int(np.argmin(np.abs(mu11[:, 0] - baseline["mu11"])))
    j = int(np.argmin(np.abs(mu33[0, :] - baseline["mu33"])))
    shown = np.ones(mu11.size, bool) if shown is None else np.asarray(shown, bool)
    checks = []
    for metric, label in (("damping_ratio", "damping"), ("period_s", "period")):
        z = np.where(shown, res[metric], np.nan).reshape(shape)
        for axis, along, vals, want in (("mu11", z[:, j], mu11[:, j], +1),
                                        ("mu33", z[i, :], mu33[i, :], -1)):
            ok = np.isfinite(along)
            slope = float(np.polyfit(vals[ok], along[ok], 1)[0]) if ok.sum() >= 2 else np.nan
            word = "increases" if want > 0 else "decreases"
            checks.append({"statement": f"{label} {word} with {axis.replace('mu', 'A')}",
                           "slope": slope, "pass": bool(np.sign(slope) == want),
                           "cases": int(ok.sum())})
    return checks


# -------------------------------------------------------------------- bifurcation ----
def cycle_folds(result: dict) -> list[dict]:
    """The folds of cycles of a :func:`paradyn_jax.cli.bifurcation.bifurcation` result, in
    increasing parameter value.

    Args:
        result: its ``cycles`` list (each branch with ``folds`` and ``from_release`` or
            ``from_hopf``) is read.

    Returns:
        list of dicts: ``value`` (the parameter at the fold), ``amplitude_deg`` (half the
        peak-to-peak of θ, deg), ``period_s`` (s) and ``branch`` (``"release"``: the
        branch the release settles on, whose fold is the edge of the coexistence of a
        stable trim and a stable cycle; ``"hopf"``: a branch born at a Hopf point).
    """
    out = []
    for c in result.get("cycles", []):
        branch = "release" if "from_release" in c else "hopf"
        for f in c.get("folds", []):
            out.append({"value": float(f["value"]), "amplitude_deg": float(f["amplitude_deg"]),
                        "period_s": float(f["period_s"]), "branch": branch})
    return sorted(out, key=lambda f: f["value"])


def coexistence(hopf_points: list[dict], folds: list[dict]) -> tuple[float, float] | None:
    """The range of the parameter in which a stable trim and a stable planar cycle coexist:
    from the fold of the release's cycles up to the longitudinal Hopf point above it whose
    trim is unstable above (a subcritical pendulum Hopf point), or None.

    Args:
        hopf_points: with ``value``, ``plane`` and ``unstable_side``.
        folds: :func:`cycle_folds`.

    Returns:
        ``(fold value, Hopf value)`` or None.
    """
    release = [f["value"] for f in folds if f["branch"] == "release"]
    for h in sorted(hopf_points, key=lambda h: h["value"]):
        if h["plane"] != "longitudinal" or h["unstable_side"] != "above":
            continue
        below = [v for v in release if v < h["value"]]
        if below:
            return min(below), float(h["value"])
    return None


def cycle_folds_markdown(folds: list[dict], name: str) -> list[str]:
    """The folds of cycles as a Markdown table (value, amplitude, period, branch).

    Args:
        folds: :func:`cycle_folds`.
        name: the parameter's name (a label of :data:`PARAMETER_LABELS` where it has one).
    """
    label = name.replace("mu", "μ") if name.startswith("mu") else name
    lines = [f"| fold of cycles, {label} | amplitude, deg | period, s | branch |",
             "|---" * 4 + "|"]
    for f in folds:
        lines.append(f"| {fmt(f['value'], '.4f')} | {fmt(f['amplitude_deg'], '.2f')} | "
                     f"{fmt(f['period_s'], '.2f')} | "
                     + ("the release's cycle" if f["branch"] == "release"
                        else "born at a Hopf point") + " |")
    return lines
