"""The model against an independent NumPy/SciPy implementation of docs/model.md
(tests/data, copied from the shared reference answers)."""

import jax
import numpy as np
import pytest

import paradyn_jax as pj


def test_vector_field_matches_every_reference_case(reference_vector_field):
    assert len(reference_vector_field) == 35
    for i, case in enumerate(reference_vector_field):
        system = pj.load_system(case["config"])
        dy = np.asarray(pj.vector_field(case["t"], np.asarray(case["y"]), system))
        ref = np.asarray(case["dy"])
        # Relative per component; components that are zero in exact arithmetic (planar
        # cases, alpha = 0) are held to round-off of the largest one.
        tol = 1e-10 * np.maximum(np.abs(ref), 1e-4 * np.abs(ref).max())
        bad = np.abs(dy - ref) > tol
        assert not bad.any(), (i, case["config"]["formulation"], np.flatnonzero(bad),
                               dy[bad], ref[bad])


def test_vector_field_is_jittable_and_matches_eager(reference_vector_field):
    case = reference_vector_field[0]
    system = pj.load_system(case["config"])
    y = np.asarray(case["y"])
    eager = pj.vector_field(0.0, y, system)
    jitted = jax.jit(pj.vector_field)(0.0, y, system)
    np.testing.assert_allclose(jitted, eager, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("index", [0, 1])
def test_trajectories_match_reference(reference_trajectories, index):
    traj = reference_trajectories[index]
    system = pj.load_system(traj["config"])
    ts = np.asarray(traj["ts"])
    ref = np.asarray(traj["ys"])
    y0 = pj.initial_state(system, traj["theta0_deg"])
    np.testing.assert_allclose(y0, ref[0], atol=1e-13)
    sol = pj.simulate(system, y0, ts, config=pj.SolverConfig("dopri8", rtol=1e-11, atol=1e-11))
    assert bool(sol.ok)
    err = np.abs(np.asarray(sol.ys) - ref)
    assert err.max() < 1e-6, err.max(axis=0)
