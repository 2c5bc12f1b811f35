"""An independent NumPy + Numba implementation of ``docs/model.md``: the comparator of the
benchmarks and of ``tests/test_comparators.py``.

Nothing here calls JAX: the model is written again from the contract (sections 1-7, 9), in
scalar code that Numba compiles.

- :func:`params_from_system` / :func:`params_for_cases`: a flat float64 parameter vector
  (layout ``P_*`` below) per case; derived quantities (total mass, ``K1``, inertias, the
  added-mass tensor, ``S0``, ``z_G``) and the PCHIP knot slopes (the rules of
  ``scipy.interpolate.PchipInterpolator``) are computed once in NumPy.
- :func:`rhs`: the state derivative ``dy = f(y)`` (``@njit``); :func:`rhs_numpy`: the same
  model written with NumPy arrays for ``scipy.integrate.solve_ivp``.
- :func:`solve`: Dormand-Prince 5(4) with the classical step-size control of Hairer,
  Norsett & Wanner (I.4): error norm the RMS of ``err / (atol + rtol max(|y0|, |y1|))``
  (the norm diffrax uses), ``h_new = h min(10, max(0.2, 0.9 err^(-1/5)))``, no growth after a
  rejected step, Hairer's starting step.
- :func:`run_cases`: ``numba.prange`` over cases; each case integrates from the docs/model.md
  section 9 release state to ``t1`` and feeds every accepted step to the online tracker of
  ``paradyn_jax/assessment.py`` (turning points on the cubic Hermite interpolant of theta and
  its rate, hysteresis, half-amplitudes, log decrement, classification), so no trajectory is
  kept: the same work as the batched sweep.

Formulations: ``kirchhoff``, ``tory_ayres`` and ``none`` (``A = 0``).
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np
from numba import njit, prange

# The assessment thresholds are part of the contract (documented with the JAX code).
from paradyn_jax.assessment import (DIVERGENCE_TILT_DEG, EXTREMUM_SWING_DEG, GLIDE_ALPHA_DEG,
                                    RESOLVED_AMPLITUDE_DEG, SETTLE_WINDOW_S, STEADY_XI)

__all__ = ["params_from_system", "params_for_cases", "rhs", "rhs_numpy", "initial_state",
           "solve", "run_cases", "assess_case", "pchip_slopes", "STATUS"]

# The parameter layout and the NumPy right-hand side live in numpy_model (no Numba, no JAX:
# the SciPy latency comparator imports it alone).
from numpy_model import (DEG, FORMULATION_CODE, P_A11, P_A15, P_A33, P_A55, P_A66,  # noqa: E402
                         P_CMQ, P_D0, P_FORM, P_G, P_HEAD, P_IXX, P_IZZ, P_K1, P_M, P_NK,
                         P_RHO, P_S0, P_WIND, P_ZCP, P_ZG, RAD, rhs_numpy)


#: Solver outcome codes of :func:`solve` and :func:`run_cases`.
STATUS = ("successful", "max_steps_reached", "dt_min_reached", "stopped_tumbling")

CONVERGENT, CRITICALLY_DAMPED, LIMIT_CYCLE, STEADY_GLIDE, DIVERGENT = range(5)

#: Numba's on-disk cache is off by default (stale caches are a CI hazard);
#: ``PARADYN_NUMBA_CACHE=1`` turns it on for repeated local benchmark runs.
_CACHE = os.environ.get("PARADYN_NUMBA_CACHE", "0") == "1"


# -- parameters (NumPy) ----------------------------------------------------------------------
def _edge_slope(h0, h1, m0, m1):
    d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    if np.sign(d) != np.sign(m0):
        d = 0.0
    elif np.sign(m0) != np.sign(m1) and abs(d) > 3 * abs(m0):
        d = 3 * m0
    return d


def pchip_slopes(x, y) -> np.ndarray:
    """Knot derivatives of the Fritsch-Carlson PCHIP interpolant with the end rules of
    ``scipy.interpolate.PchipInterpolator`` (``x`` strictly increasing, K >= 3)."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    h = np.diff(x)
    m = np.diff(y) / h
    d = np.zeros_like(y)
    for k in range(1, len(x) - 1):
        m0, m1 = m[k - 1], m[k]
        if np.sign(m0) != np.sign(m1) or m0 == 0 or m1 == 0:
            d[k] = 0.0
        else:
            w1 = 2 * h[k] + h[k - 1]
            w2 = h[k] + 2 * h[k - 1]
            d[k] = (w1 + w2) / (w1 / m0 + w2 / m1)
    d[0] = _edge_slope(h[0], h[1], m[0], m[1])
    d[-1] = _edge_slope(h[-1], h[-2], m[-1], m[-2])
    return d


