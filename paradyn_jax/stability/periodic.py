"""Periodic orbits (limit cycles) by shooting, their Floquet multipliers, and branches of them
in any value with their folds (docs/stability-maps.md).

**The reduced state.** Nothing in docs/model.md depends on the position (flat earth, uniform
wind) or on the heading ``psi`` (gravity is along the vertical). A cycle is therefore shot
on the eight states

    x = (u, v, w, p, q, r, theta, phi)

(the generalised velocity in body axes and the 3-2-1 pitch and roll): the quaternion is
``quaternion_from_euler(0, theta, phi)``, ``nu_dot`` comes from
:func:`paradyn_jax.vector_field` and ``theta_dot = q cos phi - r sin phi``,
``phi_dot = p + (q sin phi + r cos phi) tan theta``. This removes the quaternion's norm and
the neutral heading and position exactly (a cycle of the reduced state is a motion that
repeats up to a heading change and a drift). A **planar** cycle lies in ``v = p = r = phi =
0`` and is shot on ``(u, w, q, theta)``; its lateral stability is the lateral block of the
same monodromy.

**Shooting.** Unknowns ``(x0, T)``; equations ``phi_T(x0) - x0 = 0`` and the phase
condition ``q(x0) = 0`` (the start is a turning point of ``theta``). Newton's Jacobian
``[M - I, f(phi_T(x0)); e_q^T, 0]`` holds the monodromy ``M = d phi_T / d x0`` from the
first variational equations integrated with the orbit (:func:`_flow`), so its eigenvalues,
the **Floquet multipliers**, come with the orbit; one of them is the trivial 1 of the flow
direction. The three-dimensional system has further neutral directions (the spin ``r`` is
conserved and the body may be turned about its axis of symmetry), so its Newton step is the
least-squares one.

**Multiple shooting** (``segments = m > 1``): the period is split into ``m`` arcs of
``T / m`` from ``x_0 ... x_{m-1}``, shot together: unknowns ``(x_0[S], ..., x_{m-1}[S], T)``,
equations ``phi_{T/m}(x_i) - x_{i+1} = 0`` (``x_m = x_0``) and ``q(x_0) = 0``. Each arc is
one call of the same compiled flow program (the same shapes for every ``m``), the
Jacobian is block-cyclic with the arcs' ``M_i``, ``-I`` and ``f_i / m``, and the monodromy
is the product ``M_{m-1} ... M_0``, whose eigenvalues are the Floquet multipliers. A single
shooting Jacobian holds the whole period's growth ``|mu_max|``, each arc only about
``|mu_max|^(1/m)``: for a strongly unstable or long cycle Newton's linearisation stays
accurate. ``segments="auto"`` (:func:`choose_segments`) keeps one arc while
``cond [M - I, f; e_q^T, 0] <= 1e6`` and ``|mu_max| <= 10``, else takes
``ceil(log |mu_max| / log 10)`` arcs (2 to 8).

**Branches.** :func:`continue_cycles` follows ``(x0, T, p)`` by pseudo-arclength with the
derivative in ``p`` from the same autodiff pass; a **fold of cycles** (where the branch turns
back in ``p``: the edge of the region where a stable trim and a stable cycle coexist) is
where ``det [M - I, f; e_q^T, 0]`` changes sign, and is located by the secant method on that
determinant along the branch.
"""

from __future__ import annotations

from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.flatten_util import ravel_pytree

from ..aero import system_aero_pieces
from ..cache import cacheable_errors
from ..compiled import filter_jit
from ..eom import prepare_system, vector_field
from ..errors import ParadynError, SolveError, finite_number, positive_number
from ..kinematics import euler_angles, quaternion_from_euler
from ..release import initial_state
from ..runge_kutta import (control_step, end_clip_floor, explicit_tableau, first_step,
                           save_dense)
from ..solver_config import DEFAULT_SETTINGS, TRAJECTORY, SolverConfig
from ..system import System, value
from .points import check_name, value_index, with_value

#: Names of the reduced states of the shooting.
REDUCED_NAMES = ("u", "v", "w", "p", "q", "r", "theta", "phi")
#: Indices of the planar states ``(u, w, q, theta)`` in :data:`REDUCED_NAMES`.
PLANAR = (0, 2, 4, 6)
#: Indices of the lateral states ``(v, p, r, phi)``.
LATERAL_REDUCED = (1, 3, 5, 7)
#: Samples of the orbit saved over one period (the amplitude is read from them).
ORBIT_SAMPLES = 401
#: Default integration of the shooting: Tsit5 at rtol 1e-10, atol 1e-12.
SHOOTING = SolverConfig(**DEFAULT_SETTINGS["SHOOTING"])


def reduced_field(t, x: Array, system) -> Array:
    """``dx/dt`` of the eight reduced states :data:`REDUCED_NAMES` (docs/model.md sections
    4-5; heading and position left out). ``system`` may be prepared."""
    del t
    theta, phi = x[6], x[7]
    q_wxyz = quaternion_from_euler(jnp.zeros_like(theta), theta, phi)
    y = jnp.concatenate([x[:6], q_wxyz, jnp.zeros((3,), x.dtype)])
    nu_dot = vector_field(0.0, y, system)[:6]
    p, q, r = x[3], x[4], x[5]
    theta_dot = q * jnp.cos(phi) - r * jnp.sin(phi)
    phi_dot = p + (q * jnp.sin(phi) + r * jnp.cos(phi)) * jnp.tan(theta)
    return jnp.concatenate([nu_dot, jnp.stack([theta_dot, phi_dot])])


def reduce_state(y: Array) -> Array:
    """The reduced state (8,) of a docs/model.md state (13,)."""
    _, theta, phi = euler_angles(y[6:10])
    return jnp.concatenate([y[:6], jnp.stack([theta, phi])])


def full_state(x: Array) -> Array:
    """The docs/model.md state (13,) of a reduced state: heading 0, position 0."""
    x = jnp.asarray(x)
    q_wxyz = quaternion_from_euler(jnp.zeros_like(x[6]), x[6], x[7])
    return jnp.concatenate([x[:6], q_wxyz, jnp.zeros((3,), x.dtype)])


