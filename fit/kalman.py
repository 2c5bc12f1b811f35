"""A discrete-time extended Kalman filter over a continuous-time model: the innovations and
their likelihood, jit-compiled and differentiable (the filter-error method,
:mod:`fit.filter_error`).

The model (Jategaonkar, *Flight Vehicle System Identification*, 2nd ed., chapter 5)::

    dx/dt = f(t, x) + w(t),     E[w(t) w(s)^T] = Q_c delta(t - s)     (on the error state)
    y_k   = h(x(t_k)) + v_k,    E[v_k v_k^T]   = R

with ``x`` the state and ``y_k`` the measurements at the sample times ``t_k``. The
covariance lives on an *error state* ``delta`` of size ``n_e`` that an :class:`ErrorState`
relates to the state: ``x = retract(x_ref, delta)`` and ``delta = local(x, x_ref)``. For a
vector space both are ``+``/``-`` (:data:`VECTOR_SPACE`); for the parachute the attitude
error is a small body-axis rotation while the quaternion stays normalised in the mean (a
multiplicative EKF, :data:`PARACHUTE_ERROR_STATE`: 13 states, 12 errors).

One sample ``k`` (``t_{-1} = t_0``, so the first sample has no prediction):

1. **predict**: ``x_k^- = retract(Phi(x_{k-1}^+), 0)``, ``Phi`` the flow of ``f`` from
   ``t_{k-1}`` to ``t_k`` by ``substeps`` fixed steps of classical RK4 (or the explicit
   tableau given, :func:`paradyn_jax.runge_kutta.explicit_step`; or a ``transition`` of the
   caller's, e.g. an exact matrix exponential); ``F = d local(Phi(retract(x^+, d)),
   x^-) / dd`` at ``d = 0`` (``jax.jacfwd``; or, ``transition_jacobian="taylor"``, the RK4
   transition ``taylor_transition(A_e, dt)`` of the error dynamics ``A_e`` linearised
   halfway between ``x_{k-1}^+`` and ``Phi(x_{k-1}^+)``, :func:`midpoint_transition`, one
   Jacobian of ``f`` instead of one per RK4 stage); ``P^- = F P^+ F^T + Q_d`` with, for
   ``dt = t_k - t_{k-1}``,

   - ``"euler"``: ``Q_d = Q_c dt`` (rectangle rule of ``int_0^dt e^{A s} Q_c e^{A^T s} ds``),
   - ``"trapezoid"``: ``Q_d = (F Q_c F^T + Q_c) dt / 2`` (first order in ``dt`` as well, exact
     for a linear model to ``O(dt^3)``);

2. **update** with the channels measured at ``t_k`` (``mask_k``): innovation
   ``nu = y_k - h(x_k^-)`` (wrapped to (-pi, pi] with
   :func:`paradyn_jax.kinematics.wrap_angle` on the ``wrapped`` channels), ``H = d
   h(retract(x^-, d)) / dd``, ``S = H P^- H^T + R``, ``K = P^- H^T S^-1``,
   ``x^+ = retract(x^-, K nu)``, ``P^+ = (I - K H) P^- (I - K H)^T + K R K^T`` (Joseph
   form), symmetrised, then carried to the error state at ``x^+`` (the reset Jacobian
   ``d local(retract(x^-, K nu + e), x^+) / de``; the identity on a vector space).

   A channel not measured (mask False, e.g. a NaN sample) has its row of ``H``, its
   innovation and its rows and columns of ``R`` and ``S`` zeroed and a unit diagonal put in
   ``S``: its gain is zero and it adds nothing to the likelihood, exactly as if the channel
   were not in the data at that sample. Fixed shapes, no branching on data.

The negative log-likelihood of the innovations is

    NLL = 1/2 sum_k ( nu_k^T S_k^-1 nu_k + log det S_k + m_k log 2 pi ),

``m_k`` the channels measured at ``t_k`` (``S_k`` restricted to them). Everything is
``jax.lax.scan`` over the samples and differentiable with ``jax.grad`` or ``jax.jacfwd``
(no finite differences anywhere).
"""

from __future__ import annotations

import functools
import math
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from paradyn_jax.kinematics import normalize, quaternion_multiply, small_rotation, wrap_angle

NOISE_DISCRETIZATIONS = ("euler", "trapezoid")

#: How :func:`ekf` gets the error state's transition matrix ``F`` of a sample interval
#: (module docstring).
TRANSITION_JACOBIANS = ("flow", "taylor")


class ErrorState(NamedTuple):
    """How the filter's error state relates to the state.

    Attributes:
        retract: ``(x_ref (n,), delta (n_e,)) -> x (n,)``; ``retract(x, 0)`` projects ``x``
            onto the admissible set (a unit quaternion), and is ``x`` there.
        local: ``(x (n,), x_ref (n,)) -> delta (n_e,)``, the inverse of ``retract``:
            ``local(retract(x_ref, d), x_ref) = d``.
    """

    retract: Callable[[Array, Array], Array]
    local: Callable[[Array, Array], Array]


#: The error state of a plain vector state: ``x_ref + delta`` and ``x - x_ref``.
VECTOR_SPACE = ErrorState(retract=lambda x, d: x + d, local=lambda x, x_ref: x - x_ref)


