"""D-ID assignment: this epoch's VD P-IDs matched against the AD table by BIM (paper §III)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from scipy.stats import chi2

from .assignment import Matching
from .features import ADBatch, FeatureSet, VDBatch
from .kalman import update
from .mapper_config import MapperConfig
from .pids import ADPID, ObserverState
from .similarity import cost_matrix, feature_weights
from .tracks import TrackStore

Matcher = Callable[..., Matching]


class BIMMapper:
    """Gives tracks their D-IDs. The cost of a VD/AD pair is ``1/s`` from the dynamic-weight
    similarity of ``features``; pairs whose positions are implausibly far apart are kept out
    when ``bim_position_gate`` is set; ``matcher(cost, gate=match_gate)`` picks the pairs, and
    each matched pair hands its D-ID to the measurement's track (taken from any other track
    holding it). A track whose D-ID changes restarts its GNSS bias state. ``counters`` (the
    mapper's) gets ``bim_runs`` and ``bim_gated_pairs``."""

    def __init__(self, config: MapperConfig, features: FeatureSet, matcher: Matcher,
                 counters: dict[str, int]):
        self.config, self.features, self.matcher = config, features, matcher
        self.counters = counters
        g = config.bim_position_gate
        self.position_gate = None if g is None else float(chi2.ppf(g, 3))

    def due(self, n_vd: int, n_ad: int, fresh: bool) -> bool:
        """BIM runs when there are VD P-IDs and AD entries, and new beacons arrived (the
        paper's framework) or ``bim_every_epoch`` asks for every epoch."""
        return bool(n_vd and n_ad and (fresh or self.config.bim_every_epoch))

    def vd_view(self, store: TrackStore, t: float, observer: ObserverState, vd: VDBatch,
                R: np.ndarray, m: Matching, track_of: np.ndarray,
                own_white: np.ndarray) -> VDBatch:
        """What stands for each VD P-ID in BIM (``bim_input``): the measurement itself, or its
        track's estimate at ``t`` updated with it (position and velocity with their
        variances, relative to the measured own position)."""
        if self.config.bim_input != "track":
            return vd
        xs, Ps = store.bank.predicted(track_of, t)
        if m.rows.size:
            xs[m.rows], Ps[m.rows], _, _ = update(xs[m.rows], Ps[m.rows],
                                                  vd.position[m.rows] + observer.position,
                                                  R[m.rows], store.vd_model)
        # relative to the measured own position: its white error adds to the covariance
        return dataclasses.replace(
            vd, position=xs[:, :3] - observer.position,
            position_var=np.trace(Ps[:, :3, :3], axis1=1, axis2=2) / 3
            + np.trace(own_white) / 3,
            velocity=xs[:, 3:6] - observer.velocity,
            velocity_var=np.trace(Ps[:, 3:6, 3:6], axis1=1, axis2=2) / 3,
            position_cov=Ps[:, :3, :3] + own_white, velocity_cov=Ps[:, 3:6, 3:6])

    def cost(self, vd: VDBatch, ad: ADBatch) -> np.ndarray:
        """(M, N) cost of every VD/AD pair, inf for a pair outside the position gate."""
        w = feature_weights(self.features.vd_vd(vd), self.config.weight_rule)
        cost = cost_matrix(self.features.vd_ad(vd, ad), w)
        if self.position_gate is not None:
            out = self._implausible(vd, ad)
            if out.any():
                cost = np.where(out, np.inf, cost)
                self.counters["bim_gated_pairs"] += int(out.sum())
        return cost

    def _implausible(self, vd: VDBatch, ad: ADBatch) -> np.ndarray:
        """(M, N) bool: pairs outside the χ²₃ position gate, by the mean per-axis variances or
        (``bim_covariance="full"`` with both covariances at hand) the full ones."""
        d = vd.position[:, None, :] - ad.position[None, :, :]
        if self.config.bim_covariance == "full" and vd.position_cov is not None \
                and ad.position_cov is not None:
            S = vd.position_cov[:, None] + ad.position_cov[None, :]
            q = np.einsum("ijk,ijk->ij", d, np.linalg.solve(S, d[..., None])[..., 0])
            return q > self.position_gate
        var = vd.position_var[:, None] + ad.position_var[None, :]
        return np.einsum("ijk,ijk->ij", d, d) > self.position_gate * var

    def assign(self, store: TrackStore, vd: VDBatch, ad: ADBatch, track_of: np.ndarray,
               latest: dict[str, ADPID], own_bias_var: np.ndarray) -> None:
        """Match ``vd`` (row i is track ``track_of[i]``) against ``ad`` and write the D-IDs and
        costs into ``store``; ``latest`` (the AD table's beacons) and ``own_bias_var`` (3,)
        [m²] give a renewed track's bias variance."""
        if len(ad) == 0:
            return
        self.counters["bim_runs"] += 1
        self.apply(store, ad.d_ids, self.cost(vd, ad), track_of, latest, own_bias_var)

    def apply(self, store: TrackStore, ad_d_ids: list[str], cost: np.ndarray,
              track_of: np.ndarray, latest: dict[str, ADPID], own_bias_var: np.ndarray) -> None:
        """:meth:`assign`'s matching and writes for a given ``cost`` (VD rows × the AD
        entries ``ad_d_ids``)."""
        m = self.matcher(cost, gate=self.config.match_gate)
        d_ids = store.d_ids
        holder = store.holders()
        renewed: dict[int, str] = {}
        for i, j in zip(m.rows, m.cols, strict=True):
            row = int(track_of[i])
            d = ad_d_ids[j]
            prev = holder.get(d)
            if prev is not None and prev != row:
                d_ids[prev] = None
            old = d_ids[row]
            if old is not None and holder.get(old) == row:
                del holder[old]
            if old != d:
                renewed[row] = d
            d_ids[row] = d
            holder[d] = row
            store.last_cost[row] = cost[i, j]
        if renewed and store.biased:
            # a new sender: its bias (minus the observer's, pipeline.mapper) starts unknown
            rows = np.fromiter(renewed, np.intp, len(renewed))
            var = np.array([self.config.gnss_split(latest[d])[0] for d in renewed.values()])
            store.bank.reset_bias(rows, var + own_bias_var)
