"""Typed records crossing into the pipeline: the observer, VD P-IDs, AD P-IDs (beacons).

Frames: the observer's state and every AD P-ID are in world ENU [m, m/s]; a VD P-ID is relative to
the observer, in its local level frame (ENU axes at the observer), as the sensors measure it.
A VD position is given either as a polar measurement (r, θ = atan2(y, x), φ = asin(z/r) with
their standard deviations; converted by :mod:`pipeline.mucm`) or as a Cartesian point with its
covariance. Categorical features (wing type, body colour) are labels from one vocabulary shared
by detector and beacon (e.g. ``"quad"``, ``"hex"``; ``"black"``) with the detector's confidence
in [0, 1]; ``None`` = not observed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from ._checks import as_float_array, check_covariance
from .errors import InputError


def _vec(name: str, v, n: int = 3) -> np.ndarray:
    a = as_float_array(name, v)
    if a.shape != (n,):
        raise InputError(f"{name}: expected shape ({n},), got {a.shape}")
    return a


def _conf(name: str, c: float) -> float:
    c = float(c)
    if not 0.0 <= c <= 1.0:
        raise InputError(f"{name}: confidence must be in [0, 1], got {c!r}")
    return c


def _gnss_split(obj, name: str) -> None:
    """Validate the optional GNSS error split ``bias_sigma``/``white_sigma`` (both or neither)."""
    b, w = obj.bias_sigma, obj.white_sigma
    if (b is None) != (w is None):
        raise InputError(f"{name}: give both bias_sigma and white_sigma or neither")
    if b is not None:
        for attr, v in (("bias_sigma", b), ("white_sigma", w)):
            a = _vec(f"{name}.{attr}", v)
            if (a < 0).any():
                raise InputError(f"{name}.{attr}: stds must be >= 0, got {a.tolist()}")
            object.__setattr__(obj, attr, a)


def _rows(name: str, v, k: int | None = None) -> np.ndarray:
    """``v`` as a float (k, 3) array of finite rows (a batch of :func:`_vec` checks)."""
    a = as_float_array(name, v)
    if a.ndim != 2 or a.shape[1] != 3 or (k is not None and a.shape[0] != k):
        want = "(k, 3)" if k is None else f"({k}, 3)"
        raise InputError(f"{name}: expected shape {want}, got {a.shape}")
    return a


def _copies(proto, per_record: dict[str, Sequence]) -> list:
    """Copies of the checked record ``proto`` with the fields of ``per_record`` (name: one
    value per copy, already checked as a batch) replaced; ``__post_init__`` does not run again
    (the shared fields were checked once, on ``proto``)."""
    names = list(per_record)
    out = []
    for values in zip(*per_record.values(), strict=True):
        r = object.__new__(type(proto))
        d = r.__dict__
        d.update(proto.__dict__)
        d.update(zip(names, values, strict=True))
        out.append(r)
    return out


@dataclasses.dataclass(frozen=True)
class ObserverState:
    """The UAV running DPI-Mapping: time ``t`` [s], ``position``, ``velocity`` (3,) in world ENU
    [m, m/s], ``heading`` [rad] = yaw of its forward axis, counter-clockwise from east.

    ``position_cov`` (3, 3) [m²]: the error covariance of ``position`` (its own GNSS fix; default
    zeros = known exactly). ``bias_sigma``, ``white_sigma`` (3,) [m] (optional, both or neither):
    how that error splits per axis into a slowly varying (Gauss–Markov) bias and white noise;
    without them the mapper splits ``position_cov`` by its config (``MapperConfig.gnss_*``)."""

    t: float
    position: np.ndarray
    velocity: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    heading: float = 0.0
    position_cov: np.ndarray | None = None
    bias_sigma: np.ndarray | None = None
    white_sigma: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "position", _vec("observer.position", self.position))
        object.__setattr__(self, "velocity", _vec("observer.velocity", self.velocity))
        if not np.isfinite([self.t, self.heading]).all():
            raise InputError("observer: t and heading must be finite")
        cov = np.zeros((3, 3)) if self.position_cov is None else self.position_cov
        object.__setattr__(self, "position_cov",
                           check_covariance("observer.position_cov", cov, 3))
        _gnss_split(self, "observer")

    @classmethod
    def many(cls, t: float, positions, velocities, headings: Sequence[float],
             position_cov=None, bias_sigma=None, white_sigma=None) -> list[ObserverState]:
        """``[ObserverState(t, p, v, h, position_cov, bias_sigma, white_sigma) for p, v, h in
        zip(positions, velocities, headings)]`` (positions and velocities (k, 3)): the same
        records and the same checks, the shared fields checked once for the batch."""
        positions = _rows("observer.position", positions)
        velocities = _rows("observer.velocity", velocities, len(positions))
        headings = [float(h) for h in headings]
        if len(headings) != len(positions):
            raise InputError(f"observers: {len(positions)} positions but {len(headings)} "
                             "headings")
        if not np.isfinite(headings).all():
            raise InputError("observer: t and heading must be finite")
        proto = cls(t, np.zeros(3), np.zeros(3), 0.0, position_cov, bias_sigma, white_sigma)
        return _copies(proto, {"position": list(positions), "velocity": list(velocities),
                               "heading": headings})


@dataclasses.dataclass(frozen=True)
class PolarMeasurement:
    """Range ``r`` [m], azimuth ``theta`` and elevation ``phi`` [rad] with error stds.

    ``range_bias_sigma`` (optional, dimensionless): the range error has a part that is
    *correlated in time* for one target — a scale ``e^k`` on the true range, ``k`` a slowly
    varying log scale of this std (a camera's range from the box size: the shape factor of one
    attitude and view, the focal-length calibration error); ``sigma_r`` is then only the
    white part. The DPI mapper registers ``k`` per VD source against RSSI ranges
    (:mod:`pipeline.range_scale`); without registration it is folded back into the range
    variance (:attr:`total_sigma_r`: ``r²·range_bias_sigma²`` added to ``sigma_r²``).

    ``angle_bias_sigma`` (optional, (σ_θ, σ_φ) [rad]): the same for the bearing — azimuth and
    elevation errors with a part correlated in time (a camera's mounting and attitude
    calibration, constant over a flight); ``sigma_theta``/``sigma_phi`` are then only the white
    parts, and :attr:`total_sigma_theta`/:attr:`total_sigma_phi` fold the two together.

    ``range_bias_tau`` (optional) [s]: the correlation time the sensor measured for the
    ``range_bias_sigma`` part, for a filter that carries it as a first-order Gauss–Markov state
    (:class:`pipeline.kalman.CorrelatedRangeError`; ``math.inf``: constant over a track; None:
    the filter's own assumption).

    ``range_fast_sigma`` (optional, dimensionless) with ``range_fast_tau`` [s]: a part of the
    white ``sigma_r`` that is in fact correlated over a few frames (a log scale of this std and
    time constant); a filter may keep it in its white R, an error analysis carries it
    (:attr:`white_sigma_r`)."""

    r: float
    theta: float
    phi: float
    sigma_r: float
    sigma_theta: float
    sigma_phi: float
    range_bias_sigma: float | None = None
    angle_bias_sigma: tuple[float, float] | None = None
    range_bias_tau: float | None = None
    range_fast_sigma: float | None = None
    range_fast_tau: float | None = None

    def __post_init__(self):
        v = np.array([self.r, self.theta, self.phi, self.sigma_r, self.sigma_theta,
                      self.sigma_phi], float)
        if not np.isfinite(v).all():
            raise InputError(f"polar measurement: not finite: {v.tolist()}")
        if self.r < 0 or min(self.sigma_r, self.sigma_theta, self.sigma_phi) < 0:
            raise InputError(f"polar measurement: r and sigmas must be >= 0: {v.tolist()}")
        b = self.range_bias_sigma
        if b is not None and not (np.isfinite(b) and b >= 0):
            raise InputError(f"polar measurement: range_bias_sigma must be a finite std >= 0 "
                             f"or None, got {b!r}")
        tau = self.range_bias_tau
        if tau is not None and not (isinstance(tau, (int, float)) and tau > 0
                                    and not np.isnan(tau)):
            raise InputError(f"polar measurement: range_bias_tau must be a time > 0 [s] (inf: "
                             f"constant) or None, got {tau!r}")
        fs, ft = self.range_fast_sigma, self.range_fast_tau
        if fs is not None and not (np.isfinite(fs) and fs >= 0 and fs * self.r <= self.sigma_r
                                   * (1 + 1e-12) and ft is not None and np.isfinite(ft)
                                   and ft > 0):
            raise InputError(f"polar measurement: range_fast_sigma must be a finite std >= 0 "
                             f"whose part r·σ fits in sigma_r, with range_fast_tau a finite "
                             f"time > 0 [s]; got {fs!r}, {ft!r}")
        a = self.angle_bias_sigma
        if a is not None and not (np.shape(a) == (2,) and np.isfinite(a).all()
                                  and min(a) >= 0):
            raise InputError(f"polar measurement: angle_bias_sigma must be two finite stds "
                             f">= 0 (azimuth, elevation) [rad] or None, got {a!r}")

    @classmethod
    def many(cls, r, theta, phi, sigma_r, sigma_theta, sigma_phi) -> list[PolarMeasurement]:
        """``[PolarMeasurement(*row) for row in zip(r, theta, phi, sigma_r, sigma_theta,
        sigma_phi)]`` (each (k,), no correlated parts): the same records (float fields) and
        the same checks, made once for the batch."""
        v = np.array([r, theta, phi, sigma_r, sigma_theta, sigma_phi], float)
        if v.ndim != 2:
            raise InputError(f"polar measurements: expected six (k,) arrays, got {v.shape}")
        for row in v.T[~(np.isfinite(v).all(axis=0)
                         & (v[0] >= 0) & (v[3:] >= 0).all(axis=0))][:1]:
            cls(*row.tolist())  # the first bad one raises as its own record would
        if not v.shape[1]:
            return []
        proto = cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        return _copies(proto, dict(zip(("r", "theta", "phi", "sigma_r", "sigma_theta",
                                        "sigma_phi"), v.tolist(), strict=True)))

    @property
    def total_sigma_r(self) -> float:
        """σ of the range with the correlated part folded in [m]."""
        b = self.range_bias_sigma
        if not b:  # hypot(σ, 0) = |σ| exactly, without a numpy call per measurement
            return abs(float(self.sigma_r))
        return float(np.hypot(self.sigma_r, self.r * b))

    def white_sigma_r(self, bias_removed: bool, fast_removed: bool) -> float:
        """σ of the range [m] without the parts a filter carries as states: the correlated
        part removed or folded in (``bias_removed``), the fast part removed (``fast_removed``,
        when declared) or left in."""
        s = self.sigma_r if bias_removed else self.total_sigma_r
        f = self.range_fast_sigma
        if not fast_removed or not f:
            return s
        return float(np.sqrt(max(s * s - (self.r * f) ** 2, 0.0)))

    @property
    def total_sigma_theta(self) -> float:
        """σ of the azimuth with its correlated part folded in [rad]."""
        a = self.angle_bias_sigma
        return self.sigma_theta if a is None else float(np.hypot(self.sigma_theta, a[0]))

    @property
    def total_sigma_phi(self) -> float:
        """σ of the elevation with its correlated part folded in [rad]."""
        a = self.angle_bias_sigma
        return self.sigma_phi if a is None else float(np.hypot(self.sigma_phi, a[1]))


@dataclasses.dataclass(frozen=True)
class VDPID:
    """A neighbour seen in the visual domain (camera box or radar detection) at time ``t`` [s].

    Exactly one of ``polar`` or (``position`` (3,) [m] relative, ``position_cov`` (3, 3) [m²]).
    ``velocity`` (3,) [m/s] relative with ``velocity_cov`` if the sensor measures it.
    ``source``: sensor name (``"camera"``, ``"radar"``). ``extra``: inputs of registered features.
    """

    t: float
    polar: PolarMeasurement | None = None
    position: np.ndarray | None = None
    position_cov: np.ndarray | None = None
    velocity: np.ndarray | None = None
    velocity_cov: np.ndarray | None = None
    wing_type: str | None = None
    wing_confidence: float = 1.0
    colour: str | None = None
    colour_confidence: float = 1.0
    source: str = "camera"
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if not np.isfinite(self.t):
            raise InputError("VD P-ID: t must be finite")
        if (self.polar is None) == (self.position is None):
            raise InputError("VD P-ID: give exactly one of polar or position")
        if self.position is not None:
            object.__setattr__(self, "position", _vec("VD position", self.position))
            if self.position_cov is None:
                raise InputError("VD P-ID: position needs position_cov")
            object.__setattr__(self, "position_cov",
                               check_covariance("VD position_cov", self.position_cov, 3))
        if self.velocity is not None:
            object.__setattr__(self, "velocity", _vec("VD velocity", self.velocity))
            cov = np.eye(3) if self.velocity_cov is None else self.velocity_cov
            object.__setattr__(self, "velocity_cov", check_covariance("VD velocity_cov", cov, 3))
        _conf("wing_confidence", self.wing_confidence)
        _conf("colour_confidence", self.colour_confidence)

    @classmethod
    def many(cls, t: float, polars: Sequence[PolarMeasurement],
             wing_types: Sequence[str | None], colours: Sequence[str | None],
             sources: Sequence[str], wing_confidence: float = 1.0,
             colour_confidence: float = 1.0) -> list[VDPID]:
        """``[VDPID(t, polar=p, wing_type=w, wing_confidence=wing_confidence, colour=c,
        colour_confidence=colour_confidence, source=s) for p, w, c, s in zip(...)]``: the same
        records and the same checks, the shared fields checked once for the batch. Each
        record has its own ``extra`` dict."""
        polars = list(polars)
        if any(p is None for p in polars):
            raise InputError("VD P-ID: give exactly one of polar or position")
        if not polars:
            return []
        proto = cls(t, polar=polars[0], wing_confidence=wing_confidence,
                    colour_confidence=colour_confidence)
        return _copies(proto, {"polar": polars, "wing_type": wing_types, "colour": colours,
                               "source": sources, "extra": [{} for _ in polars]})


@dataclasses.dataclass(frozen=True)
class ADPID:
    """A beacon: the neighbour's D-ID (e.g. its IP address) and its self-reported P-ID.

    ``t`` [s] the time of the fix; ``position`` (3,) world ENU [m] from GNSS with
    ``position_cov`` (3, 3) [m²]; ``velocity`` (3,) world ENU [m/s] (speed and course) with
    ``velocity_cov``; ``airframe`` (wing type label), ``colour``; ``rssi_range`` [m] and its
    std if the receiver estimated a range from RSSI (carried, not used by the default features).
    ``bias_sigma``, ``white_sigma`` (3,) [m] (optional, both or neither): the sender's GNSS
    error per axis split into its Gauss–Markov bias and white noise (``position_cov`` is then
    their sum, the stationary covariance); without them the mapper splits ``position_cov`` by
    its config (``MapperConfig.gnss_*``).
    """

    d_id: str
    t: float
    position: np.ndarray
    position_cov: np.ndarray
    velocity: np.ndarray | None = None
    velocity_cov: np.ndarray | None = None
    airframe: str | None = None
    colour: str | None = None
    rssi_range: float | None = None
    rssi_range_sigma: float | None = None
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)
    bias_sigma: np.ndarray | None = None
    white_sigma: np.ndarray | None = None

    def __post_init__(self):
        if not np.isfinite(self.t):
            raise InputError(f"beacon {self.d_id!r}: t must be finite")
        _gnss_split(self, f"beacon {self.d_id!r}")
        object.__setattr__(self, "position", _vec("beacon position", self.position))
        object.__setattr__(self, "position_cov",
                           check_covariance("beacon position_cov", self.position_cov, 3))
        if self.velocity is not None:
            object.__setattr__(self, "velocity", _vec("beacon velocity", self.velocity))
            cov = np.eye(3) * 0.25 if self.velocity_cov is None else self.velocity_cov
            object.__setattr__(self, "velocity_cov",
                               check_covariance("beacon velocity_cov", cov, 3))

    @classmethod
    def many(cls, d_ids: Sequence[str], ts: Sequence[float], positions, position_cov,
             velocities, velocity_cov, airframes: Sequence[str | None],
             colours: Sequence[str | None]) -> list[ADPID]:
        """``[ADPID(d, t, p, position_cov, v, velocity_cov, a, c) for ...]`` with one
        ``position_cov`` and one ``velocity_cov`` (3, 3) shared by all (positions and
        velocities (k, 3)): the same records and the same checks, the covariances checked once
        for the batch. Each record has its own ``extra`` dict."""
        k = len(d_ids)
        ts = [float(t) for t in ts]
        if len(ts) != k or len(airframes) != k or len(colours) != k:
            raise InputError(f"beacons: {k} D-IDs but {len(ts)} times, {len(airframes)} "
                             f"airframes, {len(colours)} colours")
        bad = [q for q, t in enumerate(ts) if not np.isfinite(t)]
        if bad:
            raise InputError(f"beacon {d_ids[bad[0]]!r}: t must be finite")
        positions = _rows("beacon position", positions, k)
        velocities = _rows("beacon velocity", velocities, k)
        if not k:
            return []
        proto = cls("", 0.0, np.zeros(3), position_cov, np.zeros(3), velocity_cov)
        return _copies(proto, {"d_id": d_ids, "t": ts, "position": list(positions),
                               "velocity": list(velocities), "airframe": airframes,
                               "colour": colours, "extra": [{} for _ in range(k)]})
