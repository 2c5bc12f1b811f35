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
- the normalised Fisher information ``S_n = N S N`` (``N = diag(scale)``,
  :func:`fit.parameters.parameter_scale`: log coordinates for ratios and table scales, so a
  unit step is a relative change of 100 %; ``max(|value|, floor)`` for the others), its
  condition number ``lambda_max / lambda_min``, and an identifiability warning when that
  exceeds :data:`COND_LIMIT` or when the worst-determined direction has a relative standard
  deviation ``sqrt(s^2 / lambda_min)`` above :data:`REL_STD_LIMIT`;
- the combination the data cannot separate: the unit eigenvector ``v`` of ``lambda_min``,
  written as a linear combination of the parameter names (:func:`combination_text`, e.g.
  ``0.71 mu11 - 0.70 mu33``: in normalised coordinates, the change of
  ``0.71 ln(mu11) - 0.70 ln(mu33)`` is the least determined, with the standard deviation
  ``sqrt(s^2 / lambda_min)``); reported as weak when that exceeds :data:`WEAK_REL_STD`;
- the standard deviation of every nuisance entry (the full inverse ``s^2 F^-1`` from the same
  factorisation);
- per drop and signal: the rms residual (signal units), the NRMSE fit
  ``100 (1 - |y - yhat| / |y - mean(y)|)`` in percent, and the whiteness of the normalised
  residuals (:func:`whiteness`): the lag-1 autocorrelation over consecutive measured samples
  (about ``N(0, 1/n)`` for white residuals) and the Wald-Wolfowitz runs test of their signs;
  a signal whose lag-1 autocorrelation exceeds ``max(WHITENESS_LIMIT, 4 / sqrt(n))`` shows
  model error (or turbulence) that no parameter value removes.
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from .optimizers import jacobi_scale
from .parameters import ATT, NUISANCE_NAMES, NUISANCE_UNITS, VEL, WIND, parameter_scale
from .problem import Problem
from .result import DropFit

#: Condition number of the normalised Fisher information of the free physical parameters
#: above which the free set is reported as not identifiable.
COND_LIMIT = 1.0e10
#: Relative standard deviation (std / scale, scale = |value| or 1 in log coordinates) of the
#: worst-determined combination above which the free set is reported as not identifiable.
REL_STD_LIMIT = 0.5
#: ... and above which that combination is reported as poorly determined (a warning).
WEAK_REL_STD = 0.1
#: Lag-1 autocorrelation of a signal's normalised residuals above which (or above
#: ``4 / sqrt(n)``, whichever is larger) they are reported as not white.
WHITENESS_LIMIT = 0.2


def least_determined(Sn: np.ndarray) -> tuple[np.ndarray, float, float, np.ndarray]:
    """``(eigenvalues (ascending), condition number, 1 / sqrt(lambda_min), unit eigenvector
    of lambda_min)`` of a normalised Fisher information ``Sn`` (P, P): the eigenvector's
    largest component positive; ``inf`` where ``lambda_min <= 0``."""
    eig, vecs = np.linalg.eigh(0.5 * (Sn + Sn.T))
    lam_min, lam_max = float(eig[0]), float(eig[-1])
    if lam_max <= 0 or not math.isfinite(lam_max) or lam_min <= lam_max * 1e-300:
        cond = math.inf
    else:
        cond = lam_max / lam_min
    worst = math.inf if lam_min <= 0 else 1.0 / math.sqrt(lam_min)
    weak = vecs[:, 0].copy()
    if weak[np.argmax(np.abs(weak))] < 0:
        weak = -weak
    return eig, cond, worst, weak


def poorly_determined_warning(weak_text: str, rel_std: float) -> str:
    """The warning of a free set whose least-determined combination ``weak_text`` has the
    relative standard deviation ``rel_std`` above :data:`WEAK_REL_STD`."""
    return (f"poorly determined: the data hardly separate {weak_text} (relative standard "
            f"deviation {rel_std:.3g}); fix one of them or add drops")