# ------------------------------------------------------------------- flow program ----
def _stage_matrix(tableau) -> np.ndarray:
    """``A`` (s, s) with ``Y_i = y + h sum_j A[i, j] f_j`` of an explicit FSAL tableau; its
    last row is ``b`` (the last stage is the solution)."""
    rows = [np.asarray(a, dtype=np.float64) for a in tableau.a_lower]
    A = np.zeros((len(rows) + 1, len(rows) + 1))
    for i, a in enumerate(rows):
        A[i + 1, :a.shape[0]] = a
    return A


def _variational_rhs(Y: Array, flat: Array, unravel, idx, p: Array, aero) -> Array:
    """The reduced field with its first variational equations on the flat state
    ``Y = (x, vec Phi)`` (8 + 72,), ``Phi = d x / d (x0, p)`` (8, 9):
    ``Phi_dot = [f_x Phi_x, f_x Phi_p + f_p]``, one forward-mode pass over the nine tangent
    columns (the primal field comes with it). The coefficient tables' interpolant ``aero``
    is built once per solve (no scalar name addresses the tables)."""
    x, Phi = Y[:8], Y[8:].reshape(8, 9)

    def f(x, p):
        s = prepare_system(unravel(flat.at[idx].set(p.astype(flat.dtype))), aero)
        return reduced_field(0.0, x, s)

    dp = jnp.zeros((9,), x.dtype).at[8].set(1.0)   # only the last column moves p
    f0, cols = jax.vmap(lambda dx, dq: jax.jvp(f, (x, p), (dx, dq)),
                        in_axes=(1, 0), out_axes=(None, 1))(Phi, dp)
    return jnp.concatenate([f0, cols.ravel()])


@filter_jit
def _flow(x0, T, pv, idx, system, config, max_steps, error_weight):
    """The reduced flow over ``[0, T]`` from ``x0`` with the flattened system entry ``idx``
    set to ``pv``, with its variational equations: the end state, the monodromy
    ``d x(T) / d x0``, ``d x(T) / d p``, the field at the end, the orbit at
    :data:`ORBIT_SAMPLES` equally spaced times and whether the solve succeeded.

    The adaptive loop is diffrax's step for step (the solver's Butcher tableau, the
    ``PIDController`` of ``config`` through :func:`paradyn_jax.runge_kutta.control_step`,
    the same first step) with the stages in one inner loop, so the variational field
    appears once in the program (diffrax's ``diffeqsolve`` traces it three times: a third of
    the compile time). The step-size control sees ``Phi`` too, so the monodromy is as
    accurate as the orbit; the samples come from the solver's dense interpolation of ``x``
    alone (``Phi`` is kept at the end only). ``config`` comes from :func:`_program_config`
    (tolerances as arrays) and ``max_steps`` as an array, so one program serves every
    tolerance: the settling at :data:`paradyn_jax.solver_config.TRAJECTORY`'s and the
    shooting at :data:`SHOOTING`'s. ``error_weight`` (80,) multiplies the error estimate of
    ``(x, vec Phi)`` component by component: ones, or zeros on the lateral block of ``Phi``
    for a planar cycle whose lateral monodromy is not wanted (:func:`_flow_np`
    ``planar_only``)."""
    flat, unravel = ravel_pytree(system)
    args = (flat, unravel, idx, pv, system_aero_pieces(system))
    solver, controller = config.solver, config.stepsize_controller
    tableau = explicit_tableau(solver)
    A = jnp.asarray(_stage_matrix(tableau), x0.dtype)           # (s, s), last row b (SSAL)
    b_err = jnp.asarray(np.asarray(tableau.b_error, float), x0.dtype)
    s = A.shape[0]

    def rhs(Y):
        return _variational_rhs(Y, *args)

    term = diffrax.ODETerm(lambda t, Y, a: rhs(Y))
    dtype = x0.dtype
    T = jnp.asarray(T, dtype)
    t0 = jnp.zeros((), dtype)
    Phi0 = jnp.concatenate([jnp.eye(8, dtype=dtype), jnp.zeros((8, 1), dtype)], axis=1)
    Y0 = jnp.concatenate([x0, Phi0.ravel()])
    error_order = solver.error_order(term)
    tnext, cstate = controller.init(term, t0, T, Y0, first_step(config.dt0), None,
                                    solver.func, error_order)
    floor = end_clip_floor(T)
    ts = jnp.linspace(0.0, 1.0, ORBIT_SAMPLES, dtype=dtype) * T

    def stages(Y, K, h, first):
        """All stage derivatives of one step; ``K[0]`` (the FSAL derivative) is computed
        by the same call on the first step only."""
        def stage(i, K):
            return K.at[i].set(rhs(Y + h * (A[i] @ K)))
        return jax.lax.fori_loop(jnp.where(first, 0, 1), s, stage, K)

    def cond(c):
        return ((c["t"] < T) & (c["n"] < max_steps)
                & (c["result"] == diffrax.RESULTS.successful))

    def body(c):
        t, tn, Y = c["t"], c["tnext"], c["Y"]
        h = tn - t
        K = stages(Y, c["K"], h, c["n"] == 0)
        Y1 = Y + h * (A[-1] @ K)
        err = h * (b_err @ K) * error_weight
        keep, t_new, tn_new, cstate, cres = control_step(
            controller, error_order, None, t, tn, Y, Y1, err, c["cstate"], T, floor)
        interp = solver.interpolation_cls(t0=t, t1=tn, y0=Y[:8], y1=Y1[:8], k=h * K[:, :8])

        i, xs = save_dense(keep, interp, ts, tn, c["i"], c["xs"])
        # Keep K[0] as the next step's FSAL derivative: the last stage's if kept.
        K_next = jnp.where(keep, K.at[0].set(K[-1]), K)
        return {"t": t_new, "tnext": tn_new, "Y": jnp.where(keep, Y1, Y), "K": K_next,
                "cstate": cstate, "i": i, "xs": xs, "n": c["n"] + 1,
                "result": diffrax.RESULTS.where(c["result"] == diffrax.RESULTS.successful,
                                                cres, c["result"])}

    carry = {"t": t0, "tnext": jnp.minimum(tnext, T), "Y": Y0,
             "K": jnp.zeros((s, Y0.shape[0]), dtype), "cstate": cstate,
             "i": jnp.zeros((), jnp.int32), "xs": jnp.full((ORBIT_SAMPLES, 8), jnp.nan, dtype),
             "n": jnp.zeros((), jnp.int32), "result": diffrax.RESULTS.successful}
    c = jax.lax.while_loop(cond, body, carry)
    Y = c["Y"]
    Phi = Y[8:].reshape(8, 9)
    ok = ((c["t"] >= T) & (c["result"] == diffrax.RESULTS.successful)
          & jnp.all(jnp.isfinite(Y)) & (c["i"] == ORBIT_SAMPLES))
    return Y[:8], Phi[:, :8], Phi[:, 8], c["K"][0, :8], c["xs"], ok


