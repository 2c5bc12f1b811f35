"""The lane-pool sweep against the plain vmap path and single assessments, over one and two
devices, with failing cases recorded rather than raised."""

import os

import jax
import numpy as np
import pytest

import paradyn_jax as pj
from paradyn_jax.assessment import assess
from paradyn_jax.batch import LanesExecutor, VmapExecutor
from paradyn_jax.solver_config import SWEEP

sweep = pj.sweep
T1 = 40.0
LANES = LanesExecutor(lanes=8, chunk_size=16)
SETTINGS = dict(t1=T1, config=SWEEP, executor=LANES)
VMAP = dict(t1=T1, config=SWEEP, executor=VmapExecutor(chunk_size=8))
I_CONTROLLER = SWEEP.replace(pcoeff=0.0, icoeff=1.0)


@pytest.fixture(scope="module")
def system():
    return pj.personnel("flat_circular", Cmq=-0.08)


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(3)
    n = 24
    return {"mu11": rng.uniform(0, 0.5, n), "mu33": rng.uniform(0, 1, n),
            "theta0_deg": rng.uniform(10, 40, n)}


@pytest.fixture(scope="module")
def fast(system, cases):
    return sweep(system, cases, **SETTINGS)


def compare(a, b, *, xi_tol, period_rtol):
    assert list(a["class"]) == list(b["class"])
    both = np.isfinite(a["damping_ratio"]) & np.isfinite(b["damping_ratio"])
    assert np.array_equal(np.isfinite(a["damping_ratio"]), np.isfinite(b["damping_ratio"]))
    np.testing.assert_allclose(a["damping_ratio"][both], b["damping_ratio"][both], atol=xi_tol)
    np.testing.assert_allclose(a["period_s"][both], b["period_s"][both], rtol=period_rtol)
    np.testing.assert_allclose(a["amplitude_deg"], b["amplitude_deg"], atol=1e-3)


def test_fast_path_equals_vmap_path(system, cases, fast):
    ref = sweep(system, cases, **VMAP)
    assert set(fast["status"]) == {"successful"}
    assert len(set(fast["class"])) >= 2  # the sample spans more than one behaviour
    compare(fast, ref, xi_tol=2e-4, period_rtol=2e-4)


def test_controller_gains_reach_both_paths(system, cases, fast):
    # The controller's gains (default PI) are passed to the lanes and to the vmap reference
    # alike: with diffrax's I controller the two still agree, and the step counts change.
    sub = {k: v[:8] for k, v in cases.items()}
    lanes = sweep(system, sub, **{**SETTINGS, "config": I_CONTROLLER})
    ref = sweep(system, sub, **{**VMAP, "config": I_CONTROLLER})
    compare(lanes, ref, xi_tol=2e-4, period_rtol=2e-4)
    assert not np.array_equal(lanes["steps"], fast["steps"][:8])
    assert not np.array_equal(ref["steps"], sweep(system, sub, **VMAP)["steps"])


def test_one_configuration_gives_the_same_solve_in_simulate_and_sweep(system):
    # The lanes step with the adaptive-step rule of paradyn_jax.runge_kutta (diffeqsolve's
    # controller calls, first step and clipping at t1): the same SolverConfig gives
    # simulate's step count to the rounding of the error norm, which moves a few steps in
    # five hundred (3 % here, about as much as diffeqsolve and StageJacobianAdjoint's loop
    # differ), and the same metrics as assess to the tolerance.
    # (The release angle is a case value, as in the test above, so that the lanes run the
    # pool program that test compiled.)
    cfg = I_CONTROLLER
    s = pj.replace(system, mu11=0.25, mu33=0.5)
    sol = pj.simulate(s, pj.initial_state(s, 30.0), np.linspace(0.0, T1, 5), config=cfg)
    out = sweep(system, {"mu11": [0.25], "mu33": [0.5], "theta0_deg": [30.0]},
                **{**SETTINGS, "config": cfg})
    assert abs(int(out["steps"][0]) - int(sol.num_steps)) <= 0.03 * int(sol.num_steps)
    one = assess(s, 30.0, T1, config=cfg)
    assert out["class"][0] == one["class"]
    assert out["damping_ratio"][0] == pytest.approx(one["damping_ratio"], abs=2e-4)
    assert out["period_s"][0] == pytest.approx(one["period_s"], rel=2e-4)


def test_old_keywords_still_work_with_a_warning(system, cases, fast):
    sub = {k: v[:8] for k, v in cases.items()}
    with pytest.warns(DeprecationWarning, match="chunk_size, lanes"):
        old = sweep(system, sub, t1=T1, rtol=1e-6, atol=1e-8, lanes=8, chunk_size=16)
    for key in ("damping_ratio", "period_s", "steps"):
        np.testing.assert_array_equal(old[key], fast[key][:8])


