"""Recorded flights imported from CSV, interpolated into smooth trajectories.

File format (one file per vehicle; UTF-8 text, comma-separated, first line a header):

- ``t`` — time in seconds, strictly increasing (any origin; the trajectory starts at the first row),
  at least ``MIN_TIME_STEP_S`` = 1 µs apart and spanning at most ``MAX_DURATION_S`` = 10⁹ s.
- either ``x, y, z`` — world ENU position in metres,
  or ``lat, lon, alt`` — WGS84 latitude and longitude in degrees and height above the WGS84
  ellipsoid in metres, converted to ENU through :class:`testbed.io.geodesy.GeodeticOrigin`
  (pymap3d).
- optional ``yaw`` — heading in degrees, counter-clockwise from east (ENU convention, *not* a
  compass bearing); unwrapped before interpolation.
- ``x, y, z, alt`` within ±``MAX_ABS_COORDINATE_M`` = 10⁸ m, ``yaw`` within ±10⁶ degrees.

Other columns are ignored. Blank lines are skipped. At least :data:`MIN_ROWS` data rows.
Rows in error messages are line numbers of the file (the header is row 1).

Interpolation (``smoothing``): ``None`` — scipy ``CubicSpline`` (not-a-knot ends) through every
sample of each axis, which passes through the recorded points with continuous velocity and
acceleration. ``λ`` (a number ≥ 0) — a cubic smoothing spline
(``scipy.interpolate.make_smoothing_spline``, penalty λ on ∫f''²) instead, for noisy logs (GNSS):
it no longer passes through the points. ``"auto"`` — the smoothing spline with λ chosen per axis by
generalised cross-validation (GCV). Before the first and after the last sample the trajectory holds
the end point at rest.

Trajectory shaping: measurement noise and time quantisation make an exact spline through raw samples
ask for accelerations no airframe can fly. :func:`check_limits` compares a trajectory's peak
speed, acceleration, jerk and tilt with what an airframe can do (:class:`FlightLimits`).
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np
from scipy.interpolate import BSpline, CubicSpline, make_smoothing_spline

from testbed.errors import ConfigError, TrajectoryFileError
from testbed.io.geodesy import GeodeticOrigin
from testbed.sim.setpoints import Setpoint

AUTO = "auto"  # smoothing: λ by generalised cross-validation
Smoothing = float | str | None  # None (exact), a λ ≥ 0, or AUTO

MIN_ROWS = 4  # fewest samples for a genuinely cubic not-a-knot spline
MIN_ROWS_SMOOTHING = 5  # scipy's make_smoothing_spline needs five
# Sanity ranges that keep the splines far from float64 overflow (beyond them scipy raises or the
# trajectory returns inf). None limits a real flight log: 1 µs between samples, 31.7 years in all,
# 100 000 km, 2 777 turns.
MIN_TIME_STEP_S = 1e-6
MAX_DURATION_S = 1e9
MAX_ABS_COORDINATE_M = 1e8
MAX_ABS_YAW_DEG = 1e6
ENU_COLUMNS = ("x", "y", "z")
GEODETIC_COLUMNS = ("lat", "lon", "alt")


class SmoothingError(ConfigError):
    """A ``smoothing`` value that is neither None, ``"auto"`` nor a number ≥ 0."""


def smoothing_mode(smoothing: Smoothing) -> str:
    """``"none"``, ``"auto"`` or ``"lambda"`` for a ``smoothing`` value (raises if invalid)."""
    if smoothing is None:
        return "none"
    if isinstance(smoothing, str):
        if smoothing == AUTO:
            return "auto"
        raise SmoothingError(f"smoothing: {smoothing!r} is not 'auto', 'none' or a number")
    if not (math.isfinite(float(smoothing)) and float(smoothing) >= 0.0):
        raise SmoothingError(f"smoothing: λ must be a finite number >= 0, got {smoothing}")
    return "lambda"


def _spline(tr: np.ndarray, values: np.ndarray, smoothing: Smoothing):
    """The interpolant of ``values`` (N,) or (N, k) over ``tr`` for ``smoothing``."""
    mode = smoothing_mode(smoothing)
    if mode == "none":
        return CubicSpline(tr, values, axis=0)
    return make_smoothing_spline(tr, values, lam=None if mode == "auto" else float(smoothing),
                                 axis=0)


def _axis_smoothing_spline(tr: np.ndarray, values: np.ndarray, lambdas) -> BSpline:
    """One smoothing spline of ``values`` (N, k) over ``tr`` with its own λ per column. The
    splines share their knots (the sample times), so their coefficients stack into one."""
    parts = [make_smoothing_spline(tr, values[:, k], lam=float(lam))
             for k, lam in enumerate(lambdas)]
    return BSpline(parts[0].t, np.stack([s.c for s in parts], axis=1), parts[0].k, axis=0)


def smoothing_lambda(spline, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The penalty λ (one per column of ``y``) of a smoothing spline fitted to ``(x, y)``.

    At the optimum of Σ(yᵢ − f(xᵢ))² + λ∫f''², the third derivative of ``f`` jumps at every
    interior xᵢ by the residual over λ, so λ = Σr² / Σ r·jump. This recovers the λ that GCV chose
    (scipy does not return it).
    """
    y = np.asarray(y, float).reshape(len(x), -1)
    r = (y - np.asarray(spline(x)).reshape(len(x), -1))[1:-1]
    d3 = spline.derivative(3)
    xi = x[1:-1]
    eps = 1e-9 * max(1.0, float(np.max(np.abs(x))))
    jump = (np.asarray(d3(xi + eps)) - np.asarray(d3(xi - eps))).reshape(len(xi), -1)
    den = np.sum(r * jump, axis=0)
    safe = np.where(den != 0, den, 1.0)
    # an axis the spline fits exactly (a constant, a noiseless log) leaves only round-off: λ ≥ 0
    return np.maximum(np.where(den != 0, np.sum(r * r, axis=0) / safe, 0.0), 0.0)


