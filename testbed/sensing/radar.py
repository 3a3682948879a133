"""CSM (circular-scanning millimetre-wave) radar noise model with PyBullet occlusion.

The radar sits at the observer's centre and reports, once per scan, unlabelled detections in the
observer's local level frame (ENU axes at the observer, the frame of every relative measurement):

    r = |p|,   θ = atan2(p_y, p_x),   φ = asin(p_z / r),   v_r = (v_t − v_o)·p / r

with p = target − observer (m), v the ENU velocities (m/s). A target inside the field of view
(min ≤ r ≤ max, φ_min ≤ φ ≤ φ_max, all azimuths) and in line of sight is detected with
probability Pd(r); a detection adds independent Gaussian noise (σ_r, σ_θ, σ_φ, σ_v) to the four
quantities (θ is wrapped to (−π, π]; measurements are not clipped to the FOV). Each scan also
holds N ~ Poisson(λ) clutter false alarms drawn uniformly in the FOV *volume* (r with density ∝ r²
on [r_min, r_max], θ uniform, sin φ uniform on [sin φ_min, sin φ_max]) with a radial velocity
uniform in ±v_clutter. Detections are shuffled, so their order reveals nothing; the true sender
is kept in the separate ``truth`` field for evaluation only.

Detection probability (assumption: a logistic fall-off standing in for a Swerling-case curve,
which needs the unpublished RCS and SNR figures)::

    Pd(r) = pd_max / (1 + exp((r − r50) / w))

Occlusion: a ray from the observer to the target's centre (``pybullet.rayTestBatch``); when the
first body hit is neither the target nor the observer, the target is occluded. A hit on the
observer's own body is skipped by re-casting from just beyond the hit.

Mounting (assumptions): the radar sits at the vehicle's centre of mass (its real offset on top
of the M300, ≈ 0.2 m, is neglected) and its elevation FOV is taken in the local level frame, as
if stabilised; a body-fixed radar's FOV would tilt with the airframe (a few degrees at the
paper's speeds).

The CSM radar of the paper's M300 has no public specification: every figure below is an
assumption, typical of 24/77 GHz FMCW obstacle-avoidance radars, and says so.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import pybullet as pb

from testbed.errors import ConfigError


class RadarConfigError(ConfigError):
    """A radar setting is out of range or a target record is malformed."""


class RadarInputError(RadarConfigError):
    """A scan's input is malformed: time not finite, observer or target position/velocity not a
    finite (3,) ENU vector. (A subclass of :class:`RadarConfigError`, which code that already
    catches malformed target records relies on.)"""


def _finite_vector(value: object, what: str) -> np.ndarray:
    """``value`` as a finite (3,) float array, else :class:`RadarInputError` naming ``what``."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        v = None  # not numeric: reported below
    if v is None or v.shape != (3,) or not np.isfinite(v).all():
        raise RadarInputError(f"radar scan: {what} must be 3 finite numbers, got {value!r}")
    return v


