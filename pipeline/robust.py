"""Heavy-tailed measurement noise: the Student-t weight of a measurement's covariance.

A detector's box is sometimes only a part of the body it boxes (a close target seen edge-on,
its thin arms lost against a tree line): the range from that box is long by tens of per cent,
for a few frames, far outside the Gaussian its σ describes. A Student-t noise of ν degrees of
freedom is a Gaussian whose covariance ``R/w`` has a Gamma-distributed weight ``w``; given the
measurement's squared Mahalanobis distance ``d²`` (m dims) against its predicted density, the
weight's expectation is ``(ν + m) / (ν + d²)`` (Lange, Little & Taylor, "Robust statistical
modeling using the t distribution", JASA 1989; one step of the variational update of Piché,
Särkkä & Hartikainen, "Recursive outlier-robust filtering and smoothing for nonlinear systems
using the multivariate Student-t distribution", MLSP 2012). The update then takes the
measurement with ``R / w``. Here the weight is capped at 1: a measurement that fits well is
never taken as better than its declared σ, so with no outliers the filter is the Kalman filter.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError


def check_dof(dof, name: str) -> None:
    """Raise :class:`InputError` unless ``dof`` is None or a finite number > 0."""
    if dof is not None and not (isinstance(dof, (int, float)) and not isinstance(dof, bool)
                                and np.isfinite(dof) and dof > 0):
        raise InputError(f"{name}: None or a finite number of degrees of freedom > 0, "
                         f"got {dof!r}")


def student_t_weight(d2: np.ndarray, dof: float, dims: int) -> np.ndarray:
    """The weights ``min(1, (ν + m) / (ν + d²))`` (N,) of measurements of ``dims`` = m
    components whose squared Mahalanobis distances against their predicted densities are
    ``d2`` (N,); a measurement's covariance is divided by its weight."""
    d2 = np.asarray(d2, float)
    return np.minimum(1.0, (dof + dims) / (dof + np.maximum(d2, 0.0)))
