"""Procedural outdoor scenery seen by a pinhole camera: sky, clouds, skyline and textured ground.

Everything is laid out in the world, not in the image, so what the camera sees follows from its
attitude and height alone:

- **Ground**: a flat plane ``height_m`` below the camera, textured by a tile (fields with crop
  rows, roads, buildings with shadows, water, forest and rock patches, multi-scale grain) that
  repeats every ``GROUND_TILE_M``. A pixel's ray hits it at range t = h / (−d_z); the texel level
  of a mip pyramid is picked from the pixel's footprint on the ground (t / (f |d_z|)), so the
  texture neither aliases far away nor blurs near.
- **Clouds**: a second textured plane ``CLOUD_BASE_M`` above the camera (broken cumulus to a
  full overcast deck), sampled the same way, so clouds foreshorten toward the horizon.
- **Skyline**: two panoramas in (azimuth, elevation) — hills a few kilometres away and a
  nearer tree line / village edge (deciduous, conifer and bare trees with branches, buildings,
  pylons) at ``skyline_m``. A panorama's foot sits at elevation −atan(h / D): from a high camera
  the tree line sinks below the horizon onto the ground, as it does.
- **Aerial perspective**: every surface blends toward the horizon sky colour with
  1 − exp(−t / visibility).
- **Sky**: a gradient from the horizon colour to the zenith colour, and a sun with a glare halo
  (strong for a low sun).

:meth:`Scenery.draw` makes every random choice (the costly part); :meth:`Scenery.compose`
renders it for a camera (cheap), so a sequence of frames of one scene draws once.
Frames are in the OpenCV camera convention (x right, y down, z forward); world ENU.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math

import cv2
import numpy as np

GROUND_TILE_PX = 512
GROUND_TEXEL_M = 0.5
GROUND_TILE_M = GROUND_TILE_PX * GROUND_TEXEL_M
DETAIL_TILE_PX = 256  # fine grain (grass, gravel) multiplied into the ground texture
DETAIL_TEXEL_M = 0.04
CLOUD_TILE_PX = 256
CLOUD_BASE_M = 1500.0
CLOUD_TEXEL_M = 24.0
SKYLINE_COLUMNS = 4096
SKYLINE_RES_RAD = 2 * math.pi / SKYLINE_COLUMNS  # 0.088°: about the H20 wide camera's pixel
SKYLINE_ROWS_BELOW = 4  # panorama rows below the foot (its objects' bases blend into the ground)


def value_noise(rng: np.random.Generator, h: int, w: int, scales: tuple[int, ...],
                wrap: bool = False) -> np.ndarray:
    """Multi-scale value noise in about [0, 1], (h, w) float32. ``wrap``: periodic in both
    axes (a tile), which needs every scale to divide ``h`` and ``w``."""
    out = np.zeros((h, w), np.float32)
    total = 0.0
    for i, s in enumerate(scales):
        if wrap:
            sh = s if h > 1 else 1  # a single row wraps along its length only
            if h % sh or w % s:
                raise ValueError(f"value_noise: scale {s} does not divide the tile {h}x{w}")
            g = rng.random((h // sh, w // s)).astype(np.float32)
            g = np.pad(g, ((2, 2) if h > 1 else (0, 0), (2, 2)), mode="wrap")
            up = cv2.resize(g, (g.shape[1] * s, g.shape[0] * sh), interpolation=cv2.INTER_CUBIC)
            r0 = 2 * sh if h > 1 else 0
            up = up[r0: r0 + h, 2 * s: 2 * s + w]
        else:
            g = rng.random((max(2, h // s), max(2, w // s))).astype(np.float32)
            up = cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
        out += up * (0.6**i)
        total += 0.6**i
    return np.clip(out / total, 0, 1)


@functools.lru_cache(maxsize=8)
def _unit_rays(key: bytes, width: int, height: int) -> np.ndarray:
    """Unit rays K⁻¹[u, v, 1] of every pixel of a ``width`` × ``height`` frame, (3, H·W)."""
    K = np.frombuffer(key, dtype=float).reshape(3, 3)
    uu, vv = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    rays = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)])
    rays = rays.reshape(3, -1)
    return (rays / np.linalg.norm(rays, axis=0)).astype(np.float32)


def _remap_points(src: np.ndarray, mx: np.ndarray, my: np.ndarray, border: int,
                  value: tuple = (0, 0, 0, 0)) -> np.ndarray:
    """``src`` sampled bilinearly at the points (mx, my) (n,): (n, channels) float32. OpenCV
    maps are images under 32 767 px a side, so the points travel as rows of 1024."""
    n = mx.size
    rows = -(-n // 1024)
    pad = rows * 1024 - n
    mx = np.pad(mx.astype(np.float32), (0, pad)).reshape(rows, 1024)
    my = np.pad(my.astype(np.float32), (0, pad)).reshape(rows, 1024)
    out = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=border, borderValue=value)
    ch = src.shape[2] if src.ndim == 3 else 1
    return out.reshape(-1, ch)[:n]


def _pyramid(tile: np.ndarray, levels: int) -> list[np.ndarray]:
    """Mip levels by 2×2 box averaging (a tile stays seamless)."""
    out = [tile]
    for _ in range(levels - 1):
        n = out[-1].shape[0] // 2
        out.append(cv2.resize(out[-1], (n, n), interpolation=cv2.INTER_AREA))
    return out


def _sample_plane(pyr: list[np.ndarray], d: np.ndarray, dist: float, texel_m: float,
                  focal_px: float, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Colours of a textured horizontal plane ``dist`` m along ±z for unit rays ``d`` (3, n)
    whose z component points toward it; also the range t to the plane (n,).

    The mip level is the footprint t / (f |d_z|) in texels (the long axis of the pixel's
    ellipse on the plane), so far texels average instead of aliasing."""
    dz = np.abs(d[2])
    t = dist / np.maximum(dz, 1e-6)
    gx = (offset[0] + t * d[0]) / texel_m
    gy = (offset[1] + t * d[1]) / texel_m
    foot = t / (focal_px * np.maximum(dz, 1e-3) * texel_m)
    level = np.clip(np.floor(np.log2(np.maximum(foot, 1.0))), 0, len(pyr) - 1).astype(np.int8)
    ch = pyr[0].shape[2] if pyr[0].ndim == 3 else 1
    out = np.empty((d.shape[1], ch), np.float32)
    for lv in np.unique(level):
        sel = np.nonzero(level == lv)[0]
        tex = pyr[int(lv)]
        n = tex.shape[0]
        s = n / pyr[0].shape[0]
        out[sel] = _remap_points(tex, np.mod(gx[sel] * s, n), np.mod(gy[sel] * s, n),
                                 cv2.BORDER_WRAP)
    return out, t


