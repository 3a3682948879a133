"""Typed errors of :mod:`pipeline`. Each names the input and what was wrong with it.

All derive from ``ValueError`` so callers that only know the standard library still catch them.
"""

from __future__ import annotations


class PipelineError(ValueError):
    """Base class of every input error raised by :mod:`pipeline`."""


class InputError(PipelineError):
    """An argument has the wrong shape, is not finite, or is out of its documented range."""


class OutOfOrderError(PipelineError):
    """A measurement is older than the state it would update (raised only in strict mode)."""
