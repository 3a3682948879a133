"""Fine-tuning the detector on labelled frames of one's own (``detector train --finetune DIR``).

The frames and labels are read by the loaders of ``detector eval --images --labels``
(:class:`detectors.labelled_set.LabelledSet`: YOLO or COCO, ``--resize WxH``), and the training
is the loop of :mod:`detectors.yolo.train` (:func:`detectors.yolo.train.run_epochs`) started from
the shipped weights (or ``--weights``), with:

- **Untyped labels.** The labels of these loaders carry no airframe type, so every box is a
  target of unknown type (class :data:`detectors.yolo.loss.UNTYPED`). It trains the
  objectness and the box; its class loss is masked (:mod:`detectors.yolo.loss` says
  why: a "UAV" target on both classes would erase the quadrotor/hexacopter decision, a target
  on the best class would reinforce the current guess). The type head learns only from typed
  labels: those of the rendered frames mixed in.
- **Rendered frames mixed in** (``mix``, default 0.25 of the crops): frames of the training
  generator seed (101, :data:`detectors.yolo.train.DATA_SEED_TRAIN`, the shipped model's own
  training data), with their airframe types, so the model keeps detecting and typing our
  airframes while it learns the user's frames (rehearsal). ``mix`` = m renders
  ⌈m/(1 − m)·N⌉ frames for N training frames of the user's, cached in ``data_dir`` (a detector
  run's data folder with ≥ that many frames of seed 101 is reused); every epoch draws each
  frame once, so m of the crops are renders. ``mix`` 0: the user's frames alone.
- **Frames as the detector sees them.** No resizing (only ``--resize``, as in eval): training
  crops of 320×256 px, a frame smaller than that taken whole and padded at the right and
  bottom with grey 114, as inference pads frames to multiples of 32
  (:func:`detectors.dataset.pad_frame`); validation runs on whole frames, padded the same way.
- **A validation split held out** from the user's frames: whole sequences when ``sequences``
  names them (as ``detector eval --sequences``; neighbouring frames of a video are
  near-duplicates, so a frame split would leak), else a seeded split of frames; ``val_fraction``
  of the frames (at least one frame or sequence each side).
- **Validation each epoch** (EMA weights): class-agnostic AP at IoU 0.5 and 0.3, recall and
  false alarms at the operating score (:func:`detectors.labelled_eval.group_metrics`, the
  metrics of ``detector eval --images``); epoch 0 is the initial weights.
- **Best epoch exported, early stop**: the weights of the epoch with the best validation AP50
  (ties: AP30, then the earlier epoch), the initial weights included (if no epoch beats them,
  the run says so and exports them); training stops after ``patience`` epochs without a better
  one.
- **A gentler recipe** than training from scratch (:class:`FinetuneConfig`): AdamW at lr 3e-4
  (a tenth of the from-scratch 3e-3), one warm-up epoch (the optimiser's moments start at zero
  on weights that are already good), cosine to 5 %, 12 epochs of batch 16; EMA decay 0.99
  ramped over 100 updates (a run is a few hundred updates, not 5500).

Outputs in ``out``: ``weights.pt`` (the shipped weights' format, for ``detector eval
--weights``), ``training_history.csv``, ``training_curves.png``, ``finetune_summary.json``
(settings, the data's fingerprint, the split, initial and best validation metrics, the loss of
up to 64 training frames for the initial, the last epoch's and the exported weights),
``checkpoint.pt`` (after every epoch, atomic;
``resume`` continues a run with the same data and settings).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from detectors.dataset import (
    LABELS_FILE,
    ConcatFrames,
    CropConfig,
    DetectionDataset,
    FrameSource,
    SubsetFrames,
    ensure_dataset,
)
from detectors.errors import ModelConfigError, WeightsError
from detectors.labelled_set import IMAGE_SUFFIXES, LabelledSet, LabelledSetError, load_sequences
from detectors.yolo.infer import DEFAULT_WEIGHTS, load_weights, save_weights, to_tensor
from detectors.yolo.loss import UNTYPED, LossConfig, detection_loss
from detectors.yolo.metrics import ImageTruth
from detectors.yolo.model import YoloDetector, make_grids, num_parameters
from detectors.yolo.train import (
    DATA_SEED_TRAIN,
    ModelEMA,
    TrainConfig,
    _plot,
    _resume,
    _Run,
    _save_checkpoint,
    new_run,
    run_epochs,
)
from testbed.io import atomic

WEIGHTS_FILE = "weights.pt"
HISTORY_FILE = "training_history.csv"
CURVES_FILE = "training_curves.png"
SUMMARY_FILE = "finetune_summary.json"
CHECKPOINT_FILE = "checkpoint.pt"
IOUS = (0.5, 0.3)
LOSS_FRAMES = 64  # training frames (at most) whose loss is reported before and after
SPLIT_STREAM = 1_000_003  # the split's rng: default_rng([seed, SPLIT_STREAM]); epochs use [seed, e]

HISTORY_COLUMNS = [
    "epoch", "loss", "loss_box", "loss_obj", "loss_cls", "positives_per_image", "lr",
    "val_ap50", "val_ap30", "val_recall50_at_operating", "val_recall30_at_operating",
    "val_false_alarms_per_frame", "epoch_s", "wall_s",
]


class FinetuneInputError(LabelledSetError):
    """The user's labelled frames cannot be fine-tuned on (no targets, frames too small)."""


