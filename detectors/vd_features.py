"""VD features of a detection: bearing, range, wing type and body colour, each with a σ.

Bearing
-------
The box centre (u, v) (OpenCV pixel centres) becomes the camera ray K̂⁻¹ [u, v, 1]ᵀ, which the
believed camera attitude R̂_wc (vehicle attitude ∘ gimbal angles, OpenCV camera axes → ENU) turns
into the observer's local level frame (ENU axes at the observer): azimuth θ = atan2(y, x),
elevation φ = asin(z / |b|) (:func:`testbed.sensing.camera.azimuth_elevation`).
σ: the box-centre localisation σ_c (px, :class:`RangeModel`) over f, combined with the gimbal
angle σ of :class:`CalibrationSigma` and the box centre's offset from the body origin σ_m/r
(``RangeModel.centre_m``, per class and image axis; legs, gimbal and payload move the box
centre off the body by a few cm, by an amount set by the view); the azimuth σ grows as
1/cos φ. The gimbal calibration is constant over a flight and the offset changes only with the
view: both are the *correlated* part of the bearing error (``VDFeatures.angle_bias_sigma``), the
box-centre σ_c the white part. σ_m is fitted on the validation split (:func:`fit_centre_offset`:
the angle error's mean square against a² + (σ_m/r)²).

Range from the box
------------------
Pinhole geometry: a segment of length ℓ normal to the line of sight at range r spans f·ℓ/r px.
The projected extent of the airframe along an image axis is ℓ = S·g, with S the known span (tip to
tip, from the airframe file) and g ∈ (0, 1] a shape factor set by the attitude and the view
direction (a level rotor disc seen edge-on shows only its motors: g ≈ 0.5 for the M300; seen from
below, g ≈ 0.8–1 with the yaw). With L = max(box width, box height) (the larger extent is the less
foreshortened one), and a constant px offset b for blur and the coverage threshold of the box edge,

    L = c·f·S / r + b   ⇒   r̂ = c·f·S / (L − b),

with c ≈ the median shape factor. c and b are fitted per class (robust fit in log space) on detector
boxes of the *validation* split (:func:`fit_range_model`), so r̂ is median-unbiased over the
attitude distribution of that split; for one attitude the bias is the factor c/g − 1 (about
−30 %…+40 % between the extreme views). σ_r/r = σ_ln: the robust spread (1.4826·MAD) of
ln(r̂ / r) on that split, per class. The calibration error enters through f̂ = f(1 + ε_f).

Calibration error
-----------------
The paper blames VD-only error on "coordinate conversion and camera calibration".
:class:`CalibrationError` is one realisation (drawn per trial from a seed) of focal length,
principal point and gimbal angle offsets; the observer computes with K̂ and R̂ while the frame was
rendered with the true K and R. σ values (:class:`CalibrationSigma`) are ASSUMPTIONS:

- focal length 0.5 % (1σ): checkerboard calibration (Zhang 2000) reports focal-length standard
  errors of ≈ 0.1–0.3 %; lens focus/temperature drift and model mismatch roughly double it.
- principal point 1.0 px at 640×480 (≈ 6 px at the H20's 4000 px width): a typical
  calibration's principal-point standard error of a few px at full resolution.
- gimbal yaw 0.3°, pitch 0.2°, roll 0.2°: the H20's angular vibration range is ±0.01° (DJI
  spec), so the gimbal's own jitter is negligible; the error is the camera-to-IMU mounting
  alignment and the vehicle's attitude estimate (dual-antenna RTK heading ≈ 0.2–0.3°, IMU
  roll/pitch ≈ 0.1–0.2°).

Colour
------
The background is the median of a ring of pixels just outside the box; the body's pixels inside
the box are those farther from that colour than an Otsu threshold (at least 12/255); the colour
is their median RGB (and its HSV), σ the robust spread (1.4826·MAD) per channel.

Learned range (default when shipped)
-----------------------------------
When the :class:`RangeModel` carries a head (:class:`detectors.range_head.RangeHead`, attached by
:meth:`RangeModel.load` from ``assets/detectors/range_head.pt``), r̂ and σ_ln come from it: a
small CNN on a crop of the box rectified to the line of sight, with the box geometry, predicts
ln g of the *angular* box extent (exact off the optical axis) and its σ; r̂ = ĝ·S/L_ang
(:mod:`detectors.range_head`). It uses the believed K̂ and R̂, so the focal error enters as for
the box-size model. σ_r = r̂·√(σ_ln² + σ_f²) in both cases. :meth:`RangeModel.box_only` (or
``RangeModel.load(head=None)``) selects the box-size model, which stays the fallback.

Correlated and white parts of the range error
-----------------------------------------------
Most of the range error does not change from frame to frame: it is the shape factor of the
target's attitude and view (truth boxes, no box noise, leave it whole) and the focal error. A
fraction ρ of σ_ln² is that correlated part, with a correlation time τ
(``RangeModel.correlated_fraction``, ``RangeModel.correlation_time``, per estimator), measured on
rendered flights by :mod:`detectors.range_error_process` (``dpi-testbed detector
fit-error-process``). Without a measurement ρ defaults to the ratio of the squared median errors
with truth boxes and with detector boxes at 3–20 m on the held-out set, box-size
(0.078 / 0.086)² = 0.82, learned (0.020 / 0.025)² = 0.64, and τ to None. :class:`VDFeatures`
carries ``range_bias_sigma`` = √(ρσ_ln² + σ_f²) (a log scale) and ``range_bias_tau`` = τ beside
the total σ_r; a VD P-ID made from it lets the DPI mapper register the scale against RSSI
(:mod:`pipeline.range_scale`) with ``sigma_range_white`` as its white σ, or carry it as a
Gauss–Markov state of that τ (:class:`pipeline.kalman.CorrelatedRangeError`).

A box touching the frame edge is flagged ``truncated``: its extent is a lower bound, so r̂ is an
upper bound; its σ_r is raised to at least r̂/2 (the raise is white).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from detectors.errors import BoxError, DatasetError, ImageError
from detectors.yolo.infer import Detection
from detectors.yolo.model import CLASS_NAMES
from testbed.io import atomic
from testbed.io.paths import DETECTORS_DIR
from testbed.sensing.camera import azimuth_elevation

if TYPE_CHECKING:
    from detectors.range_head import RangeHead

RANGE_MODEL_PATH = DETECTORS_DIR / "range_model.json"
CORRELATED_FRACTION = (0.82, 0.64)
"""ρ (box-size, learned) from the held-out set when no flight measurement is given (module
docstring, "Correlated and white parts of the range error")."""


@dataclasses.dataclass(frozen=True)
class CalibrationSigma:
    """1σ calibration errors (ASSUMPTIONS, reasoning in the module docstring)."""

    focal_rel: float = 0.005
    principal_px: float = 1.0
    gimbal_yaw_deg: float = 0.3
    gimbal_pitch_deg: float = 0.2
    gimbal_roll_deg: float = 0.2


@dataclasses.dataclass(frozen=True)
class CalibrationError:
    """One realisation: relative focal error ε_f, principal point offsets (px), and a small
    rotation of the camera (rad) about its own x (pitch), y (yaw) and z (roll) axes."""

    focal_rel: float = 0.0
    dcx: float = 0.0
    dcy: float = 0.0
    rot_cam: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def draw(
        cls, rng: np.random.Generator, sigma: CalibrationSigma | None = None
    ) -> CalibrationError:
        """Draw one error (five normal draws from ``rng``, in this order)."""
        s = sigma or CalibrationSigma()
        f, cx, cy = rng.normal(0.0, [s.focal_rel, s.principal_px, s.principal_px])
        rot = rng.normal(0.0, np.radians([s.gimbal_pitch_deg, s.gimbal_yaw_deg, s.gimbal_roll_deg]))
        return cls(float(f), float(cx), float(cy), tuple(float(v) for v in rot))

    def believed_K(self, K: np.ndarray) -> np.ndarray:
        """K̂ (3, 3): what the observer thinks its intrinsics are."""
        Kb = np.asarray(K, float).copy()
        Kb[0, 0] *= 1.0 + self.focal_rel
        Kb[1, 1] *= 1.0 + self.focal_rel
        Kb[0, 2] += self.dcx
        Kb[1, 2] += self.dcy
        return Kb

    def believed_R(self, R_wc: np.ndarray) -> np.ndarray:
        """R̂_wc (3, 3): the believed camera attitude, R_wc·exp([δ]×) with δ in camera axes."""
        dR, _ = cv2.Rodrigues(np.asarray(self.rot_cam, float).reshape(3, 1))
        return np.asarray(R_wc, float) @ dR


@dataclasses.dataclass(frozen=True)
class RangeModel:
    """Per-class range-from-box constants (see the module docstring): shape factor ``c``,
    px offset ``b``, log-spread ``sigma_ln`` of r̂/r, and the box-centre σ ``centre_px``.

    ``head``: the learned range estimator (:class:`detectors.range_head.RangeHead`); when set,
    :func:`vd_features` takes range and σ from it, else from the box-size constants (the
    fallback). :meth:`load` attaches the shipped head by default; :meth:`box_only` selects the
    box-size model."""

    c: tuple[float, ...]
    b: tuple[float, ...]
    sigma_ln: tuple[float, ...]
    centre_px: float
    spans_m: tuple[float, ...]
    source: str = ""
    correlated_fraction: tuple[float, float] = CORRELATED_FRACTION
    """ρ (box-size, learned): the share of σ_ln² that is correlated in time (module docstring)."""
    correlation_time: tuple[float | None, float | None] = (None, None)
    """(box-size, learned): the correlation time [s] of that part measured on rendered flights
    (:mod:`detectors.range_error_process`); None: not measured or longer than the flights."""
    fast_fraction: tuple[float, float] = (0.0, 0.0)
    """(box-size, learned): the share of σ_ln² in the error's fast part, a few frames long
    (:mod:`detectors.range_error_process`); it stays in the white σ, declared for an analysis."""
    fast_time: tuple[float | None, float | None] = (None, None)
    """(box-size, learned): that fast part's time constant [s]; None: none measured."""
    centre_m: tuple[tuple[float, float], ...] = ()
    """Per class, the σ [m] of the box centre's offset from the body origin across the line of
    sight (image x, image y): correlated in time (module docstring, "Bearing"); () for none."""
    head: RangeHead | None = dataclasses.field(default=None, compare=False, repr=False)

    @property
    def estimator(self) -> str:
        """``"learned"`` (the range head) or ``"box_size"``."""
        return "box_size" if self.head is None else "learned"

    def box_only(self) -> RangeModel:
        """This model without the learned head (range from the box size)."""
        return dataclasses.replace(self, head=None)

    def with_head(self, head: RangeHead | None) -> RangeModel:
        return dataclasses.replace(self, head=head)

    def save(self, path: str | Path = RANGE_MODEL_PATH) -> Path:
        """The box-size constants as JSON (the head has its own file)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "head"}
        return atomic.write_json(path, d)

    @classmethod
    def load(
        cls, path: str | Path = RANGE_MODEL_PATH, head: str | Path | None = "auto"
    ) -> RangeModel:
        """Constants from ``path``; ``head``: ``"auto"`` attaches the shipped range head
        (:data:`detectors.range_head.RANGE_HEAD_PATH`) when that file exists, a path attaches
        that head (WeightsError if it is missing or unreadable), None: box-size model only."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
            model = cls(
                c=tuple(d["c"]),
                b=tuple(d["b"]),
                sigma_ln=tuple(d["sigma_ln"]),
                centre_px=float(d["centre_px"]),
                spans_m=tuple(d["spans_m"]),
                source=d.get("source", ""),
                correlated_fraction=tuple(d.get("correlated_fraction", CORRELATED_FRACTION)),
                correlation_time=tuple(None if v is None else float(v)
                                       for v in d.get("correlation_time", (None, None))),
                fast_fraction=tuple(float(v) for v in d.get("fast_fraction", (0.0, 0.0))),
                fast_time=tuple(None if v is None else float(v)
                                for v in d.get("fast_time", (None, None))),
                centre_m=tuple(tuple(float(v) for v in c) for c in d.get("centre_m", ())),
            )
        except (OSError, KeyError, json.JSONDecodeError, TypeError) as exc:
            raise DatasetError(f"range model {path}: unreadable ({exc})") from None
        if head is None:
            return model
        from detectors.range_head import RANGE_HEAD_PATH, RangeHead

        if isinstance(head, str) and head == "auto":
            if not RANGE_HEAD_PATH.exists():
                return model
            head = RANGE_HEAD_PATH
        return model.with_head(RangeHead.load(head))


