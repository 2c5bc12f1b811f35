"""The parameter layout of the comparators and the model's right-hand side in plain NumPy.

Independent of the JAX code (written from docs/model.md); imports NumPy only, so that a
plain SciPy script (``solve_ivp`` with :func:`rhs_numpy`) starts as fast as such a script
does: the comparator of ``bench_latency.py``. ``numba_model`` builds on it.
"""

from __future__ import annotations

import math

import numpy as np

DEG = 180.0 / math.pi          # degrees per radian
RAD = math.pi / 180.0

# -- parameter vector layout -----------------------------------------------------------------
P_FORM = 0      # 0 kirchhoff (and none: A = 0), 1 tory_ayres
P_M = 1         # total solid mass, kg
P_K1 = 2        # sum m_i z_i, kg m
P_IXX = 3       # lateral inertia about O, kg m^2
P_IZZ = 4       # axial inertia, kg m^2
P_A11 = 5
P_A33 = 6
P_A15 = 7
P_A55 = 8
P_A66 = 9
P_G = 10
P_ZG = 11
P_RHO = 12
P_S0 = 13
P_D0 = 14
P_CMQ = 15
P_ZCP = 16
P_WIND = 17     # 17, 18, 19
P_NK = 20       # number of knots K
P_HEAD = 21     # knots start here: alpha_deg[K], CT[K], dCT[K], CN[K], dCN[K]

FORMULATION_CODE = {"kirchhoff": 0, "none": 0, "tory_ayres": 1}


# -- NumPy right-hand side (for scipy.integrate.solve_ivp) -----------------------------------
def _pchip_np(x, yk, dk, xq):
    i = int(np.clip(np.searchsorted(x, xq, side="right") - 1, 0, x.shape[0] - 2))
    h = x[i + 1] - x[i]
    s = (yk[i + 1] - yk[i]) / h
    c2 = (3 * s - 2 * dk[i] - dk[i + 1]) / h
    c3 = (dk[i] + dk[i + 1] - 2 * s) / h**2
    t = xq - x[i]
    return yk[i] + t * (dk[i] + t * (c2 + t * c3)), (dk[i], c2, c3)


def _x_over_sin_np(x):
    return 1.0 + x**2 / 6.0 + 7.0 * x**4 / 360.0 if x < 1e-3 else x / np.sin(x)


def rhs_numpy(t, y, params):
    """``dy/dt`` (13,) written with NumPy arrays (``solve_ivp(fun=rhs_numpy, args=(p,))``)."""
    del t
    p = params
    y = np.asarray(y, float)
    K = int(p[P_NK])
    x = p[P_HEAD:P_HEAD + K]
    CTk, dCT = p[P_HEAD + K:P_HEAD + 2 * K], p[P_HEAD + 2 * K:P_HEAD + 3 * K]
    CNk, dCN = p[P_HEAD + 3 * K:P_HEAD + 4 * K], p[P_HEAD + 4 * K:P_HEAD + 5 * K]
    V, omega, quat = y[0:3], y[3:6], y[6:10]
    q0, q1, q2, q3 = quat / np.sqrt(quat @ quat)
    R = np.array([[q0**2 + q1**2 - q2**2 - q3**2, 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)],
                  [2 * (q1 * q2 + q0 * q3), q0**2 - q1**2 + q2**2 - q3**2, 2 * (q2 * q3 - q0 * q1)],
                  [2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), q0**2 - q1**2 - q2**2 + q3**2]])
    m = p[P_M]
    F = m * R.T @ np.array([0.0, 0.0, p[P_G]])
    r_G = np.array([0.0, 0.0, p[P_ZG]])
    tau = np.concatenate([F, np.cross(r_G, F)])
    r_cp = np.array([0.0, 0.0, p[P_ZCP]])
    v_c = V + np.cross(omega, r_cp)
    speed = np.sqrt(v_c @ v_c)
    alpha = np.arctan2(np.hypot(v_c[0], v_c[1]), v_c[2])
    a_deg = alpha * DEG
    CT, _ = _pchip_np(x, CTk, dCT, a_deg)
    if a_deg <= x[1]:
        _, (c1, c2, c3) = _pchip_np(x, CNk, dCN, 0.0)
        CNs = DEG * (c1 + a_deg * (c2 + a_deg * c3)) * _x_over_sin_np(min(alpha, np.pi / 2))
    elif a_deg >= x[-2]:
        # Mirror the last piece: C_N near 180 deg in powers of (a_deg - 180).
        xs, ys, ds = x[::-1][:2], CNk[::-1][:2], dCN[::-1][:2]
        h = xs[1] - xs[0]
        sl = (ys[1] - ys[0]) / h
        c2 = (3 * sl - 2 * ds[0] - ds[1]) / h
        c3 = (ds[0] + ds[1] - 2 * sl) / h**2
        s = a_deg - xs[0]
        beta = min(max(np.pi - alpha, 0.0), np.pi / 2)
        CNs = -DEG * (ds[0] + s * (c2 + s * c3)) * _x_over_sin_np(beta)
    else:
        CNs = _pchip_np(x, CNk, dCN, a_deg)[0] / np.sin(alpha)
    hrs = 0.5 * p[P_RHO] * p[P_S0]
    F_a = -hrs * np.array([CNs * speed * v_c[0], CNs * speed * v_c[1], CT * speed**2])
    damp = 0.25 * p[P_RHO] * p[P_S0] * p[P_D0] ** 2 * p[P_CMQ] * speed
    M_a = np.cross(r_cp, F_a) + damp * np.array([omega[0], omega[1], 0.0])
    tau = tau + np.concatenate([F_a, M_a])

    A11, A33, A15, A55, A66 = p[P_A11], p[P_A33], p[P_A15], p[P_A55], p[P_A66]
    K1, Ixx, Izz = p[P_K1], p[P_IXX], p[P_IZZ]

    def dense(lat, ax, Kc, IL, IA):
        return np.array([[lat, 0, 0, 0, Kc, 0], [0, lat, 0, -Kc, 0, 0], [0, 0, ax, 0, 0, 0],
                         [0, -Kc, 0, IL, 0, 0], [Kc, 0, 0, 0, IL, 0], [0, 0, 0, 0, 0, IA]],
                        float)

    M_B = dense(m, m, K1, Ixx, Izz)
    A = dense(A11, A33, A15, A55, A66)

    def kirchhoff(Mmat, nu):
        P = Mmat @ nu
        return np.concatenate([np.cross(nu[3:], P[:3]),
                               np.cross(nu[:3], P[:3]) + np.cross(nu[3:], P[3:])])

    nu = y[0:6]
    if p[P_FORM] == 1.0:
        u, v, w, pr, qr, rr = nu
        fluid = np.array([A11 * (-v * rr + w * qr), A11 * (-w * pr + u * rr),
                          A33 * (-u * qr + v * pr), (A66 - A55) * qr * rr,
                          (A55 - A66) * pr * rr, 0.0])
        b = tau - kirchhoff(M_B, nu) - fluid
    else:
        b = tau - kirchhoff(M_B + A, nu)
    nu_dot = np.linalg.solve(M_B + A, b)
    pr, qr, rr = omega
    Omega = np.array([[0, -pr, -qr, -rr], [pr, 0, rr, -qr], [qr, -rr, 0, pr], [rr, qr, -pr, 0]])
    q_dot = 0.5 * Omega @ quat
    x_dot = R @ V + p[P_WIND:P_WIND + 3]
    return np.concatenate([nu_dot, q_dot, x_dot])
