"""``detector eval --images --labels``: labelled folders (YOLO, COCO, stretched exports), the
class-agnostic metrics against hand-computed values and against the held-out evaluation, the
sequence bootstrap, typed errors.

The labelled sets are made here from our renderer: FRAMES frames of seed 6262 (not a training
101, validation 202, evaluation 909 or other test seed), on which the shipped detector is
imperfect (AP50 ≈ 0.92 class-agnostic, one ignored truth), so the comparisons are not 1 = 1.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from detectors.dataset import DetectionDataset, write_dataset
from detectors.evaluate import detections_for_ap, evaluate_detections
from detectors.labelled_eval import bootstrap_ci, frame_stats, group_metrics, unit_indices
from detectors.labelled_set import (
    BoxRangeError,
    LabelFormatError,
    LabelledSet,
    LabelledSetError,
    LabelSyntaxError,
    MissingInputError,
    UnmatchedLabelError,
    load_sequences,
    parse_size,
)
from detectors.yolo.infer import UavDetector
from detectors.yolo.metrics import ImageDetections, ImageTruth
from testbed.cli import main

FRAMES, SEED = 12, 6262
IOUS = (0.5, 0.3)
OPERATING = 0.3
STRETCH = (416, 416)  # a Roboflow-style export of 640×480 frames


def _yolo_lines(ds: DetectionDataset, k: int) -> str:
    """YOLO label text of frame ``k`` (every truth; repr keeps the doubles exact)."""
    W, H = ds.images[k]["width"], ds.images[k]["height"]
    lines = []
    for a in ds.annotations[k]:
        x0, y0, x1, y1 = (float(v) for v in a.box)
        lines.append(f"{a.class_id} {(x0 + x1) / 2 / W!r} {(y0 + y1) / 2 / H!r} "
                     f"{(x1 - x0) / W!r} {(y1 - y0) / H!r}")
    return "\n".join(lines) + "\n"


def _coco_doc(ds: DetectionDataset, scale: tuple[float, float] = (1.0, 1.0),
              size: tuple[int, int] | None = None, suffix: str = ".jpg") -> dict:
    """A plain COCO file of ``ds`` (no ignore flags), pixel boxes scaled by ``scale``."""
    images, anns = [], []
    for k, img in enumerate(ds.images):
        w, h = size or (img["width"], img["height"])
        images.append({"id": k + 1, "file_name": Path(img["file_name"]).stem + suffix,
                       "width": w, "height": h})
        for a in ds.annotations[k]:
            x0, y0, x1, y1 = (float(v) for v in a.box)
            anns.append({"id": len(anns) + 1, "image_id": k + 1, "category_id": 1,
                         "bbox": [x0 * scale[0], y0 * scale[1], (x1 - x0) * scale[0],
                                  (y1 - y0) * scale[1]]})
    return {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "drone"}]}


@pytest.fixture(scope="module")
def sets(tmp_path_factory) -> dict[str, Path]:
    """The rendered set and its exports: YOLO and COCO labels of the same images; the images
    stretched to 416×416 (JPEG, as an export) with YOLO labels and scaled COCO boxes; and the
    stretched images restored to 640×480 with the same resampling as ``--resize`` (PNG)."""
    root = tmp_path_factory.mktemp("labelled")
    write_dataset(root / "ds", FRAMES, SEED, progress=False)
    ds = DetectionDataset(root / "ds")
    paths = {"root": root, "ds": root / "ds", "images": root / "ds" / "images"}
    for name in ("yolo", "stretched", "restored"):
        (root / name).mkdir()
    for k, img in enumerate(ds.images):
        stem = Path(img["file_name"]).stem
        (root / "yolo" / f"{stem}.txt").write_text(_yolo_lines(ds, k))
        bgr = cv2.imread(str(root / "ds" / img["file_name"]))
        cv2.imwrite(str(root / "stretched" / f"{stem}.jpg"),
                    cv2.resize(bgr, STRETCH, interpolation=cv2.INTER_AREA),
                    [cv2.IMWRITE_JPEG_QUALITY, 95])
        back = cv2.imread(str(root / "stretched" / f"{stem}.jpg"))
        cv2.imwrite(str(root / "restored" / f"{stem}.png"),
                    cv2.resize(back, (640, 480), interpolation=cv2.INTER_LINEAR))
    (root / "coco.json").write_text(json.dumps(_coco_doc(ds)))
    sx, sy = STRETCH[0] / 640, STRETCH[1] / 480
    (root / "coco_stretched.json").write_text(json.dumps(_coco_doc(ds, (sx, sy), STRETCH)))
    return paths


@pytest.fixture(scope="module")
def detector() -> UavDetector:
    return UavDetector.load()


def _pooled(ds, detector) -> tuple[dict, list]:
    """Pooled metrics of the shipped detector on a labelled set, and the per-frame stats."""
    dets = detections_for_ap(detector, ds, progress=False)
    stats = [frame_stats(d, ds.truth(k), IOUS, OPERATING) for k, d in enumerate(dets)]
    return group_metrics(stats, np.arange(len(stats)), IOUS), stats


def test_hand_case_ap_recall_centre_hit_and_false_alarms():
    """Two frames, computed by hand (101-point AP, monotone precision). Frame A: truth T1
    (0,0,40,40), small truth T2 (50,50,60,60); detections d1 = T1 at 0.9, a background box d2 at
    0.8, a duplicate d5 of T1 at 0.75, d3 (52,52,62,62) at 0.7 (IoU with T2 64/136 = 0.47, its
    centre inside T2). Frame B: truth T3 (0,0,40,40), d4 = T3 at 0.6. Operating score 0.65."""
    dets = [ImageDetections(np.array([[0, 0, 40, 40], [100, 100, 120, 120], [1, 1, 41, 41],
                                      [52, 52, 62, 62.0]]), np.array([0.9, 0.8, 0.75, 0.7]),
                            np.array([0, 1, 0, 1])),
            ImageDetections(np.array([[0, 0, 40, 40.0]]), np.array([0.6]), np.array([1]))]
    truths = [ImageTruth(np.array([[0, 0, 40, 40], [50, 50, 60, 60.0]]), np.array([0, 1])),
              ImageTruth(np.array([[0, 0, 40, 40.0]]), np.array([1]))]
    stats = [frame_stats(d, t, IOUS, 0.65) for d, t in zip(dets, truths, strict=True)]
    m = group_metrics(stats, np.arange(2), IOUS)
    # IoU 0.5, ranked TP FP FP FP TP (3 truths): monotone precision 1 up to recall 1/3 (34 of
    # the 101 points), 2/5 up to 2/3 (33 points), 0 beyond
    assert m["ap50"] == pytest.approx((34 * 1.0 + 33 * 0.4) / 101, abs=1e-12)
    # IoU 0.3, d3 a TP: ranked TP FP FP TP TP: precision 1 up to 1/3, then max(2/4, 3/5) = 0.6
    assert m["ap30"] == pytest.approx((34 * 1.0 + 67 * 0.6) / 101, abs=1e-12)
    # at score ≥ 0.65 (d1, d2, d5, d3): T1 at IoU 0.5; T1 and T2 at IoU 0.3; d4 is below
    assert m["recall50_at_operating"] == pytest.approx(1 / 3)
    assert m["recall30_at_operating"] == pytest.approx(2 / 3)
    # T2 is the only truth under 32 px; d3's centre (57, 57) is inside it
    assert (m["n_small"], m["centre_hit_recall_small"]) == (1, 1.0)
    # d2 alone lies on no target (the duplicate d5 is a false positive in AP, not an alarm)
    assert m["false_alarms_per_frame"] == pytest.approx(1 / 2)


def test_yolo_and_coco_exports_give_identical_metrics(sets, detector):
    yolo = LabelledSet(sets["images"], sets["root"] / "yolo")
    coco = LabelledSet(sets["images"], sets["root"] / "coco.json", "coco")
    assert (yolo.format, coco.format) == ("yolo", "coco")
    for k in range(FRAMES):
        # the normalised doubles are exact; × W or H rounds within an ulp of a 640 px coordinate
        assert np.allclose(yolo.truth(k).boxes, coco.truth(k).boxes, rtol=0, atol=1e-9)
    # AP, recall and hits are step functions of IoU and inside tests: boxes within 1e-9 px
    # change none of them unless an IoU lies within ~1e-11 of a threshold (not on renders)
    assert _pooled(yolo, detector)[0] == _pooled(coco, detector)[0]


def test_rendered_set_through_its_coco_labels_matches_the_heldout_agnostic_ap(sets, detector):
    """The project's own labels.json (COCO with ignore flags) read as a labelled set: the same
    detections, truths and matching, so AP50 equals the held-out evaluation's class-agnostic
    AP50 exactly, and the recall at the operating score its recall over all ranges."""
    heldout = DetectionDataset(sets["ds"])
    metrics, matches = evaluate_detections(
        heldout, detections_for_ap(detector, heldout, progress=False), OPERATING)
    ls = LabelledSet(sets["ds"], sets["ds"] / "labels.json")
    m, _ = _pooled(ls, detector)
    assert metrics["truths_ignored"] >= 1 and m["truths"] == metrics["truths_required"]
    assert 0.5 < m["ap50"] < 1.0
    assert m["ap50"] == metrics["ap50_agnostic"]
    req = [t for t in matches if not t.ignore]
    assert m["recall50_at_operating"] == sum(t.matched for t in req) / len(req)


def test_resize_undoes_a_stretched_export(sets, detector):
    """A 416×416 export evaluated with --resize 640x480: the labels come back to the
    original boxes, the frames to the restored pixels (so the metrics equal those of the
    restored frames exactly), and within one truth's worth of the original frames."""
    size = parse_size("640x480")
    yolo = LabelledSet(sets["root"] / "stretched", sets["root"] / "yolo", resize=size)
    coco = LabelledSet(sets["root"] / "stretched", sets["root"] / "coco_stretched.json",
                       resize=size)
    orig = LabelledSet(sets["images"], sets["root"] / "yolo")
    restored = LabelledSet(sets["root"] / "restored", sets["root"] / "yolo")
    for k in range(FRAMES):
        assert yolo.image(k).shape == (480, 640, 3)
        assert np.array_equal(yolo.image(k), restored.image(k))
        # normalised labels do not change under a stretch; pixel boxes ×(416/640)×(640/416)
        # round within a few ulps of a 640 px coordinate
        assert np.array_equal(yolo.truth(k).boxes, orig.truth(k).boxes)
        assert np.allclose(coco.truth(k).boxes, orig.truth(k).boxes, rtol=0, atol=1e-9)
    m_yolo, m_coco = _pooled(yolo, detector)[0], _pooled(coco, detector)[0]
    assert m_yolo == _pooled(restored, detector)[0] == m_coco
    # Against the original frames the export lost resolution (416 of 640 columns), so one
    # detection near the detector's limit may change: the recall by at most one truth's share,
    # 1/N; the AP by at most H(N+1)/N (harmonic number): one detection more or less above the
    # k-th true positive moves that one's precision k/r by at most 1/(k+1), and a truth found
    # or lost adds or takes its own 1/N of the recall axis.
    m0 = _pooled(orig, detector)[0]
    n = m0["truths"]
    assert abs(m_yolo["recall30_at_operating"] - m0["recall30_at_operating"]) <= 1 / n + 1e-12
    harmonic = sum(1.0 / k for k in range(1, n + 2))
    assert abs(m_yolo["ap30"] - m0["ap30"]) <= harmonic / n + 1e-12
    assert abs(m_yolo["centre_hit_recall_small"] - m0["centre_hit_recall_small"]) \
        <= 1 / m0["n_small"] + 1e-12


