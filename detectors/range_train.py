"""Training of the learned range head (:mod:`detectors.range_head`).

Data
----
- Training samples: every required (non-ignored) truth of the training split (seed 101) whose
  box is at least 2 px on each side; one super crop each, made once around the truth box.
- Detector box noise, *measured*: the validation split (seed 202) is run through the detector,
  required truths are matched (class-agnostic, IoU ≥ 0.5, operating score); each match gives the
  edge residual e = (detected − true box) / L_true (4,) and the pair (true class, detected
  class). :class:`BoxNoise` resamples them (smoothed bootstrap): a training box becomes
  truth + (e + ε)·L with e drawn from the matches of the nearest box size (quantile bins of
  ln L, ≥ 40 each) and ε ~ N(0, h²) per edge, h the Silverman bandwidth of that bin's
  residuals; the input class is drawn from the measured confusion P(detected | true) and
  the target ln g uses the span of that class (so the head learns to undo a wrong wing type
  where the crop shows it).
- Augmentation: horizontal flip (p ½; the geometric inputs that change sign are flipped).
- Validation: the same matches with the detector's own boxes and classes (no jitter).

Training: heteroscedastic Gaussian NLL of ln g (:func:`detectors.range_head.gaussian_nll`),
AdamW, linear warm-up then cosine decay, batch 128, seeded (torch and
``numpy.random.default_rng([seed, epoch])``), one torch thread: same seed → same weights.

σ calibration: one factor k on the network's σ (temperature scaling), fitted on the validation
detector boxes, z = (y − μ)/σ: the k whose 1σ and 2σ coverage P(|z|/k ≤ 1), P(|z|/k ≤ 2) are
closest (least squares) to a normal's 0.683 and 0.954. The errors are heavier-tailed than
normal, so no single k matches both; this one trades them evenly (a k fitted to the NLL would
be pulled up by the few gross errors, a k fitted to the median would leave 2σ short).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from detectors.dataset import DetectionDataset
from detectors.errors import DatasetError, ModelConfigError
from detectors.range_head import (
    HeadConfig,
    RangeHead,
    RangeNet,
    box_geometry,
    crop_from_super,
    flip_features,
    gaussian_nll,
    ln_shape_factor,
    super_crop,
    to_batch,
)
from detectors.yolo.model import CLASS_NAMES
from testbed.io import atomic

HISTORY_COLUMNS = [
    "epoch", "lr", "train_nll", "val_nll", "val_med_abs_ln_3_20m", "val_med_abs_ln_all",
    "val_within_1sigma", "epoch_s",
]
MIN_BIN = 40
NORMAL_1SIGMA = 0.6826894921370859  # P(|z| ≤ 1), z ~ N(0, 1)
NORMAL_2SIGMA = 0.9544997361036416  # P(|z| ≤ 2)


@dataclasses.dataclass(frozen=True)
class RangeTrainConfig:
    """Recipe (ASSUMPTIONS tuned on the validation split, not on held-out frames)."""

    epochs: int = 24
    batch_size: int = 128
    lr: float = 3e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    final_lr_ratio: float = 0.02
    flip_p: float = 0.5
    head: HeadConfig = dataclasses.field(default_factory=HeadConfig)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 2 or not self.lr > 0:
            raise ModelConfigError(
                f"RangeTrainConfig: epochs ≥ 1, batch_size ≥ 2, lr > 0 (got {self.epochs}, "
                f"{self.batch_size}, {self.lr})"
            )


@dataclasses.dataclass
class BoxNoise:
    """Measured detector box noise: residuals (M, 4) in units of the true L, ln L_true (M,),
    and confusion counts (C, C) [true class, detected class]."""

    residuals: np.ndarray
    ln_l: np.ndarray
    confusion: np.ndarray

    def __post_init__(self) -> None:
        self.residuals = np.asarray(self.residuals, float).reshape(-1, 4)
        self.ln_l = np.asarray(self.ln_l, float).reshape(-1)
        if len(self.residuals) < 10 or len(self.ln_l) != len(self.residuals):
            raise DatasetError(
                f"BoxNoise: need ≥ 10 matched boxes with one ln L each, got "
                f"{len(self.residuals)} / {len(self.ln_l)}"
            )
        # equal-count bins by rank (never empty, ties included); edges halfway between bins
        n_bins = max(1, len(self.ln_l) // MIN_BIN)
        order = np.argsort(self.ln_l, kind="stable")
        self._members = np.array_split(order, n_bins)
        self.edges = np.array(
            [0.5 * (self.ln_l[a[-1]] + self.ln_l[b[0]])
             for a, b in zip(self._members[:-1], self._members[1:], strict=True)]
        )
        self._bandwidth = []
        for idx in self._members:
            r = self.residuals[idx]
            sd = r.std(axis=0)
            iqr = np.subtract(*np.percentile(r, [75, 25], axis=0)) / 1.349
            spread = np.where(iqr > 0, np.minimum(sd, iqr), sd)
            self._bandwidth.append(0.9 * spread * len(idx) ** -0.2)

    def sample(self, rng: np.random.Generator, l_px: float) -> np.ndarray:
        """One residual (4,) (units of L) for a true box of larger side ``l_px`` px."""
        k = int(np.searchsorted(self.edges, math.log(max(l_px, 1e-3))))
        idx = self._members[k]
        j = idx[rng.integers(len(idx))]
        return self.residuals[j] + rng.normal(0.0, 1.0, 4) * self._bandwidth[k]

    def draw_class(self, rng: np.random.Generator, true_class: int) -> int:
        row = self.confusion[true_class].astype(float) + 1e-9
        return int(rng.choice(len(row), p=row / row.sum()))

    def summary(self) -> dict:
        r = self.residuals
        return {
            "matched_boxes": len(r),
            "edge_residual_median_of_L": np.median(r, axis=0).round(4).tolist(),
            "edge_residual_mad_of_L": (1.4826 * np.median(np.abs(r - np.median(r, 0)), 0))
            .round(4)
            .tolist(),
            "size_bins_ln_L_edges": self.edges.round(3).tolist(),
            "confusion_true_by_detected": self.confusion.astype(int).tolist(),
        }


def measure_box_noise(ds: DetectionDataset, matches) -> BoxNoise:
    """:class:`BoxNoise` from ``matches`` (:class:`detectors.evaluate.TruthMatch`) on ``ds``."""
    res, lnl = [], []
    conf = np.zeros((len(CLASS_NAMES), len(CLASS_NAMES)))
    for m in matches:
        if not m.matched or m.ignore or m.det_box is None:
            continue
        t = ds.annotations[m.image][m.truth].box
        L = max(t[2] - t[0], t[3] - t[1])
        res.append((np.asarray(m.det_box, float) - t) / L)
        lnl.append(math.log(L))
        conf[m.class_id, m.det_class] += 1
    return BoxNoise(np.array(res), np.array(lnl), conf)


@dataclasses.dataclass
class CropSet:
    """Samples for training or validation. ``sup`` (N, 2s, 2s, 3) uint8 super crops, ``Hs``
    (N, 3, 3), ``K``/``R`` (N, 3, 3), ``hw`` (N, 2), ``box`` (N, 4) (the box the super crop was
    made around), ``cls`` (N,) (truth class for training, detected class for validation),
    ``true_cls`` (N,) (−1: a background sample, no target), ``range_m`` (N,) (NaN for
    background), ``clean`` (N,) (visible ≥ 0.95 and not truncated), ``target`` (N, 4) the true
    box (NaN for background; None: the same as ``box``)."""

    sup: np.ndarray
    Hs: np.ndarray
    K: np.ndarray
    R: np.ndarray
    hw: np.ndarray
    box: np.ndarray
    cls: np.ndarray
    true_cls: np.ndarray
    range_m: np.ndarray
    clean: np.ndarray
    target: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.target is None:
            self.target = np.asarray(self.box, float).copy()

    def __len__(self) -> int:
        return len(self.range_m)

    def concat(self, other: CropSet) -> CropSet:
        """This set followed by ``other``."""
        return CropSet(*[np.concatenate([getattr(self, f.name), getattr(other, f.name)])
                         for f in dataclasses.fields(self)])


def build_crop_set(
    ds: DetectionDataset,
    items: list[tuple[int, int, np.ndarray, int]],
    head_cfg: HeadConfig,
    desc: str = "crops",
    progress: bool = True,
) -> CropSet:
    """Super crops for ``items`` = (image, truth index, box xyxy px, class) on ``ds``; truth
    index −1: a background sample (:func:`background_items`)."""
    if not items:
        raise DatasetError(f"build_crop_set: no samples in {ds.folder}")
    n = 2 * head_cfg.crop.size
    N = len(items)
    cs = CropSet(
        np.zeros((N, n, n, 3), np.uint8), np.zeros((N, 3, 3)), np.zeros((N, 3, 3)),
        np.zeros((N, 3, 3)), np.zeros((N, 2), int), np.zeros((N, 4)), np.zeros(N, int),
        np.zeros(N, int), np.zeros(N), np.zeros(N, bool), np.zeros((N, 4)),
    )
    frame, frame_k = None, -1
    for j, (k, g, box, cls) in enumerate(tqdm(items, desc=desc, disable=not progress)):
        if k != frame_k:
            frame, frame_k = ds.image(k), k
        K, R, _ = ds.camera(k)
        geom = box_geometry(box, cls, K, R, frame.shape[:2])
        cs.sup[j], cs.Hs[j] = super_crop(frame, K, geom, head_cfg.crop)
        cs.K[j], cs.R[j], cs.hw[j], cs.box[j], cs.cls[j] = K, R, frame.shape[:2], box, cls
        if g < 0:
            cs.true_cls[j], cs.range_m[j], cs.target[j] = -1, np.nan, np.nan
            continue
        ann = ds.annotations[k][g]
        cs.true_cls[j], cs.range_m[j], cs.target[j] = ann.class_id, ann.range_m, ann.box
        cs.clean[j] = ann.visible_fraction >= 0.95 and not geom.truncated
    return cs


def truth_items(ds: DetectionDataset, max_frames: int | None = None) -> list:
    """(image, truth, box, class) of every required truth with both sides ≥ 2 px."""
    out = []
    for k in range(len(ds) if max_frames is None else min(max_frames, len(ds))):
        for g, a in enumerate(ds.annotations[k]):
            if not a.ignore and min(a.box[2] - a.box[0], a.box[3] - a.box[1]) >= 2.0:
                out.append((k, g, a.box.copy(), a.class_id))
    return out


def background_items(ds: DetectionDataset, detector=None, score_threshold: float = 0.05,
                     progress: bool = True) -> list:
    """(image, −1, box, 0) of what must not be taken for a target on ``ds``: every distractor
    body the labels list (visible ≥ 0.25, both sides ≥ 2 px) that overlaps no truth (IoU <
    0.1, ignored truths included: a body in front of a target would show the target), and,
    with a ``detector`` (:class:`detectors.yolo.infer.UavDetector`), its detections at ≥
    ``score_threshold`` that overlap no truth and none of the listed bodies (IoU < 0.1: false
    alarms on sky, ground, clutter and mostly hidden distractors). On the detector's own
    training split these false alarms are fewer than on new frames."""
    from detectors.yolo.metrics import iou_matrix

    out = []
    nms = None
    if detector is not None:
        nms, detector.nms = detector.nms, dataclasses.replace(detector.nms,
                                                               score_threshold=score_threshold)
    try:
        for k in tqdm(range(len(ds)), desc="background samples", disable=not progress):
            bodies = [np.asarray(d["box"], float) for d in ds.images[k].get("distractors", [])
                      if d["visible_fraction"] >= 0.25]
            truths = np.array([a.box for a in ds.annotations[k]], float).reshape(-1, 4)
            out.extend((k, -1, b, 0) for b in bodies if min(b[2] - b[0], b[3] - b[1]) >= 2.0
                       and not (len(truths) and iou_matrix(b[None], truths).max() >= 0.1))
            if detector is None:
                continue
            b = np.asarray(detector.raw([ds.image(k)])[0][0], float).reshape(-1, 4)
            known = np.concatenate([truths, np.array(bodies, float).reshape(-1, 4)])
            near = iou_matrix(b, known).max(axis=1) >= 0.1 if len(known) and len(b) else \
                np.zeros(len(b), bool)
            out.extend((k, -1, b[j], 0) for j in np.flatnonzero(~near)
                       if min(b[j, 2] - b[j, 0], b[j, 3] - b[j, 1]) >= 2.0)
    finally:
        if detector is not None:
            detector.nms = nms
    return out


def detection_items(matches) -> list:
    """(image, truth, detected box, detected class) of matched required truths."""
    return [
        (m.image, m.truth, np.asarray(m.det_box, float), int(m.det_class))
        for m in matches
        if m.matched and not m.ignore and m.det_box is not None
    ]


def make_inputs(
    cs: CropSet,
    idx: np.ndarray,
    head_cfg: HeadConfig,
    spans_m: tuple[float, ...],
    rng: np.random.Generator | None = None,
    noise: BoxNoise | None = None,
    flip_p: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(crops (B, s, s, 3) uint8, features (B, N_GEOM), targets ln g (B,)) of samples ``idx``;
    with ``rng`` and ``noise`` the boxes are jittered and the classes drawn (training)."""
    crops, feats, _, geoms, cls, _ = sample_crops(cs, idx, head_cfg, rng, noise, flip_p)
    ys = [ln_shape_factor(g, float(cs.range_m[i]), spans_m[c])
          for g, i, c in zip(geoms, idx, cls, strict=True)]
    return crops, feats, np.array(ys, np.float32)


