"""The benchmark comparators of ``benchmarks/numba_model.py`` (an independent NumPy + Numba
implementation of docs/model.md) agree with the JAX simulator: right-hand side, trajectory and the
section 9 metrics."""

import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("numba")
pytest.importorskip("scipy")

import paradyn_jax as pj  # noqa: E402
from paradyn_jax import assessment  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
import numba_model as nm  # noqa: E402

VARIANTS = [
    ("kirchhoff", "flat_circular", dict(mu15=0.03, mu66=0.1, z_cp=0.7)),
    ("kirchhoff", "aeroconical", dict(mu15=-0.02, z_cp=-0.4, wind_ned=[1.0, 2.0, 0.3])),
    ("tory_ayres", "flat_circular", dict(mu66=0.1, z_cp=0.7)),
    ("tory_ayres", "aeroconical", dict(wind_ned=[0.5, 0.0, 0.0])),
    ("none", "flat_circular", dict()),
]


def _states(rng, n):
    """Random states, with exact vertical flow (alpha = 0 and alpha = pi) among them."""
    ys = rng.normal(size=(n, 13)) * rng.choice([0.1, 1.0, 5.0], size=(n, 1))
    ys[:, 2] += 6.0
    ys[0::5, [0, 1, 3, 4]] = 0.0                  # alpha = 0 exactly (p = q = 0: at the cp too)
    ys[1::5, 2] = -np.abs(ys[1::5, 2])            # flow from below: alpha > 90 deg
    ys[2::5, [0, 1, 3, 4]] = 0.0
    ys[2::5, 2] = -np.abs(ys[2::5, 2]) - 0.1      # alpha = pi exactly
    return ys


@pytest.mark.parametrize("formulation, canopy, extra", VARIANTS)
def test_rhs_equals_vector_field(formulation, canopy, extra):
    system = pj.personnel(canopy, Cmq=-0.08, formulation=formulation, **extra)
    p = nm.params_from_system(system)
    # Eager vmap: one trace, no compile (the test runs five static configurations).
    vf = jax.vmap(pj.vector_field, in_axes=(None, 0, None))
    ys = _states(np.random.default_rng(abs(hash((formulation, canopy))) % 2**32), 60)
    ref = np.asarray(vf(0.0, jnp.asarray(ys), system))
    assert np.all(np.isfinite(ref))
    for y, r in zip(ys, ref):
        scale = np.abs(r) + np.linalg.norm(r)
        np.testing.assert_array_less(np.abs(nm.rhs(y, p) - r), 1e-12 * scale)
        np.testing.assert_array_less(np.abs(nm.rhs_numpy(0.0, y, p) - r), 1e-12 * scale)


def test_pchip_slopes_match_scipy():
    from scipy.interpolate import PchipInterpolator

    system = pj.personnel("flat_circular")
    x = np.asarray(system.aero_alpha_deg)
    for y in (np.asarray(system.aero_CT), np.asarray(system.aero_CN),
              np.array([0.0, 1.0, 1.0, 3.0, 2.0, 2.5, 0.0, 0.0, 4.0, 5.0, 6.0, 0.0, 1.0, 2.0,
                        0.0])):
        np.testing.assert_allclose(nm.pchip_slopes(x, y), PchipInterpolator(x, y)(x, 1),
                                   rtol=1e-13, atol=1e-15)


def test_initial_state_equals_jax():
    system = pj.personnel("aeroconical", mu11=0.3)
    p = nm.params_from_system(system)
    for theta0 in (0.0, 30.0, -12.5):
        np.testing.assert_allclose(nm.initial_state(p, theta0),
                                   np.asarray(pj.initial_state(system, theta0)),
                                   rtol=1e-14, atol=1e-14)


def test_dp5_trajectory_equals_simulate():
    system = pj.personnel("flat_circular", Cmq=-0.08, mu15=0.02)
    p = nm.params_from_system(system)
    y0 = np.asarray(pj.initial_state(system, 30.0))
    ts = np.linspace(0.0, 20.0, 11)
    ys, status, (steps, accepted, rejected) = nm.solve(p, y0, ts, rtol=1e-10, atol=1e-12)
    assert status == 0 and steps == accepted + rejected
    ref = pj.simulate(system, jnp.asarray(y0), jnp.asarray(ts),
                      config=pj.SolverConfig("tsit5", rtol=1e-10, atol=1e-12))
    np.testing.assert_allclose(ys, np.asarray(ref.ys), rtol=0, atol=1e-6)
    # At the benchmark tolerance the solve is still close to it (error, not agreement).
    ys6, status, _ = nm.solve(p, y0, ts, rtol=1e-6, atol=1e-8)
    assert status == 0
    assert np.max(np.abs(ys6 - np.asarray(ref.ys))) < 1e-2


