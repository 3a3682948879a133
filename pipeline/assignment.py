r"""Bipartite matching of VD P-IDs (rows) to AD P-IDs (columns), and the paper's objective.

Every matcher has the signature ``match(cost, gate=None) -> Matching``: ``cost`` is a
(K_v, K_a) array of matching costs ``c(i, j) = 1 / s(i, j)`` (dimensionless, ``np.inf`` = the pair
is impossible), ``gate`` an optional cost above which a pair is left unmatched rather than forced.
The result holds the matched ``rows`` and ``cols`` (int arrays of equal length ≤ min(K_v, K_a)),
sorted by row. Baselines here: :func:`hungarian` (exact minimum of f1, scipy's
``linear_sum_assignment``), :func:`greedy` (globally nearest pair first) and :func:`bottleneck`
(minimum of the largest cost, ties broken by the minimum sum).
BIM is :func:`pipeline.bim.bim_match`.

Objective (paper §II-B): with N = min(K_v, K_a) and a the assignment,
``f1 = (1/N) Σ a(i,j) c(i,j)`` and ``f2 = (1/N) sqrt(Σ (a(i,j) c(i,j) − f1)²)``.
As printed the f2 sum runs over all K_v·K_a entries, so each unmatched entry adds f1²;
we take it over the matched pairs (the "individual costs" it is meant to equalise)
unless ``literal=True``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from ._checks import as_float_array
from .errors import InputError


@dataclasses.dataclass(frozen=True)
class Matching:
    """Matched pairs: ``rows[k]`` (VD index) with ``cols[k]`` (AD index); int arrays."""

    rows: np.ndarray
    cols: np.ndarray

    def pairs(self) -> list[tuple[int, int]]:
        return [(int(i), int(j)) for i, j in zip(self.rows, self.cols, strict=True)]

    def __len__(self) -> int:
        return len(self.rows)


def check_cost(cost, gate: float | None = None) -> tuple[np.ndarray, float]:
    """Validate a cost matrix (2-D, no NaN, entries ≥ 0, +inf allowed); return (cost, gate)."""
    c = as_float_array("cost", cost, ndim=2, allow_inf=True)
    if (c == -np.inf).any():
        raise InputError("cost: contains -inf")
    if (c < 0).any():
        raise InputError(f"cost: must be >= 0, got min {c.min()!r}")
    g = np.inf if gate is None else float(gate)
    if np.isnan(g) or g <= 0:
        raise InputError(f"gate: must be > 0 or None, got {gate!r}")
    return c, g


def allowed(c: np.ndarray, gate: float) -> np.ndarray:
    """Boolean mask of pairs that may be matched: finite and ``<= gate``."""
    return np.isfinite(c) & (c <= gate)


def substitute(c: np.ndarray, gate: float) -> np.ndarray:
    """Finite copy of ``c`` where every disallowed pair costs the same value ``F``.

    ``F`` is the gate where one is given (leaving a row unmatched costs as much as a pair at the
    gate), otherwise larger than any sum of allowed costs, so a matcher prefers every allowed
    pair; pairs at ``F`` are dropped from the result by :func:`finish`.
    """
    ok = allowed(c, gate)
    if np.isfinite(gate):
        F = gate * (1 + 1e-9) + 1e-12
    else:
        finite = c[ok]
        hi = float(finite.max()) if finite.size else 1.0
        F = hi * (min(c.shape) + 1) + 1.0
    return np.where(ok, c, F)


def finish(c: np.ndarray, gate: float, rows, cols) -> Matching:
    """Drop disallowed pairs, sort by row, return a :class:`Matching`."""
    rows, cols = np.asarray(rows, dtype=np.intp), np.asarray(cols, dtype=np.intp)
    keep = allowed(c, gate)[rows, cols] if rows.size else np.zeros(0, bool)
    rows, cols = rows[keep], cols[keep]
    order = np.argsort(rows, kind="stable")
    return Matching(rows[order], cols[order])


def _empty() -> Matching:
    return Matching(np.zeros(0, np.intp), np.zeros(0, np.intp))


def hungarian(cost, gate: float | None = None) -> Matching:
    """Minimum-sum assignment (scipy ``linear_sum_assignment``), disallowed pairs left out."""
    c, g = check_cost(cost, gate)
    if 0 in c.shape:
        return _empty()
    rows, cols = linear_sum_assignment(substitute(c, g))
    return finish(c, g, rows, cols)


def greedy(cost, gate: float | None = None) -> Matching:
    """Greedy nearest neighbour: repeatedly take the cheapest pair whose row and column are free."""
    c, g = check_cost(cost, gate)
    if 0 in c.shape:
        return _empty()
    ok = allowed(c, g)
    flat = np.flatnonzero(ok)
    order = flat[np.argsort(c.ravel()[flat], kind="stable")]
    rows_used = np.zeros(c.shape[0], bool)
    cols_used = np.zeros(c.shape[1], bool)
    rr, cc = [], []
    for k in order:
        i, j = divmod(int(k), c.shape[1])
        if not rows_used[i] and not cols_used[j]:
            rows_used[i] = cols_used[j] = True
            rr.append(i)
            cc.append(j)
    return finish(c, g, rr, cc)


def _max_cardinality(mask: np.ndarray) -> int:
    m = maximum_bipartite_matching(csr_matrix(mask.astype(np.int8)), perm_type="column")
    return int((m >= 0).sum())


def bottleneck(cost, gate: float | None = None) -> Matching:
    """Bottleneck optimum: among maximum-cardinality matchings of allowed pairs, the smallest
    largest cost (binary search over the sorted distinct costs with a maximum bipartite
    matching), then the smallest sum among those (``linear_sum_assignment`` restricted to pairs
    ≤ the bottleneck value)."""
    c, g = check_cost(cost, gate)
    if 0 in c.shape:
        return _empty()
    ok = allowed(c, g)
    target = _max_cardinality(ok)
    if target == 0:
        return _empty()
    values = np.unique(c[ok])
    lo, hi = 0, len(values) - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if _max_cardinality(ok & (c <= values[mid])) >= target:
            hi = mid
        else:
            lo = mid + 1
    limit = min(g, float(values[lo]))
    within = np.where(c <= limit, c, np.inf)
    rows, cols = linear_sum_assignment(substitute(within, np.inf))
    return finish(c, limit, rows, cols)


def objective(cost, matching: Matching, literal: bool = False) -> tuple[float, float, float]:
    """The paper's ``(f1, f2, f1 + f2)`` of a matching on ``cost`` (shape (K_v, K_a)).

    N = min(K_v, K_a) as in the paper (so an unmatched P-ID lowers f1, as it does there; compare
    matchings of equal size). ``literal=True`` sums f2 over every entry of the matrix as printed.
    Raises :class:`InputError` if a matched pair is out of range or has infinite cost.
    """
    c = as_float_array("cost", cost, ndim=2, allow_inf=True)
    n = min(c.shape)
    if n == 0:
        return 0.0, 0.0, 0.0
    rows, cols = np.asarray(matching.rows), np.asarray(matching.cols)
    if rows.size and (rows.max() >= c.shape[0] or cols.max() >= c.shape[1] or min(
            rows.min(), cols.min()) < 0):
        raise InputError("matching: index out of range of cost")
    v = c[rows, cols]
    if not np.isfinite(v).all():
        raise InputError("matching: a matched pair has infinite cost")
    f1 = float(v.sum()) / n
    if literal:
        a_c = np.zeros(c.shape)
        a_c[rows, cols] = v
        f2 = float(np.sqrt(((a_c - f1) ** 2).sum())) / n
    else:
        f2 = float(np.sqrt(((v - f1) ** 2).sum())) / n
    return f1, f2, f1 + f2