def _sample_panorama(pano: np.ndarray, az: np.ndarray, el: np.ndarray,
                     foot_el: float) -> np.ndarray:
    """Premultiplied RGBA of a skyline panorama (rows up from its foot at ``foot_el`` rad)."""
    w = pano.shape[1]
    mx = np.mod(az, 2 * math.pi) * (w / (2 * math.pi))
    my = (pano.shape[0] - 1 - SKYLINE_ROWS_BELOW) - (el - foot_el) / SKYLINE_RES_RAD
    return _remap_points(pano, mx, my, cv2.BORDER_CONSTANT)


# -- drawing the parts --------------------------------------------------------------------------
_GROUNDS = {  # base colour of the land (linear-ish RGB in [0, 1]) by landscape
    "grass": (0.24, 0.36, 0.16), "spring": (0.30, 0.42, 0.18), "dry": (0.50, 0.42, 0.26),
    "plough": (0.36, 0.28, 0.20), "rock": (0.46, 0.45, 0.43), "forest": (0.15, 0.24, 0.12),
    "snow": (0.82, 0.84, 0.88), "urban": (0.42, 0.41, 0.40),
}
_CROPS = ((0.30, 0.45, 0.15), (0.55, 0.50, 0.25), (0.62, 0.55, 0.30), (0.35, 0.27, 0.18),
          (0.22, 0.35, 0.13), (0.45, 0.40, 0.18), (0.70, 0.62, 0.40))


