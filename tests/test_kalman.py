"""The extended Kalman filter of fit.kalman: against a textbook linear Kalman filter in NumPy
on a linear toy model, its gradients against finite differences, the masking of missing
channels, and the parachute's multiplicative error state."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import paradyn_jax as pj
from fit.kalman import (ERROR_SIZE, PARACHUTE_ERROR_STATE, channels, ekf, flow,
                        parachute_filter, parachute_local, parachute_retract,
                        parachute_vector_field, signal_matrix, small_spd_inverse, whiteness)
from fit.signals import DEFAULT_SIGMA, model_signals

# -- the linear toy: a damped oscillator x' = A x + w, y = C x + v --------------------------

DT, N = 0.1, 60
C = np.array([[1.0, 0.0], [0.3, 1.0]])
R_DIAG = np.array([0.05**2, 0.1**2])
P0 = np.diag([0.5, 0.5])
X0 = np.array([1.0, 0.0])


def a_matrix(omega, zeta):
    return jnp.array([[0.0, 1.0], [-omega**2, -2.0 * zeta * omega]])


def f_toy(t, x, args):
    return a_matrix(args["omega"], args["zeta"]) @ x


def h_toy(x, args):
    return jnp.asarray(C) @ x


def exact_toy_transition(t0, t1, x, args):
    return jax.scipy.linalg.expm(a_matrix(args["omega"], args["zeta"]) * (t1 - t0)) @ x


def toy_data(seed=0, omega=1.3, zeta=0.1, q=(0.0, 0.04)):
    rng = np.random.default_rng(seed)
    A = np.asarray(a_matrix(omega, zeta))
    F = scipy.linalg.expm(A * DT)
    x = X0.copy()
    ys = []
    for k in range(N):
        if k:
            x = F @ x + np.sqrt(np.asarray(q) * DT) * rng.standard_normal(2)
        ys.append(C @ x + np.sqrt(R_DIAG) * rng.standard_normal(2))
    return np.arange(N) * DT, np.array(ys)


def rk4_matrix(A, h, n):
    """The transition matrix of n classical RK4 steps of size h/n of x' = A x."""
    hA = A * (h / n)
    T = np.eye(len(A)) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    return np.linalg.matrix_power(T, n)


def numpy_kf(F, Qd, ys, mask=None, R_scale=None):
    """A textbook linear Kalman filter: update at k = 0, then predict-update; rows of the
    channels not measured at a sample are removed; ``R_scale`` (N, m) multiplies each
    sample's measurement variances."""
    x, P = X0.copy(), P0.copy()
    nll, xs = 0.0, []
    for k, y in enumerate(ys):
        if k:
            x = F @ x
            P = F @ P @ F.T + Qd
        keep = np.isfinite(y) if mask is None else mask[k]
        if keep.any():
            R = R_DIAG if R_scale is None else R_DIAG * R_scale[k]
            H, Rk = C[keep], np.diag(R[keep])
            nu = y[keep] - H @ x
            S = H @ P @ H.T + Rk
            K = P @ H.T @ np.linalg.inv(S)
            x = x + K @ nu
            P = (np.eye(2) - K @ H) @ P @ (np.eye(2) - K @ H).T + K @ Rk @ K.T
            nll += 0.5 * (nu @ np.linalg.solve(S, nu) + np.linalg.slogdet(S)[1]
                          + keep.sum() * math.log(2 * math.pi))
        xs.append(x.copy())
    return nll, np.array(xs)


def _toy_filter(ys, omega, zeta, q, substeps=1, noise_discretization="euler",
                transition=None, tableau=None):
    args = {"omega": jnp.asarray(omega), "zeta": jnp.asarray(zeta)}
    return ekf(f_toy, h_toy, jnp.asarray(X0), jnp.asarray(P0), jnp.arange(N) * DT,
               jnp.asarray(ys), jnp.isfinite(ys), jnp.asarray(q), jnp.asarray(R_DIAG),
               args=args, substeps=substeps, noise_discretization=noise_discretization,
               transition=transition, tableau=tableau)


