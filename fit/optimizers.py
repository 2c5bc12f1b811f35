"""The optimisers of a fit: the cost of a horizon, ``optax.lbfgs`` on it (preconditioned by
the Gauss-Newton matrix) and Levenberg-Marquardt on its residuals.

Each stage of :func:`fit.identify` before the last runs :class:`LBFGS` (zoom line search,
``optax.value_and_grad_from_state``) on the jit-compiled cost and gradient, then a short
:func:`levenberg_marquardt` run to the stage tolerance; the final polish on the whole record
is Levenberg-Marquardt, whose Gauss-Newton matrix gives the covariance.
"""

from __future__ import annotations

import functools
import math
import time as _time
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from paradyn_jax.compiled import jit

from .problem import Problem
from .progress import FitProgress


class Objective:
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


class LBFGS:
    """``optax.lbfgs`` (zoom line search) on the preconditioned cost of an :class:`Objective`.

    The variables are changed to ``u`` with ``x = x_s + T u``, ``T = L^-T`` and
    ``L L^T = (J^T J + lam diag(J^T J)) / n`` (Cholesky of the damped Gauss-Newton matrix at
    ``x_s``, ``n`` active samples), so that the Hessian of the cost ``chi2 / (2 n)`` is close to
    the identity in ``u``: the first L-BFGS step is the (damped) Gauss-Newton step and the
    quasi-Newton memory only has to learn the nonlinearity. The preconditioner is refreshed
    (and the memory restarted) every ``refresh`` iterations, as the parameters may move far in
    the first stages.

    The objective and its gradient come from the jit-compiled problem through a host
    callback (``jax.pure_callback`` inside a ``jax.custom_vjp``, :func:`_cost`), so the ODE
    program is compiled once, not once per line-search call site; the L-BFGS step
    (:func:`_lbfgs_step`) is jitted once per problem size and shared by every stage and fit.
    """

    def __init__(self, obj: Objective, size: int, memory_size: int = 10,
                 max_linesearch_steps: int = 10):
        self.obj = obj
        self.x_s = np.zeros(size)
        self.T = np.eye(size)
        self.opt = _optimizer(memory_size, max_linesearch_steps)

    def cost(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cost ``chi2 / (2 n)`` at ``x_s + T u`` and its gradient in ``u``."""
        o = self.obj(self.x_s + self.T @ np.asarray(u))
        return (np.asarray(o["value"], np.float64),
                np.asarray(self.T.T @ o["grad"], np.float64))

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

    def run(self, x: np.ndarray, *, max_iter: int, ftol: float, progress: FitProgress,
            stage: str, refresh: int = 8) -> tuple[np.ndarray, int]:
        """Minimise from ``x``; stop after ``max_iter`` iterations or when an iteration lowers
        chi2 by less than ``ftol`` (absolute, chi2 units) twice in a row. Returns the best
        point seen and the number of iterations."""
        _ACTIVE[0] = self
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
                u, state = _lbfgs_step(u, state, self.opt)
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


#: The :class:`LBFGS` whose objective the host callback of :func:`_cost` evaluates (one fit
#: runs at a time in a process).
_ACTIVE: list = [None]


def _host_cost(u):
    return _ACTIVE[0].cost(u)


@jax.custom_vjp
def _cost(u):
    """The active :class:`LBFGS`'s cost at ``u``, through a host callback."""
    return jax.pure_callback(_host_cost, _cost_shapes(u), u)[0]


def _cost_shapes(u):
    return (jax.ShapeDtypeStruct((), jnp.float64), jax.ShapeDtypeStruct(u.shape, jnp.float64))


def _cost_fwd(u):
    return jax.pure_callback(_host_cost, _cost_shapes(u), u)


def _cost_bwd(grad, ct):
    return (ct * grad,)


_cost.defvjp(_cost_fwd, _cost_bwd)


@functools.cache
def _optimizer(memory_size: int, max_linesearch_steps: int):
    """The optax L-BFGS transformation (one object per setting, so that the jitted
    :func:`_lbfgs_step`, which takes it as a static argument, compiles once)."""
    import optax
    return optax.lbfgs(memory_size=memory_size, scale_init_precond=False,
                       linesearch=optax.scale_by_zoom_linesearch(
                           max_linesearch_steps=max_linesearch_steps,
                           initial_guess_strategy="one"))


@jit(static_argnums=2)
def _lbfgs_step(u, state, opt):
    """One L-BFGS iteration (a line search on :func:`_cost`) from ``u``."""
    import optax
    value, grad = optax.value_and_grad_from_state(_cost)(u, state=state)
    updates, state = opt.update(grad, state, u, value=value, grad=grad, value_fn=_cost)
    return optax.apply_updates(u, updates), state


def jacobi_scale(A: np.ndarray) -> np.ndarray:
    """``1 / sqrt(diag A)`` (zero diagonal entries count as 1): the scaling that makes the
    Gauss-Newton matrix ``D A D`` unit-diagonal. With Jacobian columns that differ by many
    orders of magnitude (an unstable mode makes late residuals very sensitive), solving and
    inverting in these coordinates keeps the rounding relative to each column."""
    d = np.diag(A).astype(np.float64)
    d = np.where(d > 0, d, 1.0)
    return 1.0 / np.sqrt(d)


def gn_decrease(A: np.ndarray, g: np.ndarray) -> float:
    """``g^T A^+ g``: the decrease of chi2 the undamped Gauss-Newton step would give if the
    problem were linear (chi2 units; ``A = J^T J``, ``g = J^T r``)."""
    d = jacobi_scale(A)
    try:
        step = np.linalg.lstsq(A * np.outer(d, d), d * g, rcond=1e-13)[0]
    except np.linalg.LinAlgError:
        return math.inf
    return float(max((d * g) @ step, 0.0))


def levenberg_marquardt(obj: Objective, x: np.ndarray, *, max_iter: int, tol: float,
                        progress: FitProgress, stage: str, lam0: float = 1e-3,
                        columns: np.ndarray | None = None) -> tuple[np.ndarray, int, bool]:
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
    ``columns`` (indices into ``x``) restricts the steps to those entries, the others held
    (the nuisance-first stage of :func:`fit.identify`).

    Returns ``(x, iterations, converged)``."""
    sub = np.arange(np.size(x)) if columns is None else np.asarray(columns, dtype=np.int64)
    out = obj(x)
    lam, nu = lam0, 2.0
    small = 0
    chi2 = float(out["chi2"])
    converged = False
    it = 0
    while it < max_iter:
        A = np.asarray(out["JtJ"])[np.ix_(sub, sub)]
        g = np.asarray(out["Jtr"])[sub]
        if gn_decrease(A, g) < tol and bool(np.all(out["ok"])):
            converged = True
            break
        it += 1
        d = jacobi_scale(A)
        As, gs = A * np.outer(d, d), d * g          # unit diagonal: D = diag(J^T J) -> I
        accepted = floor = False
        for _ in range(12):
            M = As + lam * np.eye(As.shape[0])
            try:
                ds = -d * np.linalg.solve(M, gs)
            except np.linalg.LinAlgError:
                ds = -d * np.linalg.lstsq(M, gs, rcond=None)[0]
            predicted = -(2.0 * g @ ds + ds @ A @ ds)
            dx = np.zeros(np.size(x))
            dx[sub] = ds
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
