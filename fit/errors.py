"""Errors of the drop-test tools."""

from __future__ import annotations

from paradyn_jax.errors import ParadynError


class DropTestError(ParadynError):
    """A drop-test file (docs/droptest.md) or a :class:`fit.droptest.DropTest` that breaks the
    format. The message is one line: ``"<file>: <dataset or attribute>: <what is wrong>"``."""
