"""A hand-specialised Numba Dormand-Prince 5(4) kernel of the sweep: the fastest a compiled
scalar loop does the benchmark's work, the bar ``pj.sweep`` is held to (``bench_sweep.py``).

:func:`build` reads one base :class:`paradyn_jax.System` and compiles a kernel for it in
which everything but the swept ``mu11``, ``mu33`` and ``theta0`` is a compile-time
constant (closed over, so LLVM folds the zero terms of the base away: ``z_cp = 0``, no
wind, ``mu15 = mu66 = 0`` for the benchmark parachute). It does the work of
``numba_model.run_cases`` (docs/model.md sections 1-7 and 9) without its generality:

- the generalised mass matrix ``M_B + A`` (docs/model.md section 3) is inverted in closed
  form once per case (its lateral 2x2 blocks share one determinant), not per step;
- the PCHIP tables (section 6) are constant per-piece cubic coefficients, ``C_T`` and
  ``C_N`` side by side, found by a direct lookup in a uniform grid of cells no wider than the
  narrowest piece (one table read and at most one comparison, no search);
- the angle of attack by Cephes' arctangent inline (:func:`atan2_upper`, within 2 ulp of
  ``math.atan2``, no library call), and no ``sin``: ``sin(alpha) = |v_c,lat| / |v_c|``;
  no square root or division per entry of
  the quaternion normalisation: ``R(q / |q|) = R(q) / |q|^2``; the tilt is tracked as its
  cosine ``R33`` (``acos`` once at the end) and ``cos(phi)``, ``sin(phi)`` of the pitch rate
  come from one square root instead of ``atan2``, ``cos`` and ``sin``;
- tolerances, end time, controller and step limit baked in; FSAL; one allocation per case;
- ``fastmath`` with the flags that keep NaN and infinity honest (the tracker and the solver
  test them): ``nsz``, ``arcp``, ``contract``, ``reassoc``;
- ``prange`` over cases on every core of the process (:func:`set_threads`), handed out in
  small chunks so that short (tumbling) and long cases balance.

Two controllers, each the algorithm of a method it is compared with, step for step:

- ``controller="hairer"`` (default): the general comparator's (Hairer, Norsett & Wanner's
  ``h min(10, max(0.2, 0.9 err^(-1/5)))``, no growth after a rejection, ``err <= 1``
  accepted, Hairer's starting step, the classical error estimate ``b - b_hat``), so that
  the two agree case for case;
- ``controller="pid"``: diffrax's ``Dopri5`` with its ``PIDController`` (``pcoeff``,
  ``icoeff``, default 0.4 and 0.3 as ``paradyn_jax.solver_config.SWEEP``; error order 5,
  ``err < 1`` accepted, factor in [1, 10] after an accepted step and [0.2, 0.9] after a
  rejected one, the first step 0.01 s and Dormand and Prince's other embedded solution for
  the error, as diffrax has them): ``pj.sweep`` with ``solver="dopri5"``.

The online tracker is the general comparator's (``numba_model._observe``, ``_finalize``),
so the outputs are the same quantities (:data:`numba_model.OUT_NAMES`).
"""

from __future__ import annotations

import math
import os
import time

import numba
import numba_model as nm
import numpy as np
from numba import njit, prange
from numpy_model import (
    DEG,
    P_A15,
    P_A55,
    P_A66,
    P_CMQ,
    P_D0,
    P_G,
    P_HEAD,
    P_IXX,
    P_IZZ,
    P_K1,
    P_M,
    P_NK,
    P_RHO,
    P_S0,
    P_WIND,
    P_ZCP,
    P_ZG,
)

__all__ = [
    "CONTROLLERS",
    "FASTMATH",
    "SpecialisedKernel",
    "atan2_upper",
    "available_cores",
    "build",
    "set_threads",
]

#: LLVM fast-math flags used: reassociation, reciprocals, fused multiply-add, no signed
#: zeros. Not ``nnan``/``ninf`` (the solver and the tracker test for NaN and infinity) and
#: not ``afn`` (library functions stay exact).
FASTMATH = frozenset({"nsz", "arcp", "contract", "reassoc"})
#: Step-size controllers :func:`build` knows.
CONTROLLERS = ("hairer", "pid")
#: Cases a thread takes at a time (``numba.parallel_chunksize``).
CHUNK = 8


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity mask)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


