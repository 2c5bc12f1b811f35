"""Identification of added-mass ratios (and other physical parameters) from drop tests.

:func:`identify` minimises the weighted least-squares cost of :mod:`fit.residuals`,

    chi2(theta, eta_1..eta_K) = sum_k sum_s sum_j [ (y_ksj - yhat_ksj) / sigma_ks ]^2,

over the shared physical parameters ``theta`` (e.g. ``mu11``, ``mu33``, ``Cmq``, the table
scales ``CN_scale``, ``CT_scale``) and the per-drop nuisance parameters ``eta_k`` (initial
state where the file has none, the ``gyro`` and ``accel`` biases, optionally a steady wind and
the inertial unit's time offset; :mod:`fit.parameters`).

Why not one least-squares fit over the whole record: the motion is oscillatory, so the
simulation error of a long record is a strongly multi-modal function of the parameters that
set the period and the damping. A fit over 40 s from ``mu11 = 0.2, mu33 = 0.4`` can stop in a
wrong minimum with ``chi2/n ~ 300`` where a fit of the first 10 s finds the truth; and even
over 5 s, ``mu11`` and ``mu33`` are so correlated that a local method started far away
(``mu11 = 0.05, mu33 = 0.9``) can slide down the valley to ``mu11 -> 0``. The fitter therefore

0. where the data cannot tell a drop's initial yaw (no attitude signal, little horizontal
   acceleration at release), scores the first horizon from ``yaw_starts`` yaw values and
   starts each such drop from its best; then (``nuisance_first``) fits the nuisance
   parameters alone over the first horizon, the physical ones held at the guess, and starts
   every drop from the result (where a drop's wind is fitted or its attitude aligned from
   the inertial unit). Without it, a drop measured by an inertial unit and a GPS
   starts from a wind taken as the mean GPS drift, which a gliding canopy makes 1-2 m/s
   wrong; the release's air velocity inherits the error (some 13 degrees of angle of
   attack), every scan point then fits worse than the misfit any added mass explains, and
   the first stage slides to ``mu33 -> 0`` (4 of the first 9 calm drops of
   ``benchmarks/bench_coverage.py``, each with a cost 100 times the one a fit from the truth
   reaches);
1. **scans** the cost over the first horizon ``T_1`` (default 5 s) on a grid of the free
   parameters over a search box (:data:`fit.options.SEARCH_BOX`; 25 points for two
   parameters), the nuisance parameters at their estimates from the first samples;
2. runs the **first stage from the best few scan points** (multi-start, default 2) and keeps
   the best;
3. **extends the horizon** in stages, ``T_1, 2 T_1, 4 T_1, ...`` up to the whole record, each
   warm-started from the last, so that the phase error over the horizon stays small while the
   estimate sharpens (horizon continuation); where the longer horizon fits much worse at the
   current estimate (an unstable mode grown out of phase), the midpoint is inserted first;
4. **polishes** on the whole record with Levenberg-Marquardt, whose Gauss-Newton matrix gives
   the covariance; if the reduced chi2 is still poor, steps 3-4 are repeated from the other
   first-stage results and the best fit is kept.

Each stage before the last runs Levenberg-Marquardt to ``stage_tol`` (with
``method="lbfgs"``, L-BFGS first; :mod:`fit.optimizers`); the statistics at the optimum are
those of :mod:`fit.statistics`.
The settings are one :class:`fit.FitOptions`.
"""

from __future__ import annotations

import math
import time as _time
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from .errors import FitError
from .optimizers import LBFGS, Objective, levenberg_marquardt
from .options import SEARCH_BOX, FitOptions, fold_legacy
from .parameters import ATT, WIND
from .prepare import restart_values
from .problem import Problem
from .progress import FitProgress
from .result import FitResult
from .statistics import drop_fits, parameter_statistics, poorly_determined_warning


