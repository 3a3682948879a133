"""Measurement updates of the mapper's tracks: VD points at the step time (after association)
and the beacons of mapped D-IDs at their own time stamps."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.stats import chi2

from .assignment import Matching
from .kalman import H_BEACON_POSITION, H_BEACON_STATE, H_POSITION, H_STATE, nis, pad_columns
from .mapper_config import MapperConfig
from .pids import ADPID
from .robust import student_t_weight
from .tracks import TrackStore


class VDUpdater:
    """Associates this epoch's VD points with the tracks predicted to the step time, in the
    observer-relative frame (``h = x̂ − o``, ``S = H P Hᵀ + R + Σ_own``), and later updates the
    matched tracks with their points (world frame, the own fix's white error in R).
    ``outlier_dof``: None, or the ν of the Student-t noise of the points marked robust in
    :meth:`update` (:mod:`pipeline.robust`)."""

    def __init__(self, associator: Callable[..., Matching], outlier_dof: float | None = None):
        self.associator = associator
        self.outlier_dof = outlier_dof
        self._h = np.zeros((0, 3))  # the tracks' predicted relative positions at the step time

    def associate(self, store: TrackStore, t: float, y: np.ndarray, R: np.ndarray,
                  own_position: np.ndarray, own_white: np.ndarray):
        """``(matching, track_of)``: the associator's pairs (rows: points, cols: tracks) and
        per point (M,) its track's row, −1 for a point left over."""
        n = len(store)
        store.vd_nis[:] = np.nan
        if n and len(y):
            xp, Pp = store.bank.predicted(np.arange(n), t)
            h, Sp = xp[:, :3] - own_position, Pp[:, :3, :3] + own_white
            m = self.associator(y, R, h, Sp)
            if m.rows.size:  # each matched point's NIS against its track's prediction
                store.vd_nis[m.cols] = nis(y[m.rows] - h[m.cols], Sp[m.cols] + R[m.rows])
            self._h = h
        else:
            m = Matching(np.zeros(0, np.intp), np.zeros(0, np.intp))
        track_of = np.full(len(y), -1, np.int64)
        track_of[m.rows] = m.cols
        return m, track_of

    def update(self, store: TrackStore, t: float, m: Matching, track_of: np.ndarray,
               y: np.ndarray, own_position: np.ndarray, Rw: np.ndarray,
               error_var: np.ndarray | None = None, error_tau: np.ndarray | None = None,
               analysed=None, robust: np.ndarray | None = None) -> None:
        """Fuse the matched points (relative ``y`` plus ``own_position``, covariance ``Rw``)
        into their tracks at ``t`` and mark every track with a point (born ones too) as seen.
        With the tracks' VD error states, ``Rw`` is the white part and ``error_var`` (M, m)
        each point's correlated variances (0: none; the track's Σ_c follows them) and
        ``error_tau`` their correlation times (the track's follow them too). With an error
        analysis, ``analysed`` is the points' ``(R_white, error_var, error_tau)`` under its
        model: the analysis takes the points through them, the NIS is its own. ``robust``
        (M,) bool: the points whose noise is Student-t (with ``outlier_dof``): each is fused
        with ``Rw`` divided by its weight, from its NIS against the filter's own prior; the
        analysis keeps the declared R (the down-weighting changes only the filter's gain)."""
        old = track_of[m.rows] if m.rows.size else np.zeros(0, np.int64)
        if old.size:
            z = y[m.rows] + own_position
            h = self._h[m.cols]
            own_nis = None  # the update's NIS against the filter's own prior, where needed
            if store.coloured:  # ∂z/∂c at the predicted relative position (error_jacobian)
                H = self._error_model(old, store.vd_models, h, error_var[m.rows],
                                      error_tau[m.rows], store.bank.set_colour_var)
                if analysed is None:
                    own_nis = store.vd_nis[old] = self._update_nis(store, old, t, z,
                                                                   Rw[m.rows], H)
            else:
                H = store.vd_model
            Rm = Rw[m.rows]
            if self.outlier_dof is not None and robust is not None and robust[m.rows].any():
                Hb = H if H.ndim == 3 else np.broadcast_to(H, (old.size, *H.shape))
                d2 = own_nis if own_nis is not None else self._update_nis(store, old, t, z, Rm,
                                                                          Hb)
                w = np.where(robust[m.rows], student_t_weight(d2, self.outlier_dof, 3), 1.0)
                Rm = Rm / w[:, None, None]
            model = None
            if analysed is not None:
                Ra, ea_var, ea_tau = (a[m.rows] for a in analysed)
                Ha = self._error_model(old, store.vd_analysis_models, h, ea_var, ea_tau,
                                       store.bank.set_analysis_var)
                model = (Ha, Ra)
                store.vd_nis[old] = self._update_nis(store, old, t, z, Ra, Ha, analysis=True)
            store.bank.update(old, np.full(old.size, t), z, Rm, H, check=False,
                              **({} if model is None else {"model": model}))
            store.hits[old] += 1
        store.last_vd_t[track_of] = t

    @staticmethod
    def _error_model(rows, models, h, var, tau, set_var) -> np.ndarray:
        """H (M, 3, n) of points whose correlated errors have variances ``var`` (M, m) and
        times ``tau`` (M, m) on the tracks ``rows`` predicted at relative ``h`` (``models``:
        the store's H builder); the tracks' error processes follow the points that declare
        one (``set_var``)."""
        has = (var > 0).any(axis=1)
        if has.any():
            set_var(rows[has], var[has], tau[has])
        return models(h, has)

    @staticmethod
    def _update_nis(store: TrackStore, rows: np.ndarray, t: float, z: np.ndarray,
                    R: np.ndarray, H: np.ndarray, analysis: bool = False) -> np.ndarray:
        """The NIS of the update about to run: ``ν = z − H x̂⁻``, ``S = H P⁻ Hᵀ + R`` with the
        prior the update starts from (after this step's beacons) and the VD error states in
        ``H`` (``analysis``: P⁻ the analysis covariance, H and R under its model). The
        association's NIS (point against predicted position, the correlated errors folded
        into R) counts those errors as if every frame drew them afresh: with the states
        carried its S is too large."""
        bank = store.bank
        xp, Pp = bank.predicted_error(rows, t) if analysis else bank.predicted(rows, t)
        nu = z - np.einsum("nij,nj->ni", H, xp)
        return nis(nu, H @ Pp @ np.swapaxes(H, 1, 2) + R)


class BeaconFuser:
    """Fuses the beacons of mapped D-IDs into their tracks at the beacons' own time stamps
    (position only, or position and velocity). A beacon whose NIS exceeds the χ²₃ quantile
    ``beacon_gate_probability`` is not fused; one older than its track's state is fused out of
    sequence within ``beacon_max_lag`` (:mod:`pipeline.kalman`). ``counters`` (the mapper's)
    gets ``gated_beacons``, ``late_beacons`` and ``late_beacons_dropped``."""

    def __init__(self, config: MapperConfig, counters: dict[str, int]):
        self.config, self.counters = config, counters
        self.gate = float(chi2.ppf(config.beacon_gate_probability, 3))

    def fuse(self, store: TrackStore, fresh: Sequence[ADPID]) -> None:
        if not fresh:
            return
        row_of = store.holders()
        for with_vel in (False, True):
            sel = [(row_of[b.d_id], b) for b in fresh
                   if b.d_id in row_of and (b.velocity is not None) == with_vel]
            if sel:
                self._fuse(store, sel, with_vel)

    def _fuse(self, store: TrackStore, sel: list[tuple[int, ADPID]], with_vel: bool) -> None:
        rows = np.array([r for r, _ in sel], np.intp)
        beacons = [b for _, b in sel]
        tb = np.array([b.t for b in beacons])
        white = self.config.gnss_white_many(beacons)
        z = np.array([b.position for b in beacons])
        if with_vel:
            H = H_BEACON_STATE if store.biased else H_STATE
            z = np.concatenate([z, np.array([b.velocity for b in beacons])], axis=1)
            Rb = np.zeros((len(sel), 6, 6))
            Rb[:, :3, :3] = white
            Rb[:, 3:, 3:] = [b.velocity_cov for b in beacons]
        else:
            H = H_BEACON_POSITION if store.biased else H_POSITION
            Rb = white
        bank = store.bank
        H = pad_columns(H, bank.dim)
        late0, rej0 = bank.late, bank.rejected
        _, gated = bank.update_gated(rows, tb, z, Rb, H, self.gate, check=False)
        self.counters["gated_beacons"] += int(gated.sum())
        self.counters["late_beacons"] += bank.late - late0
        self.counters["late_beacons_dropped"] += bank.rejected - rej0