class EmptySplitError(FinetuneInputError):
    """The training or the validation split would be empty or hold no required target."""


@dataclasses.dataclass(frozen=True)
class FinetuneConfig:
    """The fine-tuning recipe (module docstring). ``val_fraction``: share of the frames held
    out; ``mix``: share of the crops from rendered frames; ``patience``: epochs without a better
    validation AP50 before stopping."""

    epochs: int = 12
    batch_size: int = 16
    lr: float = 3e-4
    weight_decay: float = 5e-4
    warmup_epochs: float = 1.0
    final_lr_ratio: float = 0.05
    ema_decay: float = 0.99
    ema_ramp: float = 100.0
    patience: int = 4
    mix: float = 0.25
    val_fraction: float = 0.2
    threads: int = 2
    render_seed: int = DATA_SEED_TRAIN
    crop: CropConfig = dataclasses.field(default_factory=CropConfig)
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.patience < 1 or self.threads < 1:
            raise ModelConfigError("finetune: epochs, batch_size, patience, threads must be >= 1")
        if not 0.0 <= self.mix <= 0.9:
            raise ModelConfigError(f"--mix {self.mix}: a share of the crops in [0, 0.9]")
        if not 0.0 < self.val_fraction <= 0.5:
            raise ModelConfigError(f"--val-fraction {self.val_fraction}: a share of the frames "
                                   "in (0, 0.5]")
        if not self.lr > 0:
            raise ModelConfigError(f"--lr {self.lr}: must be > 0")

    def loop(self) -> TrainConfig:
        """The settings of the shared training loop."""
        return TrainConfig(epochs=self.epochs, batch_size=self.batch_size, lr=self.lr,
                           weight_decay=self.weight_decay, warmup_epochs=self.warmup_epochs,
                           final_lr_ratio=self.final_lr_ratio, ema_decay=self.ema_decay,
                           ema_ramp=self.ema_ramp, threads=self.threads, crop=self.crop,
                           loss=self.loss)


class UntypedFrames:
    """``source``'s frames with every truth of unknown airframe type (class :data:`UNTYPED`)."""

    def __init__(self, source: FrameSource):
        self.source = source

    def __len__(self) -> int:
        return len(self.source)

    def image(self, k: int) -> np.ndarray:
        return self.source.image(k)

    def truth(self, k: int) -> ImageTruth:
        t = self.source.truth(k)
        return ImageTruth(t.boxes, np.full(len(t.classes), UNTYPED, np.int64), t.ignore)


# -- the user's set ----------------------------------------------------------------------------
def open_user_set(images: str | Path, labels: str | Path, fmt: str | None = None,
                  resize: tuple[int, int] | None = None) -> LabelledSet:
    """The labelled set of ``--finetune IMAGES --labels LABELS`` (the loaders of ``detector
    eval``; their errors name ``--finetune`` for the images folder), checked to hold a target
    and frames the detector can take (≥ 32 px a side)."""
    try:
        ds = LabelledSet(images, labels, fmt, resize)
    except LabelledSetError as exc:
        msg = str(exc)
        if msg.startswith("--images "):
            raise type(exc)("--finetune " + msg[len("--images "):]) from None
        raise
    for e, m in zip(ds.entries, ds.images, strict=True):
        if min(m["width"], m["height"]) < 32:
            raise FinetuneInputError(f"--finetune {images}: {e.path.name} is {m['width']}×"
                                     f"{m['height']} px; the detector needs >= 32 px a side "
                                     "(--resize)")
    if not any(len(e.boxes) for e in ds.entries):
        raise FinetuneInputError(f"--labels {labels}: no box in any of the {len(ds)} images "
                                 f"of {images} ({', '.join(IMAGE_SUFFIXES)}); nothing to "
                                 "fine-tune on")
    return ds