class KalmanOutput(NamedTuple):
    """What :func:`ekf` returns (``N`` samples, ``m`` channels, ``n`` states, ``n_e`` errors).

    Attributes:
        nll: the negative log-likelihood of the innovations, a scalar.
        nll_terms: (N,) its term of each sample.
        innovations: (N, m) ``nu_k`` (0 where not measured).
        S: (N, m, m) their covariances (unit rows and columns where not measured).
        mask: (N, m) which channels were measured; ``m_k = mask.sum(1)``.
        y_pred: (N, m) the one-step predictions ``h(x_k^-)``.
        x_pred: (N, n) the predicted states ``x_k^-``; ``x_filt``: (N, n) the filtered
            ``x_k^+``; ``P_filt``: (N, n_e, n_e) their error covariances.
    """

    nll: Array
    nll_terms: Array
    innovations: Array
    S: Array
    mask: Array
    y_pred: Array
    x_pred: Array
    x_filt: Array
    P_filt: Array


#: The classical fourth-order Runge-Kutta tableau: stage times, the weight of the previous
#: stage's slope in each stage's state, the weights of the slopes.
_RK4_C = (0.0, 0.5, 0.5, 1.0)
_RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)


def rk4_step(f: Callable, t, x: Array, h, args) -> Array:
    """One classical fourth-order Runge-Kutta step of ``dx/dt = f(t, x, args)``.

    The four stages are a ``lax.fori_loop`` over one call of ``f``, not four calls written
    out: the filter differentiates the step twice (the transition Jacobian, then the
    parameters), and one copy of ``f`` in the program compiles about four times faster.
    In reverse mode each stage is recomputed from its carry (``jax.checkpoint``) instead of
    the loop stacking every intermediate of ``f`` and its tangents: the parachute filter's
    ``jax.grad`` program has 1,115 instead of 1,898 kernels, compiles in 12-15 instead of
    18-20 CPU-s and runs in 19-21 instead of 23-24 ms (tests/test_kalman.py's short drop).
    Forward mode (the fit's ``jax.jacfwd``) lowers to the same program either way."""
    c = jnp.asarray(_RK4_C, x.dtype)
    b = jnp.asarray(_RK4_B, x.dtype)

    @functools.partial(jax.checkpoint, prevent_cse=False)
    def stage(i, carry):
        acc, k = carry
        k = f(t + c[i] * h, x + (c[i] * h) * k, args)
        return acc + b[i] * k, k
    zero = jnp.zeros_like(x)
    acc, _ = jax.lax.fori_loop(0, 4, stage, (zero, zero))
    return x + h * acc


def flow(f: Callable, t0, t1, x: Array, args, substeps: int = 1, tableau=None) -> Array:
    """``x(t1)`` from ``x(t0)`` by ``substeps`` equal fixed steps: classical RK4, or the
    explicit Butcher ``tableau`` given (``diffrax.Tsit5().tableau``;
    :func:`paradyn_jax.runge_kutta.explicit_step`). ``t1 = t0`` returns ``x``."""
    h = (t1 - t0) / substeps

    def body(i, x):
        t = t0 + i * h
        if tableau is None:
            return rk4_step(f, t, x, h, args)
        from paradyn_jax.runge_kutta import explicit_step
        def rhs(tt, yy):
            return f(tt, yy, args)
        return explicit_step(tableau, rhs, t, x, rhs(t, x), h)[0]
    return jax.lax.fori_loop(0, substeps, body, x)


def taylor_transition(A: Array, dt, substeps: int = 1) -> Array:
    """``(I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24)^substeps``, ``h = dt / substeps``: the
    fourth-order Taylor polynomial of ``exp(A dt)``, which is exactly the transition matrix
    of classical RK4 steps on the linear model ``d' = A d``."""
    n = A.shape[0]
    hA = A * (dt / substeps)
    eye = jnp.eye(n, dtype=A.dtype)
    T = eye + hA @ (eye + hA @ (eye + hA @ (eye + hA / 4.0) / 3.0) / 2.0)
    out = T
    for _ in range(int(substeps) - 1):
        out = T @ out
    return out


def error_dynamics(f: Callable, error_state: ErrorState, t, x: Array, args) -> Array:
    """``A_e = d/dd [d/dt local(x_d(t), x(t))]`` at ``d = 0``, ``x_d = retract(x, d)``, both
    moving with ``f``: the linear dynamics (n_e, n_e) of the error state at ``x``, the chart's
    own motion included (``- omega x a`` on a body-axis attitude error). One ``jax.jacfwd``
    of ``f``; ``taylor_transition(A_e, dt)`` is then the RK4 transition of the model
    linearised at ``x`` (:func:`midpoint_transition`)."""
    retract, local = error_state.retract, error_state.local
    fx = f(t, x, args)

    def rate(d):
        z = retract(x, d)
        return jax.jvp(local, (z, x), (f(t, z, args), fx))[1]
    n_e = local(x, x).shape[0]
    return jax.jacfwd(rate)(jnp.zeros(n_e, x.dtype))


def midpoint_transition(f: Callable, error_state: ErrorState, t0, t1, x: Array, x1: Array,
                        args, substeps: int = 1) -> Array:
    """The error state's transition from ``t0`` to ``t1`` (``ekf(...,
    transition_jacobian="taylor")``): ``taylor_transition(A_e, t1 - t0)`` with ``A_e``
    (:func:`error_dynamics`) at the interval's midpoint, time ``(t0 + t1) / 2`` and state
    ``retract(x, local(x1, x) / 2)`` between the step's start ``x`` and end ``x1``. The
    midpoint rule makes it ``O(dt^3)`` from the Jacobian of the step, against ``O(dt^2)``
    linearised at the start (on a turbulent parachute at 0.1 s: 1.5 % of ``F - I``'s largest
    entry, against 6 %)."""
    x_mid = error_state.retract(x, 0.5 * error_state.local(x1, x))
    A = error_dynamics(f, error_state, 0.5 * (t0 + t1), x_mid, args)
    return taylor_transition(A, t1 - t0, substeps)