class _Flow(NamedTuple):
    end: np.ndarray        # (8,)
    M: np.ndarray          # (8, 8) monodromy d end / d x0
    dp: np.ndarray         # (8,) d end / d p
    f_end: np.ndarray      # (8,) reduced field at the end
    ys: np.ndarray         # (ORBIT_SAMPLES, 8)
    ok: bool


#: ``max_steps`` of the configuration the flow program is compiled with (the true count is
#: an argument).
_PROGRAM_MAX_STEPS = 1


def _program_config(config: SolverConfig, dtype) -> SolverConfig:
    """``config`` with the controller's ``rtol`` and ``atol`` as arrays and ``max_steps``
    fixed, so that its static part (the compile key) is the same for every tolerance."""
    config = config.replace(max_steps=_PROGRAM_MAX_STEPS)
    ctl = config.stepsize_controller
    return eqx.tree_at(lambda c: (c.stepsize_controller.rtol, c.stepsize_controller.atol),
                       config, (jnp.asarray(ctl.rtol, dtype), jnp.asarray(ctl.atol, dtype)))


def _error_weight(planar_only: bool) -> np.ndarray:
    """The error weights of ``(x, vec Phi)`` (80,): ones, or with ``planar_only`` zeros on
    every entry of ``Phi`` (8, 9) in a lateral row or a lateral column. On a planar cycle
    the variational equations do not couple the two blocks, so the planar block and
    ``d x / d p`` keep their accuracy while the step size no longer follows a lateral
    block that grows by orders of magnitude over one period."""
    w = np.ones((8, 9))
    if planar_only:
        lat = np.array(LATERAL_REDUCED)
        w[lat, :] = 0.0
        w[:, lat] = 0.0
    w = np.concatenate([np.ones(8), w.ravel()])
    # The controller's norm is the RMS over all 80: scaled, it is the RMS over those kept.
    return w * np.sqrt(w.size / np.count_nonzero(w))


def _flow_np(system, x0, T, name, p, config, planar_only: bool = False) -> _Flow:
    """One call of the flow program (:func:`_flow`) with NumPy in and out: the reduced flow
    over ``T`` (s) from ``x0`` (8,) with the value ``name`` set to ``p``. Traced without
    equinox's host-callback checks (:func:`paradyn_jax.cache.cacheable_errors`: ``ok`` and
    the finiteness of the results are the checks), so that the persistent compilation
    cache can keep the program."""
    dtype = jnp.result_type(system.D0, float)
    idx = jnp.asarray(value_index(system, name))
    with cacheable_errors():
        end, J_x, J_p, f_end, ys, ok = _flow(jnp.asarray(x0, dtype), jnp.asarray(T, dtype),
                                             jnp.asarray(p, dtype), idx, system,
                                             _program_config(config, dtype),
                                             jnp.asarray(config.max_steps, jnp.int32),
                                             jnp.asarray(_error_weight(planar_only), dtype))
    return _Flow(*(np.asarray(a, dtype=float) for a in (end, J_x, J_p, f_end, ys)), bool(ok))


# ------------------------------------------------------------------------ result ----
class PeriodicOrbit(NamedTuple):
    """A limit cycle (NumPy values; SI units, angles in deg where the name says so).

    Attributes:
        period_s: the period ``T``, s.
        amplitude_deg: half the peak-to-peak of the pitch ``theta`` over one period, deg.
        y0: (13,) docs/model.md state at the start of the orbit (a turning point of theta;
            heading and position 0): ``pj.simulate(system, y0, ts)`` repeats the orbit.
        x0: (8,) the same start in the reduced states :data:`REDUCED_NAMES`.
        floquet_multipliers: eigenvalues of the monodromy of the shot states (complex): the
            planar four ``(u, w, q, theta)`` for a planar orbit, all eight otherwise; the
            trivial multiplier 1 (the flow direction) is among them.
        lateral_multipliers: for a planar orbit, the multipliers of its lateral block
            ``(v, p, r, phi)`` (two of them are 1: the conserved spin and the turn about the
            axis of symmetry); empty otherwise.
        stable: whether every non-trivial multiplier of ``floquet_multipliers`` lies inside
            the unit circle (for a planar orbit: stable to planar disturbances). Trivial:
            the one nearest 1 and any other within :data:`TRIVIAL_TOL` of 1.
        stable_3d: stable to every disturbance (planar and lateral multipliers, trivial
            ones left out).
        planar: whether the orbit was shot in the plane.
        ts: (ORBIT_SAMPLES,) times over one period, s; ``xs``: the reduced states there
            (with several arcs, the arcs' samples interpolated linearly onto ``ts``).
        monodromy: (8, 8) ``d phi_T / d x0`` in the reduced states.
        residual: max-norm of the shooting residual; ``iterations``: Newton steps.
        flow_direction: (8,) the reduced field at the end of the period (at ``x0`` on a
            converged orbit: the eigenvector of the trivial multiplier).
        parameter: ``(name, value)`` of the branch the orbit lies on, or None.
        segments: the arcs of the (multiple) shooting it was converged with (1: single).
    """

    period_s: float
    amplitude_deg: float
    y0: np.ndarray
    x0: np.ndarray
    floquet_multipliers: np.ndarray
    lateral_multipliers: np.ndarray
    stable: bool
    stable_3d: bool
    planar: bool
    ts: np.ndarray
    xs: np.ndarray
    monodromy: np.ndarray
    residual: float
    iterations: int
    flow_direction: np.ndarray
    parameter: tuple | None = None
    segments: int = 1


#: A multiplier this close to 1 is counted as trivial (a symmetry or a conserved quantity).
TRIVIAL_TOL = 1e-4