@dataclasses.dataclass(frozen=True)
class Split:
    """Frame indices of the training and validation splits; ``by`` ``"sequences"`` or
    ``"frames"``; ``val_sequences`` the held-out sequence names (by sequences)."""

    train: tuple[int, ...]
    val: tuple[int, ...]
    by: str
    val_sequences: tuple[str, ...] = ()


def split_frames(n: int, fraction: float, seed: int, sequences: list[str] | None = None,
                 where: str = "--finetune") -> Split:
    """Hold out ``fraction`` of ``n`` frames: whole sequences (``sequences``: a name per frame)
    drawn in a seeded order until they hold at least that share, else a seeded choice of
    ``max(1, round(fraction·n))`` frames. Both splits keep at least one frame (sequence)."""
    rng = np.random.default_rng([seed, SPLIT_STREAM])
    if sequences is None:
        if n < 2:
            raise EmptySplitError(f"{where}: {n} frame; a training and a validation split need "
                                  "at least 2")
        k = min(n - 1, max(1, round(fraction * n)))
        val = np.sort(rng.permutation(n)[:k])
        train = np.setdiff1d(np.arange(n), val)
        return Split(tuple(map(int, train)), tuple(map(int, val)), "frames")
    names = list(dict.fromkeys(sequences))
    if len(names) < 2:
        raise EmptySplitError(f"--sequences: one sequence ({names[0]!r}) only; holding out "
                              "whole sequences needs at least 2")
    arr = np.asarray(sequences, object)
    held: list[str] = []
    for i in rng.permutation(len(names)):
        if len(held) == len(names) - 1 or (held and np.isin(arr, held).sum() >= fraction * n):
            break
        held.append(names[int(i)])
    mask = np.isin(arr, held)
    return Split(tuple(map(int, np.flatnonzero(~mask))), tuple(map(int, np.flatnonzero(mask))),
                 "sequences", tuple(sorted(held)))


def _check_split(ds: LabelledSet, split: Split) -> None:
    """Both splits hold a required (not ignored) target, else :class:`EmptySplitError`."""
    for name, idx in (("training", split.train), ("validation", split.val)):
        if sum(int((~ds.truth(k).ignore_mask()).sum()) for k in idx):
            continue
        if split.by == "sequences":
            raise EmptySplitError(f"--sequences: the {name} split (sequences "
                                  f"{', '.join(split.val_sequences)} held out; {len(idx)} "
                                  "frames) holds no labelled target")
        raise EmptySplitError(f"--val-fraction: the {name} split ({len(idx)} frames) holds no "
                              "labelled target; label more frames or change --seed")


def data_fingerprint(ds: LabelledSet, images: Path) -> dict:
    """The number of frames and boxes, a SHA-256 of the file list (each image's path under
    ``images`` and its size in bytes, in the set's order) and one of the labels as loaded
    (boxes in the evaluated frame, ignore flags)."""
    files, labels = hashlib.sha256(), hashlib.sha256()
    for e in ds.entries:
        try:
            name = e.path.resolve().relative_to(Path(images).resolve()).as_posix()
        except ValueError:
            name = e.path.name
        files.update(f"{name}\t{e.path.stat().st_size}\n".encode())
        labels.update(np.ascontiguousarray(e.boxes, np.float64).tobytes())
        labels.update(np.ascontiguousarray(e.ignore, bool).tobytes())
        labels.update(b"|")
    return {"frames": len(ds), "boxes": int(sum(len(e.boxes) for e in ds.entries)),
            "files_sha256": files.hexdigest(), "labels_sha256": labels.hexdigest()}


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _rendered_frames(data_dir: Path, n: int, seed: int, progress: bool) -> FrameSource:
    """``n`` rendered frames of generator seed ``seed``: the first ``n`` of a cached
    ``train_s{seed}_n{N}`` folder with N ≥ n (frame i depends on (seed, i) only), else
    rendered into ``data_dir/train_s{seed}_n{n}``."""
    for folder in sorted(data_dir.glob(f"train_s{seed}_n*")):
        if (folder / LABELS_FILE).exists():
            ds = DetectionDataset(folder)
            if ds.info.get("seed") == seed and len(ds) >= n:
                return SubsetFrames(ds, range(n))
    return ensure_dataset(data_dir / f"train_s{seed}_n{n}", n, seed, progress=progress)


