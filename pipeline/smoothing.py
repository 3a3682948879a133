r"""Fixed-interval Rauch–Tung–Striebel smoothing of a filtered track (offline, non-causal).

Given the filtered ``x_k|k``, ``P_k|k`` and the one-step predictions ``x_k+1|k``, ``P_k+1|k`` of a
linear-Gaussian filter with transitions ``F_k+1`` (Rauch, Tung & Striebel, AIAA J. 1965)::

    C_k = P_k|k F_k+1ᵀ P_k+1|k⁻¹
    x_k|N = x_k|k + C_k (x_k+1|N − x_k+1|k)
    P_k|N = P_k|k + C_k (P_k+1|N − P_k+1|k) C_kᵀ

:func:`smooth_cv_track` applies it to a CV track's record (per epoch its filtered state and
covariance), rebuilding each prediction as ``F x``, ``F P Fᵀ + Q̄`` with ``Q̄`` the white-acceleration
noise of the epoch's mode mix (``Σ μ_j σ_j²``; one σ_a for a single model). States past the six
of position and velocity (a GNSS bias, a VD error) are first-order Gauss–Markov processes of
their own correlation time τ and stationary variance σ²: ``a = e^{−Δt/τ}`` on the diagonal of
``F``, ``(1 − a²)σ²`` on that of ``Q`` — the mapper's own transition, so a track carrying them is
smoothed on its whole state, not on a marginal that leaves them out. For an IMM's
moment-matched mixture this is the Gaussian approximation of the IMM smoother: every mode shares
``F``, so the mixture's prediction mean is exactly ``F x`` and only ``Q`` is averaged.
"""

from __future__ import annotations

import numpy as np

from .kalman import ConstantVelocity


def rts(x_f: np.ndarray, P_f: np.ndarray, x_p: np.ndarray, P_p: np.ndarray,
        F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed ``(x (N, n), P (N, n, n))`` from filtered ``x_f``, ``P_f`` (N, ...), predictions
    ``x_p[k]``, ``P_p[k]`` of step k from k − 1 and transitions ``F[k]`` (k − 1 → k; entry 0
    unused)."""
    x_s, P_s = x_f.copy(), P_f.copy()
    for k in range(x_f.shape[0] - 2, -1, -1):
        C = np.linalg.solve(P_p[k + 1], F[k + 1] @ P_f[k]).T  # P_f Fᵀ P_p⁻¹ (P_p symmetric)
        x_s[k] = x_f[k] + C @ (x_s[k + 1] - x_p[k + 1])
        P_s[k] = P_f[k] + C @ (P_s[k + 1] - P_p[k + 1]) @ C.T
    return x_s, P_s


def smooth_cv_track(t: np.ndarray, x: np.ndarray, P: np.ndarray, sigma_a2: np.ndarray,
                    taus: np.ndarray | None = None, variances: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """RTS-smoothed states of a CV track filtered at times ``t`` (N,) [s]: ``x`` (N, n), ``P``
    (N, n, n), n = 6 or 6 + m with ``taus`` and ``variances`` (N, m): the correlation times [s]
    (∞: a constant) and stationary variances of the m Gauss–Markov states after the first six
    over the interval ending at each epoch; ``sigma_a2`` (N,) [m²/s⁴] the white-acceleration
    variance over that interval (the mode mix's, module docstring)."""
    n, dim = t.size, x.shape[1]
    dt = np.r_[0.0, np.diff(t)]
    F = np.broadcast_to(np.eye(dim), (n, dim, dim)).copy()
    for k in range(3):
        F[:, k, k + 3] = dt
    Q = np.zeros((n, dim, dim))
    Q[:, :6, :6] = sigma_a2[:, None, None] * ConstantVelocity(1.0).noise(dt)
    if dim > 6:
        a = np.exp(-dt[:, None] / taus)
        j = np.arange(6, dim)
        F[:, j, j] = a
        Q[:, j, j] = -np.expm1(-2.0 * dt[:, None] / taus) * variances
    x_p = np.einsum("nij,nj->ni", F[1:], x[:-1])
    P_p = F[1:] @ P[:-1] @ np.swapaxes(F[1:], 1, 2) + Q[1:]
    return rts(x, P, np.vstack([x[:1], x_p]), np.concatenate([P[:1], P_p]), F)
