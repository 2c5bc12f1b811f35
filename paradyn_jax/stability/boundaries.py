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
is tracked across ``p2``: at each new ``p2`` the previous fold's orbit is corrected onto the
branch and a short continuation either way finds the turning point again (the secant method
on the branch tangent, :mod:`.periodic`). Between the fold of cycles and a subcritical Hopf
point a stable trim and a stable cycle coexist: which one a release reaches depends on the
release angle.

**Derivatives.** :func:`paradyn_jax.stability.hopf_gradient` gives ``dp1*/dq`` of a Hopf
point for any other value ``q`` by the implicit function theorem (``q = p2`` gives the slope
of the Hopf curve).
"""

from __future__ import annotations

import numpy as np

from ..errors import ParadynError
from ..system import System, value
from .continuation import block_eigenvalues
from .points import check_name, point, with_value
from .hopf import _block_eig, hopf_points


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
                         fold: dict, *, config=None) -> dict:
    """The fold of planar cycles in ``name1`` tracked over the values ``values2`` of
    ``name2``, from a fold found on ``system`` (``fold``: an entry of the ``folds`` of
    :func:`paradyn_jax.stability.continue_cycles`, at ``name2`` = its value in ``system``).

    Returns:
        ``{"names", "points": (N, 2), "period_s": (N,), "amplitude_deg": (N,)}``; slices
        where the fold is lost are left out.
    """
    from .periodic import SHOOTING, continue_cycles

    config = SHOOTING if config is None else config
    pts, periods, amps = [], [], []
    v2 = np.asarray(values2, dtype=float)
    p2_0 = float(value(system, name2))
    # Up from the start's value, then down from it again: each fold starts the next.
    for side in (np.sort(v2[v2 >= p2_0]), np.sort(v2[v2 < p2_0])[::-1]):
        current = fold
        for b in side:
            s = with_value(with_value(system, name2, float(b)), name1, current["value"])
            found = None
            for direction in (1, -1):
                try:
                    br = continue_cycles(s, name1, *range1,
                                         (current["x0"], current["period_s"]),
                                         direction=direction, ds=0.02, ds_max=0.04,
                                         max_points=8, config=config)
                except ParadynError:
                    continue
                if br["folds"]:
                    found = br["folds"][0]
                    break
            if found is None:
                break
            pts.append((found["value"], float(b)))
            periods.append(found["period_s"])
            amps.append(found["amplitude_deg"])
            current = found
    order2 = np.argsort([p[1] for p in pts]) if pts else []
    return {"names": (name1, name2), "points": np.array(pts)[order2] if pts else np.zeros((0, 2)),
            "period_s": np.array(periods)[order2] if pts else np.zeros(0),
            "amplitude_deg": np.array(amps)[order2] if pts else np.zeros(0)}