def _as_matrix(a: Array, size: int) -> Array:
    """A covariance given as its diagonal (size,) or in full (size, size)."""
    a = jnp.asarray(a)
    return jnp.diag(a) if a.ndim == 1 else a


def _symmetric(P: Array) -> Array:
    return 0.5 * (P + P.T)


def ekf(f: Callable, h: Callable, x0: Array, P0: Array, ts: Array, measurements: Array,
        mask: Array | None, Q_c: Array, R: Array, *, args=None, substeps: int = 1,
        error_state: ErrorState = VECTOR_SPACE, wrapped: Sequence[bool] | None = None,
        noise_discretization: str = "euler", transition: Callable | None = None,
        tableau=None, transition_jacobian: str = "flow",
        R_scale: Array | None = None) -> KalmanOutput:
    """The extended Kalman filter of the module docstring over the samples ``ts``.

    Args:
        f: the vector field ``(t, x, args) -> dx/dt`` (n,).
        h: the measurement model ``(x, args) -> y`` (m,).
        x0: (n,) the prior mean at ``ts[0]``; ``P0``: (n_e, n_e) its error covariance.
        ts: (N,) sample times, non-decreasing, s.
        measurements: (N, m) the measured channels (values where ``mask`` is False are
            ignored, NaN included).
        mask: (N, m) bool, which are measured (default: the finite ones). Give it explicitly
            under ``jax.jit`` if the data are traced.
        Q_c: process-noise spectral density on the error state, diagonal (n_e,) or full
            (n_e, n_e), in (error units)^2 / s: a random acceleration of spectral density
            ``Q_c`` (m^2/s^3) on a velocity, a random angular acceleration (rad^2/s^3) on a
            rate. Zeros where no noise enters.
        R: measurement-noise covariance, diagonal (m,) variances or full (m, m).
        args: the differentiable parameters handed to ``f`` and ``h``.
        substeps: fixed integration steps per sample interval (static).
        error_state: the :class:`ErrorState` (default :data:`VECTOR_SPACE`).
        wrapped: (m,) static flags of the angle channels whose innovation is wrapped to
            (-pi, pi] (default none).
        noise_discretization: ``"euler"`` or ``"trapezoid"`` (module docstring).
        transition: optional ``(t0, t1, x, args) -> x(t1)`` replacing the fixed-step flow
            (an exact discretisation of a linear model, for instance).
        tableau: an explicit Butcher tableau for the fixed steps (default classical RK4).
        transition_jacobian: ``"flow"`` (default): ``F`` is the exact Jacobian of the step
            (``jax.jacfwd`` of the RK4 flow, ``4 substeps`` evaluations of ``f`` per error
            direction); ``"taylor"``: ``F = taylor_transition(A_e, dt)``, ``A_e`` the error
            state's linear dynamics halfway along the step (one Jacobian of ``f``,
            :func:`midpoint_transition`), the RK4 transition of the model linearised
            there: the same matrix for a linear time-invariant model, ``O(dt^3)`` apart
            otherwise (on the parachute no cheaper per pass: XLA evaluates the flow's
            directions together). The mean is the full step either way.
        R_scale: optional (N, m) factors of the measurement-noise variances per sample
            (``R_k = D_k R D_k``, ``D_k = diag(sqrt(R_scale_k))``): samples that average
            several raw ones have a smaller variance.

    Returns:
        :class:`KalmanOutput`.
    """
    if noise_discretization not in NOISE_DISCRETIZATIONS:
        raise ValueError(f"noise_discretization: must be one of "
                         f"{', '.join(NOISE_DISCRETIZATIONS)}, got {noise_discretization!r}")
    if transition_jacobian not in TRANSITION_JACOBIANS:
        raise ValueError(f"transition_jacobian: must be one of "
                         f"{', '.join(TRANSITION_JACOBIANS)}, got {transition_jacobian!r}")
    substeps = int(substeps)
    if substeps < 1:
        raise ValueError(f"substeps: must be >= 1, got {substeps}")
    ts = jnp.asarray(ts)
    y_all = jnp.asarray(measurements)
    if y_all.ndim != 2 or y_all.shape[0] != ts.shape[0]:
        raise ValueError(f"measurements: must be (N, m) with N = len(ts) = {ts.shape[0]}, "
                         f"got {y_all.shape}")
    m = y_all.shape[1]
    mask = jnp.isfinite(y_all) if mask is None else jnp.asarray(mask, bool)
    y_all = jnp.where(mask, y_all, 0.0)                 # no NaN reaches the arithmetic
    P0 = jnp.asarray(P0)
    n_e = P0.shape[0]
    Qc = _as_matrix(Q_c, n_e)
    Rm = _as_matrix(R, m)
    wrap = np.zeros(m, bool) if wrapped is None else np.asarray(wrapped, bool)
    if wrap.shape != (m,):
        raise ValueError(f"wrapped: must have one flag per channel ({m}), got {wrap.shape}")
    retract, local = error_state.retract, error_state.local
    zero = jnp.zeros(n_e, P0.dtype)
    eye = jnp.eye(n_e, dtype=P0.dtype)
    log2pi = jnp.log(2.0 * jnp.pi)
    t_prev = jnp.concatenate([ts[:1], ts[:-1]])
    r_scale = (jnp.ones_like(y_all) if R_scale is None
               else jnp.broadcast_to(jnp.asarray(R_scale, y_all.dtype), y_all.shape))

    def step_map(t0, t1, x):
        if transition is not None:
            return transition(t0, t1, x, args)
        return flow(f, t0, t1, x, args, substeps, tableau)

    def sample(carry, inp):
        x, P = carry
        t0, t1, y, mk, rs = inp
        # -- predict --------------------------------------------------------------------
        def moved(d):
            x1 = step_map(t0, t1, retract(x, d))
            return x1, x1
        dt = t1 - t0
        if transition_jacobian == "flow":
            J, x1 = jax.jacfwd(moved, has_aux=True)(zero)     # (n, n_e)
            x_pred = retract(x1, zero)
            G = jax.jacfwd(lambda z: local(z, x_pred))(x1)    # (n_e, n)
            F = G @ J
        else:
            x1 = step_map(t0, t1, x)
            x_pred = retract(x1, zero)
            F = midpoint_transition(f, error_state, t0, t1, x, x1, args, substeps)
        if noise_discretization == "euler":
            Qd = Qc * dt
        else:
            Qd = 0.5 * (F @ Qc @ F.T + Qc) * dt
        P = _symmetric(F @ P @ F.T + Qd)
        # -- update ---------------------------------------------------------------------
        def measured(d):
            yh = h(retract(x_pred, d), args)
            return yh, yh
        H, y_hat = jax.jacfwd(measured, has_aux=True)(zero)   # (m, n_e)
        d = y - y_hat
        d = jnp.where(jnp.asarray(wrap), wrap_angle(d), d)
        mf = mk.astype(P.dtype)
        nu = jnp.where(mk, d, 0.0)
        Hm = H * mf[:, None]
        rd = jnp.sqrt(rs) * mf
        Rk = Rm * (rd[:, None] * rd[None, :])
        S = _symmetric(Hm @ P @ Hm.T + Rk) + jnp.diag(1.0 - mf)
        # One sample's S, not a stack: LAPACK runs inline here (the batched case stalls,
        # small_spd_inverse); the factor also gives log det S.
        L = jnp.linalg.cholesky(S)
        Sinv_nu = jax.scipy.linalg.cho_solve((L, True), nu)
        K = jax.scipy.linalg.cho_solve((L, True), Hm @ P).T       # P H^T S^-1
        delta = K @ nu
        x_upd = retract(x_pred, delta)
        IKH = eye - K @ Hm
        P = _symmetric(IKH @ P @ IKH.T + K @ Rk @ K.T)
        T = jax.jacfwd(lambda e: local(retract(x_pred, delta + e), x_upd))(zero)
        P = _symmetric(T @ P @ T.T)
        term = 0.5 * (nu @ Sinv_nu + 2.0 * jnp.sum(jnp.log(jnp.diag(L)))
                      + jnp.sum(mf) * log2pi)
        return (x_upd, P), (term, nu, S, y_hat, x_pred, x_upd, P)

    _, (terms, nus, Ss, y_pred, x_pred, x_filt, P_filt) = jax.lax.scan(
        sample, (jnp.asarray(x0), P0), (t_prev, ts, y_all, mask, r_scale))
    return KalmanOutput(nll=jnp.sum(terms), nll_terms=terms, innovations=nus, S=Ss,
                        mask=mask, y_pred=y_pred, x_pred=x_pred, x_filt=x_filt,
                        P_filt=P_filt)


