"""The PHY's compiled distance kernel gives numpy's norms bit for bit, and the channel still
refuses distances that are not finite or negative."""

import numpy as np
import pytest

from testbed.sensing.radio import LogDistanceChannel, RadioInputError
from testbed.swarm.phy_kernels import distances_from


def test_distances_are_numpys_norms_bit_for_bit():
    rng = np.random.default_rng(5)
    for n, scale in ((140, 300.0), (2, 1.0), (500, 1e-3), (64, 1e5)):
        pos = rng.normal(0, scale, (n, 3))
        for s in (0, n // 2, n - 1):
            want = np.linalg.norm(pos - pos[s], axis=1)
            assert np.array_equal(distances_from(pos, s), want)
    ro = rng.normal(0, 300, (140, 3))
    ro.setflags(write=False)  # the sampled paths hand out read-only positions
    assert np.array_equal(distances_from(ro, 7), np.linalg.norm(ro - ro[7], axis=1))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -1.0])
def test_channel_refuses_bad_distances(bad):
    with pytest.raises(RadioInputError):
        LogDistanceChannel().mean_rx_power_dbm(np.array([10.0, bad]))
