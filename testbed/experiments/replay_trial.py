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

Each camera epoch runs the stages of :mod:`testbed.experiments.replay_stages` (sense, render,
detect, features, faults, mappers, estimators, record) on an
:class:`~testbed.experiments.replay_epoch.Epoch`; each method is one estimator class of
:mod:`testbed.experiments.replay_estimators`.

Ranges are from the M300's own position (its RTK fix); camera measurements are taken from the
camera's optical centre, which the observer knows (its RTK fix + the gimbal mount offset rotated by
its attitude).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import pybullet as pb

from detectors.vd_features import CalibrationError, CalibrationSigma, RangeModel
from detectors.yolo.infer import UavDetector
from pipeline.mapper import DPIMapper, MapperConfig
from testbed.experiments.clock import EpochClock
from testbed.experiments.flight import build_world
from testbed.experiments.fly_run import OBSERVER, PAPER_D_IDS, TARGET, paper_sensor_suite
from testbed.experiments.recorded_scenario import Delayed
from testbed.experiments.replay_consistency import ConsistencyStage
from testbed.experiments.replay_epoch import BOX, LEARNED
from testbed.experiments.replay_estimators import EstimatorSettings, build_estimators
from testbed.experiments.replay_fidelity import FidelityProbe
from testbed.experiments.replay_smoothing import TrackLogStage, smoothed_rows
from testbed.experiments.replay_stages import (
    DetectStage,
    EpochLog,
    EstimateStage,
    FaultStage,
    FeatureStage,
    MapperFeed,
    MapperStage,
    ObserverPipeline,
    RecordStage,
    RenderStage,
    SenseStage,
    StageTimer,
    TrialRecord,
)
from testbed.io.geodesy import GeodeticOrigin
from testbed.sensing.camera import CameraIntrinsics
from testbed.sensing.gimbal import GimbalCamera, GimbalConfig
from testbed.sensing.replay_camera import ReplayCamera
from testbed.sensing.rssi_ranging import RssiFit
from testbed.sensing.suite import SensorsConfig
from testbed.sim.kinematic import KinematicPath, KinematicVehicle
from testbed.sim.trajectories import ScenarioTrial
from testbed.sim.world import World, WorldConfig
from testbed.trust.faults import FaultConfig, FaultInjector

CAUSAL_METHODS = ("ad_only", "vd_only", "radar_only", "dpi", "dpi_radar", "vd_learned",
                  "dpi_learned")
OFFLINE_METHODS = ("dpi_smoothed",)  # non-causal (replay_smoothing), made after the trial
METHODS = CAUSAL_METHODS + OFFLINE_METHODS
PAPER_METHODS = METHODS[:5]
STAGES = ("physics", "render", "detect", "sensors", "pipeline", "recording")

__all__ = ["CAUSAL_METHODS", "METHODS", "OFFLINE_METHODS", "PAPER_METHODS", "STAGES", "EpochLog",
           "TrialOutcome", "TrialSettings", "replay_mapper_config", "run_trial"]


def replay_mapper_config() -> MapperConfig:
    """The replay's mappers: the camera's correlated log-range error (``range_bias_sigma``)
    carried per track as a Gauss–Markov state, with the correlation time the range model
    measured for the estimator (``RangeModel.correlation_time``), else 10 s (the range-scale
    registration's assumption: the box's shape factor changes as the line of sight turns by
    ≈ 30° in elevation over the flight). Chosen by measurement on replay flights of another
    seed than the one the results are quoted on (docs: the track filter). The bearing's
    correlated error stays folded into R for the filter and is carried, with the same 10 s
    assumption, by an error analysis that gives each track its true error covariance
    (``vd_error_analysis``): the estimates are those without it, bit for bit. The camera's
    points are fused as Student-t with ν = 4 (``camera_outlier_dof``; the robust-statistics
    default of Lange, Little & Taylor 1989): a box of only part of a close target reads its
    range long by half for a few frames, and its NIS against the filter's prediction is then
    in the hundreds. Chosen on seed 1's flights like the options above."""
    return MapperConfig(vd_error_tau=10.0, vd_angle_error_tau=10.0,
                        vd_error_analysis=True, camera_outlier_dof=4.0)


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
    origin: GeodeticOrigin | None = None  # the world's geodetic origin (None: the default)
    # recorded flights: vehicle → (sample times s, samples (N, 3) ENU m) to score the truth against
    fidelity_refs: dict[str, tuple[np.ndarray, np.ndarray]] | None = None
    mapper: MapperConfig = dataclasses.field(default_factory=replay_mapper_config)  # every mapper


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
    # (trial, t, mapper, NEES position, NEES state, NIS) per epoch (replay_consistency)
    consistency: list = dataclasses.field(default_factory=list)
    # recorded flights: vehicle → (sample times s, |simulated − recorded| m); None otherwise
    fidelity: dict[str, tuple[np.ndarray, np.ndarray]] | None = None