def _scan_points(problem: Problem, search: Mapping | None, per_dim: int | None) -> list[dict]:
    """Points of the physical parameters to score on the first horizon: a grid of
    ``per_dim`` values per parameter (default 5 for one or two parameters, 3 for three),
    log-spaced for ratios; four or more parameters: 27 points of a fixed quasi-random
    (Halton) sequence over the box."""
    box = dict(SEARCH_BOX)
    box.update(search or {})
    axes = []
    for spec in problem.specs:
        g = problem.guess[spec.name]
        if spec.kind == "mu15":
            axes.append(("lin", g, g))
            continue
        if spec.name in box:
            lo, hi = (float(v) for v in box[spec.name])
        elif spec.kind == "log":
            lo, hi = g / 3.0, g * 3.0
        else:
            w = max(abs(g), 0.1)
            lo, hi = g - w, g + w
        axes.append(("log" if spec.kind == "log" and lo > 0 else "lin", lo, hi))

    def value(axis, u):
        kind, lo, hi = axis
        if lo == hi:
            return lo
        return math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo))) if kind == "log" \
            else lo + u * (hi - lo)

    P = len(axes)
    if P <= 3:
        n = per_dim or (5 if P <= 2 else 3)
        us = np.linspace(0.0, 1.0, n)
        grid = np.stack(np.meshgrid(*([us] * P), indexing="ij"), -1).reshape(-1, P)
    else:
        primes = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47]
        grid = np.array([[_halton(i + 1, primes[j % len(primes)]) for j in range(P)]
                         for i in range(27)])
    return [{s.name: value(a, u) for s, a, u in zip(problem.specs, axes, row)}
            for row in grid]


def _halton(i: int, base: int) -> float:
    f, r = 1.0, 0.0
    while i > 0:
        f /= base
        r += f * (i % base)
        i //= base
    return r


def _stage(problem: Problem, obj: Objective, lbfgs: LBFGS | None, x: np.ndarray,
           index: int, horizons: Sequence[float], options: FitOptions,
           progress: FitProgress) -> tuple[np.ndarray, dict, bool]:
    """One stage of the continuation: on a horizon before the last, L-BFGS (when ``lbfgs``
    is given) then Levenberg-Marquardt to ``stage_tol``; on the whole record,
    Levenberg-Marquardt to ``tol``. Returns ``(x, record, converged)``."""
    h = horizons[index]
    last = index == len(horizons) - 1
    full = problem.duration
    obj.horizon = None if last else float(h)
    label = f"stage {index + 1}/{len(horizons)} [{min(h, full):.3g} s]"
    t0 = _time.perf_counter()
    n_eval0 = obj.evaluations
    use_lbfgs = lbfgs is not None and not last and options.lbfgs_iterations > 0
    progress.start(label, options.lm_iterations if last else options.stage_lm_iterations
                   + (options.lbfgs_iterations if use_lbfgs else 0))
    it_lbfgs = it_lm = 0
    conv = False
    if use_lbfgs:
        x, it_lbfgs = lbfgs.run(x, max_iter=options.lbfgs_iterations, ftol=options.stage_tol,
                                progress=progress, stage=label)
    if last:
        x, it_lm, conv = levenberg_marquardt(obj, x, max_iter=options.lm_iterations,
                                             tol=options.tol, progress=progress, stage=label)
    elif options.stage_lm_iterations > 0:
        x, it_lm, _ = levenberg_marquardt(obj, x, max_iter=options.stage_lm_iterations,
                                          tol=options.stage_tol, progress=progress,
                                          stage=label)
    progress.close()
    out = obj(x)
    record = {"horizon_s": float(min(h, full)), "lbfgs_iterations": int(it_lbfgs),
              "lm_iterations": int(it_lm), "evaluations": obj.evaluations - n_eval0,
              "chi2": float(out["chi2"]),
              "chi2_per_n": float(out["chi2"]) / float(out["n_active"]),
              "parameters": problem.physical(x), "seconds": _time.perf_counter() - t0}
    return x, record, conv


def default_horizons(duration: float, first: float = 5.0, growth: float = 2.0) -> list[float]:
    """``first, first*growth, first*growth^2, ...`` (s) below ``duration``, then ``duration``."""
    if not (first > 0 and growth > 1):
        raise FitError("horizons: first must be > 0 and growth > 1")
    out, h = [], first
    while h < duration * 0.999:
        out.append(h)
        h *= growth
    out.append(duration)
    return out