class RecordedTrajectory:
    """A smooth trajectory through samples ``times`` (N,) s and ``positions`` (N, 3) ENU m.

    ``yaws`` (N,) rad or None (then ``default_yaw`` rad throughout); ``t0`` is the original time
    of the first sample (the trajectory's time 0); ``smoothing`` as in the module docstring
    (``lambdas``: the λ used per axis, None for the exact spline). ``axis_lambdas`` (3,): with
    ``smoothing="auto"``, the position's λ per axis instead of the GCV choice (the yaw keeps GCV).
    """

    def __init__(
        self,
        times: np.ndarray,
        positions: np.ndarray,
        yaws: np.ndarray | None = None,
        *,
        t0: float = 0.0,
        default_yaw: float = 0.0,
        smoothing: Smoothing = None,
        source: str = "<arrays>",
        axis_lambdas: tuple[float, float, float] | None = None,
    ):
        self.times = np.asarray(times, dtype=float)
        self.positions = np.asarray(positions, dtype=float)
        self.yaws = None if yaws is None else np.unwrap(np.asarray(yaws, dtype=float))
        self.t0 = float(t0)
        self.default_yaw = float(default_yaw)
        self.source = source
        self.smoothing = smoothing
        self.mode = smoothing_mode(smoothing)
        self.duration = float(self.times[-1] - self.times[0])
        tr = self.times - self.times[0]
        self._tr = tr
        if axis_lambdas is not None and self.mode != "auto":
            raise SmoothingError("axis_lambdas: only with smoothing='auto'")
        self._pos = (_spline(tr, self.positions, smoothing) if axis_lambdas is None else
                     _axis_smoothing_spline(tr, self.positions, axis_lambdas))
        self._yaw = None if self.yaws is None else _spline(tr, self.yaws, smoothing)
        self.lambdas: tuple[float, ...] | None = None
        if axis_lambdas is not None:
            self.lambdas = tuple(float(v) for v in axis_lambdas)
        elif self.mode == "auto":
            self.lambdas = tuple(float(v) for v in smoothing_lambda(self._pos, tr, self.positions))
        elif self.mode == "lambda":
            self.lambdas = (float(smoothing),) * 3
        self._vel = self._pos.derivative(1)
        self._acc = self._pos.derivative(2)

    @property
    def sample_times(self) -> np.ndarray:
        """(N,) the samples' times on the trajectory's own clock (the first sample at 0)."""
        return self._tr

    @property
    def has_yaw(self) -> bool:
        """Whether the yaw comes from the recording (else it is ``default_yaw`` throughout)."""
        return self._yaw is not None

    def derivative_at(self, t: np.ndarray, n: int) -> np.ndarray:
        """(T, 3) the ``n``-th derivative of the position (0: the position) at times ``t`` (T,),
        inside the recording (no hold at the ends)."""
        return np.asarray(self._pos(np.asarray(t, float), n), float)

    def _yaw_at(self, t: float) -> float:
        if self._yaw is None:
            return self.default_yaw
        return float(np.angle(np.exp(1j * float(self._yaw(t)))))

    def sample(self, t: float) -> Setpoint:
        t = min(max(float(t), 0.0), self.duration)
        pos = np.asarray(self._pos(t), dtype=float)
        if t <= 0.0 or t >= self.duration:
            return Setpoint(pos, np.zeros(3), np.zeros(3), self._yaw_at(t))
        return Setpoint(pos, np.asarray(self._vel(t), float), np.asarray(self._acc(t), float),
                              self._yaw_at(t))


