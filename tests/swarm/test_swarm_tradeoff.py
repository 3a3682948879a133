"""One decision rule for every selecting EC method and the Hr–Dr trade-off curves over its
threshold (testbed.swarm.selection, candidates, tradeoff): feedback's P(intended) against a
brute-force Monte Carlo of the GNSS generator and the channel; the curves recomputed offline
give the online rows exactly at the run's threshold; the sweep identity records the rule."""

import csv
import json

import numpy as np
import pytest

from pipeline.ec import IntendedRule, intended_mask
from pipeline.kalman import ConstantVelocity
from testbed.sensing.gnss import STANDALONE
from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.candidates import CandidateLog
from testbed.swarm.selection import (
    SelectionError,
    intended_chance,
    report_gaussian,
    within_chance,
)
from testbed.swarm.sensing import SwarmGnss
from testbed.swarm.study import StudyConfig, run_study
from testbed.swarm.sweep import SweepError, SweepSpec, _check_folder
from testbed.swarm.tradeoff import RunRecords, curves, run_counts

RULE = IntendedRule()
# Sender at the origin flying east at 10 m/s; replying neighbours behind it near the rule's
# edges: at the 50 m radius, at zero closing speed, at the rear sector's side, well inside.
REPORTS = np.array([[-49.0, 2, 0, 12, 0, 0], [-52.0, -3, 1, 11, 0, 0], [-30.0, 0, 0, 10.1, 0, 0],
                    [-20.0, 1, 0, 9.6, 0, 0], [-1.0, 30, 0, 12, -1, 0], [-25.0, 5, 2, 15, 0, 0],
                    [-40.0, 20, -5, 11, 0.5, 0]])
DT = 0.03  # reply fix → decision [s]


def _brute_force(M: int, ranges=None):
    """P(intended) of each reply by drawing the GNSS errors from the generator (SwarmGnss) and,
    with ``ranges``, the distance from the channel's RSSI model: truth = report − error."""
    g = SwarmGnss(2 * M, STANDALONE, np.random.default_rng(5))
    zero = np.zeros((M, 3))
    ep, ev = g.fix(np.arange(M), 1.0, zero, zero)  # the neighbour's fix errors
    sp, sv = g.fix(np.arange(M, 2 * M), 1.0 + DT, zero, zero)  # the sender's own
    ch = LogDistanceChannel()
    out = []
    for q, x in enumerate(REPORTS):
        pj = x[:3] + DT * x[3:] - (ep + DT * ev)
        vj = x[3:] - ev
        ps, vs = -sp, np.array([10.0, 0, 0]) - sv
        dist = None
        if ranges is not None:  # RSSI of a link whose mean range is ranges[q], inverted
            rssi = ch.mean_rx_power_dbm(np.full(M, ranges[q])) + \
                ch.shadowing_sigma_db * np.random.default_rng(q).standard_normal(M)
            dist = ch.range_from_rssi(rssi)
        out.append(intended_mask(ps, vs, pj, vj, RULE, dist).mean())
    return np.array(out)


def _shared(ranges=None, n_draws=4096):
    gnss = SwarmGnss(1, STANDALONE, np.random.default_rng(0))
    k = len(REPORTS)
    x, P = report_gaussian(REPORTS, np.broadcast_to(gnss.position_cov, (k, 3, 3)),
                           np.broadcast_to(gnss.velocity_cov, (k, 3, 3)), np.full(k, DT),
                           np.diag(STANDALONE.bias_sigma ** 2), ConstantVelocity(1e-6))
    return intended_chance(np.zeros(3), np.array([10.0, 0, 0]), x, P, RULE,
                           sender_cov=gnss.fresh_state_cov, ranges=ranges,
                           range_sigma_ln=LogDistanceChannel().sigma_ln_range, n_draws=n_draws)


@pytest.mark.parametrize("rssi", [False, True], ids=["feedback", "feedback_rssi"])
def test_feedback_probability_matches_a_brute_force_monte_carlo(rssi):
    # Tolerance: 4 standard errors of the difference; the brute force's √(p(1−p)/M) and the
    # shared function's n antithetic draws' ≤ √(p(1−p)/(n/2)) (n/2 pair means, each of
    # variance ≤ p(1−p)); n = 4096 so that the test can fail (leaving out the sender's bias
    # does), the study's 256 draws: the same function.
    M, n = 40_000, 4096
    ranges = np.array([48.0, 55, 30, 20, 31, 26, 45]) if rssi else None
    mc, got = _brute_force(M, ranges), _shared(ranges, n)
    var = mc * (1 - mc)
    tol = 4 * np.sqrt(var / M + var / (n / 2)) + 1e-9
    assert np.all(np.abs(got - mc) <= tol), (got, mc, tol)
    assert np.any((mc > 0.05) & (mc < 0.95))  # borderline candidates are among them
    assert np.all(np.abs(_shared(ranges, 256) - mc) <= 4 * np.sqrt(var / M + var / 128) + 1e-9)


def test_within_chance_is_the_log_normal_cdf_and_rejects_bad_ranges():
    assert within_chance([50.0], 50.0, 0.2)[0] == pytest.approx(0.5)
    assert within_chance([50.0 * np.exp(-0.2)], 50.0, 0.2)[0] == pytest.approx(0.841345, 1e-5)
    assert within_chance([49.0, 51.0], 50.0, 0.0).tolist() == [1.0, 0.0]
    with pytest.raises(SelectionError, match="ranges"):
        within_chance([0.0], 50.0, 0.2)
    with pytest.raises(SelectionError, match="range_sigma_ln"):
        within_chance([10.0], 50.0, None)


