"""Recorded flight logs of several formats, placed in the world and put on one time base.

Formats (:data:`FORMATS`; :func:`detect_format` tells them apart by the header or magic bytes):

- ``testbed`` — this project's CSV (:mod:`testbed.sim.trajectories.recorded`): ``t`` s (any
  origin, no absolute clock), ``x, y, z`` ENU m or ``lat, lon, alt`` (height above the WGS84
  ellipsoid), optional ``yaw`` in degrees counter-clockwise from east.
- ``airdata`` — a DJI flight log exported by Airdata UAV: ``time(millisecond)`` since the log's
  start, ``datetime(utc)`` (whole seconds) for the absolute clock, ``latitude``/``longitude``,
  ``altitude_above_seaLevel(feet)`` (MSL), ``compass_heading(degrees)`` (clockwise from north),
  ``pitch(degrees)``/``roll(degrees)``. DJI's attitude is the yaw-pitch-roll (z-y'-x'') Euler
  sequence of the FRD body in NED axes (pitch > 0 nose up, roll > 0 right side down). Rows without
  a fix (latitude = longitude = 0) and repeated time stamps (the first kept) are dropped.
- ``ros_pose`` — ``rostopic echo -p`` of a ``geometry_msgs/PoseStamped`` topic: ``%time`` ns
  since the Unix epoch, ``field.pose.position.{x,y,z}`` m in the source's own local frame, taken
  as ENU (right for a level, z-up frame such as a total station's), orientation used unless it is
  the identity throughout.
- ``ulog`` — a PX4 ULog (read with pyulog): ``vehicle_global_position`` (lat, lon, ``alt`` AMSL)
  or else ``vehicle_local_position`` (x, y, z NED m), ``vehicle_attitude`` ``q`` (FRD body →
  NED), ``timestamp`` µs since boot; the absolute clock from ``vehicle_gps_position`` or
  ``sensor_gps`` ``time_utc_usec`` when present.

Every log ends as a :class:`FlightLog`: times from its first kept sample, ENU positions in the
world, ENU yaw (counter-clockwise from east), body (FLU) → ENU attitude quaternions.

Placement and heights: local-frame logs (``x, y, z``, ``ros_pose``, ULog local) are placed as
given. Latitude/longitude logs go through one :class:`~testbed.io.geodesy.GeodeticOrigin`, by
default the first fix of the first such log (its latitude, longitude and height), so that log
starts at (0, 0, 0). Heights are kept in each log's own datum (airdata and ULog: MSL; testbed
``alt``: ellipsoidal) and made relative to the origin's height, which is taken in that same datum.
Logs of different datums can only be mixed with an explicit origin, and then the geoid separation
between the datums (tens of metres) is not corrected (a :class:`HeightDatumWarning` says so).
Samples farther than :data:`~testbed.io.geodesy.MAX_ORIGIN_DISTANCE_M` (straight line) from the
origin are refused.

Time alignment (:func:`align_logs`): ``"start"`` plays every log from its first sample at t = 0;
``"utc"`` matches their absolute clocks; a number ``OFFSET`` s plays the second log's sample at
its own time τ at τ − OFFSET on the first log's clock. The aligned logs keep only the span where
every log has data (boundary samples interpolated), so all start at 0 and end together, when the
first of them ends.
"""

from __future__ import annotations

import dataclasses
import datetime
import math
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from testbed.errors import ConfigError, TrajectoryFileError
from testbed.io.geodesy import MAX_ORIGIN_DISTANCE_M, GeodeticOrigin
from testbed.sim.trajectories.recorded import (
    GEODETIC_COLUMNS,
    MIN_ROWS,
    MIN_TIME_STEP_S,
    read_csv_rows,
    read_csv_samples,
)

