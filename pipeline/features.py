r"""Feature extractors (paper Remark 1: any distinguishable feature) and the per-feature D.

The paper's D is the cosine of two feature vectors. Used literally it fails: the
cosine of scalars is ±1, of position vectors ignores range, and values ≤ 0 break the harmonic
mean. Decided here — each feature is made a vector whose cosine is a similarity in (0, 1]:

* **Continuous features** (relative position [m], relative velocity [m/s]): ``kernel="gaussian"``
  (default) maps a value ``a`` to the feature vector φ(a) of the Gaussian kernel (unit norm, in
  its reproducing-kernel Hilbert space), so the cosine is, in closed form,
  ``D(a, b) = ⟨φ(a), φ(b)⟩ = exp(−|a − b|² / (2 ℓ²))`` with ``ℓ² = ℓ0² + σ_a² + σ_b²`` (σ² the
  mean per-axis variance of each measurement, ℓ0 a floor for unmodelled error). It depends on the
  distance (range included), is 1 for identical values and > 0 always.
  ``kernel="cosine"`` is the paper-like alternative: the plain cosine of the homogeneous vectors
  ``[a, L]`` and ``[b, L]`` (L = ℓ0; the extra coordinate makes the cosine see range and keeps
  zero vectors defined), mapped into (0, 1] as ``max(cos, δ)``.
  ``kernel="mahalanobis"`` keeps each measurement's full covariance Σ instead of its mean
  per-axis variance: ``D(a, b) = exp(−½ (a − b)ᵀ (ℓ0² I + Σ_a + Σ_b)⁻¹ (a − b))``, the
  likelihood ratio of the difference under "same target" against a zero difference. A camera's
  position is sharp across the line of sight and loose along it (a box-size range errs by
  10–20 % where the bearing errs by 0.3°); the isotropic kernel spreads that range variance
  over all three axes, so a neighbour a few degrees off the bearing at the right range can look
  more alike than the target itself at a wrong range. Rows without a covariance use
  ``var · I``.
* **Categorical features** (wing type, body colour): a label with confidence c among C classes
  is the probability vector ``c·e_label + (1 − c)/C·1``; vectors are non-negative so the cosine
  is in [0, 1]; D = ``max(cos, δ)``. Same label at c = 1 gives 1, different labels give 0 → δ.
* A missing value (feature not observed for that P-ID) gives D = 1 for all its pairs: no evidence
  either way (it adds the same term to every cost of that row).

δ = :data:`D_FLOOR` = 1e-3 (the largest cost one feature can add is w'/δ = 1000·w').
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Protocol

import numba
import numpy as np

from .errors import InputError

D_FLOOR = 1e-3
KERNELS = ("gaussian", "mahalanobis", "cosine")


@dataclasses.dataclass
class VDBatch:
    """VD P-IDs of one epoch as arrays (K_v rows), relative to the observer.

    ``position`` (K, 3) [m], ``position_var`` (K,) mean per-axis variance [m²],
    ``velocity`` (K, 3) [m/s] (NaN rows: not measured), ``velocity_var`` (K,),
    ``wing``/``colour`` label lists with confidences (K,), ``pids`` the records (for extras);
    optionally the full covariances ``position_cov``, ``velocity_cov`` (K, 3, 3) (the
    ``"mahalanobis"`` kernel reads them).
    """

    position: np.ndarray
    position_var: np.ndarray
    velocity: np.ndarray
    velocity_var: np.ndarray
    wing: list
    wing_conf: np.ndarray
    colour: list
    colour_conf: np.ndarray
    pids: Sequence = ()
    position_cov: np.ndarray | None = None
    velocity_cov: np.ndarray | None = None

    def __len__(self) -> int:
        return self.position.shape[0]


@dataclasses.dataclass
class ADBatch:
    """AD P-IDs (beacons) as arrays (K_a rows), relative to the observer at the epoch time.

    Same fields as :class:`VDBatch` (``airframe`` plays ``wing``; beacon labels have confidence
    1) plus ``d_ids``.
    """

    position: np.ndarray
    position_var: np.ndarray
    velocity: np.ndarray
    velocity_var: np.ndarray
    wing: list
    colour: list
    d_ids: list
    pids: Sequence = ()
    position_cov: np.ndarray | None = None
    velocity_cov: np.ndarray | None = None

    def __len__(self) -> int:
        return self.position.shape[0]


def outer_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b.T`` (n, m) for a short inner dimension, as a sum of outer products (a BLAS call
    for an inner dimension of 3 is slower, and multi-threaded BLAS stalls on a busy machine)."""
    out = np.multiply.outer(a[:, 0], b[:, 0]) if a.shape[1] else np.zeros((len(a), len(b)))
    for k in range(1, a.shape[1]):
        out += np.multiply.outer(a[:, k], b[:, k])
    return out