def std_and_correlation(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Standard deviations and the correlation matrix of a covariance ``C`` (P, P); a
    correlation with a zero standard deviation is 0, the diagonal 1."""
    std = np.sqrt(np.maximum(np.diag(C), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = C / np.outer(std, std)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    return std, corr


def parameter_statistics(problem: Problem, x: np.ndarray, out: Mapping) -> dict:
    """The statistics of the module docstring at the internal point ``x`` from
    :meth:`fit.problem.Problem.evaluate`'s ``out`` over the whole record.

    Returns a dict: ``chi2``, ``n`` (active samples), ``s2`` (reduced chi2), ``dof``,
    ``cov``, ``std``, ``corr`` (physical parameters; NaN where not determined), ``cond``,
    ``worst_rel_std``, ``identifiable``, ``values`` (name -> physical value),
    ``fisher_normalised`` (P, P) ``S_n``, ``eigenvalues`` (P,, ascending), ``weak_direction``
    (P,) the unit eigenvector of the smallest (largest component positive),
    ``weak_combination`` (its text), ``weakly_determined`` (bool) and ``nuisance_std``
    (n_x - P,) the standard deviations of the nuisance entries in the order of ``x``."""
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
    del J
    R22 = R[p - P:, p - P:]
    Ss = R22.T @ R22
    S = Ss / np.outer(d[:P], d[:P])
    values = problem.physical(x)
    scale = np.array([parameter_scale(s, values[s.name]) for s in problem.specs])
    Sn = S * np.outer(scale, scale)
    eig, cond, worst, weak = least_determined(Sn)
    worst_rel_std = math.inf if math.isinf(worst) else worst * math.sqrt(s2)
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
        std, corr = std_and_correlation(C)
    else:
        C = np.full((P, P), np.nan)
        std = np.full(P, np.nan)
        corr = np.full((P, P), np.nan)
    return {"chi2": chi2, "n": n, "s2": s2, "dof": dof, "cov": C, "std": std, "corr": corr,
            "cond": cond, "worst_rel_std": worst_rel_std, "identifiable": identifiable,
            "values": values, "fisher_normalised": Sn, "eigenvalues": eig,
            "weak_direction": weak,
            "weak_combination": combination_text(problem.names, weak),
            "weakly_determined": not worst_rel_std <= WEAK_REL_STD,
            "nuisance_std": _nuisance_std(R, d[order][:p - P], p - P, s2)}


def _nuisance_std(R: np.ndarray, d: np.ndarray, m: int, s2: float) -> np.ndarray:
    """Standard deviations (m,) of the first ``m`` (nuisance) columns from the triangular
    factor ``R`` of the scaled Jacobian (``d`` their scales): the diagonal of
    ``s^2 (R^T R)^-1``, NaN where the factor is singular."""
    if m == 0:
        return np.zeros(0)
    try:
        Rinv = np.linalg.inv(R)
        var = np.sum(Rinv[:m] ** 2, axis=1)
    except np.linalg.LinAlgError:
        var = np.full(m, np.nan)
    var = np.where(np.isfinite(var), var, np.nan)
    return np.sqrt(s2 * var) * d


def combination_text(names, v, digits: int = 2, floor: float = 0.005) -> str:
    """A readable linear combination of ``names`` with the coefficients ``v``: terms in the
    order of ``names``, coefficients rounded to ``digits``, those below ``floor`` left out
    (``combination_text(["mu11", "mu33"], [0.707, -0.704])`` is ``"0.71 mu11 - 0.70 mu33"``).
    """
    terms = []
    for name, c in zip(names, np.asarray(v, dtype=np.float64)):
        if not math.isfinite(c) or abs(c) < floor:
            continue
        text = f"{abs(c):.{digits}f} {name}"
        if not terms:
            terms.append(text if c >= 0 else f"-{text}")
        else:
            terms.append(("+ " if c >= 0 else "- ") + text)
    return " ".join(terms) if terms else "0"


def lag1_autocorrelation(r: np.ndarray) -> float:
    """``sum r_i r_{i+1} / sum r_i^2`` of a series (about ``N(0, 1/n)`` for white noise; not
    centred: a residual with a mean is not white either); NaN for fewer than 3 samples."""
    r = np.asarray(r, dtype=np.float64)
    den = float(np.sum(r**2))
    if r.size < 3 or den == 0.0:
        return math.nan
    return float(np.sum(r[1:] * r[:-1]) / den)


def runs_z(r: np.ndarray) -> float:
    """The Wald-Wolfowitz runs test of the signs of ``r``: ``(runs - mean) / std`` under
    independence (about N(0, 1) for white residuals; strongly negative: too few sign changes,
    correlated residuals). NaN when one sign is missing."""
    s = np.asarray(r, dtype=np.float64) > 0
    n1, n2 = int(s.sum()), int((~s).sum())
    n = n1 + n2
    if n1 == 0 or n2 == 0:
        return math.nan
    runs = 1 + int(np.count_nonzero(s[1:] != s[:-1]))
    mean = 1.0 + 2.0 * n1 * n2 / n
    var = 2.0 * n1 * n2 * (2.0 * n1 * n2 - n) / (n**2 * (n - 1)) if n > 1 else 0.0
    return float((runs - mean) / math.sqrt(var)) if var > 0 else math.nan


def whiteness(r: np.ndarray) -> dict:
    """The whiteness of one signal's normalised residuals ``r`` (N,) or (N, 3), NaN where not
    measured: per column over its measured samples in time order, ``lag1``
    (:func:`lag1_autocorrelation`), ``runs_z`` (:func:`runs_z`), ``n`` and ``white``
    (``lag1 <= max(WHITENESS_LIMIT, 4 / sqrt(n))``). Numbers for a (N,) signal, lists of
    3 for a (N, 3) one."""
    r = np.asarray(r, dtype=np.float64)
    cols = [r] if r.ndim == 1 else [r[:, c] for c in range(r.shape[1])]
    lag1, runs, count, white = [], [], [], []
    for c in cols:
        c = c[np.isfinite(c)]
        a = lag1_autocorrelation(c)
        lag1.append(a)
        runs.append(runs_z(c))
        count.append(int(c.size))
        limit = max(WHITENESS_LIMIT, 4.0 / math.sqrt(max(c.size, 1)))
        white.append(not a > limit)
    if r.ndim == 1:
        return {"lag1": lag1[0], "runs_z": runs[0], "n": count[0], "white": white[0]}
    return {"lag1": lag1, "runs_z": runs, "n": count, "white": white}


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


def drop_fits(problem: Problem, x: np.ndarray, out: Mapping,
              stats: Mapping | None = None) -> list[DropFit]:
    """The :class:`fit.result.DropFit` of each drop at ``x`` (``out`` as for
    :func:`parameter_statistics`, ``stats`` its result for the nuisance standard
    deviations): residuals in the signals' units (wrapped as
    :func:`fit.signals.signal_residual` wraps them), rms, NRMSE fit, whiteness,
    predictions, and the free nuisance entries with their standard deviations."""
    r = np.asarray(out["r"])
    oks = dict(zip(problem.drop_order(), np.asarray(out["ok"], bool)))
    stats = stats or {}
    nstd = stats.get("nuisance_std")
    fits = []
    blocks = dict(problem.row_blocks())
    for k, p in enumerate(problem.drops):
        rows = blocks[k]
        rk = problem.unpack_rows(k, r[rows])
        pred = problem.predictions(out, k)
        rms, pct, measured, resid, white = {}, {}, {}, {}, {}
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
            white[name] = whiteness(np.where(np.isfinite(y), rk[name], np.nan))
        eta = problem.nuisance(x, k)
        nuisance = {}
        cols = problem.nuisance_columns[k] - problem.n_phys
        for j, c in zip(np.flatnonzero(p.free), cols):
            s = float(nstd[c]) if nstd is not None and c < len(nstd) else math.nan
            nuisance[NUISANCE_NAMES[j]] = {"value": float(eta[j]), "std": s,
                                           "units": NUISANCE_UNITS[j]}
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
                            ok=bool(oks[k]), notes=list(p.notes), whiteness=white,
                            nuisance=nuisance))
    return fits