def _nontrivial(mult: np.ndarray, at_least: int) -> np.ndarray:
    """``mult`` without the trivial multipliers: the ``at_least`` nearest 1 and any other
    within :data:`TRIVIAL_TOL` of 1 (the spin ``r`` is conserved and the body may be turned
    about its axis, so off the plane there are two or three; on a coning orbit the turn
    about the axis is the flow itself)."""
    order = np.argsort(np.abs(mult - 1.0))
    rest = mult[order[at_least:]]
    return rest[np.abs(rest - 1.0) > TRIVIAL_TOL]


def _amplitude_deg(xs: np.ndarray) -> float:
    theta = np.degrees(xs[:, 6])
    return 0.5 * float(np.max(theta) - np.min(theta))


def _full_state_np(x) -> np.ndarray:
    """:func:`full_state` in NumPy (no eager JAX operations on the host path)."""
    x = np.asarray(x, dtype=float)
    ct, st = np.cos(x[6] / 2), np.sin(x[6] / 2)
    cf, sf = np.cos(x[7] / 2), np.sin(x[7] / 2)
    return np.concatenate([x[:6], [ct * cf, ct * sf, st * cf, -st * sf], np.zeros(3)])


def _make_orbit(x0, T, fl: _Flow, planar: bool, residual: float, iterations: int,
                parameter=None, segments: int = 1) -> PeriodicOrbit:
    M = fl.M
    if planar:
        P, L = np.array(PLANAR), np.array(LATERAL_REDUCED)
        mult = np.linalg.eigvals(M[np.ix_(P, P)])
        lat = np.linalg.eigvals(M[np.ix_(L, L)])
        stable = bool(np.all(np.abs(_nontrivial(mult, 1)) < 1.0))
        stable_3d = stable and bool(np.all(np.abs(_nontrivial(lat, 1)) < 1.0))
    else:
        mult = np.linalg.eigvals(M)
        lat = np.zeros((0,), complex)
        stable = stable_3d = bool(np.all(np.abs(_nontrivial(mult, 1)) < 1.0))
    order = np.argsort(-np.abs(mult))
    return PeriodicOrbit(
        period_s=float(T), amplitude_deg=_amplitude_deg(fl.ys), y0=_full_state_np(x0),
        x0=np.asarray(x0, dtype=float), floquet_multipliers=mult[order],
        lateral_multipliers=lat, stable=stable, stable_3d=stable_3d, planar=planar,
        ts=np.linspace(0.0, T, ORBIT_SAMPLES), xs=fl.ys, monodromy=M,
        residual=float(residual), iterations=int(iterations), flow_direction=fl.f_end,
        parameter=parameter, segments=int(segments))


# ---------------------------------------------------------------------- shooting ----
def _shoot_system(x0, T, fl: _Flow, planar: bool):
    """Residual and Jacobian of ``(phi_T(x0) - x0, q(x0))`` in the shot unknowns
    ``(x0[S], T)`` (S: the planar indices, or all eight)."""
    S = np.array(PLANAR if planar else range(8))
    n = len(S)
    R = np.append((fl.end - x0)[S], x0[4])
    J = np.zeros((n + 1, n + 1))
    J[:n, :n] = fl.M[np.ix_(S, S)] - np.eye(n)
    J[:n, n] = fl.f_end[S]
    J[n, list(S).index(4)] = 1.0
    return R, J, S


def _multi_shoot_system(xs: np.ndarray, T: float, flows: list, planar: bool):
    """Residual and Jacobian of the multiple-shooting equations in the unknowns
    ``(x_0[S], ..., x_{m-1}[S], T)``: arc ``i`` runs from ``x_i`` over ``T / m``, and

        phi_{T/m}(x_i) - x_{i+1} = 0   (i < m - 1),   phi_{T/m}(x_{m-1}) - x_0 = 0,
        q(x_0) = 0.

    The block of arc ``i`` is ``M_i`` at ``x_i``, ``-I`` at the next start and
    ``f(phi(x_i)) / m`` in ``T``: a block-cyclic matrix whose blocks grow like one arc's
    ``|M_i|``, not the whole period's."""
    S = np.array(PLANAR if planar else range(8))
    n, m = len(S), len(flows)
    R = np.zeros(m * n + 1)
    J = np.zeros((m * n + 1, m * n + 1))
    for i, fl in enumerate(flows):
        k = (i + 1) % m
        rows = slice(i * n, (i + 1) * n)
        R[rows] = (fl.end - xs[k])[S]
        J[rows, i * n:(i + 1) * n] = fl.M[np.ix_(S, S)]
        J[rows, k * n:(k + 1) * n] -= np.eye(n)
        J[rows, -1] = fl.f_end[S] / m
    R[-1] = xs[0][4]
    J[-1, list(S).index(4)] = 1.0
    return R, J, S


def _arcs(system, xs, T, name, p, config) -> list:
    """The flows of the ``m = len(xs)`` arcs of ``T / m`` (one compiled program for every
    ``m``: each arc is one call of :func:`_flow` with the same shapes)."""
    return [_flow_np(system, x, T / len(xs), name, p, config) for x in xs]


def _chain(flows: list, T: float) -> _Flow:
    """The whole period from its arcs: the monodromy ``M_{m-1} ... M_0``, ``d x(T) / d p``
    by the chain rule, the last arc's end and field, and the arcs' samples resampled to
    :data:`ORBIT_SAMPLES` equally spaced times over ``T``."""
    M, dp = np.eye(8), np.zeros(8)
    for fl in flows:
        M, dp = fl.M @ M, fl.M @ dp + fl.dp
    m = len(flows)
    if m == 1:
        ys = flows[0].ys
    else:
        tau = np.linspace(0.0, T / m, ORBIT_SAMPLES)
        t_all = np.concatenate([i * T / m + tau[:-1] for i in range(m)] + [[T]])
        y_all = np.concatenate([fl.ys[:-1] for fl in flows] + [flows[-1].ys[-1:]])
        t_out = np.linspace(0.0, T, ORBIT_SAMPLES)
        ys = np.stack([np.interp(t_out, t_all, y_all[:, j]) for j in range(8)], axis=1)
    return _Flow(flows[-1].end, M, dp, flows[-1].f_end, ys, all(fl.ok for fl in flows))