def test_fast_path_equals_single_assess(system, cases, fast):
    for i in (0, 5, 11, 17):
        s = pj.replace(system, mu11=cases["mu11"][i], mu33=cases["mu33"][i])
        one = assess(s, cases["theta0_deg"][i], T1, config=pj.SolverConfig(rtol=1e-10,
                                                                           atol=1e-12))
        assert fast["class"][i] == one["class"]
        assert fast["cycles"][i] == one["cycles"]
        assert fast["damping_ratio"][i] == pytest.approx(one["damping_ratio"], abs=2e-4)
        assert fast["period_s"][i] == pytest.approx(one["period_s"], rel=2e-4)


def test_two_devices_equal_one(system, cases, fast):
    assert len(jax.devices()) == 2
    one = sweep(system, cases, **{**SETTINGS, "executor": LanesExecutor(
        lanes=8, chunk_size=16, devices=tuple(jax.devices()[:1]))})
    # The one- and two-device programs are compiled apart and may round differently, so
    # they agree to the integration tolerance (a case's result does not depend on its lane
    # or chunk: see the next test).
    compare(one, fast, xi_tol=1e-5, period_rtol=1e-5)


def test_results_do_not_depend_on_lane_or_chunk(system, cases, fast):
    order = np.random.default_rng(0).permutation(len(cases["mu11"]))
    other = sweep(system, {k: v[order] for k, v in cases.items()},
                  **{**SETTINGS, "executor": LanesExecutor(lanes=8, chunk_size=40)})
    for key in ("damping_ratio", "period_s", "amplitude_deg", "final_alpha_deg", "steps"):
        np.testing.assert_array_equal(other[key], fast[key][order])


def test_a_later_process_loads_the_stored_pool_and_agrees(system, cases, fast, monkeypatch):
    """Where the compilation cache is on (the suite has one) the pool program is kept in the
    program store: an engine made anew, as in a later process, loads it without a trace
    and gives the same results bit for bit."""
    from paradyn_jax import exported
    from paradyn_jax.batch import engine

    folder = exported.store_folder()
    assert folder and any(n.startswith("sweep-pool-") and n.endswith(exported.EXECUTABLE_SUFFIX)
                          for n in os.listdir(folder))
    monkeypatch.setattr(engine, "_ENGINES", {})
    traced, pool = [], engine._Engine._pool
    monkeypatch.setattr(engine._Engine, "_pool", lambda self, *a: traced.append(1) or pool(self, *a))
    again = sweep(system, cases, **SETTINGS)
    assert not traced
    assert list(again["class"]) == list(fast["class"])
    for key in ("damping_ratio", "period_s", "amplitude_deg", "final_alpha_deg", "steps"):
        np.testing.assert_array_equal(again[key], fast[key])


def test_the_stored_pool_is_keyed_by_every_setting_it_bakes_in(system):
    """The store finds a pool again by the ``repr`` of what the program bakes in (names,
    lanes, release angle, solver, controller): another tolerance is another key, and a
    setting with no faithful ``repr`` (a user's norm function) keeps the pool out of the
    store rather than risk another program's file. (Engines are built, nothing compiled.)"""
    import diffrax
    import equinox as eqx
    import jax.numpy as jnp

    from paradyn_jax.batch import engine

    mesh = engine._mesh(None)

    def signature(config, lanes=8, theta0_deg=30.0):
        return engine._Engine(system, ("mu11", "mu33"), config=config, lanes=lanes,
                              theta0_deg=theta0_deg, mesh=mesh)._signature()

    base = signature(SWEEP)
    assert base is not None and "Dopri5" in base and "rtol=1e-06" in base
    others = {signature(SWEEP.replace(rtol=1e-7)), signature(SWEEP, lanes=16),
              signature(SWEEP, theta0_deg=20.0), signature(I_CONTROLLER),
              signature(SWEEP.replace(solver="tsit5"))}
    assert base not in others and len(others) == 5

    def peak_norm(x):
        return jnp.max(jnp.abs(x))

    custom = eqx.tree_at(lambda c: c.stepsize_controller, SWEEP,
                         diffrax.PIDController(rtol=1e-6, atol=1e-8, norm=peak_norm))
    assert signature(custom) is None