_toy_jit = jax.jit(_toy_filter, static_argnames=("substeps", "noise_discretization",
                                                 "transition"))


def run_toy(ys, omega=1.3, zeta=0.1, q=(0.0, 0.04), tableau=None, **kw):
    """The EKF of the toy (jitted; traceable inside a caller's jit)."""
    if tableau is not None:
        return _toy_filter(ys, omega, zeta, q, tableau=tableau, **kw)
    return _toy_jit(ys, omega, zeta, jnp.asarray(q, dtype=jnp.float64), **kw)


@pytest.mark.parametrize("disc", ["euler", "trapezoid"])
def test_linear_toy_equals_numpy_kalman_filter(disc):
    _, ys = toy_data()
    A = np.asarray(a_matrix(1.3, 0.1))
    F = rk4_matrix(A, DT, 4)
    Qc = np.diag([0.0, 0.04])
    Qd = Qc * DT if disc == "euler" else 0.5 * (F @ Qc @ F.T + Qc) * DT
    nll_np, xs_np = numpy_kf(F, Qd, ys)
    out = run_toy(ys, substeps=4, noise_discretization=disc)
    assert float(out.nll) == pytest.approx(nll_np, rel=1e-10)
    np.testing.assert_allclose(np.asarray(out.x_filt), xs_np, rtol=1e-10, atol=1e-12)


def test_exact_transition_equals_numpy_kalman_filter():
    _, ys = toy_data(seed=1)
    A = np.asarray(a_matrix(1.3, 0.1))
    F = scipy.linalg.expm(A * DT)
    Qd = np.diag([0.0, 0.04]) * DT
    nll_np, xs_np = numpy_kf(F, Qd, ys)

    out = run_toy(ys, transition=exact_toy_transition)
    assert float(out.nll) == pytest.approx(nll_np, rel=1e-10)
    np.testing.assert_allclose(np.asarray(out.x_filt), xs_np, rtol=1e-10, atol=1e-12)
    # RK4 with enough substeps converges to the same filter.
    fine = run_toy(ys, substeps=40)
    assert float(fine.nll) == pytest.approx(nll_np, rel=1e-8)


def test_tsit5_tableau_agrees_with_rk4():
    import diffrax
    args = {"omega": jnp.asarray(1.3), "zeta": jnp.asarray(0.1)}
    run = jax.jit(lambda x: (flow(f_toy, 0.0, 0.5, x, args, 20),
                             flow(f_toy, 0.0, 0.5, x, args, 20, diffrax.Tsit5().tableau)))
    a, b = run(jnp.asarray(X0))
    exact = scipy.linalg.expm(np.asarray(a_matrix(1.3, 0.1)) * 0.5) @ X0
    np.testing.assert_allclose(np.asarray(a), exact, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(b), exact, rtol=1e-8)


def _ar1(e, rho, scale=1.0):
    """The AR(1) series ``s_0 = e_0``, ``s_k = rho s_(k-1) + scale e_k`` driven by ``e``."""
    s = np.empty_like(e)
    s[0] = e[0]
    for k in range(1, e.size):
        s[k] = rho * s[k - 1] + scale * e[k]
    return s


def _central(fun, x, h):
    return (fun(x + h) - fun(x - h)) / (2 * h)


def holes_data():
    """Toy data with 30 % of the samples missing, and one sample with nothing measured."""
    _, ys = toy_data(seed=4)
    rng = np.random.default_rng(5)
    holes = ys.copy()
    holes[rng.random(ys.shape) < 0.3] = np.nan
    holes[7] = np.nan
    return holes


def test_toy_gradient_matches_finite_differences():
    ys = holes_data()

    def nll(omega, log_q):
        return run_toy(ys, omega=omega, q=jnp.stack([0.0, jnp.exp(log_q)])).nll
    g = jax.jit(jax.grad(nll, argnums=(0, 1)))(1.3, math.log(0.04))
    fd_w = _central(lambda w: float(nll(w, math.log(0.04))), 1.3, 1e-5)
    fd_q = _central(lambda s: float(nll(1.3, s)), math.log(0.04), 1e-5)
    assert float(g[0]) == pytest.approx(fd_w, rel=1e-6)
    assert float(g[1]) == pytest.approx(fd_q, rel=1e-6)


