"""MapperConfig.gnss_white_many gives, record by record, the white covariance gnss_split
gives (records with their own bias/white split and records split by the config's ratio)."""

import numpy as np

from pipeline.mapper_config import MapperConfig
from pipeline.pids import ADPID


def _beacons(rng, k):
    out = []
    for i in range(k):
        A = rng.normal(0, 2, (3, 3))
        own = i % 3 == 0
        out.append(ADPID(f"d{i}", 1.0, rng.normal(0, 50, 3), A @ A.T + np.eye(3),
                         bias_sigma=rng.uniform(0, 3, 3) if own else None,
                         white_sigma=rng.uniform(0, 2, 3) if own else None))
    return out


def test_white_covariances_are_each_records_own_split():
    rng = np.random.default_rng(3)
    beacons = _beacons(rng, 11)
    for cfg in (MapperConfig(), MapperConfig(gnss_bias_model=False)):
        got = cfg.gnss_white_many(beacons)
        want = np.array([cfg.gnss_split(b)[1] for b in beacons])
        assert got.shape == (11, 3, 3) and np.array_equal(got, want)
        assert cfg.gnss_white_many([]).shape == (0, 3, 3)