@numba.njit(cache=True)
def _gaussian_kernel(a, va, b, vb, l0sq, floor):  # pragma: no cover - compiled
    n, m, d = a.shape[0], b.shape[0], a.shape[1]
    out = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            q = 0.0
            for k in range(d):
                e = a[i, k] - b[j, k]
                q += e * e
            x = 0.5 * q / (l0sq + va[i] + vb[j])
            out[i, j] = np.exp(-x) if x < 30.0 else 0.0  # exp(−30) ≈ 1e-13 < floor
            if out[i, j] < floor:
                out[i, j] = floor
    return out


def gaussian_cosine(a, var_a, b, var_b, l0: float) -> np.ndarray:
    """``D`` (n, m) = exp(−|a_i − b_j|² / (2(ℓ0² + var_a_i + var_b_j))) for a (n, d), b (m, d),
    variances (n,), (m,) [unit²]; NaN rows of a or b give D = 1. (A compiled double loop.)"""
    miss_a, miss_b = np.isnan(a).any(axis=1), np.isnan(b).any(axis=1)
    a0 = np.ascontiguousarray(np.where(miss_a[:, None], 0.0, a), dtype=float)
    b0 = np.ascontiguousarray(np.where(miss_b[:, None], 0.0, b), dtype=float)
    va = np.where(miss_a, 0.0, np.asarray(var_a, float))
    vb = np.where(miss_b, 0.0, np.asarray(var_b, float))
    D = _gaussian_kernel(a0, va, b0, vb, float(l0) ** 2, D_FLOOR)
    D[miss_a] = 1.0
    D[:, miss_b] = 1.0
    return D


@numba.njit(cache=True)
def _mahalanobis_kernel(a, Ca, b, Cb, l0sq, floor):  # pragma: no cover - compiled
    n, m, d = a.shape[0], b.shape[0], a.shape[1]
    out = np.empty((n, m))
    L = np.empty((d, d))
    z = np.empty(d)
    for i in range(n):
        for j in range(m):
            # Cholesky of S = ℓ0² I + Ca + Cb, then q = |L⁻¹ e|² = eᵀ S⁻¹ e
            for r in range(d):
                for c in range(r + 1):
                    v = Ca[i, r, c] + Cb[j, r, c] + (l0sq if r == c else 0.0)
                    for k in range(c):
                        v -= L[r, k] * L[c, k]
                    L[r, c] = np.sqrt(max(v, 1e-300)) if r == c else v / L[c, c]
            q = 0.0
            for r in range(d):
                v = a[i, r] - b[j, r]
                for k in range(r):
                    v -= L[r, k] * z[k]
                z[r] = v / L[r, r]
                q += z[r] * z[r]
            x = 0.5 * q
            out[i, j] = np.exp(-x) if x < 30.0 else 0.0
            if out[i, j] < floor:
                out[i, j] = floor
    return out


def _full_cov(cov, var, k: int, d: int) -> np.ndarray:
    if cov is None:
        return np.asarray(var, float)[:, None, None] * np.eye(d)
    cov = np.asarray(cov, float)
    if cov.shape != (k, d, d):
        raise InputError(f"covariances: expected shape {(k, d, d)}, got {cov.shape}")
    return cov


def mahalanobis_cosine(a, cov_a, b, cov_b, l0: float) -> np.ndarray:
    """``D`` (n, m) = exp(−½ eᵀ (ℓ0² I + Σa_i + Σb_j)⁻¹ e), e = a_i − b_j, for a (n, d),
    b (m, d) with covariances (n, d, d), (m, d, d) (symmetric, positive semi-definite); NaN rows
    of a or b (or of their covariances) give D = 1. (A compiled double loop with a Cholesky
    solve per pair.)"""
    a, b = np.asarray(a, float), np.asarray(b, float)
    miss_a = np.isnan(a).any(axis=1) | np.isnan(cov_a).any(axis=(1, 2))
    miss_b = np.isnan(b).any(axis=1) | np.isnan(cov_b).any(axis=(1, 2))
    a0 = np.ascontiguousarray(np.where(miss_a[:, None], 0.0, a))
    b0 = np.ascontiguousarray(np.where(miss_b[:, None], 0.0, b))
    Ca = np.ascontiguousarray(np.where(miss_a[:, None, None], 0.0, cov_a))
    Cb = np.ascontiguousarray(np.where(miss_b[:, None, None], 0.0, cov_b))
    D = _mahalanobis_kernel(a0, Ca, b0, Cb, float(l0) ** 2, D_FLOOR)
    D[miss_a] = 1.0
    D[:, miss_b] = 1.0
    return D