# -- trajectory shaping: what an airframe can fly -----------------------------------------------
@dataclasses.dataclass(frozen=True)
class FlightLimits:
    """What an airframe's controller can follow (SI units, angles in rad).

    ``accel``: g·tan(max_tilt), the horizontal acceleration at the tilt limit with the weight
    carried. ``jerk``: g·max_rate (roll/pitch), the thrust vector (≈ g per unit mass) turning at the
    rate limit. ``jerk_window``: the attitude loop's time constant 1/att_p, the longest span the
    jerk is averaged over; :func:`check_limits` averages over the log's sample spacing where that
    is shorter, because the controller's jerk feed-forward sees every change of the setpoint
    acceleration between samples. Speeds: the controller's ``max_speed_xy`` / ``max_speed_z``.
    """

    accel: float
    jerk: float
    tilt: float
    speed_xy: float
    speed_z: float
    jerk_window: float
    gravity: float

    @classmethod
    def of(cls, airframe, gravity: float = 9.80665) -> FlightLimits:
        """The limits of an :class:`~testbed.sim.airframe.Airframe` (its ``[control]`` table)."""
        g = airframe.gains
        return cls(accel=gravity * math.tan(g.max_tilt), jerk=gravity * min(g.max_rate[:2]),
                   tilt=g.max_tilt, speed_xy=g.max_speed_xy, speed_z=g.max_speed_z,
                   jerk_window=1.0 / min(g.att_p[:2]), gravity=gravity)


@dataclasses.dataclass(frozen=True)
class LimitCheck:
    """Peak values of a trajectory beside an airframe's :class:`FlightLimits`."""

    peak_accel: float
    peak_jerk: float
    peak_tilt: float
    peak_speed_xy: float
    peak_speed_z: float
    limits: FlightLimits

    @property
    def exceeded(self) -> list[str]:
        """Names of the limits the trajectory exceeds (empty: the airframe can fly it)."""
        lim = self.limits
        pairs = (("accel", self.peak_accel, lim.accel), ("jerk", self.peak_jerk, lim.jerk),
                 ("tilt", self.peak_tilt, lim.tilt),
                 ("speed_xy", self.peak_speed_xy, lim.speed_xy),
                 ("speed_z", self.peak_speed_z, lim.speed_z))
        return [name for name, peak, limit in pairs if peak > limit]

    @property
    def ok(self) -> bool:
        return not self.exceeded

    def as_dict(self) -> dict:
        """The peaks and limits in report units (m/s, m/s², m/s³, degrees)."""
        lim = self.limits
        return {"peak_accel_m_s2": self.peak_accel, "accel_limit_m_s2": lim.accel,
                "peak_jerk_m_s3": self.peak_jerk, "jerk_limit_m_s3": lim.jerk,
                "peak_tilt_deg": math.degrees(self.peak_tilt),
                "tilt_limit_deg": math.degrees(lim.tilt),
                "peak_speed_xy_m_s": self.peak_speed_xy, "speed_xy_limit_m_s": lim.speed_xy,
                "peak_speed_z_m_s": self.peak_speed_z, "speed_z_limit_m_s": lim.speed_z,
                "limits_ok": self.ok, "limits_exceeded": self.exceeded}


