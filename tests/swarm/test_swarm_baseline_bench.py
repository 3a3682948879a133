"""The bench row against a baseline revision fails with one clear line, not a traceback, when
git or the revision cannot be had (the comparison itself is the bench's, minutes long)."""

import pytest

import testbed.benchmarks.swarm_study as swarm_study
from testbed.benchmarks.registry import BenchContext
from testbed.benchmarks.swarm_baseline import BaselineUnavailable, compare_runs


def test_an_unknown_revision_is_one_line_naming_it():
    with pytest.raises(BaselineUnavailable) as e:
        compare_runs({"uavs": 2}, 0, revision="no-such-revision-0123")
    msg = str(e.value)
    assert msg.startswith("swarm baseline: revision 'no-such-revision-0123' is not a commit")
    assert "\n" not in msg


def test_without_git_on_the_path_the_bench_gives_one_row_saying_so(monkeypatch):
    monkeypatch.setenv("PATH", "")
    rows = swarm_study.against_baseline(BenchContext(quick=True))
    assert len(rows) == 1 and rows[0].note == "swarm baseline: git is not on PATH"
    assert rows[0].value != rows[0].value  # nan: no timing