#: ``segments="auto"``: single shooting while its Jacobian's condition number stays below
#: this and the largest Floquet multiplier below :data:`AUTO_GROWTH` ...
AUTO_CONDITION = 1e6
#: ... else as many arcs as make one arc's growth ``|mu_max|^(1/m)`` at most this.
AUTO_GROWTH = 10.0
#: The most arcs ``segments="auto"`` chooses.
AUTO_MAX_SEGMENTS = 8


def choose_segments(fl: _Flow, x0, T: float, planar: bool) -> int:
    """The number of arcs of ``segments="auto"`` from one single-shooting flow at the start:
    1 while ``cond [M - I, f; e_q^T, 0] <= AUTO_CONDITION`` and ``|mu_max| <=
    AUTO_GROWTH``; else ``ceil(log |mu_max| / log AUTO_GROWTH)`` (at least 2, at most
    :data:`AUTO_MAX_SEGMENTS`)."""
    _R, J, S = _shoot_system(np.asarray(x0, float), T, fl, planar)
    if not np.all(np.isfinite(J)):
        return AUTO_MAX_SEGMENTS
    cond = np.linalg.cond(J)
    mu = float(np.max(np.abs(np.linalg.eigvals(fl.M[np.ix_(S, S)]))))
    if cond <= AUTO_CONDITION and mu <= AUTO_GROWTH:
        return 1
    need = int(np.ceil(np.log(max(mu, AUTO_GROWTH)) / np.log(AUTO_GROWTH)))
    return int(min(max(need, 2), AUTO_MAX_SEGMENTS))


def shooting_condition(system: System, orbit: PeriodicOrbit, segments: int, *,
                       config: SolverConfig = SHOOTING, name: str = "mu11") -> float:
    """The 2-norm condition number of the Newton matrix of the shooting with ``segments``
    arcs (1: ``[M - I, f; e_q^T, 0]``; else :func:`_multi_shoot_system`'s) at a converged
    ``orbit`` of ``system``, the arcs started on the orbit's samples."""
    m = int(segments)
    p = float(value(system, name))
    xs = _arc_starts(orbit.ts, orbit.xs, orbit.x0, m, orbit.planar)
    flows = _arcs(system, xs, orbit.period_s, name, p, config)
    if m == 1:
        return float(np.linalg.cond(_shoot_system(xs[0], orbit.period_s, flows[0],
                                                  orbit.planar)[1]))
    return float(np.linalg.cond(_multi_shoot_system(xs, orbit.period_s, flows,
                                                    orbit.planar)[1]))


def arc_starts(orbit: PeriodicOrbit, m: int) -> np.ndarray:
    """(m, 8) starts of ``m`` arcs of ``T / m`` on ``orbit`` (its samples interpolated): the
    ``guess`` of :func:`shoot` for a neighbouring orbit (a branch's next point, a value
    changed a little), where a flow from ``x0`` alone would leave a strongly unstable
    cycle within one period."""
    return _arc_starts(orbit.ts, orbit.xs, orbit.x0, int(m), orbit.planar)


def _arc_starts(ts, ys, x0, m: int, planar: bool) -> np.ndarray:
    """Starts of ``m`` arcs: ``x0`` and the samples ``ys`` at ``ts`` interpolated at
    ``i T / m`` (lateral states zero for a planar orbit)."""
    T = ts[-1]
    xs = np.stack([np.asarray(x0, float)] + [
        np.array([np.interp(i * T / m, ts, ys[:, j]) for j in range(8)]) for i in range(1, m)])
    if planar:
        xs[:, np.array(LATERAL_REDUCED)] = 0.0
    return xs


def shoot(system: System, x0, T: float, *, planar: bool = True, config: SolverConfig = SHOOTING,
          tol: float = 1e-9, max_iter: int = 25, name: str = "mu11",
          segments: int | str = 1, guess: np.ndarray | None = None) -> PeriodicOrbit:
    """Newton on the shooting equations from the reduced state ``x0`` (8,) and period ``T``
    (s). ``name`` only addresses the (unchanged) system value the flow program is built for.

    Args:
        system: the :class:`paradyn_jax.System`.
        x0, T: the start (reduced state (8,), turning point of ``theta``) and period, s.
        planar: shoot ``(u, w, q, theta)`` only.
        config, tol, max_iter: integration settings, the max-norm tolerance of the
            residual and the most Newton steps.
        name: any scalar name (addresses the unchanged value in the flow program).
        segments: ``m`` arcs of ``T / m`` shot together (multiple shooting, module
            docstring): 1 is single shooting; ``"auto"`` chooses by
            :func:`choose_segments` from one flow of the start.
        guess: (m, 8) starts of the arcs, ``guess[0]`` replaced by ``x0`` (e.g.
            :func:`arc_starts` of a neighbouring orbit). Default: the flow from ``x0``
            sampled at ``i T / m``, which is a good start only where that flow stays near
            the cycle for a period (a strongly unstable cycle needs ``guess``: from the
            flow alone Newton may find another solution, such as a stable cycle run twice).

    Raises:
        SolveError: when the solve fails or Newton does not converge.
    """
    x = np.asarray(x0, dtype=float).copy()
    if planar:
        x[np.array(LATERAL_REDUCED)] = 0.0
    T = float(T)
    p = float(value(system, name))
    first = None
    if segments == "auto":
        first = _flow_np(system, x, T, name, p, config)
        segments = choose_segments(first, x, T, planar) if first.ok else AUTO_MAX_SEGMENTS
    m = int(segments)
    if m < 1:
        raise ParadynError(f"periodic orbit: segments must be >= 1 or 'auto', got {segments}")
    if guess is not None:
        xs = np.asarray(guess, dtype=float).reshape(m, 8).copy()
        xs[0] = x
    elif m == 1:
        xs = x[None]
    else:
        if first is None:
            first = _flow_np(system, x, T, name, p, config)
        ts = np.linspace(0.0, T, ORBIT_SAMPLES)
        ys = first.ys if first.ok else np.repeat(x[None], ORBIT_SAMPLES, 0)
        xs = _arc_starts(ts, np.where(np.isfinite(ys), ys, x), x, m, planar)
    if planar:
        xs[:, np.array(LATERAL_REDUCED)] = 0.0
    res = np.inf
    for k in range(max_iter + 1):
        flows = _arcs(system, xs, T, name, p, config)
        if not all(fl.ok for fl in flows):
            raise SolveError(f"periodic orbit: the solve over one period (T = {T:.4g} s, "
                             f"{m} arc(s)) failed")
        if m == 1:
            R, J, S = _shoot_system(xs[0], T, flows[0], planar)
        else:
            R, J, S = _multi_shoot_system(xs, T, flows, planar)
        res = float(np.max(np.abs(R)))
        if res <= tol:
            return _make_orbit(xs[0], T, _chain(flows, T), planar, res, k, segments=m)
        step = (np.linalg.solve(J, -R) if planar else np.linalg.lstsq(J, -R, rcond=1e-10)[0])
        # Keep the step modest: a tenth of the period and 0.2 rad in the angles.
        dx = step[:-1].reshape(m, len(S))
        limit = max(abs(step[-1]) / (0.1 * T), np.max(np.abs(dx)) / 0.2 /
                    max(1.0, np.max(np.abs(xs[:, S])) / 0.2))
        scale = 1.0 / max(1.0, limit)
        xs[:, S] += scale * dx
        T += scale * step[-1]
    raise SolveError(f"periodic orbit: Newton did not converge in {max_iter} steps with "
                     f"{m} arc(s) (residual {res:.3g})")


