"""Feature-level sensing (testbed.swarm.sensing) against its model by Monte Carlo.

Tolerances: a detection frequency over N Bernoulli trials has std √(p(1−p)/N), a sample std of
N normals has relative std ≈ 1/√(2N), a Poisson mean over N epochs has std √(λ/N); every check
allows 4 such standard deviations (a false failure about once in 16 000 runs per check).
"""

import json
import math

import numpy as np
import pytest

from testbed.errors import ConfigError
from testbed.sensing.gnss import GnssErrorModel
from testbed.sensing.radar import RadarConfig
from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.sensing import (
    BeaconInbox,
    CameraPerformance,
    GnssBeacon,
    SensingConfig,
    SwarmGnss,
    VDSensing,
    d_id,
    h20_wide_fov_deg,
    node_of,
)

NO_RADAR = RadarConfig(pd_max=0.0, clutter_rate_per_scan=0.0)
CAM = CameraPerformance(false_positives_per_frame=0.0)


def _sense(cfg, p, v, epochs, seed=0):
    s = VDSensing(cfg, ["quad"] * len(p), ["black"] * len(p))
    rng = np.random.default_rng(seed)
    return [s.sense(0.1 * k, p, v, rng) for k in range(epochs)]


def test_h20_fov_consistent_with_diagonal():
    h, v = h20_wide_fov_deg()
    t = lambda a: math.tan(math.radians(a) / 2)  # noqa: E731
    assert t(h) ** 2 + t(v) ** 2 == pytest.approx(t(82.9) ** 2)
    assert t(h) / t(v) == pytest.approx(4 / 3)


@pytest.mark.slow
def test_camera_recall_per_bin_and_range_noise():
    # Observer at the origin heading east; targets on the x axis in each distance bin (and one
    # beyond the last bin). Six cameras cover every azimuth.
    ranges = np.array([5.0, 15.0, 30.0, 60.0, 90.0])
    p = np.vstack([[0, 0, 0], np.column_stack([ranges, np.arange(5) * 1e-3, np.zeros(5)])])
    v = np.zeros_like(p)
    v[0] = [5, 0, 0]
    N = 1500
    eps = _sense(SensingConfig(radar=NO_RADAR, camera=CAM), p, v, N)
    seen = np.zeros(5)
    logerr = [[] for _ in range(5)]
    for e in eps:
        for pid, j in zip(e.pids[0], e.truth[0], strict=True):
            seen[j - 1] += 1
            logerr[j - 1].append(math.log(pid.polar.r / ranges[j - 1]))
    want = np.array([*CAM.recall, 0.0])
    tol = 4 * np.sqrt(want * (1 - want) / N) + 1e-9
    assert np.all(np.abs(seen / N - want) <= tol)
    allerr = np.concatenate([np.array(x) for x in logerr[:4]])
    assert allerr.std() == pytest.approx(CAM.sigma_ln, rel=4 / math.sqrt(2 * allerr.size))
    assert abs(allerr.mean()) < 4 * CAM.sigma_ln / math.sqrt(allerr.size)


def test_camera_fov_limits():
    # One forward camera: a target behind is never seen; with six, a target at 40° elevation
    # (above the 27.9° half-FOV) is never seen either, one at 20° is.
    p = np.array([[0, 0, 0], [-20, 0, 0], [20 * math.cos(0.7), 0, 20 * math.sin(0.7)],
                  [20 * math.cos(0.35), 5, 20 * math.sin(0.35)]])
    v = np.zeros_like(p)
    v[0] = [5, 0, 0]
    one = _sense(SensingConfig(radar=NO_RADAR, camera=CAM, camera_count=1), p, v, 200)
    six = _sense(SensingConfig(radar=NO_RADAR, camera=CAM), p, v, 200)
    assert all(1 not in e.truth[0] for e in one)
    assert all(2 not in e.truth[0] for e in six)
    assert sum(3 in e.truth[0] for e in six) > 150
    assert sum(1 in e.truth[0] for e in six) > 150
    # "sphere" coverage: the 40° target is seen with the bin's recall (0.90 at 20 m).
    sph = _sense(SensingConfig(radar=NO_RADAR, camera=CAM, vd_coverage="sphere"), p, v, 200)
    assert sum(2 in e.truth[0] for e in sph) > 150
    with pytest.raises(ConfigError):
        SensingConfig(vd_coverage="dome")


def test_radar_detection_probability_and_noise():
    # Radar only (no cameras), target at the logistic's midpoint r50 = 25 m: Pd = pd_max / 2.
    rc = RadarConfig(clutter_rate_per_scan=0.0)
    p = np.array([[0, 0, 0], [25.0, 0, 0]])
    v = np.zeros_like(p)
    N = 3000
    eps = _sense(SensingConfig(radar=rc, camera_count=0), p, v, N)
    r = np.array([pid.polar.r for e in eps for pid in e.pids[0]])
    pd = float(rc.detection_probability(25.0))
    assert r.size / N == pytest.approx(pd, abs=4 * math.sqrt(pd * (1 - pd) / N))
    assert r.std() == pytest.approx(rc.sigma_range_m, rel=4 / math.sqrt(2 * r.size))


