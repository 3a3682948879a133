"""The generalised optimal sub-pattern assignment (GOSPA) metric between two finite point sets.

Rahmathullah, García-Fernández & Svensson, "Generalized optimal sub-pattern assignment metric",
FUSION 2017, Definition 1: for sets X (m points) and Y (n points), m ≤ n (else swap), cut-off
``c`` > 0, order ``p`` ≥ 1 and 0 < ``alpha`` ≤ 2,

    d(X, Y) = ( min over injections π: X → Y  Σ_i d_c(x_i, y_π(i))^p + c^p / α · (n − m) )^(1/p)

with d_c = min(d, c) and d the Euclidean distance. The minimum is a rectangular linear
assignment (:func:`scipy.optimize.linear_sum_assignment`) on the cost d_c^p. With α = 2 (the
setting used here) the metric splits (their Proposition 1) into a localisation part over the
pairs closer than c, and c^p/2 per missed (truth left unassigned) and per false (estimate left
unassigned) point: pairs at d ≥ c count as one miss plus one false, which costs the same c^p.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from testbed.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Gospa:
    """GOSPA ``distance`` (m) and, for α = 2, its parts: ``localisation`` (Σ d^p over the
    pairs closer than c, m^p), ``missed`` and ``false`` point counts."""

    distance: float
    localisation: float
    missed: int
    false: int


def _check(c: float, p: float, alpha: float) -> None:
    if not (math.isfinite(c) and c > 0):
        raise ConfigError(f"GOSPA: cut-off c must be > 0 m, got {c}")
    if not (math.isfinite(p) and p >= 1):
        raise ConfigError(f"GOSPA: order p must be >= 1, got {p}")
    if not 0 < alpha <= 2:
        raise ConfigError(f"GOSPA: alpha must be in (0, 2], got {alpha}")


def _points(a, name: str) -> np.ndarray:
    x = np.asarray(a, float)
    if x.size == 0:
        return np.zeros((0, 3))
    if x.ndim != 2 or not np.all(np.isfinite(x)):
        raise ConfigError(f"GOSPA: {name} must be a finite (k, d) array, got shape {x.shape}")
    return x


def gospa(truth, estimates, c: float = 5.0, p: float = 2.0, alpha: float = 2.0) -> Gospa:
    """GOSPA between ``truth`` (m, d) and ``estimates`` (n, d) points (m), module docstring."""
    _check(c, p, alpha)
    x, y = _points(truth, "truth"), _points(estimates, "estimates")
    m, n = len(x), len(y)
    if m and n and x.shape[1] != y.shape[1]:
        raise ConfigError(f"GOSPA: truth has {x.shape[1]} coordinates, estimates {y.shape[1]}")
    if m == 0 or n == 0:
        total = c**p / alpha * (m + n)
        return Gospa(total ** (1 / p), 0.0, m, n)
    d = np.linalg.norm(x[:, None, :] - y[None, :, :], axis=2)
    cost = np.minimum(d, c) ** p
    rows, cols = linear_sum_assignment(cost)
    total = float(cost[rows, cols].sum()) + c**p / alpha * abs(n - m)
    close = d[rows, cols] < c
    loc = float((d[rows, cols][close] ** p).sum())
    assigned = int(close.sum())
    return Gospa(total ** (1 / p), loc, m - assigned, n - assigned)
