"""The weighted residuals of a fit and their Jacobian: one jit-compiled program per layout.

For drops ``k = 1..K`` with samples ``t_kj`` and measured signals ``y_ks(t_kj)`` (the names of
:data:`fit.signals.KNOWN_SIGNALS`), the residual vector stacks, for every known and measured
sample,

    r_ksj = w_ks(t_kj) * d(y_ks(t_kj), yhat_ks(t_kj; theta, eta_k) + b_ks),   w = 1 / sigma_ks,

where ``yhat`` is :func:`fit.signals.model_signals` of a simulation of the system from the
drop's initial state, ``theta`` are the physical parameters shared by all drops (``mu11``,
``mu33``, ...) and ``eta_k`` the per-drop nuisance parameters (:mod:`fit.parameters`: initial
state, steady wind, the constant biases ``b`` of the ``gyro`` and the ``accel`` signals, the
inertial unit's time offset). ``d`` is :func:`fit.signals.signal_residual`: ``y - yhat`` in the
signal's units, wrapped to (-pi, pi] for the angles of :data:`fit.signals.WRAPPED_SIGNALS`. A
NaN entry (not measured) gets weight 0 and contributes nothing; the mask is per entry, so a
(N, 3) signal may miss single columns, and signals of different rates share ``/time`` with NaN
where one has no sample. The cost is ``chi2 = sum r^2`` (dimensionless).

How the prediction is built from the nuisance (:func:`predict`):

- the simulation starts at the drop's initial attitude, rates and velocity (the *dynamic*
  nuisance, :data:`fit.parameters.DYNAMIC`) with position 0 in still air: in a steady
  uniform wind the motion relative to the air is the same whatever the wind;
- the position of O is then ``x0 + (simulated displacement) + W (t - t0)`` and the ground
  velocity ``R (u, v, w) + W``;
- the inertial signals ``gyro``, ``accel`` (the accelerometer at the file's
  ``sensor_position``) get their constant biases; with a time offset ``tau`` free, they are the
  model at ``t - tau``, by three-point (quadratic) interpolation of the predicted series
  around each sample, a polynomial in ``tau`` (smooth, so Gauss-Newton sees a smooth cost).

The residuals and their Jacobian are computed together by forward-mode differentiation in
three steps, one ``lax.map`` over the drops that share a system structure: ``jax.jacfwd``
through the solve (``diffrax.ForwardMode``) over the physical and dynamic-nuisance columns
only gives the states and their sensitivities ``dY``; ``jax.jacfwd`` of the model's signals
(:func:`model_part`: the vector field for ``accel``) at the linearised states ``Y + dY c``
over the same columns; then ``jax.jacfwd`` of the cheap rest (:func:`finish`: wind, position,
biases, time offset, weights) over every local column. The wind, position, biases and time
offset never go through the solve or the vector field. A drop only depends on the shared
parameters and on its own nuisance entries, so each drop's Jacobian has
``P + (its free nuisance)`` columns, scattered into the global one. The horizon ``T`` (s from
each drop's first sample) is a traced argument: samples after ``t_0 + T`` get weight 0 and the
simulation stops at ``t_0 + T``, so every stage of a horizon continuation runs the same
compiled program.

A trial point whose simulation fails (max steps, a non-finite state, a non-finite residual)
gives every active residual of that drop the finite value :data:`FAIL_RESIDUAL` and a zero
Jacobian: a large, finite cost that a line search backs away from, never a NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import diffrax
import jax
import jax.numpy as jnp

from paradyn_jax.compiled import filter_jit

from .parameters import (ACCEL_BIAS, GYRO_BIAS, POS, TIME_OFFSET, WIND, apply_physical,
                         initial_state_from_nuisance)
from .signals import model_signals, signal_residual

#: The residual given to every active sample of a drop whose simulation failed (in sigma
#: units): a cost ``FAIL_RESIDUAL^2`` per sample, finite and far above any real misfit.
FAIL_RESIDUAL = 1.0e3

#: The signals of the inertial unit: the biases and the time offset apply to these.
INERTIAL_SIGNALS = ("gyro", "accel")
#: The nuisance slice of each inertial signal's bias.
_BIAS = {"gyro": GYRO_BIAS, "accel": ACCEL_BIAS}


@dataclass(frozen=True)
class Layout:
    """The static (hashable) shape of a problem: equal layouts share one compiled program,
    whatever the data.

    Attributes:
        specs: the :class:`fit.parameters.ParameterSpec` of each shared parameter.
        n_phys: their number ``P``; ``n_x``: the length of the internal vector.
        groups: per group of drops, ``(signal names, padded sample count, time shift)``,
            the last True when some drop of the group fits the inertial time offset.
    """

    specs: tuple
    n_phys: int
    n_x: int
    groups: tuple


def simulate_drop(layout: Layout, config, z, data, system, horizon):
    """The states (N, 13) of one drop at its sample times (clipped to ``t_0 + horizon``) and
    whether the solve succeeded, at the local vector ``z = (physical internal (P), nuisance)``:
    from the drop's initial attitude, rates and velocity, position 0, no wind."""
    import paradyn_jax as pj
    P = layout.n_phys
    system, _ = apply_physical(system, layout.specs, z[:P])
    system = pj.replace(system, wind_ned=jnp.zeros(3, z.dtype))
    eta = z[P:].at[POS].set(0.0)
    y0 = initial_state_from_nuisance(eta, data["q_ref"])
    t = data["time"]
    ts = jnp.minimum(t, t[0] + horizon)
    sol = pj.simulate(system, y0, ts, config=config.replace(adjoint=diffrax.ForwardMode()),
                      throw=False)
    return sol.ys, sol.ok


