"""Reverse-mode gradients of a saved trajectory by the discrete adjoint of the Runge-Kutta
steps, with the vector field's Jacobians computed in batches over all steps.

Why: on a CPU the cost of this model is the number of small kernels XLA launches, not
arithmetic. Reverse mode through diffrax's solve pulls the cotangent back through every step
with a vector-Jacobian product of every stage (about two thousand small kernels a step,
~5.5x the forward solve). Here the pull-back of one step is a handful of 13 x 10
matrix-vector products (the position does not enter the vector field); the matrices (the
Jacobians ``df/dy`` at every stage point) and the parameter cotangent (one vector-Jacobian product over all stage points at once) are computed
for a block of steps together, so their kernels are launched once per block instead of once
per step.

The forward pass is an explicit first-same-as-last Runge-Kutta method (Tsit5 or Dopri5) with
diffrax's PID step-size controller, written as the loop of ``diffrax.diffeqsolve`` is (the
same controller calls and first step, the clipping of the last step to ``t1``, dense output at
the save times by the solver's own interpolation); it records the accepted steps' times and
states. Its step sequence parts from diffeqsolve's only through rounding in the error norm, so
the two solutions agree to the integration tolerance. The gradient is that of this discrete
solution with the step sizes held fixed, as diffrax's ``RecursiveCheckpointAdjoint`` takes it
(its controller stops gradients through the step size): it equals JAX's forward-mode
derivative of the same loop to rounding, and diffrax's reverse mode to the tolerance
(``tests/test_adjoint.py``).

The backward pass, for the accepted steps ``n = N-1, ..., 0`` of an ``s``-stage method with
stage states ``Y_i = y_n + h sum_j a_ij f_j``, ``f_i = f(Y_i)``, ``Y_s = y_{n+1}``:

    Ybar_s = lambda_{n+1}
    fbar_i = h sum_{j>i} a_ji Ybar_j + (dense-output cotangents of f_i),  i = s-1, ..., 1
    Ybar_i = J_i^T fbar_i,                   J_i = df/dy (Y_i)
    lambda_n = sum_i Ybar_i + (dense-output cotangent of y_n)
    pbar += sum_i (df/dp (Y_i))^T fbar_i

The last stage ``f_s = f(y_{n+1})`` is the first stage of step ``n+1`` (FSAL), so its
dense-output cotangent is added to that stage (and, after the last step, to ``f(y_N)``).
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .eom import ENTERING_STATE, vector_field
from .errors import ParadynError
from .runge_kutta import (control_step, end_clip_floor, explicit_step, explicit_tableau,
                          first_step, save_dense)

#: Solvers this adjoint supports (their dense output is linear in the stages).
SUPPORTED_SOLVERS = (diffrax.Tsit5, diffrax.Dopri5)


class StageJacobianAdjoint(eqx.Module):
    """Reverse-mode gradients by the discrete adjoint of the Runge-Kutta steps, with the
    stage Jacobians computed for ``block`` steps at a time (see the module docstring).

    Pass it in the solver configuration:
    ``paradyn_jax.simulate(..., config=SolverConfig(adjoint=StageJacobianAdjoint()))``. The solution and
    the gradient equal diffeqsolve's with ``diffrax.RecursiveCheckpointAdjoint`` to the
    integration tolerance (the step sequences part by rounding); only Tsit5 and Dopri5 are
    supported. On this project's CPU the gradient costs ~2x one diffeqsolve forward solve,
    against ~5.5x through diffeqsolve (``benchmarks/README.md``).

    Attributes:
        block: steps whose Jacobians are computed together (memory ``~block x stages x
            13 x 10`` floats); larger blocks launch fewer kernels, the last block of a solve
            is padded to this size (64 was the fastest of 8-256 here).
        max_recorded_steps: the most accepted steps a solve may take (their times and
            states are kept for the backward pass: 14 floats a step). A solve that needs
            more stops with ``max_steps_reached``, as it does at ``max_steps``.
    """

    block: int = eqx.field(static=True, default=64)
    max_recorded_steps: int = eqx.field(static=True, default=4096)

    def __check_init__(self):
        if self.block < 1 or self.max_recorded_steps < 1:
            raise ParadynError("StageJacobianAdjoint: block and max_recorded_steps must be "
                               ">= 1")


class _Setup(eqx.Module):
    solver: diffrax.AbstractERK = eqx.field(static=True)
    controller: diffrax.PIDController
    max_steps: int = eqx.field(static=True)
    max_recorded: int = eqx.field(static=True)
    block: int = eqx.field(static=True)
    dt0: float | None = eqx.field(static=True)


def _integrate(setup: _Setup, ts: Array, y0: Array, args, record: bool):
    """The forward loop; with ``record`` also the accepted steps' times and states."""
    solver, controller = setup.solver, setup.controller
    tableau = explicit_tableau(solver)
    term = diffrax.ODETerm(vector_field)
    t0, t1 = ts[0], ts[-1]
    t1_clip_floor = end_clip_floor(t1)
    error_order = solver.error_order(term)
    tnext, cstate = controller.init(term, t0, t1, y0, first_step(setup.dt0), args,
                                    solver.func, error_order)
    tnext = jnp.minimum(tnext, t1)
    T = ts.shape[0]
    R = setup.max_recorded
    rhs = lambda ti, yi: vector_field(ti, yi, args)  # noqa: E731

    carry = dict(t=t0, tnext=tnext, y=y0, f0=vector_field(t0, y0, args), cstate=cstate,
                 ys=jnp.full((T,) + y0.shape, jnp.inf, y0.dtype),
                 save_index=jnp.zeros((), jnp.int32), num_steps=jnp.zeros((), jnp.int32),
                 num_accepted=jnp.zeros((), jnp.int32),
                 result=diffrax.RESULTS.successful)
    if record:
        carry["t_rec"] = jnp.full((R + 1,), jnp.inf, ts.dtype).at[0].set(t0)
        carry["y_rec"] = jnp.zeros((R + 1,) + y0.shape, y0.dtype).at[0].set(y0)

    def cond(c):
        go = (c["t"] < t1) & (c["num_steps"] < setup.max_steps)
        go = go & (c["num_accepted"] < R)
        return go & (c["result"] == diffrax.RESULTS.successful)

    def body(c):
        t, tn, y = c["t"], c["tnext"], c["y"]
        h = tn - t
        y1, y_err, fs = explicit_step(tableau, rhs, t, y, c["f0"], h)
        ctl = control_step(controller, error_order, args, t, tn, y, y1, y_err, c["cstate"],
                           t1, t1_clip_floor)
        keep, t_new, tn_new, cstate, cres = ctl

        interp = solver.interpolation_cls(t0=t, t1=tn, y0=y, y1=y1,
                                          k=jnp.stack([h * f for f in fs]))

        save_index, ys = save_dense(keep, interp, ts, tn, c["save_index"], c["ys"])
        out = dict(t=t_new, tnext=tn_new, y=jnp.where(keep, y1, y),
                   f0=jnp.where(keep, fs[-1], c["f0"]), cstate=cstate, ys=ys,
                   save_index=save_index, num_steps=c["num_steps"] + 1,
                   num_accepted=c["num_accepted"] + keep.astype(jnp.int32),
                   result=diffrax.RESULTS.where(c["result"] == diffrax.RESULTS.successful,
                                                cres, c["result"]))
        if record:
            # Written at the next free slot whether or not the step is kept: a rejected
            # candidate is overwritten by the step that is accepted in its place.
            k = c["num_accepted"] + 1
            out["t_rec"] = c["t_rec"].at[k].set(tn)
            out["y_rec"] = c["y_rec"].at[k].set(y1)
        return out

    c = jax.lax.while_loop(cond, body, carry)
    result = diffrax.RESULTS.where((c["result"] == diffrax.RESULTS.successful) & (c["t"] < t1),
                                   diffrax.RESULTS.max_steps_reached, c["result"])
    stats = (c["num_steps"], c["num_accepted"], c["num_steps"] - c["num_accepted"])
    if record:
        return c["ys"], result, stats, (c["t_rec"], c["y_rec"], c["num_accepted"])
    return c["ys"], result, stats