def mixed_frames(n_user: int, mix: float) -> int:
    """Rendered frames to mix with ``n_user`` frames so a share ``mix`` of the crops are
    renders: ⌈mix/(1 − mix)·n_user⌉ (0 for ``mix`` 0)."""
    return 0 if mix <= 0 else math.ceil(mix / (1.0 - mix) * n_user - 1e-9)


# -- validation and loss -------------------------------------------------------------------------
def validate_frames(model: YoloDetector, val: FrameSource, batch: int = 4) -> dict:
    """Class-agnostic metrics of ``model`` on ``val`` (:func:`detectors.labelled_eval.
    group_metrics` at IoU 0.5 and 0.3, the detector's operating score), whole frames."""
    from detectors.evaluate import detections_for_ap
    from detectors.labelled_eval import frame_stats, group_metrics
    from detectors.yolo.infer import UavDetector

    det = UavDetector(copy.deepcopy(model))
    dets = detections_for_ap(det, val, progress=False, batch=batch)
    operating = max(det.nms.score_threshold, 0.01)
    stats = [frame_stats(d, val.truth(k), IOUS, operating) for k, d in enumerate(dets)]
    return group_metrics(stats, np.arange(len(stats)), IOUS)


def _val_columns(m: dict) -> dict:
    return {"val_ap50": m["ap50"], "val_ap30": m["ap30"],
            "val_recall50_at_operating": m["recall50_at_operating"],
            "val_recall30_at_operating": m["recall30_at_operating"],
            "val_false_alarms_per_frame": m["false_alarms_per_frame"]}


def _frame_targets(t: ImageTruth, w: int, h: int) -> torch.Tensor:
    """(G, 5) rows (class, x1, y1, x2, y2) of ``t`` clipped to the frame, boxes ≥ 1 px."""
    b = np.clip(np.asarray(t.boxes, float).reshape(-1, 4), 0, [w, h, w, h])
    keep = (b[:, 2] - b[:, 0] >= 1) & (b[:, 3] - b[:, 1] >= 1)
    rows = np.concatenate([np.asarray(t.classes, float).reshape(-1, 1), b], 1)[keep]
    return torch.from_numpy(rows.astype(np.float32)).reshape(-1, 5)


@torch.no_grad()
def frame_loss(model: YoloDetector, source: FrameSource, indices=None,
               cfg: LossConfig | None = None) -> float:
    """Mean over frames (``indices``, default all) of the training loss
    (:func:`detectors.yolo.loss.detection_loss`, class −1 untyped) of ``model``
    in eval mode on each whole frame, padded to multiples of 32 as at inference."""
    was = model.training
    model.eval()
    try:
        losses = []
        for k in range(len(source)) if indices is None else indices:
            img = source.image(int(k))
            x, H, W = to_tensor([img])
            t = _frame_targets(source.truth(int(k)), img.shape[1], img.shape[0])
            losses.append(float(detection_loss(model(x), make_grids(H, W), [t],
                                                       cfg).total))
        return float(np.mean(losses)) if losses else float("nan")
    finally:
        model.train(was)


# -- the run ---------------------------------------------------------------------------------
def _json(obj):
    """``obj`` as JSON gives it back (tuples → lists; NaN → None)."""
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v
    return clean(json.loads(json.dumps(obj, default=str)))


def _better(row: dict, best: dict) -> bool:
    """Whether ``row`` beats ``best`` on validation: AP50, then AP30 (a tie keeps ``best``)."""
    return (row["val_ap50"], row["val_ap30"]) > (best["val_ap50"], best["val_ap30"])


def _describe(row: dict) -> str:
    return (f"epoch {row['epoch']}: loss {row['loss']:.3f}  val AP50 {row['val_ap50']:.3f}  "
            f"AP30 {row['val_ap30']:.3f}  ({row['epoch_s']:.0f} s)")


