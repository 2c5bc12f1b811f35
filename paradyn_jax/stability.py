"""Linear stability: trim, small-disturbance modes and exact sensitivities (the linear half of
the paper's stability study; docs/model.md sections 4-7).

Everything here is built on :func:`paradyn_jax.vector_field`, so it holds for every
formulation (``kirchhoff``, Eqs. 9-10; ``tory_ayres``, Eqs. 11-12; ``none``).

**Trim** (:func:`trim`). The steady planar motion in the body x-z plane
(``v = p = r = 0``, ``phi = psi = 0``) with ``q = 0``: the unknowns are the air-relative
velocity of O in body axes ``(u, w)`` and the pitch ``theta``; the equations are the planar
accelerations ``(u_dot, w_dot, q_dot) = 0`` of the full model. With ``q = 0`` the Kirchhoff
velocity terms reduce to the steady Munk moment ``-(A33 - A11) u w`` (Eq. 10, third row), so the
pitch equation balances that moment, the gravity moment ``z_G x F_g`` and the aerodynamic
moment of the normal force at ``z_cp``, while the force equations balance weight, ``C_T`` and
``C_N`` (docs/model.md section 5). A stable canopy (``C_N'(0) > 0``) trims in vertical descent
(``u = 0``, ``w = V_e``, ``theta = 0``); a canopy unstable at ``alpha = 0`` (the flat
circular one) trims in a steady glide near the zero of ``C_N``, moved by the Munk moment when
``A33 != A11``. The solve is a damped Newton iteration (``lax.while_loop``, Jacobian by
``jax.jacfwd``); its derivative with respect to the system is the implicit-function-theorem
derivative ``dx = -J^-1 dF``, applied by one Newton step through a stopped Jacobian.

**Linearisation** (:func:`linearize`). The nine dynamic states
``x = (u, v, w, p, q, r, phi, theta, psi)``: the generalised velocity and a three-parameter
attitude error ``e`` about body axes, ``q_att = q_trim (x) (1, e/2)`` (a Gibbs vector
``g = e/2``; the quaternion is normalised by the model). Its kinematics are exact,
``e_dot = omega + 1/2 e x omega + 1/4 e (e . omega)``, so ``A = d x_dot / d x`` at ``e = 0`` is
exact and free of the quaternion's redundant direction. ``e_y`` is the pitch perturbation
``d theta`` exactly in the plane; ``e_x``, ``e_z`` are small rotations about the body x and z
axes (named ``phi`` and ``psi``; they equal the Euler perturbations in vertical descent).
The position is left out: nothing depends on it (flat earth, uniform wind), so it only adds
neutral integrators. For a planar trim the matrix splits exactly into the longitudinal block
``(u, w, q, theta)`` and the lateral block ``(v, p, r, phi, psi)``; modes are computed per
block, which keeps the two identical planes of vertical descent from mixing.

**Modes**: damping ratio ``zeta = -Re(lambda) / |lambda|``, period ``2 pi / |Im(lambda)|``;
eigenvector components are compared after scaling velocities by ``1 / V`` (so a velocity
component reads as an angle of attack, rad) and rates by ``1 / |lambda|`` (so a rate reads as
the angle it sweeps). The **pendulum mode** is the oscillatory longitudinal mode with the
largest ``theta`` content (it moves ``theta``, ``q`` and ``u`` together).

**Sensitivities** (:func:`sensitivities`): ``d zeta / d p`` and ``d T / d p`` of the pendulum
mode by forward-mode autodiff through the trim (implicit), the Jacobian and the eigenvalue,
whose derivative is that of a simple eigenvalue, ``d lambda_i = (V^-1 dA V)_ii`` (left
eigenvectors are the rows of ``V^-1``). Eigen-decompositions run on the host with NumPy (any
backend, jit- and vmap-safe).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .aero import normal_coefficient_over_sin, pchip
from .eom import vector_field
from .kinematics import rotation_matrix
from .system import System, replace, replaceable_names

_DEG = 180.0 / math.pi

#: Names of the nine dynamic states of :func:`linearize` (body-axis attitude errors last).
STATE_NAMES = ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi")
#: Units of :data:`STATE_NAMES`.
STATE_UNITS = ("m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s", "rad", "rad", "rad")
#: Indices of the longitudinal (x-z plane) block ``(u, w, q, theta)``.
LONGITUDINAL = (0, 2, 4, 7)
#: Indices of the lateral block ``(v, p, r, phi, psi)``.
LATERAL = (1, 3, 5, 6, 8)
#: Default parameters of :func:`sensitivities` (body masses where the system has them).
SENSITIVITY_PARAMETERS = ("mu11", "mu33", "mu55", "mu15", "Cmq", "z_cp",
                          "canopy_mass", "lines_mass", "store_mass")

_RESIDUAL_INDEX = (0, 2, 4)  # u_dot, w_dot, q_dot


def _finite_or_none(x):
    x = float(x)
    return x if math.isfinite(x) else None


# ------------------------------------------------------------------------------ trim ----
class Trim(NamedTuple):
    """A planar steady state (all entries arrays; a pytree).

    Attributes:
        state: (13,) the docs/model.md state at trim (position 0).
        alpha_deg: total angle of attack of O, deg (0 in vertical descent).
        speed: air-relative speed of O, m/s.
        theta_deg: pitch of the symmetry axis from the vertical, deg.
        glide_angle_deg: angle of the air-relative flight path of O from the vertical, deg
            (0 in vertical descent; a glide drifts horizontally at ``speed sin`` of it).
        converged: whether the Newton residual reached the tolerance.
        residual: max-norm of ``(u_dot, w_dot, q_dot)`` at the solution, m/s^2 and rad/s^2.
        iterations: Newton iterations taken.
    """

    state: Array
    alpha_deg: Array
    speed: Array
    theta_deg: Array
    glide_angle_deg: Array
    converged: Array
    residual: Array
    iterations: Array


def planar_state(u, w, theta) -> Array:
    """The (13,) state of planar motion: body velocity ``(u, 0, w)`` m/s, rates 0, attitude a
    pure pitch ``theta`` (rad) about ``y_B``, position 0."""
    u, w, theta = jnp.asarray(u), jnp.asarray(w), jnp.asarray(theta)
    z = jnp.zeros_like(u)
    return jnp.stack([u, z, w, z, z, z, jnp.cos(theta / 2), z, jnp.sin(theta / 2), z, z, z, z])


def trim_residual(x: Array, system: System) -> Array:
    """``(u_dot, w_dot, q_dot)`` of the full model (docs/model.md section 4) at the planar state
    ``x = (u, w, theta)`` with ``q = 0``; zero at a trim."""
    y = planar_state(x[0], x[1], x[2])
    return vector_field(0.0, y, system)[jnp.array(_RESIDUAL_INDEX)]


def _cn(system: System, alpha_deg):
    return pchip(system.aero_alpha_deg, system.aero_CN, alpha_deg)


def default_alpha_guess_deg(system: System) -> Array:
    """The starting angle of attack of :func:`trim`, deg (jittable): 0 (vertical descent) when
    the canopy is statically stable at ``alpha = 0`` (``C_N'(0) >= 0``), else the first
    upward zero crossing of ``C_N`` in (0, 90] deg (on a 0.25 deg grid)."""
    dtype = jnp.result_type(system.D0, float)
    slope0 = normal_coefficient_over_sin(system.aero_alpha_deg, system.aero_CN,
                                         jnp.zeros((), dtype))
    grid = jnp.linspace(0.25, 90.0, 360, dtype=dtype)
    cn = _cn(system, grid)
    up = (cn[:-1] < 0) & (cn[1:] >= 0)
    i = jnp.argmax(up)
    # linear interpolation of the crossing between the grid points
    a0, a1, c0, c1 = grid[i], grid[i + 1], cn[i], cn[i + 1]
    crossing = a0 - c0 * (a1 - a0) / jnp.where(c1 != c0, c1 - c0, 1.0)
    glide = jnp.where(jnp.any(up), crossing, jnp.zeros_like(crossing))
    return jnp.where(slope0 >= 0, jnp.zeros_like(glide), glide)


def cn_zero_deg(system: System, near_deg) -> Array:
    """The zero of ``C_N(alpha)`` nearest ``near_deg`` within +-20 deg, deg (jittable;
    bisection on a sign change of the PCHIP interpolant; NaN if there is none). The
    aerodynamic trim of a canopy without Munk moment, gravity moment or ``z_cp`` offset."""
    dtype = jnp.result_type(system.D0, float)
    near = jnp.asarray(near_deg, dtype)
    grid = near + jnp.linspace(-20.0, 20.0, 161, dtype=dtype)
    grid = jnp.clip(grid, 1e-6, 180.0)
    cn = _cn(system, grid)
    change = (jnp.sign(cn[:-1]) != jnp.sign(cn[1:])) | (cn[:-1] == 0)
    dist = jnp.where(change, jnp.abs(0.5 * (grid[:-1] + grid[1:]) - near), jnp.inf)
    i = jnp.argmin(dist)
    lo, hi = grid[i], grid[i + 1]

    def body(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        same = jnp.sign(_cn(system, mid)) == jnp.sign(_cn(system, lo))
        return jnp.where(same, mid, lo), jnp.where(same, hi, mid)

    lo, hi = jax.lax.fori_loop(0, 60, body, (lo, hi))
    root = jnp.where(_cn(system, grid[i]) == 0, grid[i], 0.5 * (lo + hi))
    return jnp.where(jnp.any(change), root, jnp.nan)


def _default_tol(dtype) -> float:
    return 1e-10 if jnp.finfo(dtype).eps < 1e-10 else 1e-3


def _newton(system: System, x0: Array, tol, max_iter: int):
    """Damped Newton on :func:`trim_residual` (no derivative is taken through it)."""
    jac = jax.jacfwd(trim_residual)

    def norm(F):
        return jnp.max(jnp.abs(F))

    def cond(carry):
        x, F, k = carry
        return (k < max_iter) & (norm(F) > tol) & jnp.all(jnp.isfinite(x))

    def body(carry):
        x, F, k = carry
        dx = -jnp.linalg.solve(jac(x, system), F)
        # Limit the step: at most 0.1 rad in theta and a quarter of the speed in (u, w).
        speed = jnp.sqrt(x[0] ** 2 + x[1] ** 2)
        limit = jnp.maximum(jnp.maximum(jnp.abs(dx[0]), jnp.abs(dx[1])) / (0.25 * speed),
                            jnp.abs(dx[2]) / 0.1)
        dx = dx / jnp.maximum(1.0, limit)
        x = x + dx
        return x, trim_residual(x, system), k + 1

    F0 = trim_residual(x0, system)
    return jax.lax.while_loop(cond, body, (x0, F0, jnp.zeros((), jnp.int32)))


def trim(system: System, alpha_guess_deg=None, *, tol: float | None = None,
         max_iter: int = 60) -> Trim:
    """The planar steady state of ``system`` (jittable; differentiable with respect to the
    system by the implicit function theorem).

    Unknowns ``(u, w, theta)``, equations ``(u_dot, w_dot, q_dot) = 0`` with ``q = 0`` (the
    planar rows of Eqs. 9-10 or 11-12, with gravity and the aerodynamics of docs/model.md section 5).

    Args:
        system: the :class:`paradyn_jax.System`.
        alpha_guess_deg: starting angle of attack, deg; 0 starts from vertical descent.
            ``None`` or NaN (so that one compiled program serves both): the default,
            :func:`default_alpha_guess_deg` (vertical descent for a canopy stable at
            ``alpha = 0``, the upward zero of ``C_N`` otherwise). The speed starts at
            ``sqrt(2 m g / (rho S0 C_T(alpha)))`` and ``theta`` at 0.
        tol: max-norm tolerance on the residual (m/s^2, rad/s^2); default 1e-10 in float64,
            1e-3 in float32.
        max_iter: Newton iterations at most.
    """
    dtype = jnp.result_type(system.D0, float)
    tol = _default_tol(dtype) if tol is None else tol
    sg = jax.lax.stop_gradient(system)
    if alpha_guess_deg is None:
        a0 = default_alpha_guess_deg(sg)
    else:
        a0 = jnp.asarray(alpha_guess_deg, dtype)
        a0 = jnp.where(jnp.isnan(a0), default_alpha_guess_deg(sg), a0)
    a0 = jax.lax.stop_gradient(a0)
    CT = jnp.maximum(pchip(sg.aero_alpha_deg, sg.aero_CT, a0), 1e-3)
    V0 = jnp.sqrt(2 * sg.mass * sg.g / (sg.rho * sg.S0 * CT))
    x0 = jnp.stack([V0 * jnp.sin(a0 / _DEG), V0 * jnp.cos(a0 / _DEG), jnp.zeros_like(V0)])
    x_star, _, iterations = _newton(sg, x0, tol, max_iter)
    x_star = jax.lax.stop_gradient(x_star)
    # Implicit differentiation: x = x* - J^-1 F(x*, system) with J stopped has the value x*
    # (one more Newton step) and the derivative -J^-1 dF/dsystem.
    J = jax.lax.stop_gradient(jax.jacfwd(trim_residual)(x_star, sg))
    x = x_star - jnp.linalg.solve(J, trim_residual(x_star, system))
    residual = jnp.max(jnp.abs(jax.lax.stop_gradient(trim_residual(x, sg))))
    u, w, theta = x[0], x[1], x[2]
    y = planar_state(u, w, theta)
    speed = jnp.sqrt(u**2 + w**2)
    v_E = rotation_matrix(y[6:10]) @ y[0:3]
    return Trim(state=y, alpha_deg=jnp.arctan2(jnp.abs(u), w) * _DEG, speed=speed,
                theta_deg=theta * _DEG,
                glide_angle_deg=jnp.arctan2(jnp.abs(v_E[0]), v_E[2]) * _DEG,
                converged=(residual <= tol) & jnp.all(jnp.isfinite(x)),
                residual=residual, iterations=iterations)


# -------------------------------------------------------------------- linearisation ----
def _quat_mul(a: Array, b: Array) -> Array:
    """Hamilton product ``a (x) b`` of scalar-first quaternions."""
    a0, a1, a2, a3 = a[0], a[1], a[2], a[3]
    b0, b1, b2, b3 = b[0], b[1], b[2], b[3]
    return jnp.stack([a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
                      a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                      a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
                      a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0])


def reduced_vector_field(x: Array, q_ref: Array, system: System) -> Array:
    """The nine-state dynamics ``x_dot`` of ``x = (nu, e)`` about the reference attitude
    ``q_ref``: ``nu_dot`` from :func:`paradyn_jax.vector_field` at ``q_ref (x) (1, e/2)`` and
    ``e_dot = omega + 1/2 e x omega + 1/4 e (e . omega)`` (Gibbs-vector kinematics, exact)."""
    nu, e = x[:6], x[6:]
    one = jnp.ones((1,), x.dtype)
    q = _quat_mul(q_ref, jnp.concatenate([one, 0.5 * e]))
    y = jnp.concatenate([nu, q, jnp.zeros((3,), x.dtype)])
    nu_dot = vector_field(0.0, y, system)[:6]
    omega = nu[3:]
    e_dot = omega + 0.5 * jnp.cross(e, omega) + 0.25 * e * jnp.dot(e, omega)
    return jnp.concatenate([nu_dot, e_dot])


def linearize(system: System, state: Array) -> Array:
    """``A = d x_dot / d x`` (9, 9) at a steady ``state`` (13,), in the states
    :data:`STATE_NAMES` (units :data:`STATE_UNITS`); exact (``jax.jacfwd``)."""
    x0 = jnp.concatenate([state[:6], jnp.zeros((3,), state.dtype)])
    return jax.jacfwd(reduced_vector_field)(x0, state[6:10], system)


def _blocks(A: Array) -> tuple[Array, Array]:
    lon, lat = jnp.array(LONGITUDINAL), jnp.array(LATERAL)
    return A[lon][:, lon], A[lat][:, lat]


# ------------------------------------------------------------------- eigenvalues ----
def _complex_dtype(dtype):
    return jnp.result_type(dtype, jnp.complex64)


def _host_eig(A: Array):
    """Eigenvalues and right eigenvectors by NumPy on the host (any backend; batched)."""
    cdtype = _complex_dtype(A.dtype)
    shapes = (jax.ShapeDtypeStruct(A.shape[:-1], cdtype), jax.ShapeDtypeStruct(A.shape, cdtype))

    def call(a):
        w, v = np.linalg.eig(np.asarray(a))
        return np.asarray(w, dtype=cdtype), np.asarray(v, dtype=cdtype)

    return jax.pure_callback(call, shapes, A, vmap_method="expand_dims")


def eig(A: Array) -> tuple[Array, Array]:
    """Eigenvalues and right eigenvectors of a real square matrix, not differentiated (the
    order is that of LAPACK and the same as :func:`eigvals`)."""
    return _host_eig(jax.lax.stop_gradient(A))


@jax.custom_jvp
def eigvals(A: Array) -> Array:
    """Eigenvalues of a real square matrix (complex), differentiable for simple eigenvalues:
    ``d lambda_i = (V^-1 dA V)_ii``."""
    return _host_eig(A)[0]


@eigvals.defjvp
def _eigvals_jvp(primals, tangents):
    (A,), (dA,) = primals, tangents
    w, V = _host_eig(A)
    F = jnp.linalg.solve(V, dA.astype(V.dtype) @ V)
    return w, jnp.diagonal(F, axis1=-2, axis2=-1)


def _scaled_components(w, V, speed, velocity_rows, rate_rows, xp=jnp):
    """|eigenvector| components made comparable (velocities / speed, rates / |lambda|),
    normalised to a largest component of 1 per mode; shape like ``V`` (``xp``: jnp or np)."""
    mag = xp.abs(V)
    lam = xp.abs(w)
    rate = xp.where(lam > 1e-12, 1.0 / xp.where(lam > 1e-12, lam, 1.0), 1.0)
    rows = xp.arange(V.shape[0])
    is_vel = xp.isin(rows, xp.asarray(velocity_rows))
    is_rate = xp.isin(rows, xp.asarray(rate_rows))
    scale = xp.where(is_vel[:, None], 1.0 / speed, 1.0) * xp.where(is_rate[:, None],
                                                                 rate[None, :], 1.0)
    mag = mag * scale
    return mag / xp.max(mag, axis=0, keepdims=True)


class PendulumMode(NamedTuple):
    """The pendulum mode at trim (a pytree of arrays).

    Attributes:
        eigenvalue: complex, 1/s (the member of the pair with ``Im >= 0``).
        damping_ratio: ``zeta = -Re / |lambda|`` (negative: growing).
        period_s: ``2 pi / Im``, s (``inf`` when the mode is not oscillatory).
        oscillatory: False when no longitudinal mode oscillates (the slowest ``theta`` mode is
            returned then, with ``zeta = +-1``).
        trim: the :class:`Trim` it was linearised about.
        A: (9, 9) the linear system matrix.
    """

    eigenvalue: Array
    damping_ratio: Array
    period_s: Array
    oscillatory: Array
    trim: Trim
    A: Array


def _pendulum_choice(w, V, speed, xp=jnp):
    """Index of the pendulum mode among the longitudinal eigenpairs ``(w, V)`` (states
    ``u, w, q, theta``), and whether it oscillates."""
    comp = _scaled_components(w, V, speed, (0, 1), (2,), xp)
    theta = comp[3]
    lam = xp.abs(w)
    osc = w.imag > 1e-8 * (1.0 + lam)
    has_osc = xp.any(osc)
    score_osc = xp.where(osc, theta, -1.0)
    # No oscillation: the real mode that moves theta most (ties: the slower one).
    real = xp.abs(w.imag) <= 1e-8 * (1.0 + lam)
    score_real = xp.where(real, theta - 1e-6 * lam, -xp.inf)
    return xp.where(has_osc, xp.argmax(score_osc), xp.argmax(score_real)), has_osc


def pendulum_mode(system: System, alpha_guess_deg=None) -> PendulumMode:
    """Trim, linearise and return the pendulum mode (jittable; differentiable with respect to
    the system's numeric leaves, forward and reverse mode)."""
    tr = trim(system, alpha_guess_deg)
    A = linearize(system, tr.state)
    A_lon, _ = _blocks(A)
    w, V = eig(A_lon)
    i, has_osc = _pendulum_choice(w, V, jax.lax.stop_gradient(tr.speed))
    lam = eigvals(A_lon)[i]
    lam = jnp.where(lam.imag < 0, jnp.conj(lam), lam)
    mag = jnp.abs(lam)
    zeta = -lam.real / mag
    im = jnp.abs(lam.imag)
    period = jnp.where(has_osc, 2 * jnp.pi / jnp.where(has_osc, im, 1.0), jnp.inf)
    return PendulumMode(eigenvalue=lam, damping_ratio=zeta, period_s=period,
                        oscillatory=has_osc, trim=tr, A=A)


# ------------------------------------------------------------------------- modes ----
def _mode_name(plane, kind, dominant, is_pendulum, mirrors_pendulum):
    if is_pendulum:
        return "pendulum"
    if kind == "neutral":
        return "heading/spin (neutral)" if dominant[0] in ("r", "psi") else "neutral"
    if plane == "lateral" and mirrors_pendulum:
        return "pendulum (lateral plane)"
    if plane == "longitudinal" and kind == "real" and dominant[0] == "w":
        return "heave"
    if kind == "oscillatory":
        return f"{plane} oscillation"
    return f"{plane} {'subsidence' if dominant and kind == 'real' else kind}"


def modes(system: System, tr: Trim | None = None, A: Array | None = None) -> list[dict]:
    """All small-disturbance modes about the trim, as plain dictionaries (not jittable).

    One entry per real eigenvalue or complex pair (``Im > 0`` member), per block: ``name``,
    ``plane`` (``longitudinal``/``lateral``), ``eigenvalue`` ``[re, im]`` (1/s), ``kind``
    (``oscillatory``, ``real`` or ``neutral``), ``stable``, ``damping_ratio``,
    ``period_s`` (None unless oscillatory), ``time_to_half_s`` (or to double, when unstable;
    ``ln 2 / |Re|``), ``components`` (scaled eigenvector magnitudes, largest 1) and
    ``dominant`` (states with a scaled component >= 0.3, largest first).
    """
    if tr is None or A is None:
        system = canonical(system)
        mode = _pendulum_mode_jit(system, _guess(system, None))
        tr = mode.trim if tr is None else tr
        A = mode.A if A is None else A
    A = np.asarray(A, dtype=float)
    speed = float(tr.speed)
    pend = None
    out = []
    scale_A = max(float(np.max(np.abs(A))), 1.0)
    for plane, idx, vel, rate in (("longitudinal", LONGITUDINAL, (0, 1), (2,)),
                                  ("lateral", LATERAL, (0,), (1, 2))):
        names = [STATE_NAMES[k] for k in idx]
        w, V = np.linalg.eig(A[np.ix_(idx, idx)])
        comp = _scaled_components(w, V, speed, vel, rate, np)
        if plane == "longitudinal":
            i_p = int(_pendulum_choice(w, V, speed, np)[0])
            lam_p = w[i_p]
            pend = complex(lam_p.real, abs(lam_p.imag))
        order = np.lexsort((-w.imag, w.real))
        for k in order:
            lam = w[k]
            tol_im = 1e-8 * (1.0 + abs(lam))
            if lam.imag < -tol_im:
                continue
            neutral = abs(lam) <= 1e-9 * scale_A
            osc = lam.imag > tol_im
            kind = "neutral" if neutral else ("oscillatory" if osc else "real")
            c = comp[:, k]
            dominant = [names[j] for j in np.argsort(-c) if c[j] >= 0.3]
            is_pend = plane == "longitudinal" and k == i_p
            mirror = (pend is not None and plane == "lateral" and osc
                      and abs(complex(lam) - pend) <= 1e-6 * (1 + abs(pend)))
            entry = {
                "name": _mode_name(plane, kind, dominant, is_pend, mirror),
                "plane": plane,
                "eigenvalue": [float(lam.real), float(lam.imag) if osc else 0.0],
                "kind": kind,
                "stable": bool(lam.real < 0) if not neutral else None,
                "damping_ratio": None if neutral else float(-lam.real / abs(lam)),
                "period_s": float(2 * np.pi / lam.imag) if osc else None,
                "time_to_half_s": (None if neutral or lam.real == 0
                                   else float(np.log(2) / abs(lam.real))),
                "components": {names[j]: float(c[j]) for j in range(len(names))},
                "dominant": dominant,
            }
            out.append(entry)
    return out


# ------------------------------------------------------------------ sensitivities ----
def canonical(system: System) -> System:
    """``system`` without its free-text static metadata (``name``, ``aero_name``), so that
    jitted functions compile once for every system of the same structure."""
    return system


def parameter_value(system: System, name: str) -> Array:
    """The current value of a :func:`paradyn_jax.replace` name (``mu11``, ``store_mass``...)."""
    if name in ("mu11", "mu33", "mu55", "mu15", "mu66", "D0", "Cmq", "z_cp", "rho", "g"):
        return getattr(system, name)
    body, _, quantity = name.rpartition("_")
    if quantity in ("mass", "z", "Ixx", "Izz") and body in system.body_names:
        return getattr(system, f"body_{quantity}")[system.body_names.index(body)]
    raise ValueError(f"sensitivity parameter {name!r}: must be a scalar system value "
                     f"({', '.join(n for n in replaceable_names(system) if n != 'wind_ned')})")


def default_parameters(system: System) -> tuple[str, ...]:
    """:data:`SENSITIVITY_PARAMETERS` that ``system`` has (body masses by body name)."""
    known = set(replaceable_names(system))
    return tuple(n for n in SENSITIVITY_PARAMETERS if n in known)


def _pendulum_metrics(values: Array, system: System, names: tuple, alpha_guess_deg):
    """``(zeta, T)`` of the pendulum mode with the named parameters set to ``values``, and
    ``(metrics, mode)`` as aux (so ``jax.jacfwd(..., has_aux=True)`` returns both)."""
    s = replace(system, **{n: values[i] for i, n in enumerate(names)})
    mode = pendulum_mode(s, alpha_guess_deg)
    metrics = jnp.stack([mode.damping_ratio, mode.period_s])
    return metrics, (metrics, mode)


# One compiled program per system structure and parameter list: the start of the trim search
# is traced (NaN: the default start).
_pendulum_mode_jit = jax.jit(pendulum_mode)
_metrics_jacobian_jit = jax.jit(jax.jacfwd(_pendulum_metrics, has_aux=True),
                                static_argnums=(2,))


_cn_zero_jit = jax.jit(cn_zero_deg)
_default_guess_jit = jax.jit(default_alpha_guess_deg)


def _guess(system, alpha_guess_deg) -> Array:
    """The trim start as a traced scalar (NaN for the default)."""
    value = math.nan if alpha_guess_deg is None else float(alpha_guess_deg)
    return jnp.asarray(value, jnp.result_type(system.D0, float))




def _names_values(system, names):
    names = tuple(default_parameters(system) if names is None else names)
    for n in names:
        parameter_value(system, n)  # refuses unknown names
    values = jnp.stack([jnp.asarray(parameter_value(system, n)) for n in names])
    return names, values


def _sensitivity_table(names, values, metrics, J) -> dict:
    zeta, T = float(metrics[0]), float(metrics[1])
    out = {"damping_ratio": zeta, "period_s": T, "parameters": {}}
    for i, n in enumerate(names):
        p = float(values[i])
        dz, dT = float(J[0, i]), float(J[1, i])
        out["parameters"][n] = {
            "value": p, "dzeta": dz, "dT": dT,
            "normalised_dzeta": p / zeta * dz if zeta != 0 else float("nan"),
            "normalised_dT": p / T * dT if math.isfinite(T) and T != 0 else float("nan"),
        }
    return out


def sensitivities(system: System, names: Sequence[str] | None = None,
                  alpha_guess_deg=None) -> dict:
    """Exact derivatives of the pendulum mode's damping ratio and period (forward-mode autodiff
    through trim, Jacobian and eigenvalue).

    Args:
        system: the :class:`paradyn_jax.System`.
        names: :func:`paradyn_jax.replace` names; default :func:`default_parameters`.
        alpha_guess_deg: passed to :func:`trim`.

    Returns:
        ``{"damping_ratio", "period_s", "parameters": {name: {"value", "dzeta", "dT",
        "normalised_dzeta", "normalised_dT"}}}`` where ``dzeta = d zeta / d p`` (1/unit of p),
        ``dT = d T / d p`` (s/unit of p) and the normalised forms are ``p/zeta dzeta/dp`` and
        ``p/T dT/dp`` (dimensionless; 0 where ``p = 0``).
    """
    system = canonical(system)
    names, values = _names_values(system, names)
    J, (metrics, _) = _metrics_jacobian_jit(values, system, names,
                                            _guess(system, alpha_guess_deg))
    return _sensitivity_table(names, values, metrics, J)


def finite_difference_sensitivities(system: System, names: Sequence[str] | None = None,
                                    alpha_guess_deg=None, rel_step: float = 1e-5) -> dict:
    """Central finite differences of the pendulum damping ratio and period, the check of
    :func:`sensitivities`: ``{name: (dzeta, dT, step)}``, step ``rel_step * max(|p|, 1)``.

    The values come from the same compiled program as :func:`sensitivities` (its primal
    output), so the check costs no compilation of its own."""
    system = canonical(system)
    names, values = _names_values(system, names)
    base = np.asarray(values, dtype=float)
    steps = rel_step * np.maximum(np.abs(base), 1.0)
    dtype = values.dtype
    guess = _guess(system, alpha_guess_deg)

    def f(v):
        _, (metrics, _) = _metrics_jacobian_jit(jnp.asarray(v, dtype), system, names, guess)
        return np.asarray(metrics, dtype=float)

    out = {}
    for i, name in enumerate(names):
        e = np.zeros_like(base)
        e[i] = steps[i]
        d = (f(base + e) - f(base - e)) / (2 * steps[i])
        out[name] = (float(d[0]), float(d[1]), float(steps[i]))
    return out


def _assess_metrics(values, theta0_deg, system, names, t1, rtol, atol):
    from .assessment import assess_arrays

    s = replace(system, **{n: values[i] for i, n in enumerate(names)})
    out = assess_arrays(s, theta0_deg, t1, rtol=rtol, atol=atol)
    metrics = jnp.stack([out["damping_ratio"], out["period_s"]])
    return metrics, out


_LARGE_CACHE: dict = {}


def large_disturbance_sensitivities(system: System, names: Sequence[str] | None = None,
                                    theta0_deg: float = 30.0, t1: float = 60.0, *,
                                    rtol: float = 1e-8, atol: float = 1e-10) -> dict:
    """Derivatives of the large-disturbance **mean damping ratio** and **period** of docs/model.md
    section 9 (the paper's Table 1 procedure, :func:`paradyn_jax.assess`) with respect to
    system values, by reverse-mode autodiff through the integration (diffrax) and the
    extremum tracker.

    The mean is over the resolved cycles, so it is piecewise smooth: the derivative holds
    while the set of resolved cycles does not change (it is meaningful for a convergent run;
    for a limit cycle or divergence the mean is ~0 or undefined).

    Returns:
        ``{"class", "damping_ratio", "period_s", "cycles", "parameters": {name: {"value",
        "dxi", "dT"}}}``: ``dxi = d xi_mean / d p``, ``dT = d T_mean / d p`` (s per unit of p).
    """
    from .assessment import CLASSES

    system = canonical(system)
    names, values = _names_values(system, names)
    key = (names, float(t1), float(rtol), float(atol))
    if key not in _LARGE_CACHE:
        _LARGE_CACHE[key] = jax.jit(jax.jacrev(
            lambda v, th, s: _assess_metrics(v, th, s, names, float(t1), float(rtol),
                                             float(atol)), has_aux=True))
    J, out = _LARGE_CACHE[key](values, jnp.asarray(theta0_deg, values.dtype), system)
    J = np.asarray(J)
    result = {"class": CLASSES[int(out["class"])],
              "damping_ratio": _finite_or_none(out["damping_ratio"]),
              "period_s": _finite_or_none(out["period_s"]),
              "cycles": int(out["cycles"]), "parameters": {}}
    for i, n in enumerate(names):
        result["parameters"][n] = {"value": float(values[i]),
                                   "dxi": _finite_or_none(J[0, i]),
                                   "dT": _finite_or_none(J[1, i])}
    return result


# ------------------------------------------------------------------------ report ----

def analyse(system: System, alpha_guess_deg=None, sensitivity_names=None,
            with_sensitivities: bool = True, large_disturbance: bool = False,
            theta0_deg: float = 30.0, t1: float = 60.0) -> dict:
    """Trim, modes and pendulum sensitivities of ``system`` as one JSON-ready dictionary
    (the ``paradyn stability --json`` output): ``trim``, ``pendulum``, ``modes`` (see
    :func:`modes`), ``A`` (9x9, :data:`STATE_NAMES`), ``sensitivities`` (see
    :func:`sensitivities`; non-finite numbers are ``None``) and, with ``large_disturbance``,
    ``large_disturbance`` (:func:`large_disturbance_sensitivities` from a ``theta0_deg``
    release integrated to ``t1`` s)."""
    system = canonical(system)
    guess = _guess(system, alpha_guess_deg)
    if with_sensitivities:
        names, values = _names_values(system, sensitivity_names)
        J, (metrics, mode) = _metrics_jacobian_jit(values, system, names, guess)
        sens = _sensitivity_table(names, values, metrics, J)
    else:
        mode = _pendulum_mode_jit(system, guess)
    tr = mode.trim
    alpha = float(tr.alpha_deg)
    glide = alpha > 1e-6
    cn0 = _finite_or_none(_cn_zero_jit(system, alpha)) if glide else None
    start = (float(_default_guess_jit(system)) if alpha_guess_deg is None
             else float(alpha_guess_deg))
    report = {
        "trim": {
            "kind": "steady_glide" if glide else "vertical_descent",
            "alpha_deg": alpha,
            "speed": float(tr.speed),
            "theta_deg": float(tr.theta_deg),
            "glide_angle_deg": float(tr.glide_angle_deg),
            "u": float(tr.state[0]), "w": float(tr.state[2]),
            "state": np.asarray(tr.state, dtype=float).tolist(),
            "cn_zero_deg": cn0,
            "alpha_shift_deg": alpha - cn0 if cn0 is not None else None,
            "start_alpha_deg": start,
            "converged": bool(tr.converged),
            "residual": float(tr.residual),
            "iterations": int(tr.iterations),
        },
        "pendulum": {
            "eigenvalue": [float(mode.eigenvalue.real), float(mode.eigenvalue.imag)],
            "damping_ratio": float(mode.damping_ratio),
            "period_s": _finite_or_none(mode.period_s),
            "oscillatory": bool(mode.oscillatory),
        },
        "modes": modes(system, tr, mode.A),
        "state_names": list(STATE_NAMES),
        "A": np.asarray(mode.A, dtype=float).tolist(),
    }
    if with_sensitivities:
        report["sensitivities"] = {
            n: {k: _finite_or_none(v) for k, v in d.items()}
            for n, d in sens["parameters"].items()}
    if large_disturbance:
        report["large_disturbance"] = large_disturbance_sensitivities(
            system, sensitivity_names, theta0_deg, t1)
        report["large_disturbance"].update(theta0_deg=float(theta0_deg), t1=float(t1))
    return report
