"""Cost of spoofing detection: DPIMapper epochs with a :class:`pipeline.spoofing.SpoofDetector`
against the same epochs without it, timed in the same process (ratio = with / without).

The epochs are recorded once from the synthetic swarm (K neighbours, default config, seeded by
the context) after a 5 s warm-up, so both mappers see identical inputs; one timed call runs a
fresh mapper through all of them.
"""

from __future__ import annotations

from testbed.benchmarks.registry import BenchContext, BenchRow, median_time, register


@register("trust")
def spoof_detector_epoch(ctx: BenchContext) -> list[BenchRow]:
    """ms per mapper epoch with and without the spoof detector at K = 20 and K = 80."""
    import numpy as np

    from pipeline.mapper import DPIMapper
    from pipeline.spoofing import SpoofDetector, synthetic_visibility
    from testbed.experiments.synthetic_swarm import SwarmConfig, SyntheticSwarm

    rows = []
    n = 30 if ctx.quick else 100
    for k in (20, 80):
        cfg = SwarmConfig(k=k)
        sw = SyntheticSwarm(cfg, np.random.default_rng(ctx.seed))
        epochs = [sw.step() for _ in range(50 + n)]

        def run(detector: bool, epochs=epochs, cfg=cfg) -> None:
            m = DPIMapper(spoof_detector=SpoofDetector(synthetic_visibility(cfg))
                          if detector else None)
            for ep in epochs:
                m.step(ep.t, ep.observer, ep.vd_pids, ep.beacons)

        reps = ctx.repeats(10)
        base = median_time(lambda run=run: run(False), reps) / len(epochs)
        with_sd = median_time(lambda run=run: run(True), reps) / len(epochs)
        rows.append(BenchRow("trust", f"spoof_detector_k{k}", with_sd * 1e3, "ms/epoch",
                             baseline=base * 1e3, ratio=with_sd / base,
                             note="mapper epoch with the spoof detector vs without",
                             extra={"k": k, "epochs": len(epochs)}))
    return rows
