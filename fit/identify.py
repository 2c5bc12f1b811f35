"""Identification of added-mass ratios (and other physical parameters) from drop tests.

:func:`identify` minimises the weighted least-squares cost of :mod:`fit.loss`,

    chi2(theta, eta_1..eta_K) = sum_k sum_s sum_j [ (y_ksj - yhat_ksj) / sigma_ks ]^2,

over the shared physical parameters ``theta`` (e.g. ``mu11``, ``mu33``) and the per-drop
nuisance parameters ``eta_k`` (initial state where the file has none, optionally a steady
wind).

Why not one least-squares fit over the whole record: the motion is oscillatory, so the
simulation error of a long record is a strongly multi-modal function of the parameters that
set the period and the damping. A fit over 40 s from ``mu11 = 0.2, mu33 = 0.4`` can stop in a
wrong minimum with ``chi2/n ~ 300`` where a fit of the first 10 s finds the truth. The fitter
therefore uses **horizon continuation**: it fits the first ``T_1`` seconds (default 5 s), then
``T_2 = 2 T_1``, ... up to the whole record, each stage warm-started from the last, so that the
phase error over the horizon stays small while the estimate sharpens. Each stage runs
``optax.lbfgs`` (zoom line search, ``optax.value_and_grad_from_state``) in coordinates scaled
by the diagonal of the Gauss-Newton matrix at the stage start; a short Levenberg-Marquardt
run closes each stage. A Levenberg-Marquardt polish on the full record finishes the fit, and
its Gauss-Newton matrix gives the covariance. If the final ``chi2/n`` is still poor, the fit is
restarted from a few other guesses (multi-start) and the best result kept.

Statistics at the optimum ``x*`` (internal coordinates, Jacobian ``J = dr/dx``):

- ``s^2 = chi2 / (n - n_x)``: the residual variance (reduced chi2; ~1 for a correct model
  and correct sigmas);
- covariance of the physical parameters: ``C = s^2 * S^-1`` in internal coordinates, with
  ``S = F_pp - F_pn F_nn^+ F_np`` the Schur complement (nuisance marginalised) of the Fisher
  information ``F = J^T J``, mapped to physical values with the transform's Jacobian ``D``:
  ``C_phys = D C D^T``; ``std = sqrt(diag C_phys)``; correlation ``C_ij / (std_i std_j)``;
- the condition number of ``S`` in normalised coordinates (log coordinates for ratios), and an
  identifiability warning when it exceeds :data:`COND_LIMIT` or when the worst-determined
  direction has a relative standard deviation above :data:`REL_STD_LIMIT`;
- per drop and signal: the rms residual (signal units) and the NRMSE fit
  ``100 (1 - |y - yhat| / |y - mean(y)|)`` in percent.
"""

from __future__ import annotations

import math
import sys
import time as _time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from .loss import FitError, Problem, columns_of, parameter_scale

#: Condition number of the normalised Fisher information of the free physical parameters
#: above which the free set is reported as not identifiable.
COND_LIMIT = 1.0e10
#: Relative standard deviation (std / scale, scale = |value| or 1 in log coordinates) of the
#: worst-determined combination above which the free set is reported as not identifiable.
REL_STD_LIMIT = 0.5


@dataclass
class DropFit:
    """The fit of one drop.

    Attributes:
        label: the file name or ``drop<k>``; ``file``: its path or ``None``.
        names: the signals fitted.
        rms: name -> rms residual in the signal's units (angles wrapped).
        fit_percent: name -> NRMSE fit ``100 (1 - |y - yhat| / |y - mean y|)``, %.
        chi2: this drop's part of the cost; ``n``: its measured samples (times columns).
        initial_state: (13,) fitted (or given) state at the first sample.
        initial_from: ``"file"``, ``"estimated"`` (and fitted) or ``"file, refined"``.
        wind_ned: (3,) steady wind used, m/s; ``wind_fitted``: whether it was fitted.
        time: (N,) s; ``measured`` and ``predicted``: name -> (N,) or (N, 3) arrays.
        ok: whether the final simulation succeeded.
        notes: how the start was estimated.
    """

    label: str
    file: str | None
    names: tuple
    rms: dict
    fit_percent: dict
    chi2: float
    n: int
    initial_state: np.ndarray
    initial_from: str
    wind_ned: np.ndarray
    wind_fitted: bool
    time: np.ndarray
    measured: dict
    predicted: dict
    residuals: dict
    sigma: dict
    ok: bool
    notes: list = field(default_factory=list)