def homogeneous_cosine(a, b, L: float) -> np.ndarray:
    """``D`` (n, m) = max(cos([a_i, L], [b_j, L]), δ) for a (n, d), b (m, d); NaN rows → 1."""
    ah = np.hstack([a, np.full((a.shape[0], 1), L)])
    bh = np.hstack([b, np.full((b.shape[0], 1), L)])
    ah /= np.linalg.norm(ah, axis=1, keepdims=True)
    bh /= np.linalg.norm(bh, axis=1, keepdims=True)
    D = outer_dot(ah, bh)
    return np.where(np.isnan(D), 1.0, np.clip(D, D_FLOOR, 1.0))


def categorical_vectors(labels: Sequence, conf: np.ndarray, vocab: dict) -> np.ndarray:
    """Probability vectors (n, C): ``c·onehot + (1 − c)/C``; a ``None`` label gives a NaN row."""
    C = max(len(vocab), 1)
    conf = np.asarray(conf, float)
    code = np.array([-1 if lab is None else vocab[lab] for lab in labels], np.intp)
    out = np.repeat(((1.0 - conf) / C)[:, None], C, axis=1)
    have = np.flatnonzero(code >= 0)
    out[have, code[have]] += conf[have]
    out[code < 0] = np.nan
    return out


@numba.njit(cache=True)
def _cosine_kernel(a, b, floor):  # pragma: no cover - compiled
    n, m, d = a.shape[0], b.shape[0], a.shape[1]
    na = np.sqrt((a * a).sum(axis=1))
    nb = np.sqrt((b * b).sum(axis=1))
    out = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            q = 0.0
            for k in range(d):
                q += a[i, k] * b[j, k]
            c = q / (na[i] * nb[j])
            if not c == c:  # NaN row: no evidence
                c = 1.0
            out[i, j] = min(max(c, floor), 1.0)
    return out


