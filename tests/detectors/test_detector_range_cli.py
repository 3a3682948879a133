"""``dpi-testbed detector train-range`` end to end on a tiny rendered split."""

from __future__ import annotations

import csv
import json

import pytest

from detectors.range_head import RangeHead
from testbed.cli import main

pytestmark = pytest.mark.slow


def test_cli_train_range_writes_a_loadable_head(tmp_path):
    out = tmp_path / "rh"
    args = ["detector", "train-range", "--out", str(out), "--epochs", "1", "--train-frames", "16",
            "--val-frames", "50"]
    assert main(args) == 0
    head = RangeHead.load(out / "range_head.pt")
    assert head.n_parameters() < 100_000 and head.sigma_scale > 0
    with open(out / "range_history.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1 and float(rows[0]["train_nll"]) == float(rows[0]["train_nll"])
    summary = json.loads((out / "range_train_summary.json").read_text())
    assert summary["box_noise"]["matched_boxes"] >= 10 and summary["train_samples"] > 0
    assert main([*args[:-1], "10"]) == 2  # fewer validation frames than the minimum of 50


def test_cli_train_wing_writes_a_loadable_head_and_reuses_the_data(tmp_path):
    """``train-wing`` on the same kind of tiny split; a second run with ``--data`` pointing at
    the first run's data renders nothing new and, with the same seed, writes the same weights."""
    import torch

    from detectors.wing_head import WingHead

    out = tmp_path / "wh"
    args = ["detector", "train-wing", "--out", str(out), "--epochs", "1", "--train-frames", "16",
            "--val-frames", "50"]
    assert main(args) == 0
    head = WingHead.load(out / "wing_head.pt")
    with open(out / "wing_history.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1 and 0.0 <= float(rows[0]["val_accuracy"]) <= 1.0
    summary = json.loads((out / "wing_train_summary.json").read_text())
    assert summary["train_samples"] > 0 and summary["parameters"] == head.n_parameters()
    assert summary["background_samples"]["val"] > 0  # distractors and false alarms of 50 frames
    assert head.cfg.background and head.cfg.refine
    assert 0.0 <= float(rows[0]["val_background_rejected"]) <= 1.0
    # wiring: the validation boxes are matches at IoU ≥ 0.5, so their median IoU is ≥ 0.5
    assert 0.5 <= float(rows[0]["val_iou_median_detector"]) <= 1.0
    assert 0.0 <= float(rows[0]["val_iou_median_refined"]) <= 1.0
    again = tmp_path / "wh2"
    assert main([*args[:3], str(again), *args[4:], "--data", str(out / "data")]) == 0
    assert not (again / "data").exists()
    a, b = head.net.state_dict(), WingHead.load(again / "wing_head.pt").net.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # the recipe's hard_repeat 3 draws each cut or partly hidden target twice more per epoch;
    # --hard-repeat 1 draws every sample once (the tiny split of seed 101 has hard targets)
    assert summary["recipe"]["hard_repeat"] == 3
    extra = summary["train_draws_per_epoch"] - summary["train_samples"]
    assert extra > 0 and extra % 2 == 0
    once = tmp_path / "wh3"
    assert main([*args[:3], str(once), *args[4:], "--data", str(out / "data"),
                 "--hard-repeat", "1"]) == 0
    s1 = json.loads((once / "wing_train_summary.json").read_text())
    assert s1["recipe"]["hard_repeat"] == 1
    assert s1["train_draws_per_epoch"] == s1["train_samples"] == summary["train_samples"]
    assert main([*args[:3], str(tmp_path / "bad"), *args[4:], "--hard-repeat", "0"]) == 2


def test_cli_train_wing_classes_only(tmp_path):
    """``--classes-only``: the recipe of the earlier ``wing_classifier.pt`` (airframe classes
    only: no background output or samples, no box refinement)."""
    from detectors.wing_head import WingHead

    out = tmp_path / "wc"
    assert main(["detector", "train-wing", "--out", str(out), "--epochs", "1", "--train-frames",
                 "16", "--val-frames", "50", "--classes-only"]) == 0
    head = WingHead.load(out / "wing_head.pt")
    assert not head.cfg.background and not head.cfg.refine and head.n_parameters() == 300_994
    summary = json.loads((out / "wing_train_summary.json").read_text())
    assert "background_samples" not in summary and summary["train_background_samples"] == 0
    assert summary["recipe"]["tail"] is None and summary["recipe"]["hard_repeat"] == 1
    assert summary["recipe"]["epochs"] == 1  # --epochs overrides the recipe's 48
