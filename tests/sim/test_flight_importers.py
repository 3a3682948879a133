"""Flight-log importers: each reader on a real excerpt, geodetic placement, time alignment."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from scipy.spatial.transform import Rotation

from testbed.errors import ConfigError, TrajectoryFileError
from testbed.io.geodesy import GeodeticOrigin, parse_origin
from testbed.sim.trajectories import load_csv_trajectory
from testbed.sim.trajectories.importers import (
    ULOG_MAGIC,
    FlightLog,
    HeightDatumWarning,
    align_logs,
    detect_format,
    load_flight_logs,
)

DATA = Path(__file__).resolve().parents[1] / "data"
AIRDATA = DATA / "air2s_airdata_excerpt.csv"
VIRAL = DATA / "viral_eee_01_leica_pose_excerpt.csv"
FT = 0.3048

# The Airdata excerpt's first row with a GPS fix (file line 19) and one in forward flight (line
# 301), as written in the file.
FIRST_FIX = {"t_ms": 11600, "lat": 47.5726823268315, "lon": -122.626668724063,
             "alt_ft": 28.537283721592, "heading": 349.9}
FLYING = {"line": 301, "t_ms": 39800, "lat": 47.5727442724847, "lon": -122.626709371444,
          "alt_ft": 157.47429572159, "heading": 333.2, "pitch": -22.8, "roll": 0.8}


def _one(path, **kwargs) -> FlightLog:
    logs, _ = load_flight_logs([path], **kwargs)
    return logs[0]


# --- airdata ---------------------------------------------------------------------------------


def test_airdata_excerpt_drops_rows_without_fix_and_converts_units():
    log = _one(AIRDATA)
    assert log.format == "airdata" and log.height_datum == "msl"
    assert len(log.times) == 320 - 17  # 17 rows before the first fix
    np.testing.assert_array_equal(log.positions[0], [0.0, 0.0, 0.0])  # first fix = origin
    i = (FLYING["t_ms"] - FIRST_FIX["t_ms"]) // 100  # 10 Hz, no gap in the excerpt
    assert log.times[i] == pytest.approx(28.2, abs=1e-12)
    e, n, _ = pymap3d.geodetic2enu(FLYING["lat"], FLYING["lon"], 0.0,
                                   FIRST_FIX["lat"], FIRST_FIX["lon"], 0.0)
    np.testing.assert_allclose(log.positions[i, :2], [e, n], atol=1e-3)
    up = (FLYING["alt_ft"] - FIRST_FIX["alt_ft"]) * FT  # 128.937 ft climbed
    assert log.positions[i, 2] == pytest.approx(up, abs=0.01)
    # compass 349.9° (10.1° west of north) → 100.1° counter-clockwise from east
    assert log.yaws[0] == pytest.approx(math.radians(100.1), abs=1e-12)
    assert log.yaws[i] == pytest.approx(math.radians(90.0 - 333.2 + 360.0), abs=1e-12)


def test_airdata_attitude_matches_an_independent_rotation():
    log = _one(AIRDATA)
    i = (FLYING["t_ms"] - FIRST_FIX["t_ms"]) // 100
    got = Rotation.from_quat(log.attitudes[i])
    psi, theta, phi = FLYING["heading"], FLYING["pitch"], FLYING["roll"]
    # The same attitude as ENU yaw / FLU pitch (positive nose down) / FLU roll.
    ref = Rotation.from_euler("ZYX", [90.0 - psi, -theta, phi], degrees=True)
    assert (got.inv() * ref).magnitude() < 1e-9
    # By hand: the nose points along the compass heading, 22.8° below the horizon.
    s, c = math.sin, math.cos
    t, h = math.radians(theta), math.radians(psi)
    np.testing.assert_allclose(got.apply([1.0, 0.0, 0.0]), [c(t) * s(h), c(t) * c(h), s(t)],
                               atol=1e-12)
    # Roll 0.8° right side down: the left (y) axis tilts up.
    assert got.apply([0.0, 1.0, 0.0])[2] > 0.0


def test_airdata_repeated_time_stamp_keeps_the_first(tmp_path):
    lines = AIRDATA.read_text().splitlines()
    row = lines[FLYING["line"] - 1].split(",")
    row[2] = "47.5727"  # a different latitude on the repeat: it must not be used
    lines.insert(FLYING["line"], ",".join(row))
    path = tmp_path / "repeat.csv"
    path.write_text("\n".join(lines) + "\n")
    log, ref = _one(path), _one(AIRDATA)
    assert len(log.times) == len(ref.times)
    np.testing.assert_array_equal(log.positions, ref.positions)


def test_airdata_utc_clock_from_whole_second_stamps():
    log = _one(AIRDATA)
    # 2021-09-06 02:48:09 UTC is 1630896489; the stamps tick between samples 0.0 and 0.1 s in.
    assert 1630896489.0 <= log.t0_utc <= 1630896489.8


def test_airdata_bad_cell_names_row_and_column(tmp_path):
    lines = AIRDATA.read_text().splitlines()
    row = lines[FLYING["line"] - 1].split(",")
    row[21] = "north"
    lines[FLYING["line"] - 1] = ",".join(row)
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(TrajectoryFileError,
                       match=r"row 301, column 'compass_heading\(degrees\)': not a number"):
        _one(path)


# --- ros_pose ---------------------------------------------------------------------------------


def test_ros_pose_excerpt_times_and_positions_as_given():
    log = _one(VIRAL)
    assert log.format == "ros_pose" and log.height_datum == "local"
    assert len(log.times) == 300
    assert log.t0_utc == pytest.approx(1609059161.121675110, abs=1e-6)
    assert log.times[0] == 0.0
    # last − first %time: 1609059176575126982 − 1609059161121675110 ns
    assert log.times[-1] == pytest.approx(15.453451872, abs=1e-9)
    np.testing.assert_array_equal(log.positions[0], [-0.983312509066, -0.19580926751,
                                                     8.95309553358])
    assert log.yaws is None and log.attitudes is None  # identity orientation throughout


def test_ros_pose_orientation_used_when_not_identity(tmp_path):
    header = VIRAL.read_text().splitlines()[0]
    q = f"0.0,0.0,{math.sin(math.pi / 4)!r},{math.cos(math.pi / 4)!r}"
    rows = [f"{1_000_000_000 + k * 50_000_000},{k},0,{k * 0.1},0.0,1.0,{q}" for k in range(6)]
    path = tmp_path / "pose.csv"
    path.write_text("\n".join([header, *rows]) + "\n")
    log = _one(path)
    np.testing.assert_allclose(log.yaws, np.full(6, math.pi / 2), atol=1e-12)
    np.testing.assert_allclose(log.attitudes[:, 2:], [[math.sin(math.pi / 4),
                                                        math.cos(math.pi / 4)]] * 6)
    np.testing.assert_allclose(log.times, np.arange(6) * 0.05, atol=1e-12)


# --- testbed CSV ------------------------------------------------------------------------------


def test_testbed_csv_reuses_the_recorded_parser():
    wgs = DATA / "zf_f1200_wgs84.csv"
    log = _one(wgs, origin=GeodeticOrigin())
    ref = load_csv_trajectory(wgs, GeodeticOrigin())
    np.testing.assert_array_equal(log.positions, ref.positions)
    assert log.height_datum == "ellipsoid" and log.t0_utc is None
    enu = _one(DATA / "zf_f1200_enu.csv")
    ref = load_csv_trajectory(DATA / "zf_f1200_enu.csv")
    np.testing.assert_array_equal(enu.positions, ref.positions)
    np.testing.assert_array_equal(enu.yaws, np.radians(np.loadtxt(
        DATA / "zf_f1200_enu.csv", delimiter=",", skiprows=1, usecols=4)))


# --- detect_format ----------------------------------------------------------------------------


def test_detect_format_on_each_excerpt_and_a_bad_file(tmp_path):
    assert detect_format(AIRDATA) == "airdata"
    assert detect_format(VIRAL) == "ros_pose"
    assert detect_format(DATA / "zf_f1200_enu.csv") == "testbed"
    assert detect_format(DATA / "zf_f1200_wgs84.csv") == "testbed"
    bad = tmp_path / "bad.csv"
    bad.write_text("time,north,east\n0,1,2\n")
    with pytest.raises(TrajectoryFileError) as e:
        detect_format(bad)
    assert str(e.value) == (f"{bad}: unknown flight-log format "
                            f"(known: testbed, airdata, ros_pose, ulog)")
    with pytest.raises(TrajectoryFileError, match="file not found"):
        detect_format(tmp_path / "missing.csv")
    with pytest.raises(ConfigError, match="trajectory format 'kml'"):
        load_flight_logs([AIRDATA], fmt="kml")


# --- geodesy ----------------------------------------------------------------------------------


def test_default_origin_is_the_first_fix_so_the_flight_stays_local():
    logs, origin = load_flight_logs([AIRDATA, VIRAL])
    assert origin == GeodeticOrigin(FIRST_FIX["lat"], FIRST_FIX["lon"],
                                    FIRST_FIX["alt_ft"] * FT)
    assert np.abs(logs[0].positions).max() < 300.0
    _, none = load_flight_logs([VIRAL])
    assert none is None  # local logs need no origin


def test_a_sample_thousands_of_km_from_an_explicit_origin_is_refused():
    far = GeodeticOrigin()  # the paper scenario's origin near Beijing
    with pytest.raises(TrajectoryFileError) as e:
        load_flight_logs([AIRDATA], origin=far)
    a = np.array(pymap3d.geodetic2ecef(far.lat_deg, far.lon_deg, far.height_m))
    b = np.array(pymap3d.geodetic2ecef(FIRST_FIX["lat"], FIRST_FIX["lon"],
                                       FIRST_FIX["alt_ft"] * FT))
    km = f"{np.linalg.norm(b - a) / 1000:,.0f}".replace(",", " ")
    assert str(e.value) == (f"{AIRDATA}: sample at row 19 is {km} km from the origin "
                            f"(40.000000, 116.350000); at most 50 km")
    assert "\n" not in str(e.value)


def test_mixing_height_datums_needs_an_explicit_origin(tmp_path):
    wgs = tmp_path / "ellipsoid.csv"
    rows = [f"{k},{FIRST_FIX['lat'] + k * 1e-5!r},{FIRST_FIX['lon']!r},30.0" for k in range(5)]
    wgs.write_text("\n".join(["t,lat,lon,alt", *rows]) + "\n")
    with pytest.raises(TrajectoryFileError, match=r"ellipsoid.csv: heights are ellipsoid but "
                       r"those of .*air2s_airdata_excerpt.csv are msl; mixing them needs an "
                       r"explicit origin"):
        load_flight_logs([AIRDATA, wgs])
    origin = GeodeticOrigin(FIRST_FIX["lat"], FIRST_FIX["lon"], 0.0)
    with pytest.warns(HeightDatumWarning, match="geoid separation"):
        logs, used = load_flight_logs([AIRDATA, wgs], origin=origin)
    assert used is origin
    assert logs[1].positions[0, 2] == pytest.approx(30.0, abs=1e-6)


def test_parse_origin():
    assert parse_origin("47.5,-122.6") == GeodeticOrigin(47.5, -122.6, 0.0)
    assert parse_origin(" 47.5 , -122.6 , 12.5 ") == GeodeticOrigin(47.5, -122.6, 12.5)
    for text, problem in [("47.5", "expected LAT,LON"), ("1,2,3,4", "expected LAT,LON"),
                          ("north,2", "LAT is not a number"), ("1,nan", "LON is not finite"),
                          ("95,0", r"LAT 95.0 is outside \[-90, 90\]"),
                          ("0,200", r"LON 200.0 is outside \[-180, 180\]")]:
        with pytest.raises(ConfigError, match=f"--origin '{text}': {problem}"):
            parse_origin(text)


# --- align_logs -------------------------------------------------------------------------------


def _log(times, x0, t0_utc, name, yaws=None, attitudes=None) -> FlightLog:
    times = np.asarray(times, dtype=float)
    positions = np.column_stack([x0 + times, np.zeros_like(times), np.full_like(times, 5.0)])
    return FlightLog(times, t0_utc, positions, yaws, attitudes, name, "testbed", "local")


def _pair():
    """A: 0…10 s at 1 Hz, x = t, yaw = 0.1 t, attitude 0.1 t about z, clock 1000 s.
    B: 0…8 s at 2 Hz, x = 100 + t, clock 1003.25 s."""
    ta = np.arange(11.0)
    att = Rotation.from_euler("z", (0.1 * ta)[:, None]).as_quat()
    a = _log(ta, 0.0, 1000.0, "a.csv", yaws=0.1 * ta, attitudes=att)
    b = _log(np.arange(17) * 0.5, 100.0, 1003.25, "b.csv")
    return a, b


def test_align_start_keeps_both_starts_and_the_shorter_end():
    a, b = align_logs(_pair(), "start")
    np.testing.assert_array_equal(a.times, np.arange(9.0))
    np.testing.assert_array_equal(a.positions[:, 0], np.arange(9.0))
    np.testing.assert_array_equal(b.times, np.arange(17) * 0.5)  # untouched
    assert a.t0_utc == 1000.0


def test_align_utc_cuts_to_the_common_span():
    a, b = align_logs(_pair(), "utc")
    # B starts 3.25 s into A; A ends at its 10 s, 6.75 s later, before B (at B's 8 s).
    np.testing.assert_allclose(a.times, [0.0, 0.75, 1.75, 2.75, 3.75, 4.75, 5.75, 6.75])
    assert a.positions[0, 0] == pytest.approx(3.25) and a.positions[-1, 0] == 10.0
    assert a.yaws[0] == pytest.approx(0.325)
    assert Rotation.from_quat(a.attitudes[0]).magnitude() == pytest.approx(0.325)
    np.testing.assert_allclose(b.times, np.r_[np.arange(14) * 0.5, 6.75])
    assert b.positions[0, 0] == 100.0 and b.positions[-1, 0] == pytest.approx(106.75)
    assert a.t0_utc == b.t0_utc == 1003.25


@pytest.mark.parametrize(("offset", "a0", "b0", "end"), [(2.0, 0.0, 102.0, 6.0),
                                                        ("-1", 1.0, 100.0, 8.0)])
def test_align_offset_plays_the_second_log_at_tau_minus_offset(offset, a0, b0, end):
    a, b = align_logs(_pair(), offset)
    assert a.positions[0, 0] == pytest.approx(a0) and b.positions[0, 0] == pytest.approx(b0)
    assert a.times[-1] == pytest.approx(end) and b.times[-1] == pytest.approx(end)
    # At any common time both logs agree with τ_B = t + lo + OFFSET, τ_A = t + lo.
    lo = a0
    t = 1.5
    assert np.interp(t, a.times, a.positions[:, 0]) == pytest.approx(t + lo)
    assert np.interp(t, b.times, b.positions[:, 0]) == pytest.approx(100.0 + t + lo
                                                                       + float(offset))


def test_align_interpolates_yaw_across_the_wrap():
    times = np.arange(5.0)
    yaws = np.array([3.0, 3.1, -3.1, -3.0, -2.9])  # crosses ±π between 1 and 2 s
    a = _log(times, 0.0, None, "a.csv", yaws=yaws)
    b = _log(times + 0.0, 0.0, None, "b.csv")
    got, _ = align_logs([a, b], -1.5)  # B starts 1.5 s into A
    assert abs(got.yaws[0]) == pytest.approx(math.pi, abs=1e-9)


def test_align_errors_are_typed_and_name_the_file():
    a, b = _pair()
    with pytest.raises(TrajectoryFileError, match=r"c.csv: a ros_pose log has no absolute clock"):
        align_logs([a, FlightLog(b.times, None, b.positions, None, None, "c.csv", "ros_pose",
                                 "local")], "utc")
    late = FlightLog(b.times, 2000.0, b.positions, None, None, "late.csv", "airdata", "msl")
    with pytest.raises(TrajectoryFileError, match=r"late.csv: no time in common with a.csv "
                       r"\(align utc\): it starts 990.000 s after that one ends"):
        align_logs([a, late], "utc")
    with pytest.raises(TrajectoryFileError, match=r"a.csv: only 2 samples in the time span "
                       r"common to all logs \(0.500 s\); at least 4 needed"):
        align_logs([a, b], 7.5)
    with pytest.raises(ConfigError, match="align 'sideways': expected start, utc or a time"):
        align_logs([a, b], "sideways")
    with pytest.raises(ConfigError, match="a time offset needs exactly two logs, got 3"):
        align_logs([a, b, b], 1.0)


def _restamped(tmp_path, seconds: int) -> Path:
    """The VIRAL excerpt with every ``%time`` moved ``seconds`` later."""
    lines = VIRAL.read_text().splitlines()
    rows = [f"{int(r.split(',', 1)[0]) + seconds * 10**9},{r.split(',', 1)[1]}" for r in lines[1:]]
    path = tmp_path / f"later_{seconds}.csv"
    path.write_text("\n".join([lines[0], *rows]) + "\n")
    return path


def test_real_logs_aligned_by_utc_and_by_the_same_offset(tmp_path):
    with pytest.raises(TrajectoryFileError, match="no time in common"):
        load_flight_logs([VIRAL, _restamped(tmp_path, 600)], align="utc")  # 10 minutes apart
    later = _restamped(tmp_path, 5)
    by_utc, _ = load_flight_logs([VIRAL, later], align="utc")
    by_offset, _ = load_flight_logs([VIRAL, later], align="-5")
    for u, o in zip(by_utc, by_offset, strict=True):
        np.testing.assert_allclose(u.times, o.times, atol=1e-9)
        np.testing.assert_allclose(u.positions, o.positions, atol=1e-9)
    # The first log's first sample is the excerpt's position 5 s in; the second's its start.
    raw = _one(VIRAL)
    expected = [np.interp(5.0, raw.times, raw.positions[:, k]) for k in range(3)]
    np.testing.assert_allclose(by_utc[0].positions[0], expected, atol=1e-9)
    np.testing.assert_array_equal(by_utc[1].positions[0], raw.positions[0])
    assert by_utc[0].times[-1] == pytest.approx(raw.times[-1] - 5.0, abs=1e-6)


# --- ulog -------------------------------------------------------------------------------------
# A minimal ULog written by hand from the format's specification (file header, flag bits, format
# definitions, subscriptions, data messages), so the reader is tested against the format itself.


def _ulog_message(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _write_ulog(path: Path, topics: dict[str, tuple[str, str, list[tuple]]]) -> Path:
    """``topics``: name → (field definitions "type name;…", struct codes, rows of values)."""
    out = bytearray(ULOG_MAGIC + bytes([1]) + struct.pack("<Q", 0))
    out += _ulog_message("B", bytes(40))  # no compatibility flags, no appended data
    for name, (fields, _, _) in topics.items():
        out += _ulog_message("F", f"{name}:{fields}".encode())
    for msg_id, name in enumerate(topics):
        out += _ulog_message("A", struct.pack("<BH", 0, msg_id) + name.encode())
    for msg_id, (_, codes, rows) in enumerate(topics.values()):
        for row in rows:
            out += _ulog_message("D", struct.pack("<H", msg_id) + struct.pack("<" + codes, *row))
    path.write_bytes(bytes(out))
    return path


BOOT0 = 1_000_000  # µs since boot of the first position sample
HEADING = 30.0  # degrees clockwise from north (FRD body in NED)


def _global_ulog(tmp_path) -> Path:
    stamps = [BOOT0 + k * 100_000 for k in range(8)]
    stamps.insert(3, stamps[2])  # one repeated time stamp
    position = [(s, 47.0 + i * 1e-5, 8.0, 100.0 + 0.5 * i) for i, s in enumerate(stamps)]
    c, s = math.cos(math.radians(HEADING / 2)), math.sin(math.radians(HEADING / 2))
    attitude = [(BOOT0 - 50_000 + k * 50_000, c, 0.0, 0.0, s) for k in range(20)]
    gps = [(500_000, 0), (600_000, 1_600_000_000_000_000)]  # UTC valid from the second fix
    return _write_ulog(tmp_path / "flight.ulg", {
        "vehicle_global_position": ("uint64_t timestamp;double lat;double lon;float alt;",
                                    "Qddf", position),
        "vehicle_attitude": ("uint64_t timestamp;float[4] q;", "Qffff", attitude),
        "vehicle_gps_position": ("uint64_t timestamp;uint64_t time_utc_usec;", "QQ", gps),
    })


def test_ulog_global_position_attitude_and_utc(tmp_path):
    path = _global_ulog(tmp_path)
    assert detect_format(path) == "ulog"
    logs, origin = load_flight_logs([path])
    log = logs[0]
    assert log.format == "ulog" and log.height_datum == "msl"
    assert origin == GeodeticOrigin(47.0, 8.0, 100.0)
    assert len(log.times) == 8  # the repeat dropped
    np.testing.assert_allclose(log.times, np.arange(8) * 0.1, atol=1e-12)
    np.testing.assert_array_equal(log.positions[0], [0.0, 0.0, 0.0])
    # Samples after the repeat are the 4th…: the repeat's own values (index 3) never appear.
    e, n, u = pymap3d.geodetic2enu(47.0 + 4e-5, 8.0, 102.0, 47.0, 8.0, 100.0)
    np.testing.assert_allclose(log.positions[3], [e, n, u], atol=1e-6)
    # GPS: UTC 1.6e9 s at boot 0.6 s → the first sample (boot 1.0 s) at 1.6e9 + 0.4 s.
    assert log.t0_utc == pytest.approx(1_600_000_000.4, abs=1e-6)
    # Heading 30° east of north → ENU yaw 60°, attitude a 60° turn about up.
    np.testing.assert_allclose(log.yaws, np.full(8, math.radians(60.0)), atol=1e-6)
    ref = Rotation.from_euler("z", 60.0, degrees=True)
    for q in log.attitudes:
        assert (Rotation.from_quat(q).inv() * ref).magnitude() < 1e-6


def test_ulog_local_position_ned_to_enu(tmp_path):
    local = [(BOOT0 + k * 200_000, 1.5 * k, 0.25 * k, -2.0 - k, math.radians(HEADING))
             for k in range(5)]
    path = _write_ulog(tmp_path / "local.ulg", {
        "vehicle_local_position": ("uint64_t timestamp;float x;float y;float z;float heading;",
                                   "Qffff", local)})
    logs, origin = load_flight_logs([path])
    log = logs[0]
    assert origin is None and log.height_datum == "local" and log.t0_utc is None
    # NED (north 1.5k, east 0.25k, down −2 − k) → ENU (0.25k, 1.5k, 2 + k)
    np.testing.assert_allclose(log.positions, [[0.25 * k, 1.5 * k, 2.0 + k] for k in range(5)],
                               atol=1e-6)
    np.testing.assert_allclose(log.yaws, np.full(5, math.radians(60.0)), atol=1e-6)
    np.testing.assert_allclose(log.times, np.arange(5) * 0.2, atol=1e-12)


def test_ulog_without_positions_or_corrupt_is_refused(tmp_path):
    path = _write_ulog(tmp_path / "att.ulg", {
        "vehicle_attitude": ("uint64_t timestamp;float[4] q;", "Qffff",
                             [(BOOT0, 1.0, 0.0, 0.0, 0.0)])})
    with pytest.raises(TrajectoryFileError, match=r"att.ulg: no vehicle_global_position or "
                       r"vehicle_local_position samples"):
        load_flight_logs([path])
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(ULOG_MAGIC + bytes([1]) + b"\x00\x00")
    with pytest.raises(TrajectoryFileError, match=r"bad.ulg: not a readable ULog file"):
        load_flight_logs([bad])