def box_extent(box: np.ndarray) -> float:
    """L = max(width, height) of an xyxy box, px."""
    return float(max(box[2] - box[0], box[3] - box[1]))


def range_from_box(
    box: np.ndarray, class_id: int, focal_px: float, model: RangeModel
) -> tuple[float, float]:
    """(r̂, σ_r) in m for an xyxy ``box`` of class ``class_id`` at focal length ``focal_px``."""
    L = box_extent(np.asarray(box, float)) - model.b[class_id]
    if L <= 0.5:
        L = 0.5  # a box no larger than its own edge offset: range is only a lower bound
    r = model.c[class_id] * focal_px * model.spans_m[class_id] / L
    return r, r * model.sigma_ln[class_id]


def _fit_log(x: np.ndarray, L: np.ndarray) -> tuple[float, float]:
    """c, b minimising Σ ρ(ln L − ln(c·x + b)) with a robust (soft-L1, scale 0.1) loss: the shape
    noise is multiplicative, so residuals are taken in log space."""
    from scipy.optimize import least_squares

    def res(p: np.ndarray) -> np.ndarray:
        return np.log(L) - np.log(np.maximum(p[0] * x + p[1], 1e-6))

    c0 = float(np.median(L / x))
    sol = least_squares(
        res, [c0, 0.0], loss="soft_l1", f_scale=0.1, bounds=([0.05, -3.0], [3.0, 6.0])
    )
    return float(sol.x[0]), float(sol.x[1])