def identify(drops: Iterable, free: Sequence[str] | str = ("mu11", "mu33"), *,
             options: FitOptions | None = None, guess: Mapping[str, float] | None = None,
             signals: Iterable[str] | None = None, sigma: Mapping[str, Any] | None = None,
             labels: Sequence[str] | None = None,
             progress: bool | Callable[[dict], None] = False, **legacy) -> FitResult:
    """Identify shared physical parameters from one or more drop tests.

    The procedure (see the module docstring; the statistics are :mod:`fit.statistics`'s):

    0. **start**: the yaw multi-start of drops whose data cannot tell the yaw, then
       (``nuisance_first``) Levenberg-Marquardt over the nuisance parameters alone on the
       first horizon, the physical ones at the guess;
    1. **scan**: the cost over the first horizon ``T_1`` at the first guess and at a grid of
       the free parameters over a search box (:data:`fit.options.SEARCH_BOX`), nuisance
       parameters at their start estimates;
    2. **first stage, multi-start**: from the ``starts`` best scan points,
       Levenberg-Marquardt (``method="lbfgs"``: L-BFGS first) over ``T_1``; the best result
       goes on;
    3. **continuation**: horizons ``T_1 growth^k`` up to the whole record, each stage
       warm-started from the last;
    4. **polish**: Levenberg-Marquardt on the whole record to ``tol``, whose Gauss-Newton
       matrix gives the covariance.

    If the final reduced chi2 exceeds ``restart_chi2``, steps 3-4 are repeated from the other
    first-stage results and the best fit is kept.

    Args:
        drops: :class:`fit.droptest.DropTest` objects or paths of drop-test files.
        free: the physical parameters to fit (``paradyn_jax.replace`` names; default
            ``mu11, mu33``), a list or a comma-separated string. They are shared by all drops.
        options: the :class:`fit.FitOptions` (default ``FitOptions()``: the settings named
            in the steps above, the nuisance set, the simulations'
            :class:`paradyn_jax.SolverConfig`).
        guess: name -> first guess (default: the first drop's configuration, its nominal).
        signals: restrict the fit to these signals (default: every known signal measured).
        sigma: name -> 1-sigma noise, overriding the files' (default when a file has none:
            :data:`fit.signals.DEFAULT_SIGMA`).
        labels: names of the drops in reports (default: file names or ``drop<k>``).
        progress: True for a progress display on stderr
            (:class:`paradyn_jax.progress.ProgressBar`), or a callback receiving
            ``{"stage", "method", "iteration", "chi2_per_n", "params"}`` at every iteration.
        **legacy: the keywords of the first release (``wind``, ``method``, ``starts``, ...,
            and ``rtol``, ``atol``, ``solver``, ``max_steps``), folded into ``options``
            (:func:`fit.options.fold_legacy`); all but ``rtol`` and ``atol`` warn.

    Returns:
        :class:`fit.FitResult`.

    Raises:
        FitError: an unknown free name, a bad guess, sigma or option; no drop.
        fit.droptest.DropTestError: a drop file that cannot be read.
    """
    t_start = _time.perf_counter()
    options = fold_legacy(options, legacy, "identify")
    if isinstance(free, str):
        free = [f.strip() for f in free.split(",") if f.strip()]
    if options.process_noise:       # turbulence: the filter-error method, fit.filter_error
        from .filter_error import identify_filter_error
        return identify_filter_error(drops, free, options=options, guess=guess,
                                     signals=signals, sigma=sigma, labels=labels,
                                     progress=progress)
    problem = Problem(list(drops), free, guess=guess, signals=signals, sigma=sigma,
                      wind=options.wind, refine_initial=options.refine_initial,
                      gyro_bias=options.gyro_bias, accel_bias=options.accel_bias,
                      time_offset=options.time_offset, config=options.solver_config,
                      labels=labels)
    if options.horizons is None:
        horizons = default_horizons(problem.duration, options.first_horizon, options.growth)
    else:
        horizons = sorted(h for h in options.horizons if h < problem.duration * 0.999)
        horizons.append(problem.duration)
    obj = Objective(problem)
    prog = FitProgress(progress)
    lbfgs = LBFGS(obj, problem.n_x) if options.method == "lbfgs" else None

    # 0. The yaw of drops whose data cannot tell it; 1. scan the first horizon.
    yaw_seconds = _choose_yaw(problem, horizons, options, prog)
    nuisance_seconds = (_fit_nuisance(problem, obj, horizons, options, prog)
                        if options.nuisance_first else None)
    candidates, compile_seconds = _scan(problem, obj, horizons, options, prog)
    compile_seconds = yaw_seconds or nuisance_seconds or compile_seconds

    # 2. First stage from the best few.
    firsts = []
    for chi2, point, xp in candidates[:options.starts]:
        x1, rec, conv1 = _stage(problem, obj, lbfgs, xp, 0, horizons, options, prog)
        firsts.append((rec["chi2"], x1, rec, conv1, point))
    firsts.sort(key=lambda f: f[0])

    # 3-4. Continuation and polish, from the best first stage (others on a poor fit).
    best = None
    tried = []
    for chi2_1, x1, rec1, conv1, point in firsts:
        x, stages, conv = _continuation(problem, obj, lbfgs, x1, rec1, conv1, horizons,
                                        options, prog)
        obj.horizon = None
        out = obj(x)
        st = parameter_statistics(problem, x, out)
        tried.append({"start": point, "reduced_chi2": st["s2"]})
        if best is None or st["chi2"] < best[4]["chi2"]:
            best = (x, stages, conv, out, st)
        if best[4]["s2"] <= options.restart_chi2:
            break
    x, stages, conv, out, st = best
    ok_all = bool(np.all(out["ok"]))
    values = st["values"]
    names = problem.names
    fits = drop_fits(problem, x, out, st)
    warnings, model_error = _warnings(problem, st, conv, ok_all, options, fits)
    return FitResult(
        names=list(names), values={k: values[k] for k in names},
        std={k: float(s) for k, s in zip(names, st["std"])}, covariance=st["cov"],
        correlation=st["corr"], guess=dict(problem.guess), cost=st["chi2"], n=st["n"],
        n_parameters=problem.n_x, chi2_per_n=st["chi2"] / max(st["n"], 1),
        reduced_chi2=st["s2"], condition_number=st["cond"], identifiable=st["identifiable"],
        converged=bool(conv and ok_all), warnings=warnings, drops=fits, stages=stages,
        starts=[{"guess": {k: float(v) for k, v in f[4].items()},
                 "first_stage_chi2_per_n": f[2]["chi2_per_n"]} for f in firsts],
        scan=[{"parameters": c[1], "chi2": c[0]} for c in candidates],
        tried=tried, evaluations=obj.evaluations,
        seconds=_time.perf_counter() - t_start, compile_seconds=compile_seconds, x=x,
        eigenvalues=[float(v) for v in st["eigenvalues"]],
        weak_direction={k: float(v) for k, v in zip(names, st["weak_direction"])},
        weak_combination=st["weak_combination"], weak_rel_std=float(st["worst_rel_std"]),
        model_error=model_error)