FORMATS = ("testbed", "airdata", "ros_pose", "ulog")
ALIGN_MODES = ("start", "utc")
ULOG_MAGIC = b"ULog\x01\x12\x35"
FEET_TO_M = 0.3048
AIRDATA_UTC_WINDOW_S = 10.0  # span of rows whose whole-second UTC stamps fix t0_utc
# NED world → ENU world, and FLU body → FRD body: both half-turns, so proper rotations.
ENU_FROM_NED = Rotation.from_matrix([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FRD_FROM_FLU = Rotation.from_matrix([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


class HeightDatumWarning(UserWarning):
    """Logs with heights in different datums were placed through one explicit origin."""


@dataclasses.dataclass(frozen=True)
class FlightLog:
    """One vehicle's recorded flight in the world frame.

    ``times`` (N,) s from the first kept sample; ``t0_utc`` POSIX s of that sample (None without
    an absolute clock); ``positions`` (N, 3) ENU m; ``yaws`` (N,) rad counter-clockwise from east
    or None; ``attitudes`` (N, 4) body (FLU) → ENU quaternions (x, y, z, w) or None;
    ``height_datum`` "ellipsoid", "msl" or "local".
    """

    times: np.ndarray
    t0_utc: float | None
    positions: np.ndarray
    yaws: np.ndarray | None
    attitudes: np.ndarray | None
    source: str
    format: str
    height_datum: str


@dataclasses.dataclass(frozen=True)
class _RawLog:
    """One log as read, before placement: ``coords`` are (lat°, lon°, height m) when
    ``geodetic``, else local ENU m; ``rows`` the file line of each sample (None for binary)."""

    times: np.ndarray
    t0_utc: float | None
    coords: np.ndarray
    geodetic: bool
    height_datum: str
    yaws: np.ndarray | None
    attitudes: np.ndarray | None
    source: Path
    format: str
    rows: np.ndarray | None


# ---------------------------------------------------------------------------------------------
# Format detection


def detect_format(path: str | Path) -> str:
    """The format name (one of :data:`FORMATS`) of the file at ``path``, from its first bytes."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            head = f.read(65536)
    except FileNotFoundError:
        raise TrajectoryFileError(path, None, None, "file not found") from None
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    first_line = head.split(b"\n", 1)[0].decode("utf-8-sig", errors="replace")
    names = {c.strip() for c in first_line.split(",")}
    if {"time(millisecond)", "latitude"} <= names:
        return "airdata"
    if {"%time", "field.pose.position.x"} <= names:
        return "ros_pose"
    if "t" in names and names & {"x", "lat"}:
        return "testbed"
    raise TrajectoryFileError(path, None, None,
                              f"unknown flight-log format (known: {', '.join(FORMATS)})")


# ---------------------------------------------------------------------------------------------
# Readers: one file → _RawLog


def _read_testbed(path: Path) -> _RawLog:
    coords, wanted, values, lines = read_csv_samples(path)
    t = values[:, 0]
    geodetic = coords == GEODETIC_COLUMNS
    yaws = np.radians(values[:, 4]) if "yaw" in wanted else None
    return _RawLog(t - t[0], None, values[:, 1:4], geodetic, "ellipsoid" if geodetic else "local",
                   yaws, None, path, "testbed", lines)


class _CsvTable:
    """A CSV file's header and data rows, with typed access to named cells."""

    def __init__(self, path: Path):
        self.path = path
        rows = read_csv_rows(path)
        if not rows:
            raise TrajectoryFileError(path, None, None, "empty file (expected a header row)")
        self.header_row, header = rows[0]
        self.index = {name: i for i, name in enumerate(header)}
        self.data = rows[1:]

    def require(self, *names: str) -> None:
        for name in names:
            if name not in self.index:
                raise TrajectoryFileError(self.path, self.header_row, name,
                                          "missing required column")

    def has(self, *names: str) -> bool:
        return all(name in self.index for name in names)

    def cell(self, lineno: int, cells: list[str], name: str) -> str:
        i = self.index[name]
        if i >= len(cells):
            raise TrajectoryFileError(self.path, lineno, None,
                                      f"expected at least {i + 1} cells, got {len(cells)}")
        return cells[i]

    def number(self, lineno: int, cells: list[str], name: str) -> float:
        """A finite float cell."""
        text = self.cell(lineno, cells, name)
        try:
            v = float(text)
        except ValueError:
            problem = "empty cell" if text == "" else f"not a number: {text!r}"
            raise TrajectoryFileError(self.path, lineno, name, problem) from None
        if not math.isfinite(v):
            raise TrajectoryFileError(self.path, lineno, name, f"not finite: {text!r}")
        return v

    def integer(self, lineno: int, cells: list[str], name: str) -> int:
        text = self.cell(lineno, cells, name)
        try:
            return int(text)
        except ValueError:
            raise TrajectoryFileError(self.path, lineno, name,
                                      f"not an integer: {text!r}") from None


def _check_lat_lon(table: _CsvTable, lineno: int, lat: float, lon: float,
                   names: tuple[str, str]) -> None:
    if not -90.0 <= lat <= 90.0:
        raise TrajectoryFileError(table.path, lineno, names[0], f"latitude {lat} outside [-90, 90]")
    if not -180.0 <= lon <= 180.0:
        raise TrajectoryFileError(table.path, lineno, names[1],
                                  f"longitude {lon} outside [-180, 180]")


def _keep_new_stamp(path: Path, lineno: int, column: str, t: float, last: float | None) -> bool:
    """False for a repeat of the previous kept time stamp; an earlier stamp is an error."""
    if last is None or t > last:
        return True
    if t == last:
        return False
    raise TrajectoryFileError(path, lineno, column,
                              f"time {t} is before the previous row's {last}")


AIRDATA = {"t": "time(millisecond)", "utc": "datetime(utc)", "lat": "latitude",
           "lon": "longitude", "alt": "altitude_above_seaLevel(feet)",
           "heading": "compass_heading(degrees)", "pitch": "pitch(degrees)",
           "roll": "roll(degrees)"}


def _read_airdata(path: Path) -> _RawLog:
    table = _CsvTable(path)
    table.require(AIRDATA["t"], AIRDATA["lat"], AIRDATA["lon"], AIRDATA["alt"],
                  AIRDATA["heading"])
    names = ["t", "lat", "lon", "alt", "heading"]
    with_attitude = table.has(AIRDATA["pitch"], AIRDATA["roll"])
    names += ["pitch", "roll"] if with_attitude else []
    kept, lines, last = [], [], None
    for lineno, cells in table.data:
        v = {n: table.number(lineno, cells, AIRDATA[n]) for n in names}
        if v["lat"] == 0.0 and v["lon"] == 0.0:  # no fix yet (or lost)
            continue
        _check_lat_lon(table, lineno, v["lat"], v["lon"], (AIRDATA["lat"], AIRDATA["lon"]))
        if not _keep_new_stamp(path, lineno, AIRDATA["t"], v["t"], last):
            continue
        last = v["t"]
        kept.append([v[n] for n in names])
        lines.append(lineno)
    _check_sample_count(path, len(kept), "rows with a fix")
    values = np.array(kept)
    t = values[:, 0] / 1000.0
    coords = np.column_stack([values[:, 1], values[:, 2], values[:, 3] * FEET_TO_M])
    heading = values[:, 4]
    attitudes = dji_attitudes(heading, values[:, 5], values[:, 6]) if with_attitude else None
    t0_utc = _airdata_t0_utc(table, lines, t) if table.has(AIRDATA["utc"]) else None
    return _RawLog(t - t[0], t0_utc, coords, True, "msl", compass_to_enu_yaw(heading),
                   attitudes, path, "airdata", np.array(lines))


def _airdata_t0_utc(table: _CsvTable, lines: list[int], t: np.ndarray) -> float:
    """POSIX time of the first kept row. ``datetime(utc)`` is whole seconds (truncated): each row
    bounds the clock offset from below, and the rows of the first ``AIRDATA_UTC_WINDOW_S`` seconds
    together fix it to about one sample period."""
    cells_by_line = dict(table.data)
    offset = -math.inf
    for lineno, ti in zip(lines, t, strict=True):
        if ti - t[0] > AIRDATA_UTC_WINDOW_S:
            break
        text = table.cell(lineno, cells_by_line[lineno], AIRDATA["utc"])
        try:
            stamp = datetime.datetime.strptime(text, "%Y-%m-%d %H:%M:%S")
        except ValueError:
            raise TrajectoryFileError(table.path, lineno, AIRDATA["utc"],
                                      f"not a 'YYYY-MM-DD HH:MM:SS' time: {text!r}") from None
        offset = max(offset, stamp.replace(tzinfo=datetime.UTC).timestamp() - float(ti))
    return offset + float(t[0])


def compass_to_enu_yaw(heading_deg: np.ndarray) -> np.ndarray:
    """Compass heading (degrees clockwise from north) → ENU yaw (radians counter-clockwise from
    east, wrapped to (−π, π]): yaw = π/2 − heading."""
    return np.angle(np.exp(1j * (np.pi / 2 - np.radians(np.asarray(heading_deg, dtype=float)))))


def ned_frd_to_enu_flu(rotations: Rotation) -> Rotation:
    """Body (FRD) → NED attitudes → body (FLU) → ENU attitudes (same physical orientation)."""
    return ENU_FROM_NED * rotations * FRD_FROM_FLU


def dji_attitudes(heading_deg: np.ndarray, pitch_deg: np.ndarray,
                  roll_deg: np.ndarray) -> np.ndarray:
    """DJI yaw-pitch-roll (degrees; z-y'-x'' of the FRD body in NED) → (N, 4) body (FLU) → ENU
    quaternions (x, y, z, w)."""
    angles = np.column_stack([heading_deg, pitch_deg, roll_deg])
    ned = Rotation.from_euler("ZYX", angles, degrees=True)
    return ned_frd_to_enu_flu(ned).as_quat()


ROS_TIME = "%time"
ROS_POSITION = tuple(f"field.pose.position.{a}" for a in "xyz")
ROS_ORIENTATION = tuple(f"field.pose.orientation.{a}" for a in "xyzw")


def _read_ros_pose(path: Path) -> _RawLog:
    table = _CsvTable(path)
    table.require(ROS_TIME, *ROS_POSITION)
    columns = ROS_POSITION + (ROS_ORIENTATION if table.has(*ROS_ORIENTATION) else ())
    stamps, kept, lines, last = [], [], [], None
    for lineno, cells in table.data:
        ns = table.integer(lineno, cells, ROS_TIME)
        values = [table.number(lineno, cells, name) for name in columns]
        if not _keep_new_stamp(path, lineno, ROS_TIME, ns, last):
            continue
        last = ns
        stamps.append(ns)
        kept.append(values)
        lines.append(lineno)
    _check_sample_count(path, len(kept), "rows")
    values = np.array(kept)
    ns = np.array(stamps, dtype=np.int64)
    times = (ns - ns[0]) * 1e-9
    attitudes, yaws = None, None
    if len(columns) == 7 and not _identity_throughout(values[:, 3:7]):
        rotations = Rotation.from_quat(values[:, 3:7])
        attitudes, yaws = rotations.as_quat(), _yaws_of(rotations)
    return _RawLog(times, stamps[0] / 1e9, values[:, :3], False, "local", yaws, attitudes, path,
                   "ros_pose", np.array(lines))


def _identity_throughout(quats: np.ndarray) -> bool:
    return bool(np.all(np.abs(quats[:, :3]) <= 1e-9) and np.all(np.abs(quats[:, 3]) > 0.0))


def _yaws_of(rotations: Rotation) -> np.ndarray:
    """ENU yaw of each attitude: the heading of the body's forward (x) axis."""
    m = rotations.as_matrix()
    return np.arctan2(m[:, 1, 0], m[:, 0, 0])


def _check_sample_count(path: Path, n: int, what: str) -> None:
    if n < MIN_ROWS:
        raise TrajectoryFileError(path, None, None, f"needs at least {MIN_ROWS} {what}, has {n}")


# ---------------------------------------------------------------------------------------------
# PX4 ULog


ULOG_TOPICS = ("vehicle_global_position", "vehicle_local_position", "vehicle_attitude",
               "vehicle_gps_position", "sensor_gps")


def _read_ulog(path: Path) -> _RawLog:
    from pyulog import ULog  # optional at import time: only ULog files need it

    try:
        ulog = ULog(str(path), message_name_filter_list=list(ULOG_TOPICS))
    except Exception as exc:  # pyulog raises bare exceptions of several kinds on a bad file
        raise TrajectoryFileError(path, None, None, f"not a readable ULog file: {exc}") from None
    topics = {d.name: d.data for d in ulog.data_list if d.multi_id == 0}
    if _has_samples(topics, "vehicle_global_position"):
        topic, geodetic, datum = "vehicle_global_position", True, "msl"
        data = topics[topic]
        coords = np.column_stack([data["lat"], data["lon"], data["alt"]]).astype(float)
    elif _has_samples(topics, "vehicle_local_position"):
        topic, geodetic, datum = "vehicle_local_position", False, "local"
        data = topics[topic]
        coords = np.column_stack([data["y"], data["x"], -np.asarray(data["z"])]).astype(float)
    else:
        raise TrajectoryFileError(path, None, None, "no vehicle_global_position or "
                                  "vehicle_local_position samples")
    stamps = np.asarray(data["timestamp"], dtype=np.int64)
    keep = _first_of_each_stamp(path, topic, stamps)
    stamps, coords = stamps[keep], coords[keep]
    _check_sample_count(path, len(stamps), f"{topic} samples")
    attitudes = _ulog_attitudes(topics, stamps)
    yaws = None if attitudes is None else _yaws_of(Rotation.from_quat(attitudes))
    if yaws is None and not geodetic and "heading" in data:
        yaws = compass_to_enu_yaw(np.degrees(np.asarray(data["heading"], float)[keep]))
    return _RawLog((stamps - stamps[0]) * 1e-6, _ulog_t0_utc(topics, int(stamps[0])), coords,
                   geodetic, datum, yaws, attitudes, path, "ulog", None)


def _has_samples(topics: dict, name: str) -> bool:
    return name in topics and len(topics[name]["timestamp"]) > 0


def _first_of_each_stamp(path: Path, topic: str, stamps: np.ndarray) -> np.ndarray:
    """Indices of the samples kept: repeated time stamps dropped; going back is an error."""
    steps = np.diff(stamps)
    if np.any(steps < 0):
        i = int(np.argmax(steps < 0)) + 1
        raise TrajectoryFileError(path, None, topic, f"sample {i}: timestamp {stamps[i]} µs is "
                                  f"before the previous sample's {stamps[i - 1]} µs")
    return np.concatenate([[0], np.flatnonzero(steps > 0) + 1])


def _ulog_attitudes(topics: dict, stamps: np.ndarray) -> np.ndarray | None:
    """``vehicle_attitude`` slerped to the position stamps (held beyond its ends), FLU → ENU."""
    if not _has_samples(topics, "vehicle_attitude"):
        return None
    att = topics["vehicle_attitude"]
    t_att = np.asarray(att["timestamp"], dtype=np.int64)
    keep = np.concatenate([[0], np.flatnonzero(np.diff(t_att) > 0) + 1])
    wxyz = np.column_stack([att[f"q[{i}]"] for i in range(4)]).astype(float)[keep]
    ned = Rotation.from_quat(wxyz[:, [1, 2, 3, 0]])
    t_att = t_att[keep]
    at = np.clip(stamps, t_att[0], t_att[-1]).astype(float)
    if len(t_att) == 1:
        ned = Rotation.concatenate([ned] * len(at))
    else:
        ned = Slerp(t_att.astype(float), ned)(at)
    return ned_frd_to_enu_flu(ned).as_quat()


def _ulog_t0_utc(topics: dict, first_stamp: int) -> float | None:
    """POSIX time of the first position sample from the first GPS message with a UTC time."""
    for name in ("vehicle_gps_position", "sensor_gps"):
        if not _has_samples(topics, name) or "time_utc_usec" not in topics[name]:
            continue
        utc = np.asarray(topics[name]["time_utc_usec"], dtype=np.int64)
        valid = np.flatnonzero(utc > 0)
        if len(valid):
            i = int(valid[0])
            boot = int(topics[name]["timestamp"][i])
            return (first_stamp + int(utc[i]) - boot) / 1e6
    return None


READERS: dict[str, Callable[[Path], _RawLog]] = {
    "testbed": _read_testbed,
    "airdata": _read_airdata,
    "ros_pose": _read_ros_pose,
    "ulog": _read_ulog,
}


def _read(path: Path, fmt: str) -> _RawLog:
    if fmt == "auto":
        fmt = detect_format(path)
    if fmt not in READERS:
        raise ConfigError(f"trajectory format {fmt!r}: expected auto or one of "
                          f"{', '.join(FORMATS)}")
    return READERS[fmt](path)


# ---------------------------------------------------------------------------------------------
# Placement in the world


def _choose_origin(raws: Sequence[_RawLog],
                   origin: GeodeticOrigin | None) -> GeodeticOrigin | None:
    """The origin the geodetic logs are placed through (None when there are none and none was
    given): ``origin``, else the first geodetic log's first fix."""
    geodetic = [r for r in raws if r.geodetic]
    _check_datums(geodetic, explicit=origin is not None)
    if origin is not None or not geodetic:
        return origin
    lat, lon, h = (float(v) for v in geodetic[0].coords[0])
    return GeodeticOrigin(lat, lon, h)


def _check_datums(geodetic: Sequence[_RawLog], explicit: bool) -> None:
    for raw in geodetic[1:]:
        first = geodetic[0]
        if raw.height_datum == first.height_datum:
            continue
        if not explicit:
            raise TrajectoryFileError(
                raw.source, None, None,
                f"heights are {raw.height_datum} but those of {first.source} are "
                f"{first.height_datum}; mixing them needs an explicit origin (--origin "
                f"LAT,LON,ALT), and the geoid separation between them is then not corrected")
        warnings.warn(f"{raw.source}: heights are {raw.height_datum} but those of "
                      f"{first.source} are {first.height_datum}; the geoid separation between "
                      f"them (tens of metres) is not corrected", HeightDatumWarning, stacklevel=4)


def _place(raw: _RawLog, origin: GeodeticOrigin | None) -> FlightLog:
    positions = raw.coords
    if raw.geodetic:
        positions = origin.to_enu(raw.coords)
        _check_distance(raw, positions, origin)
    return FlightLog(raw.times, raw.t0_utc, positions, raw.yaws, raw.attitudes, str(raw.source),
                     raw.format, raw.height_datum)


def _check_distance(raw: _RawLog, enu: np.ndarray, origin: GeodeticOrigin) -> None:
    """Refuse a log with a sample beyond :data:`MAX_ORIGIN_DISTANCE_M` (straight line)."""
    distance = np.linalg.norm(enu, axis=1)
    far = np.flatnonzero(distance > MAX_ORIGIN_DISTANCE_M)
    if not len(far):
        return
    i = int(far[0])
    where = f"row {raw.rows[i]}" if raw.rows is not None else f"sample {i}"
    km = f"{distance[i] / 1000.0:,.0f}".replace(",", " ")
    raise TrajectoryFileError(
        raw.source, None, None,
        f"sample at {where} is {km} km from the origin ({origin.lat_deg:.6f}, "
        f"{origin.lon_deg:.6f}); at most {MAX_ORIGIN_DISTANCE_M / 1000.0:g} km")


# ---------------------------------------------------------------------------------------------
# Time alignment


def align_logs(logs: Sequence[FlightLog], mode: str | float = "start") -> list[FlightLog]:
    """Put ``logs`` on the first log's time base and keep the span where all have data.

    ``mode``: ``"start"`` (every log's first sample at t = 0), ``"utc"`` (by ``t0_utc``; every
    log needs one) or a number ``OFFSET`` s (two logs: the second log's sample at its own time τ
    plays at τ − OFFSET on the first's clock; a numeric string is accepted). The result's logs
    all start at 0 and end at the same time; samples at the cut ends are interpolated (position
    and yaw linearly, attitude by slerp).
    """
    offsets = _clock_offsets(logs, mode)
    starts = [-o for o in offsets]
    ends = [float(log.times[-1]) - o for log, o in zip(logs, offsets, strict=True)]
    lo, hi = max(starts), min(ends)
    if hi <= lo:
        late, early = logs[int(np.argmax(starts))], logs[int(np.argmin(ends))]
        raise TrajectoryFileError(late.source, None, None,
                                  f"no time in common with {early.source} (align {mode}): it "
                                  f"starts {lo - hi:.3f} s after that one ends")
    return [_cut(log, lo + o, hi + o) for log, o in zip(logs, offsets, strict=True)]


def _clock_offsets(logs: Sequence[FlightLog], mode: str | float) -> list[float]:
    """Each log's own time (s from its start) at the first log's t = 0."""
    if mode == "start":
        return [0.0] * len(logs)
    if mode == "utc":
        for log in logs:
            if log.t0_utc is None:
                raise TrajectoryFileError(log.source, None, None,
                                          f"a {log.format} log has no absolute clock; align "
                                          f"utc needs UTC time stamps in every log")
        return [logs[0].t0_utc - log.t0_utc for log in logs]
    offset = _parse_offset(mode)
    if len(logs) != 2:
        raise ConfigError(f"align {mode!r}: a time offset needs exactly two logs, "
                          f"got {len(logs)}")
    return [0.0, offset]


def _parse_offset(mode: str | float) -> float:
    try:
        offset = float(mode)
    except (TypeError, ValueError):
        raise ConfigError(f"align {mode!r}: expected start, utc or a time offset in "
                          f"seconds") from None
    if not math.isfinite(offset):
        raise ConfigError(f"align {mode!r}: the time offset is not finite")
    return offset


def _cut(log: FlightLog, a: float, b: float) -> FlightLog:
    """``log`` restricted to its own times [a, b], re-timed to start at 0. Samples within
    ``MIN_TIME_STEP_S`` of a cut are replaced by the interpolated sample at the cut."""
    t = log.times
    inner = np.flatnonzero((t > a + MIN_TIME_STEP_S) & (t < b - MIN_TIME_STEP_S))
    if len(inner) + 2 < MIN_ROWS:
        raise TrajectoryFileError(log.source, None, None,
                                  f"only {len(inner) + 2} samples in the time span common to all "
                                  f"logs ({b - a:.3f} s); at least {MIN_ROWS} needed")
    ends = np.array([a, b])
    times = np.concatenate([[a], t[inner], [b]])
    positions = np.concatenate([_interp_rows(ends[:1], t, log.positions),
                                log.positions[inner],
                                _interp_rows(ends[1:], t, log.positions)])
    yaws = None
    if log.yaws is not None:
        unwrapped = np.unwrap(log.yaws)
        end_yaws = np.angle(np.exp(1j * np.interp(ends, t, unwrapped)))
        yaws = np.concatenate([end_yaws[:1], log.yaws[inner], end_yaws[1:]])
    attitudes = None
    if log.attitudes is not None:
        end_att = Slerp(t, Rotation.from_quat(log.attitudes))(ends).as_quat()
        attitudes = np.concatenate([end_att[:1], log.attitudes[inner], end_att[1:]])
    t0_utc = None if log.t0_utc is None else log.t0_utc + a
    return dataclasses.replace(log, times=times - a, t0_utc=t0_utc, positions=positions,
                               yaws=yaws, attitudes=attitudes)


def _interp_rows(at: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(at, t, values[:, k]) for k in range(values.shape[1])])


# ---------------------------------------------------------------------------------------------
# Entry point


def load_flight_logs(
    paths: Sequence[str | Path],
    fmt: str | Sequence[str] = "auto",
    origin: GeodeticOrigin | None = None,
    align: str | float = "start",
) -> tuple[list[FlightLog], GeodeticOrigin | None]:
    """Read, place and align the logs at ``paths`` (one per vehicle, in order).

    ``fmt``: ``"auto"`` (:func:`detect_format`), a name of :data:`FORMATS`, or one per path.
    ``origin``: the world's geodetic origin, default the first fix of the first lat/lon log.
    ``align``: as in :func:`align_logs`. Returns the aligned logs and the origin used (None when
    no log is geodetic and none was given), to be the world's origin so latitude/longitude agree.
    """
    paths = [Path(p) for p in paths]
    fmts = [fmt] * len(paths) if isinstance(fmt, str) else list(fmt)
    if len(fmts) != len(paths):
        raise ConfigError(f"trajectory formats: {len(fmts)} given for {len(paths)} files")
    raws = [_read(p, f) for p, f in zip(paths, fmts, strict=True)]
    used = _choose_origin(raws, origin)
    logs = [_place(r, used) for r in raws]
    return align_logs(logs, align), used
