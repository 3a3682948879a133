"""What one observer saw and made of it at one camera epoch of the replay.

An :class:`Epoch` is created per observer and epoch with the true states, then filled by the
stages of :mod:`testbed.experiments.replay_stages` in order (sensing, camera frame, detections,
P-IDs, tracks, range estimates); the estimators of :mod:`testbed.experiments.replay_estimators`
read it. Nothing in it is specific to one pair of vehicles: the scenario wiring names the
``observer`` and its ``target``.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from detectors.vd_features import VDFeatures
from detectors.yolo.infer import Detection
from pipeline.pids import ADPID, VDPID, ObserverState
from testbed.sensing.camera import CameraPose
from testbed.sensing.replay_camera import ReplayFrame
from testbed.sensing.suite import EpochObservations
from testbed.sim.state import VehicleState

if TYPE_CHECKING:  # the mapper's track record, for annotations only
    from pipeline.mapper import Track

#: The VD P-IDs' range estimators: the box-size model (the paper's) and the learned range head.
BOX, LEARNED = "box", "learned"


@dataclasses.dataclass
class CameraView:
    """One camera of a rig at an epoch: its ``pose``, ``frame`` and the detector's boxes."""

    pose: CameraPose
    frame: ReplayFrame
    detections: list[Detection] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class Epoch:
    """One observer's inputs and products at time ``t`` (world ENU).

    ``truth``: the true observer–target range. ``own``: the observer's own position (its GNSS
    fix), from which every range estimate is measured. ``vd_pids``/``vd_features``: the camera's
    VD P-IDs and their features per range estimator (:data:`BOX`, :data:`LEARNED`). ``tracks``:
    each mapper's tracks after this epoch's updates, by mapper name (absent: not updated).
    ``estimates``: (method, range) in the order the estimators gave them. ``views``: with a
    camera rig, every camera's pose, frame and boxes (empty: the one camera of ``pose``,
    ``frame`` and ``detections``); :meth:`camera_views` gives them either way.
    """

    t: float
    observer: str
    target: str | None  # None: no single target (a crowd)
    states: dict[str, VehicleState]
    truth: float
    obs: EpochObservations | None = None
    pose: CameraPose | None = None
    frame: ReplayFrame | None = None
    detections: list[Detection] = dataclasses.field(default_factory=list)
    own: np.ndarray | None = None
    cam_obs: ObserverState | None = None
    radar_obs: ObserverState | None = None
    vd_pids: dict[str, list[VDPID]] = dataclasses.field(default_factory=dict)
    vd_features: dict[str, list[VDFeatures]] = dataclasses.field(default_factory=dict)
    ad_pids: list[ADPID] = dataclasses.field(default_factory=list)
    radar_pids: list[VDPID] = dataclasses.field(default_factory=list)
    tracks: dict[str, list[Track]] = dataclasses.field(default_factory=dict)
    estimates: list[tuple[str, float]] = dataclasses.field(default_factory=list)
    views: list[CameraView] = dataclasses.field(default_factory=list)

    def camera_views(self) -> list[CameraView]:
        """The rig's views, or the one camera's as a single view."""
        return self.views or [CameraView(self.pose, self.frame, self.detections)]