def _write_logs(out: Path, history: list[dict]) -> None:
    atomic.write_csv(out / HISTORY_FILE, HISTORY_COLUMNS,
                     [[h[c] for c in HISTORY_COLUMNS] for h in history])
    _plot(history, out / CURVES_FILE,
          (("val_ap50", "AP50", "o-"), ("val_ap30", "AP30", "s-")),
          "validation AP, your frames (EMA weights)")


def finetune(
    out: str | Path,
    images: str | Path,
    labels: str | Path,
    fmt: str | None = None,
    resize: tuple[int, int] | None = None,
    sequences: str | Path | None = None,
    weights: str | Path | None = None,
    cfg: FinetuneConfig | None = None,
    seed: int = 0,
    resume: bool = False,
    data_dir: str | Path | None = None,
    progress: bool = True,
) -> Path:
    """Fine-tune ``weights`` (default the shipped ones) on the labelled frames ``images`` /
    ``labels`` (``fmt`` yolo or coco, ``resize`` (W, H), ``sequences`` a CSV or JSON as for
    ``detector eval``) into ``out`` (module docstring); returns the path of the exported
    weights. ``seed``: the split and the crops; ``data_dir``: the rendered frames' cache
    (default ``out/data``)."""
    cfg = cfg or FinetuneConfig()
    out, images = Path(out), Path(images)
    ds = open_user_set(images, labels, fmt, resize)
    names = load_sequences(sequences, ds.stems) if sequences is not None else None
    split = split_frames(len(ds), cfg.val_fraction, seed, names)
    _check_split(ds, split)
    weights_path = Path(weights) if weights is not None else DEFAULT_WEIGHTS
    init = load_weights(weights_path).train()
    settings = _json({
        "config": dataclasses.asdict(cfg), "seed": seed,
        "weights": {"path": str(weights_path), "sha256": _file_sha256(weights_path)},
        "data": {**data_fingerprint(ds, images), "images": str(images), "labels": str(labels),
                 "format": ds.format, "resize": list(resize) if resize else None,
                 "sequences": str(sequences) if sequences is not None else None},
        "split": {"by": split.by, "train_frames": len(split.train),
                  "val_frames": len(split.val), "val_sequences": list(split.val_sequences),
                  "val_frames_sha256": hashlib.sha256(
                      "\n".join(ds.stems[k] for k in split.val).encode()).hexdigest()},
    })
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        out.mkdir(parents=True, exist_ok=True)
        return _run(out, ds, split, init, cfg, settings, seed, resume,
                    Path(data_dir) if data_dir is not None else out / "data", progress)
    finally:
        torch.set_num_threads(threads)