def check_limits(traj: RecordedTrajectory, limits: FlightLimits, rate_hz: float = 240.0,
                 window: tuple[float, float] | None = None) -> LimitCheck:
    """Peak speed, acceleration, windowed jerk and tilt of ``traj`` sampled at ``rate_hz`` over
    ``window`` (start, end) s of its own clock (default: all of it), against ``limits``."""
    t_start, t_end = window if window is not None else (0.0, traj.duration)
    t_end = min(t_end, traj.duration)
    t = np.arange(t_start, t_end, 1.0 / rate_hz)
    if t.size == 0:
        t = np.array([t_start])
    vel = traj.derivative_at(t, 1)
    acc = traj.derivative_at(t, 2)
    spacing = float(np.median(np.diff(traj.sample_times))) if traj.sample_times.size > 1 else 0.0
    half = 0.5 * (min(limits.jerk_window, spacing) if spacing > 0 else limits.jerk_window)
    tj = np.clip(t, t_start + half, max(t_start + half, t_end - half))
    jerk = (traj.derivative_at(tj + half, 2) - traj.derivative_at(tj - half, 2)) / (2 * half)
    tilt = np.arctan2(np.linalg.norm(acc[:, :2], axis=1), limits.gravity + acc[:, 2])
    return LimitCheck(peak_accel=float(np.max(np.linalg.norm(acc, axis=1))),
                      peak_jerk=float(np.max(np.linalg.norm(jerk, axis=1))),
                      peak_tilt=float(np.max(np.abs(tilt))),
                      peak_speed_xy=float(np.max(np.linalg.norm(vel[:, :2], axis=1))),
                      peak_speed_z=float(np.max(np.abs(vel[:, 2]))), limits=limits)


# -- raising λ until the airframe can fly the trajectory -----------------------------------------
MAX_LAMBDA_DOUBLINGS = 40  # λ × 2⁴⁰ at most: far past any useful smoothing of a real log
MIN_RAISED_LAMBDA = 1e-9  # where a raise starts from an exact fit (λ = 0)
SUSTAINED_WINDOW_S = 1.0  # a speed the samples hold over this long is the flight's, not noise
_AXES_OF_LIMIT = {"accel": (0, 1, 2), "jerk": (0, 1, 2), "tilt": (0, 1, 2),
                  "speed_xy": (0, 1), "speed_z": (2,)}


def shaping_error_p95(traj: RecordedTrajectory) -> float:
    """p95 (m) of the distance between the trajectory and its own samples."""
    d = np.linalg.norm(traj.derivative_at(traj.sample_times, 0) - traj.positions, axis=1)
    return float(np.percentile(d, 95))


def sustained_speeds(traj: RecordedTrajectory, window: float = SUSTAINED_WINDOW_S
                     ) -> tuple[float, float]:
    """The samples' largest mean horizontal and vertical speed (m/s) over any ``window`` s: what
    the recorded flight itself did, which no smoothing removes."""
    t, p = traj.sample_times, traj.positions
    j = np.searchsorted(t, t + window)
    ok = j < t.size
    if not ok.any():
        return 0.0, 0.0
    i, j = np.nonzero(ok)[0], j[ok]
    d = (p[j] - p[i]) / (t[j] - t[i])[:, None]
    return float(np.max(np.linalg.norm(d[:, :2], axis=1))), float(np.max(np.abs(d[:, 2])))


def fixable_limits(traj: RecordedTrajectory, check: LimitCheck) -> list[str]:
    """The exceeded limits that smoothing can remove: all but a speed the recording sustains."""
    vxy, vz = sustained_speeds(traj)
    held = {"speed_xy": vxy > check.limits.speed_xy, "speed_z": vz > check.limits.speed_z}
    return [name for name in check.exceeded if not held.get(name, False)]


