"""Errors of the identification layer: bad input, told to the user in one line.

Both are :class:`paradyn_jax.errors.ParadynError` (a ``ValueError``), so the command lines
print them as one line and any other exception shows its traceback.
"""

from __future__ import annotations

from paradyn_jax.errors import ParadynError


class DropTestError(ParadynError):
    """A drop-test file (docs/droptest.md) or a :class:`fit.droptest.DropTest` that breaks the
    format. The message is one line: ``"<file>: <dataset or attribute>: <what is wrong>"``."""


class FitError(ParadynError):
    """Input the identification layer cannot use: a fit that cannot be set up (an unknown
    parameter or signal, a bad guess, sigma or option, no drop) or a synthetic drop that
    cannot be made (a bad argument of :func:`fit.synth.synthesize`). The message names the
    argument or option at fault."""