def small_spd_inverse(S: Array) -> Array:
    """``S^-1`` of a stack of small symmetric positive-definite matrices ``S`` (..., m, m),
    by the sweep operator (Gauss-Jordan elimination in place, pivots in order: for a
    positive-definite matrix each pivot is a positive Schur complement, so no pivoting), in
    array arithmetic across the stack: ``m`` rank-one updates in a ``fori_loop``, no LAPACK
    call.

    Why not ``jnp.linalg.cholesky`` and ``cho_solve`` under ``vmap``: jaxlib's batched
    LAPACK kernels (0.10.2) split a long stack over XLA's intra-op thread pool and wait for
    the pieces from inside a pool thread. Two of them at once (two independent solves of one
    program, or two threads' programs) fill a two-thread pool with waiters and the process
    stops for good, every thread asleep: seen on a 2-core machine in the filter-error fit's
    information pass (800 samples of 9 x 9 triangular solves).
    """
    m = S.shape[-1]
    index = jnp.arange(m)

    def sweep(k, A):
        e = (index == k).astype(A.dtype)
        row = jnp.einsum("...ij,i->...j", A, e)                 # A[k, :]
        col = jnp.einsum("...ij,j->...i", A, e)                 # A[:, k]
        d = jnp.einsum("...i,i->...", row, e)[..., None, None]  # A[k, k]
        B = A - col[..., :, None] * row[..., None, :] / d       # zero in row and column k
        B = B + (e[:, None] * row[..., None, :] + col[..., :, None] * e[None, :]) / d
        return B - (2.0 + 1.0 / d) * (e[:, None] * e[None, :])  # B[k, k] = -1 / d
    return -jax.lax.fori_loop(0, m, sweep, S)