def test_scipy_rhs_integrates_to_the_same_trajectory():
    from scipy.integrate import solve_ivp

    system = pj.personnel("flat_circular", Cmq=-0.08)
    p = nm.params_from_system(system)
    y0 = np.asarray(pj.initial_state(system, 30.0))
    ts = np.array([0.0, 5.0])
    sol = solve_ivp(nm.rhs_numpy, (0.0, 5.0), y0, method="DOP853", rtol=1e-10, atol=1e-12,
                    args=(p,), t_eval=ts)
    ys, _, _ = nm.solve(p, y0, ts, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sol.y.T, ys, rtol=0, atol=1e-7)


CASES = [dict(mu11=0.2, mu33=0.4), dict(mu11=0.0, mu33=1.0), dict(mu11=0.5, mu33=0.0)]


def test_run_cases_metrics_equal_assess_arrays():
    base = pj.personnel("flat_circular", Cmq=-0.08)
    params = nm.params_for_cases(base, mu11=[c["mu11"] for c in CASES],
                                 mu33=[c["mu33"] for c in CASES])
    got = nm.run_cases(params, 30.0, 60.0, rtol=1e-10, atol=1e-12)
    cfg = pj.SolverConfig(rtol=1e-10, atol=1e-12)
    fn = jax.jit(lambda s: assessment.assess_arrays(s, 30.0, 60.0, config=cfg))
    for i, case in enumerate(CASES):
        ref = fn(pj.replace(base, **case))
        assert int(got["class"][i]) == int(ref["class"]), case
        assert int(got["cycles"][i]) == int(ref["cycles"]), case
        assert got["status"][i] == 0
        for key in ("damping_ratio", "period_s", "amplitude_deg", "final_alpha_deg",
                    "descent_speed"):
            np.testing.assert_allclose(got[key][i], float(ref[key]), rtol=1e-4, atol=1e-4,
                                       err_msg=f"{key} {case}")
    # The same cases at the sweep tolerance keep their class.
    loose = nm.run_cases(params, np.full(3, 30.0), 60.0, rtol=1e-6, atol=1e-8)
    np.testing.assert_array_equal(loose["class"], got["class"])
    np.testing.assert_allclose(loose["damping_ratio"], got["damping_ratio"], atol=1e-3)


def test_specialised_kernel_agrees_with_the_general_one():
    """``benchmarks/numba_specialised.py`` (constants baked in, closed-form mass inverse,
    direct table lookup, inline arctangent, fastmath) does the general comparator's work: 16
    sweep cases at the sweep tolerance give the same classes and statuses, and damping ratios
    and periods within the spread that the last bit of the input already makes (a DP5(4)
    step sequence at rtol 1e-6 changes with it); its arctangent is within 2 ulp of
    ``math.atan2``."""
    import math

    import numba_specialised as ns

    base = pj.personnel("flat_circular", Cmq=-0.08, formulation="kirchhoff")
    rng = np.random.default_rng(16)
    mu11, mu33 = rng.uniform(0.0, 0.5, 16), rng.uniform(0.0, 1.0, 16)
    mu11[:3] = [c["mu11"] for c in CASES]
    mu33[:3] = [c["mu33"] for c in CASES]
    got = ns.build(base, rtol=1e-6, atol=1e-8, t1=60.0).run(mu11, mu33, 30.0)
    ref = nm.run_cases(nm.params_for_cases(base, mu11=mu11, mu33=mu33), np.full(16, 30.0),
                       60.0, rtol=1e-6, atol=1e-8)
    np.testing.assert_array_equal(got["class"], ref["class"])
    np.testing.assert_array_equal(got["status"], ref["status"])
    np.testing.assert_array_equal(got["cycles"] > 0, ref["cycles"] > 0)
    for key, median_tol, max_tol in (("damping_ratio", 1e-6, 1e-3), ("period_s", 1e-5, 1e-2),
                                     ("final_alpha_deg", 1e-5, 1e-2)):
        a, b = got[key], ref[key]
        np.testing.assert_array_equal(np.isfinite(a), np.isfinite(b), err_msg=key)
        d = np.abs(a - b)[np.isfinite(b)]
        assert np.median(d) <= median_tol and np.max(d) <= max_tol, (key, d)
    np.testing.assert_allclose(got["steps"], ref["steps"], rtol=0.05, atol=5)

    y = np.abs(rng.normal(size=3000)) * 10.0 ** rng.uniform(-6, 3, 3000)
    x = rng.normal(size=3000) * 10.0 ** rng.uniform(-6, 3, 3000)
    y[:10], x[10:20] = 0.0, 0.0
    for yi, xi in zip(y, x):
        exact = math.atan2(yi, xi)
        assert abs(ns.atan2_upper(yi, xi) - exact) <= 2 * np.spacing(exact), (yi, xi)
