"""The mapper's tracks: the :class:`Track` record, the :class:`TrackStore` that keeps a
:class:`~pipeline.kalman.KalmanBank` and each track's identity and bookkeeping row for row, and
the birth/death rules (:class:`Initiator`, :class:`Deleter`)."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from .errors import InputError
from .kalman import H_POSITION, H_VD_BIASED, KalmanBank, error_jacobian, pad_columns


class Track(NamedTuple):
    """One neighbour seen in VD. ``p_id`` (int, stable), ``d_id`` (str or None yet), time ``t``
    [s], state ``x`` (6,) world ENU [m, m/s] and ``P`` (6, 6), ``last_match_cost`` (BIM cost of
    its D-ID, dimensionless, nan if never matched), ``vd_index`` (index into this step's VD
    P-IDs that updated it, or None), ``hits`` (VD updates so far), ``nis`` (this step's VD
    point's normalised innovation squared against the track's prediction, 3 dof; with VD
    error states that of the update itself, the states in the prediction; nan without one),
    ``mode_probabilities`` (the IMM's μ per mode, None for one model). Immutable and
    cheap to make (a NamedTuple: every live track gets one each epoch)."""

    p_id: int
    d_id: str | None
    t: float
    x: np.ndarray
    P: np.ndarray
    last_match_cost: float
    vd_index: int | None
    hits: int
    nis: float = float("nan")
    mode_probabilities: np.ndarray | None = None

    @property
    def position(self) -> np.ndarray:
        return self.x[:3]

    @property
    def velocity(self) -> np.ndarray:
        return self.x[3:]


@dataclasses.dataclass(frozen=True)
class Initiator:
    """Birth: a VD point not associated with any track starts one at its position; velocity =
    the observer's plus the measured relative velocity if any, std ``sigma_v0`` [m/s] per axis
    (default 10 m/s, an assumption: about half the swarm's top speed)."""

    sigma_v0: float = 10.0

    def initial(self, z_abs, R, v_abs):
        """x0 (M, 6), P0 (M, 6, 6) from points (M, 3), covariances (M, 3, 3), velocities (M, 3)."""
        m = z_abs.shape[0]
        P0 = np.zeros((m, 6, 6))
        P0[:, :3, :3] = R
        P0[:, 3:, 3:] = self.sigma_v0**2 * np.eye(3)
        return np.hstack([z_abs, v_abs]), P0


@dataclasses.dataclass(frozen=True)
class Deleter:
    """Death: a track without a VD point for longer than ``max_coast`` [s] (default 1 s, an
    assumption: ten missed camera frames at 10 Hz) is removed."""

    max_coast: float = 1.0

    def keep(self, t: float, last_vd_t: np.ndarray) -> np.ndarray:
        return (t - last_vd_t) <= self.max_coast


class TrackStore:
    """The live tracks, one row each: the filter state in ``bank`` and, aligned with it,
    ``p_ids`` (int64), ``d_ids`` (str or None), ``last_vd_t`` [s] (time of the last VD point),
    ``last_cost`` (BIM cost of the held D-ID, nan if none) and ``hits`` (VD updates). Births
    append to every column and removals mask every column, so the rows never drift apart."""

    def __init__(self, bank: KalmanBank):
        self.bank = bank
        self.p_ids = np.zeros(0, np.int64)
        self.d_ids: list[str | None] = []
        self.last_vd_t = np.zeros(0)
        self.last_cost = np.zeros(0)
        self.hits = np.zeros(0, np.int64)
        self.vd_nis = np.zeros(0)  # this step's VD NIS per row (nan: no VD point)
        self.next_id = 0  # the P-ID the next birth gets

    def __len__(self) -> int:
        return len(self.bank)

    @property
    def biased(self) -> bool:
        """Whether each track carries a GNSS bias state (the beacons' measurement model)."""
        return self.bank.bias is not None

    @property
    def vd_model(self) -> np.ndarray:
        """H of a VD point: the track position in the observer's fix frame."""
        return pad_columns(H_VD_BIASED if self.biased else H_POSITION, self.bank.dim)

    @property
    def coloured(self) -> bool:
        """Whether each track carries the VD range-error state (the last one)."""
        return getattr(self.bank, "colour", None) is not None

    def vd_models(self, q: np.ndarray, has_error: np.ndarray) -> np.ndarray:
        """Per point (M, 3, n): H of a VD point of a track predicted at ``q`` (M, 3) relative
        [m]; a point with correlated errors (``has_error`` (M,)) sees the VD error states
        through :func:`~pipeline.kalman.error_jacobian` at ``q`` (``q·e^c ≈ q + q·c`` for the
        range, ``r e`` for each cross angle), linearised at the prediction."""
        return self._vd_models(q, has_error, self.bank.dim,
                               self.bank.colour.size if self.coloured else 0)

    def vd_analysis_models(self, q: np.ndarray, has_error: np.ndarray) -> np.ndarray:
        """As :meth:`vd_models` on the error analysis's states (M, 3, na): the VD point's H
        with every error state of the analysis's layout seen through the error Jacobian."""
        a = self.bank.analysis
        return self._vd_models(q, has_error, a.dim, a.layout.size)

    def _vd_models(self, q, has_error, dim: int, m: int) -> np.ndarray:
        """The VD point's H on ``dim`` states whose last ``m`` are the error states."""
        H = np.repeat(pad_columns(self.vd_model, dim)[None], q.shape[0], axis=0)
        if m:
            H[:, :, -m:] = np.where(has_error[:, None, None], error_jacobian(q, m), 0.0)
        return H

    def birth(self, x0: np.ndarray, P0: np.ndarray, t: float, colour_var=None,
              colour_cross=None, colour_tau=None, analysis=None) -> np.ndarray:
        """Start one track per row of ``x0`` (M, 6), ``P0`` (M, 6, 6) at ``t`` [s], each with a
        new P-ID, no D-ID and one VD hit (with VD error states: their variances ``colour_var``
        (M, m), correlation times ``colour_tau`` (M, m) and covariance with the position
        ``colour_cross`` (M, 3, m); with an error analysis, ``analysis`` its
        ``(P0, variances, cross, times)`` alike); returns their rows."""
        k, n = x0.shape[0], len(self.bank)
        an = {} if analysis is None else dict(zip(
            ("analysis_P0", "analysis_var", "analysis_cross", "analysis_tau"), analysis,
            strict=True))
        self.bank.add(x0, P0, np.full(k, t), colour_var=colour_var, colour_cross=colour_cross,
                      colour_tau=colour_tau, **an)
        self._book_births(k, t)
        return np.arange(n, n + k)

    def _book_births(self, k: int, t: float) -> None:
        """The bookkeeping columns of ``k`` tracks born at ``t`` (their bank rows added)."""
        ids = np.arange(self.next_id, self.next_id + k)
        self.next_id += k
        self.p_ids = np.concatenate([self.p_ids, ids])
        self.d_ids.extend([None] * k)
        self.last_vd_t = np.concatenate([self.last_vd_t, np.full(k, t)])
        self.last_cost = np.concatenate([self.last_cost, np.full(k, np.nan)])
        self.hits = np.concatenate([self.hits, np.ones(k, np.int64)])
        self.vd_nis = np.concatenate([self.vd_nis, np.full(k, np.nan)])

    @staticmethod
    def birth_many(stores, x0s, P0s, ts) -> list[np.ndarray]:
        """``[s.birth(x0, P0, t) for ...]`` over distinct ``stores`` (no VD error states), their
        banks' rows added in one :meth:`~pipeline.kalman.KalmanBank.add_many`; returns each
        store's new rows. A bad row raises before any store changes."""
        if not (len(stores) == len(x0s) == len(P0s) == len(ts)):
            raise InputError(f"birth_many: {len(stores)} stores but {len(x0s)} x0, "
                             f"{len(P0s)} P0 and {len(ts)} times")
        if not stores:
            return []
        if any(s.coloured for s in stores):
            raise InputError("birth_many: stores with VD error states are born by birth")
        counts = [len(x) for x in x0s]
        t0 = np.concatenate([np.full(k, t) for k, t in zip(counts, ts, strict=True)])
        type(stores[0].bank).add_many([s.bank for s in stores], counts, np.concatenate(x0s),
                                      np.concatenate(P0s), t0)
        rows = []
        for s, k, t in zip(stores, counts, ts, strict=True):
            n = len(s.bank) - k
            s._book_births(k, t)
            rows.append(np.arange(n, n + k))
        return rows

    def remove(self, keep: np.ndarray) -> None:
        """Keep only the rows where the bool mask ``keep`` (len(self),) is true."""
        self.bank.remove(keep)
        self.p_ids, self.last_vd_t = self.p_ids[keep], self.last_vd_t[keep]
        self.last_cost, self.hits = self.last_cost[keep], self.hits[keep]
        self.vd_nis = self.vd_nis[keep]
        self.d_ids = [d for d, k in zip(self.d_ids, keep, strict=True) if k]

    def holders(self) -> dict[str, int]:
        """{D-ID: the row holding it} over the mapped tracks."""
        return {d: k for k, d in enumerate(self.d_ids) if d is not None}

    def coast_to(self, t: float) -> None:
        """Predict every track not yet at ``t`` [s] to ``t``."""
        coasting = np.flatnonzero(self.bank.t < t)
        if coasting.size:
            self.bank.predict_to(coasting, t)

    def drift_own_bias(self, dt: float, own_bias_var: np.ndarray, tau: float) -> None:
        """The own GNSS bias moves the frame of every track: over ``dt`` [s] it changes by a
        Gauss–Markov increment of variance ``(1 − e^{−2dt/τ}) σ_bo²`` (``own_bias_var`` (3,)
        [m²], ``tau`` [s]) that adds to the position and subtracts from the bias state."""
        if not self.biased or not len(self.bank) or not dt > 0 or not own_bias_var.any():
            return
        self.bank.add_frame_noise(np.diag(-np.expm1(-2.0 * dt / tau) * own_bias_var))

    def records(self, vd_index: np.ndarray) -> list[Track]:
        """One :class:`Track` per row; ``vd_index`` (len(self),) is the VD point that updated
        each row this step, −1 for none. Copies: records must not see later steps (the bias
        states are not part of a Track)."""
        x, P = self.bank.error_estimate()  # P: the analysis's, with an error analysis
        xs, Ps = x[:, :6].copy(), P[:, :6, :6].copy()
        mu = getattr(self.bank, "mu", None)
        mu = [None] * len(self.bank) if mu is None else list(mu.copy())
        # the columns as Python ints and floats in one conversion each (what int()/float()
        # of each element gives)
        return [
            Track(p, d, t, x, P, c, None if v < 0 else v, h, e, m)
            for p, d, t, x, P, c, v, h, e, m in zip(
                self.p_ids.tolist(), self.d_ids, self.bank.t.tolist(), xs, Ps,
                self.last_cost.tolist(), np.asarray(vd_index).tolist(), self.hits.tolist(),
                self.vd_nis.tolist(), mu, strict=True)
        ]
