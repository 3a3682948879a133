"""Rerun recording of a run: one entity tree, one timeline in simulation seconds, a blueprint.

Entity tree (everything in the world ENU frame, metres):

- ``world/ground`` (static) — the ground plane as a thin box.
- ``world/vehicles/<name>`` — the vehicle's pose (``Transform3D``); ``…/<name>/body`` (static) its
  arms and rotor discs in the body FLU frame; ``world/truth/<name>/path`` its ground-truth path.
- ``world/camera`` — the gimbal camera pose; ``world/camera/image`` the ``Pinhole`` (OpenCV RDF
  axes, as our K), the RGB frame, and ``…/image/detections`` / ``…/image/truth`` 2-D boxes.
- ``world/radar`` — radar returns in world coordinates.
- ``world/beacons`` — the positions beacons claim, with ``world/beacons/gnss_error`` lines from the
  true position to the claimed one.
- ``world/tracks`` — fused tracks: centres labelled with their D-ID and covariance ellipsoids.
- ``plots/range_error/<method>`` — time series of each method's signed range error (m), with a
  static line style (colour, legend name) per method.
- ``plots/imm_mode_probability/mode<k>`` — the IMM mode probabilities of the shown mapper's
  track of the target (mode 0 cruise, mode 1 manoeuvre with the default modes).

The file is written atomically: the recording goes to a temporary file beside the target, which
replaces the target on :meth:`Recorder.close` only.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from testbed.io.atomic import default_mode as atomic_mode

TIMELINE = "sim"


def default_blueprint(eye_position: Sequence[float] | None = None,
                      eye_target: Sequence[float] | None = None) -> rrb.Blueprint:
    """3-D world on the left; camera image and range-error plots stacked on the right.

    The time cursor follows the newest data, so a finished recording opens at its end (every
    series complete, tracks with their mapped D-IDs) rather than playing from its first frame.
    The 3-D view has a bright background: the ZF-F1200's airframe is near-black.
    ``eye_position`` and ``eye_target`` (ENU, m) fix the 3-D view's camera; without them the
    viewer frames the whole scene.
    """
    eye = None
    if eye_position is not None or eye_target is not None:
        eye = rrb.EyeControls3D(position=eye_position, look_target=eye_target, eye_up=[0, 0, 1])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="world (ENU, m)", origin="world", eye_controls=eye,
                              background=rrb.BackgroundKind.GradientBright),
            rrb.Vertical(
                rrb.Spatial2DView(name="gimbal camera", origin="world/camera/image"),
                rrb.TimeSeriesView(name="range error (m)", origin="plots/range_error",
                                   plot_legend=rrb.PlotLegend(corner="RightTop")),
                rrb.TimeSeriesView(name="IMM mode probability (target track)",
                                   origin="plots/imm_mode_probability"),
                row_shares=[3, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", play_state="following"),
    )


def viewer_rgba(rgb: Sequence[int]) -> list[int]:
    """Opaque RGBA of ``rgb`` (0–255) for the viewer's dark background: near-black is inverted."""
    rgb = [int(c) for c in rgb[:3]]
    if max(rgb) < 0x40:
        rgb = [255 - c for c in rgb]
    return [*rgb, 255]


def hex_rgb(colour: str) -> list[int]:
    """``#RRGGBB`` as three 0–255 ints."""
    digits = colour.lstrip("#")
    return [int(digits[i:i + 2], 16) for i in (0, 2, 4)]