def params_from_values(*, body_mass, body_z, body_Ixx, body_Izz, store_index, D0, Cmq, z_cp,
                       alpha_deg, CT, CN, mu11, mu33, mu55, mu15, mu66, rho, g, wind_ned,
                       formulation) -> np.ndarray:
    """The parameter vector (P,) from the numbers of docs/model.md sections 2-8."""
    bm = np.asarray(body_mass, float)
    bz = np.asarray(body_z, float)
    m = bm.sum()
    K1 = (bm * bz).sum()
    Ixx = (np.asarray(body_Ixx, float) + bm * bz**2).sum()
    Izz = np.asarray(body_Izz, float).sum()
    z_s = bz[store_index]
    alpha_deg = np.asarray(alpha_deg, float)
    CT = np.asarray(CT, float)
    CN = np.asarray(CN, float)
    K = alpha_deg.shape[0]
    p = np.zeros(P_HEAD + 5 * K)
    if formulation == "none":
        A11 = A33 = A15 = A55 = A66 = 0.0
    else:
        A11, A33 = mu11 * m, mu33 * m
        A55, A66 = mu55 * m * z_s**2, mu66 * Izz
        A15 = 0.0 if formulation == "tory_ayres" else mu15 * m * z_s
    p[P_FORM] = FORMULATION_CODE[formulation]
    p[P_M], p[P_K1], p[P_IXX], p[P_IZZ] = m, K1, Ixx, Izz
    p[P_A11], p[P_A33], p[P_A15], p[P_A55], p[P_A66] = A11, A33, A15, A55, A66
    p[P_G], p[P_ZG], p[P_RHO] = g, K1 / m, rho
    p[P_S0], p[P_D0], p[P_CMQ], p[P_ZCP] = math.pi * D0**2 / 4.0, D0, Cmq, z_cp
    p[P_WIND:P_WIND + 3] = np.asarray(wind_ned, float)
    p[P_NK] = K
    p[P_HEAD:P_HEAD + K] = alpha_deg
    p[P_HEAD + K:P_HEAD + 2 * K] = CT
    p[P_HEAD + 2 * K:P_HEAD + 3 * K] = pchip_slopes(alpha_deg, CT)
    p[P_HEAD + 3 * K:P_HEAD + 4 * K] = CN
    p[P_HEAD + 4 * K:P_HEAD + 5 * K] = pchip_slopes(alpha_deg, CN)
    return p


def _system_values(system) -> dict:
    f = lambda x: float(np.asarray(x))  # noqa: E731
    return dict(
        body_mass=np.asarray(system.body_mass, float), body_z=np.asarray(system.body_z, float),
        body_Ixx=np.asarray(system.body_Ixx, float), body_Izz=np.asarray(system.body_Izz, float),
        store_index=system.store_index, D0=f(system.D0), Cmq=f(system.Cmq), z_cp=f(system.z_cp),
        alpha_deg=np.asarray(system.aero_alpha_deg, float), CT=np.asarray(system.aero_CT, float),
        CN=np.asarray(system.aero_CN, float), mu11=f(system.mu11), mu33=f(system.mu33),
        mu55=f(system.mu55), mu15=f(system.mu15), mu66=f(system.mu66), rho=f(system.rho),
        g=f(system.g), wind_ned=np.asarray(system.wind_ned, float),
        formulation=system.formulation)


def params_from_system(system) -> np.ndarray:
    """The parameter vector (P,) of a :class:`paradyn_jax.System` (read as plain numbers)."""
    return params_from_values(**_system_values(system))


def params_for_cases(system, **cases) -> np.ndarray:
    """(N, P) parameter vectors: ``system`` with the scalars named in ``cases``
    (``mu11``, ``mu33``, ``mu55``, ``mu15``, ``mu66``, ``D0``, ``Cmq``, ``z_cp``, ``rho``,
    ``g``) replaced by the entries of equal-length arrays."""
    base = _system_values(system)
    arrays = {k: np.atleast_1d(np.asarray(v, float)) for k, v in cases.items()}
    unknown = set(arrays) - {"mu11", "mu33", "mu55", "mu15", "mu66", "D0", "Cmq", "z_cp",
                             "rho", "g"}
    if unknown:
        raise ValueError(f"params_for_cases: unknown case values {sorted(unknown)}")
    n = max((a.shape[0] for a in arrays.values()), default=1)
    first = params_from_values(**base)
    out = np.empty((n, first.shape[0]))
    for i in range(n):
        values = dict(base)
        for k, a in arrays.items():
            values[k] = float(a[i] if a.shape[0] > 1 else a[0])
        out[i] = params_from_values(**values)
    return out


# -- the model (Numba) -----------------------------------------------------------------------
@njit(cache=_CACHE)
def _pchip_eval(p, off_y, off_d, K, xq):
    """PCHIP interpolant at ``xq`` (deg): knots at ``p[P_HEAD:P_HEAD+K]``, values at
    ``p[off_y:]``, slopes at ``p[off_d:]``; the end pieces extend outside the table."""
    i = 0
    while i < K - 2 and p[P_HEAD + i + 1] <= xq:
        i += 1
    x0 = p[P_HEAD + i]
    h = p[P_HEAD + i + 1] - x0
    y0 = p[off_y + i]
    d0 = p[off_d + i]
    d1 = p[off_d + i + 1]
    s = (p[off_y + i + 1] - y0) / h
    c2 = (3 * s - 2 * d0 - d1) / h
    c3 = (d0 + d1 - 2 * s) / (h * h)
    t = xq - x0
    return y0 + t * (d0 + t * (c2 + t * c3))


