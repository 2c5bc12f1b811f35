"""Figures of a fit: measured against fitted signals and the residuals, one figure per drop.

matplotlib is imported here only, with the non-interactive Agg backend.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np

from .signals import KNOWN_SIGNALS, WRAPPED_SIGNALS

_DEG = 180.0 / math.pi
_UNITS = {"rad": "deg", "rad/s": "deg/s", "m": "m", "m/s": "m/s"}
#: (N, 3) signals in body axes (their columns are x, y, z; the others' are N, E, D).
_BODY_AXES = ("gyro", "accel")


def plot_paths(path: str, labels: Sequence[str]) -> list[str]:
    """The file of each drop's figure: ``path`` itself for one drop; with several,
    ``<stem>_<drop stem><ext>`` (``fit.png`` -> ``fit_drop1.png``, ``fit_drop2.png``...)."""
    if len(labels) == 1:
        return [os.fspath(path)]
    stem, ext = os.path.splitext(os.fspath(path))
    out, seen = [], set()
    for k, label in enumerate(labels):
        tag = os.path.splitext(os.path.basename(label))[0] or f"drop{k + 1}"
        tag = "".join(c if c.isalnum() or c in "-_." else "_" for c in tag)
        if tag in seen:
            tag = f"{tag}_{k + 1}"
        seen.add(tag)
        out.append(f"{stem}_{tag}{ext or '.png'}")
    return out


def _scale(name: str) -> tuple[float, str]:
    units = KNOWN_SIGNALS[name][1]
    if units.startswith("rad"):
        return _DEG, _UNITS[units]
    return 1.0, units


#: A signal whose fitted model never departs from its mean by more than this many sigma
#: carries only noise (a truth of ~0, e.g. roll and yaw of a planar drop): its NRMSE fit is
#: meaningless there, so the figure says "noise only" and compares the residual rms with
#: sigma instead.
NOISE_ONLY_SIGMA = 2.0
_COMPONENT_COLORS = ("C0", "C1", "C2")


def _columns(a: np.ndarray) -> np.ndarray:
    return a[:, None] if a.ndim == 1 else a


def noise_only(fitted: np.ndarray, sigma) -> bool:
    """Whether no column of the fitted signal ``fitted`` (N,) or (N, 3) departs from its own
    mean by more than :data:`NOISE_ONLY_SIGMA` times its ``sigma`` (a number or one per
    column, the signal's units): the signal carries nothing above its noise."""
    y = _columns(np.asarray(fitted, dtype=float))
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), (y.shape[1],))
    for c in range(y.shape[1]):
        col = y[np.isfinite(y[:, c]), c]
        if col.size == 0 or not np.isfinite(sig[c]) or sig[c] <= 0:
            return False
        if np.max(np.abs(col - col.mean())) > NOISE_ONLY_SIGMA * sig[c]:
            return False
    return True


def residual_sigmas(residual: np.ndarray, sigma) -> list[float]:
    """The rms of each column of ``residual`` in units of its ``sigma`` (1 for a fit down to
    the noise)."""
    d = _columns(np.asarray(residual, dtype=float))
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), (d.shape[1],))
    out = []
    for c in range(d.shape[1]):
        col = d[np.isfinite(d[:, c]), c]
        out.append(float(np.sqrt(np.mean(col**2)) / sig[c]) if col.size and sig[c] > 0
                   else float("nan"))
    return out


def signal_heading(name: str, fitted, sigma, fit_percent) -> str:
    """The heading of a signal's panel: the NRMSE fit, or "noise only" where the fitted
    signal stays within the noise (:func:`noise_only`), never a fit of a signal without
    content."""
    if noise_only(fitted, sigma):
        return f"{name}: noise only (model within {NOISE_ONLY_SIGMA:g} sigma of its mean)"
    if fit_percent is not None and math.isfinite(fit_percent):
        return f"{name}: fit {_no_minus_zero(f'{fit_percent:.1f}')} %"
    return name


def _no_minus_zero(text: str) -> str:
    try:
        return text.lstrip("-") if float(text) == 0.0 else text
    except ValueError:
        return text


