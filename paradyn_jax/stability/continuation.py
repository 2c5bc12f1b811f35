"""Pseudo-arclength continuation of steady descents in any replaceable value, with the
eigenvalues along the branch and its folds located exactly (docs/stability-maps.md).

The branch is the curve ``F(x, p) = 0`` of the planar trim residual
(:func:`paradyn_jax.stability.trim_residual`: ``F = (u_dot, w_dot, q_dot)`` at
``x = (u, w, theta)``, ``q = 0``) in the value ``p`` of a :func:`paradyn_jax.replace` name.
It is followed in scaled coordinates ``z = (u / V_ref, w / V_ref, theta, (p - lo) / (hi - lo))``:
a predictor along the unit tangent ``t`` (the null vector of ``dF/dz``, oriented like the
previous one), then Newton on the corrector system

    F(z) = 0,       t . (z - z_pred) = 0

(Keller's pseudo-arclength condition), so that a branch is followed through folds where ``p``
turns back. The nine-state linearisation ``A`` (:func:`paradyn_jax.stability.linearize`) of
every point gives the eigenvalues of its longitudinal and lateral blocks along the branch.

A **fold** (limit point) is where ``det dF/dx = 0`` (a real eigenvalue of the longitudinal
block through zero). It is located by Newton on ``(F(x, p), det dF/dx) = 0``, with
``d det = det tr((dF/dx)^-1 d(dF/dx))`` from the exact second derivatives.

One compiled program serves every name and every algorithm here (:func:`.points.point`): the values
are addressed by their index in the flattened system (:func:`value_index`), so a new name or
a new value is not a new compilation. The loops (Newton, the arclength steps) run on the host
with NumPy; each step is one call of the program (~2 ms).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..errors import ParadynError
from ..system import System
from .equilibrium import _default_tol
from .points import (PLANES, _BLOCKS, _F_ROWS, _X_COLS, check_name, newton_trim, point,
                     with_value)


def start_trim(system: System, alpha_guess_deg=None) -> np.ndarray:
    """``(u, w, theta)`` of the steady descent (:func:`.equilibria.equilibria`, ``u >= 0``)
    nearest ``alpha_guess_deg``; by default the first stable one, else the first glide, else
    vertical descent."""
    from .equilibria import equilibria

    eqs = equilibria(system, both_senses=False)
    if alpha_guess_deg is None:
        stable = [e for e in eqs if e["stable"]]
        glides = [e for e in eqs if e["kind"] == "glide"]
        return (stable or glides or eqs)[0]["x"]
    return min(eqs, key=lambda e: abs(e["alpha_deg"] - float(alpha_guess_deg)))["x"]


# -------------------------------------------------------------- the branch itself ----
def _unit_null(J: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """Unit null vector of the (3, 4) ``J`` (last right singular vector), along ``previous``."""
    t = np.linalg.svd(J)[2][-1]
    return -t if np.dot(t, previous) < 0 else t


def block_eigenvalues(A: np.ndarray) -> dict:
    """Eigenvalues of the longitudinal and lateral blocks of a (9, 9) linearisation (NumPy)."""
    A = np.asarray(A, dtype=float)
    return {plane: np.linalg.eigvals(A[np.ix_(idx, idx)]) for plane, idx in _BLOCKS.items()}


def is_stable(A: np.ndarray) -> bool:
    """Whether every non-neutral eigenvalue of ``A`` has a negative real part (neutral:
    ``|lambda| <= 1e-9 max|A|``: heading, spin and, in a glide, the roll about the axis)."""
    lam = np.linalg.eigvals(np.asarray(A, dtype=float))
    neutral = np.abs(lam) <= 1e-9 * max(float(np.max(np.abs(A))), 1.0)
    return bool(np.all(lam.real[~neutral] < 0))


def _fold_residual(system, name, xp):
    d = point(system, xp[:3], (name,), (xp[3],))
    Fx = d.Fx
    det = np.linalg.det(Fx)
    inv = np.linalg.inv(Fx)
    ddet = [det * np.trace(inv @ d.dA_dx[np.ix_(_F_ROWS, _X_COLS, [k])][..., 0])
            for k in range(3)]
    ddet.append(det * np.trace(inv @ d.dA_dp[np.ix_(_F_ROWS, _X_COLS, [0])][..., 0]))
    G = np.append(d.F, det)
    JG = np.vstack([np.column_stack([Fx, d.Fp(0)]), ddet])
    return G, JG, d


def locate_fold(system: System, name: str, x, p: float, *, max_iter: int = 20) -> dict | None:
    """The fold of equilibria near ``(x, p)``: Newton on ``(F, det dF/dx) = 0`` with exact
    second derivatives; a dict (``value``, ``x``, ``alpha_deg``, ``theta_deg``) or None if it
    does not converge."""
    xp = np.append(np.asarray(x, dtype=float), float(p))
    for _ in range(max_iter):
        G, JG, d = _fold_residual(system, name, xp)
        scale = max(1.0, float(np.max(np.abs(d.Fx))))
        if np.max(np.abs(G[:3])) < 1e-11 and abs(G[3]) < 1e-11 * scale**3:
            break
        xp = xp - np.linalg.solve(JG, G)
        if not np.all(np.isfinite(xp)):
            return None
    else:
        return None
    u, w, theta = xp[:3]
    return {"value": float(xp[3]), "name": name, "x": xp[:3],
            "alpha_deg": float(np.degrees(np.arctan2(abs(u), w))),
            "theta_deg": float(np.degrees(theta)) + 0.0}


def continue_equilibria(system: System, name: str, lo: float, hi: float, *,
                        alpha_guess_deg=None, x0=None, ds: float = 0.03,
                        ds_min: float = 1e-4, ds_max: float = 0.06,
                        max_points: int = 400) -> dict:
    """Follow the steady descent of ``system`` as the value ``name`` goes from ``lo`` to
    ``hi`` (pseudo-arclength; a host loop of one compiled program).

    The start is the trim at ``p = lo`` (from ``x0 = (u, w, theta)`` if given, else
    :func:`paradyn_jax.stability.trim` with ``alpha_guess_deg``); the first step goes towards
    ``hi``. The branch ends when ``p`` leaves ``[lo, hi]``, or after ``max_points``.

    Args:
        system: the :class:`paradyn_jax.System`.
        name: a scalar :func:`paradyn_jax.replace` name (``mu33``, ``Cmq``, ``store_mass``...).
        lo, hi: the range of the value.
        alpha_guess_deg, x0: the start of the first trim.
        ds, ds_min, ds_max: arclength step in the scaled coordinates (``p`` scaled by
            ``hi - lo``, velocities by the speed at the start, ``theta`` in rad); halved
            after a failed corrector, grown by 1.3 after an easy one.
        max_points: most points on the branch.

    Returns:
        dict with ``name``; ``values`` (N,); ``x`` (N, 3) trims ``(u, w, theta)``;
        ``alpha_deg``, ``theta_deg`` (N,); ``eigenvalues`` ``{"longitudinal": (N, 4),
        "lateral": (N, 5)}`` (complex, 1/s); ``stable`` (N,) bool; ``det`` (N,) the fold
        test ``det dF/dx``; ``A`` (N, 9, 9); ``folds`` (:func:`locate_fold` dicts).
    """
    check_name(system, name)
    lo, hi = float(lo), float(hi)
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise ParadynError(f"continuation of {name}: need finite lo < hi, got {lo:g}, {hi:g}")
    if x0 is None:
        x0 = start_trim(with_value(system, name, lo), alpha_guess_deg)
    x, d, ok = newton_trim(system, x0, name, lo)
    if not ok:
        raise ParadynError(f"continuation of {name}: no trim at {name} = {lo:g}")
    speed, span = max(float(np.hypot(x[0], x[1])), 1e-3), hi - lo
    S = np.array([speed, speed, 1.0, span])          # x_p = S * z (+ lo in p)
    tol = _default_tol(jnp.result_type(system.D0, float))

    def unscale(z):
        return z[:3] * S[:3], lo + z[3] * span

    def jac(d):
        return np.column_stack([d.Fx * S[:3], d.Fp(0) * span])

    z = np.append(x / S[:3], 0.0)
    t = _unit_null(jac(d), np.array([0.0, 0.0, 0.0, 1.0]))
    zs, ds_, dets = [z], [d], [np.linalg.det(d.Fx)]
    h = ds
    while len(zs) < max_points:
        zp = z + h * t
        zn, k, conv = zp.copy(), 0, False
        for k in range(1, 10):
            xn, pn = unscale(zn)
            dn = point(system, xn, (name,), (pn,))
            G = np.append(dn.F, np.dot(t, zn - zp))
            if np.max(np.abs(G[:3])) <= tol:
                conv = True
                break
            zn = zn - np.linalg.solve(np.vstack([jac(dn), t]), G)
            if not np.all(np.isfinite(zn)):
                break
        tn = _unit_null(jac(dn), t) if conv else t
        if not conv or np.linalg.norm(zn - z) > 2.5 * h or np.dot(tn, t) < 0.85:
            if h <= ds_min:
                break
            h = max(h / 2, ds_min)
            continue
        z, t = zn, tn
        zs.append(z)
        ds_.append(dn)
        dets.append(np.linalg.det(dn.Fx))
        if k <= 3:
            h = min(1.3 * h, ds_max)
        if not 0.0 <= z[3] <= 1.0:
            break
    Z = np.array(zs)
    X, P = Z[:, :3] * S[:3], lo + Z[:, 3] * span
    As = np.array([e.A for e in ds_])
    eigs = [block_eigenvalues(a) for a in As]
    branch = {
        "name": name, "values": P, "x": X,
        "alpha_deg": np.degrees(np.arctan2(np.abs(X[:, 0]), X[:, 1])),
        "theta_deg": np.degrees(X[:, 2]),
        "eigenvalues": {pl: np.array([e[pl] for e in eigs]) for pl in PLANES},
        "stable": np.array([is_stable(a) for a in As]),
        "det": np.array(dets), "A": As, "folds": [],
    }
    for i in range(len(P) - 1):
        if dets[i] != 0 and np.sign(dets[i]) != np.sign(dets[i + 1]):
            f = locate_fold(system, name, X[i], P[i])
            if f is not None:
                branch["folds"].append(f)
    return branch