@njit(cache=_CACHE)
def _x_over_sin(x):
    if x < 1e-3:
        x2 = x * x
        return 1.0 + x2 / 6.0 + 7.0 * x2 * x2 / 360.0
    return x / math.sin(x)


@njit(cache=_CACHE)
def _cn_over_sin(p, K, alpha):
    """``C_N(alpha) / sin(alpha)`` (alpha in rad, [0, pi]); limits ``C_N'(0)`` at 0 and
    ``-C_N'(pi)`` at pi, using ``C_N = 0`` at both ends of the table."""
    off_y = P_HEAD + 3 * K
    off_d = P_HEAD + 4 * K
    a_deg = alpha * DEG
    x1 = p[P_HEAD + 1]
    xm = p[P_HEAD + K - 2]
    if a_deg <= x1:
        # First piece with C_N(0) = 0: C_N = t (d0 + t (c2 + t c3)), t = alpha_deg.
        x0 = p[P_HEAD]
        h = x1 - x0
        d0 = p[off_d]
        d1 = p[off_d + 1]
        s = (p[off_y + 1] - p[off_y]) / h
        c2 = (3 * s - 2 * d0 - d1) / h
        c3 = (d0 + d1 - 2 * s) / (h * h)
        t = a_deg - x0
        return DEG * (d0 + t * (c2 + t * c3)) * _x_over_sin(min(alpha, 0.5 * math.pi))
    if a_deg >= xm:
        # Last piece about 180 deg (C_N(180) = 0), in powers of s = alpha_deg - 180 <= 0.
        xe = p[P_HEAD + K - 1]
        h = xm - xe
        d0 = p[off_d + K - 1]
        d1 = p[off_d + K - 2]
        sl = (p[off_y + K - 2] - p[off_y + K - 1]) / h
        c2 = (3 * sl - 2 * d0 - d1) / h
        c3 = (d0 + d1 - 2 * sl) / (h * h)
        s = a_deg - xe
        beta = min(max(math.pi - alpha, 0.0), 0.5 * math.pi)
        return -DEG * (d0 + s * (c2 + s * c3)) * _x_over_sin(beta)
    return _pchip_eval(p, off_y, off_d, K, a_deg) / math.sin(alpha)


@njit(cache=_CACHE)
def _rhs_into(y, p, out):
    """The docs/model.md state derivative of ``y`` (13,) into ``out`` (13,)."""
    u, v, w = y[0], y[1], y[2]
    pp, qq, rr = y[3], y[4], y[5]
    qn = math.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
    q0, q1, q2, q3 = y[6] / qn, y[7] / qn, y[8] / qn, y[9] / qn
    # R_EB from the normalised quaternion.
    R00 = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
    R01 = 2 * (q1 * q2 - q0 * q3)
    R02 = 2 * (q1 * q3 + q0 * q2)
    R10 = 2 * (q1 * q2 + q0 * q3)
    R11 = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
    R12 = 2 * (q2 * q3 - q0 * q1)
    R20 = 2 * (q1 * q3 - q0 * q2)
    R21 = 2 * (q2 * q3 + q0 * q1)
    R22 = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3

    m = p[P_M]
    K = int(p[P_NK])
    # Gravity: F = m R^T (0, 0, g), M = (0, 0, z_G) x F.
    mg = m * p[P_G]
    Fx = mg * R20
    Fy = mg * R21
    Fz = mg * R22
    zG = p[P_ZG]
    Mx = -zG * Fy
    My = zG * Fx
    Mz = 0.0

    # Aerodynamics at the centre of pressure (0, 0, z_cp).
    zcp = p[P_ZCP]
    vcx = u + qq * zcp
    vcy = v - pp * zcp
    vcz = w
    lat = math.sqrt(vcx * vcx + vcy * vcy)
    speed = math.sqrt(vcx * vcx + vcy * vcy + vcz * vcz)
    alpha = math.atan2(lat, vcz)
    CT = _pchip_eval(p, P_HEAD + K, P_HEAD + 2 * K, K, alpha * DEG)
    CNs = _cn_over_sin(p, K, alpha)
    rho, S0, D0 = p[P_RHO], p[P_S0], p[P_D0]
    hrs = 0.5 * rho * S0
    Fax = -hrs * CNs * speed * vcx
    Fay = -hrs * CNs * speed * vcy
    Faz = -hrs * CT * speed * speed
    damp = 0.25 * rho * S0 * D0 * D0 * p[P_CMQ] * speed
    Fx += Fax
    Fy += Fay
    Fz += Faz
    Mx += -zcp * Fay + damp * pp
    My += zcp * Fax + damp * qq

    # Generalised mass blocks: M_B + A.
    A11, A33, A15, A55, A66 = p[P_A11], p[P_A33], p[P_A15], p[P_A55], p[P_A66]
    mL = m + A11
    mA = m + A33
    Kc = p[P_K1] + A15
    IL = p[P_IXX] + A55
    IA = p[P_IZZ] + A66
    if p[P_FORM] == 1.0:
        # Tory-Ayres: body Kirchhoff terms with M_B, fluid velocity terms of Eqs. 11-12.
        Kb = p[P_K1]
        Ib = p[P_IXX]
        P0 = m * u + Kb * qq
        P1 = m * v - Kb * pp
        P2 = m * w
        P3 = -Kb * v + Ib * pp
        P4 = Kb * u + Ib * qq
        P5 = p[P_IZZ] * rr
        b0 = Fx - (qq * P2 - rr * P1) - A11 * (-v * rr + w * qq)
        b1 = Fy - (rr * P0 - pp * P2) - A11 * (-w * pp + u * rr)
        b2 = Fz - (pp * P1 - qq * P0) - A33 * (-u * qq + v * pp)
        b3 = Mx - (v * P2 - w * P1) - (qq * P5 - rr * P4) - (-A55 * qq * rr + A66 * qq * rr)
        b4 = My - (w * P0 - u * P2) - (rr * P3 - pp * P5) - (A55 * pp * rr - A66 * pp * rr)
        b5 = Mz - (u * P1 - v * P0) - (pp * P4 - qq * P3)
    else:
        # Kirchhoff: P = (M_B + A) nu; [omega x P_lin ; V x P_lin + omega x P_ang].
        P0 = mL * u + Kc * qq
        P1 = mL * v - Kc * pp
        P2 = mA * w
        P3 = -Kc * v + IL * pp
        P4 = Kc * u + IL * qq
        P5 = IA * rr
        b0 = Fx - (qq * P2 - rr * P1)
        b1 = Fy - (rr * P0 - pp * P2)
        b2 = Fz - (pp * P1 - qq * P0)
        b3 = Mx - (v * P2 - w * P1) - (qq * P5 - rr * P4)
        b4 = My - (w * P0 - u * P2) - (rr * P3 - pp * P5)
        b5 = Mz - (u * P1 - v * P0) - (pp * P4 - qq * P3)
    det = mL * IL - Kc * Kc
    out[0] = (IL * b0 - Kc * b4) / det
    out[1] = (IL * b1 + Kc * b3) / det
    out[2] = b2 / mA
    out[3] = (mL * b3 + Kc * b1) / det
    out[4] = (mL * b4 - Kc * b0) / det
    out[5] = b5 / IA
    # Kinematics (the raw quaternion, as in the contract: q_dot = 1/2 Omega(omega) q).
    r0, r1, r2, r3 = y[6], y[7], y[8], y[9]
    out[6] = 0.5 * (-pp * r1 - qq * r2 - rr * r3)
    out[7] = 0.5 * (pp * r0 + rr * r2 - qq * r3)
    out[8] = 0.5 * (qq * r0 - rr * r1 + pp * r3)
    out[9] = 0.5 * (rr * r0 + qq * r1 - pp * r2)
    out[10] = R00 * u + R01 * v + R02 * w + p[P_WIND]
    out[11] = R10 * u + R11 * v + R12 * w + p[P_WIND + 1]
    out[12] = R20 * u + R21 * v + R22 * w + p[P_WIND + 2]