@filter_jit
def _release_start(system: System, theta0_deg: Array, omega_B: Array) -> Array:
    """The reduced state (8,) of the docs/model.md section 9 release (one small program
    instead of a dozen eager operations)."""
    return reduce_state(initial_state(system, theta0_deg, omega_B=omega_B))


def settled_cycle(system: System, theta0_deg: float = 30.0, *, planar: bool = True,
                  t_settle: float = 200.0, dt: float = 0.02,
                  config: SolverConfig | None = None) -> tuple[np.ndarray, float]:
    """The start of a cycle from a long simulation of the docs/model.md section 9 release at
    ``theta0_deg``: the reduced state at the last but one maximum of ``theta`` and the time
    between the last two maxima, s. Off the plane (``planar=False``) the release has a small
    roll rate (0.01 rad/s) so that a three-dimensional motion can grow.

    The simulation runs on the shooting's own compiled flow program (:func:`_flow`, at
    ``config``'s tolerances, default :data:`paradyn_jax.solver_config.TRAJECTORY`) in arcs
    of about ``dt * (ORBIT_SAMPLES - 1)`` s (8 s), each sampled every ~``dt`` s: no second
    program to compile, and each arc restarts the variational equations, so their growth
    stays bounded. A planar settling stops before ``t_settle`` (but not before a quarter of
    it) once three successive maxima of ``theta`` agree to :data:`SETTLED_TOL`; the start
    is taken from the second half of the time simulated.

    Raises:
        ParadynError: when the motion settles without a cycle, or diverges.
    """
    config = TRAJECTORY if config is None else config
    omega = (0.0, 0.0, 0.0) if planar else (0.01, 0.0, 0.0)
    dtype = jnp.result_type(system.D0, float)
    x = np.asarray(_release_start(system, jnp.asarray(theta0_deg, dtype),
                                  jnp.asarray(omega, dtype)), dtype=float)
    n_arcs = max(2, int(np.ceil(t_settle / (dt * (ORBIT_SAMPLES - 1)))))
    arc = t_settle / n_arcs
    name, p = "mu11", float(value(system, "mu11"))
    tau = np.linspace(0.0, arc, ORBIT_SAMPLES)
    ts, ys = [], []
    for k in range(n_arcs):
        fl = _flow_np(system, x, arc, name, p, config)
        if not (fl.ok and np.all(np.isfinite(fl.ys))):
            raise SolveError(f"periodic orbit: the release at {theta0_deg:g} deg does not "
                             f"settle (the solve failed near t = {k * arc:.4g} s)")
        ts.append(k * arc + tau[:-1])
        ys.append(fl.ys[:-1])
        x = fl.end
        # Off the plane the roll grows from 0.01 rad/s and theta alone can look settled
        # before it has: the whole t_settle there.
        if planar and (k + 1) * arc >= t_settle / 4 and _settled(np.concatenate(ys)[:, 6]):
            break
    ts, ys = np.concatenate(ts), np.concatenate(ys)
    half = ts >= 0.5 * ts[-1]            # the second half is the settled motion
    ts, ys = ts[half], ys[half]
    theta = ys[:, 6]
    if np.degrees(np.max(theta) - np.min(theta)) < 0.02:
        raise ParadynError(f"periodic orbit: the release at {theta0_deg:g} deg settles to a "
                           "steady descent; no cycle to start from")
    maxima = _maxima(theta)
    if len(maxima) < 2:
        raise ParadynError(f"periodic orbit: no settled oscillation after the release at "
                           f"{theta0_deg:g} deg")
    i, j = maxima[-2], maxima[-1]
    return ys[i].copy(), float(ts[j] - ts[i])


#: The settling stops early (after a quarter of ``t_settle``) once three successive maxima
#: of ``theta`` (refined by a parabola through the samples) agree to this, rad.
SETTLED_TOL = 1e-6


def _maxima(theta: np.ndarray) -> np.ndarray:
    """Indices of the interior sample maxima of ``theta``."""
    return np.flatnonzero((theta[1:-1] > theta[:-2]) & (theta[1:-1] >= theta[2:])) + 1


def _settled(theta: np.ndarray) -> bool:
    """Whether the last three maxima of the sampled ``theta`` agree to :data:`SETTLED_TOL`
    (each the vertex of the parabola through its sample and the two beside it)."""
    k = _maxima(theta)
    if len(k) < 3:
        return False
    y0, y1, y2 = theta[k[-3:] - 1], theta[k[-3:]], theta[k[-3:] + 1]
    curv = y0 - 2 * y1 + y2
    d = 0.5 * (y0 - y2) / np.where(curv != 0, curv, -1.0)
    top = y1 - 0.25 * (y0 - y2) * d
    return bool(np.max(top) - np.min(top) < SETTLED_TOL)