def covariance_ellipsoid(cov: np.ndarray, n_sigma: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Half-sizes (3,) and rotation quaternion (x, y, z, w) of the ``n_sigma`` ellipsoid of ``cov``.

    ``cov`` is a 3×3 position covariance (m²). The axes are the eigenvectors; half-sizes are
    ``n_sigma`` × the square roots of the eigenvalues.
    """
    from scipy.spatial.transform import Rotation

    cov = 0.5 * (np.asarray(cov, dtype=float) + np.asarray(cov, dtype=float).T)
    vals, vecs = np.linalg.eigh(cov)
    vals = np.clip(vals, 0.0, None)
    if np.linalg.det(vecs) < 0:
        vecs[:, 0] = -vecs[:, 0]
    return n_sigma * np.sqrt(vals), Rotation.from_matrix(vecs).as_quat()


class Recorder:
    """Write a rerun ``.rrd`` for one run. Use as a context manager or call :meth:`close`."""

    def __init__(self, path: str | os.PathLike[str], application_id: str = "dpi-testbed",
                 recording_id: str | None = None, blueprint: rrb.Blueprint | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".rrd",
                                   dir=self.path.parent)
        os.close(fd)
        self._tmp = Path(tmp)
        os.chmod(self._tmp, atomic_mode())
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id)
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        self.rec.save(self._tmp, default_blueprint=blueprint or default_blueprint())
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # ENU
        self._paths: dict[str, list[np.ndarray]] = {}
        self._closed = False

    # -- time -------------------------------------------------------------------------------
    def set_time(self, t: float) -> None:
        """Set the ``sim`` timeline to ``t`` seconds for what is logged next."""
        self.rec.set_time(TIMELINE, duration=float(t))

    # -- static scene -----------------------------------------------------------------------
    def log_ground(self, half_extent: float = 200.0) -> None:
        self.rec.log(
            "world/ground",
            rr.Boxes3D(half_sizes=[[half_extent, half_extent, 0.01]], centers=[[0, 0, -0.01]],
                       colors=[[110, 140, 90, 255]], fill_mode="solid"),
            static=True,
        )

    def log_airframe(self, name: str, rotor_positions: np.ndarray, rotor_radius: float,
                     colour: Sequence[float]) -> None:
        """Static body geometry of vehicle ``name`` in its FLU frame: arms and rotor discs."""
        rgba = [round(255 * c) for c in colour[:3]] + [255]
        rotors = np.asarray(rotor_positions, dtype=float)
        arms = [np.stack([np.zeros(3), p]) for p in rotors]
        base = f"world/vehicles/{name}/body"
        self.rec.log(f"{base}/arms", rr.LineStrips3D(arms, colors=[rgba], radii=0.02), static=True)
        self.rec.log(
            f"{base}/rotors",
            rr.Ellipsoids3D(centers=rotors,
                            half_sizes=[[rotor_radius, rotor_radius, 0.01]] * len(rotors),
                            colors=[rgba], fill_mode="solid"),
            static=True,
        )

    # -- per epoch --------------------------------------------------------------------------
    def log_pose(self, name: str, position: np.ndarray, quaternion_xyzw: np.ndarray,
                 trail: bool = True) -> None:
        """Pose of vehicle ``name`` (ENU position, body→world quaternion) and its truth path."""
        p = np.asarray(position, dtype=float)
        self.rec.log(f"world/vehicles/{name}",
                     rr.Transform3D(translation=p, quaternion=rr.Quaternion(xyzw=quaternion_xyzw)))
        if trail:
            pts = self._paths.setdefault(name, [])
            pts.append(p.copy())
            self.rec.log(f"world/truth/{name}/path", rr.LineStrips3D([np.asarray(pts)], radii=0.03))

    def log_camera(self, position: np.ndarray, R_world_cam: np.ndarray, K: np.ndarray,
                   image: np.ndarray | None,
                   detections: Sequence[tuple[Sequence[float], str]] = (),
                   truth: Sequence[tuple[Sequence[float], str]] = ()) -> None:
        """Camera pose (OpenCV axes), pinhole, image and 2-D boxes (x0, y0, x1, y1) with labels."""
        h, w = (image.shape[:2] if image is not None else (int(2 * K[1, 2]), int(2 * K[0, 2])))
        self.rec.log("world/camera", rr.Transform3D(translation=np.asarray(position, float),
                                                     mat3x3=np.asarray(R_world_cam, float)))
        self.rec.log("world/camera/image", rr.Pinhole(image_from_camera=np.asarray(K, float),
                                                      resolution=[w, h],
                                                      camera_xyz=rr.ViewCoordinates.RDF,
                                                      image_plane_distance=2.0))
        if image is not None:
            self.rec.log("world/camera/image", rr.Image(image))
        for sub, boxes, colour in (("detections", detections, [255, 80, 40, 255]),
                                   ("truth", truth, [40, 220, 90, 255])):
            arr = np.array([b for b, _ in boxes], dtype=float).reshape(-1, 4)
            self.rec.log(f"world/camera/image/{sub}",
                         rr.Boxes2D(array=arr, array_format=rr.Box2DFormat.XYXY,
                                    labels=[lbl for _, lbl in boxes], colors=[colour]))

    def log_jpeg(self, data: bytes) -> None:
        """The camera image as JPEG bytes (compact: recordings stay small)."""
        self.rec.log("world/camera/image", rr.EncodedImage(contents=data, media_type="image/jpeg"))

    def restart_paths(self) -> None:
        """Start new truth paths (e.g. for the next trial on the same timeline)."""
        self._paths.clear()

    def log_points(self, entity: str, points: np.ndarray, labels: Sequence[str] | None = None,
                   colour: Sequence[int] = (255, 200, 0, 255), radius: float = 0.12) -> None:
        """Points (N, 3) in ENU at ``world/<entity>`` (radar returns, beacons)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        self.rec.log(f"world/{entity}", rr.Points3D(pts, labels=labels, colors=[list(colour)],
                                                    radii=radius))

    def log_segments(self, entity: str, starts: np.ndarray, ends: np.ndarray,
                     colour: Sequence[int] = (255, 255, 255, 255)) -> None:
        """Line segments from ``starts`` (N, 3) to ``ends`` (N, 3) at ``world/<entity>``."""
        s = np.asarray(starts, dtype=float).reshape(-1, 3)
        e = np.asarray(ends, dtype=float).reshape(-1, 3)
        self.rec.log(f"world/{entity}", rr.LineStrips3D(np.stack([s, e], axis=1),
                                                        colors=[list(colour)], radii=0.02))

    def log_tracks(self, labels: Sequence[str], means: np.ndarray, covariances: np.ndarray,
                   n_sigma: float = 2.0) -> None:
        """Fused tracks: centres (N, 3) labelled with their D-ID and ``n_sigma`` ellipsoids."""
        means = np.asarray(means, dtype=float).reshape(-1, 3)
        covs = np.asarray(covariances, dtype=float).reshape(-1, 3, 3)
        halves, quats = [], []
        for c in covs:
            h, q = covariance_ellipsoid(c, n_sigma)
            halves.append(h)
            quats.append(rr.Quaternion(xyzw=q))
        self.rec.log("world/tracks", rr.Points3D(means, labels=list(labels), radii=0.15,
                                                 colors=[[80, 160, 255, 255]], show_labels=True))
        self.rec.log("world/tracks/covariance",
                     rr.Ellipsoids3D(centers=means, half_sizes=np.asarray(halves).reshape(-1, 3),
                                     quaternions=quats, labels=list(labels),
                                     colors=[[80, 160, 255, 120]]))

    def log_series_styles(self, colours: Mapping[str, str],
                          prefix: str = "plots/range_error") -> None:
        """Static line style of each series ``<prefix>/<key>``: its ``#RRGGBB`` colour (see
        :func:`viewer_rgba`) and the key as its legend name, so each method keeps one colour
        across recordings instead of one picked from its entity path."""
        for key, colour in colours.items():
            self.rec.log(f"{prefix}/{key}", rr.SeriesLines(colors=[viewer_rgba(hex_rgb(colour))],
                                                           names=[key]), static=True)

    def log_scalars(self, values: Mapping[str, float], prefix: str = "plots/range_error") -> None:
        """One scalar per key at ``<prefix>/<key>`` (NaN values are skipped)."""
        for key, v in values.items():
            if v is not None and np.isfinite(v):
                self.rec.log(f"{prefix}/{key}", rr.Scalars(float(v)))

    # -- lifecycle --------------------------------------------------------------------------
    def close(self, keep: bool = True) -> Path:
        """Flush and finish the file; move it onto the target path if ``keep``."""
        if not self._closed:
            self._closed = True
            self.rec.flush()
            self.rec.disconnect()
            if keep:
                os.replace(self._tmp, self.path)
            else:
                with contextlib.suppress(FileNotFoundError):
                    self._tmp.unlink()
        return self.path

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(keep=exc_type is None)
