"""The EC study runs whose metrics rows are kept as a golden file (``data/study_golden.json``).

Run as a script to (re)write the file from the code on ``PYTHONPATH``:
``PYTHONPATH=<tree> python tests/swarm/golden_runs.py tests/swarm/data/study_golden.json``. The
file in the repository was written this way from a worktree of commit c9398c7, the code before
the study's event loop and mapper bank were made cheaper; ``test_swarmstudy_golden`` checks that
today's code gives every row exactly (same seeds, every column bit for bit).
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


if __name__ == "__main__":
    out = {c[0]: rows_of(c) for c in CASES}
    out["_how"] = ("Written by tests/swarm/golden_runs.py run with PYTHONPATH set to a git "
                   "worktree of commit c9398c7 (the code before the event loop, PHY kernels "
                   "and batched mapper step); one list of metrics rows per case of "
                   "golden_runs.CASES.")
    with open(sys.argv[1], "w") as f:
        json.dump(out, f, indent=1, sort_keys=True)
