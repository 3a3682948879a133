"""Today's code against an older revision, measured side by side in one bench run.

:func:`compare_trees` runs one child script (Python source that prints one JSON line last) in
a fresh subprocess for today's tree and for a temporary ``git worktree`` of a revision, each
with its own tree first on ``PYTHONPATH``, and returns both outputs. Subprocesses keep the two
codes apart (one interpreter cannot import two ``testbed`` packages) and both pay the same
interpreter start. :func:`compare_runs` is the EC study's use of it: one study run
(``StudyConfig`` keyword arguments, a seed) against c9398c7, the last commit before the event
loop and the mapper bank were made cheaper.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from testbed.errors import ConfigError

BASELINE_REVISION = "c9398c7"

# run in the subprocess: one study run, its rows and its own CPU and wall seconds, as JSON
_CHILD = """
import json, sys, time
from testbed.swarm.study import StudyConfig, run_study
kw, seed = json.loads(sys.argv[1]), int(sys.argv[2])
if "methods" in kw:
    kw["methods"] = tuple(kw["methods"])
w0, c0 = time.perf_counter(), time.process_time()
rows, _ = run_study(StudyConfig(**kw), seed, 0)
out = {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0, "rows": rows}
print(json.dumps(out, default=str))
"""


class BaselineUnavailable(ConfigError):
    """git, the repository or the baseline revision cannot be had (one-line message)."""


def _git(repo: Path, *args: str, what: str = "baseline") -> str:
    git = shutil.which("git")
    if git is None:
        raise BaselineUnavailable(f"{what}: git is not on PATH")
    r = subprocess.run([git, "-C", str(repo), *args], capture_output=True, text=True)
    if r.returncode != 0:
        msg = (r.stderr.strip().splitlines() or ["failed"])[-1]
        raise BaselineUnavailable(f"{what}: git {' '.join(args[:2])}: {msg}")
    return r.stdout.strip()


def repo_root(what: str = "baseline") -> Path:
    """The git repository this package lives in."""
    return Path(_git(Path(__file__).resolve().parent, "rev-parse", "--show-toplevel", what=what))


def run_tree(tree: Path, child: str, args: list[str], timeout_s: float,
             what: str = "baseline") -> dict:
    """The JSON that ``child`` prints last when run by the code in ``tree`` (a subprocess,
    ``tree`` first on the path, ``args`` as its argv); one-line errors naming ``what``."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    try:
        r = subprocess.run([sys.executable, "-c", child, *args], cwd=tree, env=env,
                           capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise BaselineUnavailable(f"{what}: the run in {tree} took over "
                                  f"{timeout_s:g} s") from None
    if r.returncode != 0:
        tail = (r.stderr.strip().splitlines() or ["no output"])[-1]
        missing = re.search(r"No module named '([\w.]+)'", tail)
        if missing:  # an older revision's own dependency, no longer one of today's
            pkg = missing.group(1).split(".")[0]
            raise BaselineUnavailable(f"{what}: the code in {tree} needs the package "
                                      f"{pkg!r}, which today's install does not have "
                                      f"(pip install {pkg})")
        raise BaselineUnavailable(f"{what}: the run in {tree} failed: {tail}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def compare_trees(child: str, args: list[str], revision: str, timeout_s: float = 3600.0,
                  what: str = "baseline") -> dict:
    """``{"current": out, "baseline": out, "revision": sha}``: ``child``'s JSON from today's
    tree, then from a worktree of ``revision`` (removed afterwards); :class:`BaselineUnavailable`
    when git or ``revision`` is not there."""
    root = repo_root(what)
    try:
        sha = _git(root, "rev-parse", "--verify", "--quiet", f"{revision}^{{commit}}", what=what)
    except BaselineUnavailable:
        raise BaselineUnavailable(f"{what}: revision {revision!r} is not a commit of "
                                  f"{root}") from None
    tmp = Path(tempfile.mkdtemp(prefix="baseline-tree-"))
    tree = tmp / "tree"
    try:
        _git(root, "worktree", "add", "--detach", str(tree), sha, what=what)
        try:
            current = run_tree(root, child, args, timeout_s, what)
            baseline = run_tree(tree, child, args, timeout_s, what)
        finally:
            _git(root, "worktree", "remove", "--force", str(tree), what=what)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"current": current, "baseline": baseline, "revision": sha}


def compare_runs(kwargs: dict, seed: int, revision: str = BASELINE_REVISION,
                 timeout_s: float = 3600.0) -> dict:
    """One EC study run by today's code and by ``revision``: :func:`compare_trees`'s dict, each
    run ``{"wall_s", "cpu_s", "rows"}``, plus ``same_rows`` (the metrics rows agree)."""
    r = compare_trees(_CHILD, [json.dumps(kwargs), str(seed)], revision, timeout_s,
                      "swarm baseline")
    r["same_rows"] = json.dumps(r["current"]["rows"]) == json.dumps(r["baseline"]["rows"])
    return r