@dataclass
class FitResult:
    """The result of :func:`identify`.

    Attributes:
        names: the free physical parameters.
        values: name -> estimate; ``std``: name -> standard deviation (``nan`` when not
            determined); ``covariance``, ``correlation``: (P, P) in the order of ``names``.
        guess: name -> first guess used.
        cost: ``chi2 = sum r^2`` at the estimate (dimensionless, residuals in sigma units).
        n: number of measured samples (times columns); ``n_parameters``: number of fitted
            numbers (physical and nuisance).
        chi2_per_n: ``chi2 / n``; ``reduced_chi2``: ``chi2 / (n - n_parameters)``.
        condition_number: of the normalised Fisher information of the free physical set.
        identifiable: whether the data determine the free set (see the module docstring).
        converged: the final Levenberg-Marquardt polish met its tolerance and every simulation
            succeeded.
        warnings: messages (identifiability, convergence...).
        drops: the :class:`DropFit` of each drop.
        stages: per stage: horizon (s), method, iterations, cost, parameters, seconds.
        starts: the first guesses tried (multi-start), with their final reduced chi2.
        seconds: wall time of the fit, s; ``compile_seconds``: of the first evaluation.
        x: the internal optimum (for :class:`fit.loss.Problem`).
    """

    names: list
    values: dict
    std: dict
    covariance: np.ndarray
    correlation: np.ndarray
    guess: dict
    cost: float
    n: int
    n_parameters: int
    chi2_per_n: float
    reduced_chi2: float
    condition_number: float
    identifiable: bool
    converged: bool
    warnings: list
    drops: list
    stages: list
    starts: list
    seconds: float
    compile_seconds: float
    x: np.ndarray

    def to_json(self) -> dict:
        """The ``paradyn-fit --json`` object (docs/interface.md), plus extras."""
        from .report import result_to_json
        return result_to_json(self)

    def summary(self) -> str:
        """A short text table of the estimates and the fit quality."""
        from .report import summary
        return summary(self)


# -- progress ------------------------------------------------------------------------------