def _choose_yaw(problem: Problem, horizons: Sequence[float], options: FitOptions,
                progress: FitProgress) -> float | None:
    """Step 0: for the drops whose start cannot tell the yaw
    (:attr:`fit.prepare.PreparedDrop.yaw_known` False, attitude fitted), the first-horizon
    chi2 of each at ``options.yaw_starts`` yaw values evenly spaced from the estimate, the
    physical parameters at the guess; each such drop restarts from its best
    (:meth:`fit.problem.Problem.restart`). All drops turn together, one evaluation per yaw
    value (a drop's residuals depend on its own nuisance only). Returns the seconds of the
    first evaluation (it compiles the residual program), or ``None`` when there is nothing
    to choose."""
    ks = [k for k, p in enumerate(problem.drops) if not p.yaw_known and p.free[ATT].all()]
    n = options.yaw_starts
    if not ks or n <= 1:
        return None
    from paradyn_jax.kinematics import euler_angles
    horizon = horizons[0] if len(horizons) > 1 else None
    base = {k: float(np.asarray(euler_angles(problem.drops[k].q_ref))[0]) for k in ks}
    blocks = dict(problem.row_blocks())
    best = {k: (math.inf, None) for k in ks}
    label = f"yaw starts [{min(horizons[0], problem.duration):.3g} s]"
    progress.start(label, n)
    first_seconds = None
    for j in range(n):
        for k in ks:
            p = problem.drops[k]
            eta0, q_ref = restart_values(p, base[k] + 2.0 * math.pi * j / n)
            problem.restart(k, eta0, q_ref)
        t0 = _time.perf_counter()
        out = problem.evaluate(problem.x0, horizon)
        if first_seconds is None:
            first_seconds = _time.perf_counter() - t0
        r = np.asarray(out["r"])
        for k in ks:
            chi2 = float(np.sum(r[blocks[k]] ** 2))
            if chi2 < best[k][0]:
                best[k] = (chi2, (problem.drops[k].eta0.copy(), problem.drops[k].q_ref.copy(),
                                  j))
        progress.update({"stage": label, "method": "yaw", "iteration": j + 1,
                         "chi2_per_n": float(out["chi2"]) / float(out["n_active"]),
                         "params": dict(problem.guess)})
    progress.close()
    for k in ks:
        eta0, q_ref, j = best[k][1]
        problem.restart(k, eta0, q_ref)
        problem.drops[k].notes.append(
            f"yaw start {math.degrees(base[k] + 2.0 * math.pi * j / n):.0f} deg, the best of "
            f"{n}")
    return first_seconds