def fit_range_model(
    samples: list[tuple[int, np.ndarray, float, float]],
    spans_m: tuple[float, ...],
    centre_px: float,
    source: str = "",
) -> RangeModel:
    """Fit c, b per class from (class_id, detected box, focal px, true range m) samples.

    L = c·(f·S/r) + b, fitted in log space with a robust loss; σ_ln = 1.4826·MAD of ln(r̂/r)
    with the fitted constants."""
    cs, bs, sig = [], [], []
    for k in range(len(CLASS_NAMES)):
        sel = [s for s in samples if s[0] == k]
        if len(sel) < 10:
            raise DatasetError(f"fit_range_model: {len(sel)} samples of class {k}, need >= 10")
        x = np.array([f * spans_m[k] / r for _, _, f, r in sel])
        L = np.array([box_extent(b) for _, b, _, _ in sel])
        c, b = _fit_log(x, L)
        cs.append(c)
        bs.append(b)
        tmp = RangeModel(
            tuple([*cs, *[1.0] * (len(CLASS_NAMES) - k - 1)]),
            tuple([*bs, *[0.0] * (len(CLASS_NAMES) - k - 1)]),
            (1.0,) * len(CLASS_NAMES),
            centre_px,
            spans_m,
        )
        ln = np.array([math.log(range_from_box(bb, k, f, tmp)[0] / r) for _, bb, f, r in sel])
        sig.append(float(1.4826 * np.median(np.abs(ln - np.median(ln)))))
    return RangeModel(tuple(cs), tuple(bs), tuple(sig), centre_px, spans_m, source)


