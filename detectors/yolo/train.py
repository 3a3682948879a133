"""Training: seeded, resumable (atomic checkpoint after every epoch), logged (CSV + PNG).

Recipe (defaults of :class:`TrainConfig`): AdamW, linear warm-up then cosine decay, batch 32 of
320×256 crops of rendered 640×480 frames (one crop per frame per epoch), horizontal flips, an EMA
of the weights (YOLOX's ramped decay) used for validation and for the exported weights. Data:
``train_frames`` frames from generator seed ``data_seed_train`` and ``val_frames`` from
``data_seed_val`` (:mod:`detectors.synth`); evaluation uses yet another seed
(:data:`EVAL_SEED`). Epoch ``e`` draws its crops from ``numpy.random.default_rng([seed, e])``,
so a resumed run is the same run.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import math
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from detectors.dataset import CropConfig, DetectionDataset, ensure_dataset, random_crop
from detectors.errors import ModelConfigError, WeightsError
from detectors.evaluate import evaluate
from detectors.synth import SynthConfig
from detectors.yolo.infer import UavDetector, save_weights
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
    ema_decay: float = 0.999  # YOLOX uses 0.9998 for 300 epochs; ramped: d·(1 − e^(−updates/2000))
    train_frames: int = 8000
    val_frames: int = 300
    data_seed_train: int = DATA_SEED_TRAIN
    data_seed_val: int = DATA_SEED_VAL
    threads: int = 2
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    crop: CropConfig = dataclasses.field(default_factory=CropConfig)
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.train_frames < 1 or self.val_frames < 1:
            raise ModelConfigError(
                "train: epochs, batch_size, train_frames, val_frames must be >= 1"
            )
        if not self.lr > 0:
            raise ModelConfigError(f"train: lr must be > 0, got {self.lr}")


class ModelEMA:
    """Exponential moving average of a model's parameters and buffers."""

    def __init__(self, model: torch.nn.Module, decay: float, updates: int = 0):
        self.ema = copy.deepcopy(model).eval()
        for p in self.ema.parameters():
            p.requires_grad_(False)
        self.decay, self.updates = decay, updates

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / 2000.0))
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


def _batches(ds: DetectionDataset, rng: np.random.Generator, cfg: TrainConfig):
    order = rng.permutation(len(ds))
    seeds = rng.integers(0, 2**63 - 1, size=len(ds))
    n = len(order) // cfg.batch_size
    grids = None

    def load(b: int):
        imgs, tgts = [], []
        for k in order[b * cfg.batch_size : (b + 1) * cfg.batch_size]:
            r = np.random.default_rng(int(seeds[k]))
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


def _plot(history: list[dict], path: Path) -> None:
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
    ax[1].plot(ep, [h["val_ap50"] for h in history], "o-", label="AP50")
    ax[1].plot(ep, [h["val_ap50_95"] for h in history], "s-", label="AP50:95")
    ax[1].set_xlabel("epoch")
    ax[1].set_ylabel("validation AP (EMA weights)")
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
) -> tuple[DetectionDataset, DetectionDataset]:
    """The training and validation sets, rendered into ``data_dir`` unless already there."""
    synth = SynthConfig()
    train_ds = ensure_dataset(
        data_dir / f"train_s{cfg.data_seed_train}_n{cfg.train_frames}",
        cfg.train_frames,
        cfg.data_seed_train,
        synth,
        progress,
    )
    val_ds = ensure_dataset(
        data_dir / f"val_s{cfg.data_seed_val}_n{cfg.val_frames}",
        cfg.val_frames,
        cfg.data_seed_val,
        synth,
        progress,
    )
    return train_ds, val_ds


def _new_run(cfg: TrainConfig, seed: int) -> _Run:
    """The seeded model, its AdamW optimiser and the EMA of its weights."""
    torch.manual_seed(seed)
    model = YoloDetector(cfg.model)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    return _Run(model, opt, ModelEMA(model, cfg.ema_decay), [])


def _resume(run: _Run, ckpt_path: Path, seed: int) -> None:
    """Load ``ckpt_path`` into ``run``; raises :class:`WeightsError` if it cannot be read or was
    made with another seed."""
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


