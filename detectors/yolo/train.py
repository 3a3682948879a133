"""Training: seeded, resumable (atomic checkpoint after every epoch), logged (CSV + PNG).

Recipe (defaults of :class:`TrainConfig`): AdamW, linear warm-up then cosine decay, batch 32 of
320×256 crops of rendered 640×480 frames (one crop per frame per epoch), horizontal flips, an EMA
of the weights (YOLOX's ramped decay) used for validation and for the exported weights. Data:
``train_frames`` frames from generator seed ``data_seed_train`` and ``val_frames`` from
``data_seed_val`` (:mod:`detectors.synth`); evaluation uses yet another seed
(:data:`EVAL_SEED`). Epoch ``e`` draws its crops from ``numpy.random.default_rng([seed, e])``,
so a resumed run is the same run.

The loop (:func:`run_epochs`) is shared with fine-tuning (:mod:`detectors.finetune`): it trains
on any :class:`detectors.dataset.FrameSource`, from a fresh or a given model (:func:`new_run`,
``init``), with the loss and the validation of the caller.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import math
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from detectors.dataset import (
    ConcatFrames,
    CropConfig,
    DetectionDataset,
    FrameSource,
    ensure_dataset,
    random_crop,
)
from detectors.errors import ModelConfigError, WeightsError
from detectors.evaluate import evaluate
from detectors.synth import SynthConfig
from detectors.yolo.infer import UavDetector, load_weights, save_weights
from detectors.yolo.loss import LossConfig, detection_loss
from detectors.yolo.model import ModelConfig, YoloDetector, make_grids, num_parameters
from testbed.io import atomic

DATA_SEED_TRAIN = 101
DATA_SEED_VAL = 202
EVAL_SEED = 909  # never used in training


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    epochs: int = 22  # the shipped recipe
    batch_size: int = 32
    lr: float = 3e-3
    weight_decay: float = 5e-4
    warmup_epochs: float = 1.0
    final_lr_ratio: float = 0.05
    ema_decay: float = 0.999  # YOLOX uses 0.9998 for 300 epochs; ramped: d·(1 − e^(−updates/ramp))
    ema_ramp: float = 2000.0  # updates
    train_frames: int = 8000
    val_frames: int = 300
    data_seed_train: int = DATA_SEED_TRAIN
    data_seed_val: int = DATA_SEED_VAL
    threads: int = 2
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    crop: CropConfig = dataclasses.field(default_factory=CropConfig)
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)
    synth: SynthConfig = dataclasses.field(default_factory=SynthConfig.transfer)
    # frames of the mission generator (SynthConfig(): the two paper airframes in their own
    # liveries, the world the replay and the crowd fly in) trained on beside ``synth``'s
    mission_frames: int = 0

    def __post_init__(self) -> None:
        if self.mission_frames < 0:
            raise ModelConfigError(
                f"train: mission_frames must be >= 0, got {self.mission_frames}")
        if self.epochs < 1 or self.batch_size < 1 or self.train_frames < 1 or self.val_frames < 1:
            raise ModelConfigError(
                "train: epochs, batch_size, train_frames, val_frames must be >= 1"
            )
        if not self.lr > 0:
            raise ModelConfigError(f"train: lr must be > 0, got {self.lr}")
        if not self.ema_ramp > 0:
            raise ModelConfigError(f"train: ema_ramp must be > 0, got {self.ema_ramp}")


class ModelEMA:
    """Exponential moving average of a model's parameters and buffers; the decay is ramped,
    ``decay·(1 − exp(−updates/ramp))`` (YOLOX's, ``ramp`` 2000 updates)."""

    def __init__(self, model: torch.nn.Module, decay: float, updates: int = 0,
                 ramp: float = 2000.0):
        self.ema = copy.deepcopy(model).eval()
        for p in self.ema.parameters():
            p.requires_grad_(False)
        self.decay, self.updates, self.ramp = decay, updates, ramp

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.ramp))
        msd = model.state_dict()
        for k, v in self.ema.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(msd[k].detach(), alpha=1 - d)
            else:
                v.copy_(msd[k])