def _window(n: int, pts: np.ndarray) -> tuple[slice, slice]:
    """The tile rows/columns a shape with vertices ``pts`` (k, 2) can touch."""
    x0, y0 = np.clip(np.floor(pts.min(0)) - 2, 0, n).astype(int)
    x1, y1 = np.clip(np.ceil(pts.max(0)) + 3, 0, n).astype(int)
    return slice(y0, y1), slice(x0, x1)


def _fill(tile: np.ndarray, pts: np.ndarray, colour) -> None:
    """Fill the convex shape ``pts`` (k, 2) in ``tile`` with ``colour`` (a (3,) colour or a
    function of the window's (ys, xs) giving an (h, w, 3) texture)."""
    win = _window(tile.shape[0], pts)
    sub = tile[win]
    if sub.size == 0:
        return
    mask = np.zeros(sub.shape[:2], np.uint8)
    off = np.array([win[1].start, win[0].start])
    cv2.fillConvexPoly(mask, cv2.convexHull((pts - off).astype(np.int32)), 1)
    m = mask.astype(bool)
    if callable(colour):
        sub[m] = colour(win)[m]
    else:
        sub[m] = colour


def _ground_tile(rng: np.random.Generator, kind: str) -> np.ndarray:
    n = GROUND_TILE_PX
    base = np.asarray(_GROUNDS[kind], np.float32) * np.float32(rng.uniform(0.8, 1.15))
    grain = value_noise(rng, n, n, (128, 32, 8, 2), wrap=True)[..., None]
    tile = base * (0.55 + 0.9 * grain)
    for _ in range(int(rng.integers(3, 10)) if kind not in ("forest", "snow") else 1):
        c = rng.uniform(0, n, 2)  # a field: a convex shape with crop rows
        pts = c + rng.uniform(-1, 1, (5, 2)) * rng.uniform(30, 150)
        col = np.asarray(_CROPS[rng.integers(len(_CROPS))], np.float32) * rng.uniform(0.8, 1.2)
        ang, period = rng.uniform(0, math.pi), rng.uniform(2.0, 7.0)  # rows 1-3.5 m apart
        k = np.float32(2 * math.pi / period)
        ca, sa = np.float32(math.cos(ang)), np.float32(math.sin(ang))

        def field(win, col=col, k=k, ca=ca, sa=sa):
            yy = np.arange(win[0].start, win[0].stop, dtype=np.float32)[:, None]
            xx = np.arange(win[1].start, win[1].stop, dtype=np.float32)[None, :]
            rows = 0.85 + 0.15 * np.sin((xx * ca + yy * sa) * k)
            return col * rows[..., None] * (0.8 + 0.4 * grain[win])

        _fill(tile, pts, field)
    crowns = value_noise(rng, n, n, (8, 2), wrap=True)[..., None]
    for _ in range(int(rng.integers(0, 4))):  # forest / scrub: bumpy dark crowns
        c, r = rng.uniform(0, n, 2), rng.uniform(15, 100, 2)
        ang = np.linspace(0, 2 * math.pi, 12, endpoint=False)
        pts = c + np.stack([r[0] * np.cos(ang), r[1] * np.sin(ang)], 1)
        green = np.asarray(_GROUNDS["forest"], np.float32) * rng.uniform(0.7, 1.3)
        _fill(tile, pts, lambda win, g=green: g * (0.5 + 1.0 * crowns[win]))
    if rng.random() < 0.3:  # rock / rubble
        c, r = rng.uniform(0, n, 2), rng.uniform(15, 80)
        ang = np.linspace(0, 2 * math.pi, 10, endpoint=False)
        pts = c + r * np.stack([np.cos(ang), np.sin(ang)], 1) * rng.uniform(0.6, 1.0, (10, 1))
        rock = np.asarray(_GROUNDS["rock"], np.float32)
        _fill(tile, pts, lambda win: rock * (0.4 + 1.2 * crowns[win] * grain[win] * 2))
    if rng.random() < 0.25:  # water: dark, smooth
        c, r = rng.uniform(0, n, 2), rng.uniform(10, 80, 2)
        ang = np.linspace(0, 2 * math.pi, 12, endpoint=False)
        pts = c + np.stack([r[0] * np.cos(ang), r[1] * np.sin(ang)], 1)
        _fill(tile, pts, np.array([0.16, 0.22, 0.28], np.float32) * rng.uniform(0.7, 1.3))
    for _ in range(int(rng.integers(0, 4))):  # roads and tracks
        pts = rng.uniform(-0.2 * n, 1.2 * n, (int(rng.integers(2, 5)), 2)).astype(np.int32)
        col = rng.uniform(0.35, 0.7) * np.array([1.0, 0.97, 0.92])
        cv2.polylines(tile, [pts], False, col.tolist(), int(rng.integers(2, 8)), cv2.LINE_AA)
    shadow = (base * 0.35).tolist()
    for _ in range(int(rng.integers(0, 20 if kind == "urban" else 6))):  # buildings, shadows
        c = rng.uniform(0, n, 2)
        w, h = rng.uniform(6, 30, 2)
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(w), float(h)),
                             float(rng.uniform(0, 90))))
        cv2.fillConvexPoly(tile, (box + rng.uniform(2, 5, 2)).astype(np.int32), shadow,
                           cv2.LINE_AA)
        roof = np.array([[0.55, 0.25, 0.2], [0.35, 0.35, 0.38], [0.7, 0.7, 0.7],
                         [0.25, 0.25, 0.3]])[rng.integers(4)] * rng.uniform(0.8, 1.2)
        cv2.fillConvexPoly(tile, box.astype(np.int32), roof.tolist(), cv2.LINE_AA)
    return np.clip(tile, 0, 1).astype(np.float32)