@njit(cache=_CACHE)
def rhs(y, params):
    """``dy/dt`` (13,) of the state ``y`` (13,) for the parameter vector ``params`` (P,)."""
    out = np.empty(13)
    _rhs_into(y, params, out)
    return out


@njit(cache=_CACHE)
def rhs_many(ys, params, out):
    """``out[i] = rhs(ys[i], params)`` for states ``ys`` (N, 13) (a timing kernel)."""
    for i in range(ys.shape[0]):
        _rhs_into(ys[i], params, out[i])


@njit(cache=_CACHE)
def descent_speed(p):
    """Steady vertical descent speed ``sqrt(2 m g / (rho S0 C_T(0)))``, m/s."""
    K = int(p[P_NK])
    CT0 = p[P_HEAD + K]   # the interpolant equals the table at its knots
    return math.sqrt(2 * p[P_M] * p[P_G] / (p[P_RHO] * p[P_S0] * CT0))


@njit(cache=_CACHE)
def initial_state(p, theta0_deg):
    """The docs/model.md section 9 release: pitched by ``theta0`` about ``y_B``, air-relative
    velocity vertical at ``V_e``, at rest, at the origin."""
    y = np.zeros(13)
    half = 0.5 * theta0_deg * RAD
    q0, q2 = math.cos(half), math.sin(half)
    Ve = descent_speed(p)
    # V_B = R^T (0, 0, V_e) = V_e (R20, R21, R22) with q = (q0, 0, q2, 0).
    y[0] = Ve * (-2 * q0 * q2)
    y[1] = 0.0
    y[2] = Ve * (q0 * q0 - q2 * q2)
    y[6] = q0
    y[8] = q2
    return y


# -- Dormand-Prince 5(4) ---------------------------------------------------------------------
# Butcher tableau (Dormand & Prince 1980; Hairer, Norsett & Wanner, Table II.5.2).
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
# Error weights b - b_hat.
E1, E3, E4, E5, E6, E7 = (71 / 57600, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525,
                          -1 / 40)
SAFETY, FACMIN, FACMAX = 0.9, 0.2, 10.0


@njit(cache=_CACHE)
def _stage(y, h, k1, k2, k3, k4, k5, k6, a1, a2, a3, a4, a5, a6, out):
    for i in range(13):
        out[i] = y[i] + h * (a1 * k1[i] + a2 * k2[i] + a3 * k3[i] + a4 * k4[i] + a5 * k5[i]
                             + a6 * k6[i])


