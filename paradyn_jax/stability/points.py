"""The trim at one point of a branch: the residual, its derivatives and the linearisation
as one compiled program for every name and value, and Newton on it (docs/stability-maps.md).

:func:`point` addresses the continued value by its index in the flattened system
(:func:`value_index`), so a new name or a new value is not a new compilation; the loops that
call it (:func:`newton_trim` here, the arclength steps of :mod:`.continuation`, the Hopf and
fold corrections) run on the host with NumPy.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from ..aero import system_aero_pieces
from ..compiled import filter_jit
from ..eom import prepare_system
from ..errors import ParadynError
from ..system import System, replace, scalar_names, value
from .equilibrium import _default_tol, planar_state
from .linearisation import LATERAL, LONGITUDINAL, reduced_vector_field

PLANES = ("longitudinal", "lateral")
_BLOCKS = {"longitudinal": LONGITUDINAL, "lateral": LATERAL}
#: Rows of the trim residual ``(u_dot, w_dot, q_dot)`` and columns ``(u, w, theta)`` of ``A``.
_F_ROWS, _X_COLS = np.array([0, 2, 4]), np.array([0, 2, 7])


def check_name(system: System, name: str) -> str:
    """``name`` if it is a scalar value of ``system`` (:func:`paradyn_jax.system.scalar_names`),
    else a :class:`paradyn_jax.errors.ParadynError` that lists the known names."""
    known = scalar_names(system)
    if name not in known:
        raise ParadynError(f"parameter {name!r}: not a scalar system value; "
                           f"known: {', '.join(known)}")
    return name


def with_value(system: System, name: str, p) -> System:
    """``system`` with the value ``name`` set to ``p`` (differentiable in ``p``)."""
    return replace(system, **{name: p})


#: :func:`value_index` by system structure (tree, leaf shapes and dtypes) and name.
_VALUE_INDEX: dict = {}


def value_index(system: System, name: str) -> int:
    """The position of the value ``name`` in ``ravel_pytree(system)`` (every scalar name is
    one entry of the flattened leaves). Cached by the system's structure (it does not
    depend on the values), so the host loops that call the point and flow programs do not
    flatten the system twice per call."""
    leaves, tree = jax.tree_util.tree_flatten(system)
    key = (tree, tuple((np.shape(x), str(getattr(x, "dtype", type(x)))) for x in leaves), name)
    if key in _VALUE_INDEX:
        return _VALUE_INDEX[key]
    check_name(system, name)
    flat, _ = ravel_pytree(system)
    moved, _ = ravel_pytree(with_value(system, name, value(system, name) + 1.0))
    idx = np.flatnonzero(np.asarray(moved != flat))
    if len(idx) != 1:  # pragma: no cover - every scalar name is one leaf entry
        raise ParadynError(f"parameter {name!r}: not one entry of the system")
    _VALUE_INDEX[key] = int(idx[0])
    return int(idx[0])


# ------------------------------------------------------------------ point program ----
class PointData(NamedTuple):
    """The model at a planar state ``x = (u, w, theta)`` with ``omega = 0`` and two values
    ``p`` (NumPy arrays; the state names of :data:`paradyn_jax.stability.STATE_NAMES`).

    Attributes:
        f: (9,) nine-state derivative (its rows 0, 2, 4 are the trim residual ``F``).
        A: (9, 9) ``df/dx9`` (:func:`paradyn_jax.stability.linearize`).
        dA_dx: (9, 9, 3) derivative of ``A`` in ``(u, w, theta)``.
        dA_dp: (9, 9, 2) derivative of ``A`` in the two values (``x`` fixed).
        df_dp: (9, 2) derivative of ``f`` in the two values.
    """

    f: np.ndarray
    A: np.ndarray
    dA_dx: np.ndarray
    dA_dp: np.ndarray
    df_dp: np.ndarray

    @property
    def F(self) -> np.ndarray:
        """(3,) trim residual ``(u_dot, w_dot, q_dot)``, m/s^2, m/s^2, rad/s^2."""
        return self.f[_F_ROWS]

    @property
    def Fx(self) -> np.ndarray:
        """(3, 3) ``dF / d(u, w, theta)`` (rows of ``A``; ``e_y`` is ``d theta`` in the plane)."""
        return self.A[np.ix_(_F_ROWS, _X_COLS)]

    def Fp(self, j: int = 0) -> np.ndarray:
        """(3,) ``dF / dp_j``."""
        return self.df_dp[_F_ROWS, j]

    def dA_total(self, j: int = 0) -> np.ndarray:
        """(9, 9) ``dA/dp_j`` along the branch of trims (``dx/dp = -Fx^-1 Fp``)."""
        dx = -np.linalg.solve(self.Fx, self.Fp(j))
        return self.dA_dp[..., j] + self.dA_dx @ dx


@filter_jit
def _point(x3, pv, idx, system):
    flat, unravel = ravel_pytree(system)
    # No scalar name addresses the coefficient tables: their interpolant is built once,
    # outside the derivatives (a smaller program to compile).
    aero = system_aero_pieces(system)

    def field(x3, pv):
        s = prepare_system(unravel(flat.at[idx].set(pv.astype(flat.dtype))), aero)
        y = planar_state(x3[0], x3[1], x3[2])
        x9 = jnp.concatenate([y[:6], jnp.zeros((3,), y.dtype)])

        def f(x9):
            return reduced_vector_field(x9, y[6:10], s)

        out = (f(x9), jax.jacfwd(f)(x9))
        return out, out

    # One forward pass over (x3, pv) gives the field, A and all their first derivatives
    # (the field is traced once, not three times: a smaller program).
    ((_df_dx, df_dp), (dA_dx, dA_dp)), (f, A) = jax.jacfwd(
        field, argnums=(0, 1), has_aux=True)(x3, pv)
    return f, A, dA_dx, dA_dp, df_dp


def point(system: System, x, names: tuple[str, ...], values) -> PointData:
    """The :class:`PointData` at ``x = (u, w, theta)`` with the values ``names`` (one or two)
    set to ``values``. One compiled program per system structure."""
    names, values = tuple(names), [float(v) for v in values]
    if len(names) == 1:
        names, values = names * 2, values * 2
    idx = jnp.asarray([value_index(system, n) for n in names])
    dtype = jnp.result_type(system.D0, float)
    out = _point(jnp.asarray(x, dtype), jnp.asarray(values, dtype), idx, system)
    f, A, dA_dx, dA_dp, df_dp = (np.asarray(a, dtype=float) for a in out)
    if names[0] == names[1]:  # one value set twice: its derivative is the sum
        dA_dp = np.stack([dA_dp.sum(-1)] * 2, -1)
        df_dp = np.stack([df_dp.sum(-1)] * 2, -1)
    return PointData(f, A, dA_dx, dA_dp, df_dp)


def newton_trim(system: System, x0, name: str, p: float, *, tol: float | None = None,
                max_iter: int = 40) -> tuple[np.ndarray, PointData, bool]:
    """The planar trim ``(u, w, theta)`` at ``name = p`` by damped Newton from ``x0`` (host
    loop of :func:`point`); returns ``(x, point data there, converged)``."""
    tol = _default_tol(jnp.result_type(system.D0, float)) if tol is None else tol
    x = np.asarray(x0, dtype=float)
    d = point(system, x, (name,), (p,))
    for _ in range(max_iter):
        if np.max(np.abs(d.F)) <= tol or not np.all(np.isfinite(x)):
            break
        dx = -np.linalg.solve(d.Fx, d.F)
        speed = np.hypot(x[0], x[1])
        limit = max(max(abs(dx[0]), abs(dx[1])) / (0.25 * speed), abs(dx[2]) / 0.1)
        x = x + dx / max(1.0, limit)
        d = point(system, x, (name,), (p,))
    return x, d, bool(np.max(np.abs(d.F)) <= 10 * tol)