class _Progress:
    """A progress display: a tqdm bar per stage when tqdm is installed (else one printed
    line per iteration), or a user callback ``fn(info: dict)``."""

    def __init__(self, progress):
        self.fn = progress if callable(progress) else None
        self.enabled = bool(progress)
        self.bar = None

    def start(self, label: str, total: int):
        if not self.enabled or self.fn is not None:
            return
        try:
            from tqdm import tqdm
        except ImportError:  # pragma: no cover - tqdm is a declared extra
            self.bar = None
            print(label, file=sys.stderr, flush=True)
            return
        self.bar = tqdm(total=total, desc=label, file=sys.stderr, leave=True,
                        dynamic_ncols=True, mininterval=0.2)

    def update(self, info: dict):
        if not self.enabled:
            return
        if self.fn is not None:
            self.fn(info)
            return
        params = " ".join(f"{k}={v:.5g}" for k, v in info["params"].items())
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix_str(f"chi2/n={info['chi2_per_n']:.4g} {params}",
                                     refresh=False)
        else:
            print(f"  {info['stage']} it {info['iteration']:3d}  chi2/n "
                  f"{info['chi2_per_n']:.6g}  {params}", file=sys.stderr, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


# -- optimisers ----------------------------------------------------------------------------

class _Objective:
    """The cost over a horizon from the jit-compiled residual-and-Jacobian program of the
    problem, with a cache of the last point."""

    def __init__(self, problem: Problem):
        self.problem = problem
        self.horizon = None
        self.evaluations = 0
        self._last = None

    def __call__(self, x: np.ndarray) -> dict:
        x = np.asarray(x, dtype=np.float64)
        if self._last is not None and self._last[0] == self.horizon and \
                np.array_equal(self._last[1], x):
            return self._last[2]
        out = self.problem.evaluate(x, self.horizon)
        self.evaluations += 1
        self._last = (self.horizon, x.copy(), out)
        return out


def _lbfgs_stage(obj: _Objective, x: np.ndarray, *, max_iter: int, gtol: float,
                 ftol: float, progress: _Progress, stage: str) -> tuple[np.ndarray, int]:
    """Minimise the normalised cost of ``obj`` from ``x`` with ``optax.lbfgs``.

    The variables are scaled, ``x = x_s + d * u`` with ``d_i = 1 / sqrt((J^T J)_ii / n)`` at the
    stage start, so that a unit step in ``u`` changes the cost comparably in every direction.
    The objective and its gradient come from the jit-compiled problem through a host
    callback, so the ODE program is compiled once, not once per line-search call site.
    Stops after ``max_iter`` iterations, when the scaled gradient norm is below ``gtol`` or
    when the relative decrease of the cost over an iteration is below ``ftol``.
    """
    import jax
    import jax.numpy as jnp
    import optax

    out = obj(x)
    n = float(out["n_active"])
    diag = np.sum(out["J"] ** 2, axis=0) / n
    d = 1.0 / np.sqrt(np.maximum(diag, 1e-12 * max(diag.max(), 1e-300)))
    d = np.where(np.isfinite(d), d, 1.0)
    x_s = np.asarray(x, dtype=np.float64)

    def host(u):
        o = obj(x_s + d * np.asarray(u))
        return (np.asarray(o["value"], np.float64),
                np.asarray(o["grad"] * d, np.float64))

    shapes = (jax.ShapeDtypeStruct((), jnp.float64),
              jax.ShapeDtypeStruct((x_s.size,), jnp.float64))

    @jax.custom_vjp
    def value_fn(u):
        return jax.pure_callback(host, shapes, u)[0]

    def value_fwd(u):
        v, g = jax.pure_callback(host, shapes, u)
        return v, g

    def value_bwd(g, ct):
        return (ct * g,)

    value_fn.defvjp(value_fwd, value_bwd)
    opt = optax.lbfgs(memory_size=20, linesearch=optax.scale_by_zoom_linesearch(
        max_linesearch_steps=20, initial_guess_strategy="one"))
    value_and_grad = optax.value_and_grad_from_state(value_fn)

    @jax.jit
    def step(u, state):
        value, grad = value_and_grad(u, state=state)
        updates, state = opt.update(grad, state, u, value=value, grad=grad,
                                    value_fn=value_fn)
        return optax.apply_updates(u, updates), state, value, grad

    u = jnp.zeros(x_s.size)
    state = opt.init(u)
    best_u, best_v = np.zeros(x_s.size), float(out["value"])
    prev = best_v
    it = 0
    for it in range(1, max_iter + 1):
        u, state, value, grad = step(u, state)
        v_new = float(optax.tree.get(state, "value"))
        u_np = np.asarray(u)
        if math.isfinite(v_new) and v_new <= best_v:
            best_u, best_v = u_np.copy(), v_new
        o = obj(x_s + d * u_np)
        progress.update({"stage": stage, "method": "lbfgs", "iteration": it,
                         "chi2_per_n": 2.0 * float(o["value"]),
                         "params": obj.problem.physical(x_s + d * u_np)})
        gnorm = float(np.linalg.norm(np.asarray(optax.tree.get(state, "grad"))))
        if gnorm < gtol:
            break
        if abs(prev - v_new) <= ftol * max(abs(v_new), 1e-300) and it > 1:
            break
        prev = v_new
    return x_s + d * best_u, it


def _lm(obj: _Objective, x: np.ndarray, *, max_iter: int, ftol: float, xtol: float,
        progress: _Progress, stage: str, lam0: float = 1e-3) -> tuple[np.ndarray, int, bool]:
    """Levenberg-Marquardt on the residuals of ``obj``: the step solves
    ``(J^T J + lam diag(J^T J)) dx = -J^T r``; ``lam`` shrinks by 3 on a decrease of the cost and
    grows by 10 otherwise. Converged when the relative decrease of chi2 is below ``ftol`` and the
    step is below ``xtol`` in scaled coordinates (``sqrt(diag(J^T J)) dx``, i.e. in units of the
    parameter's marginal standard error at chi2/n = 1) after an accepted step."""
    out = obj(x)
    lam = lam0
    chi2 = float(out["chi2"])
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        J, r = out["J"], out["r"]
        A = J.T @ J
        g = J.T @ r
        dg = np.maximum(np.diag(A), 1e-12 * max(np.diag(A).max(), 1e-300))
        accepted = False
        for _ in range(12):
            M = A + lam * np.diag(dg)
            try:
                dx = -np.linalg.solve(M, g)
            except np.linalg.LinAlgError:
                dx = -np.linalg.lstsq(M, g, rcond=None)[0]
            trial = obj(x + dx)
            c_new = float(trial["chi2"])
            if math.isfinite(c_new) and c_new < chi2 and bool(np.all(trial["ok"])):
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            converged = bool(np.all(out["ok"]))   # no decrease possible: a minimum
            break
        step = float(np.max(np.abs(np.sqrt(dg) * dx)))
        rel = (chi2 - c_new) / max(chi2, 1e-300)
        x, out, chi2 = x + dx, trial, c_new
        lam = max(lam / 3.0, 1e-12)
        progress.update({"stage": stage, "method": "lm", "iteration": it,
                         "chi2_per_n": chi2 / float(out["n_active"]),
                         "params": obj.problem.physical(x)})
        if rel < ftol and step < xtol:
            converged = True
            break
    return x, it, converged


# -- statistics ----------------------------------------------------------------------------

def _statistics(problem: Problem, x: np.ndarray, out: Mapping) -> dict:
    J, r = np.asarray(out["J"]), np.asarray(out["r"])
    used = np.asarray(out["used"], dtype=bool)
    chi2 = float(np.sum(r**2))
    n = int(used.sum())
    p = problem.n_x
    P = problem.n_phys
    dof = max(n - p, 1)
    s2 = chi2 / dof
    F = J.T @ J
    Fpp, Fpn, Fnn = F[:P, :P], F[:P, P:], F[P:, P:]
    if Fnn.size:
        S = Fpp - Fpn @ np.linalg.pinv(Fnn, rcond=1e-13, hermitian=True) @ Fpn.T
    else:
        S = Fpp
    S = 0.5 * (S + S.T)
    values = problem.physical(x)
    scale = np.array([parameter_scale(s, values[s.name]) for s in problem.specs])
    Sn = S * np.outer(scale, scale)
    eig = np.linalg.eigvalsh(Sn)
    lam_min, lam_max = float(eig[0]), float(eig[-1])
    if lam_max <= 0 or not math.isfinite(lam_max):
        cond = math.inf
    elif lam_min <= lam_max * 1e-300:
        cond = math.inf
    else:
        cond = lam_max / lam_min
    worst_rel_std = math.inf if lam_min <= 0 else math.sqrt(s2 / lam_min)
    identifiable = cond <= COND_LIMIT and worst_rel_std <= REL_STD_LIMIT
    D = problem.physical_jacobian(x)
    if cond < 1e15:
        C_int = s2 * np.linalg.inv(S)
        C = D @ C_int @ D.T
        std = np.sqrt(np.maximum(np.diag(C), 0.0))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = C / np.outer(std, std)
        corr = np.where(np.isfinite(corr), corr, 0.0)
        np.fill_diagonal(corr, 1.0)
    else:
        C = np.full((P, P), np.nan)
        std = np.full(P, np.nan)
        corr = np.full((P, P), np.nan)
    return {"chi2": chi2, "n": n, "s2": s2, "dof": dof, "cov": C, "std": std, "corr": corr,
            "cond": cond, "worst_rel_std": worst_rel_std, "identifiable": identifiable,
            "values": values}


def _nrmse_fit(y: np.ndarray, d: np.ndarray) -> float:
    """``100 (1 - |d| / |y - mean y|)`` over the finite samples (columns pooled, each column
    about its own mean), %; ``d = y - yhat``."""
    ok = np.isfinite(y) & np.isfinite(d)
    if y.ndim == 2:
        ok = np.all(ok, axis=1)
        yy, dd = y[ok], d[ok]
        dev = yy - yy.mean(axis=0) if yy.size else yy
    else:
        yy, dd = y[ok], d[ok]
        dev = yy - yy.mean() if yy.size else yy
    den = float(np.sqrt(np.sum(dev**2)))
    if den == 0.0:
        return float("nan")
    return float(100.0 * (1.0 - np.sqrt(np.sum(dd**2)) / den))


def _drop_fits(problem: Problem, x: np.ndarray, out: Mapping) -> list[DropFit]:
    r, used = np.asarray(out["r"]), np.asarray(out["used"], bool)
    oks = dict(zip(problem.drop_order(), np.asarray(out["ok"], bool)))
    fits = []
    blocks = dict(problem.row_blocks())
    for k, p in enumerate(problem.drops):
        rows = blocks[k]
        rk = problem.unpack_rows(k, r[rows])
        pred = problem.predictions(out, k)
        rms, pct, measured, resid = {}, {}, {}, {}
        chi2_k, n_k = 0.0, 0
        for name in p.names:
            y = p.values(name)
            sig = p.sigma[name] if y.ndim == 2 else p.sigma[name][0]
            d = np.where(np.isfinite(y), rk[name] * sig, np.nan)    # y - yhat, wrapped
            measured[name], resid[name] = y, d
            fin = np.isfinite(d)
            rms[name] = float(np.sqrt(np.mean(d[fin] ** 2))) if fin.any() else float("nan")
            pct[name] = _nrmse_fit(y, d)
            chi2_k += float(np.sum(rk[name][np.isfinite(y)] ** 2))
            n_k += int(np.isfinite(y).sum())
        eta = problem.nuisance(x, k)
        if p.initial_from == "file":
            init = "file, refined" if p.free[:9].any() else "file"
        else:
            init = "estimated"
        fits.append(DropFit(label=p.label, file=p.file, names=p.names, rms=rms,
                            fit_percent=pct, chi2=chi2_k, n=n_k,
                            initial_state=problem.initial_state(x, k), initial_from=init,
                            wind_ned=eta[12:15].copy(), wind_fitted=bool(p.free[12:15].any()),
                            time=p.time, measured=measured, predicted=pred, residuals=resid,
                            sigma={n: p.sigma[n].tolist() if p.sigma[n].size > 1
                                   else float(p.sigma[n][0]) for n in p.names},
                            ok=bool(oks[k]), notes=list(p.notes)))
    return fits


# -- the fitter ----------------------------------------------------------------------------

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


def _run_from(problem: Problem, obj: _Objective, x0: np.ndarray, horizons: Sequence[float],
              *, lbfgs_iterations: int, lm_iterations: int, stage_lm_iterations: int,
              progress: _Progress) -> tuple[np.ndarray, list, bool]:
    x = np.asarray(x0, dtype=np.float64).copy()
    stages = []
    full = problem.duration
    for i, h in enumerate(horizons):
        last = i == len(horizons) - 1
        obj.horizon = None if last else float(h)
        label = f"stage {i + 1}/{len(horizons)} [{h:.3g} s]"
        t0 = _time.perf_counter()
        total = (lm_iterations if last else lbfgs_iterations + stage_lm_iterations)
        progress.start(label, total)
        it_lbfgs = 0
        if not last and lbfgs_iterations > 0:
            x, it_lbfgs = _lbfgs_stage(obj, x, max_iter=lbfgs_iterations, gtol=1e-6,
                                       ftol=1e-10, progress=progress, stage=label)
        if last:
            x, it_lm, conv = _lm(obj, x, max_iter=lm_iterations, ftol=1e-9, xtol=1e-4,
                                 progress=progress, stage=label)
        else:
            x, it_lm, conv = _lm(obj, x, max_iter=stage_lm_iterations, ftol=1e-8, xtol=1e-3,
                                 progress=progress, stage=label)
        progress.close()
        out = obj(x)
        stages.append({"horizon_s": float(min(h, full)), "lbfgs_iterations": int(it_lbfgs),
                       "lm_iterations": int(it_lm), "chi2_per_n": float(out["chi2"])
                       / float(out["n_active"]), "parameters": problem.physical(x),
                       "seconds": _time.perf_counter() - t0})
    return x, stages, conv


def identify(drops: Iterable, free: Sequence[str] | str = ("mu11", "mu33"), *,
             guess: Mapping[str, float] | None = None,
             signals: Iterable[str] | None = None, sigma: Mapping[str, Any] | None = None,
             wind: bool = False, refine_initial: bool = False,
             horizons: Sequence[float] | None = None, first_horizon: float = 5.0,
             growth: float = 2.0, lbfgs_iterations: int = 40, stage_lm_iterations: int = 8,
             lm_iterations: int = 30, restarts: Sequence[Mapping[str, float]] | None = None,
             restart_chi2: float = 2.0, rtol: float = 1e-7, atol: float = 1e-9,
             solver: str = "tsit5", max_steps: int = 20_000,
             progress: bool | Callable[[dict], None] = False,
             labels: Sequence[str] | None = None) -> FitResult:
    """Identify shared physical parameters from one or more drop tests.

    Args:
        drops: :class:`fit.droptest.DropTest` objects or paths of drop-test files.
        free: the physical parameters to fit (``paradyn_jax.replace`` names; default
            ``mu11, mu33``), a list or a comma-separated string. They are shared by all drops.
        guess: name -> first guess (default: the first drop's configuration, its nominal).
        signals: restrict the fit to these signals (default: every known signal measured).
        sigma: name -> 1-sigma noise, overriding the files' (default when a file has none:
            :data:`fit.signals.DEFAULT_SIGMA`).
        wind: also fit a steady wind per drop (needs ``vel_ned`` or ``pos_ned``).
        refine_initial: also fit the initial state of drops whose file gives one.
        horizons: the continuation stages, s (default :func:`default_horizons` with
            ``first_horizon`` and ``growth``); the last is always the whole record.
        lbfgs_iterations, stage_lm_iterations: per stage before the last.
        lm_iterations: of the final Levenberg-Marquardt polish.
        restarts: further first guesses (name -> value) tried when the fit from ``guess``
            ends with reduced chi2 above ``restart_chi2`` (default: a small set spanning
            ``mu11`` in [0.05, 0.6] and ``mu33`` in [0.1, 1.0]); the best fit is kept.
        rtol, atol, solver, max_steps: of the simulations.
        progress: True for a progress display on stderr (tqdm), or a callback receiving
            ``{"stage", "method", "iteration", "chi2_per_n", "params"}``.
        labels: names of the drops in reports (default: file names or ``drop<k>``).

    Returns:
        :class:`FitResult`.

    Raises:
        FitError: an unknown free name, a bad guess or sigma, no drop.
        fit.droptest.DropTestError: a drop file that cannot be read.
    """
    t_start = _time.perf_counter()
    if isinstance(free, str):
        free = [f.strip() for f in free.split(",") if f.strip()]
    problem = Problem(list(drops), free, guess=guess, signals=signals, sigma=sigma,
                      wind=wind, refine_initial=refine_initial, rtol=rtol, atol=atol,
                      solver=solver, max_steps=max_steps, labels=labels)
    if horizons is None:
        horizons = default_horizons(problem.duration, first_horizon, growth)
    else:
        horizons = sorted(float(h) for h in horizons if h < problem.duration * 0.999)
        horizons.append(problem.duration)
    obj = _Objective(problem)
    prog = _Progress(progress)
    t_c = _time.perf_counter()
    obj.horizon = horizons[0] if len(horizons) > 1 else None
    obj(problem.x0)
    compile_seconds = _time.perf_counter() - t_c

    kwargs = dict(lbfgs_iterations=lbfgs_iterations, lm_iterations=lm_iterations,
                  stage_lm_iterations=stage_lm_iterations, progress=prog)
    x, stages, conv = _run_from(problem, obj, problem.x0, horizons, **kwargs)
    obj.horizon = None
    out = obj(x)
    st = _statistics(problem, x, out)
    starts = [{"guess": dict(problem.guess), "reduced_chi2": st["s2"]}]
    if st["s2"] > restart_chi2:
        for g in _restart_guesses(problem, restarts):
            x_try, stages_try, conv_try = _run_from(problem, obj, problem.x_from(g),
                                                    horizons, **kwargs)
            obj.horizon = None
            out_try = obj(x_try)
            st_try = _statistics(problem, x_try, out_try)
            starts.append({"guess": {**problem.guess, **g}, "reduced_chi2": st_try["s2"]})
            if st_try["chi2"] < st["chi2"]:
                x, stages, conv, out, st = x_try, stages_try, conv_try, out_try, st_try
            if st["s2"] <= restart_chi2:
                break
    warnings = []
    ok_all = bool(np.all(out["ok"]))
    if not ok_all:
        warnings.append("the simulation of some drop fails at the estimate")
    if not st["identifiable"]:
        measured = sorted({n for p in problem.drops for n in p.names})
        warnings.append(
            f"not identifiable: the free set {', '.join(problem.names)} is not determined by "
            f"the signals {', '.join(measured)} (Fisher-information condition number "
            f"{st['cond']:.3g}, worst relative standard deviation "
            f"{st['worst_rel_std']:.3g})")
    if not conv:
        warnings.append("the final Levenberg-Marquardt polish did not converge")
    if st["s2"] > restart_chi2:
        warnings.append(f"poor fit: reduced chi2 {st['s2']:.3g} (model error, wrong sigmas "
                        f"or a local minimum)")
    values = st["values"]
    names = problem.names
    return FitResult(
        names=list(names), values={k: values[k] for k in names},
        std={k: float(s) for k, s in zip(names, st["std"])}, covariance=st["cov"],
        correlation=st["corr"], guess=dict(problem.guess), cost=st["chi2"], n=st["n"],
        n_parameters=problem.n_x, chi2_per_n=st["chi2"] / max(st["n"], 1),
        reduced_chi2=st["s2"], condition_number=st["cond"], identifiable=st["identifiable"],
        converged=bool(conv and ok_all), warnings=warnings,
        drops=_drop_fits(problem, x, out), stages=stages, starts=starts,
        seconds=_time.perf_counter() - t_start, compile_seconds=compile_seconds, x=x)


def _restart_guesses(problem: Problem, restarts) -> list[dict]:
    if restarts is not None:
        return [dict(g) for g in restarts]
    grid = []
    for mu11, mu33 in ((0.1, 0.2), (0.4, 0.8), (0.1, 0.8), (0.4, 0.2), (0.25, 0.5)):
        g = {}
        if "mu11" in problem.names:
            g["mu11"] = mu11
        if "mu33" in problem.names:
            g["mu33"] = mu33
        if g:
            grid.append(g)
    return grid