def innovation_information(nu_dot: Array, S_dot: Array, nu: Array, S: Array, mask: Array):
    """The gradient and the Fisher information of the NLL from the derivatives of the
    innovations and their covariances with respect to ``L`` parameters (forward mode:
    ``jax.jacfwd`` of ``(nu, S)``), for a Gaussian innovation sequence:

        dNLL/dth_i = sum_k [ nu^T S^-1 nu_i - 1/2 nu^T S^-1 S_i S^-1 nu + 1/2 tr(S^-1 S_i) ],
        F_ij       = sum_k [ nu_i^T S^-1 nu_j + 1/2 tr(S^-1 S_i S^-1 S_j) ],

    ``nu_i = d nu / d th_i``, ``S_i = d S / d th_i``. The gradient is exact; ``F`` is the
    expected information (the Gauss-Newton form of Jategaonkar, Eq. 5.41, with the
    covariance term). Not-measured channels contribute nothing (their ``nu``, ``nu_i``,
    ``S_i`` are zero and their ``S`` a unit diagonal).

    Args:
        nu_dot: (N, m, L); S_dot: (N, m, m, L); nu: (N, m); S: (N, m, m); mask: (N, m).

    Returns:
        ``(grad (L,), fisher (L, L))``.
    """
    del mask   # the zeros and unit diagonals of ekf's output already mask
    Sinv = small_spd_inverse(S)                                # (N, m, m)
    Sinv_nu = jnp.einsum("kmn,kn->km", Sinv, nu)                # (N, m)
    Sinv_nud = jnp.einsum("kmn,knl->kml", Sinv, nu_dot)         # (N, m, L)
    Sinv_Sd = jnp.einsum("kmn,knjl->kmjl", Sinv, S_dot)         # S^-1 S_i
    grad = (jnp.einsum("km,kml->l", Sinv_nu, nu_dot)
            - 0.5 * jnp.einsum("km,kmnl,kn->l", Sinv_nu, S_dot, Sinv_nu)
            + 0.5 * jnp.einsum("kmml->l", Sinv_Sd))
    fisher = (jnp.einsum("kmi,kmj->ij", nu_dot, Sinv_nud)
              + 0.5 * jnp.einsum("kmni,knmj->ij", Sinv_Sd, Sinv_Sd))
    return grad, 0.5 * (fisher + fisher.T)


def innovation_scores(nu_dot: Array, S_dot: Array, nu: Array, S: Array) -> Array:
    """(N, L) the score of each sample: the derivative of its NLL term
    ``1/2 (nu^T S^-1 nu + log det S)`` with respect to the ``L`` parameters,
    ``nu^T S^-1 nu_i - 1/2 nu^T S^-1 S_i S^-1 nu + 1/2 tr(S^-1 S_i)`` (their sum is the
    gradient of :func:`innovation_information`). Arguments as there."""
    Sinv = small_spd_inverse(S)
    Sinv_nu = jnp.einsum("kmn,kn->km", Sinv, nu)
    Sinv_Sd = jnp.einsum("kmn,knjl->kmjl", Sinv, S_dot)
    return (jnp.einsum("km,kml->kl", Sinv_nu, nu_dot)
            - 0.5 * jnp.einsum("km,kmnl,kn->kl", Sinv_nu, S_dot, Sinv_nu)
            + 0.5 * jnp.einsum("kmml->kl", Sinv_Sd))


def score_covariance(scores: np.ndarray, lags: int) -> np.ndarray:
    """``G = sum_k s_k s_k^T + sum_{l=1}^{lags} w_l sum_k (s_k s_{k-l}^T + s_{k-l} s_k^T)``,
    ``w_l = 1 - l / (lags + 1)`` (Bartlett; Newey and West, *Econometrica* 55, 1987): the
    covariance of the gradient from the per-sample scores (N, L), their correlation over
    ``lags`` samples included, positive semi-definite. For innovations that are white and of
    the covariance ``S`` the filter says, ``E[G]`` is the Fisher information; the sandwich
    ``F^-1 G F^-1`` stays a consistent covariance of the estimate when they are not."""
    s = np.asarray(scores, dtype=np.float64)
    G = s.T @ s
    for lag in range(1, min(int(lags), s.shape[0] - 1) + 1):
        w = 1.0 - lag / (lags + 1.0)
        C = s[lag:].T @ s[:-lag]
        G += w * (C + C.T)
    return 0.5 * (G + G.T)