def lr_at(cfg: TrainConfig, it: float, iters_per_epoch: int) -> float:
    """Learning rate at (fractional) iteration ``it``: linear warm-up, then cosine to the floor."""
    warm = cfg.warmup_epochs * iters_per_epoch
    total = cfg.epochs * iters_per_epoch
    if it < warm:
        return cfg.lr * (it + 1) / warm
    t = (it - warm) / max(1.0, total - warm)
    return cfg.lr * (
        cfg.final_lr_ratio + (1 - cfg.final_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t))
    )


def _batches(ds: FrameSource, rng: np.random.Generator, cfg: TrainConfig,
             iters: int | None = None):
    """The epoch's batches of crops: every frame once in a random order (the last partial
    batch dropped); with ``iters``, that many batches, the order continued by further
    permutations as far as needed (a small set fills an epoch; each draw its own crop)."""
    order = rng.permutation(len(ds))
    seeds = rng.integers(0, 2**63 - 1, size=len(ds))
    n = len(order) // cfg.batch_size if iters is None else iters
    pos_seeds = seeds[order]
    while len(order) < n * cfg.batch_size:
        more = rng.permutation(len(ds))
        order = np.concatenate([order, more])
        pos_seeds = np.concatenate([pos_seeds, rng.integers(0, 2**63 - 1, size=len(ds))])
    grids = None

    def load(b: int):
        imgs, tgts = [], []
        for p in range(b * cfg.batch_size, (b + 1) * cfg.batch_size):
            k = order[p]
            r = np.random.default_rng(int(pos_seeds[p]))
            img, t = random_crop(r, ds.image(int(k)), ds.truth(int(k)), cfg.crop)
            imgs.append(img)
            tgts.append(torch.from_numpy(t))
        x = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float().div_(255.0)
        return x, tgts

    with ThreadPoolExecutor(1) as pool:  # decode the next batch while this one trains
        fut = pool.submit(load, 0) if n else None
        for b in range(n):
            x, t = fut.result()
            if b + 1 < n:
                fut = pool.submit(load, b + 1)
            if grids is None:
                grids = make_grids(x.shape[2], x.shape[3])
            yield x, t, grids


VAL_CURVES = (("val_ap50", "AP50", "o-"), ("val_ap50_95", "AP50:95", "s-"))