def periodic_orbit(system: System, theta0_deg: float = 30.0, planar: bool = True, *,
                   t_settle: float = 200.0, config: SolverConfig = SHOOTING,
                   start: tuple | None = None, segments: int | str = 1) -> PeriodicOrbit:
    """The limit cycle that the docs/model.md section 9 release at ``theta0_deg`` settles
    on, converged by shooting, with its Floquet multipliers.

    Args:
        system: the :class:`paradyn_jax.System`.
        theta0_deg: release pitch, deg.
        planar: shoot in the plane ``(u, w, q, theta)`` (the Table 1 motion); False: the
            three-dimensional (coning) cycle of a release with a small roll rate.
        t_settle: length of the settling simulation, s (:func:`settled_cycle`: the same
            compiled flow program as the shooting, at
            :data:`paradyn_jax.solver_config.TRAJECTORY`'s tolerances).
        config: the shooting's integration settings (default :data:`SHOOTING`).
        start: ``(x0, T)`` to shoot from instead of a settling simulation (reduced state
            (8,), period s).
        segments: arcs of the multiple shooting (:func:`shoot`): 1, ``m``, or ``"auto"``.

    Returns:
        :class:`PeriodicOrbit` (``period_s``, ``amplitude_deg``, ``y0``,
        ``floquet_multipliers``, ``stable``...).
    """
    if start is None:
        finite_number("periodic orbit: theta0_deg", theta0_deg)
        positive_number("periodic orbit: t_settle", t_settle)
    x0, T = settled_cycle(system, theta0_deg, planar=planar, t_settle=t_settle,
                          config=TRAJECTORY) if start is None else start
    return shoot(system, x0, T, planar=planar, config=config, segments=segments)


# ---------------------------------------------------------------------- branches ----
def _branch_jacobian(x, T, fl, planar, S_scale, span):
    R, J, S = _shoot_system(x, T, fl, planar)
    Jp = np.append(fl.dp[S], 0.0)
    return R, np.column_stack([J * S_scale, Jp * span]), J, S


def _cycle_record(orbit: PeriodicOrbit, p: float, det: float) -> dict:
    return {"value": float(p), "period_s": orbit.period_s, "amplitude_deg": orbit.amplitude_deg,
            "stable": orbit.stable, "stable_3d": orbit.stable_3d,
            "floquet_multipliers": orbit.floquet_multipliers, "x0": orbit.x0, "det": det}


def continue_cycles(system: System, name: str, lo: float, hi: float,
                    orbit: PeriodicOrbit, *, ds: float = 0.05, ds_min: float = 1e-3,
                    ds_max: float = 0.2, max_points: int = 60, direction: int = 0,
                    theta_ref: float | None = None, config: SolverConfig = SHOOTING,
                    min_amplitude_deg: float = 0.05, max_period_factor: float = 2.5) -> dict:
    """Follow a planar cycle branch through ``orbit`` (on ``system`` as given) as ``name``
    moves within ``[lo, hi]``, by pseudo-arclength on ``(x0, T, p)``; folds of cycles are
    located on the way.

    Args:
        system, name, lo, hi: the system, a scalar :func:`paradyn_jax.replace` name and its
            range; the branch stops at the range's ends, when the amplitude falls below
            ``min_amplitude_deg`` (the cycle shrinks into its Hopf point), when the period
            exceeds ``max_period_factor`` times the start's (the cycle nears a homoclinic
            orbit of the vertical descent, a saddle, where the branch winds through ever
            more folds) or after ``max_points``.
        orbit: a planar :class:`PeriodicOrbit` of ``system``, or ``(x0, T)`` near one (the
            start is corrected onto the branch with ``theta(0)`` held).
        ds, ds_min, ds_max: arclength step (velocities scaled by the speed, ``q`` by
            ``2 pi / T``, ``T`` by itself, ``p`` by ``hi - lo``).
        direction: +1 / -1: start towards increasing / decreasing ``p`` (0: increasing).
        theta_ref: instead of ``direction``, start the way the cycle grows: ``theta(0)``
            moving away from ``theta_ref`` (rad; the trim's pitch, for a start at a Hopf
            point).
        config: integration settings of the shooting.

    Returns:
        dict: ``name``; ``points`` (list of dicts: ``value``, ``period_s``,
        ``amplitude_deg``, ``stable``, ``stable_3d``, ``floquet_multipliers``, ``x0``,
        ``det``); ``folds`` (list of dicts: ``value``, ``period_s``, ``amplitude_deg``,
        ``x0``).
    """
    check_name(system, name)
    if not isinstance(orbit, PeriodicOrbit):  # (x0, T): a start that need not be converged
        x_, T_ = np.asarray(orbit[0], dtype=float), float(orbit[1])
        fl = _flow_np(system, x_, T_, name, float(value(system, name)), config)
        orbit = _make_orbit(x_, T_, fl, True, float("nan"), 0)
    if not orbit.planar:
        raise ParadynError("continue_cycles: the branch of a planar orbit only")
    lo, hi = float(lo), float(hi)
    span = hi - lo
    p0 = float(value(system, name))
    x, T = orbit.x0.copy(), orbit.period_s
    S = np.array(PLANAR)
    speed = float(np.hypot(x[0], x[2]))
    omega0 = 2 * np.pi / T
    # x[S] = scale * z; T = T0 * z_T; p = p0 + span * z_p
    scale = np.array([speed, speed, omega0 * 0.3, 0.3, T])

    def from_z(z):
        xx = np.zeros(8)
        xx[S] = z[:4] * scale[:4]
        return xx, z[4] * scale[4], p0 + z[5] * span

    def evaluate(z):
        xx, TT, pp = from_z(z)
        fl = _flow_np(system, xx, TT, name, pp, config)
        R, Jz, J, _ = _branch_jacobian(xx, TT, fl, True, scale, span)
        return fl, R, Jz, J, (xx, TT, pp)

    z = np.concatenate([x[S] / scale[:4], [1.0, 0.0]])
    # Put the start on the branch with theta(0) held (a start near a Hopf point is only
    # approximately a cycle).
    e_theta = np.eye(6)[3]
    for _ in range(20):
        fl, R, Jz, J, _ = evaluate(z)
        if np.max(np.abs(R)) <= 1e-9 or not np.all(np.isfinite(Jz)):
            break
        dz = np.linalg.solve(np.vstack([Jz, e_theta]), np.append(R, 0.0))
        z = z - dz / max(1.0, np.linalg.norm(dz) / 0.1)  # damped: a start far off the branch
    x, T, p0_ = from_z(z)
    if not (np.all(np.isfinite(Jz)) and np.max(np.abs(R)) <= 1e-7):
        raise SolveError(f"continue_cycles: the start is not a cycle of {name} = {p0:g} "
                         f"(residual {np.max(np.abs(R)):.3g})")
    t = np.linalg.svd(Jz)[2][-1]
    if theta_ref is not None:
        if t[3] * (z[3] - theta_ref / scale[3]) < 0:
            t = -t
    elif direction and np.sign(t[5]) != np.sign(direction) or not direction and t[5] < 0:
        t = -t
    points = [_cycle_record(_make_orbit(x, T, fl, True, 0.0, 0), p0_, float(np.linalg.det(J)))]
    folds = []
    h = ds
    history = [(z, t)]
    while len(points) < max_points:
        zp = z + h * t
        zn, conv = zp.copy(), False
        for _ in range(8):
            fl, R, Jz, J, _ = evaluate(zn)
            G = np.append(R, np.dot(t, zn - zp))
            if not (fl.ok and np.all(np.isfinite(G))):
                break
            if np.max(np.abs(R)) <= 1e-9:
                conv = True
                break
            zn = zn - np.linalg.solve(np.vstack([Jz, t]), G)
        if conv and np.all(np.isfinite(Jz)):
            tn = np.linalg.svd(Jz)[2][-1]
            tn = -tn if np.dot(tn, t) < 0 else tn
        else:
            conv, tn = False, t
        # Refuse a corrector that fails, falls back behind the last point or turns the
        # tangent sharply (it has jumped to another part of the branch).
        if not conv or np.dot(zn - z, t) <= 0 or np.dot(tn, t) < 0.8:
            if h <= ds_min:
                break
            h = max(h / 2, ds_min)
            continue
        xx, TT, pp = from_z(zn)
        orb = _make_orbit(xx, TT, fl, True, float(np.max(np.abs(R))), 0, (name, pp))
        det = float(np.linalg.det(J))
        prev = points[-1]
        if orb.amplitude_deg < 0.5 * prev["amplitude_deg"] and h > ds_min:
            h = max(h / 2, ds_min)  # a corrector that fell onto the trim: step back
            continue
        if np.sign(tn[5]) != np.sign(t[5]):
            try:
                fold = _locate_cycle_fold(evaluate, z, t, zn - z, from_z)
            except SolveError:
                fold = None
            if fold is not None:
                folds.append(fold)
        z, t = zn, tn
        history.append((z, t))
        points.append(_cycle_record(orb, pp, det))
        h = min(1.3 * h, ds_max)
        if (not lo <= pp <= hi or orb.amplitude_deg < min_amplitude_deg
                or TT > max_period_factor * points[0]["period_s"]):
            break
    return {"name": name, "points": points, "folds": folds}