def fit_centre_offset(rows: np.ndarray) -> tuple[tuple[float, float], ...]:
    """Per class, the metric σ (x, y) [m] of the box centre's offset from the body origin, from
    ``rows`` (N, 4) = (class id, true range m, angle error x, angle error y rad): the angle
    error's mean square is fitted per axis as ``a² + (σ_m / r)²`` (a the px-level floor, σ_m
    the offset; linear least squares in ``1/r²``, each clipped at 0). A class with fewer than 10
    rows raises :class:`DatasetError`."""
    rows = np.asarray(rows, float)
    out = []
    for k in range(len(CLASS_NAMES)):
        sel = rows[rows[:, 0] == k]
        if len(sel) < 10:
            raise DatasetError(f"fit_centre_offset: {len(sel)} samples of class {k}, need >= 10")
        A = np.c_[np.ones(len(sel)), 1.0 / sel[:, 1] ** 2]
        sig = []
        for j in (2, 3):
            coef = np.linalg.lstsq(A, sel[:, j] ** 2, rcond=None)[0]
            sig.append(float(math.sqrt(max(coef[1], 0.0))))
        out.append((sig[0], sig[1]))
    return tuple(out)


def body_colour(
    frame: np.ndarray, box: np.ndarray, ring_px: int = 3
) -> tuple[np.ndarray, np.ndarray, int]:
    """(median RGB (3,) in [0, 1], σ (3,), number of body pixels) inside ``box`` of ``frame``.

    ``frame`` (H, W, 3) uint8 RGB; ``box`` xyxy px (OpenCV pixel centres, edges at ±½)."""
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ImageError(
            f"body_colour: frame must be (H, W, 3) uint8, got {frame.shape} {frame.dtype}"
        )
    H, W = frame.shape[:2]
    x0, y0 = max(0, math.floor(box[0] + 0.5)), max(0, math.floor(box[1] + 0.5))
    x1, y1 = min(W, math.ceil(box[2] - 0.5) + 1), min(H, math.ceil(box[3] - 0.5) + 1)
    if x1 <= x0 or y1 <= y0:
        raise BoxError(f"body_colour: box {tuple(box)} has no pixels inside the frame")
    inner = frame[y0:y1, x0:x1].reshape(-1, 3).astype(np.float32)
    X0, Y0 = max(0, x0 - ring_px), max(0, y0 - ring_px)
    X1, Y1 = min(W, x1 + ring_px), min(H, y1 + ring_px)
    outer = frame[Y0:Y1, X0:X1].astype(np.float32)
    ring_mask = np.ones(outer.shape[:2], bool)
    ring_mask[y0 - Y0 : y1 - Y0, x0 - X0 : x1 - X0] = False
    ring = outer[ring_mask]
    if ring.size == 0:  # box covers the frame: no background reference, use every pixel
        fg = inner
    else:
        bg = np.median(ring, axis=0)
        d = np.linalg.norm(inner - bg, axis=1)
        d8 = np.clip(d, 0, 255).astype(np.uint8).reshape(-1, 1)
        thr, _ = cv2.threshold(d8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        fg = inner[d > max(12.0, float(thr))]
        if len(fg) == 0:
            fg = inner[d >= np.percentile(d, 75)]
    med = np.median(fg, axis=0)
    sig = 1.4826 * np.median(np.abs(fg - med), axis=0)
    return med / 255.0, sig / 255.0, len(fg)


@dataclasses.dataclass(frozen=True)
class VDFeatures:
    """VD P-ID features of one detection, observer's local level frame (ENU axes at the camera).

    Angles rad, range m, colours in [0, 1] (hue in [0, 1) turns). ``relative_position`` (3,) m =
    r̂·(cos φ cos θ, cos φ sin θ, sin φ)."""

    azimuth: float
    elevation: float
    range_m: float
    sigma_azimuth: float
    sigma_elevation: float
    sigma_range: float
    class_id: int
    class_name: str
    score: float
    colour_rgb: tuple[float, float, float]
    colour_hsv: tuple[float, float, float]
    sigma_colour_rgb: tuple[float, float, float]
    box: tuple[float, float, float, float]
    truncated: bool = False  # box touches the frame edge: r̂ is then an over-estimate
    range_bias_sigma: float = 0.0  # correlated log-scale σ of the range (module docstring)
    p_multirotor: float = 1.0  # the second stage's P(a multirotor at all); 1 without it
    # the bearing's correlated part (azimuth, elevation) [rad]: gimbal calibration, box offset
    angle_bias_sigma: tuple[float, float] = (0.0, 0.0)
    range_bias_tau: float | None = None  # the correlation time [s] of range_bias_sigma's part
    range_fast_sigma: float = 0.0  # log-scale σ of the white part's fast component
    range_fast_tau: float | None = None  # its time constant [s]

    @property
    def sigma_range_white(self) -> float:
        """The white part of σ_range [m]: √(σ_range² − (r̂·range_bias_sigma)²)."""
        return math.sqrt(max(self.sigma_range**2 - (self.range_m * self.range_bias_sigma) ** 2,
                             0.0))

    @property
    def sigma_angles_white(self) -> tuple[float, float]:
        """The white parts of σ_azimuth and σ_elevation [rad] (``angle_bias_sigma`` removed)."""
        (ba, be) = self.angle_bias_sigma
        return (math.sqrt(max(self.sigma_azimuth**2 - ba * ba, 0.0)),
                math.sqrt(max(self.sigma_elevation**2 - be * be, 0.0)))

    @property
    def relative_position(self) -> np.ndarray:
        ce = math.cos(self.elevation)
        return self.range_m * np.array(
            [ce * math.cos(self.azimuth), ce * math.sin(self.azimuth), math.sin(self.elevation)]
        )


def vd_features(
    det: Detection,
    frame: np.ndarray,
    K: np.ndarray,
    R_wc: np.ndarray,
    model: RangeModel,
    calibration: CalibrationError | None = None,
    sigma: CalibrationSigma | None = None,
    wing=None,
) -> VDFeatures:
    """Features of ``det`` in ``frame`` ((H, W, 3) uint8 RGB) taken with true intrinsics ``K``
    (3, 3) and attitude ``R_wc`` (3, 3, OpenCV camera → ENU). ``calibration``: the observer's
    calibration error (None: perfect calibration). The σ always includes the calibration σ
    (the observer knows how good its calibration is, not its error). ``wing``: the second
    stage (:class:`detectors.wing_head.SecondStage`): its class replaces the detector's (and sets
    the span the range uses), its refined box (if it refines) is the one measured, the score
    becomes score·P(multirotor)·P(class) and ``p_multirotor`` is reported; None: the
    detector's class, box and score."""
    cal = calibration or CalibrationError()
    s = sigma or CalibrationSigma()
    Kb, Rb = cal.believed_K(K), cal.believed_R(R_wc)
    box = np.asarray(det.box, float)
    if box.shape != (4,) or not (box[2] > box[0] and box[3] > box[1]):
        raise BoxError(f"vd_features: box must be xyxy with x2 > x1 and y2 > y1, got {det.box}")
    p_multi = 1.0
    if wing is not None:
        look = wing.look(frame, box, Kb, Rb)
        box = look.boxes(box[None])[0]
        p_multi = float(look.p_multirotor[0])
        det = dataclasses.replace(det, class_id=int(np.argmax(look.p_class[0])),
                                  score=float(look.scores(np.array([det.score]))[0]))
    u, v = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    ray = np.array([(u - Kb[0, 2]) / Kb[0, 0], (v - Kb[1, 2]) / Kb[1, 1], 1.0])
    az, el = azimuth_elevation((Rb @ ray)[None])[0]
    f = 0.5 * (Kb[0, 0] + Kb[1, 1])
    if model.head is not None:  # learned: crop + geometry with the believed K̂, R̂
        est = model.head.estimate(frame, box, det.class_id, Kb, Rb)
        r, s_ln = est.range_m, est.sigma_ln
    else:
        r, _ = range_from_box(box, det.class_id, f, model)
        s_ln = model.sigma_ln[det.class_id]
    sr = r * math.hypot(s_ln, s.focal_rel)
    which = 0 if model.head is None else 1
    rho = model.correlated_fraction[which]
    s_bias = math.hypot(math.sqrt(rho) * s_ln, s.focal_rel)
    H, W = frame.shape[:2]
    truncated = bool(box[0] <= 0.5 or box[1] <= 0.5 or box[2] >= W - 1.5 or box[3] >= H - 1.5)
    if truncated:  # part of the body is outside the frame: the box under-measures its extent
        sr = max(sr, 0.5 * r)
    pix = model.centre_px / f
    s_yaw, s_pitch = math.radians(s.gimbal_yaw_deg), math.radians(s.gimbal_pitch_deg)
    if model.centre_m:  # the box centre's offset from the body, an angle of σ_m / r
        ox, oy = model.centre_m[det.class_id]
        rr = max(r, 1e-6)
        s_yaw, s_pitch = math.hypot(s_yaw, ox / rr), math.hypot(s_pitch, oy / rr)
    s_el = math.hypot(pix, s_pitch)
    s_az = math.hypot(pix, s_yaw) / max(math.cos(el), 1e-3)
    rgb, srgb, _ = body_colour(frame, box)
    hsv = cv2.cvtColor(np.clip(rgb, 0, 1).astype(np.float32).reshape(1, 1, 3), cv2.COLOR_RGB2HSV)[
        0, 0
    ]
    return VDFeatures(
        float(az),
        float(el),
        float(r),
        float(s_az),
        float(s_el),
        float(sr),
        det.class_id,
        CLASS_NAMES[det.class_id],
        det.score,
        tuple(float(x) for x in rgb),
        (float(hsv[0]) / 360.0, float(hsv[1]), float(hsv[2])),
        tuple(float(x) for x in srgb),
        tuple(float(x) for x in box),
        truncated,
        s_bias,
        p_multi,
        (s_yaw / max(math.cos(el), 1e-3), s_pitch),
        model.correlation_time[which],
        # the fast part lies inside the white share (the fractions are rounded: keep it there)
        math.sqrt(min(model.fast_fraction[which], max(1.0 - rho, 0.0))) * s_ln
        if model.fast_time[which] else 0.0,
        model.fast_time[which],
    )