def shape_to_limits(traj: RecordedTrajectory, limits: FlightLimits, max_shaping_error: float
                    ) -> tuple[RecordedTrajectory, LimitCheck]:
    """A GCV-smoothed ``traj`` with λ doubled, per axis involved, while it exceeds a limit that
    smoothing can remove (:func:`fixable_limits`) and its shaping error p95 stays within
    ``max_shaping_error`` m; with its limit check. Any other trajectory comes back unchanged."""
    check = check_limits(traj, limits)
    if traj.mode != "auto" or traj.lambdas is None:
        return traj, check
    lam = np.array(traj.lambdas, float)
    for _ in range(MAX_LAMBDA_DOUBLINGS):
        fixable = fixable_limits(traj, check)
        if not fixable:
            break
        axes = sorted({a for name in fixable for a in _AXES_OF_LIMIT[name]})
        lam[axes] = np.maximum(lam[axes] * 2.0, MIN_RAISED_LAMBDA)  # from 0 too
        candidate = RecordedTrajectory(
            traj.times, traj.positions, traj.yaws, t0=traj.t0, default_yaw=traj.default_yaw,
            smoothing=AUTO, source=traj.source, axis_lambdas=tuple(lam.tolist()))
        if shaping_error_p95(candidate) > max_shaping_error:
            break
        traj, check = candidate, check_limits(candidate, limits)
    return traj, check


