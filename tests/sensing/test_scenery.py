"""The procedural scenery's geometry against brute-force ray casting, and its tiles seamless."""

from __future__ import annotations

import math

import numpy as np
import pytest

from testbed.sensing.camera import CameraIntrinsics
from testbed.sensing.render import gimbal_rotation
from testbed.sensing.scenery import (
    GROUND_TEXEL_M,
    GROUND_TILE_PX,
    SKYLINE_COLUMNS,
    SKYLINE_RES_RAD,
    SKYLINE_ROWS_BELOW,
    Scenery,
    _pyramid,
    value_noise,
)

BLUE = np.array([0.1, 0.2, 0.9], np.float32)
PERIOD_M = GROUND_TILE_PX * GROUND_TEXEL_M


def _plain(ground: np.ndarray, skyline: np.ndarray | None = None, skyline_m: float = 300.0):
    """A scene without weather: one sky colour, no sun, clouds or haze, the given ground tile."""
    intr = CameraIntrinsics()
    return Scenery(intr.width, intr.height, zenith=BLUE, horizon=BLUE, sky_gamma=1.0,
                   sun=np.array([0.0, 0.0, 1.0]), glare=0.0, visibility_m=1e15,
                   ground=_pyramid(ground, 7), detail=_pyramid(np.ones((256, 256, 1),
                                                                       np.float32), 8),
                   ground_offset=np.zeros(2), clouds=None, skyline=skyline,
                   skyline_m=skyline_m, hills=None, hills_m=5000.0)


def _rays(K, R, W, H):
    """Oracle rays: R · K⁻¹ [u, v, 1] for every pixel, normalised, (3, H, W)."""
    uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)])
    d = np.einsum("ij,jhw->ihw", R, rays)
    return d / np.linalg.norm(d, axis=0)


def test_horizon_is_where_rays_are_level():
    intr = CameraIntrinsics()
    W, H, K = intr.width, intr.height, intr.K
    green = np.array([0.1, 0.7, 0.1], np.float32)
    scene = _plain(np.broadcast_to(green, (GROUND_TILE_PX, GROUND_TILE_PX, 3)).copy())
    for yaw, pitch_deg, roll_deg in ((0.4, -10.0, 0.0), (2.0, 0.0, 0.0), (-1.0, 12.0, 8.0)):
        R = gimbal_rotation(yaw, math.radians(pitch_deg), math.radians(roll_deg))
        img = scene.compose(K, R, 20.0)
        up = _rays(K, R, W, H)[2]
        clear = np.abs(up) > 0.02  # ≈ 1° margin: the edge is anti-aliased at half resolution
        assert (np.linalg.norm(img - BLUE, axis=2)[clear & (up > 0)] < 0.05).all()
        assert (np.linalg.norm(img - green, axis=2)[clear & (up < 0)] < 0.05).all()


def test_ground_texture_sits_where_each_ray_meets_the_ground():
    """A smooth periodic pattern (period = the tile, 256 m) seen from 10 m at 40° down: every
    ground pixel shows the pattern at its ray's intersection with the plane z = −10 m. The
    pattern's curvature over one pixel's footprint (< 3 cm here) bounds interpolation error far
    below the 0.01 tolerance, which is the half-resolution upscaling at the horizon's edge."""
    intr = CameraIntrinsics()
    W, H, K = intr.width, intr.height, intr.K
    n = GROUND_TILE_PX
    x = (np.arange(n) + 0.0) / n  # texel centres at integer tile coordinates
    tile = np.empty((n, n, 3), np.float32)
    tile[..., 0] = 0.5 + 0.4 * np.sin(2 * np.pi * x)[None, :]  # varies with east (columns)
    tile[..., 1] = 0.5 + 0.4 * np.sin(2 * np.pi * x)[:, None]  # with north (rows)
    tile[..., 2] = 0.5
    scene = _plain(tile)
    h = 10.0
    R = gimbal_rotation(0.7, math.radians(-40.0), 0.0)
    img = scene.compose(K, R, h)
    d = _rays(K, R, W, H)
    near = d[2] < -0.3  # ground closer than ≈ 33 m: the finest mip level
    t = h / -d[2][near]
    east, north = t * d[0][near], t * d[1][near]
    want_r = 0.5 + 0.4 * np.sin(2 * np.pi * east / PERIOD_M)
    want_g = 0.5 + 0.4 * np.sin(2 * np.pi * north / PERIOD_M)
    assert near.mean() > 0.5
    assert np.abs(img[..., 0][near] - want_r).max() < 0.01
    assert np.abs(img[..., 1][near] - want_g).max() < 0.01


