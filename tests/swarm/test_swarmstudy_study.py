"""One run of the EC study (testbed.swarm.study): each method on a small scripted geometry,
timing bounds from 802.11a airtimes computed here from the standard's formula, determinism."""

import math
import re

import numpy as np
import pytest

from testbed.errors import ConfigError
from testbed.swarm.methods import METHODS, DpiMethod, FeedbackMethod, UnknownMethodError
from testbed.swarm.mobility import RandomWaypoint, RandomWaypointConfig
from testbed.swarm.study import (
    EC_MSDU_BYTES,
    QUERY_MSDU_BYTES,
    REPLY_MSDU_BYTES,
    MethodSim,
    SampledPaths,
    StudyConfig,
    Swarm,
    run_study,
)
from testbed.swarm.sweep import SweepError, SweepSpec, jsonable


def airtime_us(msdu: int, rate: int = 6) -> float:
    """802.11a PPDU duration (IEEE 802.11-2016 §17.4.3): preamble 16 + SIGNAL 4 + 4 µs per
    symbol of 16 service + 8·(MSDU + 36 MAC/LLC bytes) + 6 tail bits at 24 bits/symbol (6 Mb/s)."""
    return 20 + 4 * math.ceil((16 + 8 * (msdu + 36) + 6) / (4 * rate))


class LinearMotion:
    """Constant-velocity nodes: p(t) = p0 + v t."""

    def __init__(self, p0, v):
        self.p0, self.v = np.asarray(p0, float), np.asarray(v, float)
        self.n = len(self.p0)

    def positions(self, t):
        return self.p0 + self.v * t

    def velocities(self, t):
        return self.v


# Sender 0 flies east at 10 m/s in the middle of the box. 1: 30 m behind, faster → the one
# intended receiver. 2: 30 m ahead. 3: behind but slower (receding). 4: 150 m behind (125 m
# at the message's 2.5 s, > 50 m).
P0 = np.array([[300, 300, 75], [270, 300, 75], [330, 300, 75], [270, 310, 75],
               [150, 300, 75]], float)
V = np.array([[10, 0, 0], [15, 0, 0], [15, 0, 0], [5, 0, 0], [20, 0, 0]], float)


def _scripted(method, t_msg=2.5):
    cfg = StudyConfig(uavs=5, duration_s=1.0, warmup_s=2.0, drain_s=0.5,
                      methods=(method,), ec_per_s=1)
    mob = LinearMotion(P0 - V * 0.0, V)
    seeds = tuple(np.random.SeedSequence(7).spawn(4))
    sw = Swarm(mob, ["quad", "hex", "quad", "hex", "quad"],
               ["black", "white", "red", "grey", "black"], [(t_msg, 0)], seeds)
    sim = MethodSim(cfg, sw, method)
    return sim, sim.run()


def test_broadcast_reaches_everyone_fast():
    _, row = _scripted("broadcast")
    assert (row["ri"], row["ru"], row["ni"]) == (1, 3, 0)
    assert row["hit_rate"] == 1.0 and row["disturbance_rate"] == pytest.approx(0.75)
    # At least the frame's airtime; at most DIFS + a full first backoff + its airtime behind
    # one beacon of each of the 5 nodes (each with its own DIFS + backoff).
    lo = airtime_us(EC_MSDU_BYTES)
    per = 34 + 15 * 9
    hi = per + lo + 5 * (per + airtime_us(74))
    assert lo <= 1000 * row["latency_mean_ms"] <= hi


def test_feedback_asks_then_unicasts_to_the_intended_one():
    _, row = _scripted("feedback")
    assert (row["ri"], row["ru"], row["ni"]) == (1, 0, 0)
    assert row["feedback_replies"] == 4
    # The exchange is on the latency path: query + at least one reply (+ SIFS + ACK) + the EC
    # unicast; the four replies are serialised, so the first is waited for at least.
    ack = 20 + 4 * math.ceil((16 + 8 * 14 + 6) / 24)
    lo = airtime_us(QUERY_MSDU_BYTES) + 4 * (airtime_us(REPLY_MSDU_BYTES) + 16 + ack) \
        + airtime_us(EC_MSDU_BYTES)
    assert 1000 * row["latency_mean_ms"] >= lo
    assert row["feedback_timeouts"] == 0  # all four expected replies arrived


