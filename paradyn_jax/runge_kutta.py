"""One step of an explicit Runge-Kutta method written out stage by stage.

Used where the solver step sits inside a batched loop of this package (the lanes of
:mod:`paradyn_jax.sweep`): the stages written out let XLA fuse each stage with its
vector-field call (a loop over stages ran ~50 % slower), and the arithmetic is that of
diffrax's own step with the same Butcher tableau.
"""

from __future__ import annotations

from typing import Callable

import diffrax
import numpy as np
from jax import Array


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