def _plot(history: list[dict], path: Path, val_curves=VAL_CURVES,
          val_label: str = "validation AP (EMA weights)") -> None:
    """Training losses (left, log scale) and the validation columns ``val_curves`` ((column,
    label, style) each; right) against the epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for k in ("loss", "loss_box", "loss_obj", "loss_cls"):
        ax[0].plot(ep, [h[k] for h in history], label=k)
    ax[0].set_xlabel("epoch")
    ax[0].set_ylabel("training loss (per positive)")
    ax[0].set_yscale("log")
    ax[0].legend()
    for key, label, style in val_curves:
        ax[1].plot(ep, [h[key] for h in history], style, label=label)
    ax[1].set_xlabel("epoch")
    ax[1].set_ylabel(val_label)
    ax[1].set_ylim(0, 1)
    ax[1].grid(alpha=0.3)
    ax[1].legend()
    atomic.write_figure(fig, path, dpi=100)


HISTORY_COLUMNS = [
    "epoch",
    "loss",
    "loss_box",
    "loss_obj",
    "loss_cls",
    "positives_per_image",
    "lr",
    "val_ap50",
    "val_ap50_95",
    "epoch_s",
    "wall_s",
]


@dataclasses.dataclass
class _Run:
    """What one training run carries from epoch to epoch (and through a checkpoint)."""

    model: YoloDetector
    opt: torch.optim.Optimizer
    ema: ModelEMA
    history: list[dict]
    start_epoch: int = 0
    wall_before: float = 0.0  # training wall time of the epochs before a resume, s


def _load_datasets(
    cfg: TrainConfig, data_dir: Path, progress: bool
) -> tuple[FrameSource, DetectionDataset]:
    """The training and validation sets, rendered into ``data_dir`` unless already there;
    with ``cfg.mission_frames`` the training set is ``synth``'s frames followed by that many
    of the mission generator's (same seed, their own folder)."""
    synth = cfg.synth
    train_ds = ensure_dataset(
        data_dir / f"{synth.folder_tag()}train_s{cfg.data_seed_train}_n{cfg.train_frames}",
        cfg.train_frames,
        cfg.data_seed_train,
        synth,
        progress,
    )
    if cfg.mission_frames:
        mission = SynthConfig()
        train_ds = ConcatFrames([train_ds, ensure_dataset(
            data_dir / f"{mission.folder_tag()}train_s{cfg.data_seed_train}"
                       f"_n{cfg.mission_frames}",
            cfg.mission_frames, cfg.data_seed_train, mission, progress)])
    val_ds = ensure_dataset(
        data_dir / f"{synth.folder_tag()}val_s{cfg.data_seed_val}_n{cfg.val_frames}",
        cfg.val_frames,
        cfg.data_seed_val,
        synth,
        progress,
    )
    return train_ds, val_ds


def new_run(cfg: TrainConfig, seed: int, init: YoloDetector | None = None) -> _Run:
    """The seeded model (a fresh one of ``cfg.model``, or ``init``: the initial weights of a
    fine-tuning run, trained in place), its AdamW optimiser and the EMA of its weights."""
    torch.manual_seed(seed)
    model = YoloDetector(cfg.model) if init is None else init
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    return _Run(model, opt, ModelEMA(model, cfg.ema_decay, ramp=cfg.ema_ramp), [])



def _resume(run: _Run, ckpt_path: Path, seed: int) -> dict:
    """Load ``ckpt_path`` into ``run`` and return the checkpoint; raises :class:`WeightsError`
    if it cannot be read or was made with another seed."""
    try:
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        run.model.load_state_dict(ck["model"])
        run.opt.load_state_dict(ck["optimizer"])
        run.ema.ema.load_state_dict(ck["ema"])
        run.ema.updates = int(ck["ema_updates"])
        run.history = list(ck["history"])
        run.start_epoch = int(ck["epoch"]) + 1
        run.wall_before = float(ck.get("train_wall_s", 0.0))
    except Exception as exc:
        raise WeightsError(f"checkpoint {ckpt_path}: cannot resume ({exc})") from None
    if int(ck.get("seed", seed)) != seed:
        raise WeightsError(
            f"checkpoint {ckpt_path}: made with seed {ck.get('seed')}, not {seed}"
        )
    return ck


def _train_epoch(
    run: _Run, train_ds: FrameSource, cfg: TrainConfig, seed: int, epoch: int, iters: int,
    progress: bool, fill: bool = False,
) -> tuple[np.ndarray, float, float]:
    """One pass over the training crops of ``epoch``: loss sums (total, box, obj, cls), the
    number of positives, and the last learning rate. ``fill``: draw exactly ``iters`` batches
    (:func:`_batches`)."""
    model, opt = run.model, run.opt
    model.train()
    rng = np.random.default_rng([seed, epoch])
    sums = np.zeros(4)
    n_fg = 0.0
    bar = tqdm(
        _batches(train_ds, rng, cfg, iters if fill else None),
        total=iters,
        disable=not progress,
        desc=f"epoch {epoch + 1}/{cfg.epochs}",
        unit="batch",
    )
    for b, (x, t, grids) in enumerate(bar):
        lr = lr_at(cfg, epoch * iters + b, iters)
        for g in opt.param_groups:
            g["lr"] = lr
        parts = detection_loss(model(x), grids, t, cfg.loss)
        opt.zero_grad(set_to_none=True)
        parts.total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        run.ema.update(model)
        sums += [float(parts.total.detach()), parts.box, parts.obj, parts.cls]
        n_fg += parts.num_fg
        bar.set_postfix(loss=f"{sums[0] / (b + 1):.3f}", lr=f"{lr:.2e}")
    return sums, n_fg, lr


