"""The crowd's sensing profile on hand-made epochs: recall by range, false alarms and their
persistence, merged boxes, range and bearing errors and the range error's autocorrelation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from testbed.experiments.crowd_profile import measure_profile
from testbed.experiments.crowd_stages import CrowdEpoch

CAM = np.zeros(3)


@dataclasses.dataclass
class _Outcome:
    epochs: list
    airframes: tuple = ("quad", "hex")
    seed: int = 0
    index: int = 0


def _epoch(t, dets, measured, colours=("black", "black")):
    """Target 0 at 30 m east (pixel 100, 100), target 1 at 60 m north (pixel 400, 100)."""
    pos = np.array([[30.0, 0.0, 0.0], [0.0, 60.0, 0.0]])
    return CrowdEpoch(
        t=t, observer=CAM, own=CAM, positions=pos, pixels=np.array([[100.0, 100], [400, 100]]),
        visible=np.ones(2), in_frame=np.ones(2, bool), occluded=np.zeros(2, bool), tracks=(),
        detections=tuple(dets), truth_boxes=(((95, 95, 105, 105), "a"),
                                             ((395, 95, 405, 105), "b")),
        cam_position=CAM, colours=tuple(colours[:len(dets)]), measured=tuple(measured))


def test_profile_counts_and_errors():
    """Target 0 is boxed every frame with a range 10 % long and a 0.5° bearing error; target 1
    is boxed in every other frame, labelled wrongly; one false alarm sits still for 6 frames
    then vanishes; the last frame has one box over both targets (merged)."""
    epochs = []
    az_err = np.radians(0.5)
    for k in range(12):
        dets, meas = [((95, 95, 105, 105), "quad")], [(33.0, az_err, 0.0)]
        if k % 2 == 0:
            dets.append(((395, 95, 405, 105), "quad"))
            meas.append((60.0, np.pi / 2, 0.0))
        if k < 6:
            dets.append(((300, 300, 310, 310), "quad"))
            meas.append((50.0, 0.0, 0.0))
        epochs.append(_epoch(0.1 * k, dets, meas))
    epochs.append(_epoch(1.2, [((90, 90, 410, 110), "quad")], [(40.0, 0.0, 0.0)]))
    p = measure_profile([_Outcome(epochs)], {"quad": "quad", "hex": "hex"},
                        {"quad": "black", "hex": "black"}, camera_hz=10.0)
    rec = {tuple(b["range_m"]): b for b in p["recall_by_range"]}
    assert rec[(20.0, 40.0)]["recall"] == pytest.approx(1.0)
    assert rec[(40.0, 80.0)]["recall"] == pytest.approx(7 / 13)  # 6 of 12, + the merged box
    assert p["false_positives_per_frame"] == pytest.approx(6 / 13)
    fa = p["false_alarm_persistence"]
    assert fa["chains"] == 1 and fa["mean_chain_frames"] == pytest.approx(6)
    assert fa["share_in_chains_of_5_or_more"] == pytest.approx(1.0)
    assert p["merged_box_rate"] == pytest.approx(1 / (12 + 6 + 6 + 1))
    # single detections: 12 of target 0 (quad, right type) and 6 of target 1 (hex, read quad)
    assert p["class_accuracy"] == pytest.approx(12 / 18)
    err = p["vd_errors_with_calibration_error"]["by_range_m"]
    assert err["20-40"]["range_rel_error_median"] == pytest.approx(0.1)
    assert err["20-40"]["bearing_error_deg_median"] == pytest.approx(0.5, rel=1e-6)
    assert err["40-80"]["range_rel_error_median"] == pytest.approx(0.0, abs=1e-12)
    # target 0's ln error is constant: raw autocorrelation 1, nothing left once demeaned
    ac = p["range_error_autocorrelation"]
    assert ac["raw"][0] == pytest.approx(1.0)
    assert p["extrapolated_bins"] == [[3.0, 10.0], [10.0, 20.0]]


def test_swarm_reads_the_profile(tmp_path):
    """The EC study's camera takes the profile's recall, false alarms, class accuracy and
    errors (CameraPerformance.from_eval: σ_ln = median / 0.6745, bearing σ = median / 1.1774)."""
    import json

    from testbed.swarm.sensing import CameraPerformance

    epochs = [_epoch(0.1 * k, [((95, 95, 105, 105), "quad")], [(33.0, 0.0, 0.0)])
              for k in range(5)]
    p = measure_profile([_Outcome(epochs)], {"quad": "quad", "hex": "hex"},
                        {"quad": "black", "hex": "black"}, camera_hz=10.0)
    path = tmp_path / "vd_profile.json"
    path.write_text(json.dumps(p))
    cam = CameraPerformance.from_eval(path)
    assert cam.recall == tuple(b["recall"] for b in p["recall_by_range"])
    assert cam.sigma_ln == pytest.approx(0.1 / 0.6745)
    assert cam.false_positives_per_frame == 0.0


def test_the_sweep_takes_the_measured_colour_accuracy(tmp_path):
    import json

    from testbed.swarm.sensing import SensingConfig
    from testbed.swarm.sweep import SweepError, SweepSpec

    epochs = [_epoch(0.1 * k, [((95, 95, 105, 105), "quad")], [(33.0, 0.0, 0.0)],
                     colours=("grey",)) for k in range(5)]
    p = measure_profile([_Outcome(epochs)], {"quad": "quad", "hex": "hex"},
                        {"quad": "black", "hex": "black"}, camera_hz=10.0)
    assert p["colour_accuracy"] == 0.0  # every label "grey" for a black target
    path = tmp_path / "vd_profile.json"
    path.write_text(json.dumps(p))
    spec = SweepSpec(uavs=(20,), max_speeds=(20.0,), runs=1, detector_eval=str(path))
    assert spec.sensing_config().colour_accuracy == 0.0
    del p["colour_accuracy"]
    path.write_text(json.dumps(p))
    assert spec.sensing_config().colour_accuracy == SensingConfig().colour_accuracy
    p["colour_accuracy"] = 1.5
    path.write_text(json.dumps(p))
    with pytest.raises(SweepError, match="colour_accuracy"):
        spec.sensing_config()
