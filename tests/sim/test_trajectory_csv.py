"""CSV import of recorded flights: interpolation accuracy, lat/lon round trip, every bad file."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.errors import TrajectoryFileError
from testbed.io.geodesy import GeodeticOrigin
from testbed.sim.trajectories import load_csv_trajectory


def _truth(t):
    """A smooth flight: p = (5 sin 0.5t, 3 cos 0.4t, 10 + t), with its exact derivatives."""
    p = np.stack([5 * np.sin(0.5 * t), 3 * np.cos(0.4 * t), 10 + t], axis=-1)
    v = np.stack([2.5 * np.cos(0.5 * t), -1.2 * np.sin(0.4 * t), np.ones_like(t)], axis=-1)
    a = np.stack([-1.25 * np.sin(0.5 * t), -0.48 * np.cos(0.4 * t), np.zeros_like(t)], axis=-1)
    return p, v, a


def _write(path, header, rows):
    lines = [",".join(header)] + [",".join(str(c) for c in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_enu_file_interpolates_with_accurate_derivatives(tmp_path):
    t = np.arange(0.0, 20.0, 0.1) + 100.0  # any time origin
    p, _, _ = _truth(t - 100.0)
    yaw = np.linspace(150.0, 210.0, len(t))  # crosses ±180° once wrapped
    yaw_w = (yaw + 180.0) % 360.0 - 180.0
    rows = [[repr(float(c)) for c in (a, *xyz, w)]
            for a, xyz, w in zip(t, p, yaw_w, strict=True)]
    traj = load_csv_trajectory(_write(tmp_path / "f.csv", ["t", "x", "y", "z", "yaw"], rows))
    assert traj.t0 == 100.0 and traj.duration == pytest.approx(t[-1] - t[0])
    ts = np.linspace(1.0, 18.0, 200)  # interior: away from the not-a-knot end conditions
    pt, vt, at = _truth(ts)
    got = [traj.sample(s) for s in ts]
    # Cubic-spline interpolation with spacing h = 0.1 s: errors ~ h⁴|f⁗|/384 (position),
    # h³|f⁗|/24 (velocity), h²|f⁗|/12 (acceleration); |f⁗| ≤ 5·0.5⁴ = 0.31 → 1e-7, 1.3e-5, 2.6e-4.
    # Tolerances are 10× those.
    np.testing.assert_allclose([g.position for g in got], pt, atol=1e-6)
    np.testing.assert_allclose([g.velocity for g in got], vt, atol=1.3e-4)
    np.testing.assert_allclose([g.acceleration for g in got], at, atol=2.6e-3)
    yaws = np.degrees([g.yaw for g in got])
    expect = (150.0 + 60.0 * ts / (t[-1] - t[0]) + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(np.angle(np.exp(1j * np.radians(yaws - expect))), 0, atol=1e-6)
    end = traj.sample(1e3)
    np.testing.assert_allclose(end.position, p[-1], atol=1e-9)
    assert np.all(end.velocity == 0)


def test_lat_lon_alt_round_trip_below_a_millimetre(tmp_path):
    origin = GeodeticOrigin(lat_deg=47.3, lon_deg=8.5, height_m=410.0)
    t = np.arange(0.0, 30.0, 0.2)
    p, _, _ = _truth(t)
    p = p * 40.0  # a few hundred metres from the origin
    geo = origin.to_geodetic(p)
    rows = [[f"{a:.3f}", f"{la:.12f}", f"{lo:.12f}", f"{h:.6f}"]
            for a, (la, lo, h) in zip(t, geo, strict=True)]
    traj = load_csv_trajectory(_write(tmp_path / "g.csv", ["t", "lat", "lon", "alt"], rows), origin)
    # 1e-12° ≈ 0.1 µm and 1e-6 m of height: the written file loses nothing near 1 mm.
    got = np.array([traj.sample(s).position for s in t])
    assert np.max(np.linalg.norm(got - p, axis=1)) < 1e-3


def test_lat_lon_file_agrees_with_the_textbook_radii_of_curvature(tmp_path):
    """Independent of pymap3d (the round trip above converts with it both ways, so a consistent
    east/north swap would pass it): rows written by hand 1 km north (Δφ = 1000 / (M + h)) and
    1 km east (Δλ = 1000 / ((N + h) cos φ)) of the origin at the origin's height, with the WGS84
    radii M = a(1−e²)/(1−e² sin²φ)^1.5, N = a/√(1−e² sin²φ), must load at ENU ≈ (0, 1000) and
    (1000, d² tan φ / (2(N + h))): a point on the parallel lies poleward of the tangent plane's
    east axis by that sagitta (6.6 cm at 40°).

    Tolerances from the neglected terms over d = 1 km: north, the change of M along the arc,
    ½ · 3e² sinφ cosφ · Δφ relative ≈ 8e-7 → 0.8 mm, bound 2 mm; the east step's chord is
    p sin Δλ = d (1 − Δλ²/6), 4 µm short at 40°; its sagitta's own relative error is of order
    d/N and e² (≈ 1e-2 of 6.6 cm), bound 1 mm. The spline passes through the rows, so sampling
    at the row times adds nothing."""
    import math

    lat, lon, h = 40.0, 116.35, 50.0
    a, f = 6378137.0, 1.0 / 298.257223563
    e2 = f * (2.0 - f)
    phi = math.radians(lat)
    w = 1.0 - e2 * math.sin(phi) ** 2
    m, n = a * (1.0 - e2) / w**1.5, a / math.sqrt(w)
    north_lat = lat + math.degrees(1000.0 / (m + h))
    east_lon = lon + math.degrees(1000.0 / ((n + h) * math.cos(phi)))
    rows = [[0, f"{lat:.12f}", f"{lon:.12f}", h], [1, f"{north_lat:.12f}", f"{lon:.12f}", h],
            [2, f"{lat:.12f}", f"{east_lon:.12f}", h], [3, f"{lat:.12f}", f"{lon:.12f}", h]]
    traj = load_csv_trajectory(_write(tmp_path / "r.csv", ["t", "lat", "lon", "alt"], rows),
                               GeodeticOrigin(lat_deg=lat, lon_deg=lon, height_m=h))
    at_north, at_east = traj.sample(1.0).position, traj.sample(2.0).position
    assert at_north[0] == pytest.approx(0.0, abs=1e-6)
    assert at_north[1] == pytest.approx(1000.0, abs=2e-3)
    assert at_east[0] == pytest.approx(1000.0, abs=1e-3)
    assert at_east[1] == pytest.approx(1000.0**2 * math.tan(phi) / (2.0 * (n + h)), abs=1e-3)


GOOD_HEADER = ["t", "x", "y", "z"]
GOOD_ROWS = [[0, 0, 0, 1], [1, 1, 0, 1], [2, 2, 0, 1], [3, 3, 0, 1], [4, 4, 0, 1]]


def _rows_with(row, col, value):
    rows = [list(r) for r in GOOD_ROWS]
    rows[row][col] = value
    return rows


@pytest.mark.parametrize(
    ("header", "rows", "row", "column", "problem"),
    [
        (["x", "y", "z"], [r[1:] for r in GOOD_ROWS], 1, "t", "missing required column"),
        (["t", "x", "y"], [r[:3] for r in GOOD_ROWS], 1, "z", "missing required column"),
        (["t", "lat", "lon"], [r[:3] for r in GOOD_ROWS], 1, "alt", "missing required column"),
        (["t", "x", "y", "z", "lat"], [[*r, 0] for r in GOOD_ROWS], 1, None, "both"),
        (["t", "speed"], [r[:2] for r in GOOD_ROWS], 1, None, "no coordinates"),
        (["t", "x", "x", "z"], GOOD_ROWS, 1, "x", "twice"),
        (GOOD_HEADER, _rows_with(2, 1, "abc"), 4, "x", "not a number"),
        (GOOD_HEADER, _rows_with(2, 2, ""), 4, "y", "empty cell"),
        (GOOD_HEADER, _rows_with(3, 3, "nan"), 5, "z", "not finite"),
        (GOOD_HEADER, _rows_with(1, 1, "inf"), 3, "x", "not finite"),
        (GOOD_HEADER, _rows_with(3, 0, 2), 5, "t", "not after"),
        (GOOD_HEADER, _rows_with(3, 0, 1.5), 5, "t", "not after"),
        (GOOD_HEADER, GOOD_ROWS[:3], None, None, "at least 4 data rows"),
        (GOOD_HEADER, [*GOOD_ROWS[:3], [3, 1, 2]], 5, None, "expected 4 cells"),
        (["t", "lat", "lon", "alt"], _rows_with(1, 1, 91), 3, "lat", "outside"),
        (["t", "lat", "lon", "alt"], _rows_with(1, 2, -181), 3, "lon", "outside"),
        (["t", "x", "y", "z", "yaw"], [[*r, "north"] for r in GOOD_ROWS], 2, "yaw", "not a number"),
    ],
)
def test_bad_files_are_refused_naming_file_row_and_column(
    tmp_path, header, rows, row, column, problem
):
    path = _write(tmp_path / "bad.csv", header, rows)
    with pytest.raises(TrajectoryFileError) as info:
        load_csv_trajectory(path)
    err = info.value
    assert (err.path, err.row, err.column) == (str(path), row, column)
    assert problem in err.problem
    msg = str(err)
    assert "\n" not in msg and str(path) in msg
    assert (f"row {row}" in msg) == (row is not None)
    assert (f"column {column!r}" in msg) == (column is not None)


def test_missing_and_empty_files_are_refused(tmp_path):
    with pytest.raises(TrajectoryFileError, match="file not found"):
        load_csv_trajectory(tmp_path / "nope.csv")
    (tmp_path / "empty.csv").write_text("\n\n")
    with pytest.raises(TrajectoryFileError, match="empty file"):
        load_csv_trajectory(tmp_path / "empty.csv")


def test_smoothing_spline_tames_noisy_logs(tmp_path, rng):
    t = np.arange(0.0, 20.0, 0.1)
    p, _, _ = _truth(t)
    noisy = p + rng.normal(0.0, 0.05, p.shape)  # 5 cm position noise, like an RTK log
    rows = [[a, *xyz] for a, xyz in zip(t, noisy, strict=True)]
    path = _write(tmp_path / "n.csv", GOOD_HEADER, rows)
    interp = load_csv_trajectory(path)
    smooth = load_csv_trajectory(path, smoothing=1.0)
    ts = np.linspace(1.0, 18.0, 300)
    _, vt, _ = _truth(ts)

    def v_rms(traj):
        err = [traj.sample(s).velocity - vv for s, vv in zip(ts, vt, strict=True)]
        return np.sqrt(np.mean(np.square(err)))

    # Interpolating 5 cm noise at 10 Hz differentiates it to ~0.5–1 m/s of velocity noise; the
    # smoothing spline must be several times better.
    assert v_rms(smooth) < 0.25 * v_rms(interp)


def test_committed_example_files_describe_the_same_flight():
    # tests/data/zf_f1200_{enu,wgs84}.csv: the ZF-F1200 of paper trial 0 (seed 0) at 1 Hz, written
    # with 0.1 mm (ENU) and 1e-10° ≈ 0.01 mm (WGS84) resolution around the default origin.
    from pathlib import Path

    from testbed.sim.trajectories import paper_trial

    data = Path(__file__).parents[1] / "data"
    enu = load_csv_trajectory(data / "zf_f1200_enu.csv")
    geo = load_csv_trajectory(data / "zf_f1200_wgs84.csv", GeodeticOrigin())
    ref = paper_trial(0, seed=0).vehicle("zf_f1200").trajectory
    for t in enu.times:
        truth = ref.sample(t).position
        assert np.max(np.abs(enu.sample(t).position - truth)) < 1e-4
        assert np.max(np.abs(geo.sample(t).position - truth)) < 1e-4
    assert enu.sample(5.0).yaw == pytest.approx(paper_trial(0, seed=0).heading, abs=1e-4)
