"""The bench row against a baseline revision fails with one clear line, not a traceback, when
git or the revision cannot be had (the comparison itself is the bench's, minutes long)."""

import pytest

import testbed.benchmarks.swarm_study as swarm_study
from testbed.benchmarks.baseline_tree import BaselineUnavailable, compare_runs
from testbed.benchmarks.registry import BenchContext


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


def test_a_tree_that_needs_a_missing_package_says_which(tmp_path):
    """An older revision whose code imports a package today's install lacks: one line naming
    the package and how to get it."""
    from testbed.benchmarks.baseline_tree import run_tree

    pkg = tmp_path / "testbed" / "swarm"
    pkg.mkdir(parents=True)
    (tmp_path / "testbed" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "study.py").write_text("import no_such_package_0123\n")
    with pytest.raises(BaselineUnavailable) as e:
        run_tree(tmp_path, "import testbed.swarm.study", [], 60.0, "swarm baseline")
    msg = str(e.value)
    assert "'no_such_package_0123'" in msg and "pip install no_such_package_0123" in msg
    assert "\n" not in msg


def test_bench_json_holds_a_row_that_could_not_be_timed(tmp_path):
    """A row whose value is NaN (no timing) is written as null: bench.json stays strict JSON."""
    import json

    from testbed.commands.bench import json_safe

    row = {"value": float("nan"), "ratio": float("inf"), "extra": {"x": [1.0, float("nan")]}}
    out = json.loads(json.dumps(json_safe(row), allow_nan=False))
    assert out == {"value": None, "ratio": None, "extra": {"x": [1.0, None]}}
