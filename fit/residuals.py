"""The weighted residuals of a fit and their Jacobian: one jit-compiled program per layout.

For drops ``k = 1..K`` with samples ``t_kj`` and measured signals ``y_ks(t_kj)`` (the names of
:data:`fit.signals.KNOWN_SIGNALS`), the residual vector stacks, for every known and measured
sample,

    r_ksj = w_ks(t_kj) * d(y_ks(t_kj), yhat_ks(t_kj; theta, eta_k)),     w = 1 / sigma_ks,

where ``yhat`` is :func:`fit.signals.model_signals` of a simulation of the system from the
drop's initial state, ``theta`` are the physical parameters shared by all drops (``mu11``,
``mu33``, ...) and ``eta_k`` the per-drop nuisance parameters (initial state, optionally a
steady wind; :mod:`fit.parameters`). ``d`` is :func:`fit.signals.signal_residual`:
``y - yhat`` in the signal's units, wrapped to (-pi, pi] for the angles of
:data:`fit.signals.WRAPPED_SIGNALS`. A NaN sample (not measured) gets weight 0 and contributes
nothing. The cost is ``chi2 = sum r^2`` (dimensionless).

The residuals and their Jacobian are computed together by forward-mode differentiation
(``jax.jacfwd`` through the solve with ``diffrax.ForwardMode``), one ``lax.map`` over the drops
that share a system structure. A drop only depends on the shared parameters and on its own
nuisance entries, so each drop's Jacobian has ``P + (its free nuisance)`` columns, scattered
into the global one. The horizon ``T`` (s from each drop's first sample) is a traced argument:
samples after ``t_0 + T`` get weight 0 and the simulation stops at ``t_0 + T``, so every stage
of a horizon continuation runs the same compiled program.

A trial point whose simulation fails (max steps, a non-finite state, a non-finite residual)
gives every active residual of that drop the finite value :data:`FAIL_RESIDUAL` and a zero
Jacobian: a large, finite cost that a line search backs away from, never a NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from .parameters import WIND, apply_physical, initial_state_from_nuisance
from .signals import model_signals, signal_residual

#: The residual given to every active sample of a drop whose simulation failed (in sigma
#: units): a cost ``FAIL_RESIDUAL^2`` per sample, finite and far above any real misfit.
FAIL_RESIDUAL = 1.0e3


@dataclass(frozen=True)
class Layout:
    """The static (hashable) shape of a problem: equal layouts share one compiled program,
    whatever the data.

    Attributes:
        specs: the :class:`fit.parameters.ParameterSpec` of each shared parameter.
        n_phys: their number ``P``; ``n_x``: the length of the internal vector.
        groups: per group of drops, ``(signal names, padded sample count)``.
    """

    specs: tuple
    n_phys: int
    n_x: int
    groups: tuple


def drop_residual(layout: Layout, config, names: tuple, z, data, system, horizon):
    """Weighted residuals of one drop (rows,) and ``(ok, used, predictions)`` at the full
    local vector ``z = (physical internal (P), nuisance (15))``, over ``horizon`` s, the
    simulation solved with the :class:`paradyn_jax.SolverConfig` ``config`` in forward mode."""
    import paradyn_jax as pj
    P = layout.n_phys
    system, _ = apply_physical(system, layout.specs, z[:P])
    eta = z[P:]
    system = pj.replace(system, wind_ned=eta[WIND])
    y0 = initial_state_from_nuisance(eta, data["q_ref"])
    t = data["time"]
    t_end = t[0] + horizon
    ts = jnp.minimum(t, t_end)
    sol = pj.simulate(system, y0, ts, config=config.replace(adjoint=diffrax.ForwardMode()),
                      throw=False)
    pred = model_signals(system, sol.ys, names)
    active = t <= t_end
    parts, weights = [], []
    for name in names:
        w = data[f"w_{name}"]
        a = active if w.ndim == 1 else active[:, None]
        w = jnp.where(a, w, 0.0)
        d = signal_residual(name, data[f"y_{name}"], pred[name])
        used = w > 0
        parts.append(jnp.where(used, d * w, 0.0).ravel())
        weights.append(used.ravel())
    r = jnp.concatenate(parts)
    used = jnp.concatenate(weights)
    ok = sol.ok & jnp.all(jnp.isfinite(r))
    r = jnp.where(ok, r, jnp.where(used, FAIL_RESIDUAL, 0.0))
    return r, (ok, used, pred)


def group_residuals(layout: Layout, config, gi: int, arrays, x_ext, horizon, jacobian: bool):
    """Residuals (K, rows) and, when ``jacobian``, local Jacobians (K, rows, L) of the drops of
    group ``gi`` (forward mode: ``jax.jacfwd`` over the drop's free columns)."""
    names = layout.groups[gi][0]
    gather = arrays["gather"]
    base = jnp.concatenate([jnp.zeros((gather.shape[0], layout.n_phys), x_ext.dtype),
                            arrays["data"]["eta0"]], axis=1)
    Z = jnp.where(gather >= 0, x_ext[jnp.maximum(gather, 0)], base)

    def one(a):
        z, basis, d, system = a

        def f(c):
            r, aux = drop_residual(layout, config, names, z + basis @ c, d, system, horizon)
            return r, (r, aux)
        if jacobian:
            J, (r, aux) = jax.jacfwd(f, has_aux=True)(jnp.zeros(basis.shape[1], z.dtype))
            J = jnp.where(aux[0] & jnp.isfinite(J), J, 0.0)
        else:
            r, (_, aux) = f(jnp.zeros(basis.shape[1], z.dtype))
            J = None
        return r, J, aux

    # lax.map, not vmap: under vmap the solver's while loop would get a batched predicate
    # and select over every carry (the whole save buffer) at each step.
    return jax.lax.map(one, (Z, arrays["basis"], arrays["data"], arrays["systems"]))


@eqx.filter_jit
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
