"""The rerun recorder writes a readable .rrd with the documented entity tree and one timeline."""

from __future__ import annotations

import numpy as np
import pytest
from rerun.chunk import RrdReader

from testbed.io.recorder import Recorder, covariance_ellipsoid


def _entities(path):
    out = {}
    for chunk in RrdReader(path).stream():
        out.setdefault(chunk.entity_path, []).append(chunk)
    return out


def test_recording_reads_back_with_tree_timeline_and_labels(tmp_path):
    target = tmp_path / "run.rrd"
    with Recorder(target, recording_id="test") as rec:
        rec.log_ground()
        rec.log_airframe("m300", np.array([[0.3, 0.3, 0], [-0.3, 0.3, 0]]), 0.27, (0.5, 0.5, 0.5))
        for k in range(3):
            rec.set_time(0.1 * k)
            rec.log_pose("m300", np.array([k, 0.0, 15.0]), np.array([0, 0, 0, 1.0]))
            rec.log_tracks(["10.0.0.2"], np.array([[k, -8.0, 10.0]]), np.eye(3)[None] * 0.1)
            rec.log_scalars({"dpi": 0.1 * k, "ad_only": float("nan")})
    assert target.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp left
    ents = _entities(target)
    for path in ("/world/ground", "/world/vehicles/m300", "/world/vehicles/m300/body/arms",
                 "/world/truth/m300/path", "/world/tracks", "/world/tracks/covariance",
                 "/plots/range_error/dpi"):
        assert path in ents, path
    assert "/plots/range_error/ad_only" not in ents  # NaN is skipped, not logged
    for chunk in ents["/world/tracks"]:
        assert set(chunk.timeline_names) == {"sim"}
        labels = chunk.to_record_batch().column("Points3D:labels").to_pylist()
        assert labels[0] == ["10.0.0.2"]


def test_failed_run_leaves_no_file(tmp_path):
    target = tmp_path / "run.rrd"
    with pytest.raises(RuntimeError), Recorder(target) as rec:
        rec.set_time(0.0)
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_covariance_ellipsoid_matches_eigen_decomposition(rng):
    a = rng.normal(size=(3, 3))
    cov = a @ a.T + 0.1 * np.eye(3)
    half, q = covariance_ellipsoid(cov, n_sigma=2.0)
    from scipy.spatial.transform import Rotation

    r = Rotation.from_quat(q).as_matrix()
    rebuilt = r @ np.diag((half / 2.0) ** 2) @ r.T  # independent: rebuild Σ from axes
    np.testing.assert_allclose(rebuilt, cov, atol=1e-9)