def _locate_cycle_fold(evaluate, z0, t0, dz, from_z, max_iter: int = 12) -> dict | None:
    """The fold between ``z0`` and ``z0 + dz``: the secant method on the ``p`` component of
    the branch tangent (zero exactly where ``[M - I, f; e_q^T, 0]`` is singular), each
    point corrected onto the branch on the hyperplane ``t0 . (z - z0) = s``."""
    def at(s):
        zp = z0 + s * dz
        zn = zp.copy()
        for _ in range(10):
            fl, R, Jz, _J, _ = evaluate(zn)
            G = np.append(R, np.dot(dz, zn - zp))
            if np.max(np.abs(R)) <= 1e-10:
                break
            zn = zn - np.linalg.solve(np.vstack([Jz, dz]), G)
        if not np.all(np.isfinite(Jz)):
            raise SolveError("fold of cycles: the solve failed on the way")
        tn = np.linalg.svd(Jz)[2][-1]
        tn = -tn if np.dot(tn, t0) < 0 else tn
        return zn, tn[5], fl

    a, b = 0.0, 1.0
    _za, fa, _ = at(a)
    zb, fb, fl = at(b)
    for _ in range(max_iter):
        if fb == fa:
            break
        c = b - fb * (b - a) / (fb - fa)
        zc, fc, fl = at(c)
        a, fa, b, fb, zb = b, fb, c, fc, zc
        if abs(fc) < 1e-10:
            break
    xx, TT, pp = from_z(zb)
    return {"value": float(pp), "period_s": float(TT), "amplitude_deg": _amplitude_deg(fl.ys),
            "x0": xx, "tangent_p": float(fb)}


def cycle_from_hopf(system: System, hopf: dict, *, amplitude_deg: float = 0.5,
                    config: SolverConfig = SHOOTING) -> PeriodicOrbit:
    """A small planar cycle near a longitudinal Hopf point (:func:`.hopf.hopf_points`): the
    trim plus the critical eigenvector scaled to ``amplitude_deg`` of ``theta``, started at
    a turning point of ``theta``, shot on the system at the Hopf value (the cycle there is
    degenerate, so the branch of :func:`continue_cycles` then moves it off)."""
    if hopf["plane"] != "longitudinal":
        raise ParadynError("cycle_from_hopf: planar cycles start at longitudinal Hopf points")
    from .points import _BLOCKS

    s = with_value(system, hopf["name"], hopf["value"])
    from .points import point
    d = point(s, hopf["trim"]["x"], (hopf["name"],), (hopf["value"],))
    idx = np.array(_BLOCKS["longitudinal"])          # (u, w, q, theta) of the nine states
    w, V = np.linalg.eig(d.A[np.ix_(idx, idx)])
    v = V[:, int(np.argmin(np.abs(w - 1j * hopf["omega_rad_s"])))]
    # The phase at which q is real-zero: a turning point of theta.
    phase = np.angle(v[2]) + np.pi / 2
    v = np.real(v * np.exp(-1j * phase))
    v = v / abs(v[3]) * np.radians(amplitude_deg)
    x = np.zeros(8)
    xt = hopf["trim"]["x"]
    x[np.array(PLANAR)] = np.array([xt[0], xt[1], 0.0, xt[2]]) + v
    fl = _flow_np(s, x, hopf["period_s"], hopf["name"], hopf["value"], config)
    return _make_orbit(x, hopf["period_s"], fl, True, float("nan"), 0,
                       (hopf["name"], hopf["value"]))