@pytest.mark.parametrize("height_m", [1.5, 60.0])
def test_skyline_foot_sinks_below_the_horizon_with_height(height_m):
    """An opaque red band k rows tall at D = 300 m: a pixel is red iff its ray's elevation lies
    between the band's foot, −atan(h / D), and k panorama rows above it (± 1.5 rows)."""
    intr = CameraIntrinsics()
    W, H, K = intr.width, intr.height, intr.K
    k = 40
    pano = np.zeros((k + SKYLINE_ROWS_BELOW + 2, SKYLINE_COLUMNS, 4), np.float32)
    top = pano.shape[0] - 1 - SKYLINE_ROWS_BELOW
    pano[top - k + 1: top + 1] = (1.0, 0.0, 0.0, 1.0)
    green = np.array([0.1, 0.7, 0.1], np.float32)
    scene = _plain(np.broadcast_to(green, (GROUND_TILE_PX, GROUND_TILE_PX, 3)).copy(), pano, 300.0)
    R = gimbal_rotation(1.0, math.radians(-8.0 if height_m > 10 else 0.0), 0.0)
    img = scene.compose(K, R, height_m)
    el = np.arcsin(_rays(K, R, W, H)[2])
    foot = -math.atan2(height_m, 300.0)
    red = np.linalg.norm(img - np.array([1.0, 0.0, 0.0]), axis=2) < 0.1
    margin = 1.5 * SKYLINE_RES_RAD
    inside = (el > foot + margin) & (el < foot + (k - 1) * SKYLINE_RES_RAD - margin)
    outside = (el < foot - margin) | (el > foot + k * SKYLINE_RES_RAD + margin)
    assert inside.any() and red[inside].all()
    assert not red[outside].any()


def test_tiles_are_seamless_across_their_wrap():
    """Noise tiles repeat: the step across the seam is no larger than steps inside the tile."""
    rng = np.random.default_rng(3)
    tile = value_noise(rng, 256, 256, (64, 16, 4), wrap=True)
    inner = np.abs(np.diff(tile, axis=1)).max()
    seam = np.abs(tile[:, 0] - tile[:, -1]).max()
    assert seam <= 1.05 * inner
    inner_v = np.abs(np.diff(tile, axis=0)).max()
    assert np.abs(tile[0] - tile[-1]).max() <= 1.05 * inner_v
    with pytest.raises(ValueError, match="does not divide"):
        value_noise(rng, 100, 100, (64,), wrap=True)


def test_same_seed_same_scene_and_every_draw_composes():
    intr = CameraIntrinsics()
    a = Scenery.draw(np.random.default_rng([4, 2]), intr.width, intr.height)
    b = Scenery.draw(np.random.default_rng([4, 2]), intr.width, intr.height)
    R = gimbal_rotation(0.3, math.radians(5.0), 0.0)
    assert np.array_equal(a.compose(intr.K, R, 2.0), b.compose(intr.K, R, 2.0))
    for s in range(20):  # every sky, landscape and skyline option composes to a valid image
        img = Scenery.draw(np.random.default_rng(s), 320, 256).compose(
            np.array([[226.5, 0, 159.5], [0, 226.5, 127.5], [0, 0, 1]]), R, 1.5 + 3 * s)
        assert img.shape == (256, 320, 3) and img.dtype == np.float32
        assert np.isfinite(img).all() and img.min() >= 0 and img.max() <= 1