def _stage_matrix(tableau) -> np.ndarray:
    """``A`` (s, s) with ``Y_i = y + h sum_j A[i, j] f_j``; its last row is ``b`` (SSAL)."""
    rows = [np.asarray(a, dtype=np.float64) for a in tableau.a_lower]
    s = len(rows) + 1
    A = np.zeros((s, s))
    for i, a in enumerate(rows):
        A[i + 1, :a.shape[0]] = a
    return A


def _backward(setup: _Setup, ts, y0, args, t_rec, y_rec, n_steps, ys_bar):
    """Cotangents of ``(y0, args)`` from those of the saved states ``ys_bar`` (T, 13)."""
    solver = setup.solver
    A = _stage_matrix(explicit_tableau(solver))
    s = A.shape[0]
    B = setup.block
    R = t_rec.shape[0] - 1
    dtype = y0.dtype
    N = n_steps
    n_state = y0.shape[0]

    # Dense output: the save time ts[k] lies in step sk; its value is linear in
    # (y_n, y_{n+1}, K_i = h f_i), so its pull-back is that of the interpolation at zero.
    sk = jnp.clip(jnp.searchsorted(t_rec[1:], ts, side="left"), 0, jnp.maximum(N - 1, 0))
    t0k, t1k = t_rec[sk], t_rec[sk + 1]

    def interp_vjp(ta, tb, t, g):
        z = jnp.zeros_like(y0)
        zk = jnp.zeros((s,) + y0.shape, dtype)
        _, pull = jax.vjp(lambda a, b, k: solver.interpolation_cls(
            t0=ta, t1=tb, y0=a, y1=b, k=k).evaluate(t), z, z, zk)
        return pull(g)

    d0, d1, dK = jax.vmap(interp_vjp)(t0k, t1k, ts, ys_bar)
    dF = dK * (t1k - t0k)[:, None, None]  # cotangents of f_i (K_i = h f_i)

    A_rows = jnp.asarray(A, dtype)
    m = ENTERING_STATE  # the vector field does not depend on the position (y[10:13])

    def f_and_jac(y):
        f = lambda z: vector_field(0.0, jnp.concatenate([z, y[m:]]), args)  # noqa: E731
        J, val = jax.jacfwd(lambda z: (f(z), f(z)), has_aux=True)(y[:m])
        return val, J  # J: (13, m)

    def block_body(carry):
        j, lam, pbar = carry
        start = N - B * (j + 1) + 1  # blocks cover the steps 0..N-1 and the end point N
        n = start + jnp.arange(B)
        valid = n >= 0
        idx = jnp.clip(n, 0, R)
        is_end = n == N
        h = jnp.where(valid & ~is_end, t_rec[jnp.minimum(idx + 1, R)] - t_rec[idx], 0.0)
        y_n = y_rec[idx]

        # Dense-output cotangents of the block's steps: y_n, y_{n+1}, stages 1..s-1 of
        # step n, and the last stage of step n-1 (= stage 1 of step n).
        def per_step(values, offset):
            rel = sk + offset - start
            rel = jnp.where((rel >= 0) & (rel < B), rel, B)
            return jax.ops.segment_sum(values, rel, B + 1)[:B]

        D0 = per_step(d0, 0)
        D1 = per_step(d1, 0)
        Fext = per_step(dF[:, :s - 1], 0)
        Fext = Fext.at[:, 0].add(per_step(dF[:, s - 1], 1))

        # Stage states and Jacobians of the block, all steps at once.
        def stages(y, hn):
            # One stage a pass of the loop, so the program holds one copy of the vector
            # field's Jacobian instead of s - 1: the terms of a_ij = 0 add exact zeros.
            def stage(i, acc):
                fs, Ys, Js = acc
                Y = y
                for jj in range(s - 2):
                    Y = Y + (hn * A_rows[i, jj]) * fs[jj]
                f, J = f_and_jac(Y)
                return fs.at[i].set(f), Ys.at[i].set(Y), Js.at[i].set(J)

            zeros = (jnp.zeros((s - 1, n_state), dtype), jnp.zeros((s - 1, n_state), dtype),
                     jnp.zeros((s - 1, n_state, m), dtype))
            _, Ys, Js = jax.lax.fori_loop(0, s - 1, stage, zeros)
            return Ys, Js

        Ys, Js = jax.vmap(stages)(y_n, h)  # (B, s-1, 13), (B, s-1, 13, ENTERING_STATE)

        def step_back(lam, xs):
            J, hn, d0n, d1n, fext, ok = xs
            Ybar = [None] * s
            Ybar[s - 1] = lam + d1n
            fbar = [None] * (s - 1)
            for i in range(s - 2, -1, -1):
                acc = fext[i]
                for jj in range(i + 1, s):
                    if A[jj, i] != 0:
                        acc = acc + (hn * A[jj, i]) * Ybar[jj]
                fbar[i] = acc
                Ybar[i] = jnp.pad(jnp.sum(J[i] * acc[:, None], axis=0), (0, n_state - m))
            lam_n = d0n + sum(Ybar)
            return jnp.where(ok, lam_n, lam), jnp.where(ok, jnp.stack(fbar), 0.0)

        lam, fbars = jax.lax.scan(step_back, lam, (Js, h, D0, D1, Fext, valid), reverse=True)

        # Parameter cotangent: one vector-Jacobian product over every stage point.
        def weighted(a):
            f = jax.vmap(jax.vmap(lambda Y: vector_field(0.0, Y, a)))(Ys)
            return jnp.sum(f * fbars)

        pbar = jax.tree.map(jnp.add, pbar, jax.grad(weighted)(args))
        return j + 1, lam, pbar

    n_blocks = (N + 1 + B - 1) // B
    pbar0 = jax.tree.map(jnp.zeros_like, args)
    _, lam, pbar = jax.lax.while_loop(lambda c: c[0] < n_blocks, block_body,
                                      (jnp.zeros((), jnp.int32), jnp.zeros_like(y0), pbar0))
    return lam, pbar


