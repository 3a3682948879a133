"""Recorded flights replayed faithfully: trajectory shaping (GCV, airframe limits), the kinematic
follow mode, the fidelity report with its warning and ``--strict``, and the paper replay untouched.

Real data: the NTU VIRAL total-station excerpt in ``tests/data`` (see its README); its copy
displaced 8 m is written per test (two bodies on one path would collide).
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
from scipy.interpolate import make_smoothing_spline
from scipy.spatial.transform import Rotation

from testbed.cli import main
from testbed.experiments.flight import disable_vehicle_contacts
from testbed.experiments.recorded_scenario import RecordedOptions, recorded_plan
from testbed.experiments.replay import ReplayConfig, plan_trials, trial_settings
from testbed.experiments.replay_fidelity import (
    FIDELITY_THRESHOLD_M,
    FidelityProbe,
    fidelity_summary,
    fidelity_warnings,
)
from testbed.experiments.replay_trial import replay_world
from testbed.sim.airframe import load_airframe
from testbed.sim.kinematic import KinematicPath, KinematicVehicle, flat_attitude
from testbed.sim.trajectories.importers import load_flight_logs
from testbed.sim.trajectories.recorded import (
    AUTO,
    FlightLimits,
    RecordedTrajectory,
    check_limits,
    fixable_limits,
    shape_to_limits,
    shaping_error_p95,
    smoothing_lambda,
)
from testbed.sim.vehicle import Vehicle
from testbed.sim.world import World

DATA = Path(__file__).parents[1] / "data"
VIRAL = DATA / "viral_eee_01_leica_pose_excerpt.csv"
G = 9.80665


def _noisy_circle(rate_hz: float = 10.0, seconds: float = 30.0, sigma: float = 0.05):
    """Samples of a 10 m circle flown at 1 m/s with Gaussian noise, and the noiseless truth."""
    t = np.arange(0.0, seconds, 1.0 / rate_hz)
    truth = np.column_stack([10 * np.cos(t / 10), 10 * np.sin(t / 10), 5 + 0.1 * t])
    noisy = truth + np.random.default_rng(1).normal(0.0, sigma, truth.shape)
    return t, noisy, truth


def _displaced_copy(src: Path, out: Path, dx: float = 8.0) -> Path:
    """``src`` as a testbed CSV, displaced ``dx`` m east."""
    (log,), _ = load_flight_logs([src])
    rows = ["t,x,y,z"] + [",".join(repr(float(v)) for v in (t, p[0] + dx, p[1], p[2]))
                          for t, p in zip(log.times, log.positions, strict=True)]
    out.write_text("\n".join(rows) + "\n")
    return out


def _fly(paths, opts: RecordedOptions) -> dict:
    """Physics only (no camera, no detector): fly the plan's first trial, return its fidelity."""
    plan = recorded_plan([str(p) for p in paths], 1, 0, opts)
    settings = trial_settings(ReplayConfig(trajectory=tuple(map(str, paths)), recorded=opts),
                              plan)
    world, vehicles = replay_world(plan.trials[0], settings)
    try:
        probe = FidelityProbe(world, {n: vehicles[n].body_id for n in settings.fidelity_refs},
                              settings.fidelity_refs)
        world.run_until(plan.trials[0].duration)
        return fidelity_summary([probe.result()], plan.shaping)
    finally:
        world.close()


# -- shaping ------------------------------------------------------------------------------------
def test_auto_smoothing_is_scipys_gcv_and_beats_the_raw_samples():
    t, noisy, truth = _noisy_circle()
    ref = RecordedTrajectory(t, noisy, smoothing=AUTO)
    for k in range(3):
        expected = make_smoothing_spline(t, noisy[:, k], lam=None)
        np.testing.assert_allclose(ref.derivative_at(t, 0)[:, k], expected(t), atol=1e-9)
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e**2, axis=1))))  # noqa: E731
    assert rms(ref.derivative_at(t, 0) - truth) < 0.6 * rms(noisy - truth)
    # the λ reported is the one GCV chose: refitting with it gives the same curve
    for k, lam in enumerate(ref.lambdas):
        again = make_smoothing_spline(t, noisy[:, k], lam=lam)
        np.testing.assert_allclose(again(t), ref.derivative_at(t, 0)[:, k], atol=1e-7)


