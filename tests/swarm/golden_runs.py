"""The EC study runs whose metrics rows are kept as a golden file (``data/study_golden.json``).

Run as a script to (re)write the file from the code on ``PYTHONPATH``:
``PYTHONPATH=<tree> python tests/swarm/golden_runs.py tests/swarm/data/study_golden.json``. The
file in the repository was written this way from a worktree of commit c9398c7, the code before
the study's event loop and mapper bank were made cheaper; ``test_swarmstudy_golden`` checks that
today's code gives every row exactly (same seeds, every column bit for bit).

An intended change of some methods' behaviour rewrites only their rows, the others kept as they
are (so they still pin the old code):
``python tests/swarm/golden_runs.py tests/swarm/data/study_golden.json --methods
feedback,feedback_rssi``
(done when feedback and feedback_rssi came to select by P(intended) like DPI: of their rows only
paper_140's feedback row changed).
"""

from __future__ import annotations

import json
import sys

# (name, StudyConfig keyword arguments, seed, run): every method of the registry, the paper's
# fastest cell, and the trust layer (authenticated beacons, a fault mix) on a smaller swarm.
CASES = (
    ("all_methods_40", dict(uavs=40, max_speed=60.0, duration_s=1.0,
                            methods=("broadcast", "feedback", "feedback_rssi", "dpi",
                                     "dpi_confirmed", "dpi_fallback", "dpi_ad")), 3, 0),
    ("paper_140", dict(uavs=140, max_speed=60.0, duration_s=0.5, warmup_s=0.5, drain_s=0.5,
                       methods=("broadcast", "feedback", "dpi")), 1, 0),
    ("hmac_faults_20", dict(uavs=20, max_speed=20.0, duration_s=1.5, auth="hmac",
                            methods=("broadcast", "dpi"), faults="mix"), 5, 1),
)


def study_config(kwargs: dict):
    """The StudyConfig of a case (``faults="mix"``: every fault kind at once)."""
    from testbed.swarm.study import StudyConfig
    from testbed.trust.faults import faults_from_options

    kw = dict(kwargs)
    if kw.get("faults") == "mix":
        kw["faults"] = faults_from_options(
            packet_loss=0.2, burst_length=3.0, detector_miss=0.2, fault_span="1:2.5",
            gnss_outages=["10.0.0.2:1:2"], clock_offsets=["0.2"],
            manoeuvres=["10.0.0.5:1.5:0,15,0:1"])
    return StudyConfig(**kw)


def rows_of(case) -> list[dict]:
    """The metrics rows of one case, JSON-safe (NaN kept as the string 'nan')."""
    from testbed.swarm.study import run_study

    _, kwargs, seed, run = case
    rows, _ = run_study(study_config(kwargs), seed, run)
    return json.loads(json.dumps(rows, default=str, allow_nan=True))


def rewrite_methods(path: str, methods: set[str]) -> list[str]:
    """Replace, in the golden file ``path``, the rows of ``methods`` by today's; the other rows
    stay. Returns the "case/method" names whose row changed."""
    with open(path) as f:
        old = json.load(f)
    changed = []
    for c in CASES:
        if not methods & set(c[1]["methods"]):
            continue
        new = rows_of(c)
        rows = old[c[0]]
        for q, (a, b) in enumerate(zip(new, rows, strict=True)):
            if a["method"] in methods:
                if json.dumps(a, sort_keys=True) != json.dumps(b, sort_keys=True):
                    changed.append(f"{c[0]}/{a['method']}")
                rows[q] = a
    note = (f" The rows of {', '.join(sorted(methods))} were rewritten by golden_runs.py "
            "--methods after their intended change (the other rows kept).")
    if note not in old["_how"]:
        old["_how"] += note
    with open(path, "w") as f:
        json.dump(old, f, indent=1, sort_keys=True)
    return changed


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[2] == "--methods":
        print("changed:", rewrite_methods(sys.argv[1], set(sys.argv[3].split(","))))
        sys.exit(0)
    out = {c[0]: rows_of(c) for c in CASES}
    out["_how"] = ("Written by tests/swarm/golden_runs.py run with PYTHONPATH set to a git "
                   "worktree of commit c9398c7 (the code before the event loop, PHY kernels "
                   "and batched mapper step); one list of metrics rows per case of "
                   "golden_runs.CASES.")
    with open(sys.argv[1], "w") as f:
        json.dump(out, f, indent=1, sort_keys=True)