def innovation_correlation_covariance(nu_dot: np.ndarray, nu: np.ndarray, S: np.ndarray,
                                      mask: np.ndarray, lags: int
                                      ) -> tuple[np.ndarray, np.ndarray]:
    """The covariance of the innovations' part of the gradient (``sum_k nu_k^T S_k^-1
    nu_k,i``) when the innovations are correlated over time, from the record's own
    autocorrelation of the normalised innovations, after Morelli and Klein's covariance for
    coloured residuals (*Aircraft System Identification*, output error)::

        G = sum_{|tau| <= lags} w_tau sum_k W_k^T R(tau) W_(k+tau),   W_k = L_k^-1 nu_k,i,
        R(tau) = mean over k of e_k e_(k+tau)^T,   e_k = L_k^-1 nu_k,   S_k = L_k L_k^T,

    with Bartlett weights ``w_tau = 1 - |tau| / (lags + 1)`` as :func:`score_covariance`.
    Where that one multiplies the scores of each pair of samples, one noisy product per pair,
    here the sensitivities ``W`` are known and only ``R(tau)``, one average over the whole
    record per lag, is estimated, so the window can span the slow correlation that gusts leave
    in the innovations. Each entry of ``R(tau)`` is averaged over the sample pairs where both
    channels are measured. For white innovations of covariance ``S``, ``R(tau)`` tends to
    ``I`` at lag 0 and to 0 elsewhere, and ``G`` to the information's first term.

    Args:
        nu_dot: (N, m, L) derivatives of the innovations; nu: (N, m); S: (N, m, m);
            mask: (N, m), True where a channel is measured.
        lags: the window, in samples.

    Returns:
        ``(G, F_nu)``, both (L, L): ``G`` above and ``F_nu = sum_k W_k^T W_k``, the
        information's innovation term (``G`` in place of ``F_nu`` in the information makes
        the sandwich's middle).
    """
    m = np.asarray(mask, bool)
    chol = np.linalg.cholesky(np.asarray(S, np.float64))
    e = np.linalg.solve(chol, np.asarray(nu, np.float64)[..., None])[..., 0] * m
    W = np.linalg.solve(chol, np.asarray(nu_dot, np.float64)) * m[..., None]
    N = e.shape[0]
    measured = m.astype(np.float64)
    F_nu = np.tensordot(W, W, axes=([0, 1], [0, 1]))
    G = np.zeros_like(F_nu)
    for lag in range(0, min(int(lags), N - 1) + 1):
        pairs = measured[:N - lag].T @ measured[lag:]
        R = np.where(pairs > 0, (e[:N - lag].T @ e[lag:]) / np.maximum(pairs, 1.0), 0.0)
        C = np.tensordot(W[:N - lag], np.einsum("mn,knj->kmj", R, W[lag:]),
                         axes=([0, 1], [0, 1]))
        G += C if lag == 0 else (1.0 - lag / (lags + 1.0)) * (C + C.T)
    return 0.5 * (G + G.T), F_nu


def andrews_lags(scores: np.ndarray) -> int:
    """The Bartlett window of :func:`score_covariance` chosen from the scores (N, L) (Andrews,
    *Econometrica* 59, 1991, Eq. 6.4, the AR(1) plug-in): each column is fitted by an AR(1)
    ``s_k = rho s_{k-1} + e_k`` (innovation variance ``sigma^2``), then

        alpha = sum 4 rho^2 sigma^4 / ((1 - rho)^6 (1 + rho)^2) / sum sigma^4 / (1 - rho)^4,
        S = 1.1447 (alpha N)^(1/3),

    the bandwidth that minimises the mean squared error of the long-run variance, and the
    window is ``ceil(S) - 1`` lags (the weights ``1 - l / S`` of ``l < S``). It grows with the
    scores' correlation time in samples, so with the sample rate. Columns that do not vary
    are left out; none at all: 0."""
    s = np.asarray(scores, dtype=np.float64)
    n = s.shape[0]
    num = den = 0.0
    for col in s.T:
        c = col - col.mean()
        var = float(c @ c)
        if n < 3 or not var > 0:
            continue
        rho = float(np.clip((c[1:] @ c[:-1]) / float(c[:-1] @ c[:-1]), -0.97, 0.97))
        sig2 = float(np.mean((c[1:] - rho * c[:-1]) ** 2))
        num += 4.0 * rho**2 * sig2**2 / ((1.0 - rho) ** 6 * (1.0 + rho) ** 2)
        den += sig2**2 / (1.0 - rho) ** 4
    if not den > 0:
        return 0
    bandwidth = 1.1447 * (num / den * n) ** (1.0 / 3.0)
    return max(0, int(math.ceil(bandwidth)) - 1)


# -- the parachute ---------------------------------------------------------------------------
#
# State (13,): u v w | p q r | q0 q1 q2 q3 | x_N y_E z_D (docs/model.md section 1).
# Error state (12,): du dv dw | dp dq dr | a_x a_y a_z | dx_N dy_E dz_D, with a the attitude
# error as a small body-axis rotation (rad): q = q_ref (x) (1, a/2) / |.|
# (paradyn_jax.kinematics.small_rotation, as the fit's initial-attitude nuisance).

#: Names of the parachute's error-state components, in order.
ERROR_STATE_NAMES = ("u", "v", "w", "p", "q", "r", "att_x", "att_y", "att_z",
                     "x_N", "y_E", "z_D")
ERROR_SIZE = len(ERROR_STATE_NAMES)


def parachute_retract(x: Array, delta: Array) -> Array:
    """The state ``x`` moved by the error ``delta`` (12,): velocity, rates and position
    added, the quaternion turned by the body-axis rotation ``delta[6:9]`` and normalised."""
    q = small_rotation(x[6:10], 0.5 * delta[6:9])
    return jnp.concatenate([x[0:6] + delta[0:6], q, x[10:13] + delta[9:12]])


def parachute_local(x: Array, x_ref: Array) -> Array:
    """The error (12,) of ``x`` from ``x_ref``; the attitude part is ``2 e / e_0`` with
    ``(e_0, e) = conj(q_ref) (x) q``, the exact inverse of :func:`parachute_retract`."""
    q_ref = normalize(x_ref[6:10])
    conj = q_ref * jnp.array([1.0, -1.0, -1.0, -1.0], q_ref.dtype)
    dq = quaternion_multiply(conj, normalize(x[6:10]))
    att = 2.0 * dq[1:] / dq[0]
    return jnp.concatenate([x[0:6] - x_ref[0:6], att, x[10:13] - x_ref[10:13]])


#: The multiplicative error state of the parachute (13 states, 12 errors).
PARACHUTE_ERROR_STATE = ErrorState(retract=parachute_retract, local=parachute_local)


