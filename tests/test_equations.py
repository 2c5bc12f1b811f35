"""The general Kirchhoff form against the paper's expanded equations typed out as printed:
Eqs. (9)-(10) for the present model (with the errata of docs/model.md: the stray first row of
Eq. 10 dropped), Eqs. (5)-(6) + (11)-(12) for Tory-Ayres."""

import numpy as np
import pytest

import paradyn_jax as pj
from paradyn_jax.added_mass import added_mass_tensor
from paradyn_jax.eom import generalized_force, generalized_acceleration
from paradyn_jax.presets import personnel_config


def random_cases(formulation, n=12, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        cfg = personnel_config(rng.choice(["flat_circular", "aeroconical"]),
                               formulation=formulation,
                               mu11=rng.uniform(0, 1), mu33=rng.uniform(0, 1.5),
                               mu55=rng.uniform(0, 0.05), Cmq=rng.uniform(-0.2, 0),
                               z_cp=rng.uniform(-1, 1),
                               mu15=rng.uniform(-0.05, 0.05) if formulation == "kirchhoff" else 0.0,
                               mu66=0.0 if formulation == "kirchhoff" else rng.uniform(0, 0.3))
        system = pj.load_system(cfg)
        y = np.concatenate([rng.normal(0, 3, 3) + [0, 0, 6], rng.normal(0, 1, 3),
                            rng.normal(size=4), rng.normal(0, 10, 3)])
        yield system, y


def rigid_body_eqs_5_6(m, K1, Ixx, Iyy, Izz, nu, nu_dot):
    """The solid-body force and moment of Eqs. (5)-(6), as printed."""
    u, v, w, p, q, r = nu
    ud, vd, wd, pd, qd, rd = nu_dot
    F_B = [m * (ud - v * r + w * q) + K1 * (qd + r * p),
           m * (vd - w * p + u * r) - K1 * (pd - q * r),
           m * (wd - u * q + v * p) - K1 * (p**2 + q**2)]
    M_B = [Ixx * pd - K1 * (vd - w * p + u * r) - (Iyy - Izz) * q * r,
           Iyy * qd + K1 * (ud + w * q - v * r) + (Ixx - Izz) * p * r,
           Izz * rd + (Iyy - Ixx) * p * q]
    return F_B, M_B


def rigid_quantities(system):
    A = added_mass_tensor(system)
    return (float(system.mass), float(system.K1), float(system.Ixx), float(system.Ixx),
            float(system.Izz), float(A.lateral), float(A.axial), float(A.inertia_lateral),
            float(A.coupling), float(A.inertia_axial))


@pytest.mark.parametrize("seed", [0, 1])
def test_kirchhoff_equals_eqs_9_10_as_printed(seed):
    for system, y in random_cases("kirchhoff", seed=seed):
        u, v, w, p, q, r = y[:6]
        tau = np.asarray(generalized_force(system, y))
        ud, vd, wd, pd, qd, rd = np.asarray(generalized_acceleration(system, y[:6], tau))
        m, K1, Ixx, Iyy, Izz, A11, A33, A55, A15, A66 = rigid_quantities(system)
        assert A66 == 0.0  # Eq. (10) as printed has no A66
        F = [(m + A11) * (ud - v * r) + (m + A33) * w * q + (K1 + A15) * (qd + r * p),
             (m + A11) * (vd + u * r) - (m + A33) * w * p - (K1 + A15) * (pd - q * r),
             (m + A33) * wd - (m + A11) * (u * q - v * p) - (K1 + A15) * (p**2 + q**2)]
        M = [(Ixx + A55) * pd - (K1 + A15) * (vd - w * p + u * r)
             - (Iyy + A55 - Izz) * q * r + (A33 - A11) * v * w,
             (Iyy + A55) * qd + (K1 + A15) * (ud + w * q - v * r)
             + (Ixx + A55 - Izz) * p * r - (A33 - A11) * u * w,
             Izz * rd + (Iyy - Ixx) * p * q]
        np.testing.assert_allclose(np.r_[F, M], tau, rtol=1e-11,
                                   atol=1e-11 * np.abs(tau).max())


@pytest.mark.parametrize("seed", [0, 1])
def test_tory_ayres_equals_eqs_5_6_11_12_as_printed(seed):
    for system, y in random_cases("tory_ayres", seed=seed):
        u, v, w, p, q, r = y[:6]
        tau = np.asarray(generalized_force(system, y))
        ud, vd, wd, pd, qd, rd = np.asarray(generalized_acceleration(system, y[:6], tau))
        m, K1, Ixx, Iyy, Izz, A11, A33, A55, A15, A66 = rigid_quantities(system)
        F_B, M_B = rigid_body_eqs_5_6(m, K1, Ixx, Iyy, Izz, y[:6], (ud, vd, wd, pd, qd, rd))
        F_F = [A11 * (ud - v * r + w * q), A11 * (vd - w * p + u * r), A33 * (wd - u * q + v * p)]
        M_F = [A55 * (pd - q * r) + A66 * q * r, A55 * (qd + p * r) - A66 * p * r, A66 * rd]
        lhs = np.add(np.r_[F_B, M_B], np.r_[F_F, M_F])
        np.testing.assert_allclose(lhs, tau, rtol=1e-11, atol=1e-11 * np.abs(tau).max())


def test_none_is_the_rigid_body_alone():
    for system, y in random_cases("none", n=4):
        u, v, w, p, q, r = y[:6]
        tau = np.asarray(generalized_force(system, y))
        ud, vd, wd, pd, qd, rd = np.asarray(generalized_acceleration(system, y[:6], tau))
        m, K1, Ixx, Iyy, Izz, *_ = rigid_quantities(system)
        F_B, M_B = rigid_body_eqs_5_6(m, K1, Ixx, Iyy, Izz, y[:6], (ud, vd, wd, pd, qd, rd))
        np.testing.assert_allclose(np.r_[F_B, M_B], tau, rtol=1e-11,
                                   atol=1e-11 * np.abs(tau).max())


def test_block_inverse_equals_dense_solve():
    for system, y in random_cases("kirchhoff", n=4, seed=3):
        from paradyn_jax.mass import rigid_body_mass
        M = rigid_body_mass(system) + added_mass_tensor(system)
        b = y[:6]
        np.testing.assert_allclose(M.inverse().matvec(b), np.linalg.solve(np.asarray(M.dense()), b),
                                   rtol=1e-12)
        np.testing.assert_allclose(M.matvec(b), np.asarray(M.dense()) @ b, rtol=1e-13)