def test_smoothing_lambda_recovers_a_known_penalty():
    t, noisy, _ = _noisy_circle()
    for lam in (1e-3, 0.1, 10.0):
        spline = make_smoothing_spline(t, noisy[:, 0], lam=lam)
        assert smoothing_lambda(spline, t, noisy[:, 0])[0] == pytest.approx(lam, rel=1e-6)


def test_limit_check_flags_the_exact_spline_and_passes_the_gcv_one():
    t, noisy, _ = _noisy_circle()
    limits = FlightLimits.of(load_airframe("m300"))
    assert limits.accel == pytest.approx(G * math.tan(math.radians(35.0)))
    assert limits.jerk == pytest.approx(G * math.radians(150.0))
    exact = check_limits(RecordedTrajectory(t, noisy), limits)
    shaped = check_limits(RecordedTrajectory(t, noisy, smoothing=AUTO), limits)
    assert not exact.ok and "accel" in exact.exceeded and exact.peak_accel > limits.accel
    assert shaped.ok, shaped.as_dict()
    # a circle of 10 m at 1 m/s: 0.1 m/s² centripetal
    assert shaped.peak_accel == pytest.approx(0.1, abs=0.1)
    assert shaped.as_dict()["limits_ok"] is True


def _aggressive_step(sigma: float = 0.02):
    """10 Hz samples of a 3 m sideways dash (tanh, 0.5 s) with light noise: GCV keeps more
    acceleration than a 35° tilt gives."""
    t = np.arange(0.0, 12.0, 0.1)
    x = 3.0 * np.tanh((t - 6.0) / 0.5)
    pos = np.column_stack([x, np.zeros_like(t), np.full_like(t, 10.0)])
    return t, pos + np.random.default_rng(2).normal(0.0, sigma, pos.shape)


def test_lambda_raise_stops_at_the_first_doubling_within_the_limits():
    t, pos = _aggressive_step()
    limits = FlightLimits.of(load_airframe("m300"))
    gcv = RecordedTrajectory(t, pos, smoothing=AUTO)
    assert not check_limits(gcv, limits).ok
    shaped, check = shape_to_limits(gcv, limits, FIDELITY_THRESHOLD_M)
    assert check.ok, check.as_dict()
    ratio = np.array(shaped.lambdas) / np.array(gcv.lambdas)
    doublings = np.log2(ratio)
    np.testing.assert_allclose(doublings, np.round(doublings), atol=1e-9)
    assert np.all(ratio > 1.0)  # accel and tilt involve every axis
    half = RecordedTrajectory(t, pos, smoothing=AUTO,
                              axis_lambdas=tuple(np.array(shaped.lambdas) / 2))
    assert not check_limits(half, limits).ok  # one doubling fewer still exceeds a limit
    assert shaping_error_p95(shaped) <= FIDELITY_THRESHOLD_M
    assert check_limits(shaped, limits).as_dict() == check.as_dict()


def test_lambda_raise_stops_before_the_shaping_error_exceeds_its_budget():
    t, pos = _aggressive_step()
    limits = FlightLimits.of(load_airframe("m300"))
    gcv = RecordedTrajectory(t, pos, smoothing=AUTO)
    shaped, check = shape_to_limits(gcv, limits, 0.06)
    assert not check.ok and shaping_error_p95(shaped) <= 0.06
    doubled = RecordedTrajectory(t, pos, smoothing=AUTO,
                                 axis_lambdas=tuple(np.array(shaped.lambdas) * 2))
    assert shaping_error_p95(doubled) > 0.06