def channels(names: Sequence[str]) -> tuple[tuple[str, int | None], ...]:
    """The measurement channels of signals ``names``: ``(name, column)`` in order, column
    ``None`` for a (N,) signal and 0, 1, 2 for a (N, 3) one."""
    from .signals import check_names, columns_of
    out = []
    for name in check_names(names):
        c = columns_of(name)
        out.extend([(name, None)] if c is None else [(name, j) for j in range(c)])
    return tuple(out)


def channel_label(channel: tuple[str, int | None]) -> str:
    """``"theta"`` or ``"vel_ned[1]"``."""
    name, col = channel
    return name if col is None else f"{name}[{col}]"


def wrapped_channels(names: Sequence[str]) -> np.ndarray:
    """(m,) flags of the channels of :data:`fit.signals.WRAPPED_SIGNALS`."""
    from .signals import WRAPPED_SIGNALS
    return np.array([name in WRAPPED_SIGNALS for name, _ in channels(names)])


def signal_matrix(signals: dict, names: Sequence[str]) -> np.ndarray:
    """(N, m) measurement matrix from name -> (N,) / (N, 3) arrays, in :func:`channels`
    order (NaN kept)."""
    cols = []
    for name, col in channels(names):
        v = np.asarray(signals[name], dtype=np.float64)
        cols.append(v if col is None else v[:, col])
    return np.stack(cols, axis=1)


def parachute_measurement(names: Sequence[str]) -> Callable:
    """The measurement model ``(x, args) -> y (m,)`` of the signals ``names``
    (:func:`fit.signals.model_signals` of the state's first 13 entries, in :func:`channels`
    order), ``args`` those of :func:`parachute_filter`: ``(prepared system, force time or
    None, system, sensor position)``. ``accel`` takes the state derivative from the filter's
    own vector field (with the random force states, the force the accelerometer feels)."""
    from .signals import check_names, model_signals
    names = check_names(names)

    def h(x, args):
        _, force_time, system, sensor_position = args
        dy = None
        if "accel" in names:
            dy = (parachute_vector_field(0.0, x, args) if force_time is None
                  else forced_vector_field(0.0, x, args))[:13]
        pred = model_signals(system, x[:13], names, sensor_position=sensor_position, dys=dy)
        return jnp.concatenate([jnp.atleast_1d(pred[n]) for n in names])
    return h


def parachute_vector_field(t, x: Array, args) -> Array:
    """:func:`paradyn_jax.vector_field` (the filter's ``f``); ``args`` those of
    :func:`parachute_filter` (its first entry the prepared system)."""
    from paradyn_jax.eom import vector_field
    return vector_field(t, x, args[0] if isinstance(args, tuple) else args)


# The parachute with a coloured random force (a shaping filter): the generalised force
# tau (6,: F_x F_y F_z M_x M_y M_z, body axes, about O) is either a first-order Gauss-Markov
# process (order 1)
#
#     d tau / dt = -tau / T + w,     E[w w^T] = Q_tau delta,   stationary Var(tau) = Q_tau T / 2,
#
# correlation exp(-|s| / T), or the critically damped second-order one (order 2), two such
# lags in cascade through an auxiliary force eta (6,)
#
#     d tau / dt = (eta - tau) / T,   d eta / dt = -eta / T + w,
#     stationary Var(tau) = Q_tau T / 4, Var(eta) = Q_tau T / 2, Cov(tau, eta) = Q_tau T / 4,
#
# correlation (1 + |s| / T) exp(-|s| / T): smooth at s = 0 with curvature -1 / T^2, as the
# Gaussian correlation exp(-s^2 / (2 T^2)) of fit.synth's turbulence, where the first-order
# process has a cusp (a force with white-noise slope). The force is appended to the state
# (19, or 25 with eta) and to the error state (18 or 24, additive), and drives the equations
# of motion as the turbulence of fit.synth does: (M_B + A) nu_dot = ... + tau.

#: The components of the random force appended to the state and the error state.
FORCE_STATE_NAMES = ("F_x", "F_y", "F_z", "M_x", "M_y", "M_z")


def forced_retract(x: Array, delta: Array) -> Array:
    """:func:`parachute_retract` of the first 13 states, the force (6,) added."""
    return jnp.concatenate([parachute_retract(x[:13], delta[:12]), x[13:] + delta[12:]])


def forced_local(x: Array, x_ref: Array) -> Array:
    """:func:`parachute_local` of the first 13 states, the force's difference appended."""
    return jnp.concatenate([parachute_local(x[:13], x_ref[:13]), x[13:] - x_ref[13:]])


#: The error state of the parachute with the random force as states (19 states, 18 errors).
FORCED_ERROR_STATE = ErrorState(retract=forced_retract, local=forced_local)


def force_order(x: Array) -> int:
    """The order (1 or 2) of the Gauss-Markov force a forced state (19,) or (25,) carries."""
    order, rest = divmod(x.shape[-1] - 13, 6)
    if rest or order not in (1, 2):
        raise ValueError(f"a forced parachute state has 19 or 25 entries, got {x.shape[-1]}")
    return order


def forced_vector_field(t, x: Array, args) -> Array:
    """``d/dt (y, tau[, eta])`` of the parachute driven by the Gauss-Markov force ``tau``,
    first order for a (19,) state, critically damped second order (through ``eta``) for a
    (25,) one (the shaping filters above): ``args = (prepared system, T, ...)``, ``T`` the
    correlation time (s), scalar or (6,)."""
    from paradyn_jax.eom import vector_field
    prepared, time = args[0], args[1]
    tau = x[13:19]
    dy = vector_field(t, x[:13], prepared)
    dy = dy + jnp.concatenate([prepared.inverse.matvec(tau), jnp.zeros(7, x.dtype)])
    if force_order(x) == 1:
        return jnp.concatenate([dy, -tau / time])
    eta = x[19:25]
    return jnp.concatenate([dy, (eta - tau) / time, -eta / time])