def _run(out: Path, ds: LabelledSet, split: Split, init: YoloDetector, cfg: FinetuneConfig,
         settings: dict, seed: int, resume: bool, data_dir: Path, progress: bool) -> Path:
    t0 = time.time()
    user_train = UntypedFrames(SubsetFrames(ds, split.train))
    val = SubsetFrames(ds, split.val)
    val_batch = 1 if len({(ds.images[k]["width"], ds.images[k]["height"])
                          for k in split.val}) > 1 else 4
    n_render = mixed_frames(len(user_train), cfg.mix)
    parts: list[FrameSource] = [user_train]
    if n_render:
        parts.append(_rendered_frames(data_dir, n_render, cfg.render_seed, progress))
    train_src = ConcatFrames(parts)
    t_data = time.time() - t0
    loop = cfg.loop()
    iters = max(1, math.ceil(len(train_src) / cfg.batch_size))
    loss_idx = np.sort(np.random.default_rng([seed, SPLIT_STREAM + 1]).permutation(
        len(user_train))[:LOSS_FRAMES])

    run = new_run(loop, seed, init)
    ckpt_path = out / CHECKPOINT_FILE
    state: dict
    if resume and ckpt_path.exists():
        ck = _resume(run, ckpt_path, seed)
        if ck.get("finetune") != json.dumps(settings, sort_keys=True):
            raise WeightsError(f"checkpoint {ckpt_path}: made with other data, weights or "
                               "settings than these; use a new --out or leave out --resume")
        state = {k: ck[k] for k in ("best_state", "best_row", "stale", "stopped", "initial")}
    else:
        t_val = time.time()
        m0 = validate_frames(run.ema.ema, val, val_batch)
        row0 = {c: float("nan") for c in HISTORY_COLUMNS}
        row0.update({"epoch": 0, "lr": 0.0, **{k: float("nan") if v is None else float(v)
                                                  for k, v in _val_columns(m0).items()},
                     "epoch_s": time.time() - t_val, "wall_s": 0.0})
        run.history = [row0]
        state = {"best_state": copy.deepcopy(run.ema.ema.state_dict()), "best_row": row0,
                 "stale": 0, "stopped": False,
                 "initial": {"val": _json(m0),
                             "train_loss": frame_loss(init, user_train, loss_idx, cfg.loss)}}
        _write_logs(out, run.history)
        if progress:
            tqdm.write(f"initial weights: val AP50 {row0['val_ap50']:.3f}  AP30 "
                       f"{row0['val_ap30']:.3f} on {len(val)} held-out frames")

    def validate(ema: ModelEMA) -> dict:
        return _val_columns(validate_frames(ema.ema, val, val_batch))

    def on_epoch(run: _Run, epoch: int, row: dict) -> bool:
        if _better(row, state["best_row"]):
            state.update(best_state=copy.deepcopy(run.ema.ema.state_dict()), best_row=row,
                         stale=0)
        else:
            state["stale"] += 1
        state["stopped"] = state["stale"] >= cfg.patience
        _save_checkpoint(ckpt_path, run, epoch, seed, row["wall_s"],
                         {"finetune": json.dumps(settings, sort_keys=True), **state})
        _write_logs(out, run.history)
        return state["stopped"]

    if not state["stopped"]:
        run_epochs(run, train_src, loop, seed, iters, validate, on_epoch, progress,
                   fill=True, describe=_describe)
    return _export(out, run, init, state, settings, user_train, loss_idx, cfg, n_render,
                   iters, t_data, progress)


def _export(out: Path, run: _Run, init: YoloDetector, state: dict, settings: dict,
            user_train: FrameSource, loss_idx: np.ndarray, cfg: FinetuneConfig, n_render: int,
            iters: int, t_data: float, progress: bool) -> Path:
    best = YoloDetector(init.cfg)
    best.load_state_dict(state["best_state"])
    best.eval()
    row = state["best_row"]
    epochs_run = int(run.history[-1]["epoch"]) if run.history else 0
    exported_loss = frame_loss(best, user_train, loss_idx, cfg.loss)
    last_loss = (frame_loss(run.ema.ema, user_train, loss_idx, cfg.loss) if epochs_run
                 else state["initial"]["train_loss"])
    info = {
        "finetuned_from": settings["weights"]["path"],
        "finetune_best_epoch": int(row["epoch"]),
        "val_ap50": _json(row["val_ap50"]), "val_ap30": _json(row["val_ap30"]),
        "frames": settings["data"]["frames"], "files_sha256": settings["data"]["files_sha256"],
        "seed": settings["seed"],
    }
    path = save_weights(out / WEIGHTS_FILE, best, extra=info)
    improved = int(row["epoch"]) > 0
    summary = {
        **settings,
        "rendered_frames_mixed": n_render,
        "iterations_per_epoch": iters,
        "parameters": num_parameters(best),
        "epochs_run": epochs_run,
        "early_stopped": bool(state["stopped"]) and epochs_run < cfg.epochs,
        "best_epoch": int(row["epoch"]),
        "improved_on_initial": improved,
        "initial": state["initial"],
        "best": {k: row[k] for k in HISTORY_COLUMNS},
        "train_loss": {"frames": len(loss_idx), "initial": state["initial"]["train_loss"],
                       "last_epoch": last_loss, "exported": exported_loss},
        "data_s": t_data,
        "train_wall_s": run.history[-1]["wall_s"] if run.history else 0.0,
        "weights_out": str(path),
    }
    atomic.write_json(out / SUMMARY_FILE, _json(summary))
    if progress:
        tqdm.write(f"best epoch {row['epoch']}: val AP50 {row['val_ap50']:.3f}  AP30 "
                   f"{row['val_ap30']:.3f}" + ("" if improved else
                                              " (no epoch beat the initial weights; "
                                              "exported them unchanged)"))
    return path
