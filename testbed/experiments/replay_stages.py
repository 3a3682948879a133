"""The replay's per-epoch pipeline: named stages, each with one job, run in order on an Epoch.

Per camera epoch the sensor suite observes every vehicle once (:class:`SenseStage`, shared by
all observers); then, per observer, an :class:`~testbed.experiments.replay_epoch.Epoch` goes
through render (camera frame) → detect → features (VD, radar and beacon P-IDs) → faults →
mappers (the DPIMappers) → estimators → record. :class:`StageTimer` charges each stage's wall
time to a key of the trial's ``stage`` dict (physics, render, detect, sensors, pipeline,
recording).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence

import cv2
import numpy as np

from detectors.colour_confusion import ColourConfusion
from detectors.vd_features import CalibrationError, CalibrationSigma, RangeModel, vd_features
from detectors.yolo.infer import UavDetector
from pipeline.mapper import DPIMapper
from pipeline.pids import VDPID, PolarMeasurement
from testbed.experiments.replay_epoch import BOX, Epoch
from testbed.experiments.replay_estimators import RangeEstimator
from testbed.experiments.replay_inputs import (
    beacon_adpid,
    colour_name,
    observer_state,
    radar_vdpids,
)
from testbed.io.geodesy import GeodeticOrigin
from testbed.sensing.gimbal import GimbalCamera
from testbed.sensing.replay_camera import ReplayCamera, heading_of, true_range
from testbed.sensing.rssi_ranging import RssiFit
from testbed.sensing.suite import EpochObservations, SensorsConfig, SensorSuite
from testbed.sim.state import VehicleState
from testbed.trust.faults import FaultInjector, Span

Stage = Callable[[Epoch], None]


class StageTimer:
    """Adds the wall time of each call to ``stage[key]``; a key of None is not timed."""

    def __init__(self, stage: dict[str, float]):
        self.stage = stage

    def run(self, key: str | None, fn: Callable, *args):
        if key is None:
            return fn(*args)
        t0 = time.perf_counter()
        out = fn(*args)
        self.stage[key] += time.perf_counter() - t0
        return out


class SenseStage:
    """The sensor suite's observation of every vehicle (GNSS, beacons, radar gate, LRF)."""

    def __init__(self, suite: SensorSuite):
        self.suite = suite

    def __call__(self, t: float, states: Mapping[str, VehicleState]) -> EpochObservations:
        return self.suite.observe(t, states)


class RenderStage:
    """The observer's gimbal pose and camera frame of the vehicles ``subjects``."""

    def __init__(self, gimbal: GimbalCamera, camera: ReplayCamera, subjects: Sequence[str]):
        self.gimbal, self.camera, self.subjects = gimbal, camera, tuple(subjects)

    def __call__(self, epoch: Epoch) -> None:
        epoch.pose = self.gimbal.pose()
        epoch.frame = self.camera.capture(epoch.t, epoch.pose,
                                          {n: epoch.states[n] for n in self.subjects})


class DetectStage:
    """The detector's boxes in the frame."""

    def __init__(self, detector: UavDetector):
        self.detector = detector

    def __call__(self, epoch: Epoch) -> None:
        epoch.detections = self.detector.detect(epoch.frame.rgb)


def camera_vdpids(dets, frame, K, R_wc, model: RangeModel, cal: CalibrationError,
                  sigma: CalibrationSigma, t: float, colour: ColourConfusion | None = None
                  ) -> tuple[list[VDPID], list]:
    """VD P-IDs (source ``"camera"``) and their features of detections ``dets`` in ``frame``;
    the colour label's confidence from the measured confusion ``colour`` (None: 1)."""
    pids, feats = [], []
    for det in dets:
        f = vd_features(det, frame, K, R_wc, model, calibration=cal, sigma=sigma)
        feats.append(f)
        name = colour_name(np.asarray(f.colour_rgb) * 255.0)
        pids.append(VDPID(
            t=t, polar=PolarMeasurement(f.range_m, f.azimuth, f.elevation, f.sigma_range_white,
                                        *f.sigma_angles_white,
                                        range_bias_sigma=f.range_bias_sigma,
                                        angle_bias_sigma=f.angle_bias_sigma,
                                        range_bias_tau=f.range_bias_tau,
                                        range_fast_sigma=f.range_fast_sigma or None,
                                        range_fast_tau=f.range_fast_tau),
            wing_type=f.class_name, wing_confidence=float(np.clip(det.score, 0.0, 1.0)),
            colour=name, colour_confidence=1.0 if colour is None else colour.confidence(name),
            source="camera"))
    return pids, feats