def test_missing_channels_equal_removed_channels():
    _, ys = toy_data(seed=4)
    # A whole channel missing: the filter of the other channel alone.
    no_second = ys.copy()
    no_second[:, 1] = np.nan
    a = run_toy(no_second)
    args = {"omega": jnp.asarray(1.3), "zeta": jnp.asarray(0.1)}
    b = jax.jit(lambda ys: ekf(f_toy, lambda x, args: jnp.asarray(C[:1]) @ x,
                               jnp.asarray(X0), jnp.asarray(P0), jnp.arange(N) * DT, ys,
                               jnp.isfinite(ys), jnp.array([0.0, 0.04]),
                               jnp.asarray(R_DIAG[:1]), args=args))(jnp.asarray(ys[:, :1]))
    assert float(a.nll) == pytest.approx(float(b.nll), rel=1e-12)
    np.testing.assert_allclose(np.asarray(a.x_filt), np.asarray(b.x_filt), rtol=1e-12,
                               atol=1e-14)
    # Scattered NaN: the NumPy filter with those rows removed sample by sample.
    holes = holes_data()
    F = rk4_matrix(np.asarray(a_matrix(1.3, 0.1)), DT, 1)
    nll_np, xs_np = numpy_kf(F, np.diag([0.0, 0.04]) * DT, holes)
    c = run_toy(holes)
    assert float(c.nll) == pytest.approx(nll_np, rel=1e-10)
    np.testing.assert_allclose(np.asarray(c.x_filt), xs_np, rtol=1e-10, atol=1e-12)
    assert np.all(np.asarray(c.innovations)[np.isnan(holes)] == 0.0)


def test_whiteness_of_white_noise():
    rng = np.random.default_rng(6)
    nu = rng.standard_normal((2000, 2)) * np.array([1.0, 2.0])
    S = np.broadcast_to(np.diag([1.0, 4.0]), (2000, 2, 2))
    w = whiteness(nu, S, np.ones((2000, 2), bool))
    assert np.all(np.abs(w["lag1"]) < 4 / math.sqrt(2000))
    assert np.all(w["p_value"] > 1e-3)
    np.testing.assert_allclose(w["std"], 1.0, rtol=0.1)
    colored = np.cumsum(nu, axis=0) * 0.1
    assert np.all(whiteness(colored, S, np.ones((2000, 2), bool))["lag1"] > 0.9)


