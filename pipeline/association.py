r"""Association of this epoch's VD measurements with the tracks' predictions (paper §III-D).

Both associators take the measurements ``y`` (M, 3) and their covariances ``R`` (M, 3, 3), the
predicted track positions ``h`` (N, 3) = H x̂_{n|n−1} with covariances ``Ph`` (N, 3, 3), all
relative to the observer [m, m²], and return a :class:`~pipeline.assignment.Matching` of
measurement rows to track columns; unmatched measurements start tracks.

* :class:`CosineAssociator` — the paper's rule (eq. 6), read as "most similar": the cosine
  *distance* ``1 − cos(y_k, h_j)`` is the cost, pairs beyond ``gate`` are not associated, and
  conflicts (two measurements choosing one track, which the paper leaves open) are settled
  greedily, most similar pair first. It looks at bearing only: the cosine of two relative
  positions ignores their ranges.
* :class:`MahalanobisAssociator` — the improvement: ``d² = νᵀ S⁻¹ ν`` with ``ν = y − h`` and
  ``S = Ph + R``, gated at the χ²₃ quantile ``gate_probability`` (default 0.99999 → 25.90; the
  wide gate and the cost below are compared in :mod:`testbed.experiments.mapping_study`),
  and a global minimum-sum assignment (``linear_sum_assignment``) of the negative Gaussian
  log-likelihood ``d² + ln det S`` (up to constants) over the gated pairs — a GNN tracker as
  in Stone Soup, DeepSORT's gated matching without the appearance term. (Plain Σ d² favours
  tracks with a large S; the ln det S term is the likelihood's normalisation.)
  Pairs are pre-screened with the bound ``d² ≥ |ν|² / (tr Ph + tr R)`` so S is factorised only
  for pairs that can pass the gate.

Inputs must be finite (NaN or ±inf raise :class:`~pipeline.errors.InputError`), and S of every
pair inside the pre-screen must be positive definite (else InputError naming the pair).
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np
from scipy.stats import chi2

from ._checks import as_float_array
from .assignment import Matching, greedy, hungarian
from .errors import InputError
from .features import outer_dot


def _check(y, R, h, Ph):
    y, R, h, Ph = (as_float_array(name, v) for name, v in
                   (("y", y), ("R", R), ("h", h), ("Ph", Ph)))
    if y.ndim != 2 or y.shape[1] != 3 or R.shape != (y.shape[0], 3, 3):
        raise InputError(f"association: y {y.shape} / R {R.shape} must be (M, 3) / (M, 3, 3)")
    if h.ndim != 2 or h.shape[1] != 3 or Ph.shape != (h.shape[0], 3, 3):
        raise InputError(f"association: h {h.shape} / Ph {Ph.shape} must be (N, 3) / (N, 3, 3)")
    return y, R, h, Ph


def _empty() -> Matching:
    return Matching(np.zeros(0, np.intp), np.zeros(0, np.intp))


@dataclasses.dataclass
class CosineAssociator:
    """Paper rule; ``gate`` is the largest cosine distance accepted (default 1 − cos 3°, an
    assumption: ten times the 0.3° camera bearing noise)."""

    gate: float = float(1 - np.cos(np.deg2rad(3.0)))

    def cost(self, y, R, h, Ph) -> np.ndarray:
        """Cosine distances (M, N) in [0, 2]."""
        yn = y / np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)
        hn = h / np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
        return np.clip(1.0 - outer_dot(yn, hn), 0.0, 2.0)

    def __call__(self, y, R, h, Ph) -> Matching:
        y, R, h, Ph = _check(y, R, h, Ph)
        if 0 in (y.shape[0], h.shape[0]):
            return _empty()
        return greedy(self.cost(y, R, h, Ph), gate=self.gate)


@numba.njit(cache=True)
def _mahalanobis(y, R, h, Ph, gate):  # pragma: no cover - compiled
    """d² and d² + ln det S for every pair that can pass the gate (3×3 Cholesky by hand)."""
    M, N = y.shape[0], h.shape[0]
    d2 = np.full((M, N), np.inf)
    nll = np.full((M, N), np.inf)
    bad = -1  # first pair (k·N + j) whose S is not positive definite
    trR = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    trP = Ph[:, 0, 0] + Ph[:, 1, 1] + Ph[:, 2, 2]
    S = np.empty((3, 3))
    for k in range(M):
        for j in range(N):
            v0, v1, v2 = y[k, 0] - h[j, 0], y[k, 1] - h[j, 1], y[k, 2] - h[j, 2]
            if v0 * v0 + v1 * v1 + v2 * v2 > gate * (trR[k] + trP[j]):
                continue  # d² ≥ |ν|² / λmax(S) ≥ |ν|² / tr S > gate
            for a in range(3):
                for b in range(3):
                    S[a, b] = R[k, a, b] + Ph[j, a, b]
            if not S[0, 0] > 0.0:
                return d2, nll, k * N + j
            l00 = np.sqrt(S[0, 0])
            l10 = S[1, 0] / l00
            l20 = S[2, 0] / l00
            p11 = S[1, 1] - l10 * l10
            if not p11 > 0.0:
                return d2, nll, k * N + j
            l11 = np.sqrt(p11)
            l21 = (S[2, 1] - l20 * l10) / l11
            p22 = S[2, 2] - l20 * l20 - l21 * l21
            if not p22 > 0.0:
                return d2, nll, k * N + j
            l22 = np.sqrt(p22)
            w0 = v0 / l00  # solve L w = ν; d² = |w|²
            w1 = (v1 - l10 * w0) / l11
            w2 = (v2 - l20 * w0 - l21 * w1) / l22
            q = w0 * w0 + w1 * w1 + w2 * w2
            d2[k, j] = q
            nll[k, j] = q + 2.0 * (np.log(l00) + np.log(l11) + np.log(l22))
    return d2, nll, bad


@dataclasses.dataclass
class MahalanobisAssociator:
    """χ²-gated global nearest neighbour on the Mahalanobis distance."""

    gate_probability: float = 0.99999

    def __post_init__(self):
        if not 0 < self.gate_probability < 1:
            raise InputError(f"gate_probability must be in (0, 1), got {self.gate_probability}")
        self.gate = float(chi2.ppf(self.gate_probability, 3))

    def cost(self, y, R, h, Ph) -> np.ndarray:
        """Squared Mahalanobis distances d² (M, N); pairs that cannot pass the gate are inf."""
        return self._cost(*_check(y, R, h, Ph))[0]

    def _cost(self, y, R, h, Ph):
        d2, nll, bad = _mahalanobis(np.ascontiguousarray(y, float),
                                    np.ascontiguousarray(R, float),
                                    np.ascontiguousarray(h, float),
                                    np.ascontiguousarray(Ph, float), self.gate)
        if bad >= 0:
            k, j = divmod(bad, h.shape[0])
            raise InputError(f"association: S = R[{k}] + Ph[{j}] is not positive definite "
                             f"(singular or indefinite covariance)")
        return d2, nll

    def __call__(self, y, R, h, Ph) -> Matching:
        y, R, h, Ph = _check(y, R, h, Ph)
        if 0 in (y.shape[0], h.shape[0]):
            return _empty()
        d2, nll = self._cost(y, R, h, Ph)
        ok = d2 <= self.gate
        # unambiguous pairs (the only candidate of both its row and its column) are taken
        # directly; the global assignment runs on the rest only (same optimum, less work)
        rc, cc = ok.sum(axis=1), ok.sum(axis=0)
        single = ok & (rc[:, None] == 1) & (cc[None, :] == 1)
        r1, c1 = np.nonzero(single)
        rest_r = np.flatnonzero((rc > 0) & ~single.any(axis=1))
        rest_c = np.flatnonzero((cc > 0) & ~single.any(axis=0))
        rows, cols = [r1], [c1]
        if rest_r.size and rest_c.size:
            sub = nll[np.ix_(rest_r, rest_c)]
            sub = np.where(ok[np.ix_(rest_r, rest_c)], sub - sub[np.isfinite(sub)].min(), np.inf)
            m = hungarian(sub)
            rows.append(rest_r[m.rows])
            cols.append(rest_c[m.cols])
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        order = np.argsort(rows)
        return Matching(rows[order], cols[order])