@dataclasses.dataclass(frozen=True)
class FeatureStage:
    """The observer's own state and the pipeline's inputs: camera VD P-IDs from the detections
    (one set per range model in ``range_models``, through the believed calibration ``cal``),
    beacon AD P-IDs with RSSI ranges, radar VD P-IDs.

    The camera's observer state is at its optical centre (the fix + the gimbal mount offset
    ``mount`` rotated by the attitude), the radar's at the fix. ``colour``: the measured colour
    confusion that sets the camera's colour confidence (None: labels taken as certain)."""

    range_models: Mapping[str, RangeModel]
    cal: CalibrationError
    sigma: CalibrationSigma
    mount: np.ndarray
    sensors: SensorsConfig
    origin: GeodeticOrigin
    rssi_fit: RssiFit
    colour: ColourConfusion | None = None

    def __call__(self, epoch: Epoch) -> None:
        obs, own_state, t = epoch.obs, epoch.states[epoch.observer], epoch.t
        fix = obs.gnss[epoch.observer]
        heading = heading_of(own_state)
        epoch.own = fix.position
        rtk = self.sensors.gnss_rtk
        epoch.cam_obs = observer_state(dataclasses.replace(
            fix, position=fix.position + own_state.rotation.apply(self.mount)), heading, rtk)
        epoch.radar_obs = observer_state(fix, heading, rtk)
        views = epoch.camera_views()
        for key, model in self.range_models.items():
            epoch.vd_pids[key], epoch.vd_features[key] = [], []
            for v in views:  # one camera, or a rig's in view order
                pids, feats = camera_vdpids(v.detections, v.frame.rgb, v.frame.K,
                                            v.pose.rotation, model, self.cal, self.sigma, t,
                                            self.colour)
                epoch.vd_pids[key] += pids
                epoch.vd_features[key] += feats
        rx = [r for r in obs.beacons if r.receiver == epoch.observer]
        epoch.ad_pids = [beacon_adpid(r, self.origin, self.sensors.gnss, self.rssi_fit)
                         for r in rx]
        epoch.radar_pids = radar_vdpids([d for d in obs.radar if d.observer == epoch.observer],
                                        self.sensors.radar)


class FaultStage:
    """What reaches the observer's pipeline under the fault model: beacon loss, detector misses
    (one decision per detection, shared by every range model's P-IDs), radar dropouts."""

    def __init__(self, faults: FaultInjector, radar_dropouts: Sequence[Span]):
        self.faults, self.radar_dropouts = faults, tuple(radar_dropouts)

    def __call__(self, epoch: Epoch) -> None:
        t = epoch.t
        epoch.ad_pids = self.faults.beacons(t, epoch.ad_pids)
        primary = epoch.vd_pids[BOX]
        if primary:
            epoch.vd_pids[BOX], keep = self.faults.vd(t, primary, list(range(len(primary))))
            epoch.vd_features[BOX] = [epoch.vd_features[BOX][i] for i in keep]
            for key in epoch.vd_pids:
                if key != BOX:
                    epoch.vd_pids[key] = [epoch.vd_pids[key][i] for i in keep]
                    epoch.vd_features[key] = [epoch.vd_features[key][i] for i in keep]
        epoch.radar_pids = [p for p in epoch.radar_pids if not any(
            s.covers(t, "radar") for s in self.radar_dropouts)]


