"""The fly job: truth.csv layout, determinism, tracking floor, one-line CLI errors."""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest

from testbed.errors import ConfigError
from testbed.experiments.flight import TRUTH_COLUMNS
from testbed.experiments.fly_run import run_fly


@pytest.mark.slow
def test_fly_writes_truth_deterministically(tmp_path):
    a = run_fly("paper", trials=1, seed=3, out=tmp_path / "a", truth_hz=10.0)
    b = run_fly("paper", trials=1, seed=3, out=tmp_path / "b", truth_hz=10.0)
    ta = (tmp_path / "a" / "truth.csv").read_bytes()
    assert ta == (tmp_path / "b" / "truth.csv").read_bytes()
    with open(tmp_path / "a" / "truth.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == TRUTH_COLUMNS
    vehicles = {r[2] for r in rows[1:]}
    assert vehicles == {"m300", "zf_f1200"}
    # 10 Hz over the trial, both vehicles, both ends included
    assert len(rows) - 1 == 2 * (round(a["sim_s"] * 10) + 1)
    for v in a["per_trial"][0]["vehicles"].values():
        assert v["rms_error_m"] <= 0.3  # tracking floor: RMS error vs. reference per trial
    assert a["per_trial"][0]["vehicles"] == b["per_trial"][0]["vehicles"]
    # every flight also writes the sensors' per-epoch records, with the trial column
    for name in ("radar.csv", "beacons.csv", "lrf.csv", "gnss.csv"):
        da = (tmp_path / "a" / name).read_bytes()
        assert da == (tmp_path / "b" / name).read_bytes(), name
        header = da.decode().splitlines()[0].split(",")
        assert header[0] == "trial" and "t" in header
    beacons = list(csv.DictReader(open(tmp_path / "a" / "beacons.csv")))
    # both vehicles hear each other (9-14 m apart, far above sensitivity)
    assert {r["receiver"] for r in beacons} == {"m300", "zf_f1200"}
    assert {r["d_id"] for r in beacons if r["receiver"] == "m300"} == {"10.0.0.2"}


def test_unknown_scenario_is_a_typed_error(tmp_path):
    with pytest.raises(ConfigError, match="--scenario 'moon'"):
        run_fly("moon", trials=1, seed=0, out=tmp_path)


def test_cli_bad_trials_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "testbed", "fly", "--trials", "0", "--out",
                           str(tmp_path)], capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len([ln for ln in proc.stderr.splitlines() if ln.strip()]) == 1


def test_fly_frames_show_the_target(tmp_path):
    import cv2

    run_fly("paper", trials=1, seed=1, out=tmp_path, truth_hz=5.0, frames=True)
    pngs = sorted((tmp_path / "frames").glob("trial00_*.png"))
    assert len(pngs) == 3
    for p in pngs:
        img = cv2.imread(str(p))
        assert img.shape == (480, 640, 3)
        # the truth box outline (>= 100 px of exact TRUTH_BGR): the target was boxed in every frame
        from testbed.io.frame_draw import TRUTH_BGR

        assert np.all(img == np.array(TRUTH_BGR, np.uint8), axis=2).sum() >= 100