def _make_solve(setup: _Setup):
    @jax.custom_vjp
    def solve(ts, y0, args):
        return _integrate(setup, ts, y0, args, record=False)

    def fwd(ts, y0, args):
        ys, result, stats, rec = _integrate(setup, ts, y0, args, record=True)
        return (ys, result, stats), (ts, y0, args) + rec

    def bwd(res, cotangents):
        ts, y0, args, t_rec, y_rec, n = res
        ys_bar = cotangents[0]
        lam, pbar = _backward(setup, ts, y0, args, t_rec, y_rec, n, ys_bar)
        return jnp.zeros_like(ts), lam, pbar

    solve.defvjp(fwd, bwd)
    return solve


def integrate_saved(adjoint: StageJacobianAdjoint, config, ts: Array, y0: Array, args, *,
                    reverse_mode: bool = True):
    """Solve from ``y0`` at ``ts[0]`` and save at ``ts`` with the solver and controller of
    ``config`` (a :class:`paradyn_jax.SolverConfig`); differentiable in ``y0`` and in the
    prepared system ``args`` by :class:`StageJacobianAdjoint` (``ts`` gets no gradient).

    ``reverse_mode=False`` returns the same loop without the custom gradient: JAX's forward
    mode then differentiates it directly (an independent check of the adjoint).

    Returns ``(ys, result, (num_steps, num_accepted_steps, num_rejected_steps))``.
    """
    if not isinstance(config.solver, SUPPORTED_SOLVERS):
        raise ParadynError(f"adjoint: StageJacobianAdjoint supports the solvers tsit5 and "
                           f"dopri5, got {type(config.solver).__name__}")
    setup = _Setup(solver=config.solver, controller=config.stepsize_controller,
                   max_steps=int(config.max_steps), max_recorded=adjoint.max_recorded_steps,
                   block=adjoint.block, dt0=config.dt0)
    if not reverse_mode:
        return _integrate(setup, ts, y0, args, record=False)
    return _make_solve(setup)(ts, y0, args)
