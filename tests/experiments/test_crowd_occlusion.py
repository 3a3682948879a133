"""The scripted occlusion scene, real pipeline end to end: two same-looking hexacopters cross in
front of the observer, the nearer one hiding the farther; the observer's mapper keeps their
D-IDs through the crossing, or the metrics count the switch — checked against the truth.

320 × 240 frames at 10 Hz for 8 s: the targets are 12–15 m away (≈ 20–27 px across), inside the
shipped detector's training range."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from detectors.vd_features import RangeModel
from detectors.yolo.infer import UavDetector
from testbed.experiments import crowd_metrics as cm
from testbed.experiments.crowd_scenario import crossing_aim, crossing_trial
from testbed.experiments.crowd_trial import CrowdSettings, run_crowd_trial
from testbed.experiments.replay import calibrate_rssi
from testbed.sensing.camera import CameraIntrinsics, CameraPose, yaw_pitch_rotation
from testbed.sensing.replay_camera import ReplayCamera
from testbed.sensing.suite import SensorsConfig
from testbed.sim.airframe import load_airframe
from testbed.sim.state import VehicleState


@pytest.fixture(scope="module")
def outcome():
    trial = crossing_trial(0, 0)
    settings = CrowdSettings(aim=tuple(crossing_aim()), width=320, height=240)
    return run_crowd_trial(trial, settings, calibrate_rssi(SensorsConfig(), 0),
                           UavDetector.load(), RangeModel.load())


def test_the_nearer_target_hides_the_farther_one_while_they_cross(outcome):
    t = np.array([e.t for e in outcome.epochs])
    far_hidden = np.array([e.occluded[1] for e in outcome.epochs])
    near_hidden = np.array([e.occluded[0] for e in outcome.epochs])
    assert far_hidden.any() and not near_hidden.any()  # t01 is nearer: only t02 is covered
    assert np.all(np.abs(t[far_hidden] - 4.0) < 1.0)  # around the crossing at half time
    assert min(e.visible[1] for e in outcome.epochs) < 0.7
    # the gimbal looks at the heard crowd: both are in view once both have been heard
    assert all(e.in_frame.all() for e in outcome.epochs if e.t >= 1.5)


def _truth_holder_on(e, d_id):
    """Independent of the metrics module: the target the track holding ``d_id`` is paired with
    when tracks and targets are paired one to one (CLEAR-MOT: at most one track per target),
    by brute force over every pairing within the targets' gates — the most pairs, then the
    least total distance. None without holder, -1 when the holder is paired with no target
    (a second track on a target, or on none). Both targets are in view from 1.5 s on, which
    the rows start after, so every target takes part."""
    held = [i for i, tr in enumerate(e.tracks) if tr.d_id == d_id]
    if not held:
        return None
    h = max(held, key=lambda i: e.tracks[i].hits)
    pos = np.array([tr.position for tr in e.tracks])
    d = np.linalg.norm(e.positions[:, None, :] - pos[None, :, :], axis=2)  # (targets, tracks)
    gate = cm.gates(e)
    best, best_key = {}, None
    choices = [[None] + [j for j in range(len(e.tracks)) if d[k, j] <= gate[k]]
               for k in range(len(e.positions))]
    for pick in itertools.product(*choices):
        used = [j for j in pick if j is not None]
        if len(used) != len(set(used)):
            continue
        key = (-len(used), sum(d[k, j] for k, j in enumerate(pick) if j is not None))
        if best_key is None or key < best_key:
            best, best_key = {j: k for k, j in enumerate(pick) if j is not None}, key
    return best.get(h, -1)


def test_the_d_ids_are_kept_through_the_crossing_or_the_switch_is_counted(outcome):
    rows = cm.mapping_rows(0, outcome.epochs, outcome.targets, outcome.d_ids,
                           outcome.airframes, 320)
    by_t = {round(e.t, 6): e for e in outcome.epochs}
    assert rows and {r.t for r in rows} >= {2.0, 4.0, 6.0, 8.0}
    for r in rows:  # every verdict agrees with the truth
        k = outcome.targets.index(r.vehicle)
        on = _truth_holder_on(by_t[r.t], r.d_id)
        want = "unmapped" if on is None else ("correct" if on == k else "wrong")
        assert r.verdict == want, (r.t, r.vehicle)
    summary = cm.mapping_summary(rows, [cm.first_entries(outcome.epochs, outcome.targets)])
    swapped = any(r.verdict == "wrong" and r.on for r in rows)
    if swapped:  # a swap at the crossing is counted, and blamed on it
        assert summary["wrong_onsets"] >= 1
        assert summary["wrong_causes"]["occlusion"] + summary["wrong_causes"]["look_alike"] >= 1
    else:  # kept: every eligible epoch after the crossing is correct
        after = [r for r in rows if r.t > 5.0]
        assert after and all(r.verdict == "correct" for r in after)
        # never on the other drone; during the crossing a D-ID's track may drift off its
        # target (on no target: clutter) or hand the D-ID to a new track born on it, and every
        # such hand-over is counted
        assert all(r.on == "" and r.cause == "clutter" for r in rows if r.verdict == "wrong")
        handovers, last = 0, {}
        for r in rows:
            prev = last.get(r.vehicle)
            if prev is not None and r.holder >= 0 and prev.holder >= 0 and r.holder != prev.holder:
                handovers += 1
            last[r.vehicle] = r
        assert summary["did_switches"] == handovers


def test_the_mapped_ranges_are_those_of_the_right_targets(outcome):
    rows = cm.mapping_rows(0, outcome.epochs, outcome.targets, outcome.d_ids,
                           outcome.airframes, 320)
    ok = np.array([r.range_est - r.range_true for r in rows if r.verdict == "correct"])
    # the two targets' ranges differ by 3 m; the box-size range at 12–16 m errs by ≈ 5 %
    # (0.6–0.8 m): a swapped pair would show a 3 m error, a right one stays well under 2 m
    assert ok.size and np.percentile(np.abs(ok), 90) < 2.0


def _state(name: str, x: float, y: float = 0.0) -> VehicleState:
    return VehicleState(name, 0.0, np.array([x, y, 0.0]), np.zeros(3),
                        np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3))


def test_the_camera_names_a_target_hidden_entirely_and_who_covers_a_partly_hidden_one():
    hexa = load_airframe("zf_f1200")
    cam = ReplayCamera({"near": hexa, "far": hexa}, CameraIntrinsics(320, 240).K, 320, 240,
                       seed=0)
    pose = CameraPose(np.zeros(3), yaw_pitch_rotation(0.0, 0.0))  # looking east, level
    try:
        alone = cam.capture(0.0, pose, {"near": _state("near", 5.0)})
        # 40 m behind on the same line of sight, the far hex (≈ 10 px) is inside the near
        # one's silhouette (≈ 67 px): no box for it, the frame names it hidden
        behind = cam.capture(0.0, pose, {"near": _state("near", 5.0),
                                         "far": _state("far", 40.0)})
        assert [b.name for b in behind.truth] == ["near"] and behind.hidden == ("far",)
        assert behind.truth[0].box == alone.truth[0].box and behind.truth[0].occluded_by == ()
        # on the line of sight a quarter of the near one's span (0.44 m at 5 m) off its centre,
        # the far one (1.76 m sideways at 20 m) is partly covered: a box, a visible fraction
        # below 1, the coverer named
        side = cam.capture(0.0, pose, {"near": _state("near", 5.0),
                                       "far": _state("far", 20.0, 0.44 * 4)})
        far = next(b for b in side.truth if b.name == "far")
        assert side.hidden == () and far.occluded_by == ("near",)
        assert 0.0 < far.visible_fraction < 1.0
        clear = cam.capture(0.0, pose, {"far": _state("far", 20.0, 0.44 * 4)})
        assert clear.truth[0].visible_fraction == pytest.approx(1.0)
    finally:
        cam.close()
