"""Linear stability: trim, linear modes against nonlinear runs, exact sensitivities against
finite differences, and the ``paradyn stability`` command."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator
from scipy.optimize import brentq

import paradyn_jax as pj
from paradyn_jax import stability as st
from paradyn_jax.aero import pchip
from paradyn_jax.cli import main
from paradyn_jax.cli.stability import analyse
from paradyn_jax.kinematics import pitch
from paradyn_jax.presets import personnel_config
from paradyn_jax.solver_config import TRAJECTORY


def _trim(system, alpha_guess_deg=None):
    """The trim part of :func:`paradyn_jax.cli.stability.analyse`: one compiled program (trim,
    linearisation, eigenvalues and their derivatives) serves every system and start here."""
    return analyse(system, alpha_guess_deg)["trim"]


_vector_field = jax.jit(pj.vector_field)


def _system(canopy="flat_circular", **kw):
    return pj.personnel(canopy, **kw)


@pytest.fixture(scope="module")
def aero():
    """Aeroconical personnel system, baseline added mass (mu11 0.2, mu33 0.4), Cmq 0."""
    return _system("aeroconical")


@pytest.fixture(scope="module")
def flat():
    """Flat circular personnel system, baseline added mass, Cmq -0.08 (Table 1 value)."""
    return _system("flat_circular", Cmq=-0.08)


@pytest.fixture(scope="module")
def flat_report(flat):
    return analyse(flat)


@pytest.fixture(scope="module")
def aero_report(aero):
    return analyse(aero)


def _extrema(ts, th, t_skip):
    """Times and |values| of the local extrema of a densely sampled signal after t_skip,
    refined by a parabola through the three samples around each."""
    d = np.diff(th)
    idx = np.where(np.sign(d[1:]) != np.sign(d[:-1]))[0] + 1
    dt = ts[1] - ts[0]
    out_t, out_v = [], []
    for i in idx:
        if ts[i] < t_skip:
            continue
        y0, y1, y2 = th[i - 1], th[i], th[i + 1]
        off = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)
        out_t.append(ts[i] + off * dt)
        out_v.append(abs(y1 - 0.25 * (y0 - y2) * off))
    return np.array(out_t), np.array(out_v)


# ------------------------------------------------------------------------ trim ----
def test_aeroconical_trims_in_vertical_descent(aero, aero_report):
    tr = aero_report["trim"]
    assert tr["converged"] and tr["kind"] == "vertical_descent"
    assert tr["alpha_deg"] == pytest.approx(0.0, abs=1e-12)
    assert tr["theta_deg"] == pytest.approx(0.0, abs=1e-12)
    assert tr["u"] == pytest.approx(0.0, abs=1e-12)
    assert tr["w"] == pytest.approx(5.825, abs=5e-4)                     # docs/model.md section 7
    assert tr["speed"] == pytest.approx(float(pj.descent_speed(aero)), rel=1e-12)
    dy = _vector_field(0.0, jnp.asarray(tr["state"]), aero)
    assert np.max(np.abs(np.asarray(dy[:10]))) < 1e-10                   # at rest in the body
    # A glide guess still ends in vertical descent: the only trim of a stable canopy.
    assert _trim(aero, 15.0)["alpha_deg"] == pytest.approx(0.0, abs=1e-8)


def _cn_root(system, lo, hi):
    f = PchipInterpolator(np.asarray(system.aero_alpha_deg), np.asarray(system.aero_CN))
    return brentq(f, lo, hi, xtol=1e-13)


def test_flat_circular_without_munk_moment_trims_at_the_zero_of_cn():
    # A33 = A11: no steady Munk moment; z_cp = 0: the glide sits where C_N = 0 and the axis
    # is vertical (the aerodynamic force is along it and balances the weight).
    s = _system("flat_circular", mu11=0.3, mu33=0.3, Cmq=-0.08)
    tr = _trim(s)
    assert tr["converged"]
    assert tr["alpha_deg"] == pytest.approx(_cn_root(s, 11.0, 19.0), abs=1e-9)
    assert tr["theta_deg"] == pytest.approx(0.0, abs=1e-9)
    # The same with a zero between the knots (a user table, C_N raised by 0.015 near 15 deg).
    cfg = personnel_config("flat_circular", mu11=0.3, mu33=0.3, Cmq=-0.08)
    table = {"alpha_deg": list(np.asarray(s.aero_alpha_deg)), "CT": list(np.asarray(s.aero_CT)),
             "CN": list(np.asarray(s.aero_CN))}
    table["CN"][3] += 0.015
    cfg["canopy"]["aero"] = table
    u = pj.load_system(cfg)
    root = _cn_root(u, 11.0, 19.0)
    assert 10.5 < root < 14.9
    tr = _trim(u)
    assert tr["alpha_deg"] == pytest.approx(root, abs=1e-9)
    assert tr["cn_zero_deg"] == pytest.approx(root, abs=1e-9)
    # The automatic start is the upward zero of C_N, not vertical descent.
    assert tr["start_alpha_deg"] == pytest.approx(root, abs=0.05)


def test_munk_moment_moves_the_glide_trim(flat, flat_report):
    """A33 > A11: the steady Munk moment -(A33 - A11) u w turns the axis towards the flow;
    the trim balances it with the gravity moment (theta != 0) and a negative C_N."""
    tr = flat_report["trim"]
    assert tr["kind"] == "steady_glide" and tr["converged"]
    assert tr["cn_zero_deg"] == pytest.approx(15.0, abs=1e-9)
    shift = tr["alpha_deg"] - 15.0
    assert -2.0 < shift < -1.0                                     # measured: -1.676 deg
    assert abs(tr["theta_deg"]) > 0.5
    cn = float(pchip(flat.aero_alpha_deg, flat.aero_CN, jnp.asarray(tr["alpha_deg"])))
    assert cn < 0
    # A33 < A11 moves it the other way.
    assert _trim(_system("flat_circular", mu33=0.0, Cmq=-0.08))["alpha_deg"] > 15.5
    # Tory-Ayres (Eqs. 11-12) has no Munk moment: the glide at the zero of C_N with the axis
    # vertical is an exact steady state there, and not in the Kirchhoff model.
    for formulation, moment_free in (("tory_ayres", True), ("kirchhoff", False)):
        s = _system("flat_circular", formulation=formulation, Cmq=-0.08)
        a = np.radians(15.0)
        V = np.sqrt(2 * float(s.mass * s.g) / (float(s.rho * s.S0) * 0.74))   # C_T(15) = 0.74
        r = np.asarray(st.trim_residual(jnp.array([V * np.sin(a), V * np.cos(a), 0.0]), s))
        assert abs(r[1]) < 1e-12                   # the axial force balances the weight
        assert (np.max(np.abs(r)) < 1e-12) == moment_free, formulation


@pytest.mark.slow
def test_long_nonlinear_run_settles_at_the_trim(flat, flat_report):
    """A 200 s planar run from a small disturbance of the glide settles at the trim angle of
    attack (the glide is longitudinally stable: the pendulum mode decays)."""
    assert flat_report["pendulum"]["damping_ratio"] > 0
    ts = np.linspace(0.0, 200.0, 201)
    sol = pj.simulate(flat, pj.initial_state(flat, 12.0), ts, rtol=1e-9, atol=1e-11)
    y = np.asarray(sol.ys[-1])
    alpha = np.degrees(np.arctan2(np.hypot(y[0], y[1]), y[2]))
    tr = flat_report["trim"]
    assert alpha == pytest.approx(tr["alpha_deg"], abs=1e-5)
    assert abs(np.degrees(float(pitch(sol.ys[-1, 6:10])))) == pytest.approx(
        abs(tr["theta_deg"]), abs=1e-5)
    assert np.hypot(y[0], y[2]) == pytest.approx(tr["speed"], rel=1e-7)
    assert abs(y[4]) < 1e-8


def test_residual_of_the_full_model_vanishes_at_trim(flat_report, flat):
    tr = flat_report["trim"]
    assert tr["residual"] < 1e-12
    y = st.planar_state(tr["u"], tr["w"], np.radians(tr["theta_deg"]))
    np.testing.assert_allclose(np.asarray(y), tr["state"], atol=1e-14)
    dy = np.asarray(_vector_field(0.0, y, flat))
    assert np.max(np.abs(dy[:10])) < 1e-10


# ----------------------------------------------------------------------- modes ----
def test_modes_of_vertical_descent(aero, aero_report):
    A = np.asarray(aero_report["A"])
    lon, lat = list(st.LONGITUDINAL), list(st.LATERAL)
    assert np.all(A[np.ix_(lon, lat)] == 0) and np.all(A[np.ix_(lat, lon)] == 0)
    # attitude rows: e_dot = omega at trim
    np.testing.assert_allclose(A[6:, 3:6], np.eye(3), atol=1e-14)
    by_name = {m["name"]: m for m in aero_report["modes"]}
    pend = by_name["pendulum"]
    assert pend["kind"] == "oscillatory" and pend["stable"]
    assert set(pend["dominant"][:2]) == {"theta", "q"} and "u" in pend["dominant"]
    # the identical y-z plane has the same pendulum
    mirror = by_name["pendulum (lateral plane)"]
    np.testing.assert_allclose(mirror["eigenvalue"], pend["eigenvalue"], rtol=1e-8)
    assert by_name["heave"]["dominant"] == ["w"]
    assert aero_report["pendulum"]["damping_ratio"] == pytest.approx(pend["damping_ratio"])
    assert aero_report["pendulum"]["period_s"] == pytest.approx(pend["period_s"])


def test_the_jacobian_at_zero_incidence_is_the_central_difference(aero, aero_report):
    """At the aeroconical canopy's vertical trim the axial force has a kink in the lateral
    velocity (C_T is tabulated against the total angle of attack and its PCHIP slope at 0
    is -0.002 per degree, docs/model.md section 5): the one-sided differences of w_dot in u
    part by sign, and the linearisation is their mean, the central difference."""
    from paradyn_jax.stability.linearisation import reduced_vector_field

    state = jnp.asarray(aero_report["trim"]["state"])
    x0 = jnp.concatenate([state[:6], jnp.zeros(3)])
    f = jax.jit(lambda x: reduced_vector_field(x, state[6:10], aero))
    h = 1e-6
    cols = [(np.asarray(f(x0.at[j].add(h))), np.asarray(f(x0.at[j].add(-h)))) for j in range(9)]
    central = np.stack([(up - down) / (2 * h) for up, down in cols], axis=1)
    A = np.asarray(aero_report["A"])
    np.testing.assert_allclose(A, central, atol=1e-8 * np.max(np.abs(A)))
    f0 = np.asarray(f(x0))
    right, left = (cols[0][0][2] - f0[2]) / h, (f0[2] - cols[0][1][2]) / h   # dw_dot/du
    assert right == pytest.approx(-left, rel=1e-3) and abs(right) > 0.05
    assert A[2, 0] == pytest.approx(0.0, abs=1e-12)


def test_flat_circular_vertical_descent_is_statically_unstable():
    report = analyse(_system("flat_circular", Cmq=-0.08), 0.0)
    assert report["trim"]["alpha_deg"] == pytest.approx(0.0, abs=1e-12)
    lon = [m for m in report["modes"] if m["plane"] == "longitudinal"]
    assert any(m["kind"] == "real" and not m["stable"] for m in lon)   # divergence in alpha


@pytest.mark.slow
def test_linear_pendulum_mode_matches_a_small_nonlinear_run(aero, aero_report):
    """Period and damping of the linear pendulum mode against a theta0 = 2 deg release of the
    full model, measured from the theta(t) extrema (docs/model.md section 9 definitions)."""
    zeta, T = aero_report["pendulum"]["damping_ratio"], aero_report["pendulum"]["period_s"]
    assert 0.1 < zeta < 0.5 and 3.0 < T < 8.0
    ts = np.arange(0.0, 20.0 + 1e-9, 0.002)
    sol = pj.simulate(aero, pj.initial_state(aero, 2.0), ts, rtol=1e-10, atol=1e-12)
    th = np.asarray(pitch(sol.ys[:, 6:10]))
    t_ext, a_ext = _extrema(ts, th, t_skip=2.0)
    assert len(t_ext) >= 5
    t_ext, a_ext = t_ext[:5], a_ext[:5]
    period = 2 * np.mean(np.diff(t_ext))
    delta = np.mean(np.log(a_ext[:-2] / a_ext[2:]))                # per cycle
    xi = delta / np.sqrt(4 * np.pi**2 + delta**2)
    assert period == pytest.approx(T, rel=0.02)
    assert xi == pytest.approx(zeta, rel=0.02)


# --------------------------------------------------------------- sensitivities ----
@pytest.mark.parametrize("which", ["aero", "flat"])
def test_sensitivities_match_central_differences(which, aero, flat, aero_report, flat_report):
    system, report = (aero, aero_report) if which == "aero" else (flat, flat_report)
    fd = st.finite_difference_sensitivities(system)
    assert set(fd) == set(st.SENSITIVITY_PARAMETERS)
    for name, (dz, dT, _) in fd.items():
        ad = report["sensitivities"][name]
        assert ad["dzeta"] == pytest.approx(dz, rel=1e-5, abs=1e-9), name
        assert ad["dT"] == pytest.approx(dT, rel=1e-5, abs=1e-9), name
        # everything here moves the pendulum mode
        assert abs(dz) > 1e-5 and abs(dT) > 1e-4, name


class _TracesCounted:
    """How many programs JAX traces inside the ``with`` block (jax.monitoring's trace
    events; the listener stays registered, counting only while a block is open)."""

    _open: list = []

    def __enter__(self):
        if not hasattr(_TracesCounted, "_registered"):
            from jax import monitoring

            def listen(event, duration, **kwargs):
                for counter in _TracesCounted._open:
                    counter.traces += event.endswith("jaxpr_trace_duration")
            monitoring.register_event_duration_secs_listener(listen)
            _TracesCounted._registered = True
        self.traces = 0
        _TracesCounted._open.append(self)
        return self

    def __exit__(self, *exc):
        _TracesCounted._open.remove(self)


def test_any_choice_of_sensitivity_parameters_is_read_from_one_program(flat, flat_report):
    """The pendulum sensitivities differentiate every default parameter in one program: a
    subset of them, in any order, traces nothing new and gives the full table's numbers."""
    st.sensitivities(flat)                       # the program (compiled or from the cache)
    with _TracesCounted() as counted:
        some = st.sensitivities(flat, ("store_mass", "Cmq"))
        one = st.finite_difference_sensitivities(flat, ("mu33",))
    assert counted.traces == 0
    assert list(some["parameters"]) == ["store_mass", "Cmq"]
    for name, row in some["parameters"].items():
        full = flat_report["sensitivities"][name]
        assert row["dzeta"] == pytest.approx(full["dzeta"], rel=1e-12), name
        assert row["dT"] == pytest.approx(full["dT"], rel=1e-12), name
        assert row["value"] == float(st.parameter_value(flat, name))
    assert one["mu33"][0] == pytest.approx(flat_report["sensitivities"]["mu33"]["dzeta"],
                                           rel=1e-5)


