"""Fault injection on the replay: the pipeline degrades, keeps running, and counts what it lost."""

from __future__ import annotations

import subprocess
import sys

import pytest
from rich.console import Console

from testbed.experiments.replay import ReplayConfig, run_replay
from testbed.trust.faults import FaultConfig, Span


@pytest.mark.slow
def test_replay_under_loss_and_misses_degrades_and_counts(tmp_path):
    base = ReplayConfig(trials=1, seed=2, camera_hz=5.0, workers=1, record=False)
    clean = run_replay(base, tmp_path / "clean", console=Console(quiet=True))
    faults = FaultConfig(packet_loss=0.5, detector_miss=0.5, active=(Span(2.0, 12.0),),
                         gnss_outages=(Span(6.0, 8.0, "10.0.0.2"),))
    import dataclasses

    faulty = run_replay(dataclasses.replace(base, faults=faults), tmp_path / "faulty",
                        console=Console(quiet=True))
    c = faulty["counters"][0] if 0 in faulty["counters"] else faulty["counters"]["0"]
    assert c["faults.lost"] > 0 and c["faults.missed"] > 0 and c["faults.gnss_dropped"] > 0
    m0, m1 = clean["methods"], faulty["methods"]
    # half the beacons and half the detections in the fault span are gone, and nothing crashed
    assert m1["ad_only"]["n"] < m0["ad_only"]["n"]
    assert m1["vd_only"]["n"] < m0["vd_only"]["n"]
    assert m1["dpi"]["n"] > 0  # DPI keeps predicting through the gaps
    assert faulty["faults"]["packet_loss"] == 0.5


@pytest.mark.slow
def test_fault_options_are_checked_on_the_cli(tmp_path):
    for args in (["--sensor-dropout", "lidar:1:2"], ["--fault-span", "1-2", "--packet-loss", "0.1"],
                 ["--burst-length", "4"], ["--packet-loss", "1.5"]):
        proc = subprocess.run([sys.executable, "-m", "testbed", "replay", "--out",
                               str(tmp_path), *args], capture_output=True, text=True, check=False)
        assert proc.returncode == 2, args
        assert len([ln for ln in proc.stderr.splitlines() if ln.strip()]) == 1, proc.stderr