def _fit_nuisance(problem: Problem, obj: Objective, horizons: Sequence[float],
                  options: FitOptions, progress: FitProgress) -> float | None:
    """Step 0b: Levenberg-Marquardt over the nuisance entries alone on the first horizon,
    the physical parameters held at the guess; every drop restarts from the result
    (:meth:`fit.problem.Problem.restart`), so that the scan compares parameter values, not
    the errors of the start estimate (a wind start 1.4 m/s off turns the release's angle of
    attack by some 13 degrees, more misfit than any added mass explains). Returns the
    seconds of the first evaluation (it compiles the residual program), or ``None`` when
    there is no nuisance entry."""
    # Only where the start's air velocity is uncertain: the wind fitted (its start is the
    # mean GPS drift) or the attitude aligned from the inertial unit. A start from attitude
    # and rate signals is already at the noise level (the stage would only cost evaluations:
    # 82 against 63 on data/drops/dropout_theta40_noinit.h5, the same estimate).
    if problem.n_x == problem.n_phys or not any(
            p.free[WIND].any() or math.isfinite(p.yaw_std) for p in problem.drops):
        return None
    obj.horizon = horizons[0] if len(horizons) > 1 else None
    t0 = _time.perf_counter()
    obj(problem.x0)
    first_seconds = _time.perf_counter() - t0
    label = f"nuisance [{min(horizons[0], problem.duration):.3g} s]"
    progress.start(label, options.stage_lm_iterations)
    x, _, _ = levenberg_marquardt(obj, problem.x0, max_iter=options.stage_lm_iterations,
                                  tol=options.stage_tol, progress=progress, stage=label,
                                  columns=np.arange(problem.n_phys, problem.n_x))
    progress.close()
    for k, p in enumerate(problem.drops):
        problem.restart(k, problem.nuisance(x, k), p.q_ref)
    return first_seconds


def _scan(problem: Problem, obj: Objective, horizons: Sequence[float], options: FitOptions,
          progress: FitProgress) -> tuple[list[tuple[float, dict, np.ndarray]], float]:
    """Step 1: ``(chi2, point, x)`` over the first horizon at the guess and, with
    ``options.scan``, at each point of :func:`_scan_points`, best first; and the seconds of
    the first evaluation (which compiles the residual program)."""
    obj.horizon = horizons[0] if len(horizons) > 1 else None
    t0 = _time.perf_counter()
    first = obj(problem.x0)
    compile_seconds = _time.perf_counter() - t0
    candidates = [(float(first["chi2"]), dict(problem.guess), problem.x0)]
    if options.scan:
        points = _scan_points(problem, options.search, options.scan_points)
        label = f"scan [{min(horizons[0], problem.duration):.3g} s]"
        progress.start(label, len(points))
        for i, point in enumerate(points):
            try:
                xp = problem.x_from(point)
            except FitError:
                continue
            o = obj(xp)
            candidates.append((float(o["chi2"]), point, xp))
            progress.update({"stage": label, "method": "scan", "iteration": i + 1,
                             "chi2_per_n": float(o["chi2"]) / float(o["n_active"]),
                             "params": point})
        progress.close()
    candidates.sort(key=lambda c: c[0])
    return candidates, compile_seconds


