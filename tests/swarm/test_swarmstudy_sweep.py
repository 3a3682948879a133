"""Sweeps (testbed.swarm.sweep) and their summary (testbed.swarm.report): a sweep killed midway
and rerun ends with every run exactly once and the same runs.parquet as an uninterrupted one;
the 90 % interval against scipy's t interval."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy import stats

from testbed.swarm.report import mean_ci90, summarise, write_report
from testbed.swarm.sweep import SweepError, SweepSpec, read_parquet_rows, run_file, run_sweep

ARGS = ["--uavs", "10,12", "--max-speed", "20", "--runs", "8", "--duration", "0.5",
        "--methods", "broadcast,feedback", "--seed", "3", "--workers", "1", "--no-progress"]
SPEC = SweepSpec(uavs=(10, 12), max_speeds=(20.0,), runs=8, duration_s=0.5,
                 methods=("broadcast", "feedback"), seed=3)


def _cmd(out):
    return [sys.executable, "-m", "testbed", "swarm", "--out", str(out), *ARGS]


@pytest.mark.slow
def test_killed_sweep_resumes_with_every_run_once(tmp_path):
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    proc = subprocess.Popen(_cmd(killed), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 120
    n = 0
    while time.time() < deadline and proc.poll() is None:
        n = len(list((killed / "runs").glob("*.json"))) if (killed / "runs").exists() else 0
        if n >= 3:
            os.killpg(proc.pid, signal.SIGKILL)
            break
        time.sleep(0.02)
    proc.wait()
    left = len(list((killed / "runs").glob("*.json")))
    assert 3 <= left < 16, "the sweep must be killed midway for this test to mean anything"
    for f in (killed / "runs").glob("u*.json"):  # every run file that exists is complete
        json.loads(f.read_text())
    assert subprocess.run(_cmd(killed), capture_output=True).returncode == 0
    assert not list((killed / "runs").glob(".*"))  # a kill's temporaries are cleaned on resume
    rows = read_parquet_rows(killed / "runs.parquet")
    keys = [(r["uavs"], r["run"], r["method"]) for r in rows]
    assert len(keys) == len(set(keys)) == 2 * 8 * 2
    run_sweep(SPEC, whole, progress=False)
    assert (whole / "runs.parquet").read_bytes() == (killed / "runs.parquet").read_bytes()
    for k in SPEC.keys():
        assert run_file(killed, k).exists()


def test_folder_of_another_sweep_is_refused(tmp_path):
    run_sweep(SweepSpec(uavs=(10,), max_speeds=(20.0,), runs=1, duration_s=0.3,
                        methods=("broadcast",)), tmp_path, progress=False)
    with pytest.raises(SweepError):
        run_sweep(SweepSpec(uavs=(10,), max_speeds=(20.0,), runs=1, duration_s=0.3,
                            methods=("broadcast",), seed=1), tmp_path, progress=False)
    with pytest.raises(SweepError):
        SweepSpec(methods=("flood",))
    # swarm-report merges sweeps, renaming a sweep's methods with its suffix.
    from testbed.cli import main
    assert main(["swarm-report", "--out", str(tmp_path / "rep"), "--sweep",
                 f"{tmp_path}=v2"]) == 0
    cells = json.loads((tmp_path / "rep" / "summary.json").read_text())["cells"]
    assert {c["method"] for c in cells} == {"broadcast@v2"}
    assert main(["swarm-report", "--out", str(tmp_path / "rep"), "--sweep",
                 str(tmp_path / "nope")]) == 2


def test_mean_ci90_matches_scipy_t_interval():
    x = np.random.default_rng(0).normal(3.0, 2.0, 17)
    lo, hi = stats.t.interval(0.90, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    r = mean_ci90([*x.tolist(), float("nan"), None])
    assert r["n"] == 17 and r["mean"] == pytest.approx(x.mean())
    assert r["ci90"] == pytest.approx([lo, hi])
    assert mean_ci90([])["n"] == 0


def test_summary_comparisons_and_figures(tmp_path):
    def row(m, u, lat, hr, dr, run):
        return {"method": m, "uavs": u, "max_speed": 20.0, "run": run, "latency_mean_ms": lat,
                "latency_p90_ms": lat, "hit_rate": hr, "disturbance_rate": dr,
                "mapping_accuracy": 0.9, "mapping_precision": 0.95, "intended_per_message": 1.0}
    rows = [row(m, u, lat, hr, dr, r) for r in range(3) for u in (40, 140)
            for m, lat, hr, dr in (("broadcast", 1.0, 0.99, 0.98), ("feedback", 30.0, 0.6, 0.4),
                                   ("dpi", 3.0, 0.98, 0.2))]
    s = summarise(rows)
    mean = s["comparison"]["mean_over_cells"]
    assert mean["latency_reduction_vs_feedback"] == pytest.approx(0.9)
    assert mean["dr_reduction_vs_broadcast"] == pytest.approx(1 - 0.2 / 0.98)
    assert mean["hr_improvement_vs_feedback"] == pytest.approx(0.98 / 0.6 - 1)
    assert all(s["comparison"]["floors"].values())
    write_report(rows, tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text())["cells"]
    assert (tmp_path / "latency.png").stat().st_size > 0 and (tmp_path / "rates.png").exists()


def test_select_probability_is_part_of_the_sweep_identity():
    """A folder made with the mean rule (no key) must not resume under the probabilistic
    selection, and vice versa; the StudyConfig gets the value."""
    assert "select_probability" not in SweepSpec(select_probability=None).to_json()
    assert SweepSpec().to_json()["select_probability"] == 0.1
    # P(intended) now includes the sender's fix error: folders of the earlier model differ
    assert SweepSpec().to_json()["selection_model"] == "track-and-sender-fix"
    assert "selection_model" not in SweepSpec(select_probability=None).to_json()
    # dpi_ad's beacon-only neighbours are chosen by P(intended) too: only its folders differ
    assert "ad_selection_model" not in SweepSpec().to_json()
    ad = SweepSpec(methods=("broadcast", "dpi_ad")).to_json()
    assert ad["ad_selection_model"] == "beacon-probability"
    assert "ad_selection_model" not in SweepSpec(methods=("dpi_ad",),
                                                 select_probability=None).to_json()
    assert SweepSpec(select_probability=0.3).study_config(40, 20.0).select_probability == 0.3
    with pytest.raises(SweepError, match="select_probability"):
        SweepSpec(select_probability=1.0)
