r"""The true error covariance of a filter that takes correlated errors as white: a consider
covariance analysis carried beside the filter (Tapley, Schutz & Born, *Statistical Orbit
Determination*, 2004, §6.3; Maybeck, *Stochastic Models, Estimation and Control* vol. 1, 1979,
§6.8, "true error covariance of a suboptimal filter").

A filter whose R counts a VD point's correlated bearing error as fresh each frame believes
that averaging frames removes it; its P is too small for the error it actually makes, and
estimating the error as a state instead linearises its Jacobian at the track's jittering
prediction (:class:`~pipeline.kalman.CorrelatedRangeError`). The analysis keeps the filter as
it is and carries a second covariance ``Pa`` over the filter's states followed by the error
states the filter leaves out (``layout``: the range error, then the two cross angles):

    predict:  Pa ← Fa Pa Faᵀ + Qa                       (the filter's motion, the error states'
                                                          Gauss–Markov processes)
    update:   Pa ← (I − Ka Ha) Pa (I − Ka Ha)ᵀ + Ka Ra Kaᵀ

with ``Ka`` the filter's own gain (zero rows for the states it leaves out), ``Ha`` the
measurement's Jacobian under the full error model (the left-out states' columns included) and
``Ra`` its white part. The Joseph form holds for any gain, so ``Pa`` is the covariance of the
error the filter's estimate really has under that model (to first order); the estimate is not
touched and the Jacobian's jitter never reaches a gain.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError


def pad_gain(K: np.ndarray, n: int) -> np.ndarray:
    """The gain ``K`` (N, k, m) with zero rows appended up to ``n`` states."""
    k = K.shape[1]
    if k == n:
        return K
    return np.concatenate([K, np.zeros((K.shape[0], n - k, K.shape[2]))], axis=1)


def joseph(P: np.ndarray, K: np.ndarray, H: np.ndarray, R: np.ndarray,
           symmetric: bool = True) -> np.ndarray:
    """``(I − K H) P (I − K H)ᵀ + K R Kᵀ`` (N, n, n): the covariance after an update with
    gain ``K`` (N, n, m) of measurements ``H`` (N, m, n) or (m, n) with white noise ``R``
    (N, m, m), whatever ``K`` is; ``symmetric``: made exactly symmetric (a gain that is not
    P's own leaves round-off asymmetry)."""
    IKH = np.eye(P.shape[-1]) - K @ H
    P = IKH @ P @ np.swapaxes(IKH, 1, 2) + K @ R @ np.swapaxes(K, 1, 2)
    return 0.5 * (P + np.swapaxes(P, 1, 2)) if symmetric else P


def error_rows(m: int, size: int, var, tau, default_tau) -> tuple[np.ndarray, np.ndarray]:
    """``(var, tau)``, each (m, size) and writable, of the error states of ``m`` new rows:
    ``var`` None gives 0, ``tau`` None ``default_tau`` (size,); given ones ((m,) or (m, k)) are
    broadcast to ``size``."""
    v = np.zeros((m, size)) if var is None else np.broadcast_to(
        np.asarray(var, float).reshape(m, -1), (m, size)).copy()
    ta = np.broadcast_to(default_tau if tau is None
                         else np.asarray(tau, float).reshape(m, -1), (m, size)).copy()
    return v, ta


def set_error_rows(var_out: np.ndarray, tau_out: np.ndarray, idx, var, tau=None) -> None:
    """Rows ``idx`` (M,) of the error states' variances ``var_out`` from ``var`` ((M,) or
    (M, k)) and, with ``tau``, of their correlation times ``tau_out``."""
    idx = np.asarray(idx, np.intp)
    var_out[idx] = np.asarray(var, float).reshape(idx.size, -1)
    if tau is not None:
        tau_out[idx] = np.asarray(tau, float).reshape(idx.size, -1)


class ErrorAnalysis:
    """The analysis covariance of every row of a :class:`~pipeline.kalman.KalmanBank`.

    ``P`` (N, n, n), n = ``base`` + ``layout.size``: the bank's states (``base`` of motion and
    bias, then the bank's own VD error states, if any) followed by the left-out error states;
    ``var`` (N, size) and ``tau`` (N, size) [s] the error states' stationary variances and
    correlation times (the range error's first). ``filter_dim``: the bank's state size, which
    must be a leading part of this layout."""

    def __init__(self, layout, base: int, filter_dim: int):
        if layout.angle_tau is None or layout.consider_range or layout.angles_covariance_only:
            raise InputError("analysis: needs a layout with the bearing's states (angle_tau), "
                             "none of them consider or covariance-only")
        self.layout = layout
        self.base = base
        self.dim = base + layout.size
        if not base <= filter_dim < self.dim:
            raise InputError(f"analysis: a filter of {filter_dim} states does not lead a layout "
                             f"of {self.dim}")
        self.P = np.zeros((0, self.dim, self.dim))
        self.var = np.zeros((0, layout.size))
        self.tau = np.zeros((0, layout.size))

    def append(self, P0: np.ndarray, var: np.ndarray, tau: np.ndarray) -> None:
        self.P = np.concatenate([self.P, P0])
        self.var = np.concatenate([self.var, var])
        self.tau = np.concatenate([self.tau, tau])

    def rows(self, m: int, var, tau) -> tuple[np.ndarray, np.ndarray]:
        """Checked ``(var (m, size), tau (m, size))`` of ``m`` new rows (``var`` None: 0,
        ``tau`` None: the layout's)."""
        v, ta = error_rows(m, self.layout.size, var, tau, self.layout.taus)
        if not (np.isfinite(v).all() and (v >= 0).all() and (ta > 0).all()):
            raise InputError("add: the analysis variances must be finite and >= 0, its "
                             "correlation times > 0")
        return v, ta

    def set_var(self, idx, var, tau=None) -> None:
        """The error states' variances (and with ``tau`` correlation times) of rows ``idx``."""
        set_error_rows(self.var, self.tau, idx, var, tau)

    def remove(self, keep: np.ndarray) -> None:
        self.P, self.var, self.tau = self.P[keep], self.var[keep], self.tau[keep]
