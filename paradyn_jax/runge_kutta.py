"""Explicit Runge-Kutta steps written out stage by stage, and the adaptive-step rule.

Used where the solver step sits inside a loop of this package (the lanes of
:mod:`paradyn_jax.batch.engine`, the forward pass of :mod:`paradyn_jax.adjoint`): the stages
written out let XLA fuse each stage with its vector-field call (a loop over stages ran ~50 %
slower), and the arithmetic is that of diffrax's own step with the same Butcher tableau.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .lane_math import log as lane_log


def explicit_tableau(solver):
    """The ``ButcherTableau`` of an explicit first-same-as-last solver (Tsit5, Dopri5,
    Dopri8), or None for any other solver."""
    tab = getattr(solver, "tableau", None)
    if (isinstance(solver, diffrax.AbstractERK) and isinstance(tab, diffrax.ButcherTableau)
            and not tab.implicit and tab.fsal and tab.ssal):
        return tab
    return None


def explicit_step(tableau, rhs: Callable, t, y: Array, f0: Array, h):
    """One step of size ``h`` from ``(t, y)`` with ``f0 = rhs(t, y)``.

    Returns ``(y1, y_error, fs)``: the new state, the embedded error estimate and the list of
    stage derivatives (``fs[0] = f0``, ``fs[-1] = rhs(t + h, y1)`` for these FSAL methods)."""
    fs = [f0]
    yi = y
    for ci, a in zip(tableau.c, tableau.a_lower):
        acc = None
        for aj, fj in zip(np.asarray(a), fs):
            if aj != 0:
                acc = aj * fj if acc is None else acc + aj * fj
        yi = y + h * acc
        fs.append(rhs(t + ci * h, yi))
    y1 = yi  # SSAL: the last stage is evaluated at the solution
    err = None
    for bj, fj in zip(np.asarray(tableau.b_error), fs):
        if bj != 0:
            err = bj * fj if err is None else err + bj * fj
    return y1, h * err, fs


# -- the adaptive step: one rule for every loop of this package ----------------------------
#
# The lanes of the sweep engine (paradyn_jax.batch.engine) and the forward pass of
# StageJacobianAdjoint (paradyn_jax.adjoint) step with diffrax's PID controller exactly as
# diffrax.diffeqsolve does: the same first step, the same controller calls, the same
# clipping of a step end that falls just short of t1. These functions are that rule.

#: Step ends within this many ULP below ``t1`` are moved onto ``t1`` (diffrax's rule).
END_CLIP_ULP = 100


def first_step(dt0: float | None) -> float:
    """The first step size, s: ``dt0``, or 0.01 s where it is None. ``diffeqsolve`` hands its
    controller a wrapped term for which the controller's own initial-step selection returns
    0.01 s; the same first step keeps every loop here step for step with it."""
    return 0.01 if dt0 is None else float(dt0)


def end_clip_floor(t1):
    """The time :data:`END_CLIP_ULP` ULP below ``t1`` (``END_CLIP_ULP`` ``nextafter`` steps
    towards ``-inf``); a step that would end above it ends at ``t1`` instead.

    Computed on the float's bits in one integer operation: IEEE floats are ordered as
    sign-magnitude integers, so the step down is a subtraction from a non-negative float's
    bits (through zero into the negative subnormals) and an addition to a negative one's.
    A hundred chained ``nextafter`` operations cost 0.7 s of a program's compile."""
    t1 = jnp.asarray(t1)
    bits = jnp.int64 if t1.dtype == jnp.float64 else jnp.int32
    sign = jnp.asarray(jnp.iinfo(bits).min, bits)              # the sign bit alone
    i = jax.lax.bitcast_convert_type(t1, bits)
    down = jnp.where(i >= 0,
                     jnp.where(i >= END_CLIP_ULP, i - END_CLIP_ULP, sign | (END_CLIP_ULP - i)),
                     i + END_CLIP_ULP)
    return jax.lax.bitcast_convert_type(down, t1.dtype)


def save_dense(keep, interpolation, ts, t_reached, index, saved):
    """Write the solver's dense output ``interpolation`` at every save time ``ts[index:]``
    that the kept step reaches (``<= t_reached``) into ``saved``. Returns the next index and
    ``saved``."""
    n = ts.shape[0]

    def more(c):
        i, _ = c
        return keep & (i < n) & (ts[jnp.minimum(i, n - 1)] <= t_reached)

    def write(c):
        i, out = c
        return i + 1, out.at[i].set(interpolation.evaluate(ts[i]))

    return jax.lax.while_loop(more, write, (index, saved))


class StepControl(NamedTuple):
    """The controller's verdict on one attempted step."""

    keep: Array            # accepted (error within tolerance, new state finite)
    t: Array               # the time reached: the step's end if kept, else its start
    tnext: Array           # the end of the next attempted step (clipped to t1)
    controller_state: object
    result: object         # diffrax RESULTS of the controller (successful unless it failed)