def _validate(ema: ModelEMA, val_ds: DetectionDataset) -> dict:
    """AP of a copy of the EMA weights on the validation set."""
    val, _ = evaluate(UavDetector(copy.deepcopy(ema.ema)), val_ds, progress=False)
    return val


def _loop_row(
    epoch: int, sums: np.ndarray, n_fg: float, lr: float, iters: int, cfg: TrainConfig,
    epoch_s: float, wall_s: float, val_columns: dict,
) -> dict:
    """A history row: the loop's columns, then ``val_columns`` (floats; None becomes NaN)."""
    row = {
        "epoch": epoch + 1,
        "loss": sums[0] / iters,
        "loss_box": sums[1] / iters,
        "loss_obj": sums[2] / iters,
        "loss_cls": sums[3] / iters,
        "positives_per_image": n_fg / (iters * cfg.batch_size),
        "lr": lr,
        **val_columns,
        "epoch_s": epoch_s,
        "wall_s": wall_s,
    }
    row = {k: float("nan") if v is None else float(v) for k, v in row.items()}
    row["epoch"] = int(row["epoch"])
    return row


def _save_checkpoint(path: Path, run: _Run, epoch: int, seed: int, wall_s: float,
                     extra: dict | None = None) -> None:
    """Everything :func:`_resume` needs (and ``extra``, the caller's), written atomically."""
    with atomic.atomic_path(path) as tmp:
        torch.save(
            {
                "model": run.model.state_dict(),
                "optimizer": run.opt.state_dict(),
                "ema": run.ema.ema.state_dict(),
                "ema_updates": run.ema.updates,
                "epoch": epoch,
                "history": run.history,
                "seed": seed,
                "train_wall_s": wall_s,
                **(extra or {}),
            },
            tmp,
        )


def _write_history(out: Path, history: list[dict]) -> None:
    atomic.write_csv(
        out / "history.csv", HISTORY_COLUMNS, [[h[c] for c in HISTORY_COLUMNS] for h in history]
    )
    _plot(history, out / "curves.png")


def _export(out: Path, run: _Run, cfg: TrainConfig, seed: int, t_data: float,
            init_weights: str | Path | None = None) -> Path:
    """Write the EMA weights and ``train_summary.json`` (with the SHA-256 of the initial
    weights of a warm start); returns the weights' path."""
    final = run.history[-1] if run.history else {}
    init = None
    if init_weights is not None:
        import hashlib

        init = {"path": str(init_weights),
                "sha256": hashlib.sha256(Path(init_weights).read_bytes()).hexdigest()}
    weights = save_weights(
        out / "weights.pt",
        run.ema.ema,
        extra={
            "seed": seed,
            "epochs": cfg.epochs,
            "train_frames": cfg.train_frames,
            "data_seed_train": cfg.data_seed_train,
            "data_seed_val": cfg.data_seed_val,
            "val_ap50": final.get("val_ap50"),
            "val_ap50_95": final.get("val_ap50_95"),
            "init_weights": init,
        },
    )
    atomic.write_json(
        out / "train_summary.json",
        {
            "seed": seed,
            "config": dataclasses.asdict(cfg),
            "parameters": num_parameters(run.model),
            "data_render_s": t_data,
            "train_wall_s": final.get("wall_s"),
            "final": final,
            "init_weights": init,
            "weights": str(weights),
        },
    )
    return weights


