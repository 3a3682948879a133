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

Interpolation: scipy ``CubicSpline`` (not-a-knot ends) through every sample of each axis, which
passes through the recorded points with continuous velocity and acceleration. With
``smoothing=λ`` a cubic smoothing spline (``scipy.interpolate.make_smoothing_spline``, penalty λ
on ∫f''²) is fitted instead, for noisy logs (GNSS): it no longer passes through the points. Before
the first and after the last sample the trajectory holds the end point at rest.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline, make_smoothing_spline

from testbed.errors import TrajectoryFileError
from testbed.io.geodesy import GeodeticOrigin
from testbed.sim.setpoints import Setpoint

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


class RecordedTrajectory:
    """A smooth trajectory through samples ``times`` (N,) s and ``positions`` (N, 3) ENU m.

    ``yaws`` (N,) rad or None (then ``default_yaw`` rad throughout); ``t0`` is the original time
    of the first sample (the trajectory's time 0); ``smoothing`` as in the module docstring.
    """

    def __init__(
        self,
        times: np.ndarray,
        positions: np.ndarray,
        yaws: np.ndarray | None = None,
        *,
        t0: float = 0.0,
        default_yaw: float = 0.0,
        smoothing: float | None = None,
        source: str = "<arrays>",
    ):
        self.times = np.asarray(times, dtype=float)
        self.positions = np.asarray(positions, dtype=float)
        self.yaws = None if yaws is None else np.unwrap(np.asarray(yaws, dtype=float))
        self.t0 = float(t0)
        self.default_yaw = float(default_yaw)
        self.source = source
        self.duration = float(self.times[-1] - self.times[0])
        tr = self.times - self.times[0]
        self._tr = tr
        if smoothing is None:
            self._pos = CubicSpline(tr, self.positions, axis=0)
            self._yaw = None if self.yaws is None else CubicSpline(tr, self.yaws)
        else:
            self._pos = make_smoothing_spline(tr, self.positions, lam=smoothing, axis=0)
            self._yaw = (None if self.yaws is None
                         else make_smoothing_spline(tr, self.yaws, lam=smoothing))
        self._vel = self._pos.derivative(1)
        self._acc = self._pos.derivative(2)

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


def _read_rows(path: Path) -> list[tuple[int, list[str]]]:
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
    smoothing: float | None = None,
) -> RecordedTrajectory:
    """Read one vehicle's recorded flight (format in the module docstring) into a trajectory.

    ``origin``: geodetic origin of the world for ``lat, lon, alt`` files (default
    ``GeodeticOrigin()``). Raises :class:`~testbed.errors.TrajectoryFileError` naming file, row and
    column for every malformed input.
    """
    path = Path(path)
    rows = _read_rows(path)
    if not rows:
        raise TrajectoryFileError(path, None, None, "empty file (expected a header row)")
    header_row, header = rows[0]
    coords, wanted = _columns(path, header_row, header)
    data = rows[1:]
    _check_row_count(path, len(data), smoothing)
    values = _parse_values(path, header, wanted, data)
    t = values[:, 0]
    xyz = values[:, 1:4]
    if coords == GEODETIC_COLUMNS:
        xyz = (origin or GeodeticOrigin()).to_enu(xyz)
    yaws = np.radians(values[:, 4]) if "yaw" in wanted else None
    return RecordedTrajectory(t, xyz, yaws, t0=float(t[0]), default_yaw=default_yaw,
                              smoothing=smoothing, source=str(path))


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