def _cloud_tile(rng: np.random.Generator, cover: float, overcast: bool,
                grey: float) -> np.ndarray:
    """Premultiplied RGBA of the cloud deck: cover in [0, 1]; overcast = a full, textured deck."""
    n = CLOUD_TILE_PX
    shape = value_noise(rng, n, n, (64, 32, 8, 4), wrap=True)
    if overcast:
        alpha = np.clip(0.85 + 0.6 * (shape - 0.5), 0, 1)
        shade = grey * (0.75 + 0.5 * value_noise(rng, n, n, (32, 8, 2), wrap=True))
    else:
        alpha = np.clip((shape - (1 - cover) * 0.75 - 0.15) * rng.uniform(3, 7), 0, 1)
        body = value_noise(rng, n, n, (16, 4), wrap=True)
        shade = np.clip(0.75 + 0.35 * body - 0.25 * alpha, 0, 1) * rng.uniform(0.85, 1.05)
    col = np.clip(shade, 0, 1)[..., None] * np.array([0.98, 0.99, 1.0], np.float32)
    return np.concatenate([col * alpha[..., None], alpha[..., None]], axis=2).astype(np.float32)


def _tree(img: np.ndarray, rng: np.random.Generator, x: float, base: float, h: float,
          kind: str, col: tuple) -> None:
    """One tree drawn into a premultiplied RGBA panorama (x, base: foot px; h: height px)."""
    c4 = (*col, 1.0)
    trunk_w = max(1, round(h * 0.04))
    if kind == "conifer":
        k = int(rng.integers(6, 12))
        ys = np.linspace(base - 0.15 * h, base - h, k)
        half = np.linspace(0.22, 0.02, k) * h * rng.uniform(0.8, 1.2)
        pts = [(x - hw * rng.uniform(0.7, 1.1), y) for y, hw in zip(ys, half, strict=True)]
        pts += [(x + hw * rng.uniform(0.7, 1.1), y) for y, hw in zip(ys[::-1], half[::-1],
                                                                     strict=True)]
        cv2.line(img, (int(x), int(base)), (int(x), int(base - 0.2 * h)), c4, trunk_w)
        cv2.fillPoly(img, [np.array(pts, np.int32)], c4, cv2.LINE_AA)
        return
    top = base - h * rng.uniform(0.45, 0.7)
    cv2.line(img, (int(x), int(base)), (int(x), int(top)), c4, trunk_w, cv2.LINE_AA)
    if kind == "leafy":
        for _ in range(int(rng.integers(4, 9))):
            cx = x + rng.normal(0, 0.18 * h)
            cy = top - rng.uniform(0, 0.4 * h)
            r = max(1, int(rng.uniform(0.12, 0.25) * h))
            k = rng.uniform(0.75, 1.25)
            cv2.circle(img, (int(cx), int(cy)), r, (*(min(1.0, k * c) for c in col), 1.0), -1,
                       cv2.LINE_AA)
        return
    # bare: recursive branches, thinning (a winter deciduous tree)
    stack = [(x, top, -math.pi / 2, 0.3 * h, trunk_w, 0)]
    max_depth = 5 if h > 40 else 4
    while stack:
        bx, by, ang, length, width, depth = stack.pop()
        ex, ey = bx + length * math.cos(ang), by + length * math.sin(ang)
        cv2.line(img, (int(bx), int(by)), (int(ex), int(ey)), c4, max(1, width), cv2.LINE_AA)
        if depth < max_depth and length > 1.5:
            for side in (-1, 1):  # a fork, the branches leaning back toward the vertical
                a = ang + side * rng.uniform(0.25, 0.7)
                a += 0.3 * (-math.pi / 2 - a)
                stack.append((ex, ey, a, length * rng.uniform(0.6, 0.8), width - 1, depth + 1))