def read_csv_rows(path: Path) -> list[tuple[int, list[str]]]:
    """The non-blank lines of a UTF-8 CSV file as (line number, stripped cells), header included."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TrajectoryFileError(path, None, None, "file not found") from None
    except UnicodeDecodeError:
        raise TrajectoryFileError(path, None, None, "not UTF-8 text") from None
    rows = []
    for lineno, cells in enumerate(csv.reader(text.splitlines()), start=1):
        if cells and any(c.strip() for c in cells):
            rows.append((lineno, [c.strip() for c in cells]))
    return rows


def load_csv_trajectory(
    path: str | Path,
    origin: GeodeticOrigin | None = None,
    *,
    default_yaw: float = 0.0,
    smoothing: Smoothing = None,
) -> RecordedTrajectory:
    """Read one vehicle's recorded flight (format in the module docstring) into a trajectory.

    ``origin``: geodetic origin of the world for ``lat, lon, alt`` files (default
    ``GeodeticOrigin()``). Raises :class:`~testbed.errors.TrajectoryFileError` naming file, row and
    column for every malformed input.
    """
    path = Path(path)
    coords, wanted, values, _ = read_csv_samples(path, smoothing)
    t = values[:, 0]
    xyz = values[:, 1:4]
    if coords == GEODETIC_COLUMNS:
        xyz = (origin or GeodeticOrigin()).to_enu(xyz)
    yaws = np.radians(values[:, 4]) if "yaw" in wanted else None
    return RecordedTrajectory(t, xyz, yaws, t0=float(t[0]), default_yaw=default_yaw,
                              smoothing=smoothing, source=str(path))


def read_csv_samples(
    path: Path, smoothing: float | None = None
) -> tuple[tuple[str, ...], list[str], np.ndarray, np.ndarray]:
    """The validated samples of one file in this module's format, before any conversion.

    Returns the coordinate set (:data:`ENU_COLUMNS` or :data:`GEODETIC_COLUMNS`), the columns
    read in order (``t``, the three coordinates, then ``yaw`` if present), their values (rows,
    columns) as written in the file, and each row's line number in the file. ``smoothing`` only
    sets the minimum row count.
    """
    rows = read_csv_rows(path)
    if not rows:
        raise TrajectoryFileError(path, None, None, "empty file (expected a header row)")
    header_row, header = rows[0]
    coords, wanted = _columns(path, header_row, header)
    data = rows[1:]
    _check_row_count(path, len(data), smoothing)
    lines = np.array([lineno for lineno, _ in data])
    return coords, wanted, _parse_values(path, header, wanted, data), lines


def _columns(path: Path, header_row: int, header: list[str]) -> tuple[tuple[str, ...], list[str]]:
    """Validate the header; returns the coordinate set used and the columns read, in order
    (``t``, the three coordinates, then ``yaw`` if present)."""
    seen: set[str] = set()
    for name in header:
        if name in seen:
            raise TrajectoryFileError(path, header_row, name, "column appears twice in the header")
        seen.add(name)
    if "t" not in seen:
        raise TrajectoryFileError(path, header_row, "t", "missing required column")
    has_enu = bool(seen & set(ENU_COLUMNS))
    has_geo = bool(seen & set(GEODETIC_COLUMNS))
    if has_enu and has_geo:
        raise TrajectoryFileError(path, header_row, None,
                                  "both x,y,z and lat,lon,alt columns given; use one set")
    if not has_enu and not has_geo:
        raise TrajectoryFileError(path, header_row, None,
                                  "no coordinates: need columns x,y,z or lat,lon,alt")
    coords = ENU_COLUMNS if has_enu else GEODETIC_COLUMNS
    for name in coords:
        if name not in seen:
            raise TrajectoryFileError(path, header_row, name, "missing required column")
    return coords, ["t", *coords] + (["yaw"] if "yaw" in seen else [])


def _check_row_count(path: Path, n_rows: int, smoothing: float | None) -> None:
    if n_rows < MIN_ROWS:
        raise TrajectoryFileError(path, None, None,
                                  f"needs at least {MIN_ROWS} data rows, has {n_rows}")
    if smoothing is not None and n_rows < MIN_ROWS_SMOOTHING:  # scipy would raise
        raise TrajectoryFileError(path, None, None, f"smoothing needs at least "
                                  f"{MIN_ROWS_SMOOTHING} data rows, has {n_rows}")


def _parse_values(path: Path, header: list[str], wanted: list[str],
                  data: list[tuple[int, list[str]]]) -> np.ndarray:
    """The ``wanted`` columns of every data row as floats (rows, columns), each cell checked
    (:func:`_parse_cell`) and the times checked to increase (:func:`_check_time`)."""
    index = {name: header.index(name) for name in wanted}
    values = np.empty((len(data), len(wanted)))
    for r, (lineno, cells) in enumerate(data):
        if len(cells) != len(header):
            raise TrajectoryFileError(path, lineno, None,
                                      f"expected {len(header)} cells, got {len(cells)}")
        for c, name in enumerate(wanted):
            values[r, c] = _parse_cell(path, lineno, name, cells[index[name]])
        _check_time(path, lineno, values, r)
    return values


def _parse_cell(path: Path, lineno: int, name: str, cell: str) -> float:
    """One cell of column ``name`` as a finite float within that column's range."""
    try:
        v = float(cell)
    except ValueError:
        problem = "empty cell" if cell == "" else f"not a number: {cell!r}"
        raise TrajectoryFileError(path, lineno, name, problem) from None
    if not math.isfinite(v):
        raise TrajectoryFileError(path, lineno, name, f"not finite: {cell!r}")
    if name == "lat" and not -90.0 <= v <= 90.0:
        raise TrajectoryFileError(path, lineno, name, f"latitude {v} outside [-90, 90]")
    if name == "lon" and not -180.0 <= v <= 180.0:
        raise TrajectoryFileError(path, lineno, name, f"longitude {v} outside [-180, 180]")
    if name in ("x", "y", "z", "alt") and not abs(v) <= MAX_ABS_COORDINATE_M:
        raise TrajectoryFileError(path, lineno, name,
                                  f"{v} m outside ±{MAX_ABS_COORDINATE_M} m")
    if name == "yaw" and not abs(v) <= MAX_ABS_YAW_DEG:
        raise TrajectoryFileError(path, lineno, name, f"{v}° outside ±{MAX_ABS_YAW_DEG}°")
    return v


def _check_time(path: Path, lineno: int, values: np.ndarray, r: int) -> None:
    """Row ``r``'s time (column 0 of ``values``) is after the previous row's by at least
    :data:`MIN_TIME_STEP_S` and within :data:`MAX_DURATION_S` of the first."""
    if r > 0 and values[r, 0] <= values[r - 1, 0]:
        raise TrajectoryFileError(
            path, lineno, "t",
            f"time {values[r, 0]} is not after the previous row's {values[r - 1, 0]}",
        )
    if r > 0 and values[r, 0] - values[r - 1, 0] < MIN_TIME_STEP_S:
        raise TrajectoryFileError(path, lineno, "t", f"time {values[r, 0]} is less than "
                                  f"{MIN_TIME_STEP_S} s after the previous row's")
    if values[r, 0] - values[0, 0] > MAX_DURATION_S:
        raise TrajectoryFileError(path, lineno, "t", f"time {values[r, 0]} is more than "
                                  f"{MAX_DURATION_S} s after the first row's")
