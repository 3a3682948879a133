"""Training of the second stage (:mod:`detectors.wing_head`): wing type, background and box
refinement.

Data as for the range head (:mod:`detectors.range_train`): every required truth of the
training split (seed 101) with its box jittered by the detector's *measured* box noise on the
validation split (seed 202), horizontal flips (p ½); and, as background ("not a multirotor"),
every distractor body of the training labels and the detector's own false alarms on the
training frames (score ≥ 0.05, IoU < 0.1 with every truth and distractor;
:func:`detectors.range_train.background_items`), jittered the same way. Since the noise was
measured on matched boxes only (IoU ≥ 0.5), a fraction of the draws is scaled up
(``WingTrainConfig.tail``) so that the refinement also sees the detector's near misses.
Validation: the validation split's detector boxes (matched truths, operating score) and its
background samples.

Loss: cross-entropy over the airframe classes and background, plus, on targets only, the mean
smooth-L1 (β = 1/9, Fast R-CNN) of the normalised box deltas (:data:`DELTA_STD`) that take the
jittered box to the true one. AdamW, linear warm-up then cosine decay (the range head's
schedule), seeded (``numpy.random.default_rng([seed, epoch])``, torch's seed), one torch
thread: same seed → same weights. The weights kept are those of the last epoch (no selection
on validation).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from detectors.errors import ModelConfigError
from detectors.range_head import HeadConfig, to_batch
from detectors.range_train import (
    BoxNoise,
    CropSet,
    RangeTrainConfig,
    lr_schedule,
    prepare_splits,
    sample_crops,
    write_run,
)
from detectors.wing_head import (
    BACKGROUND,
    DELTA_STD,
    SecondLook,
    WingConfig,
    WingHead,
    WingNet,
    appearance_features,
    apply_deltas,
    encode_deltas,
    mirror_deltas,
)
from detectors.yolo.boxes import aligned_iou_giou
from testbed.io import atomic

HISTORY_COLUMNS = ["epoch", "lr", "train_loss", "train_box_loss", "val_loss", "val_accuracy",
                   "val_accuracy_3_40m", "val_background_rejected", "val_targets_kept",
                   "val_iou_median_detector", "val_iou_median_refined", "epoch_s"]


@dataclasses.dataclass(frozen=True)
class WingTrainConfig:
    """Recipe (ASSUMPTIONS chosen on the validation split, not on held-out frames)."""

    # 40 epochs with hard_repeat 3 (4 800 steps): fewer epochs under-fit (train and validation
    # loss alike); the validation comparison is on the detector results page.
    epochs: int = 40
    batch_size: int = 128
    lr: float = 3e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    final_lr_ratio: float = 0.02
    flip_p: float = 0.5
    # ASSUMPTION: 40 % of the jitter draws scaled by U(1, 2.5), which reaches the IoU 0.3–0.5
    # near misses of the detector (the measured noise has IoU ≥ 0.5 by construction).
    tail: tuple[float, float] | None = (0.4, 2.5)  # None: the measured noise as it is
    box_weight: float = 1.0
    # Each target that is not clean (truncated by the frame edge or < 95 % visible) is drawn
    # this many times per epoch (1: once, like every other sample): most wrong wing types at
    # 3–40 m on validation are on such cut targets.
    hard_repeat: int = 3
    net: WingConfig = dataclasses.field(default_factory=WingConfig)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 2 or not self.lr > 0:
            raise ModelConfigError(
                f"WingTrainConfig: epochs ≥ 1, batch_size ≥ 2, lr > 0 (got {self.epochs}, "
                f"{self.batch_size}, {self.lr})")
        if type(self.hard_repeat) is not int or self.hard_repeat < 1:
            raise ModelConfigError(f"WingTrainConfig: hard_repeat must be an int ≥ 1, got "
                                   f"{self.hard_repeat}")

    @classmethod
    def classes_only(cls, **kw) -> WingTrainConfig:
        """A classifier-only recipe: 48 epochs, airframe classes only (no background output or
        samples, no refinement) and the measured box noise without the heavier tail."""
        kw = {"epochs": 48, "hard_repeat": 1, **kw}
        return cls(tail=None, net=WingConfig(background=False, refine=False), **kw)

    @property
    def crops(self) -> HeadConfig:
        """The crop geometry as the shared crop builders take it."""
        return HeadConfig(crop=self.net.crop)

    def schedule(self) -> RangeTrainConfig:
        """The learning-rate schedule in the range head's form (for
        :func:`detectors.range_train.lr_schedule`)."""
        return RangeTrainConfig(epochs=self.epochs, lr=self.lr, warmup_steps=self.warmup_steps,
                                final_lr_ratio=self.final_lr_ratio)


def epoch_pool(cs: CropSet, hard_repeat: int) -> np.ndarray:
    """The sample indices one epoch draws from: every sample once, and each target that is not
    ``clean`` ``hard_repeat`` − 1 more times (``WingTrainConfig.hard_repeat``)."""
    base = np.arange(len(cs))
    hard = np.flatnonzero((cs.true_cls >= 0) & ~np.asarray(cs.clean, bool))
    return np.concatenate([base, np.tile(hard, hard_repeat - 1)])


def wing_inputs(cs: CropSet, idx: np.ndarray, cfg: WingTrainConfig,
                rng: np.random.Generator | None = None, noise: BoxNoise | None = None,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(crops, appearance features, class labels (B,) with background = :data:`BACKGROUND`,
    box-delta targets (B, 4) in the crop's orientation, NaN for background) of ``idx``; with
    ``rng`` and ``noise`` jittered and flipped as in training."""
    c, f, boxes, _, _, flipped = sample_crops(cs, idx, cfg.crops, rng, noise,
                                              cfg.flip_p if rng is not None else 0.0,
                                              cfg.tail if rng is not None else None)
    y = cs.true_cls[idx].astype(np.int64)
    y = np.where(y < 0, BACKGROUND, y)
    d = np.full((len(idx), 4), np.nan)
    pos = y != BACKGROUND
    if pos.any():
        d[pos] = encode_deltas(boxes[pos], cs.target[idx][pos])
        d[pos & flipped] = mirror_deltas(d[pos & flipped])
    return c, appearance_features(f), y, d