def plot_drop(drop_fit, path: str, title: str | None = None) -> str:
    """One figure for a :class:`fit.result.DropFit`: per signal, the measured samples (dots)
    and the fitted model (line) on the left, the residual ``y - yhat`` on the right (the
    angles of :data:`fit.signals.WRAPPED_SIGNALS` wrapped), angles in degrees. A signal that
    carries only noise (:func:`noise_only`) is headed "noise only"; every residual heading
    gives the rms in the signal's units and in sigma. Laid out by matplotlib's constrained
    layout, the components' legend outside the axes. Written atomically to ``path`` (format
    from its extension, default PNG)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from paradyn_jax.io import atomic_path

    names = list(drop_fit.names)
    t = np.asarray(drop_fit.time)
    fig, axes = plt.subplots(len(names), 2, figsize=(12.5, 2.2 * len(names) + 0.9),
                             sharex=True, squeeze=False, layout="constrained",
                             gridspec_kw={"width_ratios": [3, 2]})
    sigmas = getattr(drop_fit, "sigma", {}) or {}
    for row, name in enumerate(names):
        k, units = _scale(name)
        y = np.asarray(drop_fit.measured[name]) * k
        yhat = np.asarray(drop_fit.predicted[name]) * k
        d = np.asarray(drop_fit.residuals[name]) * k
        sigma = np.asarray(sigmas.get(name, np.nan), dtype=float) * k
        ax, axr = axes[row]
        if y.ndim == 1:
            y, yhat, d = y[:, None], yhat[:, None], d[:, None]
            comps = [name]
        else:
            comps = list("xyz" if name in _BODY_AXES else "NED")
        if name in WRAPPED_SIGNALS:
            # Show the model on the measured branch of a wrapped angle.
            yhat = y - d
            yhat = np.where(np.isfinite(yhat), yhat, np.asarray(drop_fit.predicted[name]
                                                                ).reshape(yhat.shape) * k)
        for c in range(y.shape[1]):
            color = _COMPONENT_COLORS[c]
            ax.plot(t, y[:, c], ".", ms=1.5, color=color, alpha=0.5)
            ax.plot(t, yhat[:, c], "-", lw=1.0, color=color if y.shape[1] > 1 else "k")
            axr.plot(t, d[:, c], ".", ms=1.5, color=color)
        ax.set_ylabel(f"{name} [{units}]")
        ax.set_title(signal_heading(name, yhat, sigma, drop_fit.fit_percent.get(name)),
                     fontsize=9, loc="left")
        axr.axhline(0.0, color="k", lw=0.5)
        axr.set_ylabel(f"residual [{units}]")
        rms = drop_fit.rms.get(name)
        heading = (f"rms {rms * k:.3g} {units}" if rms is not None and math.isfinite(rms)
                   else "")
        ratios = residual_sigmas(d, sigma)
        if heading and all(math.isfinite(r) for r in ratios):
            heading += " = " + " ".join(f"{r:.2f}" for r in ratios) + " sigma"
        lag1 = (getattr(drop_fit, "whiteness", {}) or {}).get(name, {}).get("lag1")
        if lag1 is not None:
            vals = lag1 if isinstance(lag1, list) else [lag1]
            if all(v is not None and math.isfinite(v) for v in vals):
                heading += "; lag-1 autocorr " + " ".join(
                    _no_minus_zero(f"{v:.2f}") for v in vals)
        if heading:
            axr.set_title(heading, fontsize=8, loc="left")
        if y.shape[1] > 1:
            handles = [Line2D([], [], color=_COMPONENT_COLORS[c], marker=".", lw=1.0)
                       for c in range(y.shape[1])]
            ax.legend(handles, comps, fontsize=7, loc="center left",
                      bbox_to_anchor=(1.0, 0.5), frameon=False, handlelength=1.5)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle((title or drop_fit.label) + "\ndots: measured; line: fitted model",
                 fontsize=10)
    ext = os.path.splitext(os.fspath(path))[1].lstrip(".").lower() or "png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=ext, dpi=110)
    plt.close(fig)
    return os.fspath(path)


def plot_fit(result, path: str) -> list[str]:
    """Figures of every drop of a :class:`fit.result.FitResult` (see :func:`plot_paths`
    for the file names); returns the paths written."""
    labels = [d.label for d in result.drops]
    paths = plot_paths(path, labels)
    est = ", ".join(f"{n} = {result.values[n]:.4g} +- {result.std[n]:.2g}"
                    for n in result.names)
    for d, p in zip(result.drops, paths):
        plot_drop(d, p, title=f"{d.label}: {est}; reduced chi2 {result.reduced_chi2:.3g}")
    return paths
