"""Datasets on disk and the training loader.

Format: a folder with ``images/NNNNNN.jpg`` (RGB frames, JPEG at the quality the generator drew:
the compression artefacts are part of the data) and ``labels.json`` in COCO detection layout:

- ``images``: ``{id, file_name, width, height, K (3×3, OpenCV px), R_wc (3×3, camera→ENU,
  columns = camera x right, y down, z forward), cam_pos (3, m ENU), jpeg_quality, distractors}``;
  ``distractors`` lists the non-target bodies in the frame (name, box, range_m, visible_fraction).
- ``annotations``: ``{id, image_id, category_id (1 = quadrotor, 2 = hexacopter), bbox [x, y, w, h]
  px (visible pixels), area, iscrowd 0, ignore (0/1: too occluded or tiny to be required),
  airframe, range_m, visible_fraction, position (3, m ENU), quaternion (x, y, z, w body→ENU),
  centre_px (projection of the body origin)}``.
- ``categories``: ``{id, name}``; ``info``: generator seed, count and settings.

Box convention everywhere else in :mod:`detectors`: xyxy px with x right, y down; class index
= ``category_id − 1``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
from tqdm import tqdm

from detectors.errors import DatasetError
from detectors.synth import Frame, SceneRenderer, SynthConfig, encode_jpeg
from detectors.yolo.metrics import ImageTruth
from detectors.yolo.model import CLASS_NAMES
from testbed.io import atomic

LABELS_FILE = "labels.json"


def _frame_record(i: int, f: Frame, file_name: str) -> tuple[dict, list[dict]]:
    img = {
        "id": i,
        "file_name": file_name,
        "width": int(f.image.shape[1]),
        "height": int(f.image.shape[0]),
        "K": f.K.tolist(),
        "R_wc": f.R_wc.tolist(),
        "cam_pos": f.cam_pos.tolist(),
        "jpeg_quality": f.jpeg_quality,
        "distractors": [],
    }
    anns = []
    for o in f.objects:
        x0, y0, x1, y1 = o.box
        if o.class_id < 0:
            img["distractors"].append(
                {
                    "name": o.name,
                    "box": list(o.box),
                    "range_m": o.range_m,
                    "visible_fraction": o.visible_fraction,
                }
            )
            continue
        anns.append(
            {
                "image_id": i,
                "category_id": o.class_id + 1,
                "bbox": [x0, y0, x1 - x0, y1 - y0],
                "area": (x1 - x0) * (y1 - y0),
                "iscrowd": 0,
                "ignore": int(o.ignore),
                "airframe": o.name,
                "range_m": o.range_m,
                "visible_fraction": o.visible_fraction,
                "position": list(o.position),
                "quaternion": list(o.quaternion),
                "centre_px": list(o.centre_px),
            }
        )
    return img, anns


def write_dataset(
    folder: str | Path,
    n: int,
    seed: int,
    cfg: SynthConfig | None = None,
    K: np.ndarray | None = None,
    progress: bool = True,
) -> Path:
    """Render ``n`` frames with generator seed ``seed`` into ``folder``; returns the labels path.

    ``labels.json`` is written last (atomically), so a folder with it is complete.
    """
    if n < 1:
        raise DatasetError(f"write_dataset: n must be >= 1, got {n}")
    cfg = cfg or SynthConfig()
    folder = Path(folder)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    images, annotations = [], []
    with SceneRenderer(cfg, K=K) as r:
        for i in tqdm(range(n), desc=f"render {folder.name}", disable=not progress, unit="frame"):
            f = r.frame(np.random.default_rng([seed, i]))
            name = f"images/{i:06d}.jpg"
            atomic.write_bytes(folder / name, encode_jpeg(f.image, f.jpeg_quality))
            img, anns = _frame_record(i, f, name)
            images.append(img)
            annotations.extend(anns)
    for k, a in enumerate(annotations):
        a["id"] = k + 1
    doc = {
        "info": {
            "generator": "detectors.synth",
            "seed": seed,
            "frames": n,
            "config": dataclasses.asdict(cfg),
        },
        "images": images,
        "annotations": annotations,
        "categories": [{"id": k + 1, "name": c} for k, c in enumerate(CLASS_NAMES)],
    }
    return atomic.write_json(folder / LABELS_FILE, doc)


def _json_ready(doc):
    """``doc`` as it reads back from JSON (tuples become lists)."""
    if isinstance(doc, dict):
        return {k: _json_ready(v) for k, v in doc.items()}
    if isinstance(doc, list | tuple):
        return [_json_ready(v) for v in doc]
    return doc


@dataclasses.dataclass
class Annotation:
    """One target label (see the module docstring for the fields)."""

    box: np.ndarray  # (4,) xyxy px
    class_id: int
    ignore: bool
    airframe: str
    range_m: float
    visible_fraction: float
    position: np.ndarray
    quaternion: np.ndarray
    centre_px: np.ndarray


class DetectionDataset:
    """A dataset folder written by :func:`write_dataset`."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        path = self.folder / LABELS_FILE
        if not path.exists():
            raise DatasetError(
                f"dataset {self.folder}: no {LABELS_FILE} (incomplete or not a dataset)"
            )
        try:
            doc = json.loads(path.read_text())
            self.images: list[dict] = doc["images"]
            anns = doc["annotations"]
            self.info = doc.get("info", {})
        except (json.JSONDecodeError, KeyError) as exc:
            raise DatasetError(f"dataset {path}: malformed labels ({exc})") from None
        self._index = {img["id"]: k for k, img in enumerate(self.images)}
        self.annotations: list[list[Annotation]] = [[] for _ in self.images]
        for a in anns:
            k = self._index.get(a["image_id"])
            if k is None:
                raise DatasetError(
                    f"dataset {path}: annotation {a.get('id')} names unknown image {a['image_id']}"
                )
            x, y, w, h = a["bbox"]
            cid = int(a["category_id"]) - 1
            if not 0 <= cid < len(CLASS_NAMES) or w < 0 or h < 0:
                raise DatasetError(f"dataset {path}: annotation {a.get('id')} has bad class or box")
            self.annotations[k].append(
                Annotation(
                    np.array([x, y, x + w, y + h], float),
                    cid,
                    bool(a.get("ignore", 0)),
                    a.get("airframe", ""),
                    float(a.get("range_m", np.nan)),
                    float(a.get("visible_fraction", 1.0)),
                    np.asarray(a.get("position", [np.nan] * 3), float),
                    np.asarray(a.get("quaternion", [0, 0, 0, 1]), float),
                    np.asarray(a.get("centre_px", [np.nan, np.nan]), float),
                )
            )

    def __len__(self) -> int:
        return len(self.images)

    def image(self, k: int) -> np.ndarray:
        """Frame ``k`` as (H, W, 3) uint8 RGB."""
        path = self.folder / self.images[k]["file_name"]
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DatasetError(f"dataset {self.folder}: cannot read {path}")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def truth(self, k: int) -> ImageTruth:
        anns = self.annotations[k]
        return ImageTruth(
            boxes=np.array([a.box for a in anns], float).reshape(-1, 4),
            classes=np.array([a.class_id for a in anns], np.int64),
            ignore=np.array([a.ignore for a in anns], bool),
        )

    def camera(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K (3, 3), R_wc (3, 3), cam_pos (3,)) of frame ``k``."""
        m = self.images[k]
        return (
            np.asarray(m["K"], float),
            np.asarray(m["R_wc"], float),
            np.asarray(m["cam_pos"], float),
        )


def ensure_dataset(
    folder: Path, n: int, seed: int, cfg: SynthConfig | None = None, progress: bool = True
) -> DetectionDataset:
    """Open ``folder`` if it holds a complete dataset of ``n`` frames from ``seed`` made with
    the generator settings ``cfg``, else render it."""
    labels = folder / LABELS_FILE
    cfg = cfg or SynthConfig()
    if labels.exists():
        ds = DetectionDataset(folder)
        if (len(ds) == n and ds.info.get("seed") == seed
                and ds.info.get("config") == _json_ready(dataclasses.asdict(cfg))):
            return ds
    write_dataset(folder, n, seed, cfg, progress=progress)
    return DetectionDataset(folder)


@dataclasses.dataclass(frozen=True)
class CropConfig:
    """Training crops. The network is fully convolutional, so it trains on crops of the frames
    (cost ∝ pixels) and runs on whole frames. ``target_p``: share of crops placed around a random
    required target (the rest uniform). ``min_keep``: a box cut by the crop stays a label if at
    least this share of its area is inside, else it is dropped from the labels."""

    height: int = 256
    width: int = 320
    target_p: float = 0.85
    flip_p: float = 0.5
    min_keep: float = 0.4


def random_crop(
    rng: np.random.Generator, image: np.ndarray, truth: ImageTruth, cfg: CropConfig
) -> tuple[np.ndarray, np.ndarray]:
    """A crop (cfg.height, cfg.width, 3) uint8 and its targets (G, 5) rows (class, x1, y1, x2,
    y2) in crop px. A frame narrower or lower than the crop is taken whole and padded at the
    right and bottom (:func:`pad_frame`), as inference pads.

    Ignored truths (tiny or mostly hidden, yet visible) stay targets: detecting them costs
    nothing in AP (a match to an ignored truth is neither TP nor FP), and calling them background
    would teach the model to miss faint targets. Crops are centred on required truths only."""
    H, W = image.shape[:2]
    ch, cw = min(cfg.height, H), min(cfg.width, W)
    req = np.nonzero(~truth.ignore_mask())[0]
    valid = np.nonzero(
        (truth.boxes[:, 2] - truth.boxes[:, 0] >= 1) & (truth.boxes[:, 3] - truth.boxes[:, 1] >= 1)
    )[0]
    if req.size and rng.random() < cfg.target_p:
        b = truth.boxes[req[rng.integers(req.size)]]
        # choose the crop so the box lies inside it when it fits, else overlaps it
        lo_x, hi_x = b[2] - cw, b[0]
        lo_y, hi_y = b[3] - ch, b[1]
        if lo_x > hi_x:
            lo_x, hi_x = hi_x, lo_x
        if lo_y > hi_y:
            lo_y, hi_y = hi_y, lo_y
        x0 = int(np.clip(rng.uniform(lo_x, hi_x), 0, W - cw))
        y0 = int(np.clip(rng.uniform(lo_y, hi_y), 0, H - ch))
    else:
        x0, y0 = int(rng.integers(0, W - cw + 1)), int(rng.integers(0, H - ch + 1))
    crop = image[y0 : y0 + ch, x0 : x0 + cw]
    rows = []
    for k in valid:
        b = truth.boxes[k] - [x0, y0, x0, y0]
        c = np.clip(b, [0, 0, 0, 0], [cw, ch, cw, ch])
        full = max((b[2] - b[0]) * (b[3] - b[1]), 1e-9)
        inside = max(c[2] - c[0], 0) * max(c[3] - c[1], 0)
        if inside / full >= cfg.min_keep and c[2] - c[0] >= 1 and c[3] - c[1] >= 1:
            rows.append([truth.classes[k], *c])
    t = np.array(rows, np.float32).reshape(-1, 5)
    if rng.random() < cfg.flip_p:
        crop = crop[:, ::-1]
        if len(t):
            t[:, [1, 3]] = cw - t[:, [3, 1]]
    if (ch, cw) != (cfg.height, cfg.width):
        crop = pad_frame(crop, cfg.height, cfg.width)
    return np.ascontiguousarray(crop), t


PAD_VALUE = 114
"""Grey of the padding (YOLO's), as :func:`detectors.yolo.infer.to_tensor` pads frames."""


def pad_frame(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """``image`` (h, w, 3) padded at the right and bottom with :data:`PAD_VALUE` to
    (``height``, ``width``), the way the detector pads a frame to multiples of 32 at inference:
    pixel coordinates (and so the labels) are unchanged. A frame smaller than the training crop
    (a user's small frame) becomes a crop of the crop's size this way, so a batch stacks."""
    h, w = image.shape[:2]
    if h > height or w > width:
        raise DatasetError(f"pad_frame: a {w}×{h} image does not fit {width}×{height}")
    out = np.full((height, width, image.shape[2]), PAD_VALUE, image.dtype)
    out[:h, :w] = image
    return out


class FrameSource(Protocol):
    """What the training loop reads: ``len``, :meth:`image` (H, W, 3) uint8 RGB and
    :meth:`truth` (:class:`detectors.yolo.metrics.ImageTruth`; class −1 = a target of unknown
    type, see :mod:`detectors.finetune`). :class:`DetectionDataset` and
    :class:`detectors.labelled_set.LabelledSet` are frame sources."""

    def __len__(self) -> int: ...

    def image(self, k: int) -> np.ndarray: ...

    def truth(self, k: int) -> ImageTruth: ...


class SubsetFrames:
    """The frames ``indices`` of ``source``, in that order."""

    def __init__(self, source: FrameSource, indices):
        self.source = source
        self.indices = [int(k) for k in indices]

    def __len__(self) -> int:
        return len(self.indices)

    def image(self, k: int) -> np.ndarray:
        return self.source.image(self.indices[k])

    def truth(self, k: int) -> ImageTruth:
        return self.source.truth(self.indices[k])


class ConcatFrames:
    """The frames of several sources one after the other (frame k of the whole is frame
    k − offset of the source it falls in)."""

    def __init__(self, sources: list[FrameSource]):
        self.sources = [s for s in sources if len(s)]
        self.offsets = np.cumsum([0] + [len(s) for s in self.sources])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def _locate(self, k: int) -> tuple[FrameSource, int]:
        if not 0 <= k < len(self):
            raise IndexError(f"frame {k} of {len(self)}")
        i = int(np.searchsorted(self.offsets, k, side="right")) - 1
        return self.sources[i], k - int(self.offsets[i])

    def image(self, k: int) -> np.ndarray:
        s, j = self._locate(k)
        return s.image(j)

    def truth(self, k: int) -> ImageTruth:
        s, j = self._locate(k)
        return s.truth(j)
