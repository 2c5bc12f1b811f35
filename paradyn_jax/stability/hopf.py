"""Hopf points of steady descents, located exactly and differentiably (docs/stability-maps.md).

Along a branch of :func:`.continuation.continue_equilibria` a complex pair of the
longitudinal or the lateral block crosses the imaginary axis between two points where the
sign of its real part differs. The crossing is then the root of the defining condition

    h(p) = Re lambda(p) = 0,

where ``lambda(p)`` is that eigenvalue of the block at the trim ``x*(p)`` (``F(x*, p) = 0``,
solved by Newton from the neighbouring branch point). ``h`` is differentiated exactly: the
trim by the implicit function theorem (:func:`.continuation.trim_from`), the Jacobian by
``jax.jacfwd`` and the eigenvalue by ``d lambda = (V^-1 dA V)_ii``
(:func:`paradyn_jax.stability.eigvals`); Newton on ``h`` converges quadratically to
``|Re lambda| < 1e-12``. The same derivatives give the transversality
``d Re lambda / d p`` (non-zero at a genuine Hopf point) and, by the implicit function
theorem, the motion of the Hopf point with any other value ``q``:
``dp*/dq = -(d Re lambda / d q) / (d Re lambda / d p)`` (:func:`hopf_gradient`).
"""

from __future__ import annotations

import numpy as np

from ..errors import ParadynError
from ..system import System, value
from .continuation import continue_equilibria
from .points import _BLOCKS, check_name, newton_trim, point, with_value
from .modal import modes


def _block_eig(d, plane: str, lam_guess: complex, names_index: int = 0):
    """The eigenvalue of the ``plane`` block nearest ``lam_guess`` and its exact derivative
    along the branch of trims in value ``names_index`` of the point data ``d``
    (``d lambda_i = (V^-1 dA V)_ii``, left eigenvectors the rows of ``V^-1``)."""
    idx = np.array(_BLOCKS[plane])
    B = d.A[np.ix_(idx, idx)]
    w, V = np.linalg.eig(B)
    i = int(np.argmin(np.abs(w - lam_guess)))
    dB = d.dA_total(names_index)[np.ix_(idx, idx)]
    dlam = np.linalg.solve(V, dB @ V)[i, i]
    return w[i], dlam


def refine_hopf(system: System, name: str, p0: float, x0, plane: str, lam_guess: complex,
                *, tol: float = 1e-12, max_iter: int = 20) -> dict | None:
    """Newton on ``Re lambda(p) = 0`` from ``p0`` (each trim by Newton from the last); the
    Hopf point as a dict (see :func:`hopf_points`), or None if Newton does not converge or
    the eigenvalue is real there (a fold, not a Hopf point)."""
    p, x, lam_g = float(p0), np.asarray(x0, dtype=float), complex(lam_guess)
    for _ in range(max_iter):
        x, d, ok = newton_trim(system, x, name, p)
        if not ok:
            return None
        lam, dlam = _block_eig(d, plane, lam_g)
        lam_g = complex(lam.real, abs(lam.imag))
        if abs(lam.real) < tol:
            break
        if not np.isfinite(dlam.real) or dlam.real == 0:
            return None
        p -= lam.real / dlam.real
    else:
        return None
    omega = abs(lam.imag)
    if omega < 1e-8:
        return None
    s = with_value(system, name, p)
    from .equilibria import _trim_of, planar_state_np
    table = modes(s, _trim_of(x, 0.0, 0, 1.0), d.A)
    mode = min((m for m in table if m["plane"] == plane and m["kind"] == "oscillatory"),
               key=lambda m: abs(complex(*m["eigenvalue"]) - complex(0.0, omega)))
    return {
        "value": float(p), "name": name, "omega_rad_s": float(omega),
        "period_s": float(2 * np.pi / omega),
        "mode": mode["name"], "plane": plane, "eigenvalue": [float(lam.real), omega],
        "crossing_speed": float(dlam.real),
        "unstable_side": "above" if dlam.real > 0 else "below",
        "trim": {"x": x, "alpha_deg": float(np.degrees(np.arctan2(abs(x[0]), x[1]))),
                 "theta_deg": float(np.degrees(x[2])) + 0.0,
                 "state": planar_state_np(x)},
        "modes": table,
    }


