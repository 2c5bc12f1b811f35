"""paradyn-fit: parameter identification from drop tests, built on :mod:`paradyn_jax`.

Data:

- :mod:`fit.droptest`: the HDF5 drop-test format of ``docs/droptest.md`` (:class:`DropTest`,
  :func:`read_droptest`, :func:`write_droptest`).
- :mod:`fit.signals`: the signal names the format knows, :func:`model_signals` (the
  model-predicted signals of a trajectory; jit- and grad-able) and :func:`signal_residual`
  (the one rule for a measured-minus-predicted difference, angles wrapped).
- :mod:`fit.synth`: :func:`synthesize`, a synthetic drop test with noise and the truth recorded.
- :mod:`fit.logger`: :func:`import_logger`, a drop test from a flight logger's CSV files
  (:class:`LoggerMapping`, docs/logger-import.md).

The fit (:func:`identify`), by concept:

- :mod:`fit.options`: :class:`FitOptions`, every setting of a fit in one immutable object.
- :mod:`fit.parameters`: the shared parameters' internal coordinates and the per-drop
  nuisance layout.
- :mod:`fit.prepare`: one drop made ready (weights, start estimate, free nuisance).
- :mod:`fit.problem`: the problem and its data layout; :mod:`fit.residuals`: the
  jit-compiled residuals and Jacobians.
- :mod:`fit.optimizers`: L-BFGS (optax) and Levenberg-Marquardt; :mod:`fit.progress`.
- :mod:`fit.statistics`: covariance, identifiability, per-drop fits.
- :mod:`fit.result`: :class:`FitResult` and :class:`DropFit`, their JSON and summary.
- :mod:`fit.identify`: the procedure (scan, multi-start, horizon continuation).
- :mod:`fit.kalman` and :mod:`fit.filter_error`: for drops in turbulence, an extended Kalman
  filter and the filter-error method on it (``FitOptions(process_noise=True)``:
  :class:`FilterErrorOptions`, :class:`FilterErrorResult`).
- :mod:`fit.plots`, :mod:`fit.cli` and :mod:`fit.fit_command`: figures and ``paradyn-fit``.

float64 is the caller's choice (``jax.config.update("jax_enable_x64", True)``); importing this
package never flips it.
"""

from .droptest import DropTest as DropTest
from .droptest import ExtraSignal as ExtraSignal
from .droptest import Signal as Signal
from .droptest import read_droptest as read_droptest
from .droptest import write_droptest as write_droptest
from .errors import DropTestError as DropTestError
from .errors import FitError as FitError
from .filter_error import FilterErrorOptions as FilterErrorOptions
from .filter_error import FilterErrorResult as FilterErrorResult
from .identify import identify as identify
from .options import FitOptions as FitOptions
from .result import DropFit as DropFit
from .result import FitResult as FitResult
from .signals import DEFAULT_SIGMA as DEFAULT_SIGMA
from .signals import KNOWN_SIGNALS as KNOWN_SIGNALS
from .signals import WRAPPED_SIGNALS as WRAPPED_SIGNALS
from .signals import model_signals as model_signals
from .signals import signal_residual as signal_residual
from .synth import synthesize as synthesize
from .logger import LoggerImportError as LoggerImportError
from .logger import LoggerMapping as LoggerMapping
from .logger import import_logger as import_logger

__all__ = ["identify", "FitOptions", "FitResult", "DropFit", "FitError", "DropTest", "Signal",
           "ExtraSignal", "read_droptest", "write_droptest", "DropTestError", "KNOWN_SIGNALS",
           "WRAPPED_SIGNALS", "DEFAULT_SIGMA", "model_signals", "signal_residual",
           "synthesize", "FilterErrorOptions", "FilterErrorResult"]
__all__ += ["import_logger", "LoggerMapping", "LoggerImportError"]