def _train_epoch(
    run: _Run, train_ds: DetectionDataset, cfg: TrainConfig, seed: int, epoch: int, iters: int,
    progress: bool,
) -> tuple[np.ndarray, float, float]:
    """One pass over the training crops of ``epoch``: loss sums (total, box, obj, cls), the
    number of positives, and the last learning rate."""
    model, opt = run.model, run.opt
    model.train()
    rng = np.random.default_rng([seed, epoch])
    sums = np.zeros(4)
    n_fg = 0.0
    bar = tqdm(
        _batches(train_ds, rng, cfg),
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


def _history_row(
    epoch: int, sums: np.ndarray, n_fg: float, lr: float, val: dict, iters: int,
    cfg: TrainConfig, epoch_s: float, wall_s: float,
) -> dict:
    """One :data:`HISTORY_COLUMNS` row: per-batch mean losses, positives per image, AP."""
    row = {
        "epoch": epoch + 1,
        "loss": sums[0] / iters,
        "loss_box": sums[1] / iters,
        "loss_obj": sums[2] / iters,
        "loss_cls": sums[3] / iters,
        "positives_per_image": n_fg / (iters * cfg.batch_size),
        "lr": lr,
        "val_ap50": val["ap50"],
        "val_ap50_95": val["ap50_95"],
        "epoch_s": epoch_s,
        "wall_s": wall_s,
    }
    row = {k: float(v) for k, v in row.items()}
    row["epoch"] = int(row["epoch"])
    return row


def _save_checkpoint(path: Path, run: _Run, epoch: int, seed: int, wall_s: float) -> None:
    """Everything :func:`_resume` needs, written atomically."""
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
            },
            tmp,
        )


def _write_history(out: Path, history: list[dict]) -> None:
    atomic.write_csv(
        out / "history.csv", HISTORY_COLUMNS, [[h[c] for c in HISTORY_COLUMNS] for h in history]
    )
    _plot(history, out / "curves.png")


def _export(out: Path, run: _Run, cfg: TrainConfig, seed: int, t_data: float) -> Path:
    """Write the EMA weights and ``train_summary.json``; returns the weights' path."""
    final = run.history[-1] if run.history else {}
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
) -> Path:
    """Train into ``out``; returns the path of the final weights (``out/weights.pt``).

    Files: ``checkpoint.pt`` (after every epoch, atomic), ``history.csv`` (columns
    :data:`HISTORY_COLUMNS`), ``curves.png``, ``weights.pt`` (EMA weights), ``train_summary.json``.
    Datasets are rendered into ``data_dir`` (default ``out/data``) unless already there.
    """
    cfg = cfg or TrainConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data_dir = Path(data_dir) if data_dir is not None else out / "data"
    torch.set_num_threads(cfg.threads)
    t_start = time.time()
    train_ds, val_ds = _load_datasets(cfg, data_dir, progress)
    t_data = time.time() - t_start

    run = _new_run(cfg, seed)
    ckpt_path = out / "checkpoint.pt"
    if resume and ckpt_path.exists():
        _resume(run, ckpt_path, seed)
    iters = len(train_ds) // cfg.batch_size
    t_train0 = time.time()
    for epoch in range(run.start_epoch, cfg.epochs):
        t_ep = time.time()
        sums, n_fg, lr = _train_epoch(run, train_ds, cfg, seed, epoch, iters, progress)
        val = _validate(run.ema, val_ds)
        row = _history_row(epoch, sums, n_fg, lr, val, iters, cfg, time.time() - t_ep,
                           run.wall_before + time.time() - t_train0)
        run.history.append(row)
        _save_checkpoint(ckpt_path, run, epoch, seed, row["wall_s"])
        _write_history(out, run.history)
        if progress:
            tqdm.write(
                f"epoch {epoch + 1}: loss {row['loss']:.3f}  val AP50 {row['val_ap50']:.3f}  "
                f"AP50:95 {row['val_ap50_95']:.3f}  ({row['epoch_s']:.0f} s)"
            )
    return _export(out, run, cfg, seed, t_data)


def read_history(path: str | Path) -> list[dict]:
    """``history.csv`` back as a list of dicts of floats."""
    with open(path, newline="") as fh:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