def categorical_cosine(pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """``D`` (n, m) = max(cos(pa_i, pb_j), δ) of non-negative vectors; NaN rows give 1."""
    return _cosine_kernel(np.ascontiguousarray(pa, float), np.ascontiguousarray(pb, float),
                          D_FLOOR)


class Feature(Protocol):
    """A feature extractor: D between VD P-IDs (for the weights) and VD × AD (for the cost)."""

    name: str

    def vd_vd(self, vd: VDBatch) -> np.ndarray:
        """(K_v, K_v) similarities in (0, 1]."""
        ...

    def vd_ad(self, vd: VDBatch, ad: ADBatch) -> np.ndarray:
        """(K_v, K_a) similarities in (0, 1]."""
        ...


Getter = Callable[[object], tuple[np.ndarray, np.ndarray]]


@dataclasses.dataclass
class ContinuousFeature:
    """A vector feature; ``vd_get``/``ad_get`` return (values (K, d), per-row variance (K,)).

    ``l0`` [feature unit] is the kernel floor ℓ0 (or L of the homogeneous cosine). The
    ``"mahalanobis"`` kernel reads each side's covariances (K, d, d) through ``vd_cov`` /
    ``ad_cov`` (None, or a getter returning None: ``variance · I``).
    """

    name: str
    vd_get: Getter
    ad_get: Getter
    l0: float
    kernel: str = "gaussian"
    vd_cov: Callable | None = None
    ad_cov: Callable | None = None

    def __post_init__(self):
        if self.kernel not in KERNELS:
            raise InputError(f"feature {self.name}: kernel must be one of {KERNELS}")
        if not self.l0 > 0:
            raise InputError(f"feature {self.name}: l0 must be > 0, got {self.l0!r}")

    def _side(self, batch, get, get_cov):
        a, va = get(batch)
        if self.kernel != "mahalanobis":
            return a, va
        return a, _full_cov(None if get_cov is None else get_cov(batch), va, *a.shape)

    def _d(self, a, va, b, vb):
        if self.kernel == "gaussian":
            return gaussian_cosine(a, va, b, vb, self.l0)
        if self.kernel == "mahalanobis":
            return mahalanobis_cosine(a, va, b, vb, self.l0)
        return homogeneous_cosine(a, b, self.l0)

    def vd_vd(self, vd):
        a, va = self._side(vd, self.vd_get, self.vd_cov)
        return self._d(a, va, a, va)

    def vd_ad(self, vd, ad):
        a, va = self._side(vd, self.vd_get, self.vd_cov)
        b, vb = self._side(ad, self.ad_get, self.ad_cov)
        return self._d(a, va, b, vb)


@dataclasses.dataclass
class CategoricalFeature:
    """A label feature; ``vd_get``/``ad_get`` return (labels list, confidences (K,))."""

    name: str
    vd_get: Callable
    ad_get: Callable

    def _vectors(self, *sides):
        vocab: dict = {}
        for labels, _ in sides:
            for lab in labels:
                if lab is not None and lab not in vocab:
                    vocab[lab] = len(vocab)
        return [categorical_vectors(lab, conf, vocab) for lab, conf in sides]

    def vd_vd(self, vd):
        (p,) = self._vectors(self.vd_get(vd))
        return categorical_cosine(p, p)

    def vd_ad(self, vd, ad):
        p, q = self._vectors(self.vd_get(vd), self.ad_get(ad))
        return categorical_cosine(p, q)


def _position_cov(batch):
    return batch.position_cov


def _velocity_cov(batch):
    return batch.velocity_cov


def relative_position(l0: float = 1.0, kernel: str = "gaussian") -> ContinuousFeature:
    """Relative position [m]. ℓ0 = 1 m (assumption: timing and lever-arm errors not in R)."""
    return ContinuousFeature("relative_position", lambda b: (b.position, b.position_var),
                             lambda b: (b.position, b.position_var), l0, kernel,
                             _position_cov, _position_cov)


def relative_velocity(l0: float = 0.5, kernel: str = "gaussian") -> ContinuousFeature:
    """Relative velocity [m/s]. ℓ0 = 0.5 m/s (assumption)."""
    return ContinuousFeature("relative_velocity", lambda b: (b.velocity, b.velocity_var),
                             lambda b: (b.velocity, b.velocity_var), l0, kernel,
                             _velocity_cov, _velocity_cov)


def wing_type() -> CategoricalFeature:
    """Wing type (airframe class) from the detector vs the beacon's declared airframe."""
    return CategoricalFeature("wing_type", lambda b: (b.wing, b.wing_conf),
                              lambda b: (b.wing, np.ones(len(b.wing))))


def body_colour() -> CategoricalFeature:
    """Body colour from the detector vs the beacon's declared colour."""
    return CategoricalFeature("body_colour", lambda b: (b.colour, b.colour_conf),
                              lambda b: (b.colour, np.ones(len(b.colour))))


def _rssi_side(batch):
    r = np.array([np.nan if b.rssi_range is None else b.rssi_range for b in batch.pids], float)
    s = np.array([np.nan if b.rssi_range_sigma is None else b.rssi_range_sigma
                  for b in batch.pids], float)
    return r[:, None], np.nan_to_num(s) ** 2


def rssi_range(l0: float = 1.0) -> ContinuousFeature:
    """Range [m]: the VD P-ID's |relative position| against the beacon's RSSI range (an
    example of a registered feature, not in the default set: RSSI ranging is coarse —
    σ_ln ≈ 0.18 at σ = 5/√10 dB, n = 2 — so it mainly separates near from far)."""
    return ContinuousFeature(
        "rssi_range",
        lambda b: (np.linalg.norm(b.position, axis=1)[:, None], b.position_var),
        _rssi_side, l0)


class FeatureSet:
    """Ordered registry of feature extractors (the paper's Remark 1).

    ``FeatureSet.default()`` holds relative position, relative velocity, wing type and body
    colour; :meth:`register` adds any object with ``name``, ``vd_vd`` and ``vd_ad``.
    """

    def __init__(self, features: Sequence[Feature] = ()):
        self._features: dict[str, Feature] = {}
        for f in features:
            self.register(f)

    @classmethod
    def default(cls, kernel: str = "gaussian") -> FeatureSet:
        return cls([relative_position(kernel=kernel), relative_velocity(kernel=kernel),
                    wing_type(), body_colour()])

    def register(self, feature: Feature) -> None:
        if feature.name in self._features:
            raise InputError(f"feature {feature.name!r} is already registered")
        self._features[feature.name] = feature

    @property
    def names(self) -> list[str]:
        return list(self._features)

    def __len__(self) -> int:
        return len(self._features)

    def vd_vd(self, vd: VDBatch) -> np.ndarray:
        """(K_f, K_v, K_v) stacked per-feature similarities among VD P-IDs."""
        return np.stack([f.vd_vd(vd) for f in self._features.values()]) if len(vd) else \
            np.zeros((len(self), 0, 0))

    def vd_ad(self, vd: VDBatch, ad: ADBatch) -> np.ndarray:
        """(K_f, K_v, K_a) stacked per-feature similarities VD × AD."""
        if len(vd) == 0 or len(ad) == 0:
            return np.zeros((len(self), len(vd), len(ad)))
        return np.stack([f.vd_ad(vd, ad) for f in self._features.values()])
