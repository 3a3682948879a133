"""The crowd's scores on hand-made epochs: motmetrics wired to the tracks and the truth, the
truth set's grace, and the mapping verdicts and their causes."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.experiments import crowd_metrics as cm
from testbed.experiments.crowd_stages import CrowdEpoch, TrackRecord

D_IDS = ("10.0.0.2", "10.0.0.3")
TARGETS = ("t01", "t02")


def epoch(t, positions, tracks, in_frame=(True, True), occluded=(False, False),
          pixels=((100.0, 100.0), (400.0, 100.0))):
    """Targets 20 m ahead of an observer at the origin (gate 3 m); ``tracks``: (p_id, d_id,
    position) triples."""
    pos = np.asarray(positions, float)
    return CrowdEpoch(
        t=t, observer=np.zeros(3), own=np.zeros(3), positions=pos,
        pixels=np.asarray(pixels, float), visible=np.where(in_frame, 1.0, 0.0),
        in_frame=np.asarray(in_frame, bool), occluded=np.asarray(occluded, bool),
        tracks=tuple(TrackRecord(p, d, np.asarray(x, float), 10) for p, d, x in tracks),
        detections=())


A, B = [20.0, -5.0, 0.0], [20.0, 5.0, 0.0]


def two_objects_one_switch():
    """Track 1 follows t01 for 5 epochs, then dies and track 3 takes t01 over; track 2 follows
    t02 throughout: exactly one identity switch (t01: 1 → 3)."""
    out = []
    for k in range(10):
        first = 1 if k < 5 else 3
        out.append(epoch(0.1 * k, [A, B], [(first, D_IDS[0], A), (2, D_IDS[1], B)]))
    return out


def test_motmetrics_counts_the_one_switch_and_the_identity_scores():
    acc = cm.mot_accumulator(two_objects_one_switch(), D_IDS, "p_id")
    s = cm.mot_summary([acc], ["x"])["x"]
    assert s["num_switches"] == 1
    assert (s["num_misses"], s["num_false_positives"], s["num_objects"]) == (0, 0, 20)
    assert s["mota"] == pytest.approx(1 - 1 / 20)  # 1 − (FN + FP + IDSW) / GT
    # IDF1: t01 matches one hypothesis for 5 of its 10 frames, t02 all 10: IDTP = 15 of 20
    assert s["idf1"] == pytest.approx(15 / 20)
    assert s["motp"] == pytest.approx(0.0)


def test_d_id_labels_see_no_switch_when_the_new_track_keeps_the_d_id():
    acc = cm.mot_accumulator(two_objects_one_switch(), D_IDS, "d_id")
    s = cm.mot_summary([acc], ["x"])["x"]
    assert s["num_switches"] == 0 and s["idf1"] == pytest.approx(1.0)


def test_a_track_beyond_the_gate_is_a_miss_and_a_false_positive():
    far = [20.0, -5.0, 3.5]  # 3.5 m from t01; its gate at 20.6 m is max(3, 0.15 · 20.6) = 3.09
    acc = cm.mot_accumulator([epoch(0.0, [A, B], [(1, None, far), (2, None, B)])], D_IDS)
    s = cm.mot_summary([acc], ["x"])["x"]
    assert (s["num_misses"], s["num_false_positives"]) == (1, 1)


def test_the_truth_set_keeps_a_target_for_the_grace_after_it_left_the_frame():
    eps = [epoch(0.1 * k, [A, B], [], in_frame=(True, k < 3)) for k in range(20)]
    sets = cm.truth_sets(eps)
    last_frame = 0.2
    for e, s in zip(eps, sets, strict=True):
        assert s[0]
        assert s[1] == (e.t <= last_frame + cm.GRACE_S + 1e-9)


def test_mapping_verdicts_and_causes():
    # 3 s in view; the D-IDs are swapped from 2.5 s on, during an occlusion of t02 at 2.4 s
    eps = []
    for k in range(31):
        t = 0.1 * k
        swap = t >= 2.5 - 1e-9
        tracks = [(1, D_IDS[1] if swap else D_IDS[0], A), (2, D_IDS[0] if swap else D_IDS[1], B)]
        eps.append(epoch(t, [A, B], tracks, occluded=(False, abs(t - 2.4) < 1e-9)))
    rows = cm.mapping_rows(0, eps, TARGETS, D_IDS, ("m300", "m300"), 640)
    assert rows[0].t == pytest.approx(cm.SEEN_S)  # eligible after 2 s in view
    verdict = {(r.t, r.vehicle): (r.verdict, r.cause) for r in rows}
    assert verdict[(2.4, "t01")] == ("correct", "")
    assert verdict[(2.5, "t01")] == ("wrong", "occlusion")
    summary = cm.mapping_summary(rows, [cm.first_entries(eps, TARGETS)])
    assert summary["counts"] == {"correct": 10, "wrong": 12, "unmapped": 0}
    assert summary["did_switches"] == 2  # each D-ID moved to the other track once
    assert summary["time_to_first_correct_s"]["p50"] == pytest.approx(2.0)
    # without the occlusion, same-looking targets 300 px apart are "other", 30 px "look_alike"
    far = [epoch(e.t, [A, B], [(tr.p_id, tr.d_id, tr.position) for tr in e.tracks]) for e in eps]
    assert {r.cause for r in cm.mapping_rows(0, far, TARGETS, D_IDS, ("m300", "m300"), 640)
            if r.verdict == "wrong"} == {"other"}
    near = [epoch(e.t, [A, B], [(tr.p_id, tr.d_id, tr.position) for tr in e.tracks],
                  pixels=((100.0, 100.0), (130.0, 100.0))) for e in eps]
    assert {r.cause for r in cm.mapping_rows(0, near, TARGETS, D_IDS, ("m300", "m300"), 640)
            if r.verdict == "wrong"} == {"look_alike"}
    assert {r.cause for r in cm.mapping_rows(0, near, TARGETS, D_IDS, ("m300", "zf_f1200"), 640)
            if r.verdict == "wrong"} == {"other"}


def test_a_holder_on_no_target_is_clutter_and_no_holder_is_unmapped():
    ghost = [60.0, 30.0, 0.0]
    eps = [epoch(0.1 * k, [A, B], [(1, D_IDS[0], ghost)]) for k in range(21)]
    rows = cm.mapping_rows(0, eps, TARGETS, D_IDS, ("m300", "m300"), 640)
    assert {(r.vehicle, r.verdict, r.cause) for r in rows} == {("t01", "wrong", "clutter"),
                                                               ("t02", "unmapped", "")}


def test_a_cached_trial_is_resumed_not_flown_again(tmp_path):
    # a finished trial in the run's cache (as a worker leaves it) is scored, not simulated
    from rich.console import Console

    from detectors.vd_features import CalibrationError
    from testbed.experiments.crowd import CrowdCache, CrowdConfig, run_crowd
    from testbed.experiments.crowd_scenario import CrowdScenarioConfig
    from testbed.experiments.crowd_trial import STAGES, CrowdOutcome

    cfg = CrowdConfig(trials=1, scenario=CrowdScenarioConfig(targets=2, duration=3.0),
                      workers=1)
    eps = [epoch(0.1 * k, [A, B], [(1, D_IDS[0], A), (2, D_IDS[1], B)]) for k in range(31)]
    done = CrowdOutcome(0, 0, TARGETS, ("m300", "zf_f1200"), D_IDS, eps,
                        dict.fromkeys(STAGES, 0.0), 3.0, 1.0, CalibrationError(), {}, len(eps))
    CrowdCache(tmp_path, cfg).save(done)
    summary = run_crowd(cfg, tmp_path, console=Console(quiet=True))
    assert summary["resumed_trials"] == [0] and summary["frames"] == 31
    assert summary["mapping"]["accuracy"] == 1.0 and summary["mapping"]["eligible"] == 22
    assert summary["mot"]["p_id"]["OVERALL"]["idf1"] == pytest.approx(1.0)
    assert not (tmp_path / ".partial").exists()


def _boxed_epoch(t, boxes, colours=()):
    """Targets at pixels (100, 100) and (400, 100); ``boxes`` (x0, y0, x1, y1)."""
    e = epoch(t, [A, B], [])
    import dataclasses

    return dataclasses.replace(e, detections=tuple((tuple(b), "hexacopter") for b in boxes),
                               colours=tuple(colours))


def test_seen_needs_boxes_for_two_seconds_with_gaps_no_longer_than_the_coast():
    """t01 boxed every 0.1 s except a 0.8 s gap (shorter than the 1 s grace): seen from 2 s on.
    t02 boxed until 0.9 s, then a 1.6 s gap, then boxed again: its count restarts."""
    box1, box2 = (90, 90, 110, 110), (390, 90, 410, 110)
    epochs = []
    for k in range(41):
        t = round(0.1 * k, 6)
        boxes = [] if 0.5 < t < 1.35 else [box1]
        if t <= 0.9 or t >= 2.5:
            boxes.append(box2)
        epochs.append(_boxed_epoch(t, boxes))
    seen = np.array(cm.seen_flags(epochs))
    t = np.array([e.t for e in epochs])
    np.testing.assert_array_equal(seen[:, 0], t >= 2.0 - 1e-9)
    np.testing.assert_array_equal(seen[:, 1], t >= 4.5 - 1e-9)


def test_colour_pairs_skip_merged_boxes():
    merged = (90, 90, 410, 110)
    epochs = [_boxed_epoch(0.0, [(90, 90, 110, 110), (390, 90, 410, 110)], ("black", "grey")),
              _boxed_epoch(0.1, [merged], ("black",))]
    assert cm.colour_pairs(epochs, ["grey", "grey"]) == [("grey", "black"), ("grey", "grey")]


def test_trial_bootstrap_ci_of_a_pooled_ratio():
    """Identical trials: the interval is the ratio itself. Binomial trials with p = 0.8: the
    90 % interval over 20 trials holds the pooled ratio and is about ±1.645·√(p(1−p)/Σn) wide
    (the normal approximation; 30 % slack for the bootstrap's own spread at 20 trials)."""
    assert cm.trial_ratio_ci([8, 8, 8], [10, 10, 10]) == pytest.approx([0.8, 0.8])
    assert cm.trial_ratio_ci([8], [10]) is None
    rng = np.random.default_rng(1)
    n = np.full(20, 200)
    k = rng.binomial(n, 0.8)
    lo, hi = cm.trial_ratio_ci(k, n, seed=2)
    half = 1.645 * np.sqrt(0.8 * 0.2 / n.sum())
    assert lo < k.sum() / n.sum() < hi
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.3)