def set_threads(n: int | None = None) -> int:
    """Numba threads for the kernels: ``n``, default every core of the affinity mask (at most
    Numba's pool size). Returns the number set."""
    n = min(int(n) if n else available_cores(), numba.config.NUMBA_NUM_THREADS)
    numba.set_num_threads(n)
    return n


# -- the angle of attack without the library's atan2 ----------------------------------------
# Cephes' arctangent (S. L. Moshier, atan.c): a 4/5 rational function on |x| <= 0.66 after
# reduction by pi/4; relative error below 2.2e-16. Within 2 ulp of math.atan2 (tests).
_AP = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
       -1.228866684490136173410e2, -6.485021904942025371773e1)
_AQ = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
       4.853903996359136964868e2, 1.945506571482613964425e2)
_MOREBITS = 6.123233995736765886130e-17       # pi/2 - fl(pi/2)
_PIO2, _PIO4 = 0.5 * math.pi, 0.25 * math.pi


@njit(fastmath=set(FASTMATH))
def _atan_small(x):
    """``atan(x)`` for ``|x| <= 0.66``."""
    p0, p1, p2, p3, p4 = _AP
    q0, q1, q2, q3, q4 = _AQ
    z = x * x
    return x + x * (z * ((((p0 * z + p1) * z + p2) * z + p3) * z + p4)
                    / (((((z + q0) * z + q1) * z + q2) * z + q3) * z + q4))


@njit(fastmath=set(FASTMATH))
def atan2_upper(y, x):
    """``atan2(y, x)`` for ``y >= 0`` (the total angle of attack, docs/model.md section 5:
    ``y = |v_c,lat|``, ``x = v_c,z``), in [0, pi]; two divisions and no library call.
    ``atan2(0, -0.0)`` gives 0, not pi."""
    ax = abs(x)
    lo = min(y, ax)
    hi = max(y, ax)
    if hi == 0.0:
        a = 0.0
    elif lo > 0.66 * hi:
        # atan(lo/hi) = pi/4 + atan((lo/hi - 1) / (lo/hi + 1)), one division.
        a = _PIO4 + (_atan_small((lo - hi) / (lo + hi)) + 0.5 * _MOREBITS)
    else:
        a = _atan_small(lo / hi)
    if y > ax:
        return _PIO2 + (_MOREBITS - a) if x >= 0.0 else _PIO2 + (_MOREBITS + a)
    return a if x >= 0.0 else (math.pi - a) + 2 * _MOREBITS


def _aero_pieces(alpha_deg, CT, CN):
    """The PCHIP pieces of ``C_T`` and ``C_N`` (section 6) as constants.

    Returns ``(X (K,), COEF (K-1, 8), LUT (cells,), inv_w)``: piece ``i`` is
    ``c0 + t (c1 + t (c2 + t c3))`` in ``t = alpha_deg - X[i]`` (``C_T`` in columns 0-3,
    ``C_N`` in 4-7); ``LUT[c]`` is the piece holding the left edge ``X[0] + c / inv_w`` of
    cell ``c``, the cells no wider than the narrowest piece, so a point lies in piece
    ``LUT[c]`` or the next."""
    X = np.asarray(alpha_deg, float)
    K = X.shape[0]
    h = np.diff(X)
    coef = np.empty((K - 1, 8))
    for col, yk in ((0, np.asarray(CT, float)), (4, np.asarray(CN, float))):
        d = nm.pchip_slopes(X, yk)
        s = np.diff(yk) / h
        coef[:, col] = yk[:-1]
        coef[:, col + 1] = d[:-1]
        coef[:, col + 2] = (3 * s - 2 * d[:-1] - d[1:]) / h
        coef[:, col + 3] = (d[:-1] + d[1:] - 2 * s) / (h * h)
    width = float(h.min())
    cells = math.ceil((X[-1] - X[0]) / width) + 1
    edges = X[0] + width * np.arange(cells)
    lut = np.clip(np.searchsorted(X, edges, side="right") - 1, 0, K - 2).astype(np.int64)
    return X, coef, lut, 1.0 / width