def train(
    out: str | Path,
    cfg: TrainConfig | None = None,
    seed: int = 0,
    resume: bool = False,
    data_dir: str | Path | None = None,
    progress: bool = True,
    init_weights: str | Path | None = None,
) -> Path:
    """Train into ``out``; returns the path of the final weights (``out/weights.pt``).

    Files: ``checkpoint.pt`` (after every epoch, atomic), ``history.csv`` (columns
    :data:`HISTORY_COLUMNS`), ``curves.png``, ``weights.pt`` (EMA weights), ``train_summary.json``.
    Datasets are rendered into ``data_dir`` (default ``out/data``) unless already there.
    ``init_weights``: start from this weights file instead of a seeded fresh model (its model
    configuration replaces ``cfg.model``). Fine-tuning on labelled frames of one's own:
    :func:`detectors.finetune.finetune`.
    """
    cfg = cfg or TrainConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data_dir = Path(data_dir) if data_dir is not None else out / "data"
    torch.set_num_threads(cfg.threads)
    t_start = time.time()
    train_ds, val_ds = _load_datasets(cfg, data_dir, progress)
    t_data = time.time() - t_start

    run = new_run(cfg, seed, None if init_weights is None else load_weights(init_weights))
    ckpt_path = out / "checkpoint.pt"
    if resume and ckpt_path.exists():
        _resume(run, ckpt_path, seed)
    iters = len(train_ds) // cfg.batch_size

    def validate(ema: ModelEMA) -> dict:
        val = _validate(ema, val_ds)
        return {"val_ap50": val["ap50"], "val_ap50_95": val["ap50_95"]}

    def on_epoch(run: _Run, epoch: int, row: dict) -> bool:
        _save_checkpoint(ckpt_path, run, epoch, seed, row["wall_s"])
        _write_history(out, run.history)
        return False

    run_epochs(run, train_ds, cfg, seed, iters, validate, on_epoch, progress)
    return _export(out, run, cfg, seed, t_data, init_weights)


def _describe(row: dict) -> str:
    return (f"epoch {row['epoch']}: loss {row['loss']:.3f}  val AP50 {row['val_ap50']:.3f}  "
            f"AP50:95 {row['val_ap50_95']:.3f}  ({row['epoch_s']:.0f} s)")


def run_epochs(
    run: _Run,
    train_ds: FrameSource,
    cfg: TrainConfig,
    seed: int,
    iters: int,
    validate: Callable[[ModelEMA], dict],
    on_epoch: Callable[[_Run, int, dict], bool],
    progress: bool = True,
    fill: bool = False,
    describe: Callable[[dict], str] = _describe,
) -> None:
    """The training loop: epochs ``run.start_epoch`` … ``cfg.epochs − 1`` of ``iters`` batches
    of crops of ``train_ds`` (``fill``: exactly ``iters``, else one pass over the frames, see
    :func:`_batches`), the loss :func:`~detectors.yolo.loss.detection_loss`, the learning rate
    :func:`lr_at`, an EMA update after every step. After each epoch ``validate(run.ema)`` gives
    the row's validation columns, the row is appended to ``run.history``, and
    ``on_epoch(run, epoch, row)`` writes what the caller keeps (checkpoint, logs); it returns
    True to stop (early stopping)."""
    t_train0 = time.time()
    for epoch in range(run.start_epoch, cfg.epochs):
        t_ep = time.time()
        sums, n_fg, lr = _train_epoch(run, train_ds, cfg, seed, epoch, iters, progress, fill)
        columns = validate(run.ema)
        row = _loop_row(epoch, sums, n_fg, lr, iters, cfg, time.time() - t_ep,
                        run.wall_before + time.time() - t_train0, columns)
        run.history.append(row)
        stop = on_epoch(run, epoch, row)
        if progress:
            tqdm.write(describe(row))
        if stop:
            break


def read_history(path: str | Path) -> list[dict]:
    """``history.csv`` back as a list of dicts of floats."""
    with open(path, newline="") as fh:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
