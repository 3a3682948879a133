"""Allocation matrix and mixer against independent oracles (r × F sums, numpy lstsq, scipy)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from testbed.errors import ConfigError
from testbed.sim.airframe import load_airframe
from testbed.sim.mixer import Mixer, allocation_matrix

FRAMES = ("m300", "zf_f1200", "octo_test")


def _wrench_by_physics(af, u):
    """Oracle: sum each rotor's force F = (0, 0, kf u) and torque r × F + reaction yaw torque."""
    total_f = np.zeros(3)
    total_t = np.zeros(3)
    for p, s, ui in zip(af.rotor_positions, af.rotor_spin, u, strict=True):
        f = np.array([0.0, 0.0, af.kf * ui])
        total_f += f
        total_t += np.cross(p, f) + np.array([0.0, 0.0, -s * af.km * ui])
    return np.array([total_f[2], *total_t])


@pytest.mark.parametrize("name", FRAMES)
def test_allocation_matrix_equals_summed_rotor_forces_and_torques(name, rng):
    af = load_airframe(name)
    a = allocation_matrix(af.rotor_positions, af.rotor_spin, af.kf, af.km)
    assert a.shape == (4, af.n_rotors)
    for _ in range(20):
        u = rng.uniform(0, af.omega_max**2, af.n_rotors)
        assert np.allclose(a @ u, _wrench_by_physics(af, u), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", FRAMES)
def test_unsaturated_mix_reproduces_the_wrench_and_is_the_lstsq_minimum_norm(name, rng):
    af = load_airframe(name)
    a = allocation_matrix(af.rotor_positions, af.rotor_spin, af.kf, af.km)
    mixer = Mixer(a)
    u_max = np.full(af.n_rotors, af.omega_max**2)
    mg = af.mass * 9.80665
    for _ in range(50):
        w = np.array([mg * rng.uniform(0.8, 1.2), *rng.normal(0, [0.5, 0.5, 0.1])])
        u = mixer.mix(w, u_max)
        assert (u >= 0).all() and (u <= u_max).all()
        assert np.allclose(a @ u, w, rtol=1e-9, atol=1e-9)
        # numpy lstsq gives the minimum-norm solution of the under-determined system
        ref = np.linalg.lstsq(a, w, rcond=None)[0]
        assert np.allclose(u, ref, rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("name", FRAMES)
def test_saturated_mix_keeps_thrust_and_roll_pitch_and_sacrifices_yaw(name, rng):
    """A yaw request far beyond authority: thrust and roll/pitch exact, yaw same sign, smaller."""
    af = load_airframe(name)
    a = allocation_matrix(af.rotor_positions, af.rotor_spin, af.kf, af.km)
    mixer = Mixer(a)
    u_max = np.full(af.n_rotors, af.omega_max**2)
    mg = af.mass * 9.80665
    max_yaw = af.km * u_max[0] * af.n_rotors / 2  # half the rotors at full speed, half stopped
    for _ in range(30):
        yaw = rng.choice([-1, 1]) * rng.uniform(1.5, 3.0) * max_yaw
        w = np.array([mg, *rng.normal(0, 0.5, 2), yaw])
        u = mixer.mix(w, u_max)
        assert (u >= 0).all() and (u <= u_max * (1 + 1e-12)).all()
        got = a @ u
        assert np.allclose(got[:3], w[:3], rtol=1e-6, atol=1e-6)
        assert np.sign(got[3]) == np.sign(yaw) and abs(got[3]) < abs(yaw)
        # best possible yaw with T, τx, τy fixed, from scipy's bounded least squares on the
        # yaw row with the three others as heavily weighted equations (independent oracle)
        big = 1e4
        rows = np.vstack([a[:3] * big / np.abs(a[:3]).max(axis=1, keepdims=True), a[3:]])
        rhs = np.concatenate([w[:3] * big / np.abs(a[:3]).max(axis=1), w[3:]])
        best = lsq_linear(rows, rhs, bounds=(0, u_max), method="bvls").x
        # redistribution is a heuristic: it reaches at least 80 % of the optimal yaw here
        assert abs(got[3]) >= 0.8 * abs((a @ best)[3])


def test_mixer_redistributes_around_a_weakened_rotor(rng):
    """Rotor 0 limited below its hover speed: the others make up thrust and roll/pitch torque."""
    af = load_airframe("zf_f1200")
    a = allocation_matrix(af.rotor_positions, af.rotor_spin, af.kf, af.km)
    mixer = Mixer(a)
    u_max = np.full(af.n_rotors, af.omega_max**2)
    u_max[0] = (0.5 * af.omega_max) ** 2  # below the 60 % hover speed
    w = np.array([af.mass * 9.80665, 0.0, 0.0, 0.0])
    u = mixer.mix(w, u_max)
    assert u[0] == pytest.approx(u_max[0])
    got = a @ u
    assert np.allclose(got[:3], w[:3], atol=1e-6)
    # oracle: the wrench is exactly feasible (scipy finds a zero-residual bounded solution), so
    # the only thing the mixer may give up is yaw, and here it needs not: check it kept it
    feas = lsq_linear(a, w, bounds=(0, u_max), method="bvls")
    assert np.linalg.norm(a @ feas.x - w) < 1e-6
    assert abs(got[3]) < 1e-6


def test_rank_deficient_layout_is_rejected():
    pos = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
    with pytest.raises(ConfigError, match="rank"):
        Mixer(allocation_matrix(pos, np.array([1.0, 1.0, 1.0, 1.0]), 1e-4, 1e-6))