def test_tail_bursts_and_whole_loops_change_nothing(system, cases, fast):
    # 64 lanes per device: once at most 32 still run, the pool steps only those (moved to
    # the front), 16 at a time; its bursts are compiled as whole loops (XLA's small-loop
    # pass), where the 8-lane pool of `fast` runs kernel by kernel. Each case's solve is the
    # same, bit for bit.
    from paradyn_jax.batch import xla_backend
    from paradyn_jax.batch.engine import TAIL_CHUNKS, narrow_width, pool_backend_options

    assert narrow_width(64) == 16 and narrow_width(32) is None and TAIL_CHUNKS == 2
    assert pool_backend_options(8) is None and pool_backend_options(32) is not None
    assert xla_backend.available()
    with pytest.MonkeyPatch.context() as env:
        env.setenv(xla_backend.WHOLE_LOOPS_ENV, "0")   # the escape hatch
        assert pool_backend_options(64) is None
    wide = sweep(system, cases, **{**SETTINGS, "executor": LanesExecutor(lanes=64)})
    for key in ("damping_ratio", "period_s", "amplitude_deg", "final_alpha_deg", "steps"):
        np.testing.assert_array_equal(wide[key], fast[key])
    assert list(wide["class"]) == list(fast["class"])


def test_whole_loop_option_reaches_only_the_programs_compiled_inside():
    import jax.numpy as jnp

    from paradyn_jax.batch import xla_backend

    def loop(x):
        return jax.lax.fori_loop(0, 50, lambda i, y: jnp.sin(y) * 0.5 + 1.0, x)

    x = jnp.linspace(0.0, 1.0, 4096)   # 32 kB: over XLA's own threshold, under the pool's
    with xla_backend.backend_extra_options(xla_backend.POOL_BACKEND_OPTIONS):
        whole = jax.jit(loop).lower(x).compile()
    plain = jax.jit(lambda x: loop(x) + 0.0).lower(x).compile()
    # The option's pass outlines the loop into one kernel (a call XLA tags small_call).
    assert "xla_cpu_small_call" in whole.as_text()
    assert "xla_cpu_small_call" not in plain.as_text()
    np.testing.assert_array_equal(whole(x), plain(x))


def test_failing_cases_are_recorded_and_the_sweep_goes_on(system):
    # Every sweep of this module sets the same names, so one compiled engine serves them all
    # (the base system, t1 and max_steps are arguments of the program, not constants).
    cases = {"mu11": np.array([0.2, -0.3, 0.2, 0.3]), "mu33": np.array([0.4, 0.4, np.nan, 0.5]),
             "theta0_deg": np.full(4, 30.0)}
    out = sweep(system, cases, **SETTINGS)
    assert list(out["status"]) == ["successful", "invalid_parameters", "invalid_parameters",
                                   "successful"]
    assert np.isnan(out["damping_ratio"][1]) and out["class"][1] == "divergent"
    assert np.isfinite(out["damping_ratio"][0])
    few = sweep(system, {"mu11": np.array([0.2, 0.3]), "mu33": np.array([0.4, 0.4]),
                         "theta0_deg": np.full(2, 30.0)},
                **{**SETTINGS, "config": SWEEP.replace(max_steps=50)})
    assert list(few["status"]) == ["max_steps_reached"] * 2
    assert list(few["class"]) == ["divergent"] * 2
    assert np.all(few["steps"] == 50)


def test_tumbling_case_stops_early_as_divergent():
    s = pj.personnel("flat_circular", Cmq=0.0, mu11=0.35, mu33=0.6)
    out = sweep(s, {"mu11": np.full(2, 0.35), "mu33": np.full(2, 0.6),
                    "theta0_deg": np.array([170.0, 30.0])}, **SETTINGS)
    assert out["class"][0] == "divergent" and out["status"][0] == "stopped_tumbling"


def test_bad_case_names_are_refused(system):
    with pytest.raises(pj.ParadynError, match="cases.mu12: unknown sweep value"):
        sweep(system, {"mu12": [0.1]})
    with pytest.raises(pj.ParadynError, match="cases.mu33: has 2 entries, others have 1"):
        sweep(system, {"mu11": [0.1], "mu33": [0.1, 0.2]})


