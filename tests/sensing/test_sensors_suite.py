"""Sensor suite end to end: real vehicles in a PyBullet world → GNSS, beacons, radar, LRF, CSVs."""

from __future__ import annotations

import csv
import dataclasses
import math

import numpy as np
import pytest
from scipy import stats

from testbed.errors import ConfigError
from testbed.sensing.suite import (
    BEACON_COLUMNS,
    DEFAULT_SENSORS_TOML,
    GNSS_COLUMNS,
    LRF_COLUMNS,
    RADAR_COLUMNS,
    SensorLog,
    SensorsConfig,
    SensorSuite,
    VehicleSensors,
    load_sensors_config,
    vehicle_sensors,
)
from testbed.sim.state import VehicleState
from testbed.sim.vehicle import Vehicle
from testbed.sim.world import World

M300_POS, ZF_POS = np.array([0.0, 0.0, 15.0]), np.array([-8.0, 0.0, 14.0])


def test_config_file_documents_exactly_the_defaults():
    assert load_sensors_config(DEFAULT_SENSORS_TOML) == SensorsConfig()


def _fly(seed: int, epochs: int = 100):
    with World(seed=seed) as world:
        m300 = Vehicle(world, "m300", "m300", M300_POS)
        zf = Vehicle(world, "zf_f1200", "zf1200", ZF_POS)
        specs = [vehicle_sensors(m300, "10.0.0.1", rtk=True, radar=True, lrf_target="zf1200"),
                 vehicle_sensors(zf, "10.0.0.2")]
        suite = SensorSuite(specs, SensorsConfig(), seed, world)
        log, obs = SensorLog(), []
        for _ in range(epochs):  # 10 s at 10 Hz of hovering
            world.step(24)
            o = suite.observe(world.time, [m300.state(), zf.state()])
            obs.append(o)
            log.add(o)
        return suite, log, obs, zf.airframe.span_m


