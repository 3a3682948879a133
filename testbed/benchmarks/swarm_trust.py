"""Cost of authenticated beacons in the swarm EC study: the real-time factor with authentication
against without (the budget is 20 %).

One ``dpi`` run of :func:`testbed.swarm.study.run_study` at 40 UAVs (max speed 60 m/s: the
fastest cell, most beacons) per variant — ``auth`` none (baseline: the fix handed over as an
object), unsigned (version-1 wire packets: the wire format's own cost), ed25519, hmac, and
ed25519 without the shared tag cache (every receiver checks every signature itself) — on the
same seed,
so every variant simulates the same swarm. The variants are interleaved round by round (a shared
machine's load drifts alike for all) and each value is the median over the rounds of wall seconds
per simulated second (warm-up and drain included); the note gives the CPU-time median too.
``ratio`` is against ``none`` (without authentication); ``extra.ratio_vs_unsigned``
against the unsigned wire (the cost of the signatures alone).
"""

from __future__ import annotations

import statistics
import time

from testbed.benchmarks.registry import BenchContext, BenchRow, register
from testbed.swarm.study import StudyConfig, run_study

VARIANTS = (("none", True), ("unsigned", True), ("ed25519", True), ("hmac", True),
            ("ed25519", False))


@register("trust")
def swarm_auth_rtf(ctx: BenchContext) -> list[BenchRow]:
    """Wall s per simulated s of the swarm's dpi method with and without beacon authentication
    at 40 UAVs; ratio = with / without (medians, same process, interleaved)."""
    duration = 1.0 if ctx.quick else 4.0
    rounds = 3 if ctx.quick else 5
    cfgs = [StudyConfig(uavs=40, max_speed=60.0, duration_s=duration, methods=("dpi",),
                        auth=a, auth_shared_tag_cache=shared) for a, shared in VARIANTS]
    run_study(cfgs[0], ctx.seed, 0)  # warm-up: imports, first-call costs
    wall = [[] for _ in cfgs]
    cpu = [[] for _ in cfgs]
    rows_out = [None] * len(cfgs)
    for _ in range(rounds):
        for k, cfg in enumerate(cfgs):
            t0 = time.perf_counter()
            rows, timing = run_study(cfg, ctx.seed, 0)
            wall[k].append((time.perf_counter() - t0) / cfg.end_s)
            cpu[k].append(timing["cpu_s"] / cfg.end_s)
            rows_out[k] = rows[0]
    base_w, base_c = statistics.median(wall[0]), statistics.median(cpu[0])
    wire_w = statistics.median(wall[1])
    out = []
    for k, (auth, shared) in enumerate(VARIANTS):
        w, c = statistics.median(wall[k]), statistics.median(cpu[k])
        name = f"swarm_rtf_40uav_{auth}" + ("" if shared else "_no_tag_cache")
        row = rows_out[k]
        extra = {"cpu_s_per_sim_s": c, "cpu_ratio": c / base_c, "rounds": rounds,
                 "ratio_vs_unsigned": w / wire_w,
                 "sim_s": cfgs[k].end_s, "beacons_sent": row["beacons_sent"],
                 "verified": row.get("auth_accepted", 0),
                 "gated_unverified": row.get("auth_gated_unverified", 0)}
        out.append(BenchRow("trust", name, w, "s/s", baseline=base_w, ratio=w / base_w,
                            note=f"dpi, {cfgs[k].end_s:g} s simulated; vs unsigned wire "
                                 f"{w / wire_w:.2f}; cpu {c:.3f} s/s (ratio {c / base_c:.2f})",
                            extra=extra))
    return out
