"""Figures of a fit: measured against fitted signals and the residuals, one figure per drop.

matplotlib is imported here only, with the non-interactive Agg backend.
"""

from __future__ import annotations

import math
import os
from typing import Sequence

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


def plot_drop(drop_fit, path: str, title: str | None = None) -> str:
    """One figure for a :class:`fit.result.DropFit`: per signal, the measured samples and
    the fitted model (left) and the residual ``y - yhat`` (right; the angles of
    :data:`fit.signals.WRAPPED_SIGNALS` wrapped), angles in degrees. Written atomically to
    ``path`` (format from its extension, default PNG)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from paradyn_jax.io import atomic_path

    names = list(drop_fit.names)
    t = np.asarray(drop_fit.time)
    fig, axes = plt.subplots(len(names), 2, figsize=(12, 2.1 * len(names) + 0.8),
                             sharex=True, squeeze=False,
                             gridspec_kw={"width_ratios": [3, 2]})
    colors = ("C0", "C1", "C2")
    for row, name in enumerate(names):
        k, units = _scale(name)
        y = np.asarray(drop_fit.measured[name]) * k
        yhat = np.asarray(drop_fit.predicted[name]) * k
        d = np.asarray(drop_fit.residuals[name]) * k
        ax, axr = axes[row]
        if y.ndim == 1:
            y, yhat, d = y[:, None], yhat[:, None], d[:, None]
            comps = [name]
        else:
            comps = [f"{name}[{c}]" for c in ("xyz" if name in _BODY_AXES else "NED")]
        if name in WRAPPED_SIGNALS:
            # Show the model on the measured branch of a wrapped angle.
            yhat = y - d
            yhat = np.where(np.isfinite(yhat), yhat, np.asarray(drop_fit.predicted[name]
                                                                ).reshape(yhat.shape) * k)
        for c in range(y.shape[1]):
            ax.plot(t, y[:, c], ".", ms=1.5, color=colors[c], alpha=0.5,
                    label=f"{comps[c]} measured")
            ax.plot(t, yhat[:, c], "-", lw=1.0, color=colors[c] if y.shape[1] > 1 else "k",
                    label=f"{comps[c]} fitted")
            axr.plot(t, d[:, c], ".", ms=1.5, color=colors[c])
        pct = drop_fit.fit_percent.get(name)
        rms = drop_fit.rms.get(name)
        ax.set_ylabel(f"{name} [{units}]")
        ax.set_title(f"{name}: fit {pct:.1f} %" if pct is not None and math.isfinite(pct)
                     else name, fontsize=9, loc="left")
        axr.axhline(0.0, color="k", lw=0.5)
        axr.set_ylabel(f"residual [{units}]")
        heading = (f"rms {rms * k:.3g} {units}" if rms is not None and math.isfinite(rms)
                   else "")
        lag1 = (getattr(drop_fit, "whiteness", {}) or {}).get(name, {}).get("lag1")
        if lag1 is not None:
            vals = lag1 if isinstance(lag1, list) else [lag1]
            if all(v is not None and math.isfinite(v) for v in vals):
                heading += ", lag-1 autocorr " + " ".join(f"{v:.2f}" for v in vals)
        if heading:
            axr.set_title(heading, fontsize=9, loc="left")
        if y.shape[1] > 1:
            ax.legend(fontsize=7, ncol=3, loc="best")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(title or drop_fit.label, fontsize=10)
    fig.tight_layout()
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
