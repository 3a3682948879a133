"""The replay's smoothed row on the track's whole state: the track log records the GNSS bias and
VD range-error states with their correlation times, and the smoothed rows come from them."""

import numpy as np

from pipeline.mapper import DPIMapper
from pipeline.mapper_config import MapperConfig
from pipeline.pids import ADPID, VDPID, ObserverState, PolarMeasurement
from testbed.experiments.replay_epoch import Epoch
from testbed.experiments.replay_smoothing import TrackLogStage, smoothed_rows
from testbed.sim.state import VehicleState


def _run(samples, with_mapper: bool):
    """A hovering target 10 m east of a hovering observer, seen at 10 Hz with a range-biased VD
    point and heard at 1 Hz by its beacon (the track gets its D-ID), logged for 4 s."""
    rng = np.random.default_rng(0)
    m = DPIMapper(MapperConfig(vd_error_tau=10.0))
    stage = TrackLogStage(samples, "A", "dpi", m if with_mapper else None)
    p = np.array([10.0, 0.0, 0.0])
    for k in range(40):
        t = k / 10
        pm = PolarMeasurement(10.0 * np.exp(0.05 + 0.01 * rng.normal()), 0.0, 0.0, 0.1, 1e-3,
                              1e-3, range_bias_sigma=0.05, range_bias_tau=2.0)
        beacons = ([ADPID("A", t, p + rng.normal(0, 0.3, 3), np.eye(3), np.zeros(3),
                          0.01 * np.eye(3))] if k % 10 == 0 else [])
        tracks = m.step(t, ObserverState(t, np.zeros(3)), [VDPID(t=t, polar=pm)], beacons)
        truth = VehicleState("zf", t, p, np.zeros(3), np.array([0, 0, 0, 1.0]), np.zeros(3))
        epoch = Epoch(t, "m300", "zf", {"zf": truth}, 10.0, own=np.zeros(3))
        epoch.tracks["dpi"] = tracks
        stage(epoch)
    return m


def test_the_track_log_holds_the_whole_state_and_the_smoother_uses_it():
    whole, marginal = [], []
    m = _run(whole, True)
    _run(marginal, False)
    assert whole and len(whole) == len(marginal)
    s = whole[-1]
    # position, velocity, the sender's GNSS bias (3), the range error (1)
    assert s.x.shape == (10,) and s.P.shape == (10, 10)
    np.testing.assert_array_equal(s.taus, [m.config.gnss_tau] * 3 + [2.0])
    np.testing.assert_allclose(s.variances[3], 0.05**2)
    np.testing.assert_allclose(s.x[:6], marginal[-1].x)  # the same track, more of it
    rows = smoothed_rows(whole, 0, m.config)
    assert len(rows) == len(whole) and all(np.isfinite(r[4]) for r in rows)
    # the smoothed range is not the marginal's: the range-error state is smoothed with it
    rows_m = smoothed_rows(marginal, 0, m.config)
    assert max(abs(a[4] - b[4]) for a, b in zip(rows, rows_m, strict=True)) > 1e-3