def test_eigenvalue_derivative_forward_and_reverse():
    """d lambda = (V^-1 dA V)_ii of st.eigvals, in both modes, against central differences."""
    A = np.array([[-0.5, 1.2, 0.0, 0.3], [-1.1, -0.2, 0.4, 0.0],
                  [0.2, 0.0, -2.0, 0.5], [0.0, 0.7, -0.3, -1.0]])

    def f(a):
        lam = st.eigvals(a)
        i = jnp.argmax(lam.imag)                     # the oscillatory pair, Im > 0 member
        return jnp.stack([-lam[i].real / jnp.abs(lam[i]), lam[i].imag])

    G_rev = np.asarray(jax.jit(jax.jacrev(f))(jnp.asarray(A)))
    G_fwd = np.asarray(jax.jit(jax.jacfwd(f))(jnp.asarray(A)))
    f = jax.jit(f)
    h = 1e-6
    G_fd = np.zeros_like(G_rev)
    for i in range(4):
        for j in range(4):
            E = np.zeros_like(A)
            E[i, j] = h
            G_fd[:, i, j] = (np.asarray(f(jnp.asarray(A + E)))
                             - np.asarray(f(jnp.asarray(A - E)))) / (2 * h)
    np.testing.assert_allclose(G_rev, G_fd, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(G_fwd, G_rev, rtol=1e-12, atol=1e-14)


@pytest.mark.slow
def test_reverse_mode_through_trim(flat):
    """jax.grad of the trim angle of attack (implicit derivative) against central
    differences: more axial added mass, a larger Munk shift."""
    g = float(jax.jit(jax.grad(lambda m: st.trim(pj.replace(flat, mu33=m)).alpha_deg))(
        flat.mu33))
    h = 1e-5
    fd = (_trim(pj.replace(flat, mu33=flat.mu33 + h))["alpha_deg"]
          - _trim(pj.replace(flat, mu33=flat.mu33 - h))["alpha_deg"]) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-6)
    assert g < 0