def control_step(controller, error_order, args, t, tnext, y, y1, y_error, controller_state,
                 t1, t1_floor) -> StepControl:
    """Accept or reject the step ``[t, tnext]`` from ``y`` to ``y1`` with its embedded error
    estimate ``y_error``, and choose the next step (diffrax's ``PIDController``), clipped to
    end exactly at ``t1`` when it would end within :data:`END_CLIP_ULP` ULP of it. A NaN
    error estimate, or a non-finite ``y1``, rejects the step."""
    y_error = jnp.where(jnp.isnan(y_error), jnp.inf, y_error)
    keep, t_new, tn, _, cstate, cres = controller.adapt_step_size(
        t, tnext, y, y1, args, y_error, error_order, controller_state)
    keep = keep & jnp.all(jnp.isfinite(y1))
    t_new = jnp.minimum(jnp.where(keep, t_new, t), t1)
    clip = tn > t1_floor
    tn = jnp.where(clip, jnp.where(keep, t1, t_new + 0.5 * (t1 - t_new)), tn)
    return StepControl(keep=keep, t=t_new, tnext=tn, controller_state=cstate, result=cres)


def lanes_controller_supported(controller) -> bool:
    """Whether :func:`control_step_lanes` reproduces ``controller``: a plain
    ``diffrax.PIDController`` with its RMS norm and no ``dtmin`` (clipping the step from
    below changes the rule); any other controller goes through :func:`control_step`."""
    import optimistix as optx

    return (type(controller) is diffrax.PIDController and controller.dtmin is None
            and controller.norm is optx.rms_norm)


def control_step_lanes(controller, error_order, t, tnext, y, y1, y_error, controller_state,
                       t1, t1_floor) -> StepControl:
    """:func:`control_step` of many lanes at once, the state components on the leading axis
    (``y``, ``y1``, ``y_error``: (n, L); times and the controller state: (L,)).

    The arithmetic of diffrax's ``PIDController.adapt_step_size`` (its RMS error norm, the
    PID factor ``safety * e_n^(-k1) * e_{n-1}^(-k2) * e_{n-2}^(-k3)`` (as ``exp`` of a sum of
    logarithms) clipped to
    ``[factormin, factormax]`` after a rejection or an acceptance, its state update) written
    on rows of lanes, so that the norm is a sum of rows instead of one small matrix product
    per lane; the results agree with :func:`control_step` to the rounding of the norm's sum
    and of the factor.
    Only for :func:`lanes_controller_supported` controllers."""
    c = controller
    prev_inv, prev_prev_inv, at_dtmin = controller_state
    y_error = jnp.where(jnp.isnan(y_error), jnp.inf, y_error)
    n = y.shape[0]
    # adapt_step_size: a NaN candidate is scaled with y0 (it is rejected below anyway).
    y1_scale = jnp.where(jnp.any(jnp.isnan(y1), axis=0), y, y1)
    scaled = y_error / (c.atol + jnp.maximum(jnp.abs(y), jnp.abs(y1_scale)) * c.rtol)
    scaled_error = jnp.sqrt(sum(scaled[i] ** 2 for i in range(n))) / np.sqrt(n)
    keep = scaled_error < 1
    inv = 1 / scaled_error
    k1 = (c.icoeff + c.pcoeff + c.dcoeff) / error_order
    k2 = -(c.pcoeff + 2 * c.dcoeff) / error_order
    k3 = c.dcoeff / error_order
    # The product of powers as one exponential of a sum of logarithms: XLA's CPU pow and
    # log call the scalar C library routine lane by lane, its exp and lane_math.log
    # vectorise (the same factor to a few ulp; zero and infinite errors give the same limits).
    log_factor = 0.0
    for k, e in ((k1, inv), (k2, prev_inv), (k3, prev_prev_inv)):
        if not (isinstance(k, (int, float)) and k == 0):
            log_factor = log_factor + k * lane_log(e)
    factor = c.safety * jnp.exp(log_factor)
    factor = jnp.clip(factor, jnp.where(keep, 1, c.factormin),
                      jnp.where(keep, c.factormax, c.safety))
    dt = (tnext - t) * factor
    inv = jnp.where((inv == 0) | jnp.isinf(inv), 1, inv)
    if c.dtmax is not None:
        dt = jnp.minimum(dt, c.dtmax)
    t_next0 = jnp.where(keep, tnext, t)
    tn = t_next0 + dt
    state = (jnp.where(keep, inv, prev_inv), jnp.where(keep, prev_inv, prev_prev_inv),
             at_dtmin)
    # control_step: a non-finite candidate is rejected; the end of the record is clipped.
    keep = keep & jnp.all(jnp.isfinite(y1), axis=0)
    t_new = jnp.minimum(jnp.where(keep, t_next0, t), t1)
    clip = tn > t1_floor
    tn = jnp.where(clip, jnp.where(keep, t1, t_new + 0.5 * (t1 - t_new)), tn)
    return StepControl(keep=keep, t=t_new, tnext=tn, controller_state=state, result=None)
