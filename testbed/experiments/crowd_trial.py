"""One crowd trial, end to end: N targets in front of one observer, rendered, detected, mapped.

Per camera epoch (``camera_hz``) the sensor suite observes every vehicle (standalone GNSS and
beacons over the radio channel from every target, RTK GNSS on the observer; no radar, no LRF),
then the observer's stages run on an :class:`~testbed.experiments.replay_epoch.Epoch` — the
replay's own stages (:mod:`testbed.experiments.replay_stages`) wherever the job is the same:

render (:class:`RenderStage`: the gimbal pose and a :class:`ReplayCamera` frame of every
target, nearer targets hiding farther ones) → detect (the shipped detector) → features
(:class:`FeatureStage`: camera VD P-IDs with the box-size range through the believed
calibration, beacon AD P-IDs with RSSI ranges) → mapper (:class:`MapperStage`: the observer's
own DPIMapper on the camera's VD P-IDs and the beacons, K = N neighbours) → pointing
(:class:`~testbed.experiments.crowd_stages.CentroidPointing`: where the gimbal looks next) →
record (:class:`~testbed.experiments.crowd_stages.CrowdRecordStage`).

The metrics are computed afterwards from the records (:mod:`testbed.experiments.crowd_metrics`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from detectors.colour_confusion import ColourConfusion
from detectors.vd_features import CalibrationError, CalibrationSigma, RangeModel
from detectors.yolo.infer import UavDetector
from pipeline.mapper import DPIMapper
from pipeline.mapper_config import MapperConfig
from testbed.errors import ConfigError
from testbed.experiments.clock import EpochClock
from testbed.experiments.crowd_scenario import CrowdTrial
from testbed.experiments.crowd_stages import CentroidPointing, CrowdEpoch, CrowdRecordStage
from testbed.experiments.flight import disable_vehicle_contacts
from testbed.experiments.replay_epoch import LEARNED
from testbed.experiments.replay_stages import (
    DetectStage,
    FeatureStage,
    MapperFeed,
    MapperStage,
    ObserverPipeline,
    RenderStage,
    SenseStage,
    StageTimer,
)
from testbed.experiments.rig_stages import RigDetectStage, RigRenderStage
from testbed.io.geodesy import GeodeticOrigin
from testbed.sensing.camera import CameraIntrinsics
from testbed.sensing.camera_rig import CubeRig
from testbed.sensing.gimbal import GimbalCamera
from testbed.sensing.replay_camera import ReplayCamera
from testbed.sensing.rssi_ranging import RssiFit
from testbed.sensing.suite import SensorsConfig, SensorSuite, vehicle_sensors
from testbed.sim.kinematic import KinematicPath, KinematicVehicle
from testbed.sim.world import World, WorldConfig

STAGES = ("physics", "render", "detect", "sensors", "pipeline")
MAPPER = "dpi"


@dataclasses.dataclass(frozen=True)
class CrowdSettings:
    """What a trial worker needs (picklable). ``aim``: where the gimbal looks before the first
    beacon (ENU m; the box's centre)."""

    aim: tuple[float, float, float]
    camera_hz: float = 10.0
    width: int = 640
    height: int = 480
    sensors: SensorsConfig = dataclasses.field(default_factory=SensorsConfig)
    calibration: CalibrationSigma = dataclasses.field(default_factory=CalibrationSigma)
    calibration_error: bool = True
    origin: GeodeticOrigin | None = None  # the world's geodetic origin (None: the default)
    record: bool = False  # keep JPEGs of the frames for the recording
    record_image_hz: float = 2.0
    range_estimator: str = LEARNED  # the camera's range: "learned" (the range head) or "box"
    colour: ColourConfusion | None = None  # the camera colour label's measured confusion
    mapper: MapperConfig = dataclasses.field(default_factory=lambda: crowd_mapper_config())
    rig: str = "gimbal"  # "gimbal" (the H20-like camera) or "omni" (a CubeRig)
    rig_size: int = 640  # the omni rig's face size (px)


def crowd_mapper_config() -> MapperConfig:
    """The observer's mapper with many neighbours in view: BIM reads the full covariances (a
    camera point is sharp across the line of sight, loose along it) and keeps pairs outside
    the χ²₃ position gate of probability 0.9999 (the beacon fusion gate's) out of BIM."""
    return MapperConfig(bim_position_gate=0.9999, bim_covariance="full")


@dataclasses.dataclass
class CrowdOutcome:
    """Everything a trial produced: the epoch records, wall seconds per stage, simulated and
    wall seconds, the calibration error drawn, the mapper's counters, the camera frames."""

    index: int
    seed: int
    targets: tuple[str, ...]
    airframes: tuple[str, ...]
    d_ids: tuple[str, ...]
    epochs: list[CrowdEpoch]
    stage_s: dict[str, float]
    sim_s: float
    wall_s: float
    calibration: CalibrationError
    counters: dict[str, int]
    frames: int


def crowd_sensor_suite(world, vehicles: dict, trial: CrowdTrial, config: SensorsConfig,
                       seed: int) -> SensorSuite:
    """The observer flies RTK GNSS; every vehicle beacons (targets on standalone GNSS)."""
    specs = [vehicle_sensors(vehicles[n], trial.d_ids[n], rtk=(n == trial.observer))
             for n in (trial.observer, *trial.targets)]
    return SensorSuite(specs, config, seed, world)


def crowd_world(trial: CrowdTrial, settings: CrowdSettings) -> tuple[World, dict]:
    """A fresh world seeded from ``(trial.seed, trial.index)`` as every trial's
    (:func:`~testbed.experiments.flight.build_world`), with every vehicle placed on its path
    (:class:`~testbed.sim.kinematic.KinematicVehicle`) and stepped once per camera frame: with
    no body under flight control a finer physics step changes nothing but the cost (placing
    N bodies 240 times a second costs about 1 s per simulated second at N = 8)."""
    config = WorldConfig(physics_hz=settings.camera_hz,
                         **({} if settings.origin is None else {"origin": settings.origin}))
    seed = int(np.random.SeedSequence((trial.seed, trial.index)).generate_state(1)[0])
    world = World(config, seed=seed)
    vehicles = {}
    for v in trial.vehicles:
        path = v.trajectory if isinstance(v.trajectory, KinematicPath) else KinematicPath(
            v.trajectory)
        vehicles[v.name] = KinematicVehicle(world, v.airframe, v.name, path)
    disable_vehicle_contacts(world, [v.body_id for v in vehicles.values()])
    return world, vehicles


def run_crowd_trial(trial: CrowdTrial, settings: CrowdSettings, rssi_fit: RssiFit,
                    detector: UavDetector, range_model: RangeModel,
                    progress: Callable[[float], None] | None = None) -> CrowdOutcome:
    """Fly ``trial``; see the module docstring."""
    wall0 = time.perf_counter()
    stage = dict.fromkeys(STAGES, 0.0)
    world, vehicles = crowd_world(trial, settings)
    camera = None
    try:
        targets = trial.targets
        sense = SenseStage(crowd_sensor_suite(world, vehicles, trial, settings.sensors,
                                              world.seed))
        intr = CameraIntrinsics(width=settings.width, height=settings.height)
        gimbal = GimbalCamera(world, trial.observer, intr)
        mount = np.asarray(gimbal.config.mount_offset, float)
        rig = CubeRig(settings.rig_size, tuple(mount)) if settings.rig == "omni" else None
        airframes = {n: vehicles[n].airframe for n in targets}
        camera = (ReplayCamera(airframes, intr.K, settings.width, settings.height,
                               seed=world.seed) if rig is None else
                  ReplayCamera(airframes, rig.K, rig.size, rig.size, seed=world.seed))
        cal = (CalibrationError.draw(np.random.default_rng([world.seed, 7]), settings.calibration)
               if settings.calibration_error else CalibrationError())
        mapper = DPIMapper(settings.mapper)
        key = settings.range_estimator
        if key == LEARNED and range_model.head is None:
            raise ConfigError("--range learned: the range model has no learned head")
        model = range_model if key == LEARNED else range_model.box_only()
        features = FeatureStage({key: model}, cal, settings.calibration, mount,
                                settings.sensors, world.config.origin, rssi_fit, settings.colour)
        period = 1.0 / settings.camera_hz
        image_every = (max(1, round(settings.camera_hz / settings.record_image_hz))
                       if settings.record else 0)
        log: list[CrowdEpoch] = []
        if rig is None:
            look = [("render", RenderStage(gimbal, camera, targets)),
                    ("detect", DetectStage(detector))]
            point = [("pipeline", CentroidPointing(gimbal, np.asarray(settings.aim, float),
                                                   period, trial.d_ids[trial.observer]))]
        else:  # the rig is fixed to the body: nothing to point
            look = [("render", RigRenderStage(rig, camera, targets)),
                    ("detect", RigDetectStage(detector, rig.size))]
            point = []
        stages = [*look, ("pipeline", features),
                  ("pipeline", MapperStage([MapperFeed(MAPPER, mapper, key, False)])), *point,
                  ("pipeline", CrowdRecordStage(log, targets, MAPPER, image_every, key, rig,
                                                mapper))]
        pipeline = ObserverPipeline(trial.observer, None, stages)
        timer = StageTimer(stage)
        last_t = [0.0]

        def on_epoch(t: float) -> None:
            states = {n: v.state() for n, v in vehicles.items()}
            obs = timer.run("sensors", sense, t, states)
            pipeline.run(timer, t, states, obs)
            if progress is not None:
                progress(t - last_t[0])
                last_t[0] = t

        clock = EpochClock(world)
        clock.every(period, on_epoch, name="camera")
        clock.run(trial.duration)
        stage["physics"] = clock.physics_s
        return CrowdOutcome(trial.index, trial.seed, targets,
                            tuple(trial.airframe(n) for n in targets),
                            tuple(trial.d_ids[n] for n in targets), log, stage, world.time,
                            time.perf_counter() - wall0, cal, dict(mapper.counters), len(log))
    finally:
        if camera is not None:
            camera.close()
        world.close()
