"""The EC study's cost against an older revision of the code, measured side by side.

:func:`compare_runs` times one run of the study (``StudyConfig`` keyword arguments, a seed) in
a fresh subprocess for today's tree and for a temporary ``git worktree`` of ``revision``
(default c9398c7, the last commit before the event loop and the mapper bank were made
cheaper), each with its own tree first on ``PYTHONPATH``, and returns their wall and CPU
seconds and whether their metrics rows agree. Subprocesses keep the two codes apart (one
interpreter cannot import two ``pipeline`` packages) and both pay the same interpreter start.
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


def _git(repo: Path, *args: str) -> str:
    git = shutil.which("git")
    if git is None:
        raise BaselineUnavailable("swarm baseline: git is not on PATH")
    r = subprocess.run([git, "-C", str(repo), *args], capture_output=True, text=True)
    if r.returncode != 0:
        msg = (r.stderr.strip().splitlines() or ["failed"])[-1]
        raise BaselineUnavailable(f"swarm baseline: git {' '.join(args[:2])}: {msg}")
    return r.stdout.strip()


def repo_root() -> Path:
    """The git repository this package lives in."""
    return Path(_git(Path(__file__).resolve().parent, "rev-parse", "--show-toplevel"))


def run_tree(tree: Path, kwargs: dict, seed: int, timeout_s: float) -> dict:
    """One study run by the code in ``tree`` (a subprocess, ``tree`` first on the path)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    try:
        r = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(kwargs), str(seed)],
                           cwd=tree, env=env, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise BaselineUnavailable(f"swarm baseline: the run in {tree} took over "
                                  f"{timeout_s:g} s") from None
    if r.returncode != 0:
        tail = (r.stderr.strip().splitlines() or ["no output"])[-1]
        missing = re.search(r"No module named '([\w.]+)'", tail)
        if missing:  # an older revision's own dependency, no longer one of today's
            pkg = missing.group(1).split(".")[0]
            raise BaselineUnavailable(f"swarm baseline: the code in {tree} needs the package "
                                      f"{pkg!r}, which today's install does not have "
                                      f"(pip install {pkg})")
        raise BaselineUnavailable(f"swarm baseline: the run in {tree} failed: {tail}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def compare_runs(kwargs: dict, seed: int, revision: str = BASELINE_REVISION,
                 timeout_s: float = 3600.0) -> dict:
    """``{"current": run, "baseline": run, "same_rows": bool, "revision": sha}`` with each run
    ``{"wall_s", "cpu_s", "rows"}``; :class:`BaselineUnavailable` when git or ``revision`` is
    not there. The worktree is removed afterwards."""
    root = repo_root()
    try:
        sha = _git(root, "rev-parse", "--verify", "--quiet", f"{revision}^{{commit}}")
    except BaselineUnavailable:
        raise BaselineUnavailable(f"swarm baseline: revision {revision!r} is not a commit of "
                                  f"{root}") from None
    tmp = Path(tempfile.mkdtemp(prefix="swarm-baseline-"))
    tree = tmp / "tree"
    try:
        _git(root, "worktree", "add", "--detach", str(tree), sha)
        try:
            current = run_tree(root, kwargs, seed, timeout_s)
            baseline = run_tree(tree, kwargs, seed, timeout_s)
        finally:
            _git(root, "worktree", "remove", "--force", str(tree))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"current": current, "baseline": baseline, "revision": sha,
            "same_rows": json.dumps(current["rows"]) == json.dumps(baseline["rows"])}