def test_feedback_rssi_ranges_from_the_replies():
    # At 2.5 s node 1 is 17.5 m behind: it passes the 50 m test unless its RSSI range errs by
    # ×2.9 (5.9 σ_ln, σ_ln = 0.18); node 4, 125 m behind, fails it unless by ×0.4 (−5.1 σ_ln).
    _, row = _scripted("feedback_rssi")
    assert (row["ri"], row["ru"], row["ni"]) == (1, 0, 0)


def test_dpi_unicasts_to_what_it_sees():
    _, row = _scripted("dpi")
    assert (row["ri"], row["ru"], row["ni"]) == (1, 0, 0)
    # Three neighbours are visible (node 4 is beyond the camera's 80 m): well above the 1/3 a
    # random D-ID would score, though clutter tracks may hold a D-ID for a while.
    assert row["mapping_accuracy"] > 0.5
    _, fb = _scripted("feedback")
    assert row["latency_mean_ms"] < fb["latency_mean_ms"]
    lo = airtime_us(EC_MSDU_BYTES)
    assert lo <= 1000 * row["latency_mean_ms"]


@pytest.mark.slow
def test_same_seed_same_rows_and_paths_shared():
    cfg = StudyConfig(uavs=12, duration_s=1.0, warmup_s=0.5, drain_s=0.2,
                      methods=("broadcast", "feedback", "dpi"))
    a, _ = run_study(cfg, 3, 1)
    b, _ = run_study(cfg, 3, 1)
    assert jsonable(a) == jsonable(b)  # NaN-free comparison (no latency without receivers)
    c, _ = run_study(cfg, 3, 2)
    assert jsonable(c) != jsonable(a)
    # Every method scored the same messages against the same intended receivers.
    assert len({(r["messages"], r["intended_per_message"]) for r in a}) == 1


def test_sampled_paths_follow_the_legs():
    mob = RandomWaypoint(30, RandomWaypointConfig(v_max=60.0), np.random.default_rng(0))
    paths = SampledPaths(mob, 5.0, 0.01)
    t = np.arange(0, 5.0, 0.01)
    p = np.array([paths.positions(x) for x in t])
    v = np.array([paths.velocities(x) for x in t])
    fd = np.diff(p, axis=0) / 0.01
    ok = np.linalg.norm(fd - v[:-1], axis=2) < 1e-6
    # Only intervals containing a waypoint differ: legs are ≥ tens of metres, so far below 1 %.
    assert ok.mean() > 0.99
    speed = np.linalg.norm(v, axis=2)
    assert speed.min() >= 5.0 - 1e-9 and speed.max() <= 60.0 + 1e-9


@pytest.mark.parametrize("p", [0.0, 1.0, 1.5, -0.1, "0.1"])
def test_select_probability_must_be_a_probability_or_none(p):
    with pytest.raises(ConfigError, match="select_probability"):
        StudyConfig(select_probability=p)
    assert StudyConfig(select_probability=None).select_probability is None


@pytest.mark.parametrize("name", list(METHODS))
def test_every_registered_method_builds_its_strategy_and_runs(name):
    sim, row = _scripted(name)
    assert type(sim.strategy) is METHODS[name] and row["method"] == name
    assert row["messages"] == 1 and row["ri"] + row["ni"] == 1  # node 1, the one intended
    # only the DPI strategies map; only the feedback ones exchange queries and replies
    assert (sim.stats["mapper_steps"] > 0) == isinstance(sim.strategy, DpiMethod)
    assert (row["feedback_replies"] > 0) == isinstance(sim.strategy, FeedbackMethod)


def test_an_unknown_method_is_a_typed_error_everywhere():
    cfg = StudyConfig(uavs=5, duration_s=1.0, methods=("broadcast",), ec_per_s=1)
    sw = Swarm(LinearMotion(P0, V), ["quad"] * 5, ["black"] * 5, [(1.5, 0)],
               tuple(np.random.SeedSequence(7).spawn(4)))
    with pytest.raises(UnknownMethodError, match=re.escape("unknown ['dpi_x'], choose from")):
        MethodSim(cfg, sw, "dpi_x")
    assert issubclass(UnknownMethodError, ConfigError) and issubclass(ConfigError, ValueError)
    with pytest.raises(ConfigError, match=re.escape("study.methods: unknown ['dpi_x']")):
        StudyConfig(methods=("dpi", "dpi_x"))
    with pytest.raises(SweepError, match=re.escape("sweep.methods: unknown ['dpi_x']")):
        SweepSpec(uavs=(10,), max_speeds=(20.0,), runs=1, duration_s=1.0, methods=("dpi_x",))