@dataclasses.dataclass
class _Observer:
    """The observer's wiring for one trial: its pipeline, the mappers (name → DPIMapper, those
    reported in the counters) and the fault injector, and what the stages write."""

    pipeline: ObserverPipeline
    counted: dict[str, DPIMapper]
    faults: FaultInjector | None
    cal: CalibrationError
    record: TrialRecord


def _mapper_feeds(learned: bool, config: MapperConfig
                  ) -> tuple[dict[str, DPIMapper], list[MapperFeed]]:
    """The mappers (in creation order, each with ``config``) and their feeds (in update order):
    ``dpi`` and ``dpi_learned`` on the camera and beacons, ``dpi_radar`` with the radar too,
    ``radar_only`` on the radar alone."""
    mappers = {"dpi": DPIMapper(config), "dpi_radar": DPIMapper(config),
               "radar_only": DPIMapper(config)}
    feeds = [MapperFeed("dpi", mappers["dpi"], BOX, False)]
    if learned:
        mappers["dpi_learned"] = DPIMapper(config)
        feeds.append(MapperFeed("dpi_learned", mappers["dpi_learned"], LEARNED, False))
    feeds += [MapperFeed("dpi_radar", mappers["dpi_radar"], BOX, True),
              MapperFeed("radar_only", mappers["radar_only"], None, True)]
    return mappers, feeds


def _wire_observer(trial: ScenarioTrial, settings: TrialSettings, world: World,
                   camera: ReplayCamera, gimbal: GimbalCamera, rssi_fit: RssiFit,
                   detector: UavDetector, range_model: RangeModel, observer: str,
                   target: str) -> _Observer:
    """The stages of ``observer``, whose gimbal camera watches ``target``."""
    cal_rng = np.random.default_rng([world.seed, 7])
    cal = (CalibrationError.draw(cal_rng, settings.calibration)
           if settings.calibration_error else CalibrationError())
    faults = (FaultInjector(settings.faults, np.random.default_rng([world.seed, 11]))
              if settings.faults is not None else None)
    learned = range_model if range_model.estimator == "learned" else None
    mappers, feeds = _mapper_feeds(learned is not None, settings.mapper)
    models = {BOX: range_model.box_only()}  # the paper's range from the box size
    if learned is not None:
        models[LEARNED] = learned
    features = FeatureStage(models, cal, settings.calibration,
                            np.asarray(gimbal.config.mount_offset, float), settings.sensors,
                            world.config.origin, rssi_fit)
    record = TrialRecord()
    tail = "recording" if settings.record else None  # estimates + log: charged to the recording
    stages = [("render", RenderStage(gimbal, camera, (target,))),
              ("detect", DetectStage(detector)), ("pipeline", features)]
    if faults is not None:
        stages.append(("pipeline", FaultStage(faults, settings.faults.sensor_dropouts)))
    estimators = build_estimators(EstimatorSettings(PAPER_D_IDS[target],
                                                    settings.radar_confirm_hits))
    image_every = max(1, round(settings.camera_hz / settings.record_image_hz))
    fused = tuple(f.name for f in feeds if f.camera is not None)
    stages += [("pipeline", MapperStage(feeds)), (tail, EstimateStage(estimators)),
               (tail, ConsistencyStage(record.consistency, trial.index, PAPER_D_IDS[target],
                                       fused)),
               (tail, TrackLogStage(record.track_log, PAPER_D_IDS[target], "dpi",
                                    mappers["dpi"])),
               (tail, RecordStage(record, trial.index, {d: n for n, d in PAPER_D_IDS.items()},
                                  settings.record, image_every, "dpi"))]
    counted = {n: m for n, m in mappers.items() if n != "radar_only"}
    return _Observer(ObserverPipeline(observer, target, stages), counted, faults, cal, record)


