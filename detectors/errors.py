"""Typed errors of :mod:`detectors`. Every one names the input and what was wrong with it.

All derive from ``ValueError`` so the CLI turns them into one line.
"""

from __future__ import annotations


class DetectorError(ValueError):
    """Base class of every input error raised by :mod:`detectors`."""


class ImageError(DetectorError):
    """An image has the wrong shape, dtype or size."""


class BoxError(DetectorError):
    """A bounding box or label array is malformed (shape, order of corners, class index)."""


class DatasetError(DetectorError):
    """A dataset folder or its labels file is missing or malformed."""


class WeightsError(DetectorError):
    """A weights or checkpoint file is missing, unreadable or does not fit the model."""


class ModelConfigError(DetectorError):
    """A model or training setting is out of range."""