def parachute_filter(system, ts: Array, measurements: Array, mask: Array | None,
                     names: Sequence[str], x0: Array, P0: Array, Q_c: Array, R: Array, *,
                     force_time: Array | None = None, sensor_position: Array | None = None,
                     substeps: int = 1, noise_discretization: str = "euler",
                     tableau=None, transition_jacobian: str = "flow",
                     R_scale: Array | None = None) -> KalmanOutput:
    """:func:`ekf` over the parachute model of docs/model.md: the state (13,), the
    multiplicative error state (12,) of :data:`PARACHUTE_ERROR_STATE`, ``f`` =
    :func:`paradyn_jax.vector_field`, ``h`` = :func:`fit.signals.model_signals` of ``names``
    (channels in :func:`channels` order, ``phi`` and ``psi`` wrapped). With
    ``force_time``, the state carries a Gauss-Markov random force of that correlation time,
    first order (19 states, 18 errors) or second order (25 states, 24 errors), as ``x0``'s
    size says (:data:`FORCED_ERROR_STATE`, :func:`forced_vector_field`).

    Args:
        system: a :class:`paradyn_jax.System` (its numbers differentiable; prepared once
            here, :func:`paradyn_jax.eom.prepare_system`).
        ts, measurements, mask: as :func:`ekf` (measurements from :func:`signal_matrix`).
        names: the signals (static).
        x0: (13,) or, with ``force_time``, (19,) or (25,) prior mean at ``ts[0]``; P0:
            (12, 12), (18, 18) or (24, 24) its error covariance.
        Q_c: process-noise spectral density on the error state, diagonal or full
            (:data:`ERROR_STATE_NAMES`, then :data:`FORCE_STATE_NAMES`, then for the second
            order the auxiliary force ``eta``): m^2/s^3 on velocities, rad^2/s^3 on rates;
            N^2/s and N^2 m^2/s on the force states (on ``eta`` alone for the second
            order).
        R: (m,) or (m, m) measurement-noise covariance.
        force_time: the random force's correlation time, s, scalar or (6,) (default: no
            force states).
        sensor_position: (3,) the accelerometer's position from O, body axes, m, for
            ``accel`` (default O).
        transition_jacobian, R_scale: as :func:`ekf`.
    """
    from paradyn_jax.eom import prepare_system
    prepared = prepare_system(system)
    args = (prepared, force_time, system, sensor_position)
    if force_time is None:
        f, error_state = parachute_vector_field, PARACHUTE_ERROR_STATE
    else:
        f, error_state = forced_vector_field, FORCED_ERROR_STATE
        force_order(jnp.asarray(x0))
    return ekf(f, parachute_measurement(names), x0, P0, ts, measurements, mask, Q_c, R,
               args=args, substeps=substeps, error_state=error_state,
               wrapped=wrapped_channels(names), noise_discretization=noise_discretization,
               tableau=tableau, transition_jacobian=transition_jacobian, R_scale=R_scale)


def whiteness(innovations: np.ndarray, S: np.ndarray, mask: np.ndarray,
              lags: int = 10) -> dict:
    """Whiteness of the normalised innovations ``z_ki = nu_ki / sqrt(S_k,ii)`` per channel.

    The lags count each channel's own measured samples (a 5 Hz GPS channel among 100 Hz rows
    has lag 1 at 0.2 s): consecutive rows of a slower channel are never both measured.

    Returns a dict of (m,) arrays: ``lag1`` (the lag-1 autocorrelation of consecutive
    measured samples; for white innovations about ``N(0, 1/n)``), ``ljung_box`` (the
    portmanteau statistic ``n (n + 2) sum_{l=1}^{lags} rho_l^2 / (n - l)``, ~ chi2 with
    ``lags`` degrees of freedom when white), ``p_value`` (its chi2 tail probability),
    ``mean`` and ``std`` of ``z`` (0 and 1 when the filter's covariances are right), ``n``
    (measured samples); and ``lags``.
    """
    from scipy.stats import chi2 as chi2_dist
    nu = np.asarray(innovations, dtype=np.float64)
    Sd = np.diagonal(np.asarray(S, dtype=np.float64), axis1=1, axis2=2)
    ok = np.asarray(mask, bool)
    z = np.where(ok, nu / np.sqrt(np.where(ok, Sd, 1.0)), 0.0)
    m = z.shape[1]
    out = {k: np.full(m, np.nan) for k in ("lag1", "ljung_box", "p_value", "mean", "std")}
    out["n"] = ok.sum(axis=0)
    for i in range(m):
        n = int(ok[:, i].sum())
        if n < lags + 2:
            continue
        zi = z[ok[:, i], i]  # the channel's measured samples, in order
        mean = zi.mean()
        c = zi - mean
        var = np.sum(c**2) / n
        out["mean"][i], out["std"][i] = mean, np.sqrt(var)
        if var <= 0:
            continue
        rho = np.array([np.sum(c[l:] * c[:-l]) / (n * var) for l in range(1, lags + 1)])
        out["lag1"][i] = rho[0]
        q = n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, lags + 1)))
        out["ljung_box"][i] = q
        out["p_value"][i] = chi2_dist.sf(q, lags)
    out["lags"] = lags
    return out
