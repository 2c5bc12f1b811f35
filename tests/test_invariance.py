"""Origin-shift invariance (docs/model.md section 3) and steady descent (section 7)."""

import jax.numpy as jnp
import numpy as np
import pytest

import paradyn_jax as pj
from paradyn_jax.kinematics import rotation_matrix
from paradyn_jax.presets import personnel_config


def shifted_config(config, d):
    """The same physical system with its reference point moved by ``d`` (m) along z_B."""
    cfg = {**config, "bodies": [dict(b) for b in config["bodies"]],
           "canopy": dict(config["canopy"]), "added_mass": dict(config["added_mass"])}
    m = sum(b["mass"] for b in cfg["bodies"])
    z_s = next(b["z"] for b in cfg["bodies"] if b["name"] == "store")
    am = cfg["added_mass"]
    A11 = am["mu11"] * m
    A15 = am["mu15"] * m * z_s
    A55 = am["mu55"] * m * z_s**2
    for b in cfg["bodies"]:
        b["z"] -= d
    cfg["canopy"]["z_cp"] -= d
    z_s2 = z_s - d
    am["mu15"] = (A15 - d * A11) / (m * z_s2)
    am["mu55"] = (A55 - 2 * d * A15 + d**2 * A11) / (m * z_s2**2)
    return cfg


@pytest.mark.parametrize("d", [2.0, -1.5])
def test_origin_shift_gives_the_same_motion(d):
    base = personnel_config("aeroconical", mu11=0.3, mu33=0.5, mu55=0.02, mu15=0.01,
                            Cmq=-0.05, z_cp=0.4, wind_ned=[1.0, -0.5, 0.0])
    s1 = pj.load_system(base)
    s2 = pj.load_system(shifted_config(base, d))
    y1 = np.asarray(pj.initial_state(s1, 25.0, phi0_deg=10.0, omega_B=(0.1, -0.2, 0.05)))
    # Same material motion: the new origin O' = O + d z_B moves with V + omega x (0, 0, d).
    offset = np.array([0.0, 0.0, d])
    y2 = y1.copy()
    y2[0:3] = y1[0:3] + np.cross(y1[3:6], offset)
    y2[10:13] = y1[10:13] + np.asarray(rotation_matrix(y1[6:10])) @ offset
    ts = jnp.linspace(0.0, 10.0, 101)
    cfg = pj.SolverConfig("dopri8", rtol=1e-11, atol=1e-11)
    a = pj.simulate(s1, y1, ts, config=cfg).ys
    b = pj.simulate(s2, y2, ts, config=cfg).ys
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_allclose(b[:, 3:10], a[:, 3:10], atol=1e-7)  # rates and attitude
    pos_O_from_b = np.stack([y[10:13] - np.asarray(rotation_matrix(y[6:10])) @ offset for y in b])
    np.testing.assert_allclose(pos_O_from_b, a[:, 10:13], atol=1e-6)
    vel_O_from_b = b[:, 0:3] - np.cross(b[:, 3:6], offset)
    np.testing.assert_allclose(vel_O_from_b, a[:, 0:3], atol=1e-7)
    assert np.ptp(a[:, 4]) > 0.1  # the motion is not trivial


@pytest.mark.parametrize("canopy, V_e", [("flat_circular", 6.178), ("aeroconical", 5.825)])
def test_steady_descent_stays_steady(canopy, V_e):
    system = pj.personnel(canopy, mu11=0.3, mu33=0.6, Cmq=-0.08)
    assert float(pj.descent_speed(system)) == pytest.approx(V_e, abs=5e-4)
    y0 = pj.initial_state(system, 0.0)
    dy = np.asarray(pj.vector_field(0.0, y0, system))
    assert np.max(np.abs(dy[:10])) < 1e-12
    np.testing.assert_allclose(dy[10:], [0, 0, V_e], atol=5e-4)
    sol = pj.simulate(system, y0, jnp.linspace(0.0, 30.0, 31))
    np.testing.assert_allclose(np.asarray(sol.ys[:, :10]), np.asarray(sol.ys[:1, :10]).repeat(31, 0),
                               atol=1e-9)
    np.testing.assert_allclose(np.asarray(sol.ys[-1, 12]), 30.0 * float(pj.descent_speed(system)),
                               rtol=1e-9)
