"""Folds of planar cycles located exactly, their derivatives by the implicit function theorem,
and the fold-of-cycles curve in two values traced by continuation (docs/stability-maps.md,
"Folds of cycles").

**The fold.** A planar cycle of :mod:`.periodic` solves the shooting equations
``G(y, p) = (phi_T(x0) - x0, q(x0))[S] = 0`` in ``y = (x0[S], T)`` (S: the planar states
``(u, w, q, theta)``). Its Jacobian is

    J = [M - I, f(phi_T(x0)); e_q^T, 0]        ((n + 1) x (n + 1), n = 4)

A fold of cycles (the branch turns back in ``p``) is where ``J`` is singular. Its exact
location is Newton on the minimally augmented system in ``(x0[S], T, p)``:

    G(y, p) = 0,     g(y, p) = 0,     [J b; c^T 0] [v; g] = [0; 1]

with the bordering vectors ``b``, ``c`` the left and right singular vectors of the smallest
singular value of ``J`` at the start (the bordered matrix is then regular near the fold, and
``g = 0`` exactly where ``J`` is singular). ``G``'s derivatives are those of the variational
solve of :func:`.periodic._flow_np`; ``g``'s are ``dg = -w^T dJ v`` with ``w`` from the
transposed bordered system, ``dJ`` by forward differences of ``J`` (the second variational
equations are not integrated: the step is then nearly, not exactly, Newton's, and the root
is the same). ``J`` is scaled by the cycle's speed, rate and period before the singular
vectors are taken.

**Its derivative.** Along the fold, ``J dy + G_p dp + G_q dq = 0`` for any other value ``q``;
``w``, the left null vector of ``J``, removes ``dy``:

    d p*/d q = -(w . G_q) / (w . G_p)

``G_q = (d phi_T / d q)[S], 0`` is one more variational solve with ``q`` as its value.

**The curve.** In the plane of two values the folds form a curve; its tangent is
``(d p1*/d p2, 1)``. It is traced in the box scaled to the unit square: the predictor steps
along the tangent (the cycle moved by the least-squares solution of
``J dy = -(G_p1 dp1 + G_p2 dp2)``), and the corrector is the fold Newton above with the
value that moves faster along the tangent held at its predicted value and the other free.
The step halves when the corrector fails, lands far from the prediction or turns the
tangent by more than about 25 deg, and grows by 1.3 after an easy step.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParadynError, SolveError
from ..solver_config import SolverConfig
from ..system import System, value
from .periodic import (
    PLANAR,
    SHOOTING,
    _amplitude_deg,
    _flow_np,
    _shoot_system,
)
from .points import check_name, with_value

#: Relative step of the forward differences of ``J`` (in the scaled unknowns).
_FD_STEP = 1e-6


def _scales(x0: np.ndarray, T: float, p: float):
    """Typical sizes of ``x0[S]`` (speed, speed, 0.3 * 2 pi / T, 0.3 rad), of ``T`` and of
    ``p``: the unknowns and the rows of ``G`` are divided by them."""
    speed = float(np.hypot(x0[0], x0[2]))
    sx = np.array([speed, speed, 0.3 * 2 * np.pi / T, 0.3])
    return sx, float(T), max(abs(float(p)), 1e-3)


class _Scaled:
    """The shooting equations of one cycle in scaled unknowns ``z = (x0[S] / sx, T / sT,
    p / sp)``: rows of ``G`` divided by ``(sx, sx[q])``, ``J_s = D_r^-1 J D_c``."""

    def __init__(self, system, name, x0, T, p, config):
        self.system, self.name, self.config = system, name, config
        self.S = np.array(PLANAR)
        self.sx, self.sT, self.sp = _scales(x0, T, p)
        self.Dr = np.append(self.sx, self.sx[2])
        self.Dc = np.append(self.sx, self.sT)

    def to_z(self, x0, T, p):
        return np.concatenate([np.asarray(x0)[self.S] / self.sx, [T / self.sT, p / self.sp]])

    def from_z(self, z):
        x = np.zeros(8)
        x[self.S] = z[:4] * self.sx
        return x, float(z[4] * self.sT), float(z[5] * self.sp)

    def evaluate(self, z):
        """``(flow, G_s (5,), J_s (5, 5), G_p,s (5,))`` at ``z``."""
        x, T, p = self.from_z(z)
        fl = _flow_np(self.system, x, T, self.name, p, self.config, planar_only=True)
        if not (fl.ok and np.all(np.isfinite(fl.M))):
            raise SolveError(f"fold of cycles: the solve over one period failed at "
                             f"{self.name} = {p:.6g}, T = {T:.4g} s")
        R, J, _S = _shoot_system(x, T, fl, True)
        Gp = np.append(fl.dp[self.S], 0.0)
        return fl, R / self.Dr, J * self.Dc / self.Dr[:, None], Gp * self.sp / self.Dr


def _bordered(Js, b, c):
    """``(v, g, w)``: ``[J b; c^T 0][v; g] = [0; 1]`` and ``[J^T c; b^T 0][w; h] = [0; 1]``."""
    n = Js.shape[0]
    B = np.zeros((n + 1, n + 1))
    B[:n, :n], B[:n, n], B[n, :n] = Js, b, c
    rhs = np.zeros(n + 1)
    rhs[n] = 1.0
    vg = np.linalg.solve(B, rhs)
    wh = np.linalg.solve(B.T, rhs)
    return vg[:n], float(vg[n]), wh[:n]


def locate_cycle_fold(system: System, name: str, guess: dict, *,
                      config: SolverConfig = SHOOTING, tol: float = 1e-11,
                      tol_shooting: float = 1e-10, step_tol: float = 1e-7,
                      max_iter: int = 12) -> dict:
    """A fold of planar cycles in ``name`` located exactly: Newton on the shooting equations,
    the phase condition and the bordered singularity condition ``g = 0`` in
    ``(x0[S], T, name)`` (see the module's docstring).

    Args:
        system: the :class:`paradyn_jax.System` (``name`` is set to the fold's value; the
            other values stay as they are).
        name: a scalar :func:`paradyn_jax.replace` name, the value the branch folds in.
        guess: a fold estimate with ``value``, ``period_s`` (s) and ``x0`` (8,) (an entry of
            the ``folds`` of :func:`paradyn_jax.stability.continue_cycles`, the secant
            estimate of the turning point, or a fold of another system nearby).
        config: the shooting's integration settings.
        tol: convergence of the scaled residuals of ``G`` and of ``g``.
        tol_shooting, step_tol: or convergence when the scaled residual of ``G`` is below
            ``tol_shooting`` and the last scaled Newton step below ``step_tol`` (``g``,
            built from the monodromy, holds the integration's noise, about 1e-8, which
            moves the cycle along the branch by about as much while the value, quadratic
            in that move at a fold, has settled).
        max_iter: most Newton steps.

    Returns:
        dict: ``name``, ``value`` (the value at the fold), ``period_s`` (s),
        ``amplitude_deg`` (half the peak-to-peak of theta, deg), ``x0`` (8,) (the reduced
        start, a turning point of theta), ``floquet_multipliers`` (the planar four: two at
        1 at a fold), ``fold_residual`` (``|g|``, the singularity condition),
        ``shooting_residual`` (max-norm of ``G``, state units), ``smallest_singular_value``
        (of the scaled ``J``), ``iterations``, ``left_null_vector`` (5,) (``w`` of ``J``
        in the rows of ``G``, unscaled), ``w_dot_dp`` (``w . G_p``, the denominator of
        :func:`fold_sensitivity`), ``monodromy_max`` (the largest entry of the planar
        monodromy; the flow's step size follows the planar block only, see
        :func:`.periodic._error_weight`), ``shooting_jacobian`` (5, 5) ``J`` and
        ``shooting_dp`` (5,) ``G_p``.

    Raises:
        SolveError: when the solve fails or Newton does not converge.
    """
    check_name(system, name)
    x0, T, p = np.asarray(guess["x0"], dtype=float).copy(), float(guess["period_s"]), \
        float(guess["value"])
    x0[[1, 3, 5, 7]] = 0.0
    eq = _Scaled(system, name, x0, T, p, config)
    z = eq.to_z(x0, T, p)
    fl, Gs, Js, Gps = eq.evaluate(z)
    U, _sig, Vt = np.linalg.svd(Js)
    b, c = U[:, -1], Vt[-1]
    res, last_step = np.inf, np.inf
    for k in range(max_iter + 1):
        v, g, w = _bordered(Js, b, c)
        res = max(float(np.max(np.abs(Gs))), abs(g))
        # Converged when G and g vanish, or when G does and the last step was at the
        # noise of the integration (g carries it: about 1e-8 here, while p has settled).
        if res <= tol or (np.max(np.abs(Gs)) <= tol_shooting and last_step <= step_tol):
            break
        if k == max_iter:
            raise SolveError(f"fold of cycles in {name}: Newton did not converge in "
                             f"{max_iter} steps (residual {res:.3g})")
        # dg/dz_j = -w^T (dJ/dz_j) v, dJ by forward differences of the variational solve;
        # kept (a chord step) once the steps are short.
        if k == 0 or last_step > 1e-3:
            dg = np.zeros(6)
        for j in range(6 if k == 0 or last_step > 1e-3 else 0):
            zj = z.copy()
            h = _FD_STEP * max(1.0, abs(z[j]))
            zj[j] += h
            _f, _G, Jj, _Gp = eq.evaluate(zj)
            dg[j] = -w @ ((Jj - Js) @ v) / h
        A = np.vstack([np.column_stack([Js, Gps]), dg])
        dz = np.linalg.solve(A, -np.append(Gs, g))
        # Keep the step modest (a tenth of the scaled unknowns' size): the start is a
        # secant estimate close to the fold, and a long step leaves the branch.
        dz = dz / max(1.0, np.max(np.abs(dz)) / 0.1)
        z = z + dz
        last_step = float(np.max(np.abs(dz)))
        fl, Gs, Js, Gps = eq.evaluate(z)
    x, T, p = eq.from_z(z)
    v, g, w = _bordered(Js, b, c)
    mult = np.linalg.eigvals(fl.M[np.ix_(eq.S, eq.S)])
    w_rows = w / eq.Dr                      # w . G = w_s . (G / D_r)
    return {"name": name, "value": p, "period_s": T, "amplitude_deg": _amplitude_deg(fl.ys),
            "x0": x, "floquet_multipliers": mult[np.argsort(-np.abs(mult))],
            "fold_residual": abs(g),
            "shooting_residual": float(np.max(np.abs(Gs * eq.Dr))),
            "smallest_singular_value": float(np.linalg.svd(Js, compute_uv=False)[-1]),
            "iterations": k, "left_null_vector": w_rows,
            "monodromy_max": float(np.max(np.abs(fl.M[np.ix_(eq.S, eq.S)]))),
            "shooting_jacobian": Js * eq.Dr[:, None] / eq.Dc,
            "shooting_dp": np.append(fl.dp[eq.S], 0.0),
            "w_dot_dp": float(w_rows @ np.append(fl.dp[eq.S], 0.0))}


def _dG_dq(system, fold, name1, other, config) -> np.ndarray:
    """``G_q`` (5,) at ``fold``: one variational solve with ``other`` as its value."""
    s = with_value(system, name1, fold["value"])
    fl = _flow_np(s, fold["x0"], fold["period_s"], other, float(value(s, other)), config,
                  planar_only=True)
    if not fl.ok:
        raise SolveError(f"fold sensitivity: the solve over one period failed ({other})")
    return np.append(fl.dp[np.array(PLANAR)], 0.0)


def _w_dot_dq(system, fold, name1, other, config) -> float:
    return float(np.asarray(fold["left_null_vector"]) @ _dG_dq(system, fold, name1, other,
                                                                config))


def fold_sensitivity(system: System, fold: dict, name1: str, other: str, *,
                     config: SolverConfig = SHOOTING) -> float:
    """The derivative of a fold of cycles' value in ``name1`` with respect to another value,
    by the implicit function theorem: ``d p1*/d q = -(w . G_q) / (w . G_p1)`` (``w`` the
    left null vector of the shooting Jacobian at the fold).

    Args:
        system: the system the fold was located on (:func:`locate_cycle_fold`).
        fold: its result.
        name1: the value the fold is in (``fold["name"]``).
        other: any other scalar :func:`paradyn_jax.replace` name ``q``.
        config: the shooting's integration settings.

    Returns:
        ``d p1*/d q`` in the units of ``name1`` per unit of ``other``.
    """
    check_name(system, other)
    if other == name1:
        raise ParadynError(f"fold_sensitivity: {other} is the fold's own value")
    if fold.get("name", name1) != name1:
        raise ParadynError(f"fold_sensitivity: the fold is in {fold['name']}, not {name1}")
    return -_w_dot_dq(system, fold, name1, other, config) / fold["w_dot_dp"]


def fold_sensitivities(system: System, fold: dict, others, *,
                       config: SolverConfig = SHOOTING) -> dict:
    """:func:`fold_sensitivity` of ``fold`` (in ``fold["name"]``) for each name of
    ``others`` that ``system`` has and that is not the fold's own: ``{name: d p*/d name}``."""
    from ..system import scalar_names

    known = set(scalar_names(system))
    name1 = fold["name"]
    return {q: fold_sensitivity(system, fold, name1, q, config=config)
            for q in others if q in known and q != name1}


def _in_name1(system, names, fold, free, config):
    """A fold located in ``names[free]`` as a fold in ``names[0]`` (the same cycle and ``w``:
    only ``w . G_p`` changes), with its point ``(p1, p2)``, the slope ``d p1*/d p2`` and
    ``G_p2``."""
    other = names[1 - free]
    G_other = _dG_dq(system, fold, names[free], other, config)
    G = {names[free]: np.asarray(fold["shooting_dp"]), other: G_other}
    w = np.asarray(fold["left_null_vector"])
    # w . G_p1 dp1 + w . G_p2 dp2 = 0 along the curve.
    slope = -float(w @ G[names[1]]) / float(w @ G[names[0]])
    pv = {names[free]: fold["value"], other: float(value(system, other))}
    f1 = dict(fold, name=names[0], value=pv[names[0]], shooting_dp=G[names[0]],
              w_dot_dp=float(w @ G[names[0]]))
    return f1, np.array([pv[names[0]], pv[names[1]]]), slope, G[names[1]]


def trace_fold_of_cycles(system: System, names: tuple, box: tuple, fold: dict, *,
                         ds: float = 0.06, ds_min: float = 0.004, ds_max: float = 0.15,
                         max_points: int = 40, sensitivities=(), max_monodromy: float = 1e6,
                         config: SolverConfig = SHOOTING, log=None) -> dict:
    """The fold-of-cycles curve through ``fold`` in the plane of ``names = (name1, name2)``,
    traced by continuation both ways until it leaves the box (see the module's docstring).

    Args:
        system: the :class:`paradyn_jax.System` with ``name2`` at the start's value.
        names: ``(name1, name2)``; the fold is in ``name1``.
        box: ``((lo1, hi1), (lo2, hi2))``.
        fold: a fold of cycles in ``name1`` on ``system``: located
            (:func:`locate_cycle_fold`) or an estimate (``value``, ``period_s``, ``x0``),
            which is located first.
        ds, ds_min, ds_max: the step along the curve in the box scaled to the unit square.
        max_points: most points each way.
        sensitivities: other names ``q`` whose ``d name1*/d q`` is computed at every point.
        max_monodromy: the curve ends at a point whose planar monodromy has a larger
            entry (the cycle is then too unstable in the plane for single shooting). The
            lateral block, which grows by orders of magnitude where the planar cycle is
            strongly unstable laterally (the release's cycle as ``mu11`` falls towards 0),
            does not steer the flow's step size here (:func:`.periodic._error_weight`).
        config: the shooting's integration settings.
        log: where a line per point goes (None: nowhere).

    Returns:
        dict: ``names``; ``points`` (N, 2) ``(name1, name2)`` along the curve, ``name2``
        increasing from the start's end; ``period_s`` (N,), s; ``amplitude_deg`` (N,), deg;
        ``slope`` (N,) ``d name1*/d name2``; ``fold_residual`` (N,); ``x0`` (N, 8);
        ``sensitivities``: ``{q: (N,)}`` of ``d name1*/d q``; ``ends``: why the curve ends
        at its first and at its last point (``"box"``, ``"monodromy"``, ``"corrector"`` or
        ``"max_points"``).
    """
    name1, name2 = names
    check_name(system, name1)
    check_name(system, name2)
    if name1 == name2:
        raise ParadynError(f"fold of cycles curve: the two values must differ, got {name1} "
                           "twice")
    (lo1, hi1), (lo2, hi2) = box
    low = np.array([lo1, lo2], dtype=float)
    span = np.array([hi1 - lo1, hi2 - lo2], dtype=float)
    if "w_dot_dp" not in fold:
        fold = locate_cycle_fold(system, name1, fold, config=config)
    start = _in_name1(system, names, fold, 0, config)
    S = np.array(PLANAR)
    halves = []
    for sense in (1.0, -1.0):
        f, p, slope, G2 = start
        recs = [(f, p, slope)]
        t_prev = None
        h = ds
        end = "max_points"
        while len(recs) < max_points:
            if f["monodromy_max"] > max_monodromy:
                end = "monodromy"
                break
            q = (p - low) / span
            t = np.array([slope * span[1] / span[0], 1.0])
            t /= np.linalg.norm(t)
            t = sense * t if t_prev is None else (t if t @ t_prev >= 0 else -t)
            if not (np.all(q >= -1e-9) and np.all(q <= 1 + 1e-9)):
                end = "box"
                break
            held = 0 if abs(t[0]) > abs(t[1]) else 1    # the faster-moving value is held
            free = 1 - held
            q_pred = q + h * t
            last = False
            if not 0.0 <= q_pred[held] <= 1.0:          # end exactly on the box's edge
                edge = float(np.clip(q_pred[held], 0.0, 1.0))
                if abs(edge - q[held]) < 1e-9:
                    end = "box"
                    break
                q_pred = q + (edge - q[held]) / t[held] * t
                last = True
            p_pred = low + q_pred * span
            # Move the cycle along: J dy = -(G_p1 dp1 + G_p2 dp2), least squares in the
            # scaled unknowns (the component along the null vector is left at zero).
            sx, sT, _sp = _scales(f["x0"], f["period_s"], p[0])
            Dr, Dc = np.append(sx, sx[2]), np.append(sx, sT)
            dp = p_pred - p
            rhs = -(np.asarray(f["shooting_dp"]) * dp[0] + G2 * dp[1]) / Dr
            Js = np.asarray(f["shooting_jacobian"]) * Dc / Dr[:, None]
            dy = np.linalg.lstsq(Js, rhs, rcond=None)[0] * Dc
            x_pred = np.asarray(f["x0"], dtype=float).copy()
            x_pred[S] += dy[:4]
            guess = {"value": p_pred[free], "period_s": f["period_s"] + dy[4], "x0": x_pred}
            s_held = with_value(with_value(system, names[held], p_pred[held]),
                                names[free], p_pred[free])
            try:
                fn = locate_cycle_fold(s_held, names[free], guess, config=config)
                fn1, pn, slope_n, G2n = _in_name1(s_held, names, fn, free, config)
                ok = True
            except (SolveError, np.linalg.LinAlgError):
                ok = False
            if ok:
                qn = (pn - low) / span
                tn = np.array([slope_n * span[1] / span[0], 1.0])
                tn /= np.linalg.norm(tn)
                tn = tn if tn @ t >= 0 else -tn
                # Refuse a corrector that lands far from the prediction, turns the tangent
                # sharply or changes the period much (it has found another fold).
                ok = (np.linalg.norm(qn - q_pred) <= 0.3 * h and tn @ t >= 0.9
                      and abs(fn["period_s"] - guess["period_s"]) <= 0.05 * f["period_s"])
            if not ok:
                if h <= ds_min:
                    end = "corrector"
                    break
                h = max(h / 2, ds_min)
                continue
            if not (np.all(qn >= -1e-9) and np.all(qn <= 1 + 1e-9)):
                end = "box"
                break
            f, p, slope, G2, t_prev = fn1, pn, slope_n, G2n, t
            recs.append((f, p, slope))
            if log is not None:
                log(f"  fold of cycles at ({name1}, {name2}) = ({p[0]:.6f}, {p[1]:.6f}): "
                    f"|g| {f['fold_residual']:.1e} after {f['iterations']} Newton steps")
            if fn["iterations"] <= 3:
                h = min(1.3 * h, ds_max)
            if last:
                end = "box"
                break
        halves.append((recs, end))
    (a, end_a), (b, end_b) = halves
    recs, ends = b[::-1] + a[1:], (end_b, end_a)
    if len(recs) > 1 and recs[-1][1][1] < recs[0][1][1]:
        recs, ends = recs[::-1], ends[::-1]
    out_sens = {q: [] for q in sensitivities if q not in names}
    for f, p, _slope in recs:
        s = with_value(with_value(system, name1, p[0]), name2, p[1])
        for q, column in out_sens.items():
            column.append(fold_sensitivity(s, f, name1, q, config=config))
    return {"names": (name1, name2), "points": np.array([r[1] for r in recs]),
            "period_s": np.array([r[0]["period_s"] for r in recs]),
            "amplitude_deg": np.array([r[0]["amplitude_deg"] for r in recs]),
            "slope": np.array([r[2] for r in recs]),
            "fold_residual": np.array([r[0]["fold_residual"] for r in recs]),
            "x0": np.array([r[0]["x0"] for r in recs]),
            "sensitivities": {q: np.array(v) for q, v in out_sens.items()},
            "ends": ends}
