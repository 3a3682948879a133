"""The crowd's own stages, run after the replay's shared ones on each
:class:`~testbed.experiments.replay_epoch.Epoch`: where the gimbal looks next, and what each
epoch leaves for the metrics.

Pointing rule (:class:`CentroidPointing`): the gimbal looks at the centroid of the crowd as the
observer hears it — the latest beacon position of every neighbour heard in the last
``timeout`` s, each moved on to the next frame's time with its beacon velocity. Before any beacon
it looks at ``start`` (the box's centre). It needs no truth, only what the radio brought, and it
moves the view smoothly (the centroid of N slowly moving points).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.kalman import ConstantVelocity
from pipeline.mapper import DPIMapper
from testbed.experiments.replay_epoch import Epoch
from testbed.experiments.replay_stages import encode_jpeg
from testbed.sensing.camera_rig import CubeRig
from testbed.sensing.gimbal import GimbalCamera
from testbed.swarm.selection import beacon_gaussian


class CentroidPointing:
    """Points ``gimbal`` at the heard crowd's centroid for the next frame (module docstring);
    ``period``: s between frames; ``own``: the observer's D-ID (its own beacons are not heard
    anyway, but an echo must not pull the view)."""

    def __init__(self, gimbal: GimbalCamera, start: np.ndarray, period: float, own: str,
                 timeout: float = 3.0):
        self.gimbal, self.period, self.own, self.timeout = gimbal, float(period), own, timeout
        self.latest: dict[str, tuple[float, np.ndarray, np.ndarray]] = {}
        gimbal.point_at(np.asarray(start, float))

    def __call__(self, epoch: Epoch) -> None:
        for a in epoch.ad_pids:
            if a.d_id != self.own:
                self.latest[a.d_id] = (a.t, np.asarray(a.position, float),
                                       np.asarray(a.velocity, float))
        t_next = epoch.t + self.period
        ahead = [p + v * (t_next - t) for t, p, v in self.latest.values()
                 if epoch.t - t <= self.timeout]
        if ahead:
            self.gimbal.point_at(np.mean(ahead, axis=0))


@dataclasses.dataclass(frozen=True)
class TrackRecord:
    """One mapper track at an epoch: P-ID, D-ID (None: unmapped), position (3,) ENU m, hits,
    the detection that updated it at this epoch (its index; None: coasting), its velocity
    (3,) ENU m/s, position covariance (3, 3) m² and state covariance (6, 6) (position,
    velocity)."""

    p_id: int
    d_id: str | None
    position: np.ndarray
    hits: int
    vd_index: int | None = None
    velocity: np.ndarray | None = None
    position_cov: np.ndarray | None = None
    state_cov: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class HeardNeighbour:
    """A neighbour known only by its latest beacon, as an EC sender would judge it at the
    epoch: its D-ID, the beacon's age [s], and the beacon's position and velocity moved on to
    the epoch (``state`` (6,) ENU [m, m/s]) with their error as the sender sees it
    (``state_cov`` (6, 6): the beacon's whole GNSS error plus the sender's own GNSS bias,
    predicted with the tracks' white-acceleration model,
    :func:`~testbed.swarm.selection.beacon_gaussian`)."""

    d_id: str
    age: float
    state: np.ndarray
    state_cov: np.ndarray


@dataclasses.dataclass(frozen=True)
class CrowdEpoch:
    """What one camera epoch leaves for the metrics (world ENU m; targets in trial order).

    ``observer``: the observer's true position; ``own``: its GNSS fix (ranges are measured from
    it, as in the replay). Per target: ``positions`` (N, 3), ``pixels`` (N, 2) projected centre
    in the true camera (NaN behind it), ``visible`` (N,) visible fraction (0 without a box),
    ``in_frame`` (N,) a box or hidden entirely by a nearer target, ``occluded`` (N,) partly or
    wholly hidden by a nearer target. ``tracks``: the mapper's tracks after the epoch;
    ``detections``: the detector's boxes (x0, y0, x1, y1) px with class names. For the
    recording: ``truth_boxes`` (box, vehicle name), the camera pose (``cam_position``,
    ``cam_rotation`` camera→world in OpenCV axes), ``K`` and, every few frames, ``jpeg``.
    ``colours``: the camera's colour label of each detection (detection order); ``measured``:
    its VD P-ID's range (m), azimuth and elevation (rad) from the believed camera centre.
    ``velocities`` (N, 3): the targets' true velocities; ``own_velocity`` and ``heading``: the
    observer's own state as its mapper knew it (its fix's velocity, its heading, rad). With a
    camera rig, pixels and boxes are in the rig's atlas and ``K`` is None. ``heard``: the
    neighbours the mapper only hears after the epoch (:meth:`~pipeline.mapper.DPIMapper
    .ad_only`)."""

    t: float
    observer: np.ndarray
    own: np.ndarray
    positions: np.ndarray
    pixels: np.ndarray
    visible: np.ndarray
    in_frame: np.ndarray
    occluded: np.ndarray
    tracks: tuple[TrackRecord, ...]
    detections: tuple[tuple[tuple[float, ...], str], ...]
    truth_boxes: tuple[tuple[tuple[float, ...], str], ...] = ()
    cam_position: np.ndarray | None = None
    cam_rotation: np.ndarray | None = None
    K: np.ndarray | None = None
    jpeg: bytes | None = None
    colours: tuple[str, ...] = ()
    measured: tuple[tuple[float, float, float], ...] = ()
    velocities: np.ndarray | None = None
    own_velocity: np.ndarray | None = None
    heading: float = 0.0
    heard: tuple[HeardNeighbour, ...] = ()


def project(K: np.ndarray, R_wc: np.ndarray, cam: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Pixel (u, v) of each world point (M, 3) through the pinhole (K, camera→world rotation
    R_wc in OpenCV axes, centre cam); NaN for points behind the camera."""
    p = (np.asarray(points, float) - cam) @ R_wc
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p @ K.T)[:, :2] / p[:, 2:3]
    uv[p[:, 2] <= 0] = np.nan
    return uv


