"""Periodic orbits by multiple shooting: the same orbit as single shooting on the baseline
cycle, and a strongly unstable cycle that single shooting cannot reach from a start 1e-3
off while multiple shooting does.

Independent answers: single shooting of the same cycle (itself checked against a long
simulation in tests/test_bifurcation.py), and a simulation of one period from the converged
start (it must come back to it)."""

import numpy as np
import pytest

import paradyn_jax as pj
from paradyn_jax.presets import personnel_config
from paradyn_jax.stability import periodic as P


@pytest.fixture(scope="module")
def system():
    """The flat circular personnel parachute (mu11 0.2, Cmq -0.08)."""
    return pj.load_system(personnel_config("flat_circular", Cmq=-0.08))


@pytest.fixture(scope="module")
def cycle_system(system):
    return pj.replace(system, mu33=0.6)


@pytest.fixture(scope="module")
def orbit(cycle_system):
    """The stable planar cycle a 30 deg release settles on at mu33 0.6 (single shooting)."""
    return pj.periodic_orbit(cycle_system, theta0_deg=30.0, planar=True, t_settle=120.0)


def test_three_arcs_give_the_single_shooting_orbit(cycle_system, orbit, monkeypatch):
    # Start the three arcs off the orbit (period and pitch moved), so that Newton works.
    x0 = orbit.x0.copy()
    x0[6] += 0.01
    traced = []
    field = P._variational_rhs
    monkeypatch.setattr(P, "_variational_rhs", lambda *a: traced.append(1) or field(*a))
    multi = P.shoot(cycle_system, x0, orbit.period_s * 1.01, segments=3)
    assert not traced  # the arcs reuse the compiled flow program: no new trace for m = 3
    assert multi.segments == 3 and multi.residual < 1e-9 and multi.iterations >= 2
    assert multi.period_s == pytest.approx(orbit.period_s, abs=1e-9)
    assert multi.amplitude_deg == pytest.approx(orbit.amplitude_deg, abs=1e-6)
    assert np.max(np.abs(multi.x0 - orbit.x0)) < 1e-9
    # Floquet multipliers from the product of the arcs' monodromies
    assert np.max(np.abs(multi.floquet_multipliers - orbit.floquet_multipliers)) < 1e-7
    assert np.max(np.abs(np.sort_complex(multi.lateral_multipliers)
                         - np.sort_complex(orbit.lateral_multipliers))) < 1e-6
    assert np.min(np.abs(multi.floquet_multipliers - 1.0)) < 1e-6
    assert multi.stable == orbit.stable and multi.stable_3d == orbit.stable_3d
    # the product is the whole period's monodromy: M f(x0) = f(x0)
    f0 = multi.flow_direction
    assert np.linalg.norm(multi.monodromy @ f0 - f0) < 1e-6 * np.linalg.norm(f0)
    # the stable cycle is well conditioned: "auto" keeps one arc
    assert P.shoot(cycle_system, orbit.x0, orbit.period_s, segments="auto").segments == 1


#: Starts of three arcs of the unstable cycle of the release's family at mu33 0.55 (the
#: branch past its fold; multiplier ~2.6e3), (u, w, q, theta) rounded to 1e-3, and its
#: period rounded to 0.01 s.
UNSTABLE_ARCS = np.array([[-0.836, 6.171, 0.0, 0.137],
                          [-0.329, 6.246, -0.087, -0.095],
                          [1.110, 6.242, 0.124, -0.063]])
UNSTABLE_T = 7.67


def test_strongly_unstable_cycle_needs_multiple_shooting(system):
    s = pj.replace(system, mu33=0.55)
    guess = np.zeros((3, 8))
    guess[:, list(P.PLANAR)] = UNSTABLE_ARCS
    multi = P.shoot(s, guess[0], UNSTABLE_T, segments=3, guess=guess)
    assert multi.residual < 1e-9 and not multi.stable
    mu_max = float(np.max(np.abs(multi.floquet_multipliers)))
    assert mu_max > 1e3
    # Independent check: one period of a simulation from y0 comes back to y0 (an error of
    # the solve grows by up to mu_max over the period).
    back = pj.simulate(s, multi.y0, np.linspace(0.0, multi.period_s, 6001))
    assert np.asarray(back.ys[-1, :6]) == pytest.approx(multi.y0[:6], abs=1e-3)
    theta = np.degrees(np.asarray(pj.kinematics.euler_angles(back.ys[:, 6:10])[:, 1]))
    assert 0.5 * (theta.max() - theta.min()) == pytest.approx(multi.amplitude_deg, abs=1e-3)
    # Single shooting from the same start (1e-3 off): the whole period's growth makes its
    # Newton matrix ill-conditioned, and it lands elsewhere (the trim, or another cycle).
    cond = {m: P.shooting_condition(s, multi, m) for m in (1, 3)}
    print("condition numbers of the shooting matrix at the cycle:", cond)
    assert cond[1] > 20 * cond[3]
    try:
        single = P.shoot(s, guess[0], UNSTABLE_T, segments=1)
    except pj.errors.SolveError:
        single = None
    assert single is None or abs(single.period_s - multi.period_s) > 1e-3
    # "auto" on the start alone sees the growth and takes several arcs
    fl = P._flow_np(s, guess[0], UNSTABLE_T, "mu11", 0.2, P.SHOOTING)
    assert P.choose_segments(fl, guess[0], UNSTABLE_T, True) >= 3
