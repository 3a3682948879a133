"""``dpi-testbed crowd`` end to end on a short configuration (3 targets, 3 s, 320 × 240 at 5 Hz,
real detector and mapper): the outputs, the same seed giving the same outputs, the recording."""

from __future__ import annotations

import csv
import json

import pytest
from rerun.chunk import RrdReader

from testbed.cli import main
from testbed.experiments import crowd_metrics as cm
from testbed.experiments.crowd import GOSPA_COLUMNS, TRACK_COLUMNS
from testbed.experiments.crowd_scenario import d_id_of

ARGS = ["crowd", "--targets", "3", "--trials", "1", "--seed", "5", "--duration", "3",
        "--width", "320", "--height", "240", "--camera-hz", "5", "--workers", "1", "--rrd"]
#: summary keys that measure the machine, not the experiment
TIMING = ("frame_ms", "stage_cpu_s", "wall_s")


def _run(out) -> dict:
    assert main([*ARGS, "--out", str(out)]) == 0
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    a, b = tmp_path_factory.mktemp("a"), tmp_path_factory.mktemp("b")
    return (a, _run(a)), (b, _run(b))


def test_outputs_are_written_with_their_columns(two_runs):
    (out, summary), _ = two_runs
    for name, cols in (("mapping.csv", cm.MAPPING_COLUMNS), ("tracks.csv", TRACK_COLUMNS),
                       ("gospa.csv", GOSPA_COLUMNS)):
        with open(out / name, newline="") as f:
            assert next(csv.reader(f)) == cols, name
    for name in ("mapping_accuracy.png", "ranging_cdf.png"):
        assert (out / name).stat().st_size > 0
    assert not (out / ".partial").exists()  # the trial cache is gone once the outputs are in
    assert summary["targets"] == 3 and summary["frames"] == 16  # t = 0, 0.2, …, 3.0 s
    for label in ("p_id", "d_id"):
        assert set(summary["mot"][label]) == {"trial0", "OVERALL"}
    with open(out / "gospa.csv", newline="") as f:
        assert len(list(csv.reader(f))) == 1 + 16


def test_the_same_seed_gives_the_same_outputs(two_runs):
    (a, sa), (b, sb) = two_runs
    for name in ("mapping.csv", "tracks.csv", "gospa.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    strip = {k: v for k, v in sa.items() if k not in TIMING}
    assert strip == {k: v for k, v in sb.items() if k not in TIMING}


def test_bad_options_are_one_line_errors(tmp_path, capsys):
    for extra, text in ((["--targets", "0"], "--targets"), (["--duration", "0"], "--duration"),
                        (["--scene", "ring"], "--scene")):
        assert main(["crowd", *extra, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip()
        assert text in err and "\n" not in err


def test_the_recording_labels_every_box_with_its_d_id_and_marks_the_wrong_ones(two_runs):
    (out, _), _ = two_runs
    chunks: dict[str, list] = {}
    for c in RrdReader(out / "crowd.rrd").stream():
        chunks.setdefault(c.entity_path, []).append(c)
    for path in ("/world/camera", "/world/camera/image", "/world/camera/image/truth",
                 "/world/camera/image/mapped", "/world/targets", "/world/tracks",
                 "/world/tracks/covariance",
                 "/plots/mapping/accuracy"):
        assert path in chunks, path
    labels = {lbl for c in chunks["/world/camera/image/mapped"]
              for row in c.to_record_batch().column("Boxes2D:labels").to_pylist()
              for lbl in row or []}
    with open(out / "mapping.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    d_ids = {d_id_of(k) for k in (1, 2, 3)}
    wrong = {f"{r['d_id']} ✗ ({'is ' + r['on'] if r['on'] else 'no target'})"
             for r in rows if r["verdict"] == "wrong"}
    assert labels & d_ids  # boxes carry D-IDs
    for lbl in labels:
        assert lbl in d_ids or lbl in wrong or lbl == "—" or lbl[0] == "p", lbl


def test_the_omni_rig_end_to_end(tmp_path):
    """Six 96 px faces around the observer, two targets around it: every output is written,
    the EC queries are scored, the recording holds the rig's atlas with its labelled boxes."""
    out = tmp_path / "omni"
    assert main(["crowd", "--rig", "omni", "--rig-size", "96", "--layout", "around",
                 "--targets", "2", "--trials", "1", "--seed", "3", "--duration", "2.4",
                 "--camera-hz", "5", "--workers", "1", "--rrd", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["rig"] == "omni" and s["resolution"] == [96, 96]
    assert set(s["ec"]) >= {"within", "behind", "approaching", "approaching_behind"}
    assert s["ec"]["within"]["broadcast"]["hit_rate"] in (None, 1.0)
    paths = {c.entity_path for c in RrdReader(out / "crowd.rrd").stream()}
    assert {"/rig/image", "/rig/image/truth", "/rig/image/mapped"} <= paths
    for name in ("ec.csv", "ec.png", "vd_profile.json", "colour_confusion.json"):
        assert (out / name).stat().st_size > 0, name