@njit(cache=_CACHE)
def _initial_step(y0, f0, p, rtol, atol, order, work, f1):
    """Hairer's starting step (II.4): ``h0 = 0.01 d0/d1``, refined by the second derivative."""
    d0 = 0.0
    d1 = 0.0
    for i in range(13):
        sc = atol + rtol * abs(y0[i])
        d0 += (y0[i] / sc) ** 2
        d1 += (f0[i] / sc) ** 2
    d0 = math.sqrt(d0 / 13)
    d1 = math.sqrt(d1 / 13)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    for i in range(13):
        work[i] = y0[i] + h0 * f0[i]
    _rhs_into(work, p, f1)
    d2 = 0.0
    for i in range(13):
        sc = atol + rtol * abs(y0[i])
        d2 += ((f1[i] - f0[i]) / sc) ** 2
    d2 = math.sqrt(d2 / 13) / h0
    dm = max(d1, d2)
    h1 = max(1e-6, h0 * 1e-3) if dm <= 1e-15 else (0.01 / dm) ** (1.0 / order)
    return min(100 * h0, h1)


@njit(cache=_CACHE)
def _pitch_terms(y):
    """``theta``, ``theta_dot``, tilt (rad, rad/s, rad) of a state."""
    qn = math.sqrt(y[6] ** 2 + y[7] ** 2 + y[8] ** 2 + y[9] ** 2)
    q0, q1, q2, q3 = y[6] / qn, y[7] / qn, y[8] / qn, y[9] / qn
    theta = math.asin(min(max(2 * (q0 * q2 - q3 * q1), -1.0), 1.0))
    phi = math.atan2(2 * (q0 * q1 + q2 * q3), 1 - 2 * (q1 * q1 + q2 * q2))
    thd = y[4] * math.cos(phi) - y[5] * math.sin(phi)
    tilt = math.acos(min(max(q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3, -1.0), 1.0))
    return theta, thd, tilt


# -- the online tracker of paradyn_jax/assessment.py (scalar port) ---------------------------
# Tracker state in a float array: indices below.
T_DIR, T_HI_T, T_HI_V, T_LO_T, T_LO_V = 0, 1, 2, 3, 4
T_EXT_T = 5        # 5..8, newest last
T_EXT_V = 9        # 9..12
T_NEXT, T_XI_SUM, T_PER_SUM, T_NCYC = 13, 14, 15, 16
T_LAST_XI = 17     # 17, 18
T_LAST_AMP, T_MAX_TILT, T_T_MID, T_Z_MID, T_T_LAST, T_Z_LAST, T_V_LAST = 19, 20, 21, 22, 23, 24, 25
T_SIZE = 26

SWING = EXTREMUM_SWING_DEG * RAD
RESOLVED = RESOLVED_AMPLITUDE_DEG * RAD
TUMBLE = DIVERGENCE_TILT_DEG * RAD


@njit(cache=_CACHE)
def _tracker_init(s, t0, theta0, tilt0, z0):
    s[:] = 0.0
    s[T_HI_T] = t0
    s[T_HI_V] = theta0
    s[T_LO_T] = t0
    s[T_LO_V] = theta0
    s[T_MAX_TILT] = tilt0
    s[T_T_MID] = np.nan
    s[T_Z_MID] = np.nan
    s[T_T_LAST] = t0
    s[T_V_LAST] = theta0
    s[T_Z_LAST] = z0


@njit(cache=_CACHE)
def _observe(s, t, v):
    """Hysteresis on one observed point of theta (an interior turning point or the end of the
    record: theta is monotone between turning points)."""
    direction = s[T_DIR]
    if direction >= 0 and v > s[T_HI_V]:
        s[T_HI_T] = t
        s[T_HI_V] = v
    if direction <= 0 and v < s[T_LO_V]:
        s[T_LO_T] = t
        s[T_LO_V] = v
    confirm_hi = direction >= 0 and v < s[T_HI_V] - SWING
    confirm_lo = (not confirm_hi) and direction <= 0 and v > s[T_LO_V] + SWING
    if not (confirm_hi or confirm_lo):
        return
    if confirm_hi:
        t_e, v_e = s[T_HI_T], s[T_HI_V]
        s[T_LO_T] = t
        s[T_LO_V] = v
        s[T_DIR] = -1.0
    else:
        t_e, v_e = s[T_LO_T], s[T_LO_V]
        s[T_HI_T] = t
        s[T_HI_V] = v
        s[T_DIR] = 1.0
    for j in range(3):
        s[T_EXT_T + j] = s[T_EXT_T + j + 1]
        s[T_EXT_V + j] = s[T_EXT_V + j + 1]
    s[T_EXT_T + 3] = t_e
    s[T_EXT_V + 3] = v_e
    s[T_NEXT] += 1.0
    n_ext = s[T_NEXT]
    amplitude = 0.5 * abs(s[T_EXT_V + 3] - s[T_EXT_V + 2])
    if n_ext >= 2:
        s[T_LAST_AMP] = amplitude
    if n_ext >= 4 and amplitude >= RESOLVED:
        a_k = 0.5 * abs(s[T_EXT_V + 1] - s[T_EXT_V + 0])
        delta = math.log(a_k / amplitude)
        xi = delta / math.sqrt(4 * math.pi ** 2 + delta ** 2)
        s[T_XI_SUM] += xi
        s[T_PER_SUM] += s[T_EXT_T + 2] - s[T_EXT_T + 0]
        s[T_NCYC] += 1.0
        s[T_LAST_XI] = s[T_LAST_XI + 1]
        s[T_LAST_XI + 1] = xi


