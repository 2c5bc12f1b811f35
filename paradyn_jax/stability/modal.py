"""Small-disturbance modes: eigenvalues (differentiable), the pendulum mode and the table of
all modes about a trim.

Damping ratio ``zeta = -Re(lambda) / |lambda|``, period ``2 pi / |Im(lambda)|``. Eigenvector
components are compared after scaling velocities by ``1 / V`` (so a velocity component reads
as an angle of attack, rad) and rates by ``1 / |lambda|`` (so a rate reads as the angle it
sweeps). The **pendulum mode** is the oscillatory longitudinal mode with the largest ``theta``
content (it moves ``theta``, ``q`` and ``u`` together). Modes are computed per block of
:func:`paradyn_jax.stability.linearisation.blocks`, which keeps the two identical
planes of vertical descent from mixing.

Eigen-decompositions are LAPACK's (XLA's own call on the CPU, NumPy on the host on any other
backend; jit- and vmap-safe either way); the
derivative of a simple eigenvalue is ``d lambda_i = (V^-1 dA V)_ii`` (left eigenvectors are
the rows of ``V^-1``), so :func:`pendulum_mode` is differentiable forward and reverse.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..compiled import filter_jit
from ..system import System
from .equilibrium import Trim, alpha_guess_array, trim
from .linearisation import LATERAL, LONGITUDINAL, STATE_NAMES, blocks, linearize


# ------------------------------------------------------------------- eigenvalues ----
def _complex_dtype(dtype):
    return jnp.result_type(dtype, jnp.complex64)


def _lapack_eig(A: Array):
    """Eigenvalues and right eigenvectors: XLA's LAPACK call on the CPU (no host callback,
    so the program can be written to the persistent compilation cache), NumPy on the host
    on any other backend (batched either way). Both are LAPACK's ``geev``: the same order."""
    cdtype = _complex_dtype(A.dtype)
    if jax.default_backend() == "cpu":
        w, v = jax.lax.linalg.eig(A, compute_left_eigenvectors=False)
        return w.astype(cdtype), v.astype(cdtype)
    shapes = (jax.ShapeDtypeStruct(A.shape[:-1], cdtype), jax.ShapeDtypeStruct(A.shape, cdtype))

    def call(a):
        w, v = np.linalg.eig(np.asarray(a))
        return np.asarray(w, dtype=cdtype), np.asarray(v, dtype=cdtype)

    return jax.pure_callback(call, shapes, A, vmap_method="expand_dims")


def eig(A: Array) -> tuple[Array, Array]:
    """Eigenvalues and right eigenvectors of a real square matrix, not differentiated (the
    order is that of LAPACK and the same as :func:`eigvals`)."""
    return _lapack_eig(jax.lax.stop_gradient(A))


@jax.custom_jvp
def eigvals(A: Array) -> Array:
    """Eigenvalues of a real square matrix (complex), differentiable for simple eigenvalues:
    ``d lambda_i = (V^-1 dA V)_ii``."""
    return _lapack_eig(A)[0]


@eigvals.defjvp
def _eigvals_jvp(primals, tangents):
    (A,), (dA,) = primals, tangents
    w, V = _lapack_eig(A)
    F = jnp.linalg.solve(V, dA.astype(V.dtype) @ V)
    return w, jnp.diagonal(F, axis1=-2, axis2=-1)


# ----------------------------------------------------------------- pendulum mode ----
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
    A_lon, _ = blocks(A)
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
        mode = filter_jit(pendulum_mode)(system, alpha_guess_array(system))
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