@dataclasses.dataclass(frozen=True)
class RadarConfig:
    """CSM radar parameters (degrees in the config, radians inside; all assumptions)."""

    min_range_m: float = 1.0  # near blind zone (assumption)
    max_range_m: float = 30.0  # assumption: a short-range CSM radar reaching ≈ 30 m
    elevation_min_deg: float = -15.0  # limited elevation FOV (assumption: ±15°)
    elevation_max_deg: float = 15.0
    update_hz: float = 10.0  # ≈ 10 Hz scan rate (assumption)
    sigma_range_m: float = 0.10  # assumption (FMCW range resolution of a few dm)
    sigma_azimuth_deg: float = 1.0  # assumption
    sigma_elevation_deg: float = 2.0  # assumption: coarser in elevation
    sigma_radial_velocity_m_s: float = 0.10  # assumption
    pd_max: float = 0.95  # Pd at short range (assumption)
    pd_r50_m: float = 25.0  # range where Pd = pd_max / 2 (assumption)
    pd_width_m: float = 2.5  # logistic width (assumption)
    clutter_rate_per_scan: float = 0.5  # Poisson mean false alarms per scan (assumption)
    clutter_max_radial_speed_m_s: float = 20.0  # clutter v_r ~ U(±this) (assumption)

    def __post_init__(self) -> None:
        def bad(msg: str) -> RadarConfigError:
            return RadarConfigError(f"radar.{msg}")

        if not 0 <= self.min_range_m < self.max_range_m:
            raise bad(
                f"min_range_m/max_range_m: need 0 <= min < max, got "
                f"{self.min_range_m}, {self.max_range_m}"
            )
        if not -90 <= self.elevation_min_deg < self.elevation_max_deg <= 90:
            raise bad(
                f"elevation_min_deg/elevation_max_deg: need -90 <= min < max <= 90, got "
                f"{self.elevation_min_deg}, {self.elevation_max_deg}"
            )
        if not self.update_hz > 0:
            raise bad(f"update_hz must be > 0, got {self.update_hz}")
        for name in (
            "sigma_range_m",
            "sigma_azimuth_deg",
            "sigma_elevation_deg",
            "sigma_radial_velocity_m_s",
            "clutter_rate_per_scan",
            "clutter_max_radial_speed_m_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise bad(f"{name} must be finite and >= 0, got {v}")
        if not 0 <= self.pd_max <= 1:
            raise bad(f"pd_max must be in [0, 1], got {self.pd_max}")
        if not self.pd_width_m > 0:
            raise bad(f"pd_width_m must be > 0, got {self.pd_width_m}")

    @property
    def elevation_limits_rad(self) -> tuple[float, float]:
        return math.radians(self.elevation_min_deg), math.radians(self.elevation_max_deg)

    @property
    def sigmas(self) -> np.ndarray:
        """(4,) σ of (r m, θ rad, φ rad, v_r m/s)."""
        return np.array(
            [
                self.sigma_range_m,
                math.radians(self.sigma_azimuth_deg),
                math.radians(self.sigma_elevation_deg),
                self.sigma_radial_velocity_m_s,
            ]
        )

    def detection_probability(self, r: np.ndarray | float) -> np.ndarray:
        """Pd at range(s) ``r`` (m) inside the FOV (same shape); the FOV test is separate."""
        r = np.asarray(r, dtype=float)
        return self.pd_max / (1.0 + np.exp((r - self.pd_r50_m) / self.pd_width_m))


@dataclasses.dataclass(frozen=True)
class RadarTarget:
    """Ground truth of one object the radar may see: ENU ``position`` (3,) m, ``velocity``
    (3,) m/s, its PyBullet ``body_id`` (None if it has no body, e.g. in tests)."""

    name: str
    position: np.ndarray
    velocity: np.ndarray
    body_id: int | None = None


@dataclasses.dataclass(frozen=True)
class RadarDetection:
    """One radar detection in the observer's local level frame. ``truth`` is the name of the
    vehicle that caused it, None for clutter — for evaluation only, never for the pipeline."""

    t: float
    observer: str
    range_m: float
    azimuth_rad: float
    elevation_rad: float
    radial_velocity_m_s: float
    truth: str | None


def spherical(rel_pos: np.ndarray, rel_vel: np.ndarray) -> np.ndarray:
    """Relative ENU positions (N, 3) m and velocities (N, 3) m/s → (N, 4) of
    (r m, θ = atan2(y, x) rad, φ = asin(z / r) rad, v_r m/s). r must be > 0."""
    p = np.asarray(rel_pos, dtype=float).reshape(-1, 3)
    v = np.asarray(rel_vel, dtype=float).reshape(-1, 3)
    r = np.linalg.norm(p, axis=1)
    theta = np.arctan2(p[:, 1], p[:, 0])
    phi = np.arcsin(np.clip(p[:, 2] / r, -1.0, 1.0))
    vr = np.einsum("ij,ij->i", v, p) / r
    return np.column_stack([r, theta, phi, vr])


def first_hits(
    client: int,
    origins: np.ndarray,
    ends: np.ndarray,
    skip_bodies: Sequence[int] = (),
    max_recasts: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """Cast rays (N, 3) → (N, 3) in ENU (m) with ``rayTestBatch``; return, per ray, the first
    body hit that is not in ``skip_bodies`` (−1 for none) and its distance from the origin (m,
    ``inf`` for none). Hits on skipped bodies are passed by re-casting from 1 mm beyond them."""
    o = np.asarray(origins, dtype=float).reshape(-1, 3)
    e = np.asarray(ends, dtype=float).reshape(-1, 3)
    n = o.shape[0]
    body = np.full(n, -1, dtype=int)
    dist = np.full(n, np.inf)
    if n == 0:
        return body, dist
    total = np.linalg.norm(e - o, axis=1)
    u = (e - o) / np.maximum(total, 1e-12)[:, None]
    start = np.zeros(n)  # distance along the ray where the current cast starts
    todo = np.arange(n)
    skip = set(int(b) for b in skip_bodies)
    for _ in range(max_recasts + 1):
        if todo.size == 0:
            break
        froms = o[todo] + u[todo] * start[todo, None]
        hits = pb.rayTestBatch(froms.tolist(), e[todo].tolist(), physicsClientId=client)
        again = []
        for k, i in enumerate(todo):
            obj, frac = int(hits[k][0]), float(hits[k][2])
            if obj < 0:
                continue
            d = start[i] + frac * (total[i] - start[i])
            if obj in skip:
                start[i] = min(d + 1e-3, total[i])
                again.append(i)
            else:
                body[i], dist[i] = obj, d
        todo = np.array(again, dtype=int)
    return body, dist


class CsmRadar:
    """A CSM radar on vehicle ``observer``; :meth:`scan` makes one scan's detections."""

    def __init__(self, config: RadarConfig, observer: str, rng: np.random.Generator):
        self.config = config
        self.observer = observer
        self.rng = rng
        self._next_scan = 0.0

    def due(self, t: float) -> bool:
        """Whether a scan is due at time ``t`` (s); scans run at multiples of 1/update_hz."""
        return t + 1e-9 >= self._next_scan

    def scan(
        self,
        t: float,
        position: np.ndarray,
        velocity: np.ndarray,
        targets: Sequence[RadarTarget],
        client: int | None = None,
        observer_body: int | None = None,
    ) -> list[RadarDetection]:
        """One scan at time ``t`` (s) from observer ENU ``position`` (3,) m / ``velocity`` (3,)
        m/s. With a PyBullet ``client`` the targets are ray-tested for occlusion (the observer's
        own ``observer_body`` never occludes); without one every target in the FOV is visible.
        Returns the detections in random order.

        Raises :class:`RadarInputError` (before any draw or schedule change) when ``t`` is not
        finite or the observer's or a target's position/velocity is not a finite (3,) vector: a
        NaN would otherwise fail every FOV test and silently give no detection."""
        cfg, rng = self.config, self.rng
        if not math.isfinite(float(t)):
            raise RadarInputError(f"radar scan: time t must be finite, got {t}")
        pos = _finite_vector(position, "observer position")
        vel = _finite_vector(velocity, "observer velocity")
        tp = np.array([_finite_vector(tg.position, f"target {tg.name!r} position")
                       for tg in targets]).reshape(-1, 3)
        tv = np.array([_finite_vector(tg.velocity, f"target {tg.name!r} velocity")
                       for tg in targets]).reshape(-1, 3)
        self._next_scan = (math.floor(t * cfg.update_hz + 1e-9) + 1) / cfg.update_hz
        dets: list[RadarDetection] = []
        if targets:
            rel = tp - pos
            ok = np.linalg.norm(rel, axis=1) > 0
            meas = np.zeros((len(targets), 4))
            meas[ok] = spherical(rel[ok], tv[ok] - vel)
            el_lo, el_hi = cfg.elevation_limits_rad
            in_fov = (
                ok
                & (meas[:, 0] >= cfg.min_range_m)
                & (meas[:, 0] <= cfg.max_range_m)
                & (meas[:, 2] >= el_lo)
                & (meas[:, 2] <= el_hi)
            )
            if client is not None and in_fov.any():
                idx = np.flatnonzero(in_fov)
                skip = [] if observer_body is None else [observer_body]
                hit, _ = first_hits(client, np.repeat(pos[None], idx.size, 0), tp[idx], skip)
                for k, i in enumerate(idx):
                    if hit[k] >= 0 and hit[k] != targets[i].body_id:
                        in_fov[i] = False
            u = rng.random(len(targets))
            detected = in_fov & (u < cfg.detection_probability(meas[:, 0]))
            noise = rng.standard_normal((len(targets), 4)) * cfg.sigmas
            for i in np.flatnonzero(detected):
                m = meas[i] + noise[i]
                dets.append(
                    RadarDetection(
                        t,
                        self.observer,
                        float(m[0]),
                        _wrap(m[1]),
                        float(m[2]),
                        float(m[3]),
                        targets[i].name,
                    )
                )
        dets.extend(self._clutter(t))
        order = rng.permutation(len(dets))
        return [dets[i] for i in order]

    def _clutter(self, t: float) -> list[RadarDetection]:
        cfg, rng = self.config, self.rng
        n = int(rng.poisson(cfg.clutter_rate_per_scan))
        if n == 0:
            return []
        u = rng.random((n, 4))
        r0, r1 = cfg.min_range_m, cfg.max_range_m
        r = np.cbrt(r0**3 + u[:, 0] * (r1**3 - r0**3))
        theta = -math.pi + 2 * math.pi * u[:, 1]
        s0, s1 = (math.sin(a) for a in cfg.elevation_limits_rad)
        phi = np.arcsin(s0 + u[:, 2] * (s1 - s0))
        vr = cfg.clutter_max_radial_speed_m_s * (2 * u[:, 3] - 1)
        return [
            RadarDetection(
                t, self.observer, float(r[k]), float(theta[k]), float(phi[k]), float(vr[k]), None
            )
            for k in range(n)
        ]


def _wrap(a: float) -> float:
    """Angle (rad) wrapped to (−π, π]."""
    w = math.remainder(float(a), 2 * math.pi)
    return math.pi if w == -math.pi else w
