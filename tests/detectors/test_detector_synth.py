"""Synthetic frames: determinism, label geometry against the pinhole model, dataset round trip."""

from __future__ import annotations

import dataclasses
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


def test_transfer_frames_draw_liveries_and_label_by_rotor_layout(tmp_path):
    """The training config's liveries are URDF copies with only the three material colours
    changed; a liveried or extra airframe is labelled with its base name and the class of its
    rotor layout (quadrotor 0, hexacopter 1)."""
    from detectors.synth import LIVERIES, livery_variants
    from testbed.sim.airframe import load_airframe

    af = load_airframe("m300")
    spec = TargetSpec("m300", 0, af.urdf_path, float(af.span_m))
    variants = livery_variants(spec, tmp_path)
    assert [v.name for v in variants] == [f"m300/{k}" for k in LIVERIES]
    src = af.urdf_path.read_text().splitlines()
    for v, (frame, _prop, _motor) in zip(variants, LIVERIES.values(), strict=True):
        lines = v.urdf.read_text().splitlines()
        changed = [a for a, b in zip(src, lines, strict=True) if a != b]
        assert len(changed) == 3 and all("<material name=" in c for c in changed)
        assert f'<color rgba="{" ".join(f"{c:g}" for c in frame)}"/>' in v.urdf.read_text()
    cfg = SynthConfig.transfer()
    names, classes = set(), {}
    with SceneRenderer(cfg) as r:
        assert r.liveries and all(len(v) == len(LIVERIES) for v in r.liveries.values())
        for i in range(40):
            for o in r.frame(np.random.default_rng([5, i])).objects:
                if o.class_id >= 0:
                    names.add(o.name)
                    classes[o.name] = o.class_id
    assert names == {"m300", "zf_f1200", "mini_quad"}  # base names, never "m300/white"
    assert classes == {"m300": 0, "zf_f1200": 1, "mini_quad": 0}
    with pytest.raises(DatasetError, match="octocopter"):
        SceneRenderer(SynthConfig(extra_airframes=("octo_test",)))
    with pytest.raises(DatasetError, match="livery_p"):
        SynthConfig(livery_p=1.5)


def test_distractor_bodies_render_as_background():
    """Every distractor (fixed wing, birds in three wing poses, balloons, kites) renders with
    coverage where it projects, and is never a target."""
    from detectors.synth import default_distractors

    specs = default_distractors()
    cfg = SynthConfig()
    pose = CameraPose.look_at([0.0, 0.0, 10.0], [6.0, 0.0, 10.0])
    with SceneRenderer(cfg, targets=(), distractors=specs) as r:
        for spec in specs:
            assert spec.class_id == -1
            for s in spec.scales:
                out = r.render_body(r.bodies[(spec.name, s)], 0.5 * spec.span_m * s * 1.15,
                                    np.array([6.0, 0.0, 10.0]), np.array([0.3, 0.1, 0.2, 0.93]),
                                    pose.rotation, pose.position, {"lightDirection": [0, 0, 1]})
                assert out is not None and out[3].sum() > 20, (spec.name, s)


def test_a_dataset_is_rerendered_when_its_generator_settings_change(tmp_path):
    from detectors.dataset import ensure_dataset

    a = ensure_dataset(tmp_path / "ds", 2, 4, SynthConfig(), progress=False)
    stamp = (tmp_path / "ds" / "labels.json").stat().st_mtime_ns
    ensure_dataset(tmp_path / "ds", 2, 4, SynthConfig(), progress=False)
    assert (tmp_path / "ds" / "labels.json").stat().st_mtime_ns == stamp  # reused
    b = ensure_dataset(tmp_path / "ds", 2, 4, SynthConfig(livery_p=1.0, max_targets=1,
                                                          targets_p=(0.0, 1.0)), progress=False)
    assert b.info["config"]["livery_p"] == 1.0 and a.info["config"]["livery_p"] == 0.0


def test_frames_of_different_settings_get_different_folders():
    assert SynthConfig().folder_tag() == ""
    assert SynthConfig.transfer().folder_tag() == "transfer_"
    a, b = SynthConfig(livery_p=0.5).folder_tag(), SynthConfig(livery_p=0.6).folder_tag()
    assert a.startswith("synth") and a.endswith("_") and a != b


def test_training_frames_with_mission_frames_are_both_generators_in_turn(tmp_path):
    """``mission_frames``: the training set is the transfer frames, then that many frames of
    the mission generator from the same seed — each frame the one its own generator renders
    (the same labels), the validation set untouched."""
    from detectors.dataset import ensure_dataset
    from detectors.errors import ModelConfigError
    from detectors.yolo.train import TrainConfig, _load_datasets

    cfg = TrainConfig(train_frames=2, val_frames=1, mission_frames=2, data_seed_train=7,
                      data_seed_val=8)
    train, val = _load_datasets(cfg, tmp_path / "data", progress=False)
    assert len(train) == 4 and len(val) == 1
    transfer = ensure_dataset(tmp_path / "t", 2, 7, SynthConfig.transfer(), progress=False)
    mission = ensure_dataset(tmp_path / "m", 2, 7, SynthConfig(), progress=False)
    for k, (src, j) in enumerate([(transfer, 0), (transfer, 1), (mission, 0), (mission, 1)]):
        a, b = train.truth(k), src.truth(j)
        np.testing.assert_array_equal(a.boxes, b.boxes)
        np.testing.assert_array_equal(a.classes, b.classes)
    assert len(_load_datasets(dataclasses.replace(cfg, mission_frames=0), tmp_path / "data",
                              progress=False)[0]) == 2
    with pytest.raises(ModelConfigError, match="mission_frames"):
        TrainConfig(mission_frames=-1)
