"""The DCF under saturation against Bianchi's analytical model (IEEE JSAC 2000)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from testbed.swarm.bianchi import (
    bianchi_closed_form_tau,
    fixed_point,
    saturation_throughput,
    tau_of_p,
)
from testbed.swarm.saturation import simulate_saturation
from testbed.swarm.timing import Dot11aTiming


@pytest.mark.parametrize("p", [0.0, 0.1, 0.3, 0.5, 0.7, 0.9])
def test_renewal_form_matches_bianchi_eq7_for_unlimited_retries(p: float) -> None:
    # Bianchi's closed form (eq. 7) vs the renewal sum truncated at 400 stages (p^400 ≈ 0).
    assert tau_of_p(p, 15, 1023, 400) == pytest.approx(bianchi_closed_form_tau(p, 15, 1023),
                                                       rel=1e-7)


def test_fixed_point_is_consistent_and_one_station_never_collides() -> None:
    for n in (2, 10, 50):
        tau, p = fixed_point(n, 15, 1023, 7)
        assert p == pytest.approx(1 - (1 - tau) ** (n - 1), abs=1e-12)
    tau, p = fixed_point(1, 15, 1023, 7)
    assert p == 0.0 and tau == pytest.approx(2 / 17)  # mean backoff 7.5 slots + 1


def test_single_station_throughput_is_exact_cycle_arithmetic() -> None:
    # One station: cycle = DIFS + 7.5 slots + data + SIFS + ACK = 34 + 67.5 + 248 + 16 + 28 µs.
    r = saturation_throughput(1, 1500, 54)
    assert r.throughput_bps == pytest.approx(12000 / 393.5e-6, rel=1e-12)


# Simulated 2 s of saturation after 0.1 s warm-up: 1500-byte MSDUs at 54 Mbit/s (ACK at 24),
# and one case of 264-byte MSDUs at 6 Mbit/s (≈ 2700 successes in 2 s).
# Monte-Carlo error: batch means over 10 × 0.2 s batches measure a standard error of 0.3–0.8 %
# of the throughput at 54 Mbit/s (≈ 4000–5000 successes per run) and ≈ 0.9 % at 6 Mbit/s
# (asserted below 1.5 %), so the 5 % tolerance is > 3 standard errors; the rest of the budget
# covers the model's own approximations (its chain decrements the counter in busy slots too,
# which overstates τ; measured deviations are −2.4 % … +3.5 % over seeds and cases).
@pytest.mark.slow
@pytest.mark.parametrize(("n", "msdu", "rate"),
                         [(5, 1500, 54), (10, 1500, 54), (20, 1500, 54), (50, 1500, 54),
                          (20, 264, 6)])
def test_saturation_throughput_matches_bianchi(n: int, msdu: int, rate: int) -> None:
    model = saturation_throughput(n, msdu, rate, Dot11aTiming())
    sim = simulate_saturation(n, msdu, rate, duration_s=2.0, warmup_s=0.1, seed=100 + n)
    batches = np.asarray(sim.batch_bps)
    se = batches.std(ddof=1) / math.sqrt(batches.size)
    assert se < 0.015 * sim.throughput_bps  # the MC error is what the tolerance assumes
    assert sim.throughput_bps == pytest.approx(model.throughput_bps, rel=0.05)
    # Per-station MAC service time. Each station always has exactly one frame in service, so by
    # Little's law E[D] = n / (completion rate); completions are successes (S / L frames/s)
    # plus retry-limit drops, which the finite-retry chain puts at a fraction p^7 of all
    # frames: E[D] = n · L · (1 − p^7) / S. Same run, same 5 % tolerance.
    frame_bits = 8 * msdu
    e_d = n * frame_bits * (1 - model.p**7) / model.throughput_bps
    assert sim.mean_service_s == pytest.approx(e_d, rel=0.05)
    assert sim.dropped / sim.completed == pytest.approx(model.p**7, abs=0.01)