def _end_pieces(X, CN):
    """``C_N / t`` of the first piece (``C_N(0) = 0``, ``t = alpha_deg - X[0]``) and ``C_N``
    of the last piece in powers of ``s = alpha_deg - X[-1]`` (``C_N(180) = 0``), written as
    ``numba_model._cn_over_sin`` writes them: ``(d0, c2, c3)`` each."""
    X = np.asarray(X, float)
    CN = np.asarray(CN, float)
    d = nm.pchip_slopes(X, CN)
    h = X[1] - X[0]
    s = (CN[1] - CN[0]) / h
    first = (d[0], (3 * s - 2 * d[0] - d[1]) / h, (d[0] + d[1] - 2 * s) / (h * h))
    h = X[-2] - X[-1]
    s = (CN[-2] - CN[-1]) / h
    last = (d[-1], (3 * s - 2 * d[-1] - d[-2]) / h, (d[-1] + d[-2] - 2 * s) / (h * h))
    return first, last


class SpecialisedKernel:
    """A kernel compiled for one base system (:func:`build`).

    Attributes:
        settings: dict of what is baked in (system name, formulation, tolerances, ``t1``,
            controller, ``max_steps``, ``stop_on_tumble``, ``fastmath``).
        compile_s: seconds the first call spent compiling (None before it).
    """

    def __init__(self, run_all, settings, parts):
        self._run_all = run_all
        self._parts = parts      # the compiled pieces, for tests: rhs, pitch
        self.settings = settings
        self.compile_s = None

    def run(self, mu11, mu33, theta0_deg=30.0) -> dict:
        """The section 9 assessment of N cases in parallel.

        Args:
            mu11, mu33: (N,) added-mass ratios (docs/model.md section 3).
            theta0_deg: (N,) release pitch angles, deg, or a scalar.

        Returns:
            dict of (N,) arrays named by :data:`numba_model.OUT_NAMES`, as
            ``numba_model.run_cases`` returns them (``class`` an index into
            ``paradyn_jax.CLASSES``, ``status`` into ``numba_model.STATUS``).
        """
        mu11 = np.ascontiguousarray(np.atleast_1d(np.asarray(mu11, float)))
        mu33 = np.ascontiguousarray(np.broadcast_to(np.asarray(mu33, float), mu11.shape))
        th = np.ascontiguousarray(np.broadcast_to(np.asarray(theta0_deg, float), mu11.shape))
        first = self.compile_s is None
        t0 = time.perf_counter()
        with numba.parallel_chunksize(CHUNK):
            raw = self._run_all(mu11, mu33, th)
        if first:
            self.compile_s = time.perf_counter() - t0
        return nm._to_dict(raw)

    def warm(self) -> float:
        """Compile (on two cases); returns the seconds it took."""
        if self.compile_s is None:
            self.run(np.array([0.2, 0.3]), np.array([0.4, 0.5]))
        return self.compile_s