@pytest.mark.slow
def test_hovering_pair_observations_match_their_models(tmp_path):
    suite, log, obs, zf_span = _fly(seed=3)
    cfg = suite.config
    truth = {"m300": M300_POS, "zf1200": ZF_POS}  # hovering: the vehicles stay put (< 1 cm)
    d_true = float(np.linalg.norm(M300_POS - ZF_POS))
    # beacons: hovering ⇒ v_rel ≈ 0 ⇒ one per T_max = 1 s each way; reception ≈ 1 at 8 m
    recs = [r for o in obs for r in o.beacons]
    for rx, tx in (("m300", "zf1200"), ("zf1200", "m300")):
        mine = [r for r in recs if r.receiver == rx]
        assert 9 <= len(mine) <= 11
        assert all(r.truth_sender == tx and r.beacon.d_id == suite.specs[tx].d_id for r in mine)
        assert all(abs(r.true_distance_m - d_true) < 0.01 for r in mine)
        z = [(r.rssi_dbm - float(cfg.radio.mean_rx_power_dbm(d_true))) /
             cfg.radio.shadowing_sigma_db for r in mine]
        assert np.all(np.abs(z) < 5)
        gnss = cfg.gnss_rtk if suite.specs[tx].rtk else cfg.gnss
        bound = 5 * np.hypot(gnss.bias_sigma, gnss.white_sigma) + 0.006  # + wire quantisation
        for r in mine:
            err = suite.origin.to_enu(r.beacon.geodetic()) - truth[tx]
            assert np.all(np.abs(err) < bound)
    # radar on the M300: one scan per epoch; the ZF is detected with Pd(8.06 m)
    ranges = [d.range_m for o in obs for d in o.radar if d.truth == "zf1200"]
    p = float(cfg.radar.detection_probability(d_true))
    lo, hi = stats.binom.interval(0.999, 100, p)
    assert lo <= len(ranges) <= hi
    assert np.all(np.abs(np.array(ranges) - d_true) < 5 * cfg.radar.sigma_range_m)
    # LRF: every shot hits the ZF's surface, nearer than its centre by at most half its span
    shots = [m for o in obs for m in o.lrf]
    assert len(shots) == 100 and all(m.hit == "zf1200" for m in shots)
    mount = M300_POS + np.array(cfg.lrf.mount_offset_m)  # level, yaw 0: FLU = ENU
    centre = float(np.linalg.norm(ZF_POS - mount))
    assert all(centre - zf_span / 2 < m.true_range_m < centre for m in shots)
    # CSVs: the documented columns, one row per record
    paths = log.write(tmp_path)
    for name, cols, n in (("radar.csv", RADAR_COLUMNS, len(log.radar)),
                          ("beacons.csv", BEACON_COLUMNS, len(recs)),
                          ("lrf.csv", LRF_COLUMNS, 100), ("gnss.csv", GNSS_COLUMNS, 200)):
        with open(paths[name], newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert list(rows[0].keys()) == cols and len(rows) == n
        if name == "beacons.csv":
            assert float(rows[0]["rssi_dbm"]) == pytest.approx(recs[0].rssi_dbm, abs=0)


def test_same_seed_same_numbers():
    _, a, _, _ = _fly(seed=8, epochs=30)
    _, b, _, _ = _fly(seed=8, epochs=30)
    _, c, _, _ = _fly(seed=9, epochs=30)
    assert (a.radar, a.beacons, a.lrf, a.gnss) == (b.radar, b.beacons, b.lrf, b.gnss)
    assert a.gnss != c.gnss


def _state(name: str, t: float, pos, vel) -> VehicleState:
    return VehicleState(name, t, np.asarray(pos, float), np.asarray(vel, float),
                        np.array([0, 0, 0, 1.0]), np.zeros(3))


def test_beacon_rate_adapts_to_the_neighbourhood_speed():
    # Two vehicles closing at 20 m/s (no world needed): once each has heard the other, the
    # interval is clip(4 m / 20 m/s, 0.1, 1) = 0.2 s instead of 1 s.
    specs = [VehicleSensors("a", "10.0.0.1", "quadrotor", (0, 0, 0)),
             VehicleSensors("b", "10.0.0.2", "hexacopter", (0, 0, 0))]
    suite = SensorSuite(specs, seed=1)
    dt, sent = 0.01, {"a": [], "b": []}
    for k in range(400):  # 4 s, positions 80 m → 0 m apart
        t = k * dt
        st = [_state("a", t, [10 * t - 40, 0, 20], [10, 0, 0]),
              _state("b", t, [40 - 10 * t, 0, 20], [-10, 0, 0])]
        for r in suite.observe(t, st).beacons:
            sent[r.truth_sender].append(r.beacon.t)
    for times in sent.values():
        gaps = np.diff(times)
        # relative speed measured by noisy GNSS (σ_v 0.1 m/s): 4/20 s within a few percent
        assert gaps[0] <= 1.0 + dt and np.median(gaps[2:]) == pytest.approx(0.2, abs=0.02)


def test_suite_input_errors():
    specs = [VehicleSensors("a", "10.0.0.1", "quadrotor", (0, 0, 0))]
    suite = SensorSuite(specs)
    with pytest.raises(ConfigError, match="no state for a"):
        suite.observe(0.0, [])
    with pytest.raises(ConfigError, match="D-IDs"):
        SensorSuite([*specs, VehicleSensors("b", "10.0.0.1", "quadrotor", (0, 0, 0))])
    with pytest.raises(ConfigError, match="needs a world"):
        SensorSuite([VehicleSensors("a", "10.0.0.1", "quadrotor", (0, 0, 0), lrf_target="b")])
    assert math.isfinite(suite.config.radio.mean_range_m)


def test_a_vehicle_in_between_hides_the_one_behind_from_the_radar():
    # Real airframe collision shapes: a third vehicle halfway on the M300–ZF line occludes the ZF.
    with World(seed=0) as world:
        m300 = Vehicle(world, "m300", "m300", M300_POS)
        zf = Vehicle(world, "zf_f1200", "zf1200", ZF_POS)
        mid = Vehicle(world, "m300", "blocker", (M300_POS + ZF_POS) / 2)
        cfg = SensorsConfig()
        cfg = dataclasses.replace(cfg, radar=dataclasses.replace(
            cfg.radar, pd_max=1.0, pd_r50_m=1e3, clutter_rate_per_scan=0.0))  # Pd = 1
        suite = SensorSuite([vehicle_sensors(m300, "10.0.0.1", radar=True),
                       vehicle_sensors(zf, "10.0.0.2"), vehicle_sensors(mid, "10.0.0.3")],
                      cfg, 0, world)
        seen = []
        for _ in range(20):
            world.step(24)
            o = suite.observe(world.time, [m300.state(), zf.state(), mid.state()])
            seen += [d.truth for d in o.radar]
        assert seen.count("blocker") == 20 and "zf1200" not in seen