def time_shift(t, y, tau):
    """``y`` (N, ...) sampled at ``t`` (N,), evaluated at ``t - tau``: at each sample the
    quadratic through it and its two neighbours (the first and last three at the ends), a
    polynomial in ``tau``. Repeated times (the padding of a group) keep ``y``."""
    n = t.shape[0]
    i = jnp.clip(jnp.arange(n), 1, n - 2)
    x0, x1, x2 = t[i - 1], t[i], t[i + 1]
    y0, y1, y2 = y[i - 1], y[i], y[i + 1]
    x = t - tau
    d01, d02, d12 = x0 - x1, x0 - x2, x1 - x2
    ok = (d01 != 0) & (d12 != 0)
    s01, s02, s12 = (jnp.where(ok, d, 1.0) for d in (d01, d02, d12))
    l0 = (x - x1) * (x - x2) / (s01 * s02)
    l1 = (x - x0) * (x - x2) / (-s01 * s12)
    l2 = (x - x0) * (x - x1) / (s02 * s12)
    extra = (1,) * (y.ndim - 1)
    l0, l1, l2, ok = (a.reshape(a.shape + extra) for a in (l0, l1, l2, ok))
    return jnp.where(ok, l0 * y0 + l1 * y1 + l2 * y2, y)


def model_part(layout: Layout, names: tuple, z, ys, data, system) -> dict:
    """The signals of the states ``ys`` of :func:`simulate_drop` at the physical
    coordinates ``z[:P]``, before the prediction-only nuisance: positions relative to the
    start in still air, ground velocity without wind, inertial signals without bias or
    shift (:func:`fit.signals.model_signals`; the accelerometer at the file's
    ``sensor_position``)."""
    import paradyn_jax as pj
    system, _ = apply_physical(system, layout.specs, z[:layout.n_phys])
    system = pj.replace(system, wind_ned=jnp.zeros(3, z.dtype))
    return dict(model_signals(system, ys, names, sensor_position=data["sensor"]))


def finish(layout: Layout, shift: bool, z, base: dict, data) -> dict:
    """The predicted signals from :func:`model_part`'s ``base`` and the nuisance
    ``z[P:]``: position ``x0 + (displacement) + W (t - t0)``, ground velocity ``+ W``,
    the inertial signals shifted by the time offset (when ``shift``) and biased."""
    eta = z[layout.n_phys:]
    t = data["time"]
    pred = dict(base)
    if "pos_ned" in pred:
        pred["pos_ned"] = pred["pos_ned"] + eta[POS] + (t - t[0])[:, None] * eta[WIND]
    if "vel_ned" in pred:
        pred["vel_ned"] = pred["vel_ned"] + eta[WIND]
    for name in INERTIAL_SIGNALS:
        if name in pred:
            y = pred[name]
            if shift:
                y = time_shift(t, y, eta[TIME_OFFSET][0])
            pred[name] = y + eta[_BIAS[name]]
    return pred


def predict(layout: Layout, names: tuple, shift: bool, z, ys, data, system) -> dict:
    """The predicted signals (name -> (N,) / (N, 3)) of one drop from the states ``ys`` of
    :func:`simulate_drop` and the full local vector ``z`` (see the module docstring):
    :func:`finish` of :func:`model_part`."""
    return finish(layout, shift, z, model_part(layout, names, z, ys, data, system), data)


def weighted_residuals(names: tuple, pred: dict, data, horizon):
    """The weighted residuals (rows,) of one drop and which rows carry data, over
    ``horizon`` s."""
    t = data["time"]
    active = t <= t[0] + horizon
    parts, weights = [], []
    for name in names:
        w = data[f"w_{name}"]
        a = active if w.ndim == 1 else active[:, None]
        w = jnp.where(a, w, 0.0)
        d = signal_residual(name, data[f"y_{name}"], pred[name])
        used = w > 0
        parts.append(jnp.where(used, d * w, 0.0).ravel())
        weights.append(used.ravel())
    return jnp.concatenate(parts), jnp.concatenate(weights)


def _guard(r, used, ok):
    ok = ok & jnp.all(jnp.isfinite(r))
    return jnp.where(ok, r, jnp.where(used, FAIL_RESIDUAL, 0.0)), ok


