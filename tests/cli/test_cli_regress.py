"""``dpi-testbed regress``: a replay's error distributions against the committed reference."""

from __future__ import annotations

import csv
import json

import pytest

from testbed.cli import main
from testbed.experiments.regression import (
    CONFIGS,
    REFERENCE_PATH,
    build_reference,
    load_reference,
)


def _run_folder(path, scale: float, config: str = "short"):
    """A replay folder whose |errors| are the reference quantiles of each method × ``scale``
    (the quantiles themselves reproduce the reference's p50, p90 and distribution)."""
    ref = load_reference()["configs"][config]["methods"]
    path.mkdir(parents=True)
    (path / "summary.json").write_text(json.dumps(CONFIGS[config]))
    with open(path / "errors.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["trial", "t", "method", "range_true", "range_est", "error"])
        for method, entry in ref.items():
            for i, q in enumerate(entry["quantiles"]):
                w.writerow([i % 2, i * 0.1, method, 10.0, 10.0 + scale * q, scale * q])
    return path


def test_regress_passes_a_run_on_the_reference_and_fails_a_drifted_one(tmp_path, capsys):
    assert main(["regress", "--run", str(_run_folder(tmp_path / "same", 1.0))]) == 0
    out = capsys.readouterr().out
    assert "short replay" in out and "FAIL" not in out
    assert all(f"{m} " in out for m in load_reference()["configs"]["short"]["methods"])
    assert main(["regress", "--run", str(_run_folder(tmp_path / "wider", 2.0))]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "drifted" in out


def test_regress_update_rewrites_the_entry_of_a_given_reference(tmp_path, capsys):
    ref = tmp_path / "ref.json"
    run = _run_folder(tmp_path / "wider", 2.0)
    before = REFERENCE_PATH.read_bytes()
    assert main(["regress", "--run", str(run), "--reference", str(ref), "--update"]) == 0
    doc = json.loads(ref.read_text())
    with open(run / "errors.csv", newline="") as fh:
        rows = [(int(r["trial"]), float(r["t"]), r["method"], float(r["range_true"]),
                 float(r["range_est"])) for r in csv.DictReader(fh)]
    assert doc["configs"] == {"short": {"params": CONFIGS["short"],
                                        "methods": json.loads(json.dumps(
                                            build_reference(rows)))}}
    assert main(["regress", "--run", str(run), "--reference", str(ref)]) == 0
    assert REFERENCE_PATH.read_bytes() == before  # the committed reference is untouched
    capsys.readouterr()


def test_regress_refuses_unknown_runs_and_mixed_options(tmp_path, capsys):
    run = _run_folder(tmp_path / "r", 1.0)
    (run / "summary.json").write_text(json.dumps({"trials": 3, "seed": 0, "camera_hz": 10.0}))
    assert main(["regress", "--run", str(run)]) == 2
    assert "none of the reference's configurations" in capsys.readouterr().err
    assert main(["regress", "--run", str(run), "--short"]) == 2
    assert "--run" in capsys.readouterr().err
    assert main(["regress", "--run", str(tmp_path / "missing")]) == 2


def _noisier_sensors(tmp_path):
    """A sensors TOML with the RSSI shadowing σ doubled (everything else the defaults)."""
    from testbed.sensing.suite import SensorsConfig

    sigma = SensorsConfig().radio.shadowing_sigma_db
    path = tmp_path / "noisier.toml"
    path.write_text(f"[radio]\nshadowing_sigma_db = {2 * sigma!r}\n")
    return path


@pytest.mark.slow
def test_regress_runs_the_short_replay_and_passes(tmp_path, capsys):
    out = tmp_path / "short"
    assert main(["regress", "--short", "--out", str(out), "--workers", "1"]) == 0
    assert "FAIL" not in capsys.readouterr().out
    assert (out / "errors.csv").is_file() and (out / "summary.json").is_file()


@pytest.mark.slow
def test_regress_fails_the_short_replay_with_the_rssi_sigma_doubled(tmp_path, capsys):
    out = tmp_path / "noisier"
    assert main(["regress", "--short", "--out", str(out), "--workers", "1",
                 "--sensors", str(_noisier_sensors(tmp_path))]) == 1
    failed = [line.split()[0] for line in capsys.readouterr().out.splitlines()
              if line.endswith("FAIL")]
    assert "ad_only" in failed