def test_sequence_bootstrap_ci_is_seeded_and_holds_the_pooled_value(sets, detector):
    ls = LabelledSet(sets["images"], sets["root"] / "yolo")
    csv = sets["root"] / "seq.csv"
    csv.write_text("sequence,first,last\na,000000,000002\nb,000003,000005\n"
                   "c,000006,000008\nd,000009,\nd,000010,000011\n")
    names = load_sequences(csv, ls.stems)
    order, units = unit_indices(names)
    assert order == ["a", "b", "c", "d"] and [len(u) for u in units] == [3, 3, 3, 3]
    pooled, stats = _pooled(ls, detector)
    ci = bootstrap_ci(stats, units, IOUS, 400, seed=3)
    assert ci == bootstrap_ci(stats, units, IOUS, 400, seed=3)
    for key, (lo, hi) in ci.items():
        assert lo <= pooled[key] <= hi, key
    # four units allow only 35 distinct draws, so two seeds may give the same percentiles;
    # with every frame its own unit (the default) the seed shows
    frames = [np.array([k]) for k in range(FRAMES)]
    assert bootstrap_ci(stats, frames, IOUS, 400, seed=3) != bootstrap_ci(
        stats, frames, IOUS, 400, seed=4)
    # the JSON form of the same mapping gives the same units
    js = sets["root"] / "seq.json"
    js.write_text(json.dumps({"a": {"first": "000000", "last": "000002"},
                              "b": ["000003", "000004", "000005"],
                              "c": {"first": "000006", "last": "000008"},
                              "d": {"first": "000009", "last": "000011"}}))
    assert load_sequences(js, ls.stems) == names


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_bad_inputs_raise_typed_one_line_errors(sets, tmp_path, capsys):
    img = sets["images"]
    with pytest.raises(MissingInputError, match="no such folder"):
        LabelledSet(tmp_path / "nope", sets["root"] / "yolo")
    with pytest.raises(MissingInputError, match="--labels"):
        LabelledSet(img, tmp_path / "nope")
    with pytest.raises(UnmatchedLabelError, match="ghost"):
        LabelledSet(img, _write(tmp_path / "l1" / "ghost.txt", "0 0.5 0.5 0.1 0.1\n").parent)
    bad = _write(tmp_path / "l2" / "000000.txt", "0 0.5 0.5 0.1 0.1\n\n0 0.5 0.5 0.1\n")
    with pytest.raises(LabelSyntaxError, match=r"000000\.txt:3:"):
        LabelledSet(img, bad.parent)
    out = _write(tmp_path / "l3" / "000001.txt", "0 0.98 0.5 0.1 0.1\n")
    with pytest.raises(BoxRangeError, match=r"000001\.txt:1: .*outside \[0, 1\]"):
        LabelledSet(img, out.parent)
    with pytest.raises(LabelFormatError, match="--format 'voc'"):
        LabelledSet(img, sets["root"] / "yolo", "voc")
    with pytest.raises(LabelFormatError, match="--resize"):
        parse_size("640by480")
    gap = _write(tmp_path / "gap.csv", "sequence,first,last\na,000000,000005\n")
    with pytest.raises(LabelledSetError, match="in no sequence"):
        load_sequences(gap, LabelledSet(img, sets["root"] / "yolo").stems)
    doc = json.loads((sets["root"] / "coco.json").read_text())
    doc["annotations"][0]["bbox"] = [630.0, 10.0, 40.0, 5.0]
    with pytest.raises(BoxRangeError, match="annotation 0"):
        LabelledSet(img, _write(tmp_path / "c.json", json.dumps(doc)))
    # through the command line: one line on stderr, exit status 2, no traceback
    code = main(["detector", "eval", "--out", str(tmp_path / "o"), "--images", str(img),
                 "--labels", str(bad.parent)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "000000.txt:3:" in err
    assert main(["detector", "eval", "--out", str(tmp_path / "o"), "--images", str(img)]) == 2
    assert "--images and --labels" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_cli_evaluates_a_labelled_set_with_the_second_stage(sets, detector, tmp_path):
    csv = _write(tmp_path / "seq.csv", "sequence,first,last\nfirst,000000,000005\n"
                 "second,000006,000011\n")
    out = tmp_path / "eval"
    code = main(["detector", "eval", "--out", str(out), "--images", str(sets["images"]),
                 "--labels", str(sets["root"] / "yolo"), "--sequences", str(csv),
                 "--replicates", "50", "--seed", "5"])
    assert code == 0
    doc = json.loads((out / "detector_eval_real.json").read_text())
    assert (out / "precision_recall_real.png").stat().st_size > 0
    assert (out / "frames_real.png").stat().st_size > 0
    assert (out / "real_vs_renders.png").stat().st_size > 0
    assert doc["sequences"] == {"first": 6, "second": 6} and doc["operating_score"] == OPERATING
    pooled = _pooled(LabelledSet(sets["images"], sets["root"] / "yolo"), detector)[0]
    assert {k: v for k, v in doc["detector"]["pooled"].items() if k != "ci90"} == pooled
    assert set(doc["wing_head"]["per_sequence"]) == {"first", "second"}
    assert doc["wing_head"]["file"].endswith("wing_head.pt")
    assert set(doc["wing_head"]["pooled"]["ci90"]) == {
        "ap50", "ap30", "recall50_at_operating", "recall30_at_operating",
        "centre_hit_recall_small", "false_alarms_per_frame"}