def _records():
    """A hand-made run: 2 messages; node 7 intended and unknown (a miss at every τ); node 3
    sent but lost (a miss wherever it is chosen)."""
    log = CandidateLog()
    log.offer(0, [1, 2, 3], [0.9, 0.05, 0.4], [True, False, True])
    log.offer(1, [1, 4, 4], [0.2, 0.0, 0.6], [True, True, True])  # node 4: two tracks
    cols = log.records([np.array([1, 3, 7]), np.array([4])], [{1: 0.1}, {1: 0.2, 4: 0.2}])
    return RunRecords.from_columns("dpi", 10, 20.0, 0, cols)


def test_threshold_zero_selects_every_known_candidate_and_above_one_none():
    rec = _records()
    assert rec.p[np.isnan(rec.p)].size == 1  # the unknown intended receiver
    ri, ru, ni = run_counts(rec, [0.0, 1.0 + 1e-12], rho=0.5)
    # τ = 0: every known candidate; intended: 1 (received), 3 (lost), 4 (received), 7 unknown
    known = ~np.isnan(rec.p)
    assert known.sum() == 5 and (rec.p[known] >= 0).all()  # node 4 once (its larger P)
    assert (ri[0], ru[0], ni[0]) == (2.0, 1.0 + 0.5, 2.0)  # node 2 unsent: ρ = 0.5
    assert (ri[1], ru[1], ni[1]) == (0.0, 0.0, 4.0)


def test_curve_at_the_run_threshold_reproduces_the_online_metrics_exactly():
    # A dense small swarm (200 × 200 m) so that the runs hold hits, misses and disturbances.
    cfg = StudyConfig(uavs=24, max_speed=20.0, box_m=(200.0, 200.0, 60.0), duration_s=1.0,
                      methods=("feedback", "feedback_rssi", "dpi", "dpi_ad"),
                      select_probability=0.3)
    cand: dict = {}
    rows, _ = run_study(cfg, 4, 0, cand)
    assert set(cand) == set(cfg.methods)
    total = {"ri": 0, "ru": 0, "ni": 0}
    for row in rows:
        rec = RunRecords.from_columns(row["method"], 24, 20.0, 0, cand[row["method"]])
        ri, ru, ni = run_counts(rec, [0.3], rho=0.37)  # ρ does not enter at the run's τ
        assert (ri[0], ru[0], ni[0]) == (row["ri"], row["ru"], row["ni"]), row["method"]
        (line,) = [c for c in curves([rec], 0.3, grid=()) if c["threshold"] == 0.3]
        assert line["hit_rate"] == row["hit_rate"] or np.isnan(row["hit_rate"])
        assert line["disturbance_rate"] == row["disturbance_rate"] or \
            np.isnan(row["disturbance_rate"])
        for k in total:
            total[k] += row[k]
    assert min(total.values()) > 0, total  # the check covers hits, misses and disturbances


def test_the_mean_rule_logs_nothing():
    cfg = StudyConfig(uavs=10, duration_s=0.3, methods=("feedback",), select_probability=None)
    cand: dict = {}
    run_study(cfg, 0, 0, cand)
    assert cand == {}


def test_the_feedback_rule_is_part_of_the_sweep_identity(tmp_path):
    assert SweepSpec().to_json()["feedback_selection_model"] == "reply-probability"
    rssi = SweepSpec(methods=("broadcast", "feedback_rssi")).to_json()
    assert rssi["feedback_selection_model"] == "reply-probability"
    assert "feedback_selection_model" not in SweepSpec(methods=("broadcast", "dpi")).to_json()
    assert "feedback_selection_model" not in SweepSpec(select_probability=None).to_json()
    # a folder swept before feedback selected by P(intended) is refused, not resumed
    old = SweepSpec().to_json()
    del old["feedback_selection_model"]
    (tmp_path / "sweep.json").write_text(json.dumps(old))
    with pytest.raises(SweepError, match="different sweep"):
        _check_folder(SweepSpec(), tmp_path)


def test_sweep_writes_the_tradeoff_csv_and_png(tmp_path):
    from testbed.cli import main

    args = ["swarm", "--out", str(tmp_path), "--uavs", "10", "--max-speed", "20", "--runs", "2",
            "--duration", "0.5", "--methods", "broadcast,feedback,dpi", "--seed", "2",
            "--no-progress", "--tradeoff"]
    assert main(args) == 0
    with open(tmp_path / "tradeoff.csv") as f:
        table = list(csv.DictReader(f))
    assert {r["method"] for r in table} == {"feedback", "dpi"}
    assert len([r for r in table if r["method"] == "dpi"]) == 99  # 0.01 … 0.99 (τ₀ among them)
    assert (tmp_path / "tradeoff.png").stat().st_size > 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    for cell in summary["cells"]:
        if cell["method"] == "broadcast":
            continue
        (at0,) = [r for r in table if r["method"] == cell["method"] and r["threshold"] == "0.1"]
        for k in ("hit_rate", "disturbance_rate"):
            want = cell[k]["mean"]
            assert (want is None and at0[k] == "nan") or float(at0[k]) == pytest.approx(want)