@dataclasses.dataclass(frozen=True)
class MapperFeed:
    """One DPIMapper and what it is fed: ``camera`` names the range model whose camera VD P-IDs
    it takes, with the beacons (None: no camera update); ``radar``: a second update with the
    radar's VD P-IDs at radar epochs."""

    name: str
    mapper: DPIMapper
    camera: str | None
    radar: bool


class MapperStage:
    """Every feed's camera update (in feed order), then at radar epochs every radar update."""

    def __init__(self, feeds: Sequence[MapperFeed]):
        self.feeds = tuple(feeds)

    def __call__(self, epoch: Epoch) -> None:
        t = epoch.t
        for f in self.feeds:
            if f.camera is not None:
                epoch.tracks[f.name] = f.mapper.step(t, epoch.cam_obs, epoch.vd_pids[f.camera],
                                                     epoch.ad_pids)
        if epoch.radar_pids:
            for f in self.feeds:
                if f.radar:
                    epoch.tracks[f.name] = f.mapper.step(t, epoch.radar_obs, epoch.radar_pids)


class EstimateStage:
    """Every estimator's ranges, in estimator order."""

    def __init__(self, estimators: Sequence[RangeEstimator]):
        self.estimators = tuple(estimators)

    def __call__(self, epoch: Epoch) -> None:
        for est in self.estimators:
            epoch.estimates.extend((est.name, r) for r in est.estimate(epoch))


@dataclasses.dataclass
class TrialRecord:
    """A trial's outputs: ``rows`` (trial, t, method, range_true, range_est), ``lrf`` (trial, t,
    LRF range (NaN: no return), range_true), ``consistency`` (trial, t, mapper, NEES position,
    NEES state, NIS: :mod:`testbed.experiments.replay_consistency`) and the recording's epoch
    logs."""

    rows: list[tuple[int, float, str, float, float]] = dataclasses.field(default_factory=list)
    lrf: list[tuple[int, float, float, float]] = dataclasses.field(default_factory=list)
    consistency: list = dataclasses.field(default_factory=list)
    track_log: list = dataclasses.field(default_factory=list)  # replay_smoothing.TrackSample
    log: list = dataclasses.field(default_factory=list)


