"""One trial of the paper replay, end to end: physics, camera, detector, radar, beacons, DPI.

The M300 observes the ZF-F1200. Per camera epoch (``camera_hz``) the gimbal camera, pointed at the
ZF-F1200 (look-at mode), renders a frame (:mod:`testbed.sensing.replay_camera`), the shipped
detector finds boxes, and each box becomes a VD P-ID (bearing through the *believed* intrinsics and
gimbal attitude — the per-trial calibration error — and range from the box size). The sensor suite
(:mod:`testbed.sensing.suite`) runs at the same epochs: RTK GNSS on the M300, standalone GNSS and
beacons
over the radio channel from the ZF-F1200, the CSM radar at 10 Hz, the LRF.

Range estimates, each against the physics truth |p_ZF − p_M300| at the estimate's time:

- ``ad_only``: RSSI ranging of every beacon the M300 receives from the ZF (the calibration fit).
- ``vd_only``: the range from the box size of the highest-scoring detection, per frame (the
  paper's YOLOv5 method; no filtering), taken along the detection's bearing from the camera's
  optical centre and measured from the M300's reference point like every other method (the
  camera hangs 0.25 m under it, so the raw camera range is not the inter-vehicle range).
- ``radar_only``: a tracker on radar detections alone (the DPI tracker with no beacons), the
  range of its confirmed track with the most updates (≥ ``radar_confirm_hits``; radar carries no
  identity).
- ``dpi``: DPI-Mapping on camera VD P-IDs and beacons — BIM maps the beacon's D-ID to a track, the
  MUCM-KF fuses and predicts; the range of the track that holds the ZF's D-ID.
- ``dpi_radar``: the same with the radar's VD P-IDs too (a second sequential update at the radar
  epochs).
- ``vd_learned`` and ``dpi_learned`` (ours, beyond the paper): ``vd_only`` and ``dpi`` with the
  range of each detection from the learned range head (:mod:`detectors.range_head`: box angular
  extent + crop appearance, per-detection σ) instead of the box-size model. Only when the range
  model carries the head.

The paper's methods (``vd_only``, ``dpi``, ``dpi_radar``) take the range from the box size
(:class:`detectors.vd_features.RangeModel` without its head), as the paper's YOLOv5 method does.

Ranges are from the M300's own position (its RTK fix); camera measurements are taken from the
camera's optical centre, which the observer knows (its RTK fix + the gimbal mount offset rotated by
its attitude).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import cv2
import numpy as np

from detectors.vd_features import CalibrationError, CalibrationSigma, RangeModel, vd_features
from detectors.yolo.infer import UavDetector
from pipeline.mapper import DPIMapper
from pipeline.pids import VDPID, PolarMeasurement
from testbed.experiments.clock import EpochClock
from testbed.experiments.flight import build_world
from testbed.experiments.fly_run import OBSERVER, PAPER_D_IDS, TARGET, paper_sensor_suite
from testbed.experiments.replay_inputs import (
    beacon_adpid,
    colour_name,
    observer_state,
    radar_vdpids,
)
from testbed.sensing.camera import CameraIntrinsics
from testbed.sensing.gimbal import GimbalCamera, GimbalConfig
from testbed.sensing.replay_camera import ReplayCamera, heading_of, true_range
from testbed.sensing.rssi_ranging import RssiFit
from testbed.sensing.suite import SensorsConfig
from testbed.sim.trajectories import ScenarioTrial
from testbed.trust.faults import FaultConfig, FaultInjector

METHODS = ("ad_only", "vd_only", "radar_only", "dpi", "dpi_radar", "vd_learned", "dpi_learned")
PAPER_METHODS = METHODS[:5]
STAGES = ("physics", "render", "detect", "sensors", "pipeline", "recording")


@dataclasses.dataclass(frozen=True)
class TrialSettings:
    """What a trial worker needs (picklable)."""

    camera_hz: float = 30.0
    width: int = 640
    height: int = 480
    sensors: SensorsConfig = dataclasses.field(default_factory=SensorsConfig)
    calibration: CalibrationSigma = dataclasses.field(default_factory=CalibrationSigma)
    calibration_error: bool = True
    radar_confirm_hits: int = 5
    record: bool = False
    record_image_hz: float = 5.0
    faults: FaultConfig | None = None  # fault injection on the M300's inputs (testbed.trust.faults)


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


@dataclasses.dataclass
class TrialOutcome:
    """Everything a trial produced. ``rows``: (trial, t, method, range_true, range_est)."""

    index: int
    rows: list[tuple[int, float, str, float, float]]
    lrf: list[tuple[int, float, float, float]]  # trial, t, LRF range (NaN: no return), truth
    stage_s: dict[str, float]
    sim_s: float
    wall_s: float
    calibration: CalibrationError
    log: list[EpochLog]
    counters: dict[str, int]


def _camera_vdpids(dets, frame, K, R_wc, model: RangeModel, cal: CalibrationError,
                   sigma: CalibrationSigma, t: float) -> tuple[list[VDPID], list]:
    pids, feats = [], []
    for det in dets:
        f = vd_features(det, frame, K, R_wc, model, calibration=cal, sigma=sigma)
        feats.append(f)
        pids.append(VDPID(
            t=t, polar=PolarMeasurement(f.range_m, f.azimuth, f.elevation, f.sigma_range_white,
                                        f.sigma_azimuth, f.sigma_elevation,
                                        range_bias_sigma=f.range_bias_sigma),
            wing_type=f.class_name, wing_confidence=float(np.clip(det.score, 0.0, 1.0)),
            colour=colour_name(np.asarray(f.colour_rgb) * 255.0), source="camera"))
    return pids, feats


def run_trial(trial: ScenarioTrial, settings: TrialSettings, rssi_fit: RssiFit,
              detector: UavDetector, range_model: RangeModel,
              progress: Callable[[float], None] | None = None) -> TrialOutcome:
    """Replay ``trial``; see the module docstring."""
    wall0 = time.perf_counter()
    stage = dict.fromkeys(STAGES, 0.0)
    world, vehicles = build_world(trial)
    camera = None
    try:
        suite = paper_sensor_suite(world, vehicles, settings.sensors, world.seed)
        origin = world.config.origin
        intr = CameraIntrinsics(width=settings.width, height=settings.height)
        gimbal = GimbalCamera(world, OBSERVER, intr, GimbalConfig(mode="look_at", target=TARGET))
        camera = ReplayCamera({n: v.airframe for n, v in vehicles.items() if n != OBSERVER},
                              intr.K, settings.width, settings.height, seed=world.seed)
        cal_rng = np.random.default_rng([world.seed, 7])
        cal = (CalibrationError.draw(cal_rng, settings.calibration)
               if settings.calibration_error else CalibrationError())
        mount = np.asarray(gimbal.config.mount_offset, float)
        faults = (FaultInjector(settings.faults, np.random.default_rng([world.seed, 11]))
                  if settings.faults is not None else None)
        dpi, dpi_radar, radar_trk = DPIMapper(), DPIMapper(), DPIMapper()
        box_model = range_model.box_only()  # the paper's range from the box size
        learned = range_model if range_model.estimator == "learned" else None
        dpi_learned = DPIMapper() if learned is not None else None
        zf_d_id = PAPER_D_IDS[TARGET]
        owner = {d: n for n, d in PAPER_D_IDS.items()}  # D-ID → vehicle, for the recording
        rows: list[tuple[int, float, str, float, float]] = []
        lrf_rows: list[tuple[int, float, float, float]] = []
        log: list[EpochLog] = []
        image_every = max(1, round(settings.camera_hz / settings.record_image_hz))
        epoch = [0]
        last_t = [0.0]

        def add(t, method, truth, est):
            rows.append((trial.index, round(t, 6), method, truth, float(est)))

        def track_range(tracks, own, d_id=None, min_hits=1):
            best = None
            for tr in tracks:
                if d_id is not None and tr.d_id != d_id:
                    continue
                if tr.hits < min_hits:
                    continue
                if best is None or tr.hits > best.hits:
                    best = tr
            return None if best is None else (best, float(np.linalg.norm(best.position - own)))

        def on_epoch(t: float) -> None:
            states = {n: v.state() for n, v in vehicles.items()}
            obs_state, zf_state = states[OBSERVER], states[TARGET]
            truth = true_range(obs_state, zf_state)
            # sensors: GNSS, beacons, radar (10 Hz gate), LRF
            t0 = time.perf_counter()
            obs = suite.observe(t, states)
            t1 = time.perf_counter()
            stage["sensors"] += t1 - t0
            # camera frame and detector
            pose = gimbal.pose()
            frame = camera.capture(t, pose, {TARGET: zf_state})
            t2 = time.perf_counter()
            stage["render"] += t2 - t1
            dets = detector.detect(frame.rgb)
            t3 = time.perf_counter()
            stage["detect"] += t3 - t2
            # pipeline
            fix = obs.gnss[OBSERVER]
            heading = heading_of(obs_state)
            own = fix.position
            rtk = settings.sensors.gnss_rtk
            cam_obs = observer_state(dataclasses.replace(
                fix, position=fix.position + obs_state.rotation.apply(mount)), heading, rtk)
            radar_obs = observer_state(fix, heading, rtk)
            cam_pids, feats = _camera_vdpids(dets, frame.rgb, frame.K, pose.rotation,
                                             box_model, cal, settings.calibration, t)
            if learned is not None:
                pids_l, feats_l = _camera_vdpids(dets, frame.rgb, frame.K, pose.rotation,
                                                 learned, cal, settings.calibration, t)
            rx = [r for r in obs.beacons if r.receiver == OBSERVER]
            ad = [beacon_adpid(r, origin, settings.sensors.gnss, rssi_fit) for r in rx]
            radar_pids = radar_vdpids([d for d in obs.radar if d.observer == OBSERVER],
                                      settings.sensors.radar)
            if faults is not None:  # what reaches the M300's pipeline under the fault model
                ad = faults.beacons(t, ad)
                if cam_pids:  # one miss decision per detection, for both range estimators
                    cam_pids, keep = faults.vd(t, cam_pids, list(range(len(cam_pids))))
                    feats = [feats[i] for i in keep]
                    if learned is not None:
                        pids_l, feats_l = [pids_l[i] for i in keep], [feats_l[i] for i in keep]
                radar_pids = [p for p in radar_pids if not any(
                    s.covers(t, "radar") for s in settings.faults.sensor_dropouts)]
            tracks = dpi.step(t, cam_obs, cam_pids, ad)
            tracks_l = dpi_learned.step(t, cam_obs, pids_l, ad) if learned is not None else []
            tracks_r = dpi_radar.step(t, cam_obs, cam_pids, ad)
            if radar_pids:
                tracks_r = dpi_radar.step(t, radar_obs, radar_pids)
                radar_trk.step(t, radar_obs, radar_pids)
            t4 = time.perf_counter()
            stage["pipeline"] += t4 - t3
            # estimates
            errors: dict[str, float] = {}
            for a in ad:
                if a.d_id == zf_d_id and a.rssi_range is not None:
                    add(t, "ad_only", truth, a.rssi_range)
                    errors["ad_only"] = a.rssi_range - truth
            vd_sets = (("vd_only", feats), ("vd_learned", feats_l if learned is not None else []))
            for name, fs in vd_sets:
                if fs:  # the camera-to-target range moved to the M300's reference point
                    vd_range = float(np.linalg.norm(
                        cam_obs.position + fs[0].relative_position - own))
                    add(t, name, truth, vd_range)
                    errors[name] = vd_range - truth
            for name, trks, d_id, hits in (("dpi", tracks, zf_d_id, 1),
                                           ("dpi_radar", tracks_r, zf_d_id, 1),
                                           ("dpi_learned", tracks_l, zf_d_id, 1)):
                got = track_range(trks, own, d_id, hits)
                if got is not None:
                    add(t, name, truth, got[1])
                    errors[name] = got[1] - truth
            if radar_pids:
                got = track_range(radar_trk.tracks, own, None, settings.radar_confirm_hits)
                if got is not None:
                    add(t, "radar_only", truth, got[1])
                    errors["radar_only"] = got[1] - truth
            for m in obs.lrf:
                if m.observer == OBSERVER:
                    lrf_rows.append((trial.index, round(t, 6), float(m.range_m), truth))
            if settings.record:
                jpeg = None
                if epoch[0] % image_every == 0:
                    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR),
                                           [cv2.IMWRITE_JPEG_QUALITY, 80])
                    jpeg = buf.tobytes() if ok else None
                true_pos = np.array([states[owner[a.d_id]].position for a in ad
                                     if a.d_id in owner]).reshape(-1, 3)
                claimed = np.array([a.position for a in ad if a.d_id in owner]).reshape(-1, 3)
                radar_pts = np.array([
                    radar_obs.position + d.range_m * np.array([
                        np.cos(d.elevation_rad) * np.cos(d.azimuth_rad),
                        np.cos(d.elevation_rad) * np.sin(d.azimuth_rad),
                        np.sin(d.elevation_rad)])
                    for d in obs.radar if d.observer == OBSERVER]).reshape(-1, 3)
                log.append(EpochLog(
                    t=t, poses={n: (s.position.copy(), s.quaternion.copy())
                                for n, s in states.items()},
                    cam_position=pose.position.copy(), cam_rotation=pose.rotation.copy(),
                    K=frame.K.copy(), jpeg=jpeg,
                    detections=[(d.box, f"{d.class_name} {d.score:.2f}") for d in dets],
                    truth_boxes=[(b.box, f"{b.name} vis {b.visible_fraction:.2f}")
                                 for b in frame.truth],
                    radar_points=radar_pts, beacon_claimed=claimed, beacon_true=true_pos,
                    beacon_labels=[a.d_id for a in ad if a.d_id in owner],
                    tracks=[(tr.d_id or f"p{tr.p_id}", tr.position.copy(),
                             tr.P[:3, :3].copy()) for tr in tracks],
                    errors=errors))
                stage["recording"] += time.perf_counter() - t4
            epoch[0] += 1
            if progress is not None:
                progress(t - last_t[0])
                last_t[0] = t

        clock = EpochClock(world)
        clock.every(1.0 / settings.camera_hz, on_epoch, name="camera")
        clock.run(trial.duration)
        stage["physics"] = clock.physics_s
        counters = {f"dpi.{k}": v for k, v in dpi.counters.items()}
        counters.update({f"dpi_radar.{k}": v for k, v in dpi_radar.counters.items()})
        if dpi_learned is not None:
            counters.update({f"dpi_learned.{k}": v for k, v in dpi_learned.counters.items()})
        if faults is not None:
            counters.update({f"faults.{k}": v for k, v in faults.counters.items()})
        return TrialOutcome(trial.index, rows, lrf_rows, stage, world.time,
                            time.perf_counter() - wall0, cal, log, counters)
    finally:
        if camera is not None:
            camera.close()
        world.close()
