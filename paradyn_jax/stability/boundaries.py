"""Two-parameter stability boundaries: Hopf curves traced by continuation, the fold-of-cycles
curve, the linear stability of the trim over a grid, and the derivative of a boundary point
with respect to any other value (docs/stability-maps.md).

**Hopf curves.** In the plane of two values ``(p1, p2)`` a Hopf point of one block satisfies
``g(p1, p2) = Re lambda(x*(p1, p2), p1, p2) = 0``; its gradient is exact (the trim by the
implicit function theorem, the eigenvalue by ``(V^-1 dA V)_ii``, see :mod:`.hopf`). The
curve is followed by pseudo-arclength in the scaled plane
``s = ((p1 - lo1) / (hi1 - lo1), (p2 - lo2) / (hi2 - lo2))``: the tangent is the gradient
turned by 90 deg, the corrector Newton on ``(g, t . (s - s_pred)) = 0``. Each curve starts
at the Hopf points of a one-parameter branch in ``p1`` and is followed both ways until it
leaves the box.

**Fold of cycles.** The fold of a planar cycle branch in ``p1`` (:func:`.periodic.continue_cycles`)
is traced by continuation in ``(p1, p2)`` (:mod:`.cycle_folds`): each point is located
exactly by Newton on the shooting equations and the bordered singularity condition of the
shooting Jacobian, and the tangent ``dp1*/dp2`` comes from the implicit function theorem.
Between the fold of cycles and a subcritical Hopf point a stable trim and a stable cycle
coexist: which one a release reaches depends on the release angle.

**Derivatives.** :func:`paradyn_jax.stability.hopf_gradient` gives ``dp1*/dq`` of a Hopf
point for any other value ``q`` by the implicit function theorem (``q = p2`` gives the slope
of the Hopf curve); :func:`paradyn_jax.stability.fold_sensitivity` gives it for a fold of
cycles.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParadynError
from ..system import System, value
from .continuation import block_eigenvalues
from .hopf import _block_eig, hopf_points
from .points import check_name, point, with_value


def _trim2(system, x0, names, values, tol=1e-10, max_iter=30):
    """The trim at two values by damped Newton from ``x0``: ``(x, point data, converged)``."""
    x = np.asarray(x0, dtype=float)
    d = point(system, x, names, values)
    for _ in range(max_iter):
        if np.max(np.abs(d.F)) <= tol:
            break
        dx = -np.linalg.solve(d.Fx, d.F)
        speed = np.hypot(x[0], x[1])
        x = x + dx / max(1.0, max(abs(dx[0]), abs(dx[1])) / (0.25 * speed), abs(dx[2]) / 0.1)
        d = point(system, x, names, values)
    return x, d, bool(np.max(np.abs(d.F)) <= 10 * tol)


def _hopf_g(system, names, pv, x, plane, lam):
    """``(Re lambda, grad (2,), lambda, x)`` at the values ``pv`` of ``names``."""
    x, d, ok = _trim2(system, x, names, pv)
    if not ok:
        return None
    lam, d0 = _block_eig(d, plane, lam, 0)
    _, d1 = _block_eig(d, plane, lam, 1)
    return lam.real, np.array([d0.real, d1.real]), complex(lam.real, abs(lam.imag)), x


def trace_hopf_curve(system: System, names: tuple, box: tuple, start: dict, *,
                     ds: float = 0.04, max_points: int = 200) -> dict:
    """The Hopf curve through the Hopf point ``start`` (a dict of
    :func:`paradyn_jax.stability.hopf_points` in ``names[0]``, with ``names[1]`` at its value
    in ``system``) in the box ``((lo1, hi1), (lo2, hi2))``, both ways.

    Returns:
        ``{"names", "plane", "mode", "points": (N, 2), "omega_rad_s": (N,)}``, ordered along
        the curve.
    """
    (lo1, hi1), (lo2, hi2) = box
    span = np.array([hi1 - lo1, hi2 - lo2], dtype=float)
    low = np.array([lo1, lo2], dtype=float)
    plane = start["plane"]
    p2 = float(value(system, names[1]))
    halves = []
    for sense in (1.0, -1.0):
        q = (np.array([start["value"], p2]) - low) / span
        x, lam = np.asarray(start["trim"]["x"], dtype=float), complex(*start["eigenvalue"])
        pts, omegas, t_prev = [], [], None
        for _ in range(max_points):
            r = _hopf_g(system, names, low + q * span, x, plane, lam)
            if r is None:
                break
            g, grad, lam, x = r
            grad_s = grad * span
            t = np.array([-grad_s[1], grad_s[0]]) / np.linalg.norm(grad_s)
            if t_prev is None:
                t = sense * t
            elif np.dot(t, t_prev) < 0:
                t = -t
            pts.append(low + q * span)
            omegas.append(abs(lam.imag))
            if not (np.all(q >= -1e-9) and np.all(q <= 1 + 1e-9)):
                break
            # Predictor, then Newton on (g, t . (q - q_pred)) = 0.
            qp = q + ds * t
            qn, conv = qp.copy(), False
            for _ in range(12):
                r = _hopf_g(system, names, low + qn * span, x, plane, lam)
                if r is None:
                    break
                g, grad, lam_n, x_n = r
                if abs(g) < 1e-11:
                    conv = True
                    break
                J = np.vstack([grad * span, t])
                qn = qn - np.linalg.solve(J, np.array([g, np.dot(t, qn - qp)]))
            if not conv or abs(lam_n.imag) < 1e-8:
                break
            q, x, lam, t_prev = qn, x_n, lam_n, t
        halves.append((pts, omegas))
    (pa, oa), (pb, ob) = halves
    pts = pb[::-1] + pa[1:]
    om = ob[::-1] + oa[1:]
    return {"names": tuple(names), "plane": plane, "mode": start["mode"],
            "points": np.array(pts), "omega_rad_s": np.array(om)}


def hopf_curves(system: System, name1: str, range1: tuple, name2: str, range2: tuple,
                **kw) -> list[dict]:
    """Every Hopf curve in the box ``range1 x range2`` of ``(name1, name2)`` that crosses the
    line ``name2 = `` its value in ``system`` (clipped into ``range2``): the Hopf points of
    the branch in ``name1`` there, each followed by :func:`trace_hopf_curve` (``kw``)."""
    check_name(system, name1)
    check_name(system, name2)
    if name1 == name2:
        raise ParadynError(f"hopf_curves: the two values must differ, got {name1} twice")
    p2 = float(np.clip(float(value(system, name2)), *range2))
    base = with_value(system, name2, p2)
    curves = []
    for h in hopf_points(base, name1, *range1):
        curves.append(trace_hopf_curve(base, (name1, name2), (tuple(range1), tuple(range2)),
                                       h, **kw))
    return curves


def trim_stability_grid(system: System, name1: str, values1, name2: str, values2) -> dict:
    """The linear stability of the trim over a grid of two values (each point: a trim by
    Newton from its neighbour, the eigenvalues of both blocks).

    Returns:
        ``{"names", "values1" (n1,), "values2" (n2,), "max_real_longitudinal" (n2, n1),
        "max_real_lateral" (n2, n1)}``: the largest real part of the oscillatory
        eigenvalues of each block, 1/s (NaN where the trim is not found or no pair
        oscillates).
    """
    from .continuation import start_trim

    v1, v2 = np.asarray(values1, dtype=float), np.asarray(values2, dtype=float)
    lon = np.full((len(v2), len(v1)), np.nan)
    lat = np.full_like(lon, np.nan)
    s0 = with_value(with_value(system, name1, v1[0]), name2, v2[0])
    x_row = start_trim(s0)
    for j, b in enumerate(v2):
        x = x_row
        for i, a in enumerate(v1):
            x, d, ok = _trim2(system, x, (name1, name2), (a, b))
            if not ok:
                x = x_row
                continue
            if i == 0:
                x_row = x
            for plane, out in (("longitudinal", lon), ("lateral", lat)):
                lam = block_eigenvalues(d.A)[plane]
                osc = lam[lam.imag > 1e-7 * (1 + np.abs(lam))]
                if len(osc):
                    out[j, i] = float(np.max(osc.real))
    return {"names": (name1, name2), "values1": v1, "values2": v2,
            "max_real_longitudinal": lon, "max_real_lateral": lat}


def fold_of_cycles_curve(system: System, name1: str, range1: tuple, name2: str, values2,
                         fold: dict, *, config=None, sensitivities=(), ds: float = 0.06,
                         ds_max: float = 0.15, max_points: int = 40,
                         max_monodromy: float = 1e6, log=None) -> dict:
    """The fold of planar cycles in ``name1`` traced by continuation in ``(name1, name2)``
    (:func:`paradyn_jax.stability.cycle_folds.trace_fold_of_cycles`: predictor along the
    tangent ``d name1*/d name2`` of the implicit function theorem, corrector the exact fold
    Newton), from a fold found on ``system``.

    Args:
        system: the :class:`paradyn_jax.System`, with ``name2`` at the start's value.
        name1, range1: the value the branch folds in and its range.
        name2, values2: the second value and its range ``(lo2, hi2)`` (any values: their
            smallest and largest are the range).
        fold: a fold of cycles in ``name1`` on ``system``: an entry of the ``folds`` of
            :func:`paradyn_jax.stability.continue_cycles` (located exactly first), or of
            :func:`paradyn_jax.stability.cycle_folds.locate_cycle_fold`.
        config: the shooting's integration settings (default
            :data:`paradyn_jax.stability.periodic.SHOOTING`).
        sensitivities: other names ``q`` whose ``d name1*/d q`` is given at every point.
        ds, ds_max, max_points: the first and the largest step along the curve in the box
            scaled to the unit square, and the most points each way.
        log: where a line per point goes (None: nowhere).

    Returns:
        ``{"names", "points": (N, 2), "period_s": (N,), "amplitude_deg": (N,), "slope": (N,)
        (d name1*/d name2), "fold_residual": (N,), "x0": (N, 8), "sensitivities":
        {q: (N,)}, "ends"}``, ordered along the curve with ``name2`` increasing.
    """
    from .cycle_folds import trace_fold_of_cycles
    from .periodic import SHOOTING

    config = SHOOTING if config is None else config
    v2 = np.asarray(values2, dtype=float)
    box = (tuple(float(v) for v in range1), (float(np.min(v2)), float(np.max(v2))))
    return trace_fold_of_cycles(system, (name1, name2), box, fold, ds=ds, ds_max=ds_max,
                                max_points=max_points, max_monodromy=max_monodromy,
                                sensitivities=tuple(sensitivities),
                                config=config, log=log)
