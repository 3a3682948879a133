"""Training of the second-stage wing-type classifier (:mod:`detectors.wing_head`).

Data as for the range head (:mod:`detectors.range_train`): every required truth of the
training split (seed 101) with its box jittered by the detector's *measured* box noise on the
validation split (seed 202), horizontal flips (p ½); validation on the validation split's
detector boxes (matched truths, operating score). Loss: cross-entropy against the true class.
AdamW, linear warm-up then cosine decay (the range head's schedule), seeded
(``numpy.random.default_rng([seed, epoch])``, torch's seed), one torch thread: same seed → same
weights. The weights kept are those of the last epoch (no selection on validation).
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
    make_inputs,
    prepare_splits,
    spans_of_classes,
    write_run,
)
from detectors.wing_head import WingConfig, WingHead, WingNet, appearance_features
from testbed import atomic

HISTORY_COLUMNS = ["epoch", "lr", "train_loss", "val_loss", "val_accuracy",
                   "val_accuracy_3_40m", "epoch_s"]


@dataclasses.dataclass(frozen=True)
class WingTrainConfig:
    """Recipe (ASSUMPTIONS chosen on the validation split, not on held-out frames)."""

    # 48 epochs: 16 left the head under-fitted (train and validation CE alike, 0.112 / 0.119);
    # at 48 the errors on a 2000-frame validation split (seed 202) fall from 71 to 44 of 1893.
    # Twice the frames (16 000) at 24 epochs, the same number of steps, made 43.
    epochs: int = 48
    batch_size: int = 128
    lr: float = 3e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    final_lr_ratio: float = 0.02
    flip_p: float = 0.5
    net: WingConfig = dataclasses.field(default_factory=WingConfig)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 2 or not self.lr > 0:
            raise ModelConfigError(
                f"WingTrainConfig: epochs ≥ 1, batch_size ≥ 2, lr > 0 (got {self.epochs}, "
                f"{self.batch_size}, {self.lr})")

    @property
    def crops(self) -> HeadConfig:
        """The crop geometry as the shared crop builders take it."""
        return HeadConfig(crop=self.net.crop)

    def schedule(self) -> RangeTrainConfig:
        """The learning-rate schedule in the range head's form (for
        :func:`detectors.range_train.lr_schedule`)."""
        return RangeTrainConfig(epochs=self.epochs, lr=self.lr, warmup_steps=self.warmup_steps,
                                final_lr_ratio=self.final_lr_ratio)


def predict_wing(head: WingHead, cs: CropSet, cfg: WingTrainConfig) -> np.ndarray:
    """P(class) (N, C) over every sample of ``cs`` at its own box (no jitter)."""
    spans = spans_of_classes()
    out = []
    for i0 in range(0, len(cs), 256):
        idx = np.arange(i0, min(len(cs), i0 + 256))
        c, f, _ = make_inputs(cs, idx, cfg.crops, spans)
        out.append(head.probabilities(c, appearance_features(f)))
    return np.concatenate(out)


def wing_metrics(prob: np.ndarray, cs: CropSet) -> dict:
    """Cross-entropy and accuracy of ``prob`` against ``cs.true_cls``, overall and at 3–40 m."""
    y = cs.true_cls
    pred = prob.argmax(axis=1)
    near = (cs.range_m >= 3) & (cs.range_m <= 40)
    return {
        "val_loss": float(-np.mean(np.log(np.clip(prob[np.arange(len(y)), y], 1e-12, 1)))),
        "val_accuracy": float(np.mean(pred == y)),
        "val_accuracy_3_40m": float(np.mean(pred[near] == y[near])) if near.any() else None,
        "val_accuracy_detector": float(np.mean(cs.cls == y)),
    }


def train_wing(train: CropSet, val: CropSet, noise: BoxNoise,
               cfg: WingTrainConfig | None = None, seed: int = 0, progress: bool = True,
               history_csv: Path | None = None) -> tuple[WingHead, list[dict]]:
    """Train the classifier (module docstring); returns it and the per-epoch history."""
    cfg = cfg or WingTrainConfig()
    torch.manual_seed(seed)
    net = WingNet(cfg.net)
    head = WingHead(net)
    spans = spans_of_classes()
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, len(train) // cfg.batch_size)
    total = cfg.epochs * steps_per_epoch
    sched = cfg.schedule()
    loss_fn = torch.nn.CrossEntropyLoss()
    history: list[dict] = []
    step = 0
    bar = tqdm(total=total, desc="train wing head", disable=not progress, unit="batch")
    for epoch in range(cfg.epochs):
        t0 = time.perf_counter()
        rng = np.random.default_rng([seed, epoch])
        perm = rng.permutation(len(train))
        net.train()
        losses = []
        for b in range(steps_per_epoch):
            idx = perm[b * cfg.batch_size : (b + 1) * cfg.batch_size]
            c, f, _ = make_inputs(train, idx, cfg.crops, spans, rng, noise, cfg.flip_p)
            lr = lr_schedule(sched, step, total)
            for gr in opt.param_groups:
                gr["lr"] = lr
            logits = net(*to_batch(c, appearance_features(f)))
            loss = loss_fn(logits, torch.from_numpy(train.true_cls[idx].astype(np.int64)))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            opt.step()
            losses.append(float(loss.detach()))
            step += 1
            bar.update(1)
            bar.set_postfix(ce=f"{np.mean(losses[-20:]):.3f}")
        net.eval()
        row = {"epoch": epoch + 1, "lr": lr, "train_loss": float(np.mean(losses))}
        row.update(wing_metrics(predict_wing(head, val, cfg), val))
        row["epoch_s"] = time.perf_counter() - t0
        history.append(row)
        if history_csv is not None:
            atomic.write_csv(history_csv, HISTORY_COLUMNS,
                             [[h[c] for c in HISTORY_COLUMNS] for h in history])
        if progress:
            tqdm.write(f"epoch {epoch + 1}: train ce {row['train_loss']:.4f}  val ce "
                       f"{row['val_loss']:.4f}  val accuracy {row['val_accuracy']:.4f} "
                       f"(detector {row['val_accuracy_detector']:.4f})  "
                       f"({row['epoch_s']:.0f} s)")
    bar.close()
    head.info = {"seed": seed, "recipe": dataclasses.asdict(cfg), "train_samples": len(train),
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
                                                     train_frames, val_frames, progress)
    head, history = train_wing(train_set, val_set, noise, cfg, seed, progress,
                               out / "wing_history.csv")
    return head, write_run(head, history, info, out, "wing", save_to)