class CrowdRecordStage:
    """Appends a :class:`CrowdEpoch` of mapper ``mapper``'s tracks to ``log``, with a JPEG of
    every ``image_every``-th frame (0: none); the colour labels are those of the camera's VD
    P-IDs of range model ``camera``. ``source``: that mapper, whose only-heard neighbours the
    epoch records (None: none recorded)."""

    def __init__(self, log: list[CrowdEpoch], targets: tuple[str, ...], mapper: str,
                 image_every: int = 0, camera: str = "box", rig: CubeRig | None = None,
                 source: DPIMapper | None = None):
        self.log, self.targets, self.mapper = log, tuple(targets), mapper
        self.camera, self.rig, self.source = camera, rig, source
        self.index = {n: i for i, n in enumerate(self.targets)}
        self.image_every = int(image_every)

    def __call__(self, epoch: Epoch) -> None:
        n = len(self.targets)
        frame = epoch.frame
        pos = np.array([epoch.states[name].position for name in self.targets]).reshape(n, 3)
        visible, in_frame, occluded = np.zeros(n), np.zeros(n, bool), np.zeros(n, bool)
        for b in frame.truth:  # a rig may box a target in two faces: keep the better view
            i = self.index[b.name]
            if not in_frame[i] or b.visible_fraction > visible[i]:
                visible[i], occluded[i] = b.visible_fraction, bool(b.occluded_by)
            in_frame[i] = True
        for name in frame.hidden:
            in_frame[self.index[name]] = occluded[self.index[name]] = True
        tracks = tuple(TrackRecord(int(tr.p_id), tr.d_id, np.array(tr.position, float),
                                   int(tr.hits), tr.vd_index, np.array(tr.velocity, float),
                                   np.array(tr.P[:3, :3], float), np.array(tr.P[:6, :6], float))
                       for tr in epoch.tracks.get(self.mapper, []))
        pose = epoch.pose
        if self.rig is None:
            pixels, K = project(frame.K, pose.rotation, pose.position, pos), frame.K
        else:
            pixels, K = self.rig.atlas_pixels([v.pose for v in epoch.views], pos), None
        vel = np.array([epoch.states[name].velocity for name in self.targets]).reshape(n, 3)
        vd = epoch.vd_pids.get(self.camera, ())
        shoot = self.image_every > 0 and len(self.log) % self.image_every == 0
        self.log.append(CrowdEpoch(
            epoch.t, epoch.states[epoch.observer].position.copy(), np.array(epoch.own, float),
            pos, pixels, visible, in_frame, occluded, tracks,
            tuple((tuple(map(float, d.box)), d.class_name) for d in epoch.detections),
            tuple((tuple(b.box), b.name) for b in frame.truth), pose.position.copy(),
            pose.rotation.copy(), K, encode_jpeg(frame.rgb) if shoot else None,
            tuple(p.colour for p in vd), tuple((float(p.polar.r), float(p.polar.theta),
                                                float(p.polar.phi)) for p in vd),
            vel, np.array(epoch.cam_obs.velocity, float), float(epoch.cam_obs.heading),
            self._heard(epoch.t)))

    def _heard(self, t: float) -> tuple[HeardNeighbour, ...]:
        """The source mapper's only-heard neighbours at ``t`` (:class:`HeardNeighbour`)."""
        live = [] if self.source is None else self.source.ad_only(t)
        if not live:
            return ()
        x, P = beacon_gaussian(live, t, np.diag(np.asarray(self.source.own_bias_var, float)),
                               ConstantVelocity(self.source.config.sigma_a))
        return tuple(HeardNeighbour(b.d_id, t - b.t, xi, Pi) for b, xi, Pi
                     in zip(live, x, P, strict=True))
