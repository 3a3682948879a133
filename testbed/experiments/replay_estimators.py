"""The replay's range estimators: one class per method, each reading a filled :class:`Epoch`.

Every estimator has a ``name`` (the method in ``errors.csv``) and ``estimate(epoch)``, the
observer-to-target ranges (m, from the observer's own position) it gives at that epoch: none, one,
or (``ad_only``, one per received beacon) several. A method is added by writing a class and
decorating it with :func:`register`; :data:`ESTIMATORS` keeps the registration order, which is the
order of an epoch's rows. The methods themselves are described in
:mod:`testbed.experiments.replay_trial`.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from testbed.experiments.replay_epoch import BOX, LEARNED, Epoch

if TYPE_CHECKING:  # the mapper's track record, for annotations only
    from pipeline.mapper import Track


@dataclasses.dataclass(frozen=True)
class EstimatorSettings:
    """What the estimators need beyond an epoch: the target's D-ID (its beacons and the track
    BIM maps it to) and the hits a radar-only track needs before it counts (confirmed)."""

    target_d_id: str
    radar_confirm_hits: int = 5


class RangeEstimator(abc.ABC):
    """Base of the estimators: ``name`` and :meth:`estimate`."""

    name: ClassVar[str]

    def __init__(self, settings: EstimatorSettings):
        self.settings = settings

    @abc.abstractmethod
    def estimate(self, epoch: Epoch) -> list[float]:
        """This epoch's range estimates (m); empty when the method has none."""


#: Estimator classes in registration order (= the order of an epoch's rows).
ESTIMATORS: dict[str, type[RangeEstimator]] = {}


def register(cls: type[RangeEstimator]) -> type[RangeEstimator]:
    """Class decorator: add an estimator to :data:`ESTIMATORS` under its ``name``."""
    if cls.name in ESTIMATORS:
        raise ValueError(f"estimator {cls.name!r} is registered twice")
    ESTIMATORS[cls.name] = cls
    return cls


def build_estimators(settings: EstimatorSettings) -> list[RangeEstimator]:
    """One instance of every registered estimator, in registration order."""
    return [cls(settings) for cls in ESTIMATORS.values()]


def best_track(tracks: Sequence[Track], d_id: str | None = None,
               min_hits: int = 1) -> Track | None:
    """The track with the most hits (the first of equals) among those with D-ID ``d_id`` (None:
    any) and at least ``min_hits`` hits; None if there is none."""
    best = None
    for tr in tracks:
        if d_id is not None and tr.d_id != d_id:
            continue
        if tr.hits < min_hits:
            continue
        if best is None or tr.hits > best.hits:
            best = tr
    return best


def best_track_range(tracks: Sequence[Track], own: np.ndarray, d_id: str | None = None,
                     min_hits: int = 1) -> float | None:
    """Range from ``own`` to :func:`best_track` (None if there is none)."""
    best = best_track(tracks, d_id, min_hits)
    return None if best is None else float(np.linalg.norm(best.position - own))


@register
class AdOnly(RangeEstimator):
    """RSSI range of every beacon of the target that this epoch brought."""

    name = "ad_only"

    def estimate(self, epoch: Epoch) -> list[float]:
        return [a.rssi_range for a in epoch.ad_pids
                if a.d_id == self.settings.target_d_id and a.rssi_range is not None]


class _FirstDetection(RangeEstimator):
    """Range of the first (highest-scoring) detection's VD features from range estimator
    ``features``, moved from the camera's optical centre to the observer's reference point."""

    features: ClassVar[str]

    def estimate(self, epoch: Epoch) -> list[float]:
        fs = epoch.vd_features.get(self.features)
        if not fs:
            return []
        return [float(np.linalg.norm(epoch.cam_obs.position + fs[0].relative_position
                                     - epoch.own))]


@register
class VdOnly(_FirstDetection):
    """The paper's YOLOv5 method: range from the box size, no filtering."""

    name = "vd_only"
    features = BOX


@register
class VdLearned(_FirstDetection):
    """``vd_only`` with the learned range head's range."""

    name = "vd_learned"
    features = LEARNED


class _MappedTrack(RangeEstimator):
    """Range of the track of mapper ``mapper`` that holds the target's D-ID."""

    mapper: ClassVar[str]

    def estimate(self, epoch: Epoch) -> list[float]:
        r = best_track_range(epoch.tracks.get(self.mapper, []), epoch.own,
                             self.settings.target_d_id)
        return [] if r is None else [r]


@register
class Dpi(_MappedTrack):
    """DPI-Mapping on the camera's VD P-IDs (box-size range) and the beacons."""

    name = "dpi"
    mapper = "dpi"


@register
class DpiRadar(_MappedTrack):
    """``dpi`` with the radar's VD P-IDs as a second update at radar epochs."""

    name = "dpi_radar"
    mapper = "dpi_radar"


@register
class DpiLearned(_MappedTrack):
    """``dpi`` on VD P-IDs with the learned range head's range."""

    name = "dpi_learned"
    mapper = "dpi_learned"


@register
class RadarOnly(RangeEstimator):
    """At radar epochs, the range of the radar-only tracker's confirmed track with the most hits
    (the radar carries no identity)."""

    name = "radar_only"

    def estimate(self, epoch: Epoch) -> list[float]:
        if not epoch.radar_pids:
            return []
        r = best_track_range(epoch.tracks.get(self.name, []), epoch.own, None,
                             self.settings.radar_confirm_hits)
        return [] if r is None else [r]