@pytest.mark.slow
def test_large_disturbance_gradient_matches_finite_differences(flat):
    names = ("mu11", "mu33", "Cmq")
    res = st.large_disturbance_sensitivities(flat, names)
    base = pj.assess(flat)
    assert res["class"] == base["class"] == "convergent"
    # The same solve as the assessment's: both take the trajectory defaults (the same
    # program, bit for bit, as with the configuration given) ...
    given = st.large_disturbance_sensitivities(flat, names, config=TRAJECTORY)
    assert given["damping_ratio"] == res["damping_ratio"]
    # One program for every choice among the default parameters: another, in another
    # order, traces nothing and reads the same derivatives.
    with _TracesCounted() as counted:
        other = st.large_disturbance_sensitivities(flat, ("store_mass", "mu33"))
    assert counted.traces == 0
    assert other["parameters"]["mu33"] == res["parameters"]["mu33"]
    assert other["parameters"]["store_mass"]["dxi"] != 0
    assert pj.assess(flat, config=TRAJECTORY)["damping_ratio"] == base["damping_ratio"]
    # ... in another program, whose rounding the adaptive steps grow to ~3e-7 over the 60 s
    # record where LLVM forms no fused multiply-adds (the suite's level 0, tests/conftest.py).
    assert res["damping_ratio"] == pytest.approx(base["damping_ratio"], rel=1e-6)
    h = 1e-4
    for name in names:
        p = float(st.parameter_value(flat, name))
        up = pj.assess(pj.replace(flat, **{name: p + h}))
        down = pj.assess(pj.replace(flat, **{name: p - h}))
        assert up["cycles"] == down["cycles"] == base["cycles"]
        fd_xi = (up["damping_ratio"] - down["damping_ratio"]) / (2 * h)
        fd_T = (up["period_s"] - down["period_s"]) / (2 * h)
        assert res["parameters"][name]["dxi"] == pytest.approx(fd_xi, rel=3e-3), name
        assert res["parameters"][name]["dT"] == pytest.approx(fd_T, rel=3e-3, abs=1e-3), name


