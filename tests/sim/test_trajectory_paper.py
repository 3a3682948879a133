"""The paper's M300 / ZF-F1200 scenario (§IV-A): geometry, reproducibility, smoothness, end."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.errors import ConfigError
from testbed.sim.trajectories import (
    PaperScenarioConfig,
    RampedVelocityTrajectory,
    paper_scenario,
    paper_trial,
)


def _start_vectors(trials):
    return np.array([[*t.vehicle("m300").position, t.heading] for t in trials])


def test_same_seed_same_trials_and_each_trial_stands_alone():
    a = paper_scenario(10, seed=3)
    b = paper_scenario(10, seed=3)
    assert len(a) == 10
    np.testing.assert_array_equal(_start_vectors(a), _start_vectors(b))
    # Trial i does not depend on how many trials are drawn, nor on drawing the others at all.
    np.testing.assert_array_equal(_start_vectors(paper_scenario(4, seed=3)), _start_vectors(a[:4]))
    np.testing.assert_array_equal(_start_vectors([paper_trial(7, seed=3)]), _start_vectors(a[7:8]))
    # Different trials and different seeds give different draws.
    assert len({tuple(r) for r in _start_vectors(a)}) == 10
    assert not np.array_equal(_start_vectors(paper_scenario(10, seed=4)), _start_vectors(a))


def test_initial_geometry_matches_the_paper():
    cfg = PaperScenarioConfig()
    for trial in paper_scenario(10, seed=0):
        m300, zf = trial.vehicle("m300"), trial.vehicle("zf_f1200")
        assert (m300.airframe, zf.airframe) == ("m300", "zf_f1200")
        fwd = np.array([np.cos(trial.heading), np.sin(trial.heading), 0.0])
        assert m300.position[2] == pytest.approx(15.0) and zf.position[2] == pytest.approx(10.0)
        gap = m300.position - zf.position
        assert gap @ fwd == pytest.approx(8.0, abs=1e-12)  # 8 m behind along the heading
        assert np.hypot(*gap[:2]) == pytest.approx(8.0, abs=1e-12)  # and not to the side
        assert np.all(np.abs(m300.position[:2]) <= cfg.area_half_width)
        assert m300.yaw == zf.yaw == trial.heading
        for v in (m300, zf):  # the reference starts where the vehicle is spawned, hovering
            p = v.trajectory.sample(0.0)
            np.testing.assert_array_equal(p.position, v.position)
            assert np.all(p.velocity == 0) and p.yaw == trial.heading


def test_end_state_matches_the_paper_numbers():
    # Paper: 10 s at 2 m/s forward + 2 m/s up (M300) and 2.5 + 2.5 (ZF) from 15 m / 10 m, 8 m
    # apart: M300 ends 20 m forward at 35 m, ZF 25 m forward at 35 m, so 8 − 5 = 3 m behind.
    for trial in paper_scenario(10, seed=1):
        fwd = np.array([np.cos(trial.heading), np.sin(trial.heading), 0.0])
        m300, zf = trial.vehicle("m300"), trial.vehicle("zf_f1200")
        pm = m300.trajectory.sample(trial.duration + 5.0)
        pz = zf.trajectory.sample(trial.duration + 5.0)
        assert pm.position[2] == pytest.approx(35.0, abs=1e-9)
        assert pz.position[2] == pytest.approx(35.0, abs=1e-9)
        assert (pm.position - m300.position) @ fwd == pytest.approx(20.0, abs=1e-9)
        assert (pm.position - pz.position) @ fwd == pytest.approx(3.0, abs=1e-9)
        assert np.hypot(*(pm.position - pz.position)[:2]) == pytest.approx(3.0, abs=1e-9)
        assert np.all(pm.velocity == 0) and np.all(pz.velocity == 0)
        # Between the ramps the velocity is exactly the paper's.
        t_mid = trial.motion_start + 5.0
        np.testing.assert_allclose(zf.trajectory.sample(t_mid).velocity, 2.5 * fwd + [0, 0, 2.5])
        np.testing.assert_allclose(m300.trajectory.sample(t_mid).velocity, 2.0 * fwd + [0, 0, 2.0])


def test_reference_is_smooth_and_self_consistent():
    trial = paper_trial(0, seed=0)
    ref = trial.vehicle("zf_f1200").trajectory
    cfg = PaperScenarioConfig()
    dt = 1e-3
    ts = np.arange(-0.5, ref.duration + 0.5, dt)
    pts = [ref.sample(t) for t in ts]
    pos = np.array([p.position for p in pts])
    vel = np.array([p.velocity for p in pts])
    acc = np.array([p.acceleration for p in pts])
    speed = np.hypot(2.5, 2.5)
    a_max = speed * 15.0 / 8.0 / cfg.ramp_time  # peak of v·s'(τ)/T for the quintic ramp
    j_max = speed * 10.0 / np.sqrt(3.0) / cfg.ramp_time**2  # peak of v·s''(τ)/T²
    # Continuity: no step larger than the peak rate times the step (plus rounding).
    assert np.max(np.linalg.norm(np.diff(vel, axis=0), axis=1)) <= a_max * dt * (1 + 1e-6)
    assert np.max(np.linalg.norm(np.diff(acc, axis=0), axis=1)) <= j_max * dt * (1 + 1e-6)
    assert np.max(np.linalg.norm(acc, axis=1)) == pytest.approx(a_max, rel=1e-3)
    # Oracle: central differences of position give velocity, of velocity give acceleration, to
    # O(dt²·|third derivative|) ≤ dt²·j_max / 6 (+ float rounding ~1e-12 / dt).
    fd_v = (pos[2:] - pos[:-2]) / (2 * dt)
    assert np.max(np.abs(fd_v - vel[1:-1])) < j_max * dt**2 / 6 + 1e-8
    snap_max = speed * 60.0 / cfg.ramp_time**3  # |s'''(τ)| ≤ 60 at the ramp ends
    fd_a = (vel[2:] - vel[:-2]) / (2 * dt)
    assert np.max(np.abs(fd_a - acc[1:-1])) < snap_max * dt**2 / 6 + 1e-8


def test_ramped_reference_rejects_bad_timing():
    with pytest.raises(ConfigError, match="cruise_time"):
        RampedVelocityTrajectory((0, 0, 0), (1, 0, 0), ramp_start=1, ramp_time=3, cruise_time=2)
    with pytest.raises(ConfigError, match="ramp_time"):
        RampedVelocityTrajectory((0, 0, 0), (1, 0, 0), ramp_start=1, ramp_time=0, cruise_time=2)
    with pytest.raises(ConfigError, match="trials"):
        paper_scenario(0)
    with pytest.raises(ConfigError, match="ramp_time"):
        PaperScenarioConfig(ramp_time=11.0)


# The closed-loop flight of the scenario (all ten trials, both airframes, tracking, tilt, heading
# and end point) is tested in tests/test_flight_control.py::test_paper_scenario_all_ten_trials_
# are_tracked; this file tests the references themselves.