def _skyline(rng: np.random.Generator, dist_m: float, haze: np.ndarray,
             visibility_m: float, landscape: str) -> np.ndarray:
    """Premultiplied RGBA panorama of the skyline objects at ``dist_m`` (trees, buildings,
    pylons), hazed by aerial perspective toward the colour ``haze``."""
    w = SKYLINE_COLUMNS
    px_per_m = 1.0 / (dist_m * SKYLINE_RES_RAD)
    rows = int(min(400, 30.0 * px_per_m)) + SKYLINE_ROWS_BELOW + 2
    img = np.zeros((rows, w + 64, 4), np.float32)  # 64 px margin wraps around at the end
    base = rows - 1 - SKYLINE_ROWS_BELOW
    kinds = {"forest": ("leafy", "conifer"), "snow": ("conifer", "bare"),
             "dry": ("leafy", "bare")}.get(landscape, ("leafy", "bare", "conifer"))
    for _ in range(int(rng.integers(1, 5))):  # stretches of tree line
        start, span = rng.uniform(0, w), rng.uniform(0.05, 0.6) * w
        kind = kinds[rng.integers(len(kinds))]
        col = (np.array([0.10, 0.16, 0.08]) if kind != "bare" else np.array([0.20, 0.17, 0.15]))
        col = col * rng.uniform(0.6, 1.4)
        mean_h = rng.uniform(8, 25) * px_per_m
        x = start
        while x < start + span:
            h = max(2.0, mean_h * rng.uniform(0.6, 1.3))
            _tree(img, rng, x % w, base + rng.uniform(0, 2), h, kind, tuple(col.tolist()))
            x += max(1.0, h * rng.uniform(0.2, 0.7))
        x0, x1 = int(start % w), int(start % w + span)  # undergrowth along the foot
        y0 = int(base - 0.15 * mean_h)
        fill = np.concatenate([0.8 * col, [1.0]]).astype(np.float32)
        img[y0:, x0:x1] = fill
        if x1 > w:
            img[y0:, : x1 - w] = fill
    for _ in range(int(rng.integers(0, 6 if landscape == "urban" else 3))):  # buildings
        x, bw = rng.uniform(0, w), rng.uniform(8, 40) * px_per_m
        bh = rng.uniform(4, 15) * px_per_m
        wall = rng.choice([[0.75, 0.72, 0.68], [0.55, 0.2, 0.15], [0.85, 0.85, 0.82],
                           [0.4, 0.4, 0.42]])
        roof = np.array([0.3, 0.2, 0.18]) * rng.uniform(0.6, 1.5)
        cv2.rectangle(img, (int(x), int(base - bh)), (int(x + bw), base + 1),
                      (*wall, 1.0), -1)
        tri = np.array([[x, base - bh], [x + bw, base - bh], [x + bw / 2, base - bh - 0.4 * bh]])
        cv2.fillConvexPoly(img, tri.astype(np.int32), (*roof.tolist(), 1.0), cv2.LINE_AA)
    if rng.random() < 0.3:  # a power line: pylons with cross arms and sagging wires
        x0, step = rng.uniform(0, w), rng.uniform(60, 200) * px_per_m
        ph = rng.uniform(20, 35) * px_per_m
        col = (0.25, 0.25, 0.27, 1.0)
        tops = []
        for k in range(int(rng.integers(3, 8))):
            x = x0 + k * step
            cv2.line(img, (int(x), base), (int(x), int(base - ph)), col, 1, cv2.LINE_AA)
            cv2.line(img, (int(x - 0.15 * ph), int(base - 0.85 * ph)),
                     (int(x + 0.15 * ph), int(base - 0.85 * ph)), col, 1, cv2.LINE_AA)
            tops.append((x, base - 0.85 * ph))
        for (xa, ya), (xb, yb) in itertools.pairwise(tops):
            xs = np.linspace(xa, xb, 16)
            ys = ya + (yb - ya) * (xs - xa) / (xb - xa) + 0.05 * ph * np.sin(
                np.pi * (xs - xa) / (xb - xa))
            cv2.polylines(img, [np.stack([xs, ys], 1).astype(np.int32)], False,
                          (0.2, 0.2, 0.2, 0.6), 1, cv2.LINE_AA)
    img[:, :64] = np.maximum(img[:, :64], img[:, w:])  # wrap the margin around
    img = img[:, :w]
    a = 1.0 - math.exp(-dist_m / visibility_m)  # aerial perspective
    img[..., :3] = img[..., :3] * (1 - a) + haze * a * img[..., 3:]
    return np.ascontiguousarray(img)