def build(system, *, rtol=1e-6, atol=1e-8, t1=60.0, controller="hairer", pcoeff=0.4,
          icoeff=0.3, dt0=None, max_steps=200_000, stop_on_tumble=True, fastmath=True):
    """Compile the specialised kernel of ``system`` (its mu11 and mu33 are replaced per case).

    Args:
        system: the base :class:`paradyn_jax.System` (any preset or table, formulation,
            ``z_cp``, wind); read as plain numbers.
        rtol, atol: the DP5(4) tolerances; the error norm is diffrax's RMS of
            ``err / (atol + rtol max(|y0|, |y1|))``.
        t1: end of each record, s.
        controller: ``"hairer"`` (the general comparator's I controller) or ``"pid"``
            (diffrax's PI controller with ``pcoeff``, ``icoeff``).
        dt0: the first trial step, s; None: Hairer's starting step with ``"hairer"`` (as the
            general comparator), 0.01 s with ``"pid"`` (the first step of ``pj.sweep``:
            ``paradyn_jax.runge_kutta.first_step``).
        max_steps: attempted steps per case before ``max_steps_reached``.
        stop_on_tumble: stop a case once its tilt passes ``DIVERGENCE_TILT_DEG``.
        fastmath: compile with :data:`FASTMATH`.

    Returns:
        a :class:`SpecialisedKernel` (compiled on its first :meth:`~SpecialisedKernel.run`).
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"build: controller {controller!r} is not one of {CONTROLLERS}")
    p = nm.params_from_system(system)
    form = system.formulation
    fm = set(FASTMATH) if fastmath else False
    K = int(p[P_NK])

    # -- constants of the base (docs/model.md sections 2-7) -----------------------------------
    M = float(p[P_M])
    HAS_ADDED = form != "none"
    TORY = form == "tory_ayres"
    KB, IB, IZB = float(p[P_K1]), float(p[P_IXX]), float(p[P_IZZ])
    A55, A66 = float(p[P_A55]), float(p[P_A66])
    KC = KB + float(p[P_A15])          # the lateral coupling of M_B + A
    IL = IB + A55                      # lateral inertia of M_B + A
    INV_IA = 1.0 / (IZB + A66)
    IA = IZB + A66
    MG = M * float(p[P_G])
    ZG = float(p[P_ZG])
    ZCP = float(p[P_ZCP])
    WX, WY, WZ = (float(v) for v in p[P_WIND:P_WIND + 3])
    RHO, S0, D0 = float(p[P_RHO]), float(p[P_S0]), float(p[P_D0])
    HRS = 0.5 * RHO * S0
    DAMP = 0.25 * RHO * S0 * D0 * D0 * float(p[P_CMQ])
    X, COEF, LUT, INV_W = _aero_pieces(p[P_HEAD:P_HEAD + K], p[P_HEAD + K:P_HEAD + 2 * K],
                                       p[P_HEAD + 3 * K:P_HEAD + 4 * K])
    X0, X1, XM, XE = float(X[0]), float(X[1]), float(X[K - 2]), float(X[K - 1])
    KM2 = K - 2
    LAST_CELL = float(LUT.shape[0] - 1)
    (N1_D0, N1_C2, N1_C3), (NL_D0, NL_C2, NL_C3) = _end_pieces(
        X, p[P_HEAD + 3 * K:P_HEAD + 4 * K])
    HALF_PI = 0.5 * math.pi
    VE = math.sqrt(2 * M * float(p[P_G]) / (RHO * S0 * float(p[P_HEAD + K])))

    # -- solver constants ------------------------------------------------------------------------
    RTOL, ATOL, T1, MAX_STEPS = float(rtol), float(atol), float(t1), int(max_steps)
    HALF_T1 = 0.5 * T1
    PID = controller == "pid"
    DT0 = float(dt0) if dt0 is not None else (0.01 if PID else -1.0)
    EXPO = 1.0 / 5.0
    C1 = (float(pcoeff) + float(icoeff)) / 5.0      # diffrax: (p + i) / error_order
    C2 = -float(pcoeff) / 5.0
    SAFETY, FACMIN, FACMAX = nm.SAFETY, nm.FACMIN, nm.FACMAX
    STOP = bool(stop_on_tumble)
    COS_TUMBLE = math.cos(nm.TUMBLE)
    A21 = nm.A21
    A31, A32 = nm.A31, nm.A32
    A41, A42, A43 = nm.A41, nm.A42, nm.A43
    A51, A52, A53, A54 = nm.A51, nm.A52, nm.A53, nm.A54
    A61, A62, A63, A64, A65 = nm.A61, nm.A62, nm.A63, nm.A64, nm.A65
    B1, B3, B4, B5, B6 = nm.B1, nm.B3, nm.B4, nm.B5, nm.B6
    if PID:
        # diffrax's Dopri5 estimates the error with Dormand and Prince's other embedded
        # fourth-order solution (2/3 of the classical estimate here): the same as pj.sweep.
        E1, E3, E4, E5, E6, E7 = (35 / 384 - 1951 / 21600, 500 / 1113 - 22642 / 50085,
                                  125 / 192 - 451 / 720, -2187 / 6784 + 12231 / 42400,
                                  11 / 84 - 649 / 6300, -1.0 / 60.0)
    else:
        E1, E3, E4, E5, E6, E7 = nm.E1, nm.E3, nm.E4, nm.E5, nm.E6, nm.E7
    T_SIZE = nm.T_SIZE
    T_MAX_TILT, T_T_MID, T_Z_MID = nm.T_MAX_TILT, nm.T_T_MID, nm.T_Z_MID
    T_T_LAST, T_V_LAST, T_Z_LAST = nm.T_T_LAST, nm.T_V_LAST, nm.T_Z_LAST
    N_OUT = nm.N_OUT
    tracker_init, observe, finalize = nm._tracker_init, nm._observe, nm._finalize

    @njit(fastmath=fm)
    def x_over_sin(a, sin_a):
        """``a / sin(a)`` given ``sin(a)``, by its series below 1e-3."""
        if a < 1e-3:
            a2 = a * a
            return 1.0 + a2 / 6.0 + 7.0 * a2 * a2 / 360.0
        return a / sin_a

    @njit(fastmath=fm)
    def rhs(y, out, mL, mA, A11, A33, cIL, cKc, cmL, imA):
        """docs/model.md sections 3-5: ``dy/dt`` of ``y`` (13,) into ``out``; the per-case
        terms of ``M_B + A`` (section 3) and of its closed-form inverse given."""
        u, v, w = y[0], y[1], y[2]
        pp, qq, rr = y[3], y[4], y[5]
        r0, r1, r2, r3 = y[6], y[7], y[8], y[9]
        # R_EB of the normalised quaternion: quadratic in q, so R(q) / |q|^2.
        inv_n2 = 1.0 / (r0 * r0 + r1 * r1 + r2 * r2 + r3 * r3)
        R20 = 2 * (r1 * r3 - r0 * r2) * inv_n2
        R21 = 2 * (r2 * r3 + r0 * r1) * inv_n2
        R22 = (r0 * r0 - r1 * r1 - r2 * r2 + r3 * r3) * inv_n2
        # Gravity (section 5): m R^T (0, 0, g) at (0, 0, z_G).
        Fx = MG * R20
        Fy = MG * R21
        Fz = MG * R22
        Mx = -ZG * Fy
        My = ZG * Fx
        Mz = 0.0
        # Aerodynamics at the centre of pressure.
        if ZCP != 0.0:
            vcx = u + qq * ZCP
            vcy = v - pp * ZCP
        else:
            vcx = u
            vcy = v
        lat2 = vcx * vcx + vcy * vcy
        lat = math.sqrt(lat2)
        speed = math.sqrt(lat2 + w * w)
        alpha = atan2_upper(lat, w)
        a_deg = alpha * DEG
        # The piece: one cell lookup and at most one step on (NaN goes to cell 0).
        f = (a_deg - X0) * INV_W
        if not (f >= 0.0):
            f = 0.0
        elif f > LAST_CELL:
            f = LAST_CELL
        i = LUT[int(f)]
        if i < KM2 and a_deg >= X[i + 1]:
            i += 1
        t = a_deg - X[i]
        CT = COEF[i, 0] + t * (COEF[i, 1] + t * (COEF[i, 2] + t * COEF[i, 3]))
        # C_N / sin(alpha), with sin(alpha) = lat / speed and the limits at 0 and 180 deg.
        if a_deg <= X1:
            ta = a_deg - X0
            if alpha <= HALF_PI:
                xs = x_over_sin(alpha, lat / speed)
            else:
                xs = HALF_PI
            CNs = DEG * (N1_D0 + ta * (N1_C2 + ta * N1_C3)) * xs
        elif a_deg >= XM:
            s = a_deg - XE
            beta = min(max(math.pi - alpha, 0.0), HALF_PI)
            xs = x_over_sin(beta, lat / speed) if beta < HALF_PI else HALF_PI
            CNs = -DEG * (NL_D0 + s * (NL_C2 + s * NL_C3)) * xs
        else:
            CNs = (COEF[i, 4] + t * (COEF[i, 5] + t * (COEF[i, 6] + t * COEF[i, 7]))) \
                * speed / lat
        k = HRS * speed
        Fax = -k * CNs * vcx
        Fay = -k * CNs * vcy
        Faz = -k * CT * speed
        damp = DAMP * speed
        Fx += Fax
        Fy += Fay
        Fz += Faz
        Mx += damp * pp
        My += damp * qq
        if ZCP != 0.0:
            Mx += -ZCP * Fay
            My += ZCP * Fax
        # Kirchhoff's equations (section 4, Eqs. 9-10) or Tory-Ayres (Eqs. 11-12).
        if TORY:
            P0 = M * u + KB * qq
            P1 = M * v - KB * pp
            P2 = M * w
            P3 = -KB * v + IB * pp
            P4 = KB * u + IB * qq
            P5 = IZB * rr
            b0 = Fx - (qq * P2 - rr * P1) - A11 * (-v * rr + w * qq)
            b1 = Fy - (rr * P0 - pp * P2) - A11 * (-w * pp + u * rr)
            b2 = Fz - (pp * P1 - qq * P0) - A33 * (-u * qq + v * pp)
            b3 = (Mx - (v * P2 - w * P1) - (qq * P5 - rr * P4)
                  - (-A55 * qq * rr + A66 * qq * rr))
            b4 = (My - (w * P0 - u * P2) - (rr * P3 - pp * P5)
                  - (A55 * pp * rr - A66 * pp * rr))
            b5 = Mz - (u * P1 - v * P0) - (pp * P4 - qq * P3)
        else:
            P0 = mL * u + KC * qq
            P1 = mL * v - KC * pp
            P2 = mA * w
            P3 = -KC * v + IL * pp
            P4 = KC * u + IL * qq
            P5 = IA * rr
            b0 = Fx - (qq * P2 - rr * P1)
            b1 = Fy - (rr * P0 - pp * P2)
            b2 = Fz - (pp * P1 - qq * P0)
            b3 = Mx - (v * P2 - w * P1) - (qq * P5 - rr * P4)
            b4 = My - (w * P0 - u * P2) - (rr * P3 - pp * P5)
            b5 = Mz - (u * P1 - v * P0) - (pp * P4 - qq * P3)
        out[0] = cIL * b0 - cKc * b4
        out[1] = cIL * b1 + cKc * b3
        out[2] = b2 * imA
        out[3] = cmL * b3 + cKc * b1
        out[4] = cmL * b4 - cKc * b0
        out[5] = b5 * INV_IA
        # Kinematics (section 4): q_dot = 1/2 Omega(omega) q, x_dot = R V + W.
        out[6] = 0.5 * (-pp * r1 - qq * r2 - rr * r3)
        out[7] = 0.5 * (pp * r0 + rr * r2 - qq * r3)
        out[8] = 0.5 * (qq * r0 - rr * r1 + pp * r3)
        out[9] = 0.5 * (rr * r0 + qq * r1 - pp * r2)
        R00 = (r0 * r0 + r1 * r1 - r2 * r2 - r3 * r3) * inv_n2
        R01 = 2 * (r1 * r2 - r0 * r3) * inv_n2
        R02 = 2 * (r1 * r3 + r0 * r2) * inv_n2
        R10 = 2 * (r1 * r2 + r0 * r3) * inv_n2
        R11 = (r0 * r0 - r1 * r1 + r2 * r2 - r3 * r3) * inv_n2
        R12 = 2 * (r2 * r3 - r0 * r1) * inv_n2
        out[10] = R00 * u + R01 * v + R02 * w
        out[11] = R10 * u + R11 * v + R12 * w
        out[12] = R20 * u + R21 * v + R22 * w
        if WX != 0.0:
            out[10] += WX
        if WY != 0.0:
            out[11] += WY
        if WZ != 0.0:
            out[12] += WZ

    @njit(fastmath=fm)
    def pitch(y):
        """``theta``, ``theta_dot`` (rad, rad/s) and the tilt's cosine ``R33`` of a state."""
        r0, r1, r2, r3 = y[6], y[7], y[8], y[9]
        n2 = r0 * r0 + r1 * r1 + r2 * r2 + r3 * r3
        inv_n2 = 1.0 / n2
        theta = math.asin(min(max(2 * (r0 * r2 - r3 * r1) * inv_n2, -1.0), 1.0))
        # cos(phi), sin(phi) of phi = atan2(Y, X) (both scaled by |q|^2).
        Y = 2 * (r0 * r1 + r2 * r3)
        Xc = n2 - 2 * (r1 * r1 + r2 * r2)
        rr2 = Xc * Xc + Y * Y
        if rr2 > 0.0:
            thd = (y[4] * Xc - y[5] * Y) / math.sqrt(rr2)
        else:
            thd = y[4]
        return theta, thd, (r0 * r0 - r1 * r1 - r2 * r2 + r3 * r3) * inv_n2

    @njit(fastmath=fm)
    def turning_point(s, t_a, th_a, thd_a, t_b, th_b, thd_b):
        """The turning point of theta inside an accepted step, on the cubic Hermite
        interpolant of theta and its rate (as ``numba_model._segment``), to the tracker."""
        h = t_b - t_a
        c1 = h * thd_a
        c2 = 3 * (th_b - th_a) - 2 * h * thd_a - h * thd_b
        c3 = 2 * (th_a - th_b) + h * thd_a + h * thd_b
        disc = max(c2 * c2 - 3 * c3 * c1, 0.0)
        qq = -(c2 + (1.0 if c2 >= 0 else -1.0) * math.sqrt(disc + 1e-300))
        r2 = c1 / (1.0 if qq == 0 else qq)
        r1 = qq / (1.0 if c3 == 0 else 3 * c3)
        sr = r2 if (r2 >= 0 and r2 <= 1) else r1
        sr = min(max(sr, 0.0), 1.0)
        observe(s, t_a + sr * h, th_a + sr * (c1 + sr * (c2 + sr * c3)))

    @njit(fastmath=fm)
    def assess_one(mu11, mu33, theta0_deg, out):
        """One case: the section 9 release, DP5(4) to ``T1``, every accepted step to the
        tracker; the metrics into ``out`` (``N_OUT``,)."""
        # M_B + A (section 3) and its inverse in closed form: the (u, q) and (v, p) blocks
        # share the determinant (m + A11)(Ixx + A55) - (K1 + A15)^2.
        A11 = mu11 * M if HAS_ADDED else 0.0
        A33 = mu33 * M if HAS_ADDED else 0.0
        mL = M + A11
        mA = M + A33
        det = mL * IL - KC * KC
        cIL = IL / det
        cKc = KC / det
        cmL = mL / det
        imA = 1.0 / mA

        work = np.empty((10, 13))
        y, yt, y1 = work[0], work[1], work[2]
        k1, k2, k3, k4, k5, k6, k7 = (work[3], work[4], work[5], work[6], work[7], work[8],
                                      work[9])
        # The release (section 9): pitched by theta0, air-relative velocity vertical at V_e.
        half = 0.5 * theta0_deg * (math.pi / 180.0)
        q0, q2 = math.cos(half), math.sin(half)
        for j in range(13):
            y[j] = 0.0
        y[0] = VE * (-2 * q0 * q2)
        y[2] = VE * (q0 * q0 - q2 * q2)
        y[6] = q0
        y[8] = q2

        s = np.empty(T_SIZE)
        th_a, thd_a, c_a = pitch(y)
        tracker_init(s, 0.0, th_a, math.acos(min(max(c_a, -1.0), 1.0)), y[12])
        min_cos = c_a
        t_mid = np.nan
        z_mid = np.nan

        rhs(y, k1, mL, mA, A11, A33, cIL, cKc, cmL, imA)
        if DT0 > 0.0:
            h = DT0
        else:
            # Hairer's starting step (II.4), as the general comparator.
            d0 = 0.0
            d1 = 0.0
            for j in range(13):
                sc = ATOL + RTOL * abs(y[j])
                d0 += (y[j] / sc) ** 2
                d1 += (k1[j] / sc) ** 2
            d0 = math.sqrt(d0 / 13)
            d1 = math.sqrt(d1 / 13)
            h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
            for j in range(13):
                yt[j] = y[j] + h0 * k1[j]
            rhs(yt, k2, mL, mA, A11, A33, cIL, cKc, cmL, imA)
            d2 = 0.0
            for j in range(13):
                sc = ATOL + RTOL * abs(y[j])
                d2 += ((k2[j] - k1[j]) / sc) ** 2
            d2 = math.sqrt(d2 / 13) / h0
            dm = max(d1, d2)
            h1 = max(1e-6, h0 * 1e-3) if dm <= 1e-15 else (0.01 / dm) ** EXPO
            h = min(100 * h0, h1)

        t = 0.0
        reject = False
        prev_inv = 1.0
        steps = 0
        status = 0
        while t < T1:
            if steps >= MAX_STEPS:
                status = 1
                break
            last = t + h >= T1
            hs = T1 - t if last else h
            for j in range(13):
                yt[j] = y[j] + hs * (A21 * k1[j])
            rhs(yt, k2, mL, mA, A11, A33, cIL, cKc, cmL, imA)
            for j in range(13):
                yt[j] = y[j] + hs * (A31 * k1[j] + A32 * k2[j])
            rhs(yt, k3, mL, mA, A11, A33, cIL, cKc, cmL, imA)
            for j in range(13):
                yt[j] = y[j] + hs * (A41 * k1[j] + A42 * k2[j] + A43 * k3[j])
            rhs(yt, k4, mL, mA, A11, A33, cIL, cKc, cmL, imA)
            for j in range(13):
                yt[j] = y[j] + hs * (A51 * k1[j] + A52 * k2[j] + A53 * k3[j] + A54 * k4[j])
            rhs(yt, k5, mL, mA, A11, A33, cIL, cKc, cmL, imA)
            for j in range(13):
                yt[j] = y[j] + hs * (A61 * k1[j] + A62 * k2[j] + A63 * k3[j] + A64 * k4[j]
                                     + A65 * k5[j])
            rhs(yt, k6, mL, mA, A11, A33, cIL, cKc, cmL, imA)
            for j in range(13):
                y1[j] = y[j] + hs * (B1 * k1[j] + B3 * k3[j] + B4 * k4[j] + B5 * k5[j]
                                     + B6 * k6[j])
            rhs(y1, k7, mL, mA, A11, A33, cIL, cKc, cmL, imA)
            err = 0.0
            finite = True
            for j in range(13):
                e = hs * (E1 * k1[j] + E3 * k3[j] + E4 * k4[j] + E5 * k5[j] + E6 * k6[j]
                          + E7 * k7[j])
                yj = y1[j]
                if not math.isfinite(yj):
                    finite = False
                    yj = y[j]
                sc = ATOL + RTOL * max(abs(y[j]), abs(yj))
                err += (e / sc) ** 2
            err = math.sqrt(err / 13)
            steps += 1
            accept = finite and (err < 1.0 if PID else err <= 1.0)
            if accept:
                t_new = T1 if last else t + hs
                th_b, thd_b, c_b = pitch(y1)
                if (thd_a > 0 and thd_b <= 0) or (thd_a < 0 and thd_b >= 0):
                    turning_point(s, t, th_a, thd_a, t_new, th_b, thd_b)
                if not (c_b >= min_cos):        # the largest tilt so far (or NaN)
                    min_cos = -math.inf if math.isnan(c_b) else c_b
                if t_new >= HALF_T1 and math.isnan(t_mid):
                    t_mid = t_new
                    z_mid = y1[12]
                th_a, thd_a = th_b, thd_b
                for j in range(13):
                    y[j] = y1[j]
                    k1[j] = k7[j]
                t = t_new
                if STOP and not (min_cos > COS_TUMBLE):
                    status = 3
                    break
                if PID:
                    inv = 1.0 / err if err > 0.0 else math.inf
                    fac = min(FACMAX, max(1.0, SAFETY * inv ** C1 * prev_inv ** C2))
                    prev_inv = inv if (inv > 0.0 and inv < math.inf) else 1.0
                else:
                    fac = FACMAX if err == 0.0 else min(FACMAX,
                                                        max(FACMIN, SAFETY * err ** -EXPO))
                    if reject:
                        fac = min(fac, 1.0)
                reject = False
                # A step cut to reach T1 does not set the next one.
                h = max(h, hs * fac) if last else hs * fac
            else:
                reject = True
                if not finite or not math.isfinite(err):
                    fac = FACMIN
                elif PID:
                    fac = min(SAFETY, max(FACMIN, SAFETY * (1.0 / err) ** C1 * prev_inv ** C2))
                else:
                    fac = max(FACMIN, SAFETY * err ** -EXPO)
                h = hs * fac
                if h < 1e-12 * max(abs(t), 1.0):
                    status = 2
                    break

        ok = status == 0 or status == 3
        for j in range(13):
            if not math.isfinite(y[j]):
                ok = False
        s[T_MAX_TILT] = (math.inf if min_cos == -math.inf
                         else math.acos(min(max(min_cos, -1.0), 1.0)))
        s[T_T_MID] = t_mid
        s[T_Z_MID] = z_mid
        s[T_T_LAST] = t
        s[T_V_LAST] = th_a
        s[T_Z_LAST] = y[12]
        if ZCP != 0.0:
            vcx = y[0] + y[4] * ZCP
            vcy = y[1] - y[3] * ZCP
        else:
            vcx = y[0]
            vcy = y[1]
        final_alpha = math.atan2(math.sqrt(vcx * vcx + vcy * vcy + 1e-300), y[2])
        finalize(s, final_alpha, ok, out)
        out[8] = steps
        out[9] = status

    @njit(parallel=True, fastmath=fm)
    def run_all(mu11, mu33, theta0):
        n = mu11.shape[0]
        out = np.empty((n, N_OUT))
        for i in prange(n):
            assess_one(mu11[i], mu33[i], theta0[i], out[i])
        return out

    settings = {"system": getattr(system, "name", None), "formulation": form,
                "rtol": RTOL, "atol": ATOL, "t1": T1, "controller": controller,
                "max_steps": MAX_STEPS, "stop_on_tumble": STOP,
                "fastmath": sorted(FASTMATH) if fastmath else False}
    settings["dt0"] = DT0 if DT0 > 0.0 else None
    if PID:
        settings.update(pcoeff=float(pcoeff), icoeff=float(icoeff), error_order=5)
    return SpecialisedKernel(run_all, settings, {"rhs": rhs, "pitch": pitch})