def hopf_candidates(branch: dict) -> list[dict]:
    """Pairs of neighbouring branch points between which a complex pair of one block changes
    the sign of its real part: ``{"index", "plane", "lam", "p"}`` (a linear guess)."""
    out = []
    P, X = branch["values"], branch["x"]
    for plane, E in branch["eigenvalues"].items():
        for i in range(len(P) - 1):
            a, b = E[i], E[i + 1]
            scale = 1.0 + np.max(np.abs(a))
            for lam in a[a.imag > 1e-7 * scale]:
                nxt = b[np.argmin(np.abs(b - lam))]
                if abs(nxt.imag) <= 1e-7 * scale:
                    continue
                if np.sign(lam.real) != np.sign(nxt.real) and lam.real != 0:
                    f = lam.real / (lam.real - nxt.real)
                    out.append({"index": i, "plane": plane, "p": P[i] + f * (P[i + 1] - P[i]),
                                "x": X[i] + f * (X[i + 1] - X[i]),
                                "lam": complex(0.0, lam.imag + f * (nxt.imag - lam.imag))})
    return out


def hopf_points(system: System, name: str, lo: float, hi: float, *, branch: dict | None = None,
                **continuation) -> list[dict]:
    """The Hopf points of the steady descent of ``system`` as ``name`` goes over
    ``[lo, hi]``: continuation (:func:`.continuation.continue_equilibria`, keywords passed
    on), detection by the sign of each complex pair's real part, and Newton on
    ``Re lambda = 0``.

    Args:
        system: the :class:`paradyn_jax.System`.
        name: a scalar :func:`paradyn_jax.replace` name.
        lo, hi: the range of the value.
        branch: a branch already computed over the range (skips the continuation).
        **continuation: ``alpha_guess_deg``, ``x0``, ``ds``... of the continuation.

    Returns:
        A list ordered by value, one dict per Hopf point: ``value`` (of ``name`` at the
        point), ``omega_rad_s`` (the crossing pair's imaginary part, rad/s), ``period_s``
        (``2 pi / omega``), ``mode`` (the mode's name in :func:`paradyn_jax.stability.modes`,
        e.g. ``"pendulum"``), ``plane`` (``longitudinal`` or ``lateral``), ``eigenvalue``
        ``[re, im]`` (re ~ 1e-13), ``crossing_speed`` (``d Re lambda / d p``, 1/s per unit of
        the value), ``unstable_side`` (``"above"`` or ``"below"`` the value), ``trim``
        (``x``, ``alpha_deg``, ``theta_deg``, ``state``) and ``modes`` (all modes there).
    """
    check_name(system, name)
    if branch is None:
        branch = continue_equilibria(system, name, lo, hi, **continuation)
    out = []
    for c in hopf_candidates(branch):
        h = refine_hopf(system, name, c["p"], c["x"], c["plane"], c["lam"])
        if h is None or not (min(lo, hi) - 1e-9 <= h["value"] <= max(lo, hi) + 1e-9):
            continue
        if any(abs(h["value"] - o["value"]) < 1e-9 and h["plane"] == o["plane"] for o in out):
            continue
        out.append(h)
    return sorted(out, key=lambda h: h["value"])


def hopf_gradient(system: System, hopf: dict, other: str) -> dict:
    """The derivative of a Hopf point with respect to another value ``other``, by the
    implicit function theorem on ``Re lambda(p, q) = 0`` (exact derivatives, trims moving
    with both values): ``dp/dq = -(d Re lambda / d q) / (d Re lambda / d p)`` and
    ``d omega / d q = d Im lambda / d q + d Im lambda / d p * dp/dq``.

    Args:
        system: the system the Hopf point was found on.
        hopf: one dict of :func:`hopf_points`.
        other: a scalar :func:`paradyn_jax.replace` name other than the Hopf point's own.

    Returns:
        ``{"dvalue": dp/dq, "domega": d omega/dq}`` (units of the value and rad/s, per
        unit of ``other``).
    """
    name = hopf["name"]
    if other == name:
        raise ParadynError(f"hopf_gradient: {other!r} is the continuation value itself")
    check_name(system, other)
    s = with_value(system, name, hopf["value"])
    d = point(s, hopf["trim"]["x"], (name, other), (hopf["value"], float(value(s, other))))
    lam0 = complex(*hopf["eigenvalue"])
    _, dp_ = _block_eig(d, hopf["plane"], lam0, 0)
    _, dq_ = _block_eig(d, hopf["plane"], lam0, 1)
    dp = -dq_.real / dp_.real
    return {"dvalue": float(dp), "domega": float(dq_.imag + dp_.imag * dp)}