def test_vector_field_rows_on_lanes_equals_one_state(system):
    # The model's one writing on rows of lanes (13, L), as the sweep engine calls it, is the
    # one-state vector field, for every formulation, at states far from the release (large
    # rates, unnormalised quaternions, one lane at alpha = 0 exactly); and the one-state form
    # matches the expanded equations of the paper (test_equations) and the reference vectors
    # (test_reference).
    import dataclasses

    import jax.numpy as jnp

    from paradyn_jax.eom import prepare_system, vector_field, vector_field_rows

    rng = np.random.default_rng(5)
    for formulation in ("kirchhoff", "tory_ayres", "none"):
        s = pj.replace(system, mu11=0.3, mu33=0.6, mu15=0.0 if formulation == "tory_ayres"
                       else 0.05, z_cp=0.4, Cmq=-0.1, wind_ned=jnp.array([1.0, -2.0, 0.5]))
        s = dataclasses.replace(s, formulation=formulation)
        p = prepare_system(s)
        Y = np.asarray(pj.initial_state(s, 30.0)) + rng.normal(size=(16, 13)) * 0.5
        Y[0, [0, 1, 3, 4]] = 0.0
        want = np.stack([np.asarray(vector_field(0.0, jnp.asarray(y), p)) for y in Y])
        lanes = jax.tree.map(lambda x: jnp.broadcast_to(x, (16,) + jnp.shape(x)),
                             dataclasses.replace(p, aero=None))
        got = vector_field_rows(jnp.asarray(Y.T), lanes, p.aero).T  # eager: no compile
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-12,
                                   atol=1e-12 * float(np.max(np.abs(want))))


def test_vector_field_rows_on_lanes_matches_reference_cases(reference_vector_field):
    # Every reference case of the independent NumPy model (tests/data) on rows of lanes
    # (13, L), as the sweep engine evaluates them: the cases that share a formulation and a
    # coefficient table are one call, each lane its own state and system (run eagerly: no
    # program to compile).
    import dataclasses

    import jax.numpy as jnp

    from paradyn_jax.eom import prepare_system, vector_field_rows

    groups: dict = {}
    for case in reference_vector_field:
        c = case["config"]
        groups.setdefault((c["formulation"], str(c["canopy"]["aero"])), []).append(case)
    assert sum(len(g) for g in groups.values()) == 35
    for key, cases in groups.items():
        prepared = [prepare_system(pj.load_system(c["config"])) for c in cases]
        # One lane shape for every call (16 lanes, the group's cases repeated).
        cases = [cases[i % len(cases)] for i in range(16)]
        ps = [prepared[i % len(prepared)] for i in range(16)]
        aero = ps[0].aero
        lanes = jax.tree.map(lambda *x: jnp.stack(x),
                             *(dataclasses.replace(p, aero=None) for p in ps))
        y = jnp.asarray(np.stack([c["y"] for c in cases], axis=1))
        dy = np.asarray(vector_field_rows(y, lanes, aero))
        ref = np.stack([c["dy"] for c in cases], axis=1)
        tol = 1e-10 * np.maximum(np.abs(ref), 1e-4 * np.abs(ref).max(axis=0))
        bad = np.abs(dy - ref) > tol
        assert not bad.any(), (key, np.argwhere(bad))


def test_lane_controller_equals_control_step():
    # The controller on rows of lanes makes diffrax's PID decision (through control_step):
    # acceptance, the times reached and next, the controller state, a NaN error and a
    # non-finite candidate rejected, the clipping at t1.
    import jax.numpy as jnp

    from paradyn_jax.runge_kutta import (control_step, control_step_lanes, end_clip_floor,
                                         lanes_controller_supported)

    ctrl = SWEEP.stepsize_controller
    assert lanes_controller_supported(ctrl)
    rng = np.random.default_rng(2)
    n = 64
    y = rng.normal(size=(n, 13))
    y1 = y + rng.normal(size=(n, 13)) * 1e-3
    err = rng.normal(size=(n, 13)) * 10.0 ** rng.uniform(-10, -5, (n, 1))
    err[0, 3] = np.nan
    y1[1, 2] = np.inf
    t = rng.uniform(0, 40, n)
    t[2] = 39.99
    tnext = t + rng.uniform(1e-3, 0.2, n)
    tnext[2] = 40.0
    state = (jnp.asarray(rng.uniform(0.5, 3, n)), jnp.asarray(rng.uniform(0.5, 3, n)),
             jnp.zeros(n, bool))
    t1 = jnp.asarray(40.0)
    floor = end_clip_floor(t1)
    order = 5
    want = jax.vmap(lambda *a: control_step(ctrl, order, None, *a[:5], a[5:], t1, floor))(
        jnp.asarray(t), jnp.asarray(tnext), jnp.asarray(y), jnp.asarray(y1), jnp.asarray(err),
        *state)
    got = control_step_lanes(ctrl, order, jnp.asarray(t), jnp.asarray(tnext),
                             jnp.asarray(y.T), jnp.asarray(y1.T), jnp.asarray(err.T), state,
                             t1, floor)
    assert 0 < int(np.sum(got.keep)) < n and not got.keep[0] and not got.keep[1]
    np.testing.assert_array_equal(np.asarray(got.keep), np.asarray(want.keep))
    for a, b in [(got.t, want.t), (got.tnext, want.tnext)] + list(
            zip(got.controller_state, want.controller_state)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13)