def test_a_gcv_fit_within_the_limits_is_kept_and_a_sustained_climb_is_not_smoothed():
    t, noisy, _ = _noisy_circle()
    limits = FlightLimits.of(load_airframe("m300"))
    gcv = RecordedTrajectory(t, noisy, smoothing=AUTO)
    assert shape_to_limits(gcv, limits, FIDELITY_THRESHOLD_M)[0] is gcv
    climb = noisy + np.column_stack([np.zeros_like(t), np.zeros_like(t), 6.0 * t])
    steep = RecordedTrajectory(t, climb, smoothing=AUTO)
    check = check_limits(steep, limits)
    assert "speed_z" in check.exceeded and "speed_z" not in fixable_limits(steep, check)
    shaped, after = shape_to_limits(steep, limits, FIDELITY_THRESHOLD_M)
    assert shaped.lambdas == steep.lambdas and after.exceeded == ["speed_z"]


def _two_hovering_on_one_spot(filtered: bool):
    """Two vehicles hovering at one point for 1 s; their bodies' contact points and the largest
    drift from the point (m)."""
    world = World(seed=0)
    try:
        a = Vehicle(world, "m300", "a", (0.0, 0.0, 10.0), 0.0)
        b = Vehicle(world, "zf_f1200", "b", (0.0, 0.0, 10.0), 0.0)
        if filtered:
            disable_vehicle_contacts(world, [a.body_id, b.body_id])
        world.run_until(1.0)
        contacts = pb.getContactPoints(a.body_id, b.body_id, physicsClientId=world.client)
        drift = max(float(np.linalg.norm(v.state().position - [0.0, 0.0, 10.0])) for v in (a, b))
        hit = pb.rayTest([0.0, 0.0, 20.0], [0.0, 0.0, 0.5], physicsClientId=world.client)[0][0]
        return len(contacts), drift, hit in (a.body_id, b.body_id)
    finally:
        world.close()


def test_vehicles_on_one_path_pass_through_each_other_and_rays_still_see_them():
    assert _two_hovering_on_one_spot(False)[1] > 0.1  # unfiltered, the bodies push apart
    contacts, drift, seen = _two_hovering_on_one_spot(True)
    assert contacts == 0 and drift < 1e-6 and seen


# -- kinematic mode -----------------------------------------------------------------------------
def test_flat_attitude_hover_is_level_and_acceleration_tilts_about_the_right_axis():
    assert np.allclose(flat_attitude(np.zeros(3), 0.0, G).as_matrix(), np.eye(3))
    a = 3.0
    east = flat_attitude(np.array([a, 0.0, 0.0]), 0.0, G)
    np.testing.assert_allclose(east.as_rotvec(), [0.0, math.atan(a / G), 0.0], atol=1e-12)
    north = flat_attitude(np.array([0.0, a, 0.0]), math.pi / 2, G)
    # heading north, accelerating forward: yaw 90° then pitch forward about the body y axis
    expected = Rotation.from_euler("ZY", [math.pi / 2, math.atan(a / G)])
    assert (north * expected.inv()).magnitude() < 1e-12


def test_kinematic_vehicle_sits_exactly_on_the_path_with_the_flatness_attitude():
    world = World(seed=0)
    try:
        steps = 12  # samples at 20 Hz on the 240 Hz physics steps
        t = np.arange(0, 61) * steps * world.dt
        a = 2.0
        pos = np.column_stack([0.5 * a * t**2, np.zeros_like(t), np.full_like(t, 10.0)])
        ref = RecordedTrajectory(t, pos)
        veh = KinematicVehicle(world, "m300", "m300", KinematicPath(ref))
        errors = []
        for k in range(1, t.size):
            world.step(steps)
            st = veh.state()
            errors.append(float(np.linalg.norm(st.position - pos[k])))
            if 0 < k < t.size - 1:
                np.testing.assert_allclose(st.velocity, [a * t[k], 0.0, 0.0], atol=1e-9)
                tilt = st.rotation.as_rotvec()
                np.testing.assert_allclose(tilt, [0.0, math.atan(a / G), 0.0], atol=1e-6)
        assert max(errors) <= 1e-9
        assert np.all(veh.rotor_speeds == load_airframe("m300").hover_omega)
    finally:
        world.close()


