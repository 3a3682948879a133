"""The replay's range estimators on hand-made epochs, against hand-computed ranges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detectors.vd_features import VDFeatures
from pipeline.mapper import Track
from pipeline.pids import ADPID, ObserverState
from testbed.experiments.replay_epoch import BOX, LEARNED, Epoch
from testbed.experiments.replay_estimators import (
    ESTIMATORS,
    EstimatorSettings,
    RangeEstimator,
    best_track_range,
    build_estimators,
    register,
)
from testbed.experiments.replay_stages import EstimateStage
from testbed.experiments.replay_trial import CAUSAL_METHODS

ZF = "10.0.0.2"
SETTINGS = EstimatorSettings(target_d_id=ZF, radar_confirm_hits=3)


def _features(rng_m: float, azimuth: float, elevation: float) -> VDFeatures:
    return VDFeatures(azimuth=azimuth, elevation=elevation, range_m=rng_m, sigma_azimuth=0.01,
                      sigma_elevation=0.01, sigma_range=1.0, class_id=1, class_name="hex",
                      score=0.9, colour_rgb=(0.5, 0.5, 0.5), colour_hsv=(0.0, 0.0, 0.5),
                      sigma_colour_rgb=(0.1, 0.1, 0.1), box=(0.0, 0.0, 10.0, 10.0))


def _track(p_id: int, d_id: str | None, position, hits: int) -> Track:
    x = np.concatenate([np.asarray(position, float), np.zeros(3)])
    return Track(p_id, d_id, 0.0, x, np.eye(6), 0.0, None, hits)


def _beacon(d_id: str, rssi_range: float | None) -> ADPID:
    return ADPID(d_id=d_id, t=0.0, position=np.zeros(3), position_cov=np.eye(3),
                 rssi_range=rssi_range)


def _epoch(**kw) -> Epoch:
    """Observer at the origin; its camera 0.25 m below it."""
    e = Epoch(t=1.0, observer="m300", target="zf_f1200", states={}, truth=10.0,
              own=np.zeros(3), cam_obs=ObserverState(t=1.0, position=np.array([0.0, 0.0, -0.25])))
    for k, v in kw.items():
        setattr(e, k, v)
    return e


def _by_name(name: str) -> RangeEstimator:
    return ESTIMATORS[name](SETTINGS)


def test_registry_holds_every_method_in_the_row_order():
    assert list(ESTIMATORS) == ["ad_only", "vd_only", "vd_learned", "dpi", "dpi_radar",
                                "dpi_learned", "radar_only"]
    assert set(ESTIMATORS) == set(CAUSAL_METHODS)  # the offline rows are made after a trial
    assert [e.name for e in build_estimators(SETTINGS)] == list(ESTIMATORS)


def test_registering_a_name_twice_is_refused():
    class Twin(RangeEstimator):
        name = "dpi"

        def estimate(self, epoch):
            return []

    with pytest.raises(ValueError, match="dpi"):
        register(Twin)
    assert ESTIMATORS["dpi"].__name__ == "Dpi"


def test_ad_only_gives_every_rssi_range_of_the_target_only():
    e = _epoch(ad_pids=[_beacon(ZF, 11.5), _beacon("10.0.0.9", 3.0), _beacon(ZF, None),
                        _beacon(ZF, 9.25)])
    assert _by_name("ad_only").estimate(e) == [11.5, 9.25]
    assert _by_name("ad_only").estimate(_epoch()) == []


def test_vd_estimators_take_the_first_detection_from_the_observer_reference_point():
    # camera at (0, 0, −0.25); first detection 10 m due north-east, level → target at
    # (10/√2, 10/√2, −0.25): range √(100 + 0.0625) from the observer
    first = _features(10.0, math.pi / 4, 0.0)
    other = _features(3.0, 0.0, 0.0)
    learned = _features(8.0, 0.0, math.asin(0.25 / 8.0))  # 8 m at an upward angle
    e = _epoch(vd_features={BOX: [first, other], LEARNED: [learned, other]})
    (vd,) = _by_name("vd_only").estimate(e)
    assert vd == pytest.approx(math.sqrt(100.0 + 0.0625), abs=1e-12)
    (vl,) = _by_name("vd_learned").estimate(e)
    # the learned detection sits at z = 8·sin(φ) − 0.25 = 0: √(8² − 0.25²) horizontally
    assert vl == pytest.approx(math.sqrt(64.0 - 0.0625), abs=1e-12)
    assert _by_name("vd_only").estimate(_epoch(vd_features={BOX: []})) == []
    assert _by_name("vd_learned").estimate(_epoch(vd_features={BOX: [first]})) == []


def test_dpi_estimators_range_the_target_track_with_most_hits_of_their_mapper():
    tracks = [_track(1, None, [50.0, 0, 0], 40), _track(2, ZF, [3.0, 4.0, 0.0], 7),
              _track(3, ZF, [6.0, 8.0, 0.0], 9), _track(4, ZF, [1.0, 0, 0], 9)]
    e = _epoch(tracks={"dpi": tracks, "dpi_radar": tracks[:2]})
    assert _by_name("dpi").estimate(e) == [10.0]  # 9 hits, the first of equals
    assert _by_name("dpi_radar").estimate(e) == [5.0]
    assert _by_name("dpi_learned").estimate(e) == []  # that mapper did not run


def test_radar_only_needs_a_radar_epoch_and_a_confirmed_track():
    tracks = [_track(1, None, [0.0, 2.0, 0.0], 2), _track(2, None, [0.0, 0.0, 4.0], 3)]
    at_radar = _epoch(radar_pids=["a radar P-ID"], tracks={"radar_only": tracks})
    assert _by_name("radar_only").estimate(at_radar) == [4.0]
    assert _by_name("radar_only").estimate(_epoch(tracks={"radar_only": tracks})) == []
    unconfirmed = _epoch(radar_pids=["a radar P-ID"], tracks={"radar_only": tracks[:1]})
    assert _by_name("radar_only").estimate(unconfirmed) == []


def test_best_track_range_filters_by_d_id_and_hits():
    tracks = [_track(1, "a", [1.0, 0, 0], 5), _track(2, "b", [0, 2.0, 0], 6)]
    assert best_track_range(tracks, np.zeros(3)) == 2.0
    assert best_track_range(tracks, np.zeros(3), "a") == 1.0
    assert best_track_range(tracks, np.zeros(3), "a", min_hits=6) is None
    assert best_track_range([], np.zeros(3)) is None


def test_estimate_stage_collects_estimates_in_estimator_order():
    tracks = [_track(1, ZF, [0.0, 0.0, 7.0], 2)]
    e = _epoch(ad_pids=[_beacon(ZF, 12.0)], vd_features={BOX: [_features(5.0, 0.0, 0.0)]},
               tracks={"dpi": tracks, "dpi_radar": tracks, "radar_only": tracks},
               radar_pids=["a radar P-ID"])
    EstimateStage(build_estimators(SETTINGS))(e)
    assert [m for m, _ in e.estimates] == ["ad_only", "vd_only", "dpi", "dpi_radar"]
    assert e.estimates[0] == ("ad_only", 12.0) and e.estimates[2] == ("dpi", 7.0)