def test_ec_queries_score_the_tracks_against_the_truth():
    """The observer at the origin faces east. t01 is 20 m behind (west) and closing: the one
    intended receiver of "approaching behind". t02 is 20 m ahead. DPI's track of t01 holds its
    D-ID with the right velocity; t02's track holds its D-ID too: DPI addresses t01 only (Hr 1,
    Dr 0). Broadcast addresses both (Hr 1, Dr 1/2)."""
    import dataclasses

    from testbed.experiments.crowd_ec import ec_rows, ec_summary

    behind, ahead = [-20.0, 0.0, 0.0], [20.0, 0.0, 0.0]
    vel = np.array([[3.0, 0.0, 0.0], [3.0, 0.0, 0.0]])  # t01 closes in, t02 moves away
    epochs = []
    for k in range(30):
        e = epoch(0.1 * k, [behind, ahead], [(1, D_IDS[0], behind), (2, D_IDS[1], ahead)])
        tracks = tuple(dataclasses.replace(tr, velocity=v) for tr, v in zip(e.tracks, vel,
                                                                              strict=True))
        epochs.append(dataclasses.replace(e, tracks=tracks, velocities=vel,
                                          own_velocity=np.zeros(3), heading=0.0))
    rows = ec_rows(0, epochs, D_IDS)
    assert {r[1] for r in rows} == {round(0.1 * k, 6) for k in range(20, 30)}  # from 2 s on
    s = ec_summary(rows)["approaching_behind"]
    assert (s["dpi"]["ri"], s["dpi"]["ru"], s["dpi"]["ni"]) == (10, 0, 0)
    assert (s["broadcast"]["ri"], s["broadcast"]["ru"]) == (10, 10)
    assert s["broadcast"]["disturbance_rate"] == pytest.approx(0.5)
    assert s["dr_reduction_vs_broadcast"] == pytest.approx(1.0)
    w = ec_summary(rows)["within"]
    assert w["dpi"]["hit_rate"] == 1.0 and w["dpi"]["disturbance_rate"] == 0.0