def _counters(obs: _Observer) -> dict[str, int]:
    out = {f"{name}.{k}": v for name, m in obs.counted.items() for k, v in m.counters.items()}
    if obs.faults is not None:
        out.update({f"faults.{k}": v for k, v in obs.faults.counters.items()})
    return out


def replay_world(trial: ScenarioTrial, settings: TrialSettings) -> tuple[World, dict]:
    """The trial's world (:func:`~testbed.experiments.flight.build_world`, with the settings'
    geodetic origin); a vehicle whose trajectory is a :class:`KinematicPath` is placed on it
    every step (:class:`KinematicVehicle`) instead of flying it; one flying a recorded flight
    (:class:`Delayed`) starts at the recording's velocity."""
    if settings.origin is None:
        world, vehicles = build_world(trial)
    else:
        world, vehicles = build_world(trial, WorldConfig(origin=settings.origin))
    for v in trial.vehicles:
        if isinstance(v.trajectory, KinematicPath):
            world.remove(v.name)
            vehicles[v.name] = KinematicVehicle(world, v.airframe, v.name, v.trajectory)
        elif isinstance(v.trajectory, Delayed):  # a recorded flight starts at its own velocity
            pb.resetBaseVelocity(vehicles[v.name].body_id, v.trajectory.initial_velocity.tolist(),
                                 [0.0, 0.0, 0.0], physicsClientId=world.client)
    return world, vehicles


def run_trial(trial: ScenarioTrial, settings: TrialSettings, rssi_fit: RssiFit,
              detector: UavDetector, range_model: RangeModel,
              progress: Callable[[float], None] | None = None) -> TrialOutcome:
    """Replay ``trial``; see the module docstring."""
    wall0 = time.perf_counter()
    stage = dict.fromkeys(STAGES, 0.0)
    world, vehicles = replay_world(trial, settings)
    camera = None
    try:
        sense = SenseStage(paper_sensor_suite(world, vehicles, settings.sensors, world.seed))
        intr = CameraIntrinsics(width=settings.width, height=settings.height)
        gimbal = GimbalCamera(world, OBSERVER, intr, GimbalConfig(mode="look_at", target=TARGET))
        camera = ReplayCamera({n: v.airframe for n, v in vehicles.items() if n != OBSERVER},
                              intr.K, settings.width, settings.height, seed=world.seed)
        observer = _wire_observer(trial, settings, world, camera, gimbal, rssi_fit, detector,
                                  range_model, OBSERVER, TARGET)
        timer = StageTimer(stage)
        probe = (None if settings.fidelity_refs is None else FidelityProbe(
            world, {n: vehicles[n].body_id for n in settings.fidelity_refs},
            settings.fidelity_refs))
        last_t = [0.0]

        def on_epoch(t: float) -> None:
            states = {n: v.state() for n, v in vehicles.items()}
            obs = timer.run("sensors", sense, t, states)
            observer.pipeline.run(timer, t, states, obs)
            if progress is not None:
                progress(t - last_t[0])
                last_t[0] = t

        clock = EpochClock(world)
        clock.every(1.0 / settings.camera_hz, on_epoch, name="camera")
        clock.run(trial.duration)
        stage["physics"] = clock.physics_s
        rec = observer.record
        smoothed = smoothed_rows(rec.track_log, trial.index, observer.counted["dpi"].config)
        rec.rows.extend(smoothed)
        by_t = {t: est - true for (_, t, _, true, est) in smoothed}
        for e in rec.log:  # the recording plots the smoothed error beside the causal ones
            if round(e.t, 6) in by_t:
                e.errors[OFFLINE_METHODS[0]] = by_t[round(e.t, 6)]
        rec.track_log.clear()  # not needed past the trial (the outcome is pickled)
        return TrialOutcome(trial.index, rec.rows, rec.lrf, stage, world.time,
                            time.perf_counter() - wall0, observer.cal, rec.log,
                            _counters(observer), rec.consistency,
                            None if probe is None else probe.result())
    finally:
        if camera is not None:
            camera.close()
        world.close()
