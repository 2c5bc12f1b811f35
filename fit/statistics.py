"""What the data say about the estimate: covariance, identifiability and per-drop fits.

At the optimum ``x*`` (internal coordinates, Jacobian ``J = dr/dx``):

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
from typing import Mapping

import numpy as np

from .optimizers import jacobi_scale
from .parameters import ATT, VEL, WIND, parameter_scale
from .problem import Problem
from .result import DropFit

#: Condition number of the normalised Fisher information of the free physical parameters
#: above which the free set is reported as not identifiable.
COND_LIMIT = 1.0e10
#: Relative standard deviation (std / scale, scale = |value| or 1 in log coordinates) of the
#: worst-determined combination above which the free set is reported as not identifiable.
REL_STD_LIMIT = 0.5


def parameter_statistics(problem: Problem, x: np.ndarray, out: Mapping) -> dict:
    """The statistics of the module docstring at the internal point ``x`` from
    :meth:`fit.problem.Problem.evaluate`'s ``out`` over the whole record.

    Returns a dict: ``chi2``, ``n`` (active samples), ``s2`` (reduced chi2), ``dof``,
    ``cov``, ``std``, ``corr`` (physical parameters; NaN where not determined), ``cond``,
    ``worst_rel_std``, ``identifiable`` and ``values`` (name -> physical value)."""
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
    d = jacobi_scale(np.asarray(out["JtJ"]))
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


def nrmse_fit(y: np.ndarray, d: np.ndarray) -> float:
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


def drop_fits(problem: Problem, x: np.ndarray, out: Mapping) -> list[DropFit]:
    """The :class:`fit.result.DropFit` of each drop at ``x`` (``out`` as for
    :func:`parameter_statistics`): residuals in the signals' units (wrapped as
    :func:`fit.signals.signal_residual` wraps them), rms, NRMSE fit, predictions."""
    r = np.asarray(out["r"])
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
            pct[name] = nrmse_fit(y, d)
            chi2_k += float(np.sum(rk[name][np.isfinite(y)] ** 2))
            n_k += int(np.isfinite(y).sum())
        eta = problem.nuisance(x, k)
        if p.initial_from == "file":
            init = "file, refined" if p.free[ATT.start:VEL.stop].any() else "file"
        else:
            init = "estimated"
        fits.append(DropFit(label=p.label, file=p.file, names=p.names, rms=rms,
                            fit_percent=pct, chi2=chi2_k, n=n_k,
                            initial_state=problem.initial_state(x, k), initial_from=init,
                            wind_ned=eta[WIND].copy(), wind_fitted=bool(p.free[WIND].any()),
                            time=p.time, measured=measured, predicted=pred, residuals=resid,
                            sigma={n: p.sigma[n].tolist() if p.sigma[n].size > 1
                                   else float(p.sigma[n][0]) for n in p.names},
                            ok=bool(oks[k]), notes=list(p.notes)))
    return fits
