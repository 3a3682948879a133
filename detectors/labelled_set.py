"""Labelled image folders from elsewhere (real footage, other exports), for evaluation only.

Two label formats, one class-agnostic result (every class is "a target"):

- ``yolo``: ``--labels`` a folder of ``NAME.txt``, one line per box ``class cx cy w h``
  normalised to [0, 1] by the image's width and height; matched by stem to ``NAME.jpg`` /
  ``.jpeg`` / ``.png`` / ``.bmp`` in ``--images``. An image without a label file has no target
  (YOLO's background image); a label file without an image is an error.
- ``coco``: ``--labels`` a COCO detection JSON (``images`` with ``id``, ``file_name``, ``width``,
  ``height``; ``annotations`` with ``image_id`` and ``bbox`` [x, y, w, h] px; ``categories``).
  ``file_name`` is looked up under ``--images`` as given, then by its base name. An annotation
  with ``ignore`` or ``iscrowd`` set is an ignored truth (neither required nor a false positive,
  as in :mod:`detectors.yolo.metrics`); the project's own ``labels.json`` is such a file.

``resize`` (W, H) stretches every image to W × H px before evaluation (cv2 bilinear), undoing an
export that stretched the frames (Roboflow's 640×480 → 416×416): normalised YOLO boxes follow by
construction, COCO pixel boxes are scaled by W / width and H / height. Boxes are xyxy px in the
evaluated frame everywhere after loading.

The second stage needs a camera: with no intrinsics in the labels, :class:`LabelledSet` assumes
the project's camera model (:class:`testbed.sensing.camera.CameraIntrinsics`, its diagonal FOV
unless given) at the evaluated size, level (boresight pitch 0° unless given) and facing north.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import cv2
import numpy as np

from detectors.errors import DatasetError
from detectors.yolo.metrics import ImageTruth

FORMATS = ("yolo", "coco")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
# A box edge may pass the frame edge by up to a pixel: with pixel-centre coordinates a box of
# edge pixels starts at -0.5 px (the project's renderer), and exports round. Boxes are kept as
# labelled (not clipped), as the held-out evaluation keeps them.
EDGE_SLACK_PX = 1.0


class LabelledSetError(DatasetError):
    """A labelled image folder, its labels or an option describing them is unusable."""


class MissingInputError(LabelledSetError):
    """A folder or file that was named does not exist."""


class UnmatchedLabelError(LabelledSetError):
    """A label (file or COCO image entry) has no image."""


class LabelSyntaxError(LabelledSetError):
    """A label line or JSON entry is malformed (names the file and line or entry)."""


class BoxRangeError(LabelledSetError):
    """A box lies outside its image ([0, 1] normalised, or [0, W] × [0, H] px)."""


class LabelFormatError(LabelledSetError):
    """An unknown label format or a malformed size option."""


def natural_key(stem: str) -> tuple:
    """Sort key putting ``img2`` before ``img10`` (digit runs compared as numbers)."""
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", stem))


def parse_size(text: str, option: str = "--resize") -> tuple[int, int]:
    """``"640x480"`` → (640, 480) (width, height px, each ≥ 32: the detector's smallest frame)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", text or "")
    if not m or min(int(m[1]), int(m[2])) < 32:
        raise LabelFormatError(f"{option} {text!r}: give WIDTHxHEIGHT in px, each >= 32 "
                               "(e.g. 640x480)")
    return int(m[1]), int(m[2])


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) px of an image file, from its header."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return int(im.size[0]), int(im.size[1])
    except (OSError, UnidentifiedImageError) as exc:
        raise LabelledSetError(f"image {path}: unreadable ({exc})") from None


@dataclasses.dataclass(frozen=True)
class LabelledImage:
    """One image: its file, its size on disk (w, h) px, and its truths in the evaluated frame
    (``boxes`` (G, 4) xyxy px, ``ignore`` (G,) bool)."""

    stem: str
    path: Path
    size: tuple[int, int]
    boxes: np.ndarray
    ignore: np.ndarray