def jitter_box(box: np.ndarray, hw: np.ndarray, rng: np.random.Generator, noise: BoxNoise,
               tail: tuple[float, float] | None = None) -> np.ndarray:
    """``box`` (xyxy px, in a frame of ``hw`` (H, W)) moved by one draw of the measured box
    noise, clipped to the frame (each side ≥ 1 px). ``tail`` (p, a): with probability p the draw
    is scaled by U(1, a) (boxes worse than the matched detections the noise was measured on)."""
    H, W = hw
    L = max(box[2] - box[0], box[3] - box[1])
    e = noise.sample(rng, L)
    if tail is not None and rng.random() < tail[0]:
        e = e * rng.uniform(1.0, tail[1])
    b = np.clip(box + e * L, [0, 0, 0, 0], [W, H, W, H])
    cx, cy = 0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])
    hw_, hh_ = max(0.5, 0.5 * (b[2] - b[0])), max(0.5, 0.5 * (b[3] - b[1]))
    return np.array([cx - hw_, cy - hh_, cx + hw_, cy + hh_])


def sample_crops(
    cs: CropSet,
    idx: np.ndarray,
    head_cfg: HeadConfig,
    rng: np.random.Generator | None = None,
    noise: BoxNoise | None = None,
    flip_p: float = 0.0,
    tail: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list, np.ndarray, np.ndarray]:
    """(crops (B, s, s, 3) uint8, features (B, N_GEOM), boxes (B, 4) the crops were made from,
    geometries, input classes (B,), flipped (B,) bool) of samples ``idx``; with ``rng`` and
    ``noise`` the boxes are jittered (:func:`jitter_box`) and the classes drawn from the
    measured confusion (training; a background sample keeps its class)."""
    s = head_cfg.crop.size
    crops = np.zeros((len(idx), s, s, 3), np.uint8)
    feats, boxes, geoms = [], [], []
    classes, flipped = np.zeros(len(idx), np.int64), np.zeros(len(idx), bool)
    for b, i in enumerate(idx):
        box, cls = cs.box[i].copy(), int(cs.cls[i])
        H, W = cs.hw[i]
        if noise is not None and rng is not None:
            box = jitter_box(box, cs.hw[i], rng, noise, tail)
            if cs.true_cls[i] >= 0:
                cls = noise.draw_class(rng, int(cs.true_cls[i]))
        geom = box_geometry(box, cls, cs.K[i], cs.R[i], (int(H), int(W)))
        crop = crop_from_super(cs.sup[i], cs.Hs[i], cs.K[i], geom, head_cfg.crop)
        f = geom.features.copy()
        if rng is not None and flip_p > 0 and rng.random() < flip_p:
            crop = crop[:, ::-1]
            f = flip_features(f)
            flipped[b] = True
        crops[b] = crop
        feats.append(f)
        boxes.append(box)
        geoms.append(geom)
        classes[b] = cls
    return (crops, np.array(feats, np.float32), np.array(boxes, float).reshape(-1, 4), geoms,
            classes, flipped)