# -- fidelity -----------------------------------------------------------------------------------
def test_probe_scores_the_truth_against_offset_samples():
    world = World(seed=0)
    try:
        t = np.arange(0, 25) * 0.05  # 20 Hz, between physics steps at 240 Hz only at 1/12
        pos = np.column_stack([t, 2 * t, np.full_like(t, 5.0)])
        ref = RecordedTrajectory(t, pos)
        veh = KinematicVehicle(world, "zf_f1200", "zf", KinematicPath(ref))
        shifted = pos + np.array([0.0, 0.0, 0.3])
        probe = FidelityProbe(world, {"zf": veh.body_id}, {"zf": (t + 0.013, shifted)})
        world.run_until(2.0)
        times, dev = probe.result()["zf"]
        assert times.size == t.size and np.all(times == t + 0.013)
        # straight line at constant speed: linear interpolation between steps is exact, but the
        # samples are 13 ms late, so each sits 13 ms · √5 m/s along the line from the truth
        along = 0.013 * math.sqrt(5.0)
        np.testing.assert_allclose(dev[:-1], math.hypot(0.3, along), atol=1e-6)
    finally:
        world.close()


@pytest.mark.slow
def test_kinematic_and_shaped_replays_stay_on_a_real_log_and_the_raw_spline_does_not(tmp_path):
    copy = _displaced_copy(VIRAL, tmp_path / "copy.csv")
    kin = _fly([VIRAL, copy], RecordedOptions(follow="kinematic", smoothing=None))
    shaped = _fly([VIRAL, copy], RecordedOptions(follow="flown", smoothing=AUTO))
    raw = _fly([VIRAL, copy], RecordedOptions(follow="flown", smoothing=None))
    for name in ("m300", "zf_f1200"):
        assert kin[name]["p95_m"] <= 0.05 and kin[name]["ok"]
        assert shaped[name]["p95_m"] <= FIDELITY_THRESHOLD_M and shaped[name]["ok"]
        assert shaped[name]["smoothing"] == "auto" and len(shaped[name]["lambda"]) == 3
        assert shaped[name]["limits_ok"] and not raw[name]["limits_ok"]
        assert kin[name]["n_samples"] == 300
    assert not raw["m300"]["ok"] and raw["m300"]["p95_m"] > FIDELITY_THRESHOLD_M
    lines = fidelity_warnings(raw)
    assert lines and lines[0].startswith("warning: m300 strays from its recording")
    assert "limits (accel" in lines[0]
    assert fidelity_warnings(shaped) == [] and fidelity_warnings(kin) == []


def test_origin_of_the_logs_becomes_the_worlds(tmp_path):
    copy = _displaced_copy(VIRAL, tmp_path / "copy.csv")
    air = DATA / "air2s_airdata_excerpt.csv"
    cfg = ReplayConfig(trajectory=(str(air), str(copy)))
    trials, plan = plan_trials(cfg)
    assert plan.origin is not None
    settings = trial_settings(cfg, plan)
    world, _ = replay_world(trials[0], settings)
    try:
        assert world.config.origin == plan.origin
    finally:
        world.close()


def test_the_paper_replay_gets_no_recorded_settings():
    cfg = ReplayConfig(trials=2)
    trials, plan = plan_trials(cfg)
    assert plan is None
    settings = trial_settings(cfg, plan)
    assert settings.origin is None and settings.fidelity_refs is None
    world, vehicles = replay_world(trials[0], settings)
    try:
        assert not any(isinstance(v, KinematicVehicle) for v in vehicles.values())
        assert "fidelity_probe" not in world
    finally:
        world.close()