def _hills(rng: np.random.Generator, dist_m: float, ground: np.ndarray, haze: np.ndarray,
           visibility_m: float) -> np.ndarray:
    """Premultiplied RGBA panorama of a distant ridge (or an empty one for flat land)."""
    w = SKYLINE_COLUMNS
    px_per_m = 1.0 / (dist_m * SKYLINE_RES_RAD)
    height_px = rng.uniform(20, 250) * px_per_m
    rows = int(height_px) + SKYLINE_ROWS_BELOW + 2
    prof = value_noise(rng, 1, w, (512, 128, 32, 8), wrap=True)[0]
    top = (rows - 1 - SKYLINE_ROWS_BELOW) - prof * height_px
    yy = np.arange(rows, dtype=np.float32)[:, None]
    alpha = np.clip(yy - top[None, :] + 0.5, 0, 1)
    a = 1.0 - math.exp(-dist_m / visibility_m)
    col = (ground * 0.6) * (1 - a) + haze * a
    tex = 0.9 + 0.2 * value_noise(rng, rows, w, (16, 4))
    rgb = col[None, None, :] * tex[..., None] * alpha[..., None]
    return np.ascontiguousarray(np.concatenate([rgb, alpha[..., None]], 2).astype(np.float32))


# -- the scene -----------------------------------------------------------------------------------
@dataclasses.dataclass
class Scenery:
    """Every random choice of one outdoor scene (see the module docstring)."""

    width: int
    height: int
    zenith: np.ndarray  # (3,) sky colour overhead
    horizon: np.ndarray  # (3,) sky colour at the horizon; also the colour of haze
    sky_gamma: float
    sun: np.ndarray  # (3,) unit vector toward the sun (ENU)
    glare: float  # strength of the sun's halo
    visibility_m: float
    ground: list[np.ndarray]  # mip pyramid of the ground tile (RGB)
    detail: list[np.ndarray]  # mip pyramid of the fine grain (1 channel, mean 1)
    ground_offset: np.ndarray  # (2,) where the camera is over the tile, m
    clouds: list[np.ndarray] | None  # mip pyramid of the cloud deck (premultiplied RGBA)
    skyline: np.ndarray | None  # panorama of the tree line / village edge
    skyline_m: float
    hills: np.ndarray | None
    hills_m: float

    @classmethod
    def draw(cls, rng: np.random.Generator, width: int, height: int) -> Scenery:
        """Draw a scene for ``width`` × ``height`` frames."""
        sky = rng.choice(5, p=[0.35, 0.2, 0.15, 0.15, 0.15])
        # clear, broken cloud, overcast, hazy, low sun
        if sky in (0, 1):
            zen = np.array([0.20, 0.40, 0.80]) * rng.uniform(0.7, 1.15)
            hor = np.array([0.68, 0.78, 0.92]) * rng.uniform(0.85, 1.05)
        elif sky == 2:
            g = rng.uniform(0.5, 0.85)
            zen = np.full(3, g) * rng.uniform(0.95, 1.03, 3)
            hor = np.full(3, min(1.0, g + rng.uniform(0.0, 0.1)))
        elif sky == 3:
            zen = np.array([0.62, 0.72, 0.86]) * rng.uniform(0.9, 1.08)
            hor = np.array([0.9, 0.9, 0.9]) * rng.uniform(0.9, 1.05)
        else:
            zen = np.array([0.25, 0.35, 0.62]) * rng.uniform(0.7, 1.2)
            hor = np.array([0.98, 0.75, 0.5]) * rng.uniform(0.85, 1.05)
        sun_el = rng.uniform(0.02, 0.2) if sky == 4 else rng.uniform(0.15, 1.3)
        sun_az = rng.uniform(-math.pi, math.pi)
        sun = np.array([math.cos(sun_el) * math.cos(sun_az), math.cos(sun_el) * math.sin(sun_az),
                        math.sin(sun_el)])
        glare = {4: rng.uniform(0.4, 1.0), 2: 0.0}.get(int(sky), rng.uniform(0.05, 0.35))
        visibility = {3: rng.uniform(800, 2500), 2: rng.uniform(2000, 6000)}.get(
            int(sky), rng.uniform(4000, 15000))
        cover = {0: rng.uniform(0, 0.2), 1: rng.uniform(0.3, 0.8)}.get(int(sky),
                                                                       rng.uniform(0, 0.5))
        clouds = None
        if sky == 2 or cover > 0.08:
            clouds = _pyramid(_cloud_tile(rng, cover, sky == 2, float(np.mean(zen))), 5)
        landscape = str(rng.choice(list(_GROUNDS), p=[0.24, 0.14, 0.14, 0.12, 0.08, 0.12,
                                                      0.06, 0.10]))
        ground = _pyramid(_ground_tile(rng, landscape), 7)
        grain = value_noise(rng, DETAIL_TILE_PX, DETAIL_TILE_PX, (32, 8, 2, 1), wrap=True)
        detail = _pyramid((1.0 + rng.uniform(0.3, 0.8) * (grain - 0.5))[..., None], 8)
        hor32 = hor.astype(np.float32)
        skyline_m = float(rng.uniform(120, 900))
        skyline = (_skyline(rng, skyline_m, hor32, visibility, landscape)
                   if rng.random() < 0.8 else None)
        hills_m = float(rng.uniform(2500, 8000))
        hills = (_hills(rng, hills_m, ground[-1].reshape(-1, 3).mean(0), hor32, visibility)
                 if rng.random() < 0.6 else None)
        return cls(width, height, zen.astype(np.float32), hor32, float(rng.uniform(0.4, 0.9)),
                   sun, float(glare), float(visibility), ground, detail,
                   rng.uniform(0, GROUND_TILE_M, 2), clouds, skyline, skyline_m, hills, hills_m)

    def compose(self, K: np.ndarray, R_wc: np.ndarray, height_m: float = 2.0) -> np.ndarray:
        """The scene seen with intrinsics ``K`` and attitude ``R_wc`` (OpenCV camera → ENU)
        from ``height_m`` above the ground: (H, W, 3) float32 RGB in [0, 1].

        Sky, clouds, ground and hills are soft at the pixel scale, so they are rendered at half
        resolution and upscaled; the skyline (branches, pylons, roof edges) at full resolution
        where its band crosses the frame."""
        K = np.ascontiguousarray(K, dtype=float)
        R = np.asarray(R_wc, np.float32)
        h = max(float(height_m), 0.3)
        half = _half_res_K(K)
        w2, h2 = self.width // 2, self.height // 2
        img = self._base(half, R, h, w2, h2).reshape(h2, w2, 3)
        img = cv2.resize(img, (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        if self.skyline is not None:
            self._overlay(img.reshape(-1, 3), self.skyline, self.skyline_m, h,
                          R @ _unit_rays(K.tobytes(), self.width, self.height))
        return np.clip(img, 0, 1)

    def _base(self, K: np.ndarray, R: np.ndarray, h: float, width: int,
              height: int) -> np.ndarray:
        """Sky, sun, clouds, ground and the distant hills for unit rays of ``K``: (n, 3)."""
        f = float(K[0, 0])
        d = R @ _unit_rays(K.tobytes(), width, height)
        up = d[2]
        el = np.arcsin(np.clip(up, -1, 1))
        t_sky = np.clip(el / (0.5 * math.pi), 0, 1) ** np.float32(self.sky_gamma)
        img = self.horizon[None] * (1 - t_sky[:, None]) + self.zenith[None] * t_sky[:, None]
        cos_sun = self.sun.astype(np.float32) @ d
        if self.glare > 0:
            halo = self.glare * (np.exp((cos_sun - 1) * 60.0) + 0.3 * np.exp((cos_sun - 1) * 6.0))
            img += halo[:, None] * np.array([1.0, 0.95, 0.85], np.float32)
        sky_px = np.nonzero(up > -0.01)[0]
        if self.clouds is not None and sky_px.size:
            rays = d[:, sky_px]
            rays[2] = np.maximum(rays[2], 1e-4)
            rgba, t = _sample_plane(self.clouds, rays, CLOUD_BASE_M, CLOUD_TEXEL_M, f,
                                    self.ground_offset)
            fade = np.exp(-t / (4.0 * self.visibility_m))[:, None]  # far clouds fade to haze
            a = rgba[:, 3:] * fade
            lit = 1.0 + 0.4 * self.glare * np.exp((cos_sun[sky_px] - 1) * 20.0)[:, None]
            img[sky_px] = img[sky_px] * (1 - a) + rgba[:, :3] * fade * lit
        gnd = np.nonzero(up < 0.004)[0]
        if gnd.size:
            rays = d[:, gnd]
            rays[2] = np.minimum(rays[2], -1e-5)
            col, t = _sample_plane(self.ground, rays, h, GROUND_TEXEL_M, f, self.ground_offset)
            col *= _sample_plane(self.detail, rays, h, DETAIL_TEXEL_M, f, self.ground_offset)[0]
            a = (1.0 - np.exp(-t / self.visibility_m))[:, None]
            col = col * (1 - a) + self.horizon[None] * a
            edge = np.clip(-up[gnd] * f + 0.5, 0, 1)[:, None]  # anti-aliased horizon
            img[gnd] = col * edge + img[gnd] * (1 - edge)
        if self.hills is not None:
            self._overlay(img, self.hills, self.hills_m, h, d)
        return img

    @staticmethod
    def _overlay(img: np.ndarray, pano: np.ndarray, dist: float, h: float,
                 d: np.ndarray) -> None:
        """Composite a skyline panorama at ``dist`` m over ``img`` (n, 3) for unit rays ``d``."""
        foot = -math.atan2(h, dist)
        lo = foot - SKYLINE_ROWS_BELOW * SKYLINE_RES_RAD
        hi = foot + (pano.shape[0] - SKYLINE_ROWS_BELOW) * SKYLINE_RES_RAD
        sel = np.nonzero((d[2] > math.sin(lo)) & (d[2] < math.sin(hi)))[0]
        if sel.size:
            el = np.arcsin(np.clip(d[2, sel], -1, 1))
            rgba = _sample_panorama(pano, np.arctan2(d[1, sel], d[0, sel]), el, foot)
            img[sel] = img[sel] * (1 - rgba[:, 3:]) + rgba[:, :3]


def _half_res_K(K: np.ndarray) -> np.ndarray:
    """The intrinsics of the same camera at half resolution (OpenCV pixel centres:
    u_half = (u + 0.5) / 2 − 0.5)."""
    half = K.astype(float).copy()
    half[:2] *= 0.5
    half[:2, 2] = (K[:2, 2] + 0.5) / 2 - 0.5
    return half