@njit(cache=_CACHE)
def _segment(s, t_a, th_a, thd_a, t_b, th_b, thd_b, tilt_b, z_b, t1):
    """Feed one accepted step: the turning point inside it on the cubic Hermite interpolant
    of theta and its rate; the step end is kept for the end of the record."""
    kind = 0
    if thd_a > 0 and thd_b <= 0:
        kind = 1
    elif thd_a < 0 and thd_b >= 0:
        kind = -1
    if kind != 0:
        h = t_b - t_a
        c1 = h * thd_a
        c2 = 3 * (th_b - th_a) - 2 * h * thd_a - h * thd_b
        c3 = 2 * (th_a - th_b) + h * thd_a + h * thd_b
        # Root of c1 + 2 c2 s + 3 c3 s^2 in [0, 1], cancellation-free.
        disc = max(c2 * c2 - 3 * c3 * c1, 0.0)
        qq = -(c2 + (1.0 if c2 >= 0 else -1.0) * math.sqrt(disc + 1e-300))
        r2 = c1 / (1.0 if qq == 0 else qq)
        r1 = qq / (1.0 if c3 == 0 else 3 * c3)
        sr = r2 if (r2 >= 0 and r2 <= 1) else r1
        sr = min(max(sr, 0.0), 1.0)
        _observe(s, t_a + sr * h, th_a + sr * (c1 + sr * (c2 + sr * c3)))
    s[T_MAX_TILT] = max(s[T_MAX_TILT], tilt_b if math.isfinite(tilt_b) else math.inf)
    if t_b >= 0.5 * t1 and math.isnan(s[T_T_MID]):
        s[T_T_MID] = t_b
        s[T_Z_MID] = z_b
    s[T_T_LAST] = t_b
    s[T_V_LAST] = th_b
    s[T_Z_LAST] = z_b


@njit(cache=_CACHE)
def _finalize(s, final_alpha, solver_ok, out):
    """Metrics into ``out``: class, damping_ratio, period_s, amplitude_deg, cycles,
    descent_speed, final_alpha_deg, max_tilt_deg."""
    _observe(s, s[T_T_LAST], s[T_V_LAST])  # the end of the record
    n = s[T_NCYC]
    has = n > 0
    damping = s[T_XI_SUM] / n if has else np.nan
    period = s[T_PER_SUM] / n if has else np.nan
    quiet = (s[T_NEXT] == 0) or (s[T_T_LAST] - s[T_EXT_T + 3] > SETTLE_WINDOW_S)
    settled = quiet or (s[T_LAST_AMP] < RESOLVED)
    xi_end = 0.5 * (s[T_LAST_XI] + s[T_LAST_XI + 1]) if n >= 2 else s[T_LAST_XI + 1]
    growing = has and xi_end < -STEADY_XI and not settled
    steady = has and abs(xi_end) < STEADY_XI and not settled
    tumbled = not (s[T_MAX_TILT] < DIVERGENCE_TILT_DEG * RAD)
    divergent = tumbled or (not solver_ok) or growing or not math.isfinite(final_alpha)
    alpha_deg = final_alpha * DEG
    if divergent:
        cls = DIVERGENT
    elif steady:
        cls = LIMIT_CYCLE
    elif has:
        cls = CONVERGENT
    elif alpha_deg < GLIDE_ALPHA_DEG:
        cls = CRITICALLY_DAMPED
    else:
        cls = STEADY_GLIDE
    if cls == LIMIT_CYCLE:
        amplitude = s[T_LAST_AMP] * DEG
    elif cls == DIVERGENT:
        amplitude = np.nan
    else:
        amplitude = 0.0
    out[0] = cls
    out[1] = damping
    out[2] = period
    out[3] = amplitude
    out[4] = n
    out[5] = (s[T_Z_LAST] - s[T_Z_MID]) / (s[T_T_LAST] - s[T_T_MID])
    out[6] = alpha_deg
    out[7] = s[T_MAX_TILT] * DEG