# -- the command line ---------------------------------------------------------------------------
def _replay(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "testbed", "replay", "--trials", "1", "--camera-hz", "2",
           "--no-rrd", "--workers", "1", "--out", str(tmp_path / "out"), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_raw_log_warns_and_strict_exits_nonzero(tmp_path):
    copy = _displaced_copy(VIRAL, tmp_path / "copy.csv")
    res = _replay(tmp_path, "--trajectory", str(VIRAL), "--trajectory", str(copy),
                  "--smoothing", "none", "--strict")
    assert res.returncode == 1, res.stderr
    assert "warning: m300 strays from its recording" in res.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert not summary["fidelity"]["m300"]["ok"]
    assert summary["fidelity"]["m300"]["smoothing"] == "none"
    assert (tmp_path / "out" / "fidelity.png").is_file()
    assert "paper" not in summary and "p90_reduction_vs_ad" not in summary
    assert f"wrote {tmp_path / 'out' / 'fidelity.png'}" in res.stdout
    assert "paper" not in res.stdout


@pytest.mark.slow
def test_kinematic_replay_passes_strict(tmp_path):
    copy = _displaced_copy(VIRAL, tmp_path / "copy.csv")
    res = _replay(tmp_path, "--trajectory", str(VIRAL), "--trajectory", str(copy),
                  "--follow", "kinematic", "--strict")
    assert res.returncode == 0, res.stderr
    assert "warning" not in res.stderr
    fid = json.loads((tmp_path / "out" / "summary.json").read_text())["fidelity"]
    assert all(f["p95_m"] <= 0.05 and f["follow"] == "kinematic" for f in fid.values())


def test_recorded_options_need_a_trajectory_and_a_valid_smoothing(tmp_path, capsys):
    out = str(tmp_path / "out")
    assert main(["replay", "--follow", "kinematic", "--out", out]) == 2
    assert "--follow: only with --trajectory" in capsys.readouterr().err
    copy = str(_displaced_copy(VIRAL, tmp_path / "copy.csv"))
    assert main(["replay", "--trajectory", str(VIRAL), "--trajectory", copy, "--smoothing",
                 "-1", "--out", out]) == 2
    assert "--smoothing '-1': λ must be a finite number >= 0" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_jerk_is_judged_at_the_logs_sample_spacing():
    """A 10 Hz log whose horizontal acceleration flips −2 → +2 m/s² within two samples (a jerk
    of ≈ 90 m/s³ in the spline, over three times g·max_rate) drives the controller's jerk
    feed-forward into its rate clamp. Averaged over the attitude loop's 1/att_p = 0.33 s it would
    pass (≈ 14 m/s³); judged over the 0.1 s sample spacing it is flagged, and auto shaping smooths
    it below the limit within the shaping budget."""
    limits = FlightLimits.of(load_airframe("m300"))
    t = np.arange(0.0, 12.0, 0.1)
    acc = np.zeros_like(t)
    acc[(t >= 6.0) & (t < 6.1)] = -2.0
    acc[(t >= 6.1) & (t < 6.2)] = 2.0
    pos = np.zeros((t.size, 3))
    pos[:, 1] = np.cumsum(np.cumsum(acc) * 0.1) * 0.1
    pos[:, 2] = 10.0
    exact = RecordedTrajectory(t, pos)
    half = 0.5 * limits.jerk_window
    tt = np.arange(0.2, 11.8, 1 / 240)
    averaged = (exact.derivative_at(tt + half, 2) - exact.derivative_at(tt - half, 2)) / (2 * half)
    assert np.max(np.linalg.norm(averaged, axis=1)) < limits.jerk  # the 0.33 s view passes it
    assert check_limits(exact, limits).exceeded == ["jerk"]
    wide = dataclasses.replace(limits, jerk_window=1.0)  # a window longer than the spacing
    assert check_limits(exact, wide).peak_jerk == pytest.approx(
        check_limits(exact, limits).peak_jerk)  # the spacing (0.1 s) decides, not the window
    shaped, check = shape_to_limits(RecordedTrajectory(t, pos, smoothing=AUTO), limits, 0.5)
    assert check.peak_jerk <= limits.jerk
    assert shaping_error_p95(shaped) <= 0.5