def test_false_alarm_rate_is_poisson_mean():
    rc = RadarConfig(pd_max=0.0, clutter_rate_per_scan=0.5)
    cam = CameraPerformance(recall=(0, 0, 0, 0), false_positives_per_frame=0.05)
    p = np.array([[0, 0, 0], [300.0, 300, 0]])
    N = 3000
    eps = _sense(SensingConfig(radar=rc, camera=cam), p, np.zeros_like(p), N)
    lam = 0.5 + 0.05 * 6
    k = np.array([len(e.pids[0]) for e in eps])
    assert all(t == -1 for e in eps for t in e.truth[0])
    assert k.mean() == pytest.approx(lam, abs=4 * math.sqrt(lam / N))


def test_gnss_bias_stationary_and_correlated():
    # Oracle: the Ornstein–Uhlenbeck process has stationary std σ_b and lag-τ correlation
    # exp(−τ/T). 4000 nodes, fixes at 0 and 60 s.
    m = GnssErrorModel(horizontal_bias_sigma_m=2.0, vertical_bias_sigma_m=3.0,
                       bias_time_constant_s=100.0, horizontal_white_sigma_m=0.0,
                       vertical_white_sigma_m=0.0)
    n = 4000
    g = SwarmGnss(n, m, np.random.default_rng(5))
    z = np.zeros((n, 3))
    a, _ = g.fix(np.arange(n), 0.0, z, z)
    b, _ = g.fix(np.arange(n), 60.0, z, z)
    assert b[:, 0].std() == pytest.approx(2.0, rel=4 / math.sqrt(2 * n))
    assert b[:, 2].std() == pytest.approx(3.0, rel=4 / math.sqrt(2 * n))
    rho = np.corrcoef(a[:, 0], b[:, 0])[0, 1]
    assert rho == pytest.approx(math.exp(-0.6), abs=4 * (1 - math.exp(-1.2)) / math.sqrt(n))
    with pytest.raises(ConfigError):
        g.fix([0], 30.0, z[:1], z[:1])


def test_beacon_inbox_gate_and_rssi_range():
    ch = LogDistanceChannel()
    g = SwarmGnss(3, GnssErrorModel(), np.random.default_rng(0))
    box = BeaconInbox(3, g, ch, ["quad", "hex", "quad"], ["red", "black", "grey"], 120.0)
    rssi = float(ch.mean_rx_power_dbm(50.0))
    box.on_beacon(np.array([0]), np.array([rssi]), GnssBeacon(1, 7, 0.5, np.array([50.0, 0, 0]),
                                                                 np.ones(3)))
    box.on_beacon(np.array([0]), np.array([rssi]), GnssBeacon(2, 3, 0.5, np.array([500.0, 0, 0]),
                                                                 np.ones(3)))
    ads = box.take(0, np.zeros(3))
    assert [a.d_id for a in ads] == [d_id(1)]  # node 2 is beyond the 120 m gate
    assert ads[0].rssi_range == pytest.approx(50.0)
    assert ads[0].rssi_range_sigma == pytest.approx(50.0 * ch.sigma_ln_range)
    assert ads[0].airframe == "hex" and ads[0].colour == "black"
    assert box.take(0, np.zeros(3)) == []  # taken once
    assert node_of(d_id(300)) == 300


def test_camera_performance_from_eval(tmp_path):
    ev = {"recall_by_range": [{"range_m": [3, 10], "recall": 0.9},
                              {"range_m": [10, 20], "recall": None}],
          "false_positives_per_frame": 0.2, "class_accuracy": 0.8,
          "vd_errors_with_calibration_error": {"all": {"range_rel_error_median": 0.06745,
                                                       "bearing_error_deg_median": 1.1774}}}
    f = tmp_path / "detector_eval.json"
    f.write_text(json.dumps(ev))
    c = CameraPerformance.from_eval(f)
    assert c.recall == (0.9, 0.0) and c.false_positives_per_frame == 0.2
    # Gaussian median |x| = 0.6745 σ; Rayleigh median = 1.1774 σ per axis.
    assert c.sigma_ln == pytest.approx(0.1) and c.bearing_sigma_deg == pytest.approx(1.0)
    assert str(f) in c.source
    with pytest.raises(ConfigError):
        CameraPerformance.from_eval(tmp_path / "missing.json")
    with pytest.raises(ConfigError):
        CameraPerformance(recall=(1.5, 0.5, 0.5, 0.5))