def encode_jpeg(rgb: np.ndarray) -> bytes | None:
    """An RGB frame (H, W, 3) uint8 as JPEG bytes at quality 80 (None if encoding fails)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, 80])
    return buf.tobytes() if ok else None


@dataclasses.dataclass
class EpochLog:
    """What the recording shows at one camera epoch (world ENU; camera in OpenCV axes)."""

    t: float
    poses: dict[str, tuple[np.ndarray, np.ndarray]]
    cam_position: np.ndarray
    cam_rotation: np.ndarray
    K: np.ndarray
    jpeg: bytes | None
    detections: list[tuple[tuple[float, ...], str]]
    truth_boxes: list[tuple[tuple[float, ...], str]]
    radar_points: np.ndarray
    beacon_claimed: np.ndarray
    beacon_true: np.ndarray
    beacon_labels: list[str]
    tracks: list[tuple[str, np.ndarray, np.ndarray]]
    errors: dict[str, float]
    # the IMM mode probabilities of the shown mapper's target track ({"mode k (σ_a …)": μ_k})
    mode_probabilities: dict[str, float] = dataclasses.field(default_factory=dict)


class RecordStage:
    """Appends an epoch's estimates (rows) and LRF readings to ``record``; with ``recording``,
    an :class:`EpochLog` too, with a JPEG of every ``image_every``-th frame and the tracks of
    mapper ``shown_tracks``. ``owner``: D-ID → vehicle, to draw each beacon's true position."""

    def __init__(self, record: TrialRecord, trial_index: int, owner: Mapping[str, str],
                 recording: bool, image_every: int, shown_tracks: str):
        self.record, self.trial_index, self.owner = record, trial_index, dict(owner)
        self.recording, self.image_every, self.shown_tracks = recording, image_every, shown_tracks
        self.count = 0

    def __call__(self, epoch: Epoch) -> None:
        t, truth = epoch.t, epoch.truth
        errors: dict[str, float] = {}
        for method, est in epoch.estimates:
            self.record.rows.append((self.trial_index, round(t, 6), method, truth, float(est)))
            errors[method] = est - truth
        for m in epoch.obs.lrf:
            if m.observer == epoch.observer:
                self.record.lrf.append((self.trial_index, round(t, 6), float(m.range_m), truth))
        if self.recording:
            self.record.log.append(self._epoch_log(epoch, errors))
        self.count += 1

    def _jpeg(self, rgb: np.ndarray) -> bytes | None:
        if self.count % self.image_every:
            return None
        return encode_jpeg(rgb)

    def _epoch_log(self, epoch: Epoch, errors: dict[str, float]) -> EpochLog:
        owned = [a for a in epoch.ad_pids if a.d_id in self.owner]
        true_pos = np.array([epoch.states[self.owner[a.d_id]].position
                             for a in owned]).reshape(-1, 3)
        claimed = np.array([a.position for a in owned]).reshape(-1, 3)
        origin = epoch.radar_obs.position
        radar_pts = np.array([
            origin + d.range_m * np.array([
                np.cos(d.elevation_rad) * np.cos(d.azimuth_rad),
                np.cos(d.elevation_rad) * np.sin(d.azimuth_rad),
                np.sin(d.elevation_rad)])
            for d in epoch.obs.radar if d.observer == epoch.observer]).reshape(-1, 3)
        frame, pose = epoch.frame, epoch.pose
        return EpochLog(
            t=epoch.t, poses={n: (s.position.copy(), s.quaternion.copy())
                              for n, s in epoch.states.items()},
            cam_position=pose.position.copy(), cam_rotation=pose.rotation.copy(),
            K=frame.K.copy(), jpeg=self._jpeg(frame.rgb),
            detections=[(d.box, f"{d.class_name} {d.score:.2f}") for d in epoch.detections],
            truth_boxes=[(b.box, f"{b.name} vis {b.visible_fraction:.2f}") for b in frame.truth],
            radar_points=radar_pts, beacon_claimed=claimed, beacon_true=true_pos,
            beacon_labels=[a.d_id for a in owned],
            tracks=[(tr.d_id or f"p{tr.p_id}", tr.position.copy(), tr.P[:3, :3].copy())
                    for tr in epoch.tracks.get(self.shown_tracks, [])],
            errors=errors, mode_probabilities=self._modes(epoch))

    def _modes(self, epoch: Epoch) -> dict[str, float]:
        d_id = next((d for d, n in self.owner.items() if n == epoch.target), None)
        held = [tr for tr in epoch.tracks.get(self.shown_tracks, [])
                if tr.d_id == d_id and tr.mode_probabilities is not None]
        if not held:
            return {}
        tr = max(held, key=lambda tr: tr.hits)
        return {f"mode{k}": float(p) for k, p in enumerate(tr.mode_probabilities)}


@dataclasses.dataclass
class ObserverPipeline:
    """One observer's stages after sensing, each with the ``stage`` key it is charged to.
    ``target``: the vehicle whose true range the epoch carries (None: no single target, as in a
    crowd; the epoch's ``truth`` is then NaN)."""

    observer: str
    target: str | None
    stages: Sequence[tuple[str | None, Stage]]

    def run(self, timer: StageTimer, t: float, states: dict[str, VehicleState],
            obs: EpochObservations) -> Epoch:
        truth = (float("nan") if self.target is None
                 else true_range(states[self.observer], states[self.target]))
        epoch = Epoch(t, self.observer, self.target, states, truth, obs)
        for key, stage in self.stages:
            timer.run(key, stage, epoch)
        return epoch
