"""The mapper's side of an optional spoof detector (:mod:`pipeline.spoofing`): what it is shown
each epoch, and the mappings and beacons its flags and vetoes take away."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import InputError
from .pids import ADPID, ObserverState
from .tracks import TrackStore

_NEEDS = ("on_beacons", "on_epoch", "is_flagged", "flagged")


def check_spoof_detector(detector) -> None:
    """Refuse (:class:`InputError`) a detector without the :mod:`pipeline.spoofing` interface."""
    for name in _NEEDS:
        if detector is not None and not hasattr(detector, name):
            raise InputError(f"spoof_detector: needs {name} (see pipeline.spoofing)")


class SpoofVeto:
    """Hands ``detector`` the epoch after BIM (claims, VD points, mapping, track positions),
    takes every flagged or vetoed D-ID off its track and drops flagged D-IDs' beacons from
    fusion. ``counters`` (the mapper's) gets ``spoof_unmapped``, ``spoof_vetoed`` and
    ``spoof_beacons``."""

    def __init__(self, detector, counters: dict[str, int]):
        self.detector, self.counters = detector, counters

    def apply(self, store: TrackStore, t: float, observer: ObserverState,
              latest: dict[str, ADPID], ad_max_age: float, z_abs: np.ndarray, R: np.ndarray,
              track_of: np.ndarray, fresh: Sequence[ADPID]) -> list[ADPID]:
        """The ``fresh`` beacons that may be fused (``z_abs``, ``R``: this epoch's VD points
        in world ENU and their covariances; ``track_of``: each point's track row)."""
        sd = self.detector
        row_vd = {int(r): i for i, r in enumerate(track_of)}
        mapped = {d: row_vd[k] for k, d in enumerate(store.d_ids)
                  if d is not None and k in row_vd}
        xs, _ = store.bank.predicted(np.arange(len(store)), t)
        sd.on_epoch(t, observer, latest, ad_max_age, z_abs, R, mapped, xs[:, :3])
        vetoed = getattr(sd, "vetoed", ())
        for k, d in enumerate(store.d_ids):
            if d is not None and (sd.is_flagged(d) or d in vetoed):
                store.d_ids[k] = None
                store.last_cost[k] = np.nan
                self.counters["spoof_unmapped" if sd.is_flagged(d) else "spoof_vetoed"] += 1
        kept = [b for b in fresh if not sd.is_flagged(b.d_id)]
        self.counters["spoof_beacons"] += len(fresh) - len(kept)
        return kept
