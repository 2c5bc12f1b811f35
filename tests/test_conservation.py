"""Without air forces and gravity (rho = 0, g = 0) the Kirchhoff equations conserve the
kinetic energy 1/2 nu^T (M_B + A) nu and the linear impulse R(q) P_lin in NED. Tory-Ayres
does not: the paper's point that those equations are inconsistent."""

import jax.numpy as jnp
import numpy as np
import pytest

import paradyn_jax as pj
from paradyn_jax.added_mass import added_mass_tensor
from paradyn_jax.kinematics import rotation_matrix
from paradyn_jax.mass import rigid_body_mass

#: Relative kinetic-energy change of Tory-Ayres over the test's 20 s tumble (measured; the
#: README quotes it). Kirchhoff keeps it below 1e-9.
TORY_AYRES_ENERGY_CHANGE_MIN = 1e-2


def tumbling(formulation):
    system = pj.personnel("flat_circular", formulation=formulation, mu11=0.35, mu33=0.6,
                          mu55=0.02, mu66=0.0, mu15=0.02 if formulation == "kirchhoff" else 0.0,
                          g=0.0)
    # No air: a configuration file describes a parachute in air (the loader wants rho > 0,
    # for a finite descent speed), so the vacuum is made by replace(), which does not check.
    system = pj.replace(system, rho=0.0)
    y0 = jnp.array([1.0, -0.5, 6.0, 0.4, -0.7, 0.9, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    ts = jnp.linspace(0.0, 20.0, 401)
    sol = pj.simulate(system, y0, ts, config=pj.SolverConfig("dopri8", rtol=1e-12, atol=1e-12))
    assert bool(sol.ok)
    M = rigid_body_mass(system) + added_mass_tensor(system)
    nu = np.asarray(sol.ys[:, :6])
    P = np.stack([np.asarray(M.matvec(n)) for n in nu])
    energy = 0.5 * np.sum(nu * P, axis=1)
    impulse = np.stack([np.asarray(rotation_matrix(q)) @ p[:3]
                        for q, p in zip(np.asarray(sol.ys[:, 6:10]), P)])
    tilt = np.asarray(sol.tilt())
    return energy, impulse, tilt


def test_kirchhoff_conserves_energy_and_impulse():
    energy, impulse, tilt = tumbling("kirchhoff")
    assert np.ptp(tilt) > np.pi / 2  # genuinely tumbling
    assert np.max(np.abs(energy / energy[0] - 1)) < 1e-9
    scale = np.linalg.norm(impulse[0])
    assert np.max(np.linalg.norm(impulse - impulse[0], axis=1)) / scale < 1e-9


@pytest.mark.parametrize("formulation", ["none"])
def test_rigid_body_alone_conserves_energy(formulation):
    energy, impulse, _ = tumbling(formulation)
    assert np.max(np.abs(energy / energy[0] - 1)) < 1e-9


def test_tory_ayres_does_not_conserve_energy():
    energy, impulse, _ = tumbling("tory_ayres")
    change = np.max(np.abs(energy / energy[0] - 1))
    print(f"Tory-Ayres relative kinetic-energy change over 20 s: {change:.3g}")
    assert change > TORY_AYRES_ENERGY_CHANGE_MIN
