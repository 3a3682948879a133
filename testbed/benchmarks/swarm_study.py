"""EC study benchmarks: cost of one run (wall and CPU seconds per simulated second at 40 and 140
UAVs, per method; events per second), the 140-UAV run against the baseline revision in the same
bench run, and sweep throughput with 1 and 2 Dask workers."""

from __future__ import annotations

import tempfile
import time

from testbed.benchmarks.baseline_tree import BASELINE_REVISION, BaselineUnavailable, compare_runs
from testbed.benchmarks.registry import BenchContext, BenchRow, register
from testbed.swarm.study import StudyConfig, run_study
from testbed.swarm.sweep import SweepSpec, run_sweep

METHODS = ("broadcast", "feedback", "dpi")


@register("swarm_study")
def run_cost(ctx: BenchContext) -> list[BenchRow]:
    """One run at 40 and 140 UAVs (max speed 60 m/s), all three methods, 10 s of EC traffic
    (1 s with --quick); simulated time includes the 1 s warm-up and 1 s drain."""
    rows = []
    duration = 1.0 if ctx.quick else 10.0
    for n in (40, 140):
        cfg = StudyConfig(uavs=n, max_speed=60.0, duration_s=duration, methods=METHODS)
        t0 = time.perf_counter()
        _, timing = run_study(cfg, ctx.seed, 0)
        wall = time.perf_counter() - t0
        sim = cfg.end_s
        for m in METHODS:
            rows.append(BenchRow("swarm_study", f"{m}_{n}uav_wall_per_sim_s",
                                 timing[f"{m}_s"] / sim, "s/s",
                                 note=f"cpu {timing[f'{m}_cpu_s'] / sim:.3f} s/s"))
        rows.append(BenchRow("swarm_study", f"run_{n}uav_wall_s", wall, "s",
                             note=f"{duration:g} s EC traffic, {sim:g} s simulated, 3 methods; "
                                  f"cpu {timing['cpu_s']:.1f} s",
                             extra={"cpu_s": timing["cpu_s"], "events": timing["events"]}))
        rows.append(BenchRow("swarm_study", f"run_{n}uav_events_per_s",
                             timing["events"] / timing["wall_s"], "events/s"))
    return rows


@register("swarm_study")
def against_baseline(ctx: BenchContext) -> list[BenchRow]:
    """The 140-UAV run (60 m/s, 3 methods, 10 s of EC traffic; 1 s with --quick) by today's
    code and by the baseline revision (:mod:`testbed.benchmarks.baseline_tree`), each in its
    own subprocess, one after the other: wall and CPU seconds, the ratio today / baseline, and
    whether the metrics rows are identical. Without git or the revision: one row saying why."""
    duration = 1.0 if ctx.quick else 10.0
    kwargs = {"uavs": 140, "max_speed": 60.0, "duration_s": duration, "methods": list(METHODS)}
    try:
        r = compare_runs(kwargs, ctx.seed, BASELINE_REVISION)
    except BaselineUnavailable as e:
        return [BenchRow("swarm_study", "run_140uav_vs_baseline", float("nan"), "ratio",
                         note=str(e))]
    cur, base = r["current"], r["baseline"]
    same = "identical rows" if r["same_rows"] else "ROWS DIFFER"
    note = f"{duration:g} s EC traffic; baseline {r['revision'][:7]}; {same}"
    return [
        BenchRow("swarm_study", "run_140uav_vs_baseline_wall_s", cur["wall_s"], "s",
                 baseline=base["wall_s"], ratio=cur["wall_s"] / base["wall_s"], note=note),
        BenchRow("swarm_study", "run_140uav_vs_baseline_cpu_s", cur["cpu_s"], "s",
                 baseline=base["cpu_s"], ratio=cur["cpu_s"] / base["cpu_s"], note=note),
    ]


@register("swarm_study")
def sweep_throughput(ctx: BenchContext) -> list[BenchRow]:
    """Runs per second of a small sweep (20 UAVs, 1 s, 3 methods) on a LocalCluster: 1 worker
    thread (the baseline), 1 worker process, 2 worker processes (start-up included)."""
    runs = 2 if ctx.quick else 6
    spec = SweepSpec(uavs=(20,), max_speeds=(20.0,), runs=runs, duration_s=1.0,
                     methods=METHODS, seed=ctx.seed)
    rows, base = [], None
    for label, workers, procs in (("1_thread", 1, False), ("1_process", 1, True),
                                  ("2_processes", 2, True)):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            run_sweep(spec, d, workers=workers, processes=procs, progress=False)
            rate = runs / (time.perf_counter() - t0)
        base = base or rate
        rows.append(BenchRow("swarm_study", f"sweep_{label}_runs_per_s", rate, "runs/s",
                             baseline=base, ratio=rate / base,
                             note=f"{runs} runs, LocalCluster start-up included"))
    return rows