def predict_wing(head: WingHead, cs: CropSet, cfg: WingTrainConfig) -> SecondLook:
    """The head's outputs over every sample of ``cs`` at its own box (no jitter)."""
    out = []
    for i0 in range(0, len(cs), 256):
        idx = np.arange(i0, min(len(cs), i0 + 256))
        c, f, _, _ = wing_inputs(cs, idx, cfg)
        out.append(head.predict(c, f))
    return SecondLook(np.concatenate([o.p_class for o in out]),
                      np.concatenate([o.p_multirotor for o in out]),
                      None if out[0].deltas is None else np.concatenate([o.deltas for o in out]))


def wing_metrics(look: SecondLook, cs: CropSet) -> dict:
    """On the targets of ``cs``: ``val_loss`` −ln P(true class and a multirotor) (the 3-way
    cross-entropy of a head with background), the accuracy of the airframe class (overall and
    at 3–40 m), the detector's accuracy, the share kept as multirotor (P ≥ ½) and the median
    IoU with the truth of the given and of the refined boxes (clipped to the frame); on its
    background samples: the share rejected (P(multirotor) < ½)."""
    tgt = cs.true_cls >= 0
    y = cs.true_cls[tgt]
    prob = look.p_class[tgt] * look.p_multirotor[tgt, None]
    pred = look.p_class[tgt].argmax(axis=1)
    near = (cs.range_m[tgt] >= 3) & (cs.range_m[tgt] <= 40)
    box, truth = cs.box[tgt], cs.target[tgt]
    refined = box
    if look.deltas is not None:
        hw = cs.hw[tgt][:, ::-1]  # (W, H)
        refined = np.clip(apply_deltas(box, look.deltas[tgt]), 0.0, np.tile(hw, 2))
    iou_before = aligned_iou_giou(torch.from_numpy(box), torch.from_numpy(truth))[0].numpy()
    iou_after = aligned_iou_giou(torch.from_numpy(refined), torch.from_numpy(truth))[0].numpy()
    bg = ~tgt
    return {
        "val_loss": float(-np.mean(np.log(np.clip(prob[np.arange(len(y)), y], 1e-12, 1)))),
        "val_accuracy": float(np.mean(pred == y)),
        "val_accuracy_3_40m": float(np.mean(pred[near] == y[near])) if near.any() else None,
        "val_accuracy_detector": float(np.mean(cs.cls[tgt] == y)),
        "val_targets_kept": float(np.mean(look.p_multirotor[tgt] >= 0.5)),
        "val_background_rejected": (float(np.mean(look.p_multirotor[bg] < 0.5)) if bg.any()
                                    else None),
        "val_iou_median_detector": float(np.median(iou_before)),
        "val_iou_median_refined": float(np.median(iou_after)),
    }