def _yolo_boxes(label: Path, size: tuple[int, int], source: tuple[int, int]) -> np.ndarray:
    """Boxes (G, 4) xyxy px at ``size`` (w, h) of a YOLO label file; ``source`` (w, h) is the
    image's own size, which sets the pixel of slack of the [0, 1] check."""
    rows = []
    slack = (EDGE_SLACK_PX / source[0], EDGE_SLACK_PX / source[1])
    for n, line in enumerate(label.read_text(encoding="utf-8").splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        try:
            if len(parts) != 5:
                raise ValueError
            int(parts[0])
            cx, cy, w, h = (float(v) for v in parts[1:])
        except ValueError:
            raise LabelSyntaxError(f"{label}:{n}: expected 'class cx cy w h' (an integer class "
                                   f"and four numbers), got {line.strip()!r}") from None
        x0, x1, y0, y1 = cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2
        if not (all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in (cx, cy, w, h))
                and x0 >= -slack[0] and x1 <= 1 + slack[0]
                and y0 >= -slack[1] and y1 <= 1 + slack[1]):
            raise BoxRangeError(f"{label}:{n}: box {cx} {cy} {w} {h} is outside [0, 1]")
        rows.append([x0 * size[0], y0 * size[1], x1 * size[0], y1 * size[1]])
    return np.array(rows, float).reshape(-1, 4)


def _images_by_stem(images: Path) -> dict[str, Path]:
    """Image files of a folder by stem (two images with one stem are an error)."""
    out: dict[str, Path] = {}
    for p in sorted(images.iterdir()):
        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES:
            if p.stem in out:
                raise LabelledSetError(f"--images {images}: two images named {p.stem} "
                                       f"({out[p.stem].name}, {p.name})")
            out[p.stem] = p
    return out


def load_yolo(images: Path, labels: Path,
              resize: tuple[int, int] | None = None) -> list[LabelledImage]:
    """The images of ``images`` with the YOLO labels of ``labels`` (see the module docstring),
    in natural order of their stems."""
    if not labels.is_dir():
        raise MissingInputError(f"--labels {labels}: no such folder (YOLO labels are a folder "
                                "of NAME.txt; a COCO file needs --format coco)")
    files = _images_by_stem(images)
    for label in sorted(labels.glob("*.txt")):
        if label.stem not in files:
            raise UnmatchedLabelError(f"{label}: no image {label.stem}"
                                      f"{{{','.join(IMAGE_SUFFIXES)}}} in {images}")
    out = []
    for stem in sorted(files, key=natural_key):
        source = _image_size(files[stem])
        label = labels / f"{stem}.txt"
        boxes = (_yolo_boxes(label, resize or source, source) if label.exists()
                 else np.zeros((0, 4)))
        out.append(LabelledImage(stem, files[stem], source, boxes, np.zeros(len(boxes), bool)))
    return out