# -- the integrator --------------------------------------------------------------------------
@njit(cache=_CACHE)
def _integrate(p, y, t0, t_end, h, rtol, atol, max_steps, track, s, t1_record, order,
               counts, stop_on_tumble):
    """Advance ``y`` (13,, in place) from ``t0`` to ``t_end`` with DP5(4); ``h`` is the first
    trial step (<= 0: Hairer's choice). With ``track`` every accepted step is fed to the
    tracker ``s``. ``counts`` (3,) accumulates steps, accepted, rejected.

    Returns ``(status, h_next)``: status 0 successful, 1 max_steps, 2 step size underflow or
    non-finite state, 3 stopped because the tilt passed ``DIVERGENCE_TILT_DEG`` (with
    ``track`` and ``stop_on_tumble``: the case is divergent whatever follows, as the sweep
    engine stops it too)."""
    k1 = np.empty(13)
    k2 = np.empty(13)
    k3 = np.empty(13)
    k4 = np.empty(13)
    k5 = np.empty(13)
    k6 = np.empty(13)
    k7 = np.empty(13)
    yt = np.empty(13)
    y1 = np.empty(13)
    _rhs_into(y, p, k1)
    if h <= 0:
        h = _initial_step(y, k1, p, rtol, atol, order, yt, k2)
    t = t0
    expo = 1.0 / order
    reject = False
    th_a, thd_a, _ = _pitch_terms(y)
    while t < t_end:
        if counts[0] >= max_steps:
            return 1, h
        last = t + h >= t_end
        hs = t_end - t if last else h
        _stage(y, hs, k1, k1, k1, k1, k1, k1, A21, 0.0, 0.0, 0.0, 0.0, 0.0, yt)
        _rhs_into(yt, p, k2)
        _stage(y, hs, k1, k2, k1, k1, k1, k1, A31, A32, 0.0, 0.0, 0.0, 0.0, yt)
        _rhs_into(yt, p, k3)
        _stage(y, hs, k1, k2, k3, k1, k1, k1, A41, A42, A43, 0.0, 0.0, 0.0, yt)
        _rhs_into(yt, p, k4)
        _stage(y, hs, k1, k2, k3, k4, k1, k1, A51, A52, A53, A54, 0.0, 0.0, yt)
        _rhs_into(yt, p, k5)
        _stage(y, hs, k1, k2, k3, k4, k5, k1, A61, A62, A63, A64, A65, 0.0, yt)
        _rhs_into(yt, p, k6)
        _stage(y, hs, k1, k1, k3, k4, k5, k6, B1, 0.0, B3, B4, B5, B6, y1)
        _rhs_into(y1, p, k7)
        err = 0.0
        finite = True
        for i in range(13):
            e = hs * (E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i]
                      + E7 * k7[i])
            yi = y1[i]
            if not math.isfinite(yi):
                finite = False
                yi = y[i]
            sc = atol + rtol * max(abs(y[i]), abs(yi))
            err += (e / sc) ** 2
        err = math.sqrt(err / 13)
        counts[0] += 1
        if finite and err <= 1.0:
            counts[1] += 1
            t_new = t_end if last else t + hs
            if track:
                th_b, thd_b, tilt_b = _pitch_terms(y1)
                _segment(s, t, th_a, thd_a, t_new, th_b, thd_b, tilt_b, y1[12], t1_record)
                th_a, thd_a = th_b, thd_b
            for i in range(13):
                y[i] = y1[i]
                k1[i] = k7[i]
            t = t_new
            if track and stop_on_tumble and not (s[T_MAX_TILT] < TUMBLE):
                return 3, h
            fac = FACMAX if err == 0.0 else min(FACMAX, max(FACMIN, SAFETY * err ** -expo))
            if reject:
                fac = min(fac, 1.0)
            reject = False
            # A step cut to reach t_end does not set the next one.
            h = max(h, hs * fac) if last else hs * fac
        else:
            counts[2] += 1
            reject = True
            if not finite or not math.isfinite(err):
                fac = FACMIN
            else:
                fac = max(FACMIN, SAFETY * err ** -expo)
            h = hs * fac
            if h < 1e-12 * max(abs(t), 1.0):
                return 2, h
    return 0, h


@njit(cache=_CACHE)
def _solve_ts(p, y0, ts, rtol, atol, max_steps, order):
    ys = np.empty((ts.shape[0], 13))
    y = y0.copy()
    ys[0] = y
    counts = np.zeros(3, np.int64)
    s = np.zeros(T_SIZE)
    h = -1.0
    status = 0
    for j in range(1, ts.shape[0]):
        status, h = _integrate(p, y, ts[j - 1], ts[j], h, rtol, atol, max_steps, False, s,
                               ts[-1], order, counts, False)
        if status != 0:
            ys[j:] = np.inf
            break
        ys[j] = y
    return ys, status, counts


def solve(params, y0, ts, *, rtol=1e-6, atol=1e-8, max_steps=100_000, error_order=5.0):
    """Integrate from ``y0`` at ``ts[0]``, stepping exactly onto every ``ts``.

    Returns ``(ys (T, 13), status, (steps, accepted, rejected))``; rows after a failure are
    ``inf``. ``error_order`` 5 is Hairer's exponent ``1/5``; diffrax's PID controller uses 6
    for Dopri5."""
    ys, status, counts = _solve_ts(np.asarray(params, float), np.asarray(y0, float),
                                   np.asarray(ts, float), float(rtol), float(atol),
                                   int(max_steps), float(error_order))
    return ys, int(status), tuple(int(c) for c in counts)


@njit(cache=_CACHE)
def _final_alpha(p, y):
    """Total angle of attack at the centre of pressure of a state, rad."""
    zcp = p[P_ZCP]
    vcx = y[0] + y[4] * zcp
    vcy = y[1] - y[3] * zcp
    return math.atan2(math.sqrt(vcx * vcx + vcy * vcy + 1e-300), y[2])


