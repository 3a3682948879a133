"""Fuzzing DPIMapper.step: whatever arrives, the step ends in a typed pipeline error with the
mapper's state unchanged, or succeeds with a finite, consistent state.

Inputs: NaN/±inf/huge numbers, empty and large batches, junk objects, duplicated D-IDs, time
going backwards, beacons from the future. The mapper carries a SpoofDetector so its state is
covered too. ``DPI_FUZZ=long`` runs 10 000 examples (profiles in ``tests/conftest.py``).
"""

from __future__ import annotations

import copy
import os

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from pipeline.errors import PipelineError
from pipeline.mapper import DPIMapper, within
from pipeline.pids import ADPID, VDPID, ObserverState, PolarMeasurement
from pipeline.spoofing import SpoofDetector, synthetic_visibility
from testbed.experiments.synthetic_swarm import SwarmConfig, SyntheticSwarm

FUZZ = settings.get_profile("dpi-fuzz-" + os.environ.get("DPI_FUZZ", "short"))


def _warm() -> DPIMapper:
    cfg = SwarmConfig(k=5)
    sw = SyntheticSwarm(cfg, np.random.default_rng(4))
    m = DPIMapper(spoof_detector=SpoofDetector(synthetic_visibility(cfg)))
    for _ in range(25):
        ep = sw.step()
        m.step(ep.t, ep.observer, ep.vd_pids, ep.beacons)
    return m


WARM = _warm()
T0 = WARM.t
D_IDS = [*sorted(WARM.ad)[:3], "10.0.0.99"]

num = st.one_of(st.floats(-1e3, 1e3), st.floats(allow_nan=True, allow_infinity=True),
                st.sampled_from([0.0, -0.0, 1e308, -1e308, 1e200, 5e-324]))
vec = st.lists(num, min_size=3, max_size=3)
bad_vec = st.one_of(vec, st.lists(num, min_size=0, max_size=5), st.just("xyz"), st.none())
junk = st.sampled_from([None, 3, "10.0.0.1", object(), [], {"t": 1.0}])
times = st.one_of(st.just(T0 + 0.1), st.just(T0), st.just(T0 - 0.1), st.just(T0 + 1e9),
                  st.floats(allow_nan=True, allow_infinity=True))


@st.composite
def observers(draw):
    if draw(st.integers(0, 9)) == 0:
        return draw(junk)
    return ("obs", draw(times), draw(st.one_of(st.just([0.0, 0.0, 50.0]), bad_vec)),
            draw(st.one_of(st.just([1.0, 0.0, 0.0]), bad_vec)), draw(num))


@st.composite
def vd_items(draw):
    kind = draw(st.integers(0, 5))
    if kind == 0:
        return draw(junk)
    t = draw(st.one_of(st.just(T0 + 0.1), num))
    if kind <= 3:
        return ("polar", t, draw(st.lists(num, min_size=6, max_size=6)),
                draw(st.one_of(st.none(), vec)))
    return ("cart", t, draw(bad_vec), draw(st.one_of(st.just(np.eye(3).tolist()), bad_vec,
                                                       st.lists(vec, min_size=3, max_size=3))))


@st.composite
def beacon_items(draw):
    if draw(st.integers(0, 7)) == 0:
        return draw(junk)
    return ("ad", draw(st.sampled_from(D_IDS)),
            draw(st.one_of(st.just(T0 + 0.1), st.just(T0 - 5.0), st.just(T0 + 10.0), num)),
            draw(st.one_of(st.just([10.0, 20.0, 50.0]), bad_vec)),
            draw(st.one_of(st.just(np.diag([5.0, 5.0, 10.0]).tolist()), bad_vec,
                           st.lists(vec, min_size=3, max_size=3))),
            draw(st.one_of(st.none(), vec)))


def _build(spec, maker):
    """A record from a spec; constructing it may itself raise the typed error."""
    return maker(spec) if isinstance(spec, tuple) else spec


def _obs(s):
    return ObserverState(s[1], s[2], s[3], s[4])


def _vd(s):
    if s[0] == "polar":
        return VDPID(s[1], polar=PolarMeasurement(*s[2]), velocity=s[3])
    return VDPID(s[1], position=s[2], position_cov=s[3])


def _ad(s):
    return ADPID(s[1], s[2], s[3], s[4], s[5])


def _snapshot(m: DPIMapper):
    sd = m.spoof_detector
    return (m.t, m.observer, m.p_ids.copy(), list(m.d_ids), m.bank.x.copy(), m.bank.P.copy(),
            m.bank.t.copy(), {d: id(b) for d, b in m.ad.items()}, dict(m.counters), m._next_id,
            [(tr.p_id, tr.d_id, tr.t) for tr in m.tracks], m.last_vd_t.copy(), m.hits.copy(),
            dict(sd.flags), len(sd.history), dict(sd.counters), m.select(within(1e9)))


def _same(a, b) -> bool:
    for x, y in zip(a, b, strict=True):
        if isinstance(x, np.ndarray):
            if not np.array_equal(x, y, equal_nan=True):
                return False
        elif x != y:
            return False
    return True


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow in MUCM, then refused
@settings(FUZZ)
@given(t=times, obs=observers(), vd=st.lists(vd_items(), max_size=8),
       beacons=st.lists(beacon_items(), max_size=8), big=st.integers(0, 400))
@example(t=T0 + 0.1, obs=("obs", T0 + 0.1, [0.0, 0.0, 50.0], [1.0, 0, 0], 0.0), vd=[],
         beacons=[], big=400)
@example(t=T0 - 0.1, obs=("obs", T0 - 0.1, [0.0, 0.0, 50.0], [1.0, 0, 0], 0.0), vd=[],
         beacons=[], big=0)
@example(t=T0 + 0.1, obs=("obs", T0 + 0.1, [0.0, 0.0, 50.0], [1.0, 0, 0], 0.0), vd=[],
         beacons=[("ad", "10.0.0.99", T0 + 10.0, [10.0, 20.0, 50.0], np.eye(3).tolist(), None)],
         big=0)
def test_step_ends_in_a_typed_error_with_state_unchanged_or_a_sound_state(t, obs, vd, beacons,
                                                                         big):
    m = copy.deepcopy(WARM)
    before = _snapshot(m)
    try:
        observer = _build(obs, _obs)
        vd_pids = [_build(s, _vd) for s in vd]
        bcs = [_build(s, _ad) for s in beacons]
        if big:  # a large K: many copies of one valid detection
            vd_pids += [VDPID(T0 + 0.1, polar=PolarMeasurement(30.0, 0.1 * k, 0.0, 1.0, 0.01,
                                                               0.01)) for k in range(big)]
    except PipelineError:
        return  # the records themselves refused the input
    try:
        tracks = m.step(t, observer, vd_pids, bcs)
    except PipelineError:
        assert _same(before, _snapshot(m)), "a rejected step changed the mapper's state"
        return
    # accepted: a finite, consistent state
    assert np.isfinite(m.bank.x).all() and np.isfinite(m.bank.P).all()
    assert all(tr.t <= m.t + 1e-9 for tr in tracks)
    held = [tr.d_id for tr in tracks if tr.d_id is not None]
    assert len(held) == len(set(held)), "a D-ID on two tracks"
    assert not set(held) & m.spoof_detector.flagged, "a flagged D-ID in the table"
    assert not set(m.select(within(1e9))) & m.spoof_detector.flagged
