r"""Dynamic weights and the harmonic-mean similarity (paper §III-A), vectorised.

For feature k with VD-VD similarities ``D_im`` (i ≠ m, in (0, 1]) the paper's distinguishability
is ``p(i, k) = Σ_{j≠i} D_ij Π_{m≠i,j} (1 − D_im)`` (``rule="paper"``). Read literally this is the
probability that *exactly one* other neighbour looks like i — it is 0 when i differs from all (the
case the text calls distinguishable). ``rule="distinct"`` is the text's stated meaning,
``p(i, k) = Π_{m≠i} (1 − D_im)``, the probability that i differs from every other neighbour.
Both are computed without an O(K³) loop (a compiled O(K²) loop):
``Π_{m≠i,j} E_im = Π_{m≠i} E_im / E_ij`` with
``E = 1 − D``, and an exact path when factors are 0 (count the zero factors of each row: none →
divide; one → only the j at that zero keeps the product of the others; two or more → 0).

``w_k = mean_i p(i, k)``, ``w'_k = w_k / Σ w``; if Σ w = 0 (e.g. K_v ≤ 1 under the paper rule, or
all features ambiguous) the weights are uniform. Similarity: ``s(i, j) = 1 / Σ_k w'_k / D_k(i, j)``
and the matching cost ``c(i, j) = 1/s = Σ_k w'_k / D_k(i, j)`` ≥ 1 (= 1 when every D is 1).
"""

from __future__ import annotations

import numba
import numpy as np

from .errors import InputError

RULES = ("paper", "distinct")


def _check_square(D: np.ndarray) -> np.ndarray:
    D = np.asarray(D, float)
    if D.ndim != 2 or D.shape[0] != D.shape[1]:
        raise InputError(f"D: expected a (K, K) matrix, got shape {D.shape}")
    if np.isnan(D).any() or (D < 0).any() or (D > 1).any():
        raise InputError("D: entries must be in [0, 1]")
    return D


def prevalence(D, rule: str = "paper", check: bool = True) -> np.ndarray:
    """``p(i)`` (K,) of one feature from its VD-VD similarity matrix ``D`` (K, K); the diagonal
    is ignored. ``check=False`` skips input validation (for callers that built D)."""
    if rule not in RULES:
        raise InputError(f"rule: expected one of {RULES}, got {rule!r}")
    if check:
        D = _check_square(D)
    K = D.shape[0]
    if K == 0:
        return np.zeros(0)
    return _prevalence(np.ascontiguousarray(D, float), rule == "paper")


@numba.njit(cache=True)
def _prevalence(D, paper):  # pragma: no cover - compiled
    K = D.shape[0]
    p = np.zeros(K)
    for i in range(K):
        nz_prod = 1.0  # product of the non-zero factors E_im = 1 − D_im, m ≠ i
        nzero = 0
        zero_at = -1
        for m in range(K):
            if m != i:
                e = 1.0 - D[i, m]
                if e == 0.0:
                    nzero += 1
                    zero_at = m
                else:
                    nz_prod *= e
        if not paper:
            p[i] = nz_prod if nzero == 0 else 0.0
        elif nzero == 0:
            s = 0.0
            for j in range(K):
                if j != i:
                    s += D[i, j] * nz_prod / (1.0 - D[i, j])
            p[i] = s
        elif nzero == 1:
            p[i] = D[i, zero_at] * nz_prod  # only j = the zero factor keeps a non-zero product
    return p


def feature_weights(D_vv, rule: str = "paper") -> np.ndarray:
    """Normalised weights ``w'`` (K_f,) from stacked VD-VD similarities ``D_vv`` (K_f, K, K)."""
    D_vv = np.asarray(D_vv, float)
    if D_vv.ndim != 3:
        raise InputError(f"D_vv: expected shape (K_f, K, K), got {D_vv.shape}")
    kf = D_vv.shape[0]
    if kf == 0:
        raise InputError("D_vv: no features")
    if D_vv.shape[1] != D_vv.shape[2] or np.isnan(D_vv).any() or (D_vv < 0).any() or (
            D_vv > 1).any():
        raise InputError("D_vv: expected (K_f, K, K) with entries in [0, 1]")
    w = np.array([prevalence(D, rule, check=False).mean() if D.shape[0] else 0.0
                  for D in D_vv])
    total = w.sum()
    return w / total if total > 0 else np.full(kf, 1.0 / kf)


def cost_matrix(D_va, weights) -> np.ndarray:
    """Matching cost ``c = Σ_k w'_k / D_k`` (K_v, K_a) from ``D_va`` (K_f, K_v, K_a) in (0, 1]
    and ``weights`` (K_f,): finite, >= 0, not all 0 (:func:`feature_weights` gives them)."""
    D_va = np.asarray(D_va, float)
    w = np.asarray(weights, float)
    if D_va.ndim != 3 or w.shape != (D_va.shape[0],):
        raise InputError(f"cost_matrix: D_va {D_va.shape} and weights {w.shape} do not fit")
    if not np.isfinite(w).all() or (w < 0).any() or not w.sum() > 0:
        raise InputError(f"weights: must be finite, >= 0 and not all 0, got {w.tolist()}")
    if (D_va <= 0).any() or (D_va > 1).any() or np.isnan(D_va).any():
        raise InputError("D_va: entries must be in (0, 1]")
    out = np.zeros(D_va.shape[1:])
    for wk, Dk in zip(w, D_va, strict=True):  # not tensordot: no BLAS call on a busy machine
        out += wk / Dk
    return out


def similarity(D_va, weights) -> np.ndarray:
    """Harmonic-mean similarity ``s`` (K_v, K_a) in (0, 1] (paper eq. 1)."""
    return 1.0 / cost_matrix(D_va, weights)