@njit(cache=_CACHE)
def _assess_one(p, theta0_deg, t1, rtol, atol, max_steps, order, stop_on_tumble, out):
    y = initial_state(p, theta0_deg)
    s = np.empty(T_SIZE)
    th0, _, tilt0 = _pitch_terms(y)
    _tracker_init(s, 0.0, th0, tilt0, y[12])
    counts = np.zeros(3, np.int64)
    status, _ = _integrate(p, y, 0.0, t1, -1.0, rtol, atol, max_steps, True, s, t1, order,
                           counts, stop_on_tumble)
    ok = status == 0 or status == 3
    for i in range(13):
        if not math.isfinite(y[i]):
            ok = False
    _finalize(s, _final_alpha(p, y), ok, out)
    out[8] = counts[0]
    out[9] = status


N_OUT = 10
OUT_NAMES = ("class", "damping_ratio", "period_s", "amplitude_deg", "cycles", "descent_speed",
             "final_alpha_deg", "max_tilt_deg", "steps", "status")


@njit(cache=_CACHE, parallel=True)
def _run_cases(params, theta0, t1, rtol, atol, max_steps, order, stop_on_tumble):
    n = params.shape[0]
    out = np.empty((n, N_OUT))
    for i in prange(n):
        _assess_one(params[i], theta0[i], t1, rtol, atol, max_steps, order, stop_on_tumble,
                    out[i])
    return out


def _to_dict(raw: np.ndarray) -> dict:
    out = {name: raw[:, j].copy() for j, name in enumerate(OUT_NAMES)}
    for key in ("class", "cycles", "steps", "status"):
        out[key] = out[key].astype(np.int64)
    return out


def run_cases(params_array, theta0, t1=60.0, rtol=1e-6, atol=1e-8, *, max_steps=200_000,
              error_order=5.0, stop_on_tumble=True) -> dict:
    """The docs/model.md section 9 assessment of N cases in parallel (``numba.prange``).

    Args:
        params_array: (N, P) parameter vectors (:func:`params_for_cases`).
        theta0: (N,) release pitch angles, deg (or a scalar).
        t1: end of the record, s. rtol, atol: DP5 tolerances.
        stop_on_tumble: stop a case once its tilt passes ``DIVERGENCE_TILT_DEG`` (it is
            divergent whatever follows; the sweep engine does the same).

    Returns:
        dict of (N,) arrays: ``class`` (index into ``paradyn_jax.CLASSES``), ``damping_ratio``,
        ``period_s``, ``amplitude_deg``, ``cycles``, ``descent_speed``, ``final_alpha_deg``,
        ``max_tilt_deg``, ``steps`` (attempted steps), ``status`` (index into :data:`STATUS`).
    """
    params_array = np.ascontiguousarray(np.atleast_2d(np.asarray(params_array, float)))
    th = np.broadcast_to(np.asarray(theta0, float), (params_array.shape[0],)).copy()
    raw = _run_cases(params_array, th, float(t1), float(rtol), float(atol), int(max_steps),
                     float(error_order), bool(stop_on_tumble))
    return _to_dict(raw)


def assess_case(params, theta0_deg=30.0, t1=60.0, rtol=1e-6, atol=1e-8, **kw) -> dict:
    """:func:`run_cases` for one case, as a dict of scalars."""
    out = run_cases(np.asarray(params, float)[None, :], np.asarray([theta0_deg], float), t1,
                    rtol, atol, **kw)
    return {k: v[0].item() for k, v in out.items()}


def set_threads(n: int) -> None:
    """Number of threads :func:`run_cases` uses."""
    numba.set_num_threads(int(n))


@njit(cache=_CACHE)
def _metrics_from_samples(p, ts, ys, solver_ok, out):
    s = np.empty(T_SIZE)
    th_a, thd_a, tilt0 = _pitch_terms(ys[0])
    _tracker_init(s, ts[0], th_a, tilt0, ys[0, 12])
    t1 = ts[-1]
    ok = solver_ok
    for j in range(1, ts.shape[0]):
        th_b, thd_b, tilt_b = _pitch_terms(ys[j])
        _segment(s, ts[j - 1], th_a, thd_a, ts[j], th_b, thd_b, tilt_b, ys[j, 12], t1)
        th_a, thd_a = th_b, thd_b
    for i in range(13):
        if not math.isfinite(ys[-1, i]):
            ok = False
    _finalize(s, _final_alpha(p, ys[-1]), ok, out)


def metrics_from_samples(params, ts, ys, solver_ok=True) -> dict:
    """Section 9 metrics of a trajectory sampled at ``ts`` (T,) with states ``ys`` (T, 13)
    (e.g. the dense output of ``solve_ivp``): the tracker fed sample to sample, as
    ``paradyn_jax.assessment.metrics_from_samples`` does."""
    out = np.empty(N_OUT)
    _metrics_from_samples(np.asarray(params, float), np.ascontiguousarray(ts, dtype=float),
                          np.ascontiguousarray(ys, dtype=float), bool(solver_ok), out)
    res = {name: out[j].item() for j, name in enumerate(OUT_NAMES[:8])}
    for key in ("class", "cycles"):
        res[key] = int(res[key])
    return res