def second_stage_loss(out: torch.Tensor, y: np.ndarray, d: np.ndarray,
                      cfg: WingConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """(class cross-entropy, box loss) of network outputs ``out`` for labels ``y`` and delta
    targets ``d`` (NaN rows: no box target); the box loss is 0 without refinement."""
    n = cfg.n_logits
    yt = torch.from_numpy(y)
    if not cfg.background:
        keep = yt != BACKGROUND
        ce = torch.nn.functional.cross_entropy(out[keep, :n], yt[keep])
    else:
        ce = torch.nn.functional.cross_entropy(out[:, :n], yt)
    pos = torch.from_numpy(np.isfinite(d).all(axis=1))
    if not cfg.refine or not bool(pos.any()):
        return ce, out.sum() * 0.0
    target = torch.from_numpy((d[pos.numpy()] / DELTA_STD).astype(np.float32))
    box = torch.nn.functional.smooth_l1_loss(out[pos, n:], target, beta=1.0 / 9)
    return ce, box


def train_wing(train: CropSet, val: CropSet, noise: BoxNoise,
               cfg: WingTrainConfig | None = None, seed: int = 0, progress: bool = True,
               history_csv: Path | None = None) -> tuple[WingHead, list[dict]]:
    """Train the second stage (module docstring); returns it and the per-epoch history."""
    cfg = cfg or WingTrainConfig()
    torch.manual_seed(seed)
    net = WingNet(cfg.net)
    head = WingHead(net)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    pool = epoch_pool(train, cfg.hard_repeat)
    steps_per_epoch = max(1, len(pool) // cfg.batch_size)
    total = cfg.epochs * steps_per_epoch
    sched = cfg.schedule()
    history: list[dict] = []
    step = 0
    bar = tqdm(total=total, desc="train second stage", disable=not progress, unit="batch")
    for epoch in range(cfg.epochs):
        t0 = time.perf_counter()
        rng = np.random.default_rng([seed, epoch])
        perm = pool[rng.permutation(len(pool))]
        net.train()
        losses, box_losses = [], []
        for b in range(steps_per_epoch):
            idx = perm[b * cfg.batch_size : (b + 1) * cfg.batch_size]
            c, f, y, d = wing_inputs(train, idx, cfg, rng, noise)
            lr = lr_schedule(sched, step, total)
            for gr in opt.param_groups:
                gr["lr"] = lr
            ce, box = second_stage_loss(net(*to_batch(c, f)), y, d, cfg.net)
            loss = ce + cfg.box_weight * box
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            opt.step()
            losses.append(float(ce.detach()))
            box_losses.append(float(box.detach()))
            step += 1
            bar.update(1)
            bar.set_postfix(ce=f"{np.mean(losses[-20:]):.3f}",
                            box=f"{np.mean(box_losses[-20:]):.3f}")
        net.eval()
        row = {"epoch": epoch + 1, "lr": lr, "train_loss": float(np.mean(losses)),
               "train_box_loss": float(np.mean(box_losses))}
        row.update(wing_metrics(predict_wing(head, val, cfg), val))
        row["epoch_s"] = time.perf_counter() - t0
        history.append(row)
        if history_csv is not None:
            atomic.write_csv(history_csv, HISTORY_COLUMNS,
                             [[h[c] for c in HISTORY_COLUMNS] for h in history])
        if progress:
            rej = row["val_background_rejected"]
            tqdm.write(f"epoch {epoch + 1}: train ce {row['train_loss']:.4f} box "
                       f"{row['train_box_loss']:.4f}  val ce {row['val_loss']:.4f}  accuracy "
                       f"{row['val_accuracy']:.4f} (detector {row['val_accuracy_detector']:.4f})"
                       f"  background rejected {'-' if rej is None else f'{rej:.3f}'}  median "
                       f"IoU {row['val_iou_median_detector']:.3f} → "
                       f"{row['val_iou_median_refined']:.3f}  ({row['epoch_s']:.0f} s)")
    bar.close()
    head.info = {"seed": seed, "recipe": dataclasses.asdict(cfg), "train_samples": len(train),
                 "train_draws_per_epoch": len(pool),
                 "train_background_samples": int(np.sum(train.true_cls < 0)),
                 "val_samples": len(val), "val": history[-1] if history else None}
    return head, history


def train_wing_on_splits(
    out: str | Path,
    weights: str | Path | None = None,
    data_dir: str | Path | None = None,
    seed: int = 0,
    cfg: WingTrainConfig | None = None,
    train_frames: int = 8000,
    val_frames: int = 600,
    save_to: str | Path | None = None,
    progress: bool = True,
) -> tuple[WingHead, Path]:
    """``dpi-testbed detector train-wing``: render (or reuse, under ``data_dir``, default
    ``out/data``) the training (seed 101) and validation (seed 202) splits, measure the box noise
    of the detector ``weights`` on the validation split, train, write ``out/wing_head.pt``,
    ``out/wing_history.csv`` and ``out/wing_train_summary.json`` (and ``save_to``)."""
    cfg = cfg or WingTrainConfig()
    out = Path(out)
    train_set, val_set, noise, info = prepare_splits(out, weights, data_dir, cfg.crops,
                                                     train_frames, val_frames, progress,
                                                     background=cfg.net.background)
    head, history = train_wing(train_set, val_set, noise, cfg, seed, progress,
                               out / "wing_history.csv")
    return head, write_run(head, history, info, out, "wing", save_to)