# ------------------------------------------------------------------------- CLI ----
def test_stability_command(tmp_path, capsys, flat_report):
    cfg = tmp_path / "flat.json"
    cfg.write_text(json.dumps(personnel_config("flat_circular", Cmq=-0.08)))
    out = tmp_path / "report.json"
    assert main(["stability", str(cfg), "--json", str(out), "--no-large"]) == 0
    text = capsys.readouterr().out
    assert "steady glide" in text and "pendulum" in text and "store_mass" in text
    report = json.loads(out.read_text())
    assert report["trim"]["alpha_deg"] == pytest.approx(flat_report["trim"]["alpha_deg"],
                                                        rel=1e-12)
    assert set(report["sensitivities"]) == set(st.SENSITIVITY_PARAMETERS)
    assert report["config"]["canopy"]["Cmq"] == -0.08
    assert len(report["A"]) == 9 and report["state_names"][7] == "theta"


@pytest.mark.parametrize("argv, message", [
    (["--alpha-guess", "120"], "--alpha-guess"),
    (["--params", "mu11,bogus"], "bogus"),
    (["--t1", "0"], "--t1"),
    (["--json", "/nonexistent/dir/x.json"], "does not exist"),
])
def test_stability_command_refuses_bad_input(tmp_path, capsys, argv, message):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps(personnel_config("aeroconical")))
    assert main(["stability", str(cfg), "--no-large", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err


def test_stability_command_refuses_a_bad_config(tmp_path, capsys):
    cfg = tmp_path / "bad.json"
    cfg.write_text(json.dumps({**personnel_config("aeroconical"), "extra": 1}))
    assert main(["stability", str(cfg), "--no-large"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "extra" in err
