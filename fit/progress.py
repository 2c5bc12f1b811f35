"""What a fit reports while it runs: a :class:`paradyn_jax.progress.ProgressBar` per stage,
or every iteration handed to the caller's function."""

from __future__ import annotations

from typing import Callable


class FitProgress:
    """The progress of :func:`fit.identify`: ``progress=True`` shows a bar per stage (the scan,
    each horizon) on stderr; a callable receives, at every iteration, ``{"stage", "method",
    "iteration", "chi2_per_n", "params"}``; ``False`` shows nothing."""

    def __init__(self, progress: bool | Callable[[dict], None]):
        self.fn = progress if callable(progress) else None
        self.enabled = bool(progress)
        self.bar = None

    def start(self, label: str, total: int) -> None:
        """A new stage ``label`` of at most ``total`` iterations."""
        from paradyn_jax.progress import ProgressBar
        self.close()
        if self.enabled and self.fn is None:
            self.bar = ProgressBar(total, unit="iteration", desc=label)

    def update(self, info: dict) -> None:
        """One iteration (the keys of the class docstring)."""
        if self.fn is not None:
            self.fn(info)
        elif self.bar is not None:
            params = " ".join(f"{k}={v:.5g}" for k, v in info["params"].items())
            self.bar.note(f"chi2/n={info['chi2_per_n']:.4g} {params}")
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