def test_figures_against_n_from_the_runs_summaries(tmp_path):
    import csv

    from testbed.experiments.crowd_report import VS_TARGETS_COLUMNS, plot_against_targets

    def summary(acc, seen, idf1):
        return {"mapping": {"accuracy": acc, "accuracy_seen": seen}, "trials": 10, "seed": 0,
                "mot": {"p_id": {"OVERALL": {"idf1": idf1}}, "d_id": {"OVERALL": {"idf1": 0.8}}},
                "gospa": {"mean_m": 5.0},
                "ci": {"mapping_accuracy": [acc - 0.1, acc + 0.1], "idf1": None,
                       "mapping_accuracy_seen": [seen - 0.05, seen + 0.05]}}

    plot_against_targets({8: summary(0.8, 0.9, 0.6), 4: summary(0.85, 0.95, 0.7)}, tmp_path)
    with open(tmp_path / "crowd_vs_targets.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == VS_TARGETS_COLUMNS
    assert [int(r["targets"]) for r in rows] == [4, 8]
    assert float(rows[1]["mapping_accuracy_seen_lo"]) == pytest.approx(0.85)
    assert rows[0]["idf1_lo"] == ""  # no CI with the trials given
    assert (tmp_path / "crowd_vs_targets.png").stat().st_size > 0


def test_ec_dpi_p_selects_by_the_probability_under_the_track_gaussian():
    """Two tracks just beyond the 50 m radius along the line of sight, σ 2 m there: at 51 m
    P(within) = Φ(−0.5) ≈ 0.31 ≥ 0.1 (addressed by dpi_p, not by the mean rule); at 56 m
    Φ(−3) ≈ 0.001 (addressed by neither). Truth: both are 51 and 56 m away, so neither is
    intended: dpi_p's one address is a disturbance."""
    import dataclasses

    from testbed.experiments.crowd_ec import ec_rows, ec_summary

    near, far = [51.0, 0.0, 0.0], [0.0, 56.0, 0.0]
    cov_near = np.diag([4.0, 0.01, 0.01, 0.01, 0.01, 0.01])
    cov_far = np.diag([0.01, 4.0, 0.01, 0.01, 0.01, 0.01])
    epochs = []
    for k in range(25):
        e = epoch(0.1 * k, [near, far], [(1, D_IDS[0], near), (2, D_IDS[1], far)])
        tracks = tuple(dataclasses.replace(tr, velocity=np.zeros(3), state_cov=c)
                       for tr, c in zip(e.tracks, (cov_near, cov_far), strict=True))
        epochs.append(dataclasses.replace(e, tracks=tracks, velocities=np.zeros((2, 3)),
                                          own_velocity=np.zeros(3), heading=0.0))
    w = ec_summary(ec_rows(0, epochs, D_IDS))["within"]
    assert (w["dpi"]["ri"], w["dpi"]["ru"]) == (0, 0)
    assert (w["dpi_p"]["ri"], w["dpi_p"]["ru"], w["dpi_p"]["ni"]) == (0, 5, 0)


def test_ec_dpi_ad_addresses_the_neighbours_only_heard():
    """t01 is 20 m behind and closing (the one intended receiver of "approaching behind"), but
    no track holds it: dpi misses it (NI), dpi_ad takes it from its beacon (RI). t02, ahead,
    is heard too and not addressed by either. Its beacon is 51 m out along x with σ 2 m: the
    mean rule leaves it out of "within", P ≥ 0.1 takes it (Φ(−0.5) ≈ 0.31)."""
    import dataclasses

    from testbed.experiments.crowd_ec import ec_rows, ec_summary
    from testbed.experiments.crowd_stages import HeardNeighbour

    behind, ahead = [-20.0, 0.0, 0.0], [51.0, 0.0, 0.0]
    vel = np.array([[3.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    tight = np.eye(6) * 0.01
    loose = np.diag([4.0, 0.01, 0.01, 0.01, 0.01, 0.01])
    heard = (HeardNeighbour(D_IDS[0], 0.1, np.r_[behind, vel[0]], tight),
             HeardNeighbour(D_IDS[1], 0.1, np.r_[ahead, vel[1]], loose))
    epochs = [dataclasses.replace(epoch(0.1 * k, [behind, ahead], []), velocities=vel,
                                  own_velocity=np.zeros(3), heading=0.0, heard=heard)
              for k in range(25)]
    s = ec_summary(ec_rows(0, epochs, D_IDS))
    ab = s["approaching_behind"]
    assert (ab["dpi"]["ri"], ab["dpi"]["ni"]) == (0, 5)
    assert (ab["dpi_ad"]["ri"], ab["dpi_ad"]["ru"], ab["dpi_ad"]["ni"]) == (5, 0, 0)
    assert (ab["dpi_ad_p"]["ri"], ab["dpi_ad_p"]["ru"]) == (5, 0)
    w = s["within"]  # t02 is truly 51 m out: not intended
    assert (w["dpi_ad"]["ri"], w["dpi_ad"]["ru"]) == (5, 0)
    assert (w["dpi_ad_p"]["ri"], w["dpi_ad_p"]["ru"]) == (5, 5)


def test_the_record_stage_keeps_the_heard_neighbours_as_the_sender_would_judge_them():
    """A mapper that heard one beacon 0.4 s ago and sees nothing: the epoch records it with
    its position moved on by velocity × age and, as covariance, the beacon's plus the own
    bias plus the white-acceleration growth (the textbook discrete white-noise model, filterpy's
    ``Q_discrete_white_noise``)."""
    from filterpy.common import Q_discrete_white_noise

    from pipeline.mapper import DPIMapper
    from pipeline.pids import ADPID, ObserverState
    from testbed.experiments.crowd_stages import CrowdRecordStage

    m = DPIMapper()
    pc, vc = np.diag([2.0, 2.0, 5.0]), np.eye(3) * 0.09
    b = ADPID("10.0.0.9", 0.6, np.array([30.0, 4.0, 2.0]), pc, np.array([1.0, -2.0, 0.5]), vc)
    own = ObserverState(1.0, np.zeros(3), position_cov=np.eye(3) * 0.5)
    m.step(1.0, own, [], [b])
    stage = CrowdRecordStage([], (), "dpi", source=m)
    (h,) = stage._heard(1.0)
    assert h.d_id == "10.0.0.9" and h.age == pytest.approx(0.4)
    np.testing.assert_allclose(h.state, np.r_[b.position + 0.4 * b.velocity, b.velocity])
    q = Q_discrete_white_noise(2, dt=0.4, var=m.config.sigma_a ** 2)
    expect_pp = pc + np.diag(m.own_bias_var) + 0.16 * vc + q[0, 0] * np.eye(3)
    np.testing.assert_allclose(h.state_cov[:3, :3], expect_pp, rtol=1e-12)
    np.testing.assert_allclose(h.state_cov[:3, 3:], 0.4 * vc + q[0, 1] * np.eye(3), rtol=1e-12)
    assert m.own_bias_var.sum() > 0
    assert CrowdRecordStage([], (), "dpi")._heard(1.0) == ()


def test_ranging_plot_of_a_run_without_mapped_tracks_says_so(tmp_path):
    """No track ever held a D-ID: the CDF figure is written, with a note instead of an empty
    legend (matplotlib warns on a legend without labels)."""
    import warnings

    from testbed.experiments.crowd_report import plot_ranging

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plot_ranging([], {"targets": 2, "trials": 1, "seed": 0}, tmp_path / "r.png")
    assert (tmp_path / "r.png").stat().st_size > 0