def drop_residual(layout: Layout, config, names: tuple, z, data, system, horizon,
                  shift: bool = False):
    """Weighted residuals of one drop (rows,) and ``(ok, used, predictions)`` at the full
    local vector ``z = (physical internal (P), nuisance)``, over ``horizon`` s, the
    simulation solved with the :class:`paradyn_jax.SolverConfig` ``config`` in forward
    mode. Differentiable in ``z`` (through the solve)."""
    ys, ok = simulate_drop(layout, config, z, data, system, horizon)
    pred = predict(layout, names, shift, z, ys, data, system)
    r, used = weighted_residuals(names, pred, data, horizon)
    r, ok = _guard(r, used, ok)
    return r, (ok, used, pred)


def group_residuals(layout: Layout, config, gi: int, arrays, x_ext, horizon, jacobian: bool):
    """Residuals (K, rows) and, when ``jacobian``, local Jacobians (K, rows, L) of the drops of
    group ``gi``; ``L = Ld + Ls`` local columns, the ``Ld`` that enter the simulation (physical
    and dynamic nuisance, ``arrays["basis_dyn"]``) first, then the ``Ls`` that only enter the
    prediction (``arrays["basis_out"]``)."""
    names, _, shift = layout.groups[gi]
    gather = arrays["gather"]
    base = jnp.concatenate([jnp.zeros((gather.shape[0], layout.n_phys), x_ext.dtype),
                            arrays["data"]["eta0"]], axis=1)
    Z = jnp.where(gather >= 0, x_ext[jnp.maximum(gather, 0)], base)

    def one(a):
        z, Bd, Bs, d, system = a
        Ld, Ls = Bd.shape[1], Bs.shape[1]
        if not jacobian:
            r, (ok, used, pred) = drop_residual(layout, config, names, z, d, system, horizon,
                                                shift)
            return r, None, (ok, used, pred)

        def sim(cd):
            ys, ok = simulate_drop(layout, config, z + Bd @ cd, d, system, horizon)
            return ys, (ys, ok)
        dY, (ys, ok) = jax.jacfwd(sim, has_aux=True)(jnp.zeros(Ld, z.dtype))   # (N, 13, Ld)
        dY = jnp.where(jnp.isfinite(dY), dY, 0.0)

        def model(cd):
            base = model_part(layout, names, z + Bd @ cd, ys + dY @ cd, d, system)
            return base, base
        dbase, base = jax.jacfwd(model, has_aux=True)(jnp.zeros(Ld, z.dtype))

        def out(c):
            cd, cs = c[:Ld], c[Ld:]
            pred = finish(layout, shift, z + Bd @ cd + Bs @ cs,
                          {k: base[k] + dbase[k] @ cd for k in base}, d)
            r, used = weighted_residuals(names, pred, d, horizon)
            return r, (r, used, pred)
        J, (r, used, pred) = jax.jacfwd(out, has_aux=True)(jnp.zeros(Ld + Ls, z.dtype))
        r, ok = _guard(r, used, ok)
        J = jnp.where(ok & jnp.isfinite(J), J, 0.0)
        return r, J, (ok, used, pred)

    # lax.map, not vmap: under vmap the solver's while loop would get a batched predicate
    # and select over every carry (the whole save buffer) at each step.
    return jax.lax.map(one, (Z, arrays["basis_dyn"], arrays["basis_out"], arrays["data"],
                             arrays["systems"]))


@filter_jit
def evaluate(layout: Layout, config, arrays, x, horizon) -> dict:
    """All residuals, the Gauss-Newton matrix ``J^T J``, ``J^T r``, the normalised cost
    ``chi2 / (2 n)`` and its gradient, jit-compiled once per ``(layout, config)`` and array
    shapes. The global Jacobian is never formed: drop ``k`` adds ``E_k^T (J_k^T J_k) E_k``
    with ``E_k`` the one-hot map of its local columns. See
    :meth:`fit.problem.Problem.evaluate` for the keys."""
    n1 = layout.n_x + 1
    x_ext = jnp.concatenate([x, jnp.zeros((1,), x.dtype)])
    F = jnp.zeros((n1, n1), x.dtype)
    b = jnp.zeros((n1,), x.dtype)
    rs, oks, useds, preds, Js = [], [], [], [], []
    for gi in range(len(layout.groups)):
        r, J, (ok, used, pred) = group_residuals(layout, config, gi, arrays[gi], x_ext,
                                                 horizon, True)
        Js.append(J)
        cols = arrays[gi]["columns"]                               # (K, L)
        JtJ = jnp.einsum("kml,kmn->kln", J, J)
        Jtr = jnp.einsum("kml,km->kl", J, r)
        F = F.at[cols[:, :, None], cols[:, None, :]].add(JtJ)
        b = b.at[cols].add(Jtr)
        rs.append(r.reshape(-1))
        oks.append(ok)
        useds.append(used.reshape(-1))
        preds.append(pred)
    r = jnp.concatenate(rs)
    used = jnp.concatenate(useds)
    n_active = jnp.maximum(jnp.sum(used), 1)
    chi2 = jnp.sum(r**2)
    return {"value": 0.5 * chi2 / n_active, "grad": b[:-1] / n_active, "chi2": chi2,
            "n_active": n_active, "r": r, "JtJ": F[:-1, :-1], "Jtr": b[:-1],
            "ok": jnp.concatenate(oks), "used": used, "pred": preds, "J": Js}
