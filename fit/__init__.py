"""paradyn-fit: parameter identification from drop tests, built on :mod:`paradyn_jax`.

- :mod:`fit.droptest`: the HDF5 drop-test format of ``docs/droptest.md`` (:class:`DropTest`,
  :func:`read_droptest`, :func:`write_droptest`).
- :mod:`fit.signals`: the signal names the format knows and :func:`model_signals`, the
  model-predicted signals of a trajectory (jax.numpy; jit- and grad-able).
- :mod:`fit.synth`: :func:`synthesize`, a synthetic drop test with noise and the truth recorded.
- :mod:`fit.identify`: :func:`identify`, the fit of shared physical parameters (and per-drop
  nuisance parameters) to one or more drops, with uncertainties.
- :mod:`fit.cli`: the ``paradyn-fit`` command line.

float64 is the caller's choice (``jax.config.update("jax_enable_x64", True)``); importing this
package never flips it.
"""

from .droptest import DropTest as DropTest
from .droptest import ExtraSignal as ExtraSignal
from .droptest import Signal as Signal
from .droptest import read_droptest as read_droptest
from .droptest import write_droptest as write_droptest
from .errors import DropTestError as DropTestError
from .identify import FitResult as FitResult
from .identify import identify as identify
from .signals import KNOWN_SIGNALS as KNOWN_SIGNALS
from .signals import model_signals as model_signals
from .signals import signal_residual as signal_residual
from .synth import synthesize as synthesize

__all__ = ["identify", "FitResult", "DropTest", "Signal", "ExtraSignal", "read_droptest", "write_droptest",
           "DropTestError", "KNOWN_SIGNALS", "model_signals", "signal_residual", "synthesize"]
