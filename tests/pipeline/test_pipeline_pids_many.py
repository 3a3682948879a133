"""The batch constructors of the pipeline's records (``ObserverState.many``,
``PolarMeasurement.many``, ``VDPID.many``, ``ADPID.many``) give the records one constructor
call per row gives, field for field, and refuse a bad row with that row's own error."""

import dataclasses

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.pids import ADPID, VDPID, ObserverState, PolarMeasurement


def _same(a, b) -> bool:
    """Every field equal (arrays by value and dtype, the rest by ==) and of the same type."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (isinstance(x, np.ndarray) and isinstance(y, np.ndarray)
                    and x.dtype == y.dtype and np.array_equal(x, y)):
                return False
        elif type(x) is not type(y) or x != y:
            return False
    return True


def test_observer_states_are_each_rows_own():
    rng = np.random.default_rng(0)
    p, v = rng.normal(0, 100, (7, 3)), rng.normal(0, 20, (7, 3))
    h = np.arctan2(v[:, 1], v[:, 0]).tolist()
    cov, bias, white = np.diag([4.0, 4.0, 9.0]), np.array([1.5, 1.5, 2.5]), np.ones(3)
    got = ObserverState.many(2.5, p, v, h, cov, bias, white)
    want = [ObserverState(2.5, p[i], v[i], h[i], cov, bias, white) for i in range(7)]
    assert all(_same(a, b) for a, b in zip(got, want, strict=True))
    assert ObserverState.many(1.0, np.zeros((0, 3)), np.zeros((0, 3)), []) == []


def test_observer_states_refuse_what_one_state_refuses():
    p = np.zeros((2, 3))
    with pytest.raises(InputError, match=r"observer\.position"):
        ObserverState.many(0.0, np.array([[0.0, np.nan, 0.0], [0, 0, 0]]), p, [0.0, 0.0])
    with pytest.raises(InputError, match="heading must be finite"):
        ObserverState.many(0.0, p, p, [0.0, np.inf])
    with pytest.raises(InputError, match="not symmetric"):
        ObserverState.many(0.0, p, p, [0.0, 0.0], np.array([[1, 2, 0], [0, 1, 0], [0, 0, 1.]]))
    with pytest.raises(InputError, match="both bias_sigma and white_sigma"):
        ObserverState.many(0.0, p, p, [0.0, 0.0], None, np.ones(3))


def test_polar_measurements_are_each_rows_own():
    rng = np.random.default_rng(1)
    cols = [rng.uniform(0, 80, 9), rng.uniform(-3, 3, 9), rng.uniform(-1, 1, 9),
            rng.uniform(0, 2, 9), rng.uniform(0, 0.1, 9), rng.uniform(0, 0.1, 9)]
    got = PolarMeasurement.many(*cols)
    want = [PolarMeasurement(*(float(c[q]) for c in cols)) for q in range(9)]
    assert all(_same(a, b) for a, b in zip(got, want, strict=True))
    assert PolarMeasurement.many(*[np.zeros(0)] * 6) == []
    cols[3][4] = -1.0
    with pytest.raises(InputError, match="sigmas must be >= 0"):
        PolarMeasurement.many(*cols)
    cols[0][2] = np.nan
    with pytest.raises(InputError, match="not finite"):  # the first bad row's error
        PolarMeasurement.many(*cols)


def test_beacons_are_each_rows_own_with_their_own_extra():
    rng = np.random.default_rng(2)
    k = 5
    ids, ts = [f"10.0.0.{i}" for i in range(k)], rng.uniform(0, 3, k).tolist()
    p, v = rng.normal(0, 100, (k, 3)), rng.normal(0, 20, (k, 3))
    pc, vc = np.diag([10.0, 10.0, 20.0]), np.eye(3) * 0.04
    wings, colours = ["quad", None, "hex", "quad", "fixed"], ["red", "black", None, "red", "w"]
    got = ADPID.many(ids, ts, p, pc, v, vc, wings, colours)
    want = [ADPID(ids[i], ts[i], p[i], pc, v[i], vc, wings[i], colours[i]) for i in range(k)]
    assert all(_same(a, b) for a, b in zip(got, want, strict=True))
    got[0].extra["x"] = 1
    assert got[1].extra == {}
    ts[3] = float("nan")
    with pytest.raises(InputError, match=r"'10\.0\.0\.3': t must be finite"):
        ADPID.many(ids, ts, p, pc, v, vc, wings, colours)
    with pytest.raises(InputError, match="negative variance"):
        ADPID.many(ids[:1], [0.0], p[:1], -pc, v[:1], vc, wings[:1], colours[:1])


def test_vd_pids_are_each_rows_own_with_their_own_extra():
    pms = PolarMeasurement.many([10.0, 20.0, 30.0], [0.1, 0.2, 0.3], [0.0, 0.1, -0.1],
                                [1.0, 1.0, 2.0], [0.01] * 3, [0.02] * 3)
    wings, colours, sources = ["quad", None, "hex"], [None, "red", "black"], ["camera",
                                                                             "radar", "camera"]
    got = VDPID.many(1.5, pms, wings, colours, sources, 0.9, 0.8)
    want = [VDPID(1.5, polar=p, wing_type=w, wing_confidence=0.9, colour=c,
                  colour_confidence=0.8, source=s)
            for p, w, c, s in zip(pms, wings, colours, sources, strict=True)]
    assert all(_same(a, b) for a, b in zip(got, want, strict=True))
    got[0].extra["x"] = 1
    assert got[1].extra == {}
    assert VDPID.many(1.0, [], [], [], []) == []
    with pytest.raises(InputError, match="exactly one of polar or position"):
        VDPID.many(1.0, [None], [None], [None], ["camera"])
    with pytest.raises(InputError, match="confidence must be in"):
        VDPID.many(1.0, pms, wings, colours, sources, 1.5)
