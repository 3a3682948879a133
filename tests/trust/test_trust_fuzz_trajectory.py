"""Fuzzing the CSV trajectory importer: random and mutated files raise only
``TrajectoryFileError``; a file that loads gives a finite reference with increasing time.

``DPI_FUZZ=long`` runs 10 000 examples per test (profiles in ``tests/conftest.py``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from fuzz.mutations import mutate, operations
from hypothesis import event, example, given, settings
from hypothesis import strategies as st

from testbed.errors import TrajectoryFileError
from testbed.sim.trajectories.recorded import load_csv_trajectory

FUZZ = settings.get_profile("dpi-fuzz-" + os.environ.get("DPI_FUZZ", "short"))
DATA = Path(__file__).parents[1] / "data"
VALID = {name: (DATA / name).read_bytes() for name in ("zf_f1200_enu.csv", "zf_f1200_wgs84.csv")}


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz_csv") / "flight.csv"


def _load_and_check(path: Path, data: bytes, smoothing: float | None = None) -> None:
    path.write_bytes(data)
    try:
        ref = load_csv_trajectory(path, smoothing=smoothing)
    except TrajectoryFileError as exc:
        assert exc.path == str(path)
        event("refused")  # --hypothesis-show-statistics shows how often each outcome came up
        return
    event("loaded")
    assert np.all(np.diff(ref.times) > 0)
    assert np.all(np.isfinite(ref.positions)) and np.isfinite(ref.duration)
    for t in np.linspace(-1.0, ref.duration + 1.0, 7):
        p = ref.sample(float(t))
        assert all(np.all(np.isfinite(x)) for x in (p.position, p.velocity, p.acceleration))
        assert np.isfinite(p.yaw)


cell = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.sampled_from(["", " ", "nan", "inf", "-inf", "1e308", "-1e308", "1e-320", "0x10",
                     "1_0", '"1,2"', '"', "٣", "\x00", "1.5e", "+1", "--1", "NaN"]),
    st.text(max_size=6),
)
header = st.lists(st.sampled_from(["t", "x", "y", "z", "lat", "lon", "alt", "yaw", "extra", "",
                                   "T", " t"]), min_size=0, max_size=8)


@pytest.mark.slow
@FUZZ
@given(head=header, rows=st.lists(st.lists(cell, max_size=8), max_size=12),
       newline=st.sampled_from(["\n", "\r\n", "\r"]), bom=st.booleans())
def test_random_csv_text_only_raises_the_typed_error(scratch, head, rows, newline, bom):
    text = newline.join([",".join(head)] + [",".join(r) for r in rows])
    data = ("\ufeff" if bom else "").encode() + text.encode("utf-8", "surrogatepass")
    _load_and_check(scratch, data)


# plausible numbers, then up to two of them replaced by a range limit or a float64 extreme
extreme = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, 1e-6, 9.9e-7, 1e-300, 5e-324, 1e8, -1e8, 1.0000000000000002e8, 1e9,
                     1.000000001e9, 1e15, -9007199254740994.0, 1e6, -1e6, 1e154, 1e308]))
spikes = st.lists(st.tuples(st.integers(0, 39), extreme), max_size=2)


@pytest.mark.slow
@FUZZ
@given(head=st.sampled_from([["t", "x", "y", "z"], ["t", "lat", "lon", "alt", "yaw"]]),
       times=st.lists(st.floats(0, 100), min_size=4, max_size=10, unique=True).map(sorted),
       coords=st.lists(st.floats(-90, 90), min_size=40, max_size=40),
       time_spikes=spikes, coord_spikes=spikes,
       smoothing=st.sampled_from([None, 1e-6, 1.0, 1e6]))
# crashes this suite found (fixed in testbed/sim/trajectories/recorded.py): relative times that
# collapse in float64 (scipy ValueError), a 1e154 s span (overflow in scipy), a 5.6e102 s span
# (inf in the reference), smoothing a four-row file (scipy ValueError)
@example(head=["t", "x", "y", "z"], times=[0.0, 1.0, 2.0, 3.0], coords=[0.0] * 40,
         time_spikes=[(0, -9007199254740994.0), (1, -2.0), (2, -1.0), (3, 0.0)],
         coord_spikes=[], smoothing=None)
@example(head=["t", "x", "y", "z"], times=[-2.0, -1.0, 0.0, 1.0], coords=[0.0] * 40,
         time_spikes=[(3, 1.3407807929942597e154)], coord_spikes=[], smoothing=None)
@example(head=["t", "x", "y", "z"], times=[-2.0, -1.0, 0.0, 1.0], coords=[0.0] * 40,
         time_spikes=[(3, 5.643803094122362e102)], coord_spikes=[], smoothing=None)
@example(head=["t", "x", "y", "z"], times=[0.0, 1.0, 2.0, 3.0], coords=[0.0] * 40,
         time_spikes=[], coord_spikes=[], smoothing=1e-6)
def test_numeric_extremes_only_raise_the_typed_error(scratch, head, times, coords, time_spikes,
                                                     coord_spikes, smoothing):
    # well-formed files whose numbers go to the extremes: huge, tiny, subnormal steps in time
    for i, v in time_spikes:
        times[i % len(times)] = v
    for i, v in coord_spikes:
        coords[i] = v
    n = len(head) - 1
    lines = [",".join(head)] + [
        ",".join([repr(t)] + [repr(coords[(i * n + j) % 40]) for j in range(n)])
        for i, t in enumerate(times)]
    _load_and_check(scratch, "\n".join(lines).encode(), smoothing)


@pytest.mark.slow
@FUZZ
@given(name=st.sampled_from(sorted(VALID)),
       ops=operations(("delete", "insert", "replace", "swap_lines", "duplicate_line"), 5, 4))
def test_mutated_valid_files_only_raise_the_typed_error(scratch, name, ops):
    _load_and_check(scratch, mutate(VALID[name], ops))