def lr_schedule(cfg: RangeTrainConfig, step: int, total: int) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    t = (step - cfg.warmup_steps) / max(1, total - cfg.warmup_steps)
    cos = 0.5 * (1 + math.cos(math.pi * t))
    return cfg.lr * (cfg.final_lr_ratio + (1 - cfg.final_lr_ratio) * cos)


def predict_set(
    net: RangeNet, cs: CropSet, head_cfg: HeadConfig, spans_m: tuple[float, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(μ, ln σ (network, unscaled), target ln g) over every sample of ``cs`` (no jitter)."""
    net.eval()
    mus, lss, ys = [], [], []
    for i0 in range(0, len(cs), 256):
        idx = np.arange(i0, min(len(cs), i0 + 256))
        c, f, y = make_inputs(cs, idx, head_cfg, spans_m)
        with torch.inference_mode():
            out = net(*to_batch(c, f)).numpy()
        mus.append(out[:, 0])
        lss.append(out[:, 1])
        ys.append(y)
    return np.concatenate(mus), np.concatenate(lss), np.concatenate(ys)


def fit_sigma_scale(z: np.ndarray) -> float:
    """k minimising (P(|z|/k ≤ 1) − 0.6827)² + (P(|z|/k ≤ 2) − 0.9545)² over a log grid
    0.3…5 (see the module docstring)."""
    z = np.abs(np.asarray(z, float))
    if len(z) < 10 or not np.all(np.isfinite(z)):
        raise DatasetError(f"fit_sigma_scale: need ≥ 10 finite residuals, got {len(z)}")
    ks = np.geomspace(0.3, 5.0, 600)
    cov1 = (z[None, :] <= ks[:, None]).mean(axis=1)
    cov2 = (z[None, :] <= 2 * ks[:, None]).mean(axis=1)
    return float(ks[np.argmin((cov1 - NORMAL_1SIGMA) ** 2 + (cov2 - NORMAL_2SIGMA) ** 2)])


def _val_metrics(mu, ls, y, cs: CropSet, k: float = 1.0) -> dict:
    err = np.abs(mu - y)
    near = cs.clean & (cs.range_m >= 3) & (cs.range_m < 20)
    z = err / (np.exp(ls) * k)
    return {
        "val_nll": float(np.mean(0.5 * z**2 + ls + math.log(k))),
        "val_med_abs_ln_3_20m": float(np.median(err[near])) if near.any() else float("nan"),
        "val_med_abs_ln_all": float(np.median(err[cs.clean])) if cs.clean.any() else float("nan"),
        "val_within_1sigma": float(np.mean(z <= 1)),
        "val_within_2sigma": float(np.mean(z <= 2)),
    }


def train_head(
    train: CropSet,
    val: CropSet,
    noise: BoxNoise,
    spans_m: tuple[float, ...],
    cfg: RangeTrainConfig | None = None,
    seed: int = 0,
    progress: bool = True,
    history_csv: Path | None = None,
) -> tuple[RangeHead, list[dict]]:
    """Train the head (module docstring); returns it (σ scale fitted on ``val``) and the
    per-epoch history."""
    cfg = cfg or RangeTrainConfig()
    torch.manual_seed(seed)
    net = RangeNet(cfg.head)
    with torch.no_grad():  # start at the median target and σ_ln = 0.1
        y0 = make_inputs(train, np.arange(min(len(train), 512)), cfg.head, spans_m)[2]
        net.mlp[-1].bias.copy_(torch.tensor([float(np.median(y0)), math.log(0.1)]))
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, len(train) // cfg.batch_size)
    total = cfg.epochs * steps_per_epoch
    history: list[dict] = []
    step = 0
    bar = tqdm(total=total, desc="train range head", disable=not progress, unit="batch")
    for epoch in range(cfg.epochs):
        t0 = time.perf_counter()
        rng = np.random.default_rng([seed, epoch])
        perm = rng.permutation(len(train))
        net.train()
        losses = []
        for b in range(steps_per_epoch):
            idx = perm[b * cfg.batch_size : (b + 1) * cfg.batch_size]
            c, f, y = make_inputs(train, idx, cfg.head, spans_m, rng, noise, cfg.flip_p)
            lr = lr_schedule(cfg, step, total)
            for gr in opt.param_groups:
                gr["lr"] = lr
            loss = gaussian_nll(net(*to_batch(c, f)), torch.from_numpy(y))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            opt.step()
            losses.append(float(loss.detach()))
            step += 1
            bar.update(1)
            bar.set_postfix(nll=f"{np.mean(losses[-20:]):.3f}")
        mu, ls, y = predict_set(net, val, cfg.head, spans_m)
        row = {"epoch": epoch + 1, "lr": lr, "train_nll": float(np.mean(losses))}
        row.update(_val_metrics(mu, ls, y, val))
        row["epoch_s"] = time.perf_counter() - t0
        history.append(row)
        if history_csv is not None:
            atomic.write_csv(history_csv, HISTORY_COLUMNS, [[h[c] for c in HISTORY_COLUMNS]
                                                            for h in history])
        if progress:
            tqdm.write(
                f"epoch {epoch + 1}: train nll {row['train_nll']:.3f}  val nll {row['val_nll']:.3f}"
                f"  val median |ln err| 3-20 m {row['val_med_abs_ln_3_20m']:.4f}"
                f"  all {row['val_med_abs_ln_all']:.4f}  ({row['epoch_s']:.0f} s)"
            )
    bar.close()
    mu, ls, y = predict_set(net, val, cfg.head, spans_m)
    k = fit_sigma_scale((mu - y) / np.exp(ls))
    final = _val_metrics(mu, ls, y, val, k)
    info = {
        "seed": seed,
        "recipe": dataclasses.asdict(cfg),
        "train_samples": len(train),
        "val_samples": len(val),
        "box_noise": noise.summary(),
        "val_after_sigma_scale": final,
    }
    return RangeHead(net, spans_m, k, info), history


def spans_of_classes() -> tuple[float, ...]:
    """Span S (m, tip to tip) per class, from the airframe files (m300, zf_f1200)."""
    from testbed.sim.airframe import load_airframe

    return tuple(float(load_airframe(n).span_m) for n in ("m300", "zf_f1200"))


def train_range_on_splits(
    out: str | Path,
    weights: str | Path | None = None,
    data_dir: str | Path | None = None,
    seed: int = 0,
    cfg: RangeTrainConfig | None = None,
    train_frames: int = 8000,
    val_frames: int = 600,
    save_to: str | Path | None = None,
    progress: bool = True,
) -> tuple[RangeHead, Path]:
    """``dpi-testbed detector train-range``: render (or reuse, under ``data_dir``, default
    ``out/data``) the training (seed 101) and validation (seed 202) splits, measure the box noise
    of the detector ``weights`` on the validation split, train, write ``out/range_head.pt``,
    ``out/range_history.csv`` and ``out/range_train_summary.json`` (and ``save_to``)."""
    cfg = cfg or RangeTrainConfig()
    out = Path(out)
    train_set, val_set, noise, info = prepare_splits(out, weights, data_dir, cfg.head,
                                                     train_frames, val_frames, progress)
    spans = spans_of_classes()
    head, history = train_head(train_set, val_set, noise, spans, cfg, seed, progress,
                               out / "range_history.csv")
    return head, write_run(head, history, info, out, "range", save_to)


def write_run(head, history: list[dict], info: dict, out: Path, prefix: str,
              save_to: str | Path | None = None) -> Path:
    """Finish a crop-head run: ``info`` (of :func:`prepare_splits`), the training seconds and the
    parameter count into ``head.info``; write ``out/{prefix}_head.pt`` and
    ``out/{prefix}_train_summary.json`` (info and history), and ``save_to``. Returns the path."""
    head.info.update(info, train_s=round(sum(h["epoch_s"] for h in history), 1),
                     parameters=head.n_parameters())
    path = head.save(out / f"{prefix}_head.pt")
    atomic.write_json(out / f"{prefix}_train_summary.json", {**head.info, "history": history})
    if save_to is not None:
        head.save(save_to)
    return path


def prepare_splits(
    out: Path,
    weights: str | Path | None,
    data_dir: str | Path | None,
    head_cfg: HeadConfig,
    train_frames: int,
    val_frames: int,
    progress: bool = True,
    background: bool = False,
) -> tuple[CropSet, CropSet, BoxNoise, dict]:
    """The data of a crop head (range or wing): render (or reuse, under ``data_dir``, default
    ``out/data``) the training (seed 101) and validation (seed 202) splits, run the detector
    ``weights`` on the validation split, measure its box noise, and build the training crops
    (truth boxes) and validation crops (detector boxes). ``background``: both sets are followed
    by their split's background samples (:func:`background_items` with the detector).
    Returns them, the noise and an info dict (weights, splits, data seconds)."""
    from detectors.dataset import ensure_dataset
    from detectors.evaluate import evaluate
    from detectors.yolo.infer import UavDetector
    from detectors.yolo.train import DATA_SEED_TRAIN, DATA_SEED_VAL

    out.mkdir(parents=True, exist_ok=True)
    data = Path(data_dir) if data_dir is not None else out / "data"
    t0 = time.perf_counter()
    tr = ensure_dataset(data / f"train_s{DATA_SEED_TRAIN}_n{train_frames}", train_frames,
                        DATA_SEED_TRAIN, progress=progress)
    va = ensure_dataset(data / f"val_s{DATA_SEED_VAL}_n{val_frames}", val_frames,
                        DATA_SEED_VAL, progress=progress)
    detector = UavDetector.load(weights)
    _, matches = evaluate(detector, va, progress=progress)
    noise = measure_box_noise(va, matches)
    train_set = build_crop_set(tr, truth_items(tr), head_cfg, "train crops", progress)
    val_set = build_crop_set(va, detection_items(matches), head_cfg, "val crops", progress)
    n_bg = {}
    if background:
        for name, ds_ in (("train", tr), ("val", va)):
            items = background_items(ds_, detector, progress=progress)
            n_bg[name] = len(items)
            bg = build_crop_set(ds_, items, head_cfg, f"{name} background crops", progress)
            if name == "train":
                train_set = train_set.concat(bg)
            else:
                val_set = val_set.concat(bg)
    info = {
        "weights": str(weights or "shipped"),
        "train_split": f"seed {DATA_SEED_TRAIN}, {train_frames} frames (truth boxes, jittered)",
        "val_split": f"seed {DATA_SEED_VAL}, {val_frames} frames (detector boxes)",
        "data_s": round(time.perf_counter() - t0, 1),
    }
    if background:
        info["background_samples"] = n_bg
    return train_set, val_set, noise, info
