"""Synthetic frames: determinism, label geometry against the pinhole model, dataset round trip."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from detectors.dataset import CropConfig, DetectionDataset, random_crop, write_dataset
from detectors.errors import DatasetError
from detectors.synth import SceneRenderer, SynthConfig
from testbed.sensing.camera import CameraPose, project_points
from testbed.sensing.render import TargetSpec, gimbal_rotation


@pytest.fixture(scope="module")
def renderer():
    with SceneRenderer(SynthConfig()) as r:
        yield r


def test_same_seed_same_frame(renderer):
    a = renderer.frame(np.random.default_rng([3, 1]))
    b = renderer.frame(np.random.default_rng([3, 1]))
    c = renderer.frame(np.random.default_rng([3, 2]))
    assert np.array_equal(a.image, b.image)
    assert [o.box for o in a.objects] == [o.box for o in b.objects]
    assert not np.array_equal(a.image, c.image)


def test_windowed_render_matches_the_pinhole_projection(renderer):
    """A sphere rendered through the virtual-camera window and warped into the frame: its coverage
    centroid must be the centre of the sphere's exact perspective image (the oracle, from
    testbed.sensing.camera.project_points and textbook geometry): an ellipse whose ends along the
    radial
    image direction lie at f·tan(α ± β), α the off-axis angle of the centre, β = asin(R/d) its
    angular radius, so its centre sits at f·(tan(α+β) + tan(α−β))/2 from the principal point.
    Tolerance below: each centroid within ½ px (TinyRenderer's sphere is a coarse mesh whose
    silhouette is not a true ellipse), their mean within 0.15 px (no convention offset)."""
    c = renderer.client
    R_s = 0.3  # m
    vis = pb.createVisualShape(
        pb.GEOM_SPHERE, radius=R_s, rgbaColor=[1, 0, 0, 1], physicsClientId=c
    )
    body = pb.createMultiBody(
        baseMass=0, baseVisualShapeIndex=vis, basePosition=[0, 0, -1e5], physicsClientId=c
    )
    K = renderer.K
    f = K[0, 0]
    rng = np.random.default_rng(5)
    cam = np.array([0.0, 0.0, 10.0])
    errs = []
    for _ in range(12):
        R = gimbal_rotation(
            rng.uniform(-math.pi, math.pi), rng.uniform(-0.5, 0.5), rng.normal(0, 0.05)
        )
        px = np.array([rng.uniform(60, 580), rng.uniform(60, 420), 1.0])
        ray = R @ np.linalg.solve(K, px)
        d = rng.uniform(3, 6)  # m: the sphere spans 23–45 px
        pos = cam + d * ray / np.linalg.norm(ray)
        out = renderer.render_body(body, R_s, pos, np.array([0, 0, 0, 1.0]), R, cam, {})
        assert out is not None
        u0, v0, _, a = out
        ys, xs = np.mgrid[0 : a.shape[0], 0 : a.shape[1]]
        centroid = np.array([(a * xs).sum() / a.sum() + u0, (a * ys).sum() / a.sum() + v0])
        uv, _ = project_points(pos[None], K, CameraPose(cam, R))
        pp = K[:2, 2]
        rad = uv[0] - pp
        alpha = math.atan(np.linalg.norm(rad) / f)
        beta = math.asin(R_s / d)
        e = rad / np.linalg.norm(rad)
        expected = pp + e * f * (math.tan(alpha + beta) + math.tan(alpha - beta)) / 2
        errs.append(centroid - expected)
        # and the pure projection is off by the known perspective shift, not by an offset bug
        assert np.linalg.norm(expected - uv[0]) < 0.05 * d + 3.0
    errs = np.array(errs)
    # measured: |error| ≤ 0.41 px, from the sphere's coarse tessellation; a convention bug (½ px
    # shift, or a wrong principal point in the window) would show as a common offset
    assert np.abs(errs).max() < 0.5, errs
    assert np.abs(errs.mean(axis=0)).max() < 0.15, errs.mean(axis=0)


def test_labels_lie_in_frame_and_ignore_flags_follow_the_rule(renderer):
    cfg = renderer.cfg
    seen = 0
    for i in range(12):
        f = renderer.frame(np.random.default_rng([11, i]))
        assert f.image.shape == (cfg.height, cfg.width, 3) and f.image.dtype == np.uint8
        for o in f.objects:
            if o.visible_fraction > 0:
                x0, y0, x1, y1 = o.box
                assert -0.5 <= x0 < x1 <= cfg.width - 0.5 and -0.5 <= y0 < y1 <= cfg.height - 0.5
            small = min(o.box[2] - o.box[0], o.box[3] - o.box[1]) < cfg.ignore_min_px
            assert o.ignore == (o.visible_fraction < cfg.ignore_visible_fraction or small)
            assert cfg.range_m[0] - 1e-9 <= o.range_m <= cfg.range_m[1] + 1e-9
            seen += o.class_id >= 0
    assert seen > 5


def test_dataset_round_trip_and_crops(tmp_path):
    write_dataset(tmp_path / "ds", 6, seed=4, progress=False)
    ds = DetectionDataset(tmp_path / "ds")
    assert len(ds) == 6
    img = ds.image(0)
    assert img.shape == (480, 640, 3)
    t = ds.truth(0)
    assert t.boxes.shape[1] == 4
    rng = np.random.default_rng(0)
    cc = CropConfig()
    for k in range(len(ds)):
        crop, tg = random_crop(rng, ds.image(k), ds.truth(k), cc)
        assert crop.shape == (cc.height, cc.width, 3)
        if len(tg):
            assert (tg[:, 1] >= 0).all() and (tg[:, 3] <= cc.width).all()
            assert (tg[:, 3] > tg[:, 1]).all() and (tg[:, 4] > tg[:, 2]).all()
    with pytest.raises(DatasetError):
        DetectionDataset(tmp_path / "missing")
    with pytest.raises(DatasetError):
        SynthConfig(width=650)
    with pytest.raises(DatasetError):
        SceneRenderer(
            SynthConfig(), targets=(TargetSpec("x", 0, tmp_path / "no.urdf", 1.0),), distractors=()
        )