def _continuation(problem: Problem, obj: Objective, lbfgs: LBFGS | None, x: np.ndarray,
                  record: dict, conv: bool, horizons: Sequence[float], options: FitOptions,
                  progress: FitProgress) -> tuple[np.ndarray, list, bool]:
    """Steps 3-4 from a first-stage result ``x`` (its ``record`` and convergence ``conv``):
    the stages of the longer horizons, the last one the polish on the whole record.
    Returns ``(x, stage records, converged)``."""
    stages = [record]
    hs = list(horizons)
    i = 1
    while i < len(hs):
        # Adaptive growth: if the longer horizon fits much worse than the last stage's
        # (an unstable mode has grown out of phase), insert the midpoint first.
        prev_h, prev_q = hs[i - 1], stages[-1]["chi2_per_n"]
        obj.horizon = None if i == len(hs) - 1 else float(hs[i])
        o = obj(x)
        q = float(o["chi2"]) / float(o["n_active"])
        if q > max(options.growth_limit * prev_q, prev_q + 1.0) and \
                hs[i] - prev_h > options.min_horizon_step:
            hs.insert(i, 0.5 * (prev_h + hs[i]))
            continue
        x, rec, conv = _stage(problem, obj, lbfgs, x, i, hs, options, progress)
        stages.append(rec)
        i += 1
    return x, stages, conv


def _warnings(problem: Problem, st: Mapping, conv: bool, ok_all: bool,
              options: FitOptions, fits: Sequence = ()) -> tuple[list[str], bool]:
    """The warnings of a fit with statistics ``st`` (:func:`parameter_statistics`) and drop
    fits ``fits`` (:func:`drop_fits`), and whether they say the residuals show model error
    (reduced chi2 above ``options.restart_chi2``, or residuals that are not white)."""
    warnings = []
    if not ok_all:
        warnings.append("the simulation of some drop fails at the estimate")
    weak = st.get("weak_combination", "")
    rel = st["worst_rel_std"]
    rel_text = f"{rel:.3g}" if math.isfinite(rel) else "inf"
    if not st["identifiable"]:
        measured = sorted({n for p in problem.drops for n in p.names})
        warnings.append(
            f"not identifiable: the free set {', '.join(problem.names)} is not determined by "
            f"the signals {', '.join(measured)} (Fisher-information condition number "
            f"{st['cond']:.3g}, worst relative standard deviation {rel_text}"
            + (f", along {weak}" if weak and len(problem.names) > 1 else "") + ")")
    elif st.get("weakly_determined") and len(problem.names) > 1:
        warnings.append(poorly_determined_warning(weak, rel))
    if not conv:
        warnings.append("the final Levenberg-Marquardt polish did not converge")
    bad = [(f"{d.label} {name}", a) for d in fits for name, a in d.not_white()]
    bad.sort(key=lambda t: -t[1])
    listed = ", ".join(f"{n} {a:.2f}" for n, a in bad[:4]) + (", ..." if len(bad) > 4 else "")
    poor = st["s2"] > options.restart_chi2
    if poor and bad:
        warnings.append(f"model error: reduced chi2 {st['s2']:.3g} and correlated residuals "
                        f"(lag-1 autocorrelation {listed}): turbulence or unmodelled "
                        f"dynamics; try --process-noise (filter-error method), more free "
                        f"parameters, or check the sigmas")
    elif poor:
        warnings.append(f"poor fit: reduced chi2 {st['s2']:.3g} with white residuals: the "
                        f"sigmas are too small (the noise is larger than stated), or a local "
                        f"minimum (try --starts, --guess)")
    elif bad:
        warnings.append(f"the residuals are correlated (lag-1 autocorrelation {listed}): "
                        f"turbulence or model error at the noise level; try --process-noise "
                        f"(filter-error method)")
    return warnings, bool(poor or bad)
