"""Stages for an observer with a camera rig (:class:`~testbed.sensing.camera_rig.CubeRig`)
instead of one gimbal camera, on the replay's :class:`~testbed.experiments.replay_epoch.Epoch`.

:class:`RigRenderStage` renders every face from the observer's true pose into
``epoch.views`` (:class:`~testbed.experiments.replay_epoch.CameraView`) and lays the faces side
by side in one atlas frame (``epoch.frame``, face 0's pose as ``epoch.pose``); its truth boxes
are moved into atlas pixels (a target seen in two faces has a box in each).
:class:`RigDetectStage` runs the detector on every face: each view keeps its own boxes (the VD
features need the face's pose) and ``epoch.detections`` holds them all in atlas pixels, in view
order — the order of the camera VD P-IDs the feature stage makes from the views.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from detectors.yolo.infer import UavDetector
from testbed.experiments.replay_epoch import CameraView, Epoch
from testbed.sensing.camera_rig import CubeRig
from testbed.sensing.replay_camera import ReplayCamera, ReplayFrame


def _shift(box, du: float) -> tuple[float, float, float, float]:
    return (box[0] + du, box[1], box[2] + du, box[3])


class RigRenderStage:
    """Every face's frame of the vehicles ``subjects`` and their atlas (module docstring);
    ``camera`` renders at the rig's face size and intrinsics."""

    def __init__(self, rig: CubeRig, camera: ReplayCamera, subjects: Sequence[str]):
        self.rig, self.camera, self.subjects = rig, camera, tuple(subjects)

    def __call__(self, epoch: Epoch) -> None:
        own = epoch.states[epoch.observer]
        poses = self.rig.poses(own.position, own.rotation.as_matrix())
        states = {n: epoch.states[n] for n in self.subjects}
        epoch.views = [CameraView(p, self.camera.capture(epoch.t, p, states)) for p in poses]
        W = self.rig.size
        truth = tuple(dataclasses.replace(b, box=_shift(b.box, k * W))
                      for k, v in enumerate(epoch.views) for b in v.frame.truth)
        boxed = {b.name for b in truth}
        hidden = tuple(sorted({n for v in epoch.views for n in v.frame.hidden} - boxed))
        epoch.pose = poses[0]
        epoch.frame = ReplayFrame(epoch.t, np.hstack([v.frame.rgb for v in epoch.views]),
                                  self.rig.K, poses[0], truth, hidden)


class RigDetectStage:
    """The detector on every face (module docstring)."""

    def __init__(self, detector: UavDetector, face_px: int):
        self.detector, self.face_px = detector, int(face_px)

    def __call__(self, epoch: Epoch) -> None:
        epoch.detections = []
        for k, view in enumerate(epoch.views):
            view.detections = self.detector.detect(view.frame.rgb)
            epoch.detections += [dataclasses.replace(d, box=_shift(d.box, k * self.face_px))
                                 for d in view.detections]