def _read_coco(labels: Path) -> dict:
    """The parsed COCO document, with the three lists it must have."""
    if not labels.is_file():
        raise MissingInputError(f"--labels {labels}: no such file (COCO labels are one JSON file)")
    try:
        doc = json.loads(labels.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LabelSyntaxError(f"{labels}: not JSON ({exc})") from None
    if not isinstance(doc, dict) or not all(
            isinstance(doc.get(k), list) for k in ("images", "annotations", "categories")):
        raise LabelSyntaxError(f"{labels}: a COCO file needs lists 'images', 'annotations' "
                               "and 'categories'")
    return doc


def _coco_image_path(images: Path, file_name: str) -> Path | None:
    for p in (images / file_name, images / Path(file_name).name):
        if p.is_file():
            return p
    return None


def _coco_box(labels: Path, k: int, ann: dict, size: tuple[int, int],
              scale: tuple[float, float]) -> list[float]:
    """xyxy px (evaluated frame) of annotation ``k``, checked against its image ``size``."""
    try:
        x, y, w, h = (float(v) for v in ann["bbox"])
    except (KeyError, TypeError, ValueError):
        raise LabelSyntaxError(f"{labels}: annotation {k} (id {ann.get('id')}): 'bbox' must "
                               "be [x, y, w, h]") from None
    if not (all(math.isfinite(v) for v in (x, y, w, h)) and w >= 0 and h >= 0
            and x >= -EDGE_SLACK_PX and y >= -EDGE_SLACK_PX
            and x + w <= size[0] + EDGE_SLACK_PX and y + h <= size[1] + EDGE_SLACK_PX):
        raise BoxRangeError(f"{labels}: annotation {k} (id {ann.get('id')}): bbox "
                            f"{[x, y, w, h]} is outside its {size[0]}×{size[1]} image")
    return [x * scale[0], y * scale[1], (x + w) * scale[0], (y + h) * scale[1]]


def load_coco(images: Path, labels: Path,
              resize: tuple[int, int] | None = None) -> list[LabelledImage]:
    """The images of the COCO file ``labels`` under ``images`` (see the module docstring), in
    natural order of their stems."""
    doc = _read_coco(labels)
    entries: dict[object, tuple[str, Path, tuple[int, int]]] = {}
    for k, img in enumerate(doc["images"]):
        try:
            iid, name = img["id"], str(img["file_name"])
            size = (int(img["width"]), int(img["height"]))
        except (KeyError, TypeError, ValueError):
            raise LabelSyntaxError(f"{labels}: images[{k}] needs 'id', 'file_name', 'width' "
                                   "and 'height'") from None
        path = _coco_image_path(images, name)
        if path is None:
            raise UnmatchedLabelError(f"{labels}: images[{k}] {name}: no such image in {images}")
        entries[iid] = (Path(name).stem, path, size)
    boxes: dict[object, list] = {iid: [] for iid in entries}
    ignore: dict[object, list] = {iid: [] for iid in entries}
    for k, ann in enumerate(doc["annotations"]):
        iid = ann.get("image_id") if isinstance(ann, dict) else None
        if iid not in entries:
            raise LabelSyntaxError(f"{labels}: annotation {k} names unknown image {iid!r}")
        size = entries[iid][2]
        scale = (1.0, 1.0) if resize is None else (resize[0] / size[0], resize[1] / size[1])
        boxes[iid].append(_coco_box(labels, k, ann, size, scale))
        ignore[iid].append(bool(ann.get("ignore", 0)) or bool(ann.get("iscrowd", 0)))
    out = [LabelledImage(stem, path, size, np.array(boxes[iid], float).reshape(-1, 4),
                         np.array(ignore[iid], bool))
           for iid, (stem, path, size) in entries.items()]
    return sorted(out, key=lambda e: natural_key(e.stem))


def guess_format(labels: Path) -> str:
    """``yolo`` for a folder of labels, ``coco`` for a file."""
    return "yolo" if labels.is_dir() else "coco"


class LabelledSet:
    """A labelled image folder, as :class:`detectors.dataset.DetectionDataset` offers frames to
    the detector and the second stage: ``len``, :meth:`image`, :meth:`truth` (class 0 for every
    box), :meth:`camera` (the assumed camera, see the module docstring) and ``images`` (dicts with
    the evaluated ``width`` and ``height``)."""

    def __init__(self, images: str | Path, labels: str | Path, fmt: str | None = None,
                 resize: tuple[int, int] | None = None, diagonal_fov_deg: float | None = None,
                 pitch_deg: float = 0.0):
        images, labels = Path(images), Path(labels)
        fmt = guess_format(labels) if fmt is None else fmt
        if fmt not in FORMATS:
            raise LabelFormatError(f"--format {fmt!r}: one of {', '.join(FORMATS)}")
        if not images.is_dir():
            raise MissingInputError(f"--images {images}: no such folder")
        if not labels.exists():
            raise MissingInputError(f"--labels {labels}: no such file or folder")
        if diagonal_fov_deg is not None and not 0.0 < diagonal_fov_deg < 180.0:
            raise LabelFormatError(f"--camera-fov {diagonal_fov_deg}: a diagonal field of view "
                                   "in (0, 180) deg")
        self.format, self.resize = fmt, resize
        self.entries = (load_yolo if fmt == "yolo" else load_coco)(images, labels, resize)
        if not self.entries:
            raise LabelledSetError(f"--images {images}: no images ({', '.join(IMAGE_SUFFIXES)})")
        self.images = [dict(zip(("width", "height"), resize or e.size, strict=True),
                            file_name=str(e.path)) for e in self.entries]
        self.diagonal_fov_deg, self.pitch_deg = diagonal_fov_deg, pitch_deg

    @property
    def stems(self) -> list[str]:
        return [e.stem for e in self.entries]

    def __len__(self) -> int:
        return len(self.entries)

    def sizes_differ(self) -> bool:
        """Whether the evaluated frames do not all share one size (no batching then)."""
        return len({(m["width"], m["height"]) for m in self.images}) > 1

    def image(self, k: int) -> np.ndarray:
        """Frame ``k`` as (H, W, 3) uint8 RGB, stretched to ``resize`` if given."""
        path = self.entries[k].path
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise LabelledSetError(f"image {path}: unreadable")
        if self.resize is not None and (bgr.shape[1], bgr.shape[0]) != self.resize:
            bgr = cv2.resize(bgr, self.resize, interpolation=cv2.INTER_LINEAR)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def truth(self, k: int) -> ImageTruth:
        e = self.entries[k]
        return ImageTruth(e.boxes, np.zeros(len(e.boxes), np.int64), e.ignore)

    def camera(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K (3, 3), R_wc (3, 3), position (3,) m) assumed for frame ``k``."""
        from testbed.sensing.camera import CameraIntrinsics
        from testbed.sensing.render import gimbal_rotation

        m = self.images[k]
        fov = {} if self.diagonal_fov_deg is None else {"diagonal_fov_deg": self.diagonal_fov_deg}
        K = CameraIntrinsics(width=m["width"], height=m["height"], **fov).K
        return K, gimbal_rotation(math.pi / 2, math.radians(self.pitch_deg)), np.zeros(3)


def load_sequences(path: str | Path, stems: list[str]) -> list[str]:
    """The sequence name of every stem of ``stems`` (in the set's natural order) from a CSV or
    JSON file.

    - CSV with the header ``sequence,first,last``: each row the inclusive range of stems from
      ``first`` to ``last`` in the set's natural order (``last`` empty: ``first`` alone).
    - JSON: an object ``{name: [stem, ...]}`` or ``{name: {"first": stem, "last": stem}}``.

    Every stem must fall in exactly one sequence; a name may have several rows."""
    path = Path(path)
    if not path.is_file():
        raise MissingInputError(f"--sequences {path}: no such file")
    ranges = _sequence_json(path) if path.suffix.lower() == ".json" else _sequence_csv(path)
    order = {s: k for k, s in enumerate(stems)}
    names: list[str | None] = [None] * len(stems)
    for name, first, last in ranges:
        for s in (first, last):
            if s not in order:
                raise LabelledSetError(f"--sequences {path}: sequence {name!r} names {s!r}, "
                                       "which is not an image of the set")
        if order[first] > order[last]:
            raise LabelledSetError(f"--sequences {path}: sequence {name!r} runs backwards "
                                   f"({first} comes after {last})")
        for k in range(order[first], order[last] + 1):
            if names[k] is not None and names[k] != name:
                raise LabelledSetError(f"--sequences {path}: {stems[k]} is in {names[k]!r} "
                                       f"and in {name!r}")
            names[k] = name
    missing = [s for s, n in zip(stems, names, strict=True) if n is None]
    if missing:
        raise LabelledSetError(f"--sequences {path}: {len(missing)} images in no sequence "
                               f"(first {missing[0]})")
    return [str(n) for n in names]


def _sequence_csv(path: Path) -> list[tuple[str, str, str]]:
    import csv

    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows or [c.strip() for c in rows[0][:3]] != ["sequence", "first", "last"]:
        raise LabelSyntaxError(f"{path}:1: the header must be 'sequence,first,last'")
    out = []
    for n, row in enumerate(rows[1:], start=2):
        cells = [c.strip() for c in row]
        if not any(cells):
            continue
        if len(cells) not in (2, 3) or not cells[0] or not cells[1]:
            raise LabelSyntaxError(f"{path}:{n}: expected 'sequence,first,last', got {row}")
        out.append((cells[0], cells[1], cells[2] if len(cells) == 3 and cells[2] else cells[1]))
    return out


def _sequence_json(path: Path) -> list[tuple[str, str, str]]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LabelSyntaxError(f"{path}: not JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise LabelSyntaxError(f"{path}: expected an object {{sequence: [stems] or "
                               "{'first': stem, 'last': stem}}")
    out = []
    for name, v in doc.items():
        if isinstance(v, list) and all(isinstance(s, str) for s in v):
            out.extend((name, s, s) for s in v)
        elif isinstance(v, dict) and isinstance(v.get("first"), str) \
                and isinstance(v.get("last", v.get("first")), str):
            out.append((name, v["first"], v.get("last", v["first"])))
        else:
            raise LabelSyntaxError(f"{path}: sequence {name!r}: expected a list of stems or "
                                   "{'first': stem, 'last': stem}")
    return out
