"""``detector train --finetune``: fine-tuning the detector on a user's labelled frames.

The "user" set is made here from our renderer: FRAMES frames of seed 7373 (not a training 101,
validation 202, evaluation 909 or other test seed), colour-inverted (a negative, as a
black-hot thermal export looks) and written as PNG images with YOLO labels (class 0 for every
box: labels without a type) and as a COCO file. On inverted frames the shipped detector is
weak (class-agnostic AP50 ≈ 0.4 on such frames, against ≈ 0.95 on the frames themselves), so
fine-tuning has something to learn.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from detectors.dataset import CropConfig as TrainCrop
from detectors.dataset import DetectionDataset, pad_frame, random_crop, write_dataset
from detectors.finetune import (
    EmptySplitError,
    FinetuneConfig,
    FinetuneInputError,
    data_fingerprint,
    finetune,
    mixed_frames,
    open_user_set,
    split_frames,
)
from detectors.labelled_set import LabelFormatError, LabelledSetError, UnmatchedLabelError
from detectors.yolo.infer import UavDetector, load_weights
from detectors.yolo.loss import UNTYPED, detection_loss
from detectors.yolo.metrics import ImageDetections, ImageTruth, match_agnostic
from detectors.yolo.model import make_grids
from testbed.cli import main

FRAMES, SEED = 16, 7373
# a short run on one thread: 2 epochs of ⌈(13 + 5 rendered) / 4⌉ = 5 batches of 4 crops
FAST = ["--epochs", "2", "--batch-size", "4", "--threads", "1"]


def _yolo_text(ds: DetectionDataset, k: int) -> str:
    W, H = ds.images[k]["width"], ds.images[k]["height"]
    rows = []
    for a in ds.annotations[k]:
        x0, y0, x1, y1 = (float(v) for v in a.box)
        rows.append(f"0 {(x0 + x1) / 2 / W!r} {(y0 + y1) / 2 / H!r} {(x1 - x0) / W!r} "
                    f"{(y1 - y0) / H!r}")
    return "".join(r + "\n" for r in rows)


@pytest.fixture(scope="module")
def user_set(tmp_path_factory) -> dict[str, Path]:
    """The rendered frames (``ds``), and the user's copy: inverted PNGs in ``images``, YOLO
    labels in ``labels`` (no file for a frame without a target: a background image), the same
    boxes as a COCO file ``coco.json``, and a two-sequence CSV ``seq.csv``."""
    root = tmp_path_factory.mktemp("user")
    write_dataset(root / "ds", FRAMES, SEED, progress=False)
    ds = DetectionDataset(root / "ds")
    (root / "images").mkdir()
    (root / "labels").mkdir()
    images, anns = [], []
    for k, img in enumerate(ds.images):
        stem = Path(img["file_name"]).stem
        cv2.imwrite(str(root / "images" / f"{stem}.png"),
                    cv2.cvtColor(255 - ds.image(k), cv2.COLOR_RGB2BGR))
        if ds.annotations[k]:
            (root / "labels" / f"{stem}.txt").write_text(_yolo_text(ds, k))
        images.append({"id": k + 1, "file_name": f"{stem}.png", "width": 640, "height": 480})
        for a in ds.annotations[k]:
            x0, y0, x1, y1 = (float(v) for v in a.box)
            anns.append({"id": len(anns) + 1, "image_id": k + 1, "category_id": 1,
                         "bbox": [x0, y0, x1 - x0, y1 - y0]})
    (root / "coco.json").write_text(json.dumps(
        {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "drone"}]}))
    (root / "seq.csv").write_text("sequence,first,last\na,000000,000007\nb,000008,000011\n"
                                  "c,000012,000015\n")
    return {"root": root, "ds": root / "ds", "images": root / "images",
            "labels": root / "labels", "coco": root / "coco.json", "seq": root / "seq.csv"}


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# -- the loss of untyped targets ------------------------------------------------------------------
def _batch():
    """The shipped model in training mode on two grey 320×256 frames (the crop's size, so the
    crop is the frame), each with a dark box as a target of class 0 or 1."""
    rng = np.random.default_rng(3)
    model = load_weights().train()
    imgs, tgts = [], []
    for k in range(2):
        img = np.full((256, 320, 3), 128, np.uint8)
        cv2.rectangle(img, (100 + 40 * k, 100), (140 + 40 * k, 130), (20, 20, 20), -1)
        truth = ImageTruth(np.array([[100.0 + 40 * k, 100, 141 + 40 * k, 131]]),
                           np.array([k]), np.zeros(1, bool))
        crop, t = random_crop(rng, img, truth, TrainCrop(flip_p=0.0))
        imgs.append(crop)
        tgts.append(torch.from_numpy(t))
    x = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float() / 255
    return model, x, tgts


def _class_branch(model):
    head = model.head
    return [p for m in (*head.cls_convs, *head.cls_preds) for p in m.parameters()]


def test_untyped_targets_train_objectness_and_box_but_not_the_class_branch():
    model, x, typed = _batch()
    grids = make_grids(x.shape[2], x.shape[3])
    untyped = [t.clone() for t in typed]
    for t in untyped:
        t[:, 0] = UNTYPED
    # typed targets beside untyped ones train exactly as alone: in a batch whose first image
    # keeps its types and the others lose theirs, the first image's class and box terms (the
    # sums, before the normalisation by all positives) are its own batch's
    raw = model(x).detach()
    a = detection_loss(raw[:1], grids, typed[:1])
    b = detection_loss(raw, grids, [typed[0], *untyped[1:]])
    assert b.cls * b.num_fg == pytest.approx(a.cls * a.num_fg, rel=1e-6)
    assert b.num_fg > a.num_fg and b.box * b.num_fg > a.box * a.num_fg
    assert a.cls > 0
    # the same boxes untyped: positives, a box and an objectness term, no class term, and no
    # gradient into the class branch's own layers (the box/objectness branch gets one)
    model.zero_grad(set_to_none=True)
    u = detection_loss(model(x), grids, untyped)
    u.total.backward()
    assert u.num_fg > 0 and u.box > 0 and u.obj > 0 and u.cls == 0.0
    assert all(p.grad is None or not p.grad.any() for p in _class_branch(model))
    assert any(p.grad is not None and p.grad.abs().sum() > 0
               for p in model.head.obj_preds.parameters())


# -- data: frames, split, fingerprint -----------------------------------------------------------
def test_small_frames_are_padded_like_inference_and_the_mix_share():
    img = np.arange(100 * 200 * 3, dtype=np.uint8).reshape(100, 200, 3)
    crop, t = random_crop(np.random.default_rng(0), img,
                          ImageTruth(np.array([[10.0, 10, 50, 40]]), np.array([UNTYPED])),
                          TrainCrop(flip_p=0.0))
    assert crop.shape == (256, 320, 3)
    assert np.array_equal(crop[:100, :200], img) and (crop[100:] == 114).all()
    assert (crop[:, 200:] == 114).all()
    assert t.tolist() == [[UNTYPED, 10, 10, 50, 40]]  # labels keep their pixels
    assert np.array_equal(pad_frame(img, 100, 200), img)
    # m/(1 − m)·N renders make a share m of the crops
    assert [mixed_frames(300, m) for m in (0.0, 0.25, 0.5)] == [0, 100, 300]


def test_validation_split_by_frames_and_by_sequences():
    s = split_frames(20, 0.2, seed=1)
    assert s == split_frames(20, 0.2, seed=1) and s != split_frames(20, 0.2, seed=2)
    assert len(s.val) == 4 and sorted(s.train + s.val) == list(range(20)) and s.by == "frames"
    assert len(split_frames(3, 0.1, seed=0).val) == 1  # at least one frame held out
    names = ["a"] * 8 + ["b"] * 4 + ["c"] * 4
    q = split_frames(16, 0.2, seed=0, sequences=names)
    assert q.by == "sequences" and len(q.val_sequences) >= 1
    held = {names[k] for k in q.val}
    assert held == set(q.val_sequences) and not held & {names[k] for k in q.train}
    assert len(q.val) >= 0.2 * 16 and q.train  # whole sequences, one at least kept to train
    with pytest.raises(EmptySplitError, match="1 frame"):
        split_frames(1, 0.2, seed=0)
    with pytest.raises(EmptySplitError, match="one sequence"):
        split_frames(5, 0.2, seed=0, sequences=["x"] * 5)


def test_yolo_and_coco_sets_have_the_same_frames_and_file_list(user_set):
    yolo = open_user_set(user_set["images"], user_set["labels"])
    coco = open_user_set(user_set["images"], user_set["coco"], "coco")
    fy, fc = (data_fingerprint(s, user_set["images"]) for s in (yolo, coco))
    assert fy["frames"] == fc["frames"] == FRAMES and fy["boxes"] == fc["boxes"] > 0
    assert fy["files_sha256"] == fc["files_sha256"]
    lines = "".join(f"{p.name}\t{p.stat().st_size}\n"
                    for p in sorted(user_set["images"].iterdir()))
    assert fy["files_sha256"] == hashlib.sha256(lines.encode()).hexdigest()


# -- bad inputs ----------------------------------------------------------------------------------
def test_bad_inputs_give_typed_one_line_errors(user_set, tmp_path, capsys):
    img, lab = user_set["images"], user_set["labels"]
    (tmp_path / "empty").mkdir()
    (tmp_path / "nolabels").mkdir()
    with pytest.raises(LabelledSetError, match=r"^--finetune .*empty: no images"):
        open_user_set(tmp_path / "empty", tmp_path / "nolabels")
    with pytest.raises(UnmatchedLabelError, match=r"000000\.txt: no image"):
        open_user_set(tmp_path / "empty", lab)
    with pytest.raises(UnmatchedLabelError, match="ghost"):
        open_user_set(img, _write(tmp_path / "l1" / "ghost.txt", "0 0.5 0.5 0.1 0.1\n").parent)
    with pytest.raises(LabelFormatError, match="--format 'voc'"):
        open_user_set(img, lab, "voc")
    with pytest.raises(FinetuneInputError, match=r"--labels .*no box"):
        open_user_set(img, tmp_path / "nolabels")
    # a validation split without a target: the held-out sequence's frames have no labels
    one = _write(tmp_path / "l2" / "000000.txt", (lab / "000000.txt").read_text()).parent
    seq = _write(tmp_path / "s.csv", "sequence,first,last\na,000000,000007\nb,000008,000015\n")
    with pytest.raises(EmptySplitError, match=r"--sequences: the (training|validation) split"):
        finetune(tmp_path / "o", img, one, sequences=seq, cfg=FinetuneConfig(threads=1),
                 progress=False)
    with pytest.raises(EmptySplitError, match="--val-fraction"):
        finetune(tmp_path / "o", img, one, cfg=FinetuneConfig(threads=1), progress=False)
    # through the command line: one line on stderr, exit status 2, no --out folder left
    out = tmp_path / "run"
    for args, needle in (
        (["--finetune", str(tmp_path / "empty"), "--labels", str(tmp_path / "nolabels")],
         "--finetune"),
        (["--finetune", str(img), "--labels", str(tmp_path / "l1")], "ghost.txt: no image"),
        (["--finetune", str(img), "--labels", str(lab), "--format", "voc"], "--format 'voc'"),
        (["--finetune", str(img), "--labels", str(one), "--sequences", str(seq)],
         "--sequences"),
        (["--finetune", str(img)], "--labels"),
        (["--labels", str(lab)], "only with --finetune"),
        (["--finetune", str(img), "--labels", str(lab), "--train-frames", "5"],
         "--train-frames"),
        (["--finetune", str(img), "--labels", str(lab), "--weights", str(tmp_path / "x.pt")],
         "--weights"),
    ):
        assert main(["detector", "train", "--out", str(out), *args]) == 2, args
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, (args, err)
    assert not out.exists()


# -- end to end ----------------------------------------------------------------------------------
@pytest.mark.slow
def test_cli_finetunes_exports_loadable_weights_and_resumes(user_set, tmp_path, capsys,
                                                            monkeypatch):
    """From the command line with the default recipe but a short schedule (FAST): the outputs,
    the fingerprint, the loss drop on the training frames, the class decision on our own
    airframes, loading by ``detector eval --weights``, and ``--resume`` (of a finished run, of
    an interrupted one, and refused with other settings)."""
    out = tmp_path / "ft"
    args = ["detector", "train", "--out", str(out), "--finetune", str(user_set["images"]),
            "--labels", str(user_set["labels"]), *FAST]
    assert main(args) == 0
    summary = json.loads((out / "finetune_summary.json").read_text())
    hist = (out / "training_history.csv").read_text().splitlines()
    assert hist[0].startswith("epoch,loss,") and "val_ap50,val_ap30" in hist[0]
    assert [r.split(",")[0] for r in hist[1:]] == ["0", "1", "2"]  # 0: the initial weights
    assert (out / "training_curves.png").stat().st_size > 0
    assert summary["data"]["frames"] == FRAMES and summary["split"]["by"] == "frames"
    assert summary["split"]["train_frames"] + summary["split"]["val_frames"] == FRAMES
    fp = data_fingerprint(open_user_set(user_set["images"], user_set["labels"]),
                          user_set["images"])
    assert summary["data"]["files_sha256"] == fp["files_sha256"]
    assert summary["config"]["lr"] == 3e-4 and summary["config"]["mix"] == 0.25
    assert summary["rendered_frames_mixed"] == mixed_frames(summary["split"]["train_frames"],
                                                             0.25)
    assert summary["weights"]["path"].endswith("uav_yolo_pico.pt")
    # The loss of the training frames (whole frames, eval mode) with the last epoch's weights:
    # the shipped model's is high on the inverted frames (5.57) and ten steps at the default
    # rate take it down by 14.5 % (to 4.76) on this machine. The run is seeded and
    # deterministic for one thread; the bound, a 7 % drop (under half the measured one), leaves
    # room for another CPU's float rounding, while a run that learned nothing (or trained the
    # wrong weights) fails it.
    loss = summary["train_loss"]
    assert loss["frames"] == summary["split"]["train_frames"]
    assert loss["initial"] > 5.0 and loss["last_epoch"] < 0.93 * loss["initial"], loss
    # the exported weights: the format of the shipped ones, the best epoch's EMA weights (the
    # initial ones when no epoch beat them on the few validation frames)
    best = summary["best_epoch"]
    doc = torch.load(out / "weights.pt", map_location="cpu", weights_only=True)
    assert doc["extra"]["finetune_best_epoch"] == best in (0, 1, 2)
    assert summary["improved_on_initial"] == (best > 0)
    if best == 0:
        assert loss["exported"] == loss["initial"]
    load_weights(out / "weights.pt")
    # The type decision on our airframes (the frames themselves, not inverted), last epoch's
    # weights: the wing type of the truths found at the operating score stays right. The class
    # layers get no gradient from the untyped labels, but the shared features move. The shipped
    # model's is right for 9 of 11 here (0.866 held out), and after ten steps the same 9; the
    # bound keeps the tuned model within one of the shipped one on the same truths, which a head
    # that lost the type (a coin flip: P(≥ 8 of 11) = 0.11) fails.
    ds = DetectionDataset(user_set["ds"])
    model = load_weights()
    model.load_state_dict(torch.load(out / "checkpoint.pt", weights_only=True)["ema"])
    right = {}
    for name, det in (("shipped", UavDetector.load()), ("tuned", UavDetector(model))):
        hits = []
        for k in range(FRAMES):
            t, d = ds.truth(k), ImageDetections(*det.raw([ds.image(k)])[0])
            m = match_agnostic(d, t, 0.5, 0.3)
            hits += [d.classes[m.gt_det[g]] == t.classes[g] for g in np.flatnonzero(
                m.gt_matched & ~t.ignore_mask())]
        right[name] = (sum(hits), len(hits))
    assert right["shipped"][1] >= 10 and right["shipped"][0] >= right["shipped"][1] - 3, right
    assert right["tuned"][1] >= 10 and right["tuned"][0] >= right["shipped"][0] - 1, right
    # detector eval --weights reads them
    ev = tmp_path / "eval"
    assert main(["detector", "eval", "--out", str(ev), "--weights", str(out / "weights.pt"),
                 "--images", str(user_set["images"]), "--labels", str(user_set["labels"]),
                 "--replicates", "20"]) == 0
    assert json.loads((ev / "detector_eval_real.json").read_text())["weights"] == str(
        out / "weights.pt")
    # --resume of a finished run trains nothing and exports the same weights
    capsys.readouterr()
    assert main([*args, "--resume"]) == 0
    assert (out / "training_history.csv").read_text().splitlines() == hist
    again = torch.load(out / "weights.pt", weights_only=True)["state_dict"]
    assert again.keys() == doc["state_dict"].keys()
    assert all(torch.equal(v, doc["state_dict"][k]) for k, v in again.items())
    # ... and refuses to continue with other settings
    assert main([*args, "--resume", "--lr", "1e-3"]) == 2
    assert "other data, weights or settings" in capsys.readouterr().err
    # a run interrupted after epoch 1 (its checkpoint written) and resumed is the same run
    import detectors.finetune as ft

    write_logs, calls = ft._write_logs, []

    def interrupted(folder, history):
        write_logs(folder, history)
        calls.append(len(history))
        if len(calls) == 2:  # the initial row, then epoch 1
            raise KeyboardInterrupt

    monkeypatch.setattr(ft, "_write_logs", interrupted)
    other = [*args[:3], str(tmp_path / "ft2"), *args[4:]]
    assert main(other) == 130
    monkeypatch.undo()
    assert len((tmp_path / "ft2" / "training_history.csv").read_text().splitlines()) == 3
    assert main([*other, "--resume"]) == 0
    resumed = torch.load(tmp_path / "ft2" / "weights.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(v, doc["state_dict"][k]) for k, v in resumed.items())
    last = [torch.load(p / "checkpoint.pt", weights_only=True)["ema"] for p in (out,
                                                                              tmp_path / "ft2")]
    assert all(torch.equal(v, last[1][k]) for k, v in last[0].items())
    rows = (tmp_path / "ft2" / "training_history.csv").read_text().splitlines()
    assert [r.split(",")[:-2] for r in rows] == [r.split(",")[:-2] for r in hist]  # no times


@pytest.mark.slow
def test_coco_set_by_sequence_without_renders_leaves_the_class_layers(user_set, tmp_path):
    """A COCO set, whole sequences held out, ``mix`` 0 (no typed label at all) for one epoch:
    the class branch's own weights are the shipped ones up to AdamW's weight decay (a relative
    change of lr·wd·steps = 3e-4·5e-4·4 ≈ 6e-7), while the objectness layers have learned."""
    out = finetune(tmp_path / "ft", user_set["images"], user_set["coco"], "coco",
                   sequences=user_set["seq"], seed=2,
                   cfg=FinetuneConfig(epochs=1, batch_size=4, mix=0.0, threads=1),
                   progress=False)
    summary = json.loads((tmp_path / "ft" / "finetune_summary.json").read_text())
    assert summary["split"]["by"] == "sequences" and summary["rendered_frames_mixed"] == 0
    assert summary["data"]["format"] == "coco"
    held = summary["split"]["val_sequences"]
    assert held and set(held) <= {"a", "b", "c"}
    # the exported weights may be the initial ones (if the epoch did not beat them): compare
    # the last epoch's EMA weights, from the checkpoint
    ck = torch.load(tmp_path / "ft" / "checkpoint.pt", weights_only=True)
    ema = ck["ema"]
    ship = load_weights().state_dict()
    cls_keys = [k for k in ship if k.startswith(("head.cls_convs", "head.cls_preds"))
                and not any(s in k for s in ("running_", "num_batches"))]
    obj_keys = [k for k in ship if k.startswith("head.obj_preds")]
    assert cls_keys and obj_keys
    for k in cls_keys:
        assert torch.allclose(ema[k], ship[k], rtol=1e-5, atol=1e-8), k
    assert max(float((ema[k] - ship[k]).abs().max()) for k in obj_keys) > 1e-4
    assert load_weights(out).cfg == load_weights().cfg