def test_whiteness_of_a_slower_channel_counts_its_own_samples():
    """A channel measured every 20th row (5 Hz among 100 Hz): its lag 1 is its next sample,
    so AR(1) innovations of its own samples show their coefficient, white ones none."""
    rng = np.random.default_rng(7)
    n, every, phi = 8000, 20, 0.6
    e = rng.standard_normal(n // every)
    ar = np.empty_like(e)
    ar[0] = e[0]
    for k in range(1, e.size):
        ar[k] = phi * ar[k - 1] + math.sqrt(1 - phi**2) * e[k]
    nu = np.zeros((n, 2))
    mask = np.zeros((n, 2), bool)
    mask[::every] = True
    nu[::every, 0] = ar
    nu[::every, 1] = rng.standard_normal(n // every)
    w = whiteness(nu, np.broadcast_to(np.eye(2), (n, 2, 2)), mask)
    assert w["n"][0] == n // every
    assert abs(w["lag1"][0] - phi) < 4 / math.sqrt(n // every)
    assert abs(w["lag1"][1]) < 4 / math.sqrt(n // every)
    assert w["p_value"][0] < 1e-6 < w["p_value"][1]


# -- the parachute -----------------------------------------------------------------------------

NAMES = ("theta", "phi", "psi", "p", "q", "r", "vel_ned")


@jax.jit
def _mapping(x, d):
    x1 = parachute_retract(x, d)
    J = jax.jacfwd(lambda e: parachute_local(parachute_retract(x, e), x))(jnp.zeros(ERROR_SIZE))
    return x1, parachute_local(x1, x), J


def test_error_state_mapping_is_consistent():
    q = np.array([0.9, 0.1, -0.3, 0.2])
    x = np.concatenate([[0.5, -0.2, 6.0, 0.1, -0.2, 0.05], q / np.linalg.norm(q), [1, 2, 3]])
    d = np.array([0.1, -0.2, 0.3, 0.01, 0.02, -0.03, 0.05, -0.02, 0.04, 1.0, -1.0, 0.5])
    x1, back, J = _mapping(jnp.asarray(x), jnp.asarray(d))
    assert float(jnp.linalg.norm(x1[6:10])) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(np.asarray(back), d, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.asarray(J), np.eye(ERROR_SIZE), atol=1e-14)
    assert PARACHUTE_ERROR_STATE.retract is parachute_retract


@pytest.fixture(scope="module")
def short_drop():
    """1.2 s at 25 Hz of a tumbling release with psi near 180 deg (RK4, 20 steps a sample),
    default noise, 10 % of the samples missing."""
    system = pj.personnel("flat_circular", Cmq=-0.08, mu11=0.2, mu33=0.4)
    ts = np.arange(31) / 25.0

    @jax.jit
    def truth(system):
        x0 = pj.initial_state(system, 20.0, phi0_deg=5.0, psi0_deg=178.0,
                              omega_B=(0.05, -0.05, 0.3))

        def step(x, t):
            x = flow(parachute_vector_field, t, t + 0.04, x, system, 20)
            return x, x
        ys = jnp.concatenate([x0[None], jax.lax.scan(step, x0, ts[:-1])[1]])
        return x0, model_signals(system, ys, NAMES)
    x0, clean = truth(system)
    clean = {k: np.asarray(v) for k, v in clean.items()}
    rng = np.random.default_rng(3)
    values = {}
    for n in NAMES:
        v = clean[n] + DEFAULT_SIGMA[n] * rng.standard_normal(clean[n].shape)
        v[rng.random(len(ts)) < 0.1] = np.nan
        values[n] = v
    drop = {"time": ts, "initial_state": np.asarray(x0), "values": values}
    sig = np.concatenate([np.broadcast_to(DEFAULT_SIGMA[n], (len(channels([n])),))
                          for n in NAMES])
    return system, drop, sig


def _parachute(system, drop, sig, mu11, log_q, ys):
    P0 = jnp.diag(jnp.array([0.3] * 3 + [0.05] * 3 + [0.05] * 3 + [1.0] * 3) ** 2)
    Q = jnp.zeros(ERROR_SIZE).at[0:2].set(jnp.exp(log_q)).at[2].set(0.01).at[3:6].set(1e-3)
    return parachute_filter(pj.replace(system, mu11=mu11), jnp.asarray(drop["time"]), ys,
                            jnp.isfinite(ys), NAMES, jnp.asarray(drop["initial_state"]), P0, Q,
                            jnp.asarray(sig**2))


def _measured(drop):
    return signal_matrix(drop["values"], NAMES)


def test_parachute_filter_keeps_unit_quaternions_and_wraps_angles(short_drop):
    system, drop, sig = short_drop
    run = jax.jit(lambda ys: _parachute(system, drop, sig, 0.25, math.log(0.05), ys))
    ys = _measured(drop)
    out = run(jnp.asarray(ys))
    assert np.isfinite(float(out.nll))
    norms = np.linalg.norm(np.asarray(out.x_filt)[:, 6:10], axis=1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-14)           # the MEKF's mean stays unit
    # psi near 180 deg: the wrapped innovations are small, and 2 pi changes nothing.
    assert np.max(np.abs(np.asarray(out.innovations)[:, 2])) < 0.1
    shifted = ys.copy()
    shifted[::2, 2] += 2 * math.pi
    other = run(jnp.asarray(shifted))
    assert float(other.nll) == pytest.approx(float(out.nll), rel=1e-12)
    # The dropouts are masked: no innovation where a sample is missing.
    assert np.all(np.asarray(out.innovations)[~np.isfinite(ys)] == 0.0)


@pytest.mark.slow
def test_parachute_reverse_mode_gradient_matches_finite_differences(short_drop):
    """``jax.grad`` through the parachute filter (the fit itself uses forward mode,
    tests/test_filter_error.py)."""
    system, drop, sig = short_drop
    ys = jnp.asarray(_measured(drop))
    f = jax.jit(lambda mu, lq: _parachute(system, drop, sig, mu, lq, ys).nll)
    g = jax.jit(jax.grad(f, argnums=(0, 1)))(0.25, math.log(0.05))
    fd_mu = _central(lambda mu: float(f(mu, math.log(0.05))), 0.25, 1e-5)
    fd_q = _central(lambda s: float(f(0.25, s)), math.log(0.05), 1e-5)
    assert float(g[0]) == pytest.approx(fd_mu, rel=1e-5)
    assert float(g[1]) == pytest.approx(fd_q, rel=1e-5)


# -- the cheaper transition, per-sample noise, the scores ---------------------------------------

def test_taylor_transition_is_the_rk4_matrix_and_its_filter_the_numpy_one():
    """``transition_jacobian="taylor"`` on the linear toy: the RK4 transition matrix of the
    linear model (the same filter as the exact flow Jacobian), here with per-sample noise
    factors ``R_scale`` against the NumPy filter with those variances."""
    from fit.kalman import taylor_transition
    A = np.asarray(a_matrix(1.3, 0.1))
    np.testing.assert_allclose(np.asarray(taylor_transition(jnp.asarray(A), DT, 3)),
                               rk4_matrix(A, DT, 3), rtol=1e-13, atol=1e-15)
    ys = holes_data()
    scale = np.random.default_rng(8).uniform(0.2, 1.0, ys.shape)
    F = rk4_matrix(A, DT, 2)
    Qc = np.diag([0.0, 0.04])
    Qd = 0.5 * (F @ Qc @ F.T + Qc) * DT

    nll_np, xs_np = numpy_kf(F, Qd, ys, R_scale=scale)
    args = {"omega": jnp.asarray(1.3), "zeta": jnp.asarray(0.1)}
    out = jax.jit(lambda ys, sc: ekf(
        f_toy, h_toy, jnp.asarray(X0), jnp.asarray(P0), jnp.arange(N) * DT, ys,
        jnp.isfinite(ys), jnp.asarray(np.diag(Qc)), jnp.asarray(R_DIAG), args=args,
        substeps=2, noise_discretization="trapezoid", transition_jacobian="taylor",
        R_scale=sc))(jnp.asarray(ys), jnp.asarray(scale))
    assert float(out.nll) == pytest.approx(nll_np, rel=1e-10)
    np.testing.assert_allclose(np.asarray(out.x_filt), xs_np, rtol=1e-10,
                               atol=1e-12)


def test_scores_sum_to_the_gradient():
    """The per-sample scores of the toy (forward-mode derivatives of the innovations and
    their covariances) sum to the finite-difference gradient of the likelihood."""
    from fit.kalman import innovation_scores
    ys = holes_data()

    def nu_S(theta):
        out = run_toy(ys, omega=theta[0], q=jnp.stack([0.0, jnp.exp(theta[1])]))
        return out.innovations, out.S
    theta = jnp.array([1.25, math.log(0.05)])
    (J_nu, J_S) = jax.jit(jax.jacfwd(nu_S))(theta)
    nu, S = nu_S(theta)
    total = np.asarray(innovation_scores(J_nu, J_S, nu, S)).sum(axis=0)
    for j in range(2):
        e = np.zeros(2)
        e[j] = 1e-5
        fd = _central(lambda h: float(run_toy(
            ys, omega=theta[0] + h * (j == 0),
            q=jnp.stack([0.0, jnp.exp(theta[1] + h * (j == 1))])).nll), 0.0, 1e-5)
        assert total[j] == pytest.approx(fd, rel=1e-6)


def test_score_covariance_is_the_long_run_variance():
    """Newey-West on an AR(1) series ``s_k = rho s_{k-1} + e_k``: ``G / N`` tends to the
    long-run variance ``1 / (1 - rho)^2``, where the lag-0 sum alone gives
    ``1 / (1 - rho^2)``."""
    from fit.kalman import score_covariance
    rho, n = 0.6, 200_000
    s = _ar1(np.random.default_rng(9).standard_normal(n), rho)
    G = score_covariance(s[:, None], lags=60)[0, 0] / n
    assert G == pytest.approx(1.0 / (1.0 - rho) ** 2, rel=0.06)
    assert score_covariance(s[:, None], lags=0)[0, 0] / n == pytest.approx(
        1.0 / (1.0 - rho**2), rel=0.03)


def test_midpoint_transition_of_the_parachute_is_its_flow_jacobian_to_third_order():
    """On the parachute's multiplicative error state the Taylor transition of
    :func:`fit.kalman.error_dynamics` linearised halfway along the step
    (:func:`fit.kalman.midpoint_transition`) differs from the exact Jacobian of the RK4 step
    (taken here through the flow and the chart) by O(dt^3): an eighth as much at half the
    step. Linearised at the step's start it is O(dt^2) apart (a quarter), and at 0.1 s, the
    filter's grid, several times further than the midpoint's."""
    from fit.kalman import error_dynamics, midpoint_transition, taylor_transition
    system = pj.personnel("flat_circular", Cmq=-0.08, mu11=0.2, mu33=0.4)
    x = pj.initial_state(system, 35.0, phi0_deg=10.0, psi0_deg=40.0, omega_B=(0.3, -0.4, 0.2))
    x = flow(parachute_vector_field, 0.0, 1.0, x, system, 20)        # a moving state

    @jax.jit
    def three(dt):
        def moved(d):
            return flow(parachute_vector_field, 0.0, dt,
                        parachute_retract(x, d), system, 1)
        x1 = moved(jnp.zeros(ERROR_SIZE))
        exact = jax.jacfwd(lambda d: parachute_local(moved(d), x1))(jnp.zeros(ERROR_SIZE))
        start = taylor_transition(error_dynamics(parachute_vector_field,
                                                 PARACHUTE_ERROR_STATE, 0.0, x, system), dt)
        mid = midpoint_transition(parachute_vector_field, PARACHUTE_ERROR_STATE, 0.0, dt, x,
                                  x1, system)
        return exact, start, mid
    err_start, err_mid = [], []
    for dt in (0.1, 0.04, 0.02):
        exact, start, mid = (np.asarray(a) for a in three(dt))
        err_start.append(np.abs(start - exact).max())
        err_mid.append(np.abs(mid - exact).max())
    assert 3.0 < err_start[1] / err_start[2] < 5.0, err_start
    assert 6.0 < err_mid[1] / err_mid[2] < 10.0, err_mid
    assert err_mid[0] < err_start[0] / 3.0, (err_mid, err_start)


def test_second_order_force_has_its_stationary_covariance_and_smooth_correlation():
    """The second-order shaping filter of :func:`fit.kalman.forced_vector_field` (its force
    rows, the state's last 12): the Lyapunov solution of its linear dynamics is the
    stationary covariance the filter starts from, ``Var tau = q T / 4``, ``Cov(tau, eta) =
    q T / 4``, ``Var eta = q T / 2``; and the correlation of ``tau``, from the matrix
    exponential, is ``(1 + s / T) exp(-s / T)``, flat at ``s = 0`` (curvature ``-1 / T^2``)
    unlike the first order's ``exp(-s / T)``."""
    from paradyn_jax.eom import prepare_system
    from fit.kalman import forced_vector_field
    system = pj.personnel("flat_circular")
    T, q = 1.7, 3.0
    y = jnp.asarray(pj.initial_state(system, 20.0))
    args = (prepare_system(system), T, system, None)

    def force_rate(force):
        return forced_vector_field(0.0, jnp.concatenate([y, force]), args)[13:]
    A = np.asarray(jax.jit(jax.jacfwd(force_rate))(jnp.zeros(12)))[np.ix_([0, 6], [0, 6])]
    Q = np.diag([0.0, q])
    P = scipy.linalg.solve_continuous_lyapunov(A, -Q)
    np.testing.assert_allclose(P, [[q * T / 4, q * T / 4], [q * T / 4, q * T / 2]],
                               rtol=1e-12)
    for s in (0.3, 1.0, 2.5):
        corr = (scipy.linalg.expm(A * s) @ P)[0, 0] / P[0, 0]
        assert corr == pytest.approx((1 + s / T) * math.exp(-s / T), rel=1e-10)


def test_andrews_window_of_an_ar1_series():
    """:func:`fit.kalman.andrews_lags` on AR(1) series against Andrews' bandwidth with the
    true ``rho`` (``1.1447 (4 rho^2 N / ((1 - rho)^2 (1 + rho)^2))^(1/3)``), and none for
    white scores."""
    from fit.kalman import andrews_lags
    rng = np.random.default_rng(3)
    n = 20_000
    for rho in (0.5, 0.9):
        e = rng.standard_normal(n)
        s = np.empty(n)
        s[0] = e[0]
        for k in range(1, n):
            s[k] = rho * s[k - 1] + e[k]
        band = 1.1447 * (4 * rho**2 * n / ((1 - rho) ** 2 * (1 + rho) ** 2)) ** (1 / 3)
        assert andrews_lags(s[:, None]) == pytest.approx(band - 1, rel=0.1, abs=2)
    assert andrews_lags(rng.standard_normal((n, 2))) <= 2


@pytest.mark.parametrize("m", [1, 2, 5, 12])
def test_small_spd_inverse_is_the_inverse(m):
    """The sweep-operator inverse of a stack of SPD matrices (fit.kalman.small_spd_inverse)
    equals LAPACK's, conditioning up to 1e6 included (the innovation covariances of a
    filter: unit diagonals where a channel is missing, sigma^2 of 1e-6 beside 10)."""
    rng = np.random.default_rng(m)
    A = rng.standard_normal((40, m, m))
    scales = np.logspace(-3, 0, m)[rng.permutation(m)]
    S = (A @ A.transpose(0, 2, 1) + 1e-3 * np.eye(m)) * np.outer(scales, scales)
    S[0] = np.eye(m)
    want = np.linalg.inv(S)
    got = np.asarray(jax.jit(small_spd_inverse)(S))
    for k in range(len(S)):
        tol = 1e-15 * np.linalg.cond(S[k]) * 50
        np.testing.assert_allclose(got[k], want[k], rtol=0, atol=tol * np.abs(want[k]).max())
    np.testing.assert_allclose(np.einsum("kij,kjl->kil", got, S)[:, range(m), range(m)], 1.0,
                               atol=1e-8)


#: Two threads computing the information of a long record at once, 100 times each (the
#: filter-error fit's drops on threads); prints OK when every result is one thread's.
TWO_THREADS_INFORMATION = """
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
from concurrent.futures import ThreadPoolExecutor
from fit.kalman import innovation_information
rng = np.random.default_rng(0)
N, m, L = 800, 9, 6
A = rng.standard_normal((N, m, m))
S = np.eye(m) + 0.1 * A @ A.transpose(0, 2, 1)
J_S = 0.01 * rng.standard_normal((N, m, m, L))
args = (rng.standard_normal((N, m, L)), 0.5 * (J_S + J_S.transpose(0, 2, 1, 3)),
        rng.standard_normal((N, m)), S, np.ones((N, m)))
f = jax.jit(innovation_information)
want = [np.asarray(w) for w in f(*args)]
with ThreadPoolExecutor(2) as pool:
    for _ in range(100):
        for got in pool.map(lambda _: jax.block_until_ready(f(*args)), range(2)):
            assert all(np.array_equal(g, w) for g, w in zip(got, want))
print("OK")
"""


def test_information_of_long_records_from_two_threads_finishes():
    """The information of 800 samples, from two threads at once, finishes with one thread's
    answer. With batched LAPACK solves in its place (jaxlib 0.10.2 splits them over XLA's
    intra-op pool and waits inside it) the same script stopped for good, every thread
    asleep, in 5 of 5 runs on a 2-core machine (small_spd_inverse). A subprocess, so that a
    stall fails this test instead of stopping the suite."""
    import subprocess
    import sys
    try:
        proc = subprocess.run([sys.executable, "-c", TWO_THREADS_INFORMATION],
                              capture_output=True, text=True, timeout=180)
    except subprocess.TimeoutExpired:
        pytest.fail("two threads computing the information stalled (180 s)")
    assert proc.returncode == 0 and proc.stdout.strip() == "OK", proc.stderr[-2000:]


def _brute_innovation_correlation(nu_dot, nu, S, mask, lags):
    """innovation_correlation_covariance by the double sum over sample pairs (no lag loop),
    each normalisation written out: the independent answer."""
    N, m, L = nu_dot.shape
    Linv = [np.linalg.inv(np.linalg.cholesky(S[k])) for k in range(N)]
    e = np.array([Linv[k] @ nu[k] for k in range(N)]) * mask
    W = np.array([Linv[k] @ nu_dot[k] for k in range(N)]) * mask[..., None]
    R = {}
    for tau in range(lags + 1):
        num = sum(np.outer(e[j], e[j + tau]) for j in range(N - tau))
        cnt = sum(np.outer(mask[j], mask[j + tau]).astype(float) for j in range(N - tau))
        R[tau] = np.where(cnt > 0, num / np.maximum(cnt, 1), 0.0)
    G = np.zeros((L, L))
    for i in range(N):
        for j in range(max(0, i - lags), min(N, i + lags + 1)):
            tau = j - i
            w = 1.0 - abs(tau) / (lags + 1.0)
            Rt = R[tau] if tau >= 0 else R[-tau].T
            G += w * W[i].T @ Rt @ W[j]
    return G, sum(W[k].T @ W[k] for k in range(N))


def test_innovation_correlation_covariance_is_its_double_sum():
    from fit.kalman import innovation_correlation_covariance
    rng = np.random.default_rng(3)
    N, m, L = 60, 3, 4
    A = rng.standard_normal((N, m, m))
    S = 0.5 * np.eye(m) + A @ A.transpose(0, 2, 1)
    nu, nu_dot = rng.standard_normal((N, m)), rng.standard_normal((N, m, L))
    mask = rng.uniform(size=(N, m)) > 0.3          # channels missing at random samples
    nu, nu_dot = nu * mask, nu_dot * mask[..., None]
    for lags in (0, 1, 7):
        G, F_nu = innovation_correlation_covariance(nu_dot, nu, S, mask, lags)
        G_ref, F_ref = _brute_innovation_correlation(nu_dot, nu, S, mask, lags)
        np.testing.assert_allclose(G, G_ref, rtol=1e-12, atol=1e-12 * np.abs(G_ref).max())
        np.testing.assert_allclose(F_nu, F_ref, rtol=1e-12)


def test_innovation_correlation_covariance_finds_the_long_run_variance_of_ar1_innovations():
    """Innovations that are AR(1) with correlation rho at lag 1 and unit variance: the
    variance of their sum over N samples is N (1 + rho) / (1 - rho) (less O(1)); with unit
    sensitivities G estimates it, and with white ones it stays at N."""
    from fit.kalman import innovation_correlation_covariance
    N, rho = 200_000, 0.5
    white = np.random.default_rng(5).standard_normal(N)
    ar = _ar1(white, rho, scale=np.sqrt(1 - rho**2))
    ones = np.ones((N, 1, 1))
    S, mask = np.ones((N, 1, 1)), np.ones((N, 1), bool)
    G, F_nu = innovation_correlation_covariance(ones, ar[:, None], S, mask, 60)
    assert F_nu[0, 0] == N
    # Bartlett weights lose sum_tau tau/(lags+1) rho^tau of the sum: 2 rho/(1-rho)^2/61.
    want = N * ((1 + rho) / (1 - rho) - 2 * rho / (1 - rho) ** 2 / 61)
    # The estimate's own relative spread is sqrt(4/3 lags / N) ~ 2 %: held to three of it.
    assert G[0, 0] == pytest.approx(want, rel=0.06)
    G_white, _ = innovation_correlation_covariance(ones, white[:, None], S, mask, 60)
    assert G_white[0, 0] == pytest.approx(N, rel=0.06)
