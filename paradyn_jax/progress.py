"""One progress display for long work (sweeps, fits, the demo): tqdm when it is installed
(the ``progress`` extra), a plain line per update otherwise, nothing when disabled."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """A progress display over ``total`` units: :meth:`update` by a count, :meth:`note` a
    short text beside the bar (e.g. ``"chunk 3/8"``), :meth:`close` at the end (also as a
    context manager). ``enabled=False`` shows nothing."""

    def __init__(self, total: int, *, enabled: bool = True, unit: str = "case",
                 desc: str | None = None):
        self.total, self.unit, self.desc = int(total), unit, desc
        self.done, self.text = 0, ""
        self._t0 = time.perf_counter()
        self._bar = None
        self.enabled = bool(enabled)
        if self.enabled:
            try:
                from tqdm.auto import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self._bar = tqdm(total=self.total, unit=unit, desc=desc, smoothing=0.1,
                                 dynamic_ncols=True)

    def update(self, k: int = 1) -> None:
        self.done += int(k)
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(int(k))
            return
        el = time.perf_counter() - self._t0
        rate = self.done / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        label = f"{self.desc}: " if self.desc else ""
        note = f"  {self.text}" if self.text else ""
        print(f"{label}{self.done}/{self.total} {self.unit}s  {rate:.3g} {self.unit}s/s  "
              f"ETA {eta:.0f} s{note}", file=sys.stderr, flush=True)

    def note(self, text: str) -> None:
        """Show ``text`` beside the bar from the next refresh on."""
        self.text = str(text)
        if self._bar is not None:
            self._bar.set_postfix_str(self.text, refresh=False)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> "ProgressBar":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
