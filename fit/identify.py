"""Identification of added-mass ratios (and other physical parameters) from drop tests.

:func:`identify` minimises the weighted least-squares cost of :mod:`fit.loss`,

    chi2(theta, eta_1..eta_K) = sum_k sum_s sum_j [ (y_ksj - yhat_ksj) / sigma_ks ]^2,

over the shared physical parameters ``theta`` (e.g. ``mu11``, ``mu33``) and the per-drop
nuisance parameters ``eta_k`` (initial state where the file has none, optionally a steady
wind).

Why not one least-squares fit over the whole record: the motion is oscillatory, so the
simulation error of a long record is a strongly multi-modal function of the parameters that
set the period and the damping. A fit over 40 s from ``mu11 = 0.2, mu33 = 0.4`` can stop in a
wrong minimum with ``chi2/n ~ 300`` where a fit of the first 10 s finds the truth; and even
over 5 s, ``mu11`` and ``mu33`` are so correlated that a local method started far away
(``mu11 = 0.05, mu33 = 0.9``) can slide down the valley to ``mu11 -> 0``. The fitter therefore

1. **scans** the cost over the first horizon ``T_1`` (default 5 s) on a grid of the free
   parameters over a search box (:data:`SEARCH_BOX`; 25 points for two parameters), the
   nuisance parameters at their estimates from the first samples;
2. runs the **first stage from the best few scan points** (multi-start, default 2) and keeps
   the best;
3. **extends the horizon** in stages, ``T_1, 2 T_1, 4 T_1, ...`` up to the whole record, each
   warm-started from the last, so that the phase error over the horizon stays small while the
   estimate sharpens (horizon continuation); where the longer horizon fits much worse at the
   current estimate (an unstable mode grown out of phase), the midpoint is inserted first;
4. **polishes** on the whole record with Levenberg-Marquardt, whose Gauss-Newton matrix gives
   the covariance; if the reduced chi2 is still poor, steps 3-4 are repeated from the other
   first-stage results and the best fit is kept.

Each stage before the last runs ``optax.lbfgs`` (zoom line search,
``optax.value_and_grad_from_state``) on the jit-compiled cost and gradient, preconditioned by
the Cholesky factor of the damped Gauss-Newton matrix (see :class:`_LBFGS`), then a short
Levenberg-Marquardt run to the stage tolerance (``method="lm"`` skips L-BFGS).

Statistics at the optimum ``x*`` (internal coordinates, Jacobian ``J = dr/dx``):

- ``s^2 = chi2 / (n - n_x)``: the residual variance (reduced chi2; ~1 for a correct model
  and correct sigmas);
- covariance of the physical parameters: ``C = s^2 * S^-1`` in internal coordinates, with
  ``S = F_pp - F_pn F_nn^-1 F_np`` the Schur complement (nuisance marginalised) of the Fisher
  information ``F = J^T J``, computed stably as ``R22^T R22`` from a QR factorisation of the
  column-scaled Jacobian with the nuisance columns first; mapped to physical values with the
  transform's Jacobian ``D``: ``C_phys = D C D^T``; ``std = sqrt(diag C_phys)``; correlation
  ``C_ij / (std_i std_j)``;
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

from .loss import FitError, Problem, parameter_scale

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
        stages: per stage of the kept fit: horizon (s), iterations, evaluations, chi2,
            parameters, seconds.
        starts: the first-stage starts (multi-start) with their first-stage chi2/n.
        scan: the scored points of the first horizon, best first (parameters, chi2).
        tried: the continuations run (start, final reduced chi2).
        evaluations: residual-and-Jacobian evaluations of the whole fit.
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
    scan: list
    tried: list
    evaluations: int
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
        self.seconds = 0.0
        self._last = None

    def __call__(self, x: np.ndarray) -> dict:
        x = np.asarray(x, dtype=np.float64)
        if self._last is not None and self._last[0] == self.horizon and \
                np.array_equal(self._last[1], x):
            return self._last[2]
        t0 = _time.perf_counter()
        out = self.problem.evaluate(x, self.horizon)
        self.seconds += _time.perf_counter() - t0
        self.evaluations += 1
        self._last = (self.horizon, x.copy(), out)
        return out


class _LBFGS:
    """``optax.lbfgs`` (zoom line search) on the preconditioned cost of an :class:`_Objective`.

    The variables are changed to ``u`` with ``x = x_s + T u``, ``T = L^-T`` and
    ``L L^T = (J^T J + lam diag(J^T J)) / n`` (Cholesky of the damped Gauss-Newton matrix at
    ``x_s``, ``n`` active samples), so that the Hessian of the cost ``chi2 / (2 n)`` is close to
    the identity in ``u``: the first L-BFGS step is the (damped) Gauss-Newton step and the
    quasi-Newton memory only has to learn the nonlinearity. The preconditioner is refreshed
    (and the memory restarted) every ``refresh`` iterations, as the parameters may move far in
    the first stages.

    The objective and its gradient come from the jit-compiled problem through a host
    callback (``jax.pure_callback`` inside a ``jax.custom_vjp``), so the ODE program is
    compiled once, not once per line-search call site; the L-BFGS step itself is jitted once
    per problem size and reused by every stage.
    """

    #: size -> (optimiser, jitted step, holder): the compiled step is shared by every fit
    #: of the same size; ``holder[0]`` is the instance whose objective the callback calls.
    _compiled: dict = {}

    def __init__(self, obj: _Objective, size: int, memory_size: int = 10,
                 max_linesearch_steps: int = 10):
        self.obj = obj
        self.x_s = np.zeros(size)
        self.T = np.eye(size)
        key = (size, memory_size, max_linesearch_steps)
        if key not in _LBFGS._compiled:
            _LBFGS._compiled[key] = self._build(size, memory_size, max_linesearch_steps)
        self.opt, self.step, self._holder = _LBFGS._compiled[key]

    @staticmethod
    def _build(size: int, memory_size: int, max_linesearch_steps: int):
        import jax
        import jax.numpy as jnp
        import optax

        holder = [None]

        def host(u):
            me = holder[0]
            o = me.obj(me.x_s + me.T @ np.asarray(u))
            return (np.asarray(o["value"], np.float64),
                    np.asarray(me.T.T @ o["grad"], np.float64))

        shapes = (jax.ShapeDtypeStruct((), jnp.float64),
                  jax.ShapeDtypeStruct((size,), jnp.float64))

        @jax.custom_vjp
        def value_fn(u):
            return jax.pure_callback(host, shapes, u)[0]

        def value_fwd(u):
            return jax.pure_callback(host, shapes, u)

        def value_bwd(g, ct):
            return (ct * g,)

        value_fn.defvjp(value_fwd, value_bwd)
        opt = optax.lbfgs(memory_size=memory_size, scale_init_precond=False,
                          linesearch=optax.scale_by_zoom_linesearch(
                              max_linesearch_steps=max_linesearch_steps,
                              initial_guess_strategy="one"))
        value_and_grad = optax.value_and_grad_from_state(value_fn)

        @jax.jit
        def step(u, state):
            value, grad = value_and_grad(u, state=state)
            updates, state = opt.update(grad, state, u, value=value, grad=grad,
                                        value_fn=value_fn)
            return optax.apply_updates(u, updates), state

        return opt, step, holder

    def _precondition(self, x: np.ndarray, out: Mapping, lam: float = 1e-2):
        n = float(out["n_active"])
        F = np.asarray(out["JtJ"]) / n
        dg = np.diag(F)
        floor = 1e-12 * max(float(dg.max()), 1e-300)
        A = F + np.diag(lam * dg + floor)
        try:
            L = np.linalg.cholesky(A)
            self.T = np.linalg.inv(L).T
        except np.linalg.LinAlgError:
            self.T = np.diag(1.0 / np.sqrt(np.maximum(dg, floor)))
        self.x_s = np.asarray(x, dtype=np.float64).copy()

    def run(self, x: np.ndarray, *, max_iter: int, ftol: float, progress: _Progress,
            stage: str, refresh: int = 8) -> tuple[np.ndarray, int]:
        """Minimise from ``x``; stop after ``max_iter`` iterations or when an iteration lowers
        chi2 by less than ``ftol`` (absolute, chi2 units) twice in a row. Returns the best
        point seen and the number of iterations."""
        import jax.numpy as jnp

        self._holder[0] = self
        best_x = np.asarray(x, dtype=np.float64).copy()
        out = self.obj(best_x)
        n = float(out["n_active"])
        best_chi2 = float(out["chi2"])
        prev, small, it = best_chi2, 0, 0
        while it < max_iter and small < 2:
            out = self.obj(best_x)
            self._precondition(best_x, out)
            u = jnp.zeros(best_x.size)
            state = self.opt.init(u)
            for _ in range(refresh):
                it += 1
                u, state = self.step(u, state)
                x_new = self.x_s + self.T @ np.asarray(u)
                o = self.obj(x_new)
                chi2 = float(o["chi2"])
                if math.isfinite(chi2) and chi2 <= best_chi2 and bool(np.all(o["ok"])):
                    best_x, best_chi2 = x_new.copy(), chi2
                progress.update({"stage": stage, "method": "lbfgs", "iteration": it,
                                 "chi2_per_n": chi2 / n,
                                 "params": self.obj.problem.physical(x_new)})
                small = small + 1 if prev - chi2 < ftol else 0
                prev = chi2
                if small >= 2 or it >= max_iter:
                    break
        return best_x, it


def _jacobi(A: np.ndarray) -> np.ndarray:
    """``1 / sqrt(diag A)`` (zero diagonal entries count as 1): the scaling that makes the
    Gauss-Newton matrix ``D A D`` unit-diagonal. With Jacobian columns that differ by many
    orders of magnitude (an unstable mode makes late residuals very sensitive), solving and
    inverting in these coordinates keeps the rounding relative to each column."""
    d = np.diag(A).astype(np.float64)
    d = np.where(d > 0, d, 1.0)
    return 1.0 / np.sqrt(d)


def _gn_decrease(A: np.ndarray, g: np.ndarray) -> float:
    """``g^T A^+ g``: the decrease of chi2 the undamped Gauss-Newton step would give if the
    problem were linear (chi2 units; ``A = J^T J``, ``g = J^T r``)."""
    d = _jacobi(A)
    try:
        step = np.linalg.lstsq(A * np.outer(d, d), d * g, rcond=1e-13)[0]
    except np.linalg.LinAlgError:
        return math.inf
    return float(max((d * g) @ step, 0.0))


def _lm(obj: _Objective, x: np.ndarray, *, max_iter: int, tol: float, progress: _Progress,
        stage: str, lam0: float = 1e-3) -> tuple[np.ndarray, int, bool]:
    """Levenberg-Marquardt on the residuals of ``obj``.

    The step solves ``(J^T J + lam D) dx = -J^T r`` with ``D = diag(J^T J)``; ``lam`` follows
    Nielsen's rule from the gain ratio ``rho = (actual decrease) / (decrease predicted by the
    linear model)``: on acceptance ``lam *= max(1/3, 1 - (2 rho - 1)^3)``, on rejection
    ``lam *= nu, nu *= 2``. Converged when the undamped Gauss-Newton step would lower chi2 by
    less than ``tol`` (chi2 units; a change of 1 is one standard deviation of one parameter),
    when two accepted steps in a row each lower it by less than ``tol``, or when no step
    lowers it at the integration noise floor (a rejected step whose predicted
    decrease is below ``10 tol`` ends the search). Twelve rejections in a row of steps that
    promise more end the search as not converged. A trial point whose simulation fails is
    rejected like a worse one. The linear systems are solved in Jacobi-scaled coordinates.

    Returns ``(x, iterations, converged)``."""
    out = obj(x)
    lam, nu = lam0, 2.0
    small = 0
    chi2 = float(out["chi2"])
    converged = False
    it = 0
    while it < max_iter:
        A, g = np.asarray(out["JtJ"]), np.asarray(out["Jtr"])
        if _gn_decrease(A, g) < tol and bool(np.all(out["ok"])):
            converged = True
            break
        it += 1
        d = _jacobi(A)
        As, gs = A * np.outer(d, d), d * g          # unit diagonal: D = diag(J^T J) -> I
        accepted = floor = False
        for _ in range(12):
            M = As + lam * np.eye(As.shape[0])
            try:
                dx = -d * np.linalg.solve(M, gs)
            except np.linalg.LinAlgError:
                dx = -d * np.linalg.lstsq(M, gs, rcond=None)[0]
            predicted = -(2.0 * g @ dx + dx @ A @ dx)
            trial = obj(x + dx)
            c_new = float(trial["chi2"])
            if math.isfinite(c_new) and c_new < chi2 and bool(np.all(trial["ok"])):
                rho = (chi2 - c_new) / max(predicted, 1e-300)
                lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-12)
                nu = 2.0
                accepted = True
                break
            if predicted < 10.0 * tol:
                floor = True   # the linear model promises nothing: the integration noise floor
                break
            lam *= nu
            nu *= 2.0
        if not accepted:
            # At the noise floor: a minimum. Twelve rejections of steps the linear model
            # promised would help: stuck (a very rugged cost), not converged.
            converged = floor and bool(np.all(out["ok"]))
            break
        small = small + 1 if chi2 - c_new < tol else 0
        x, out, chi2 = x + dx, trial, c_new
        progress.update({"stage": stage, "method": "lm", "iteration": it,
                         "chi2_per_n": chi2 / float(out["n_active"]),
                         "params": obj.problem.physical(x)})
        if small >= 2:          # two accepted steps in a row that gain less than tol
            converged = bool(np.all(out["ok"]))
            break
    return x, it, converged


# -- statistics ----------------------------------------------------------------------------

def _statistics(problem: Problem, x: np.ndarray, out: Mapping) -> dict:
    r = np.asarray(out["r"])
    used = np.asarray(out["used"], dtype=bool)
    chi2 = float(np.sum(r**2))
    n = int(used.sum())
    p = problem.n_x
    P = problem.n_phys
    dof = max(n - p, 1)
    s2 = chi2 / dof
    # The Schur complement from a QR factorisation of the Jacobi-scaled Jacobian, nuisance
    # columns first: J D = Q [[R11, R12], [0, R22]] gives S_scaled = R22^T R22. Unlike the
    # normal equations this keeps its accuracy when the columns' sensitivities span many
    # orders of magnitude (an unstable mode makes late residuals very sensitive).
    J = problem.jacobian(out)[used]
    d = _jacobi(np.asarray(out["JtJ"]))
    order = list(range(P, p)) + list(range(P))
    R = np.linalg.qr(J[:, order] * d[order], mode="r")
    R22 = R[p - P:, p - P:]
    Ss = R22.T @ R22
    S = Ss / np.outer(d[:P], d[:P])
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
    try:
        Rinv = np.linalg.inv(R22) if cond < 1e15 else None
    except np.linalg.LinAlgError:
        Rinv = None
    if Rinv is not None:
        dp = d[:P]
        C_int = s2 * (Rinv @ Rinv.T) * np.outer(dp, dp)        # s^2 S^-1 = s^2 D R22^-1 R22^-T D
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

#: Default search box of the first-horizon scan (physical values). Names not listed: the
#: guess times [1/3, 3] on a log scale, or the guess +- max(|guess|, floor) on a linear one.
SEARCH_BOX = {"mu11": (0.02, 1.0), "mu33": (0.05, 1.5), "mu55": (0.002, 0.1),
              "mu66": (0.01, 1.0), "Cmq": (-0.3, 0.05), "z_cp": (-2.0, 2.0)}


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


def _stage(problem: Problem, obj: _Objective, lbfgs: "_LBFGS | None", x: np.ndarray,
           index: int, horizons: Sequence[float], opts: dict,
           progress: _Progress) -> tuple[np.ndarray, dict, bool]:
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
    use_lbfgs = lbfgs is not None and not last and opts["lbfgs_iterations"] > 0
    progress.start(label, opts["lm_iterations"] if last else opts["stage_lm_iterations"]
                   + (opts["lbfgs_iterations"] if use_lbfgs else 0))
    it_lbfgs = it_lm = 0
    conv = False
    if use_lbfgs:
        x, it_lbfgs = lbfgs.run(x, max_iter=opts["lbfgs_iterations"], ftol=opts["stage_tol"],
                                progress=progress, stage=label)
    if last:
        x, it_lm, conv = _lm(obj, x, max_iter=opts["lm_iterations"], tol=opts["tol"],
                             progress=progress, stage=label)
    elif opts["stage_lm_iterations"] > 0:
        x, it_lm, _ = _lm(obj, x, max_iter=opts["stage_lm_iterations"],
                          tol=opts["stage_tol"], progress=progress, stage=label)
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
             guess: Mapping[str, float] | None = None,
             signals: Iterable[str] | None = None, sigma: Mapping[str, Any] | None = None,
             wind: bool = False, refine_initial: bool = False,
             horizons: Sequence[float] | None = None, first_horizon: float = 5.0,
             growth: float = 2.0, method: str = "lbfgs", lbfgs_iterations: int = 12,
             stage_lm_iterations: int = 15, stage_tol: float = 1.0, tol: float = 0.05,
             lm_iterations: int = 30, scan: bool = True, search: Mapping | None = None,
             scan_points: int | None = None, starts: int = 2, restart_chi2: float = 2.0,
             growth_limit: float = 2.0, min_horizon_step: float = 1.0,
             rtol: float = 1e-6, atol: float = 1e-8, solver: str = "tsit5",
             max_steps: int = 20_000, progress: bool | Callable[[dict], None] = False,
             labels: Sequence[str] | None = None) -> FitResult:
    """Identify shared physical parameters from one or more drop tests.

    The procedure (see the module docstring for the statistics):

    1. **scan**: the cost over the first horizon ``T_1`` at the first guess and at a grid of
       the free parameters over a search box (:data:`SEARCH_BOX`), nuisance parameters at
       their start estimates;
    2. **first stage, multi-start**: from the ``starts`` best scan points, L-BFGS and
       Levenberg-Marquardt over ``T_1``; the best result goes on;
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
        guess: name -> first guess (default: the first drop's configuration, its nominal).
        signals: restrict the fit to these signals (default: every known signal measured).
        sigma: name -> 1-sigma noise, overriding the files' (default when a file has none:
            :data:`fit.signals.DEFAULT_SIGMA`).
        wind: also fit a steady wind per drop (needs ``vel_ned`` or ``pos_ned``).
        refine_initial: also fit the initial state of drops whose file gives one.
        horizons: the continuation stages, s (default :func:`default_horizons` with
            ``first_horizon`` and ``growth``); the last is always the whole record.
        method: the optimiser of the stages before the last: ``"lbfgs"`` (``optax.lbfgs``,
            preconditioned, then Levenberg-Marquardt) or ``"lm"`` (Levenberg-Marquardt only).
        lbfgs_iterations, stage_lm_iterations: the most iterations of L-BFGS and then of
            Levenberg-Marquardt on each horizon before the last.
        stage_tol: a stage ends when the Gauss-Newton step would lower chi2 by less than this
            (chi2 units), or L-BFGS lowers it by less twice in a row.
        tol: the same for the final polish (its convergence test).
        lm_iterations: the most iterations of the final polish.
        scan: score the search grid before the first stage (else start from ``guess`` only).
        search: name -> (low, high) overriding :data:`SEARCH_BOX`.
        scan_points: grid values per parameter (default 5 for up to two parameters).
        starts: how many of the best scan points start the first stage.
        restart_chi2: reduced chi2 above which the fit is retried from the other starts.
        growth_limit, min_horizon_step: adaptive continuation: when the next horizon's
            chi2/n at the current estimate exceeds ``max(growth_limit q, q + 1)`` (``q`` the
            chi2/n at the end of the last stage), the midpoint horizon is inserted first,
            down to steps of ``min_horizon_step`` s.
        rtol, atol, solver, max_steps: of the simulations (``paradyn_jax.simulate``).
        progress: True for a progress display on stderr (tqdm), or a callback receiving
            ``{"stage", "method", "iteration", "chi2_per_n", "params"}``.
        labels: names of the drops in reports (default: file names or ``drop<k>``).

    Returns:
        :class:`FitResult`.

    Raises:
        FitError: an unknown free name, a bad guess, sigma or option; no drop.
        fit.droptest.DropTestError: a drop file that cannot be read.
    """
    t_start = _time.perf_counter()
    if isinstance(free, str):
        free = [f.strip() for f in free.split(",") if f.strip()]
    if method not in ("lbfgs", "lm"):
        raise FitError(f"method: must be 'lbfgs' or 'lm', got {method!r}")
    if starts < 1:
        raise FitError(f"starts: must be >= 1, got {starts!r}")
    problem = Problem(list(drops), free, guess=guess, signals=signals, sigma=sigma,
                      wind=wind, refine_initial=refine_initial, rtol=rtol, atol=atol,
                      solver=solver, max_steps=max_steps, labels=labels)
    if horizons is None:
        horizons = default_horizons(problem.duration, first_horizon, growth)
    else:
        horizons = sorted(float(h) for h in horizons if 0 < h < problem.duration * 0.999)
        horizons.append(problem.duration)
    obj = _Objective(problem)
    prog = _Progress(progress)
    opts = dict(lbfgs_iterations=lbfgs_iterations, lm_iterations=lm_iterations,
                stage_lm_iterations=stage_lm_iterations, stage_tol=stage_tol, tol=tol)
    lbfgs = _LBFGS(obj, problem.n_x) if method == "lbfgs" else None

    # 1. Scan the first horizon.
    t_c = _time.perf_counter()
    obj.horizon = horizons[0] if len(horizons) > 1 else None
    first = obj(problem.x0)
    compile_seconds = _time.perf_counter() - t_c
    candidates = [(float(first["chi2"]), dict(problem.guess), problem.x0)]
    if scan:
        points = _scan_points(problem, search, scan_points)
        label = f"scan [{min(horizons[0], problem.duration):.3g} s]"
        prog.start(label, len(points))
        for i, point in enumerate(points):
            try:
                xp = problem.x_from(point)
            except FitError:
                continue
            o = obj(xp)
            candidates.append((float(o["chi2"]), point, xp))
            prog.update({"stage": label, "method": "scan", "iteration": i + 1,
                         "chi2_per_n": float(o["chi2"]) / float(o["n_active"]),
                         "params": point})
        prog.close()
    candidates.sort(key=lambda c: c[0])
    scan_record = [{"parameters": c[1], "chi2": c[0]} for c in candidates]

    # 2. First stage from the best few.
    firsts = []
    for chi2, point, xp in candidates[:starts]:
        x1, rec, conv1 = _stage(problem, obj, lbfgs, xp, 0, horizons, opts, prog)
        firsts.append((rec["chi2"], x1, rec, conv1, point))
    firsts.sort(key=lambda f: f[0])

    # 3-4. Continuation and polish, from the best first stage (others on a poor fit).
    best = None
    tried = []
    for chi2_1, x1, rec1, conv1, point in firsts:
        x, stages, conv = x1, [rec1], conv1
        hs = list(horizons)
        i = 1
        while i < len(hs):
            # Adaptive growth: if the longer horizon fits much worse than the last stage's
            # (an unstable mode has grown out of phase), insert the midpoint first.
            prev_h, prev_q = hs[i - 1], stages[-1]["chi2_per_n"]
            obj.horizon = None if i == len(hs) - 1 else float(hs[i])
            o = obj(x)
            q = float(o["chi2"]) / float(o["n_active"])
            if q > max(growth_limit * prev_q, prev_q + 1.0) and \
                    hs[i] - prev_h > min_horizon_step:
                hs.insert(i, 0.5 * (prev_h + hs[i]))
                continue
            x, rec, conv = _stage(problem, obj, lbfgs, x, i, hs, opts, prog)
            stages.append(rec)
            i += 1
        obj.horizon = None
        out = obj(x)
        st = _statistics(problem, x, out)
        tried.append({"start": point, "reduced_chi2": st["s2"]})
        if best is None or st["chi2"] < best[4]["chi2"]:
            best = (x, stages, conv, out, st)
        if best[4]["s2"] <= restart_chi2:
            break
    x, stages, conv, out, st = best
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
        drops=_drop_fits(problem, x, out), stages=stages,
        starts=[{"guess": {k: float(v) for k, v in f[4].items()},
                 "first_stage_chi2_per_n": f[2]["chi2_per_n"]} for f in firsts],
        scan=scan_record, tried=tried, evaluations=obj.evaluations,
        seconds=_time.perf_counter() - t_start, compile_seconds=compile_seconds, x=x)
