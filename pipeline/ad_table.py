"""The AD table: the latest beacon (AD P-ID) heard from each D-ID, and the rows BIM reads."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .features import ADBatch
from .pids import ADPID, ObserverState

_NO_COV = np.full((3, 3), np.nan)  # a beacon without velocity


class ADTable:
    """Latest beacon per D-ID (``latest``: {D-ID: ADPID}). A beacon not newer than the one held
    is stale and dropped; a D-ID silent for too long is forgotten (:meth:`forget_silent`).
    Each entry's BIM row (time, position, mean position variance, velocity or nan, mean
    velocity variance, and the two covariances) is kept beside it, made once per beacon."""

    def __init__(self):
        self.latest: dict[str, ADPID] = {}
        self._rows: dict[str, tuple] = {}

    def __len__(self) -> int:
        return len(self.latest)

    def receive(self, beacons: Sequence[ADPID]) -> tuple[list[ADPID], int]:
        """Take ``beacons`` in order; returns (the fresh ones, in order; how many were stale)."""
        fresh, stale = [], 0
        for b in beacons:
            held = self.latest.get(b.d_id)
            if held is not None and b.t <= held.t:
                stale += 1
                continue
            self.latest[b.d_id] = b
            has_v = b.velocity is not None
            pc, vc = b.position_cov, b.velocity_cov  # mean variances (trace / 3), per beacon
            self._rows[b.d_id] = (
                b.t, b.position, (pc[0, 0] + pc[1, 1] + pc[2, 2]) / 3,
                b.velocity if has_v else np.full(3, np.nan),
                (vc[0, 0] + vc[1, 1] + vc[2, 2]) / 3 if has_v else 0.0,
                pc, vc if has_v else _NO_COV)
            fresh.append(b)
        return fresh, stale

    def forget_silent(self, t: float, silence: float) -> None:
        """Drop the D-IDs whose latest beacon is more than ``silence`` [s] older than ``t``."""
        for d in [d for d, b in self.latest.items() if t - b.t > silence]:
            del self.latest[d], self._rows[d]

    def batch(self, t: float, observer: ObserverState, max_age: float,
              excluded: Callable[[str], bool] | None = None) -> ADBatch:
        """The entries younger than ``max_age`` [s] (and not ``excluded(d_id)``) as an
        :class:`ADBatch` at ``t`` [s] relative to ``observer``: extrapolated with their
        velocity (variance grown by τ²·velocity variance), the observer's own position variance
        added (the entry is made relative by subtracting the measured own position)."""
        live = [b for b in self.latest.values() if t - b.t <= max_age
                and (excluded is None or not excluded(b.d_id))]
        if not live:
            e = np.zeros((0, 3))
            return ADBatch(e, np.zeros(0), e, np.zeros(0), [], [], [], [])
        rows = [self._rows[b.d_id] for b in live]
        tb, pos, pvar, vel, vvar, pcov, vcov = (np.array(x) for x in zip(*rows, strict=True))
        tau = t - tb
        has_v = ~np.isnan(vel[:, 0])
        pos = pos + np.where(has_v, tau, 0.0)[:, None] * np.nan_to_num(vel)
        pvar = pvar + np.where(has_v, tau**2 * vvar, 0.0) + np.trace(observer.position_cov) / 3
        pcov = (pcov + np.where(has_v, tau**2, 0.0)[:, None, None] * np.nan_to_num(vcov)
                + observer.position_cov)
        return ADBatch(pos - observer.position, pvar, vel - observer.velocity, vvar,
                       [b.airframe for b in live], [b.colour for b in live],
                       [b.d_id for b in live], live, pcov, vcov)
