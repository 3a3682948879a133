"""The paper replay end to end with the shipped detector: recording, determinism, regression.

These run the real pipeline (physics, rendered frames, the shipped detector, radar, beacons, DPI)
on short configurations, plus the full default replay against the committed reference
(``recordings/reference/replay_reference.json``, made by
``dpi-testbed regress --update``). The short replay against its reference, and its failure with
the RSSI σ doubled, run through the CLI in ``tests/cli/test_cli_regress.py``.
"""

from __future__ import annotations

import csv
import json

import pytest
from rerun.chunk import RrdReader

from testbed.experiments.regression import CONFIGS, compare, load_reference, run_config
from testbed.experiments.replay import ReplayConfig, run_replay
from testbed.experiments.replay_trial import METHODS


def _quiet():
    from rich.console import Console

    return Console(quiet=True)


@pytest.fixture(scope="module")
def reference():
    return load_reference()


@pytest.mark.slow
def test_recording_reads_back_with_tree_timeline_and_d_id_labels(tmp_path):
    cfg = ReplayConfig(trials=1, seed=3, camera_hz=5.0, workers=1, record=True)
    summary = run_replay(cfg, tmp_path, console=_quiet())
    rrd = tmp_path / "replay.rrd"
    assert rrd.exists() and (tmp_path / "ranging_cdf.png").exists()
    entities: dict[str, list] = {}
    for chunk in RrdReader(rrd).stream():
        entities.setdefault(chunk.entity_path, []).append(chunk)
    for path in ("/world/vehicles/m300", "/world/vehicles/zf_f1200", "/world/truth/m300/path",
                 "/world/camera", "/world/camera/image", "/world/camera/image/detections",
                 "/world/camera/image/truth", "/world/beacons", "/world/beacons/gnss_error",
                 "/world/tracks", "/world/tracks/covariance", "/plots/range_error/dpi",
                 "/plots/range_error/vd_only", "/plots/range_error/ad_only"):
        assert path in entities, path
    for method in METHODS:  # every method has a series and a static legend entry
        chunks = entities[f"/plots/range_error/{method}"]
        names = [row for c in chunks if c.is_static
                 for row in c.to_record_batch().column("SeriesLines:names").to_pylist()]
        assert names == [[method]], method
        assert any(not c.is_static for c in chunks), method
    timelines = {tl for chunks in entities.values() for c in chunks for tl in c.timeline_names}
    assert timelines == {"sim"}
    labels = set()
    for c in entities["/world/tracks"]:
        for row in c.to_record_batch().column("Points3D:labels").to_pylist():
            labels.update(row or [])
    assert "10.0.0.2" in labels  # the ZF-F1200's D-ID was mapped onto its fused track
    assert summary["methods"]["dpi"]["n"] > 0


@pytest.mark.slow
def test_same_seed_gives_identical_numbers(tmp_path):
    cfg = ReplayConfig(trials=1, seed=5, camera_hz=10.0, workers=1, record=False)
    run_replay(cfg, tmp_path / "a", console=_quiet())
    run_replay(cfg, tmp_path / "b", console=_quiet())
    assert (tmp_path / "a" / "errors.csv").read_bytes() == (tmp_path / "b" / "errors.csv"
                                                            ).read_bytes()
    with open(tmp_path / "a" / "errors.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["method"] for r in rows} >= {"ad_only", "vd_only", "dpi"}


@pytest.mark.slow
def test_full_default_replay_matches_reference(tmp_path, reference):
    assert CONFIGS["full"] == {"trials": 10, "seed": 0, "camera_hz": 30.0}
    rows = run_config("full", tmp_path)
    checks = compare(rows, reference["configs"]["full"]["methods"])
    assert all(c.passed for c in checks), "\n".join(map(str, checks))
    # the paper's ordering at the 90th percentile, dpi < vd_only < ad_only
    # (the regression tolerance above keeps it from drifting)
    summary = json.loads((tmp_path / "summary.json").read_text())
    p90 = {m: summary["methods"][m]["p90"] for m in ("dpi", "vd_only", "ad_only")}
    assert p90["dpi"] < p90["vd_only"] < p90["ad_only"], p90
    # the tracks' reported covariance (the error analysis's) does not claim more than it has
    # across the line of sight: the pooled NEES at most the top of the 95 % interval of its
    # mean with the effective sample size (2.2 and 1.6 against tops of 2.5 and 2.6 on this
    # machine, both inside); with the filter's own covariance it reads ≈ 8 there
    for mapper in ("dpi", "dpi_learned"):
        across = summary["consistency"][mapper]["nees_across"]
        assert across["mean"] <= across["interval95"][1], (mapper, across)
