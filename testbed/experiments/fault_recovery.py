"""How DPI-Mapping recovers from faults on the synthetic swarm: a clean and a faulted mapper side
by side, mapping accuracy per time bin, during the fault and after it."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from pipeline.mapper import DPIMapper
from pipeline.spoofing import SpoofDetector, synthetic_visibility
from testbed.experiments.synthetic_swarm import SwarmConfig, SyntheticSwarm
from testbed.trust.faults import FaultConfig, FaultInjector, GilbertElliott, Span


def recovery_study(seeds: Sequence[int] = range(8), k: int = 20, duration: float = 40.0,
                   fault: tuple[float, float] = (15.0, 25.0), packet_loss: float = 0.3,
                   detector_miss: float = 0.2, burst: GilbertElliott | None = None,
                   bin_s: float = 0.5, warmup: float = 5.0, spoof: bool = False) -> dict:
    """Mapping accuracy of DPI-Mapping on the synthetic swarm (``k`` neighbours, the default
    :class:`~testbed.experiments.synthetic_swarm.SwarmConfig` otherwise) with ``packet_loss`` and
    ``detector_miss`` applied during ``fault`` = (start, end) [s], next to a clean mapper fed the
    same swarm (paired: the faults draw from their own generator).

    Accuracy = share of the epoch's VD P-IDs whose track carries the true D-ID (as
    :func:`testbed.experiments.mapping_study.mapping_study`'s ``correct``). Returns ``bins_t`` [s]
    (bin
    starts), ``faulted`` and ``clean`` accuracy per bin (pooled over seeds), ``during`` (pooled
    over the fault), ``normal`` (clean, pooled after ``warmup``), ``after`` (faulted, pooled
    from 2 s after the fault), ``min_bin_during``, ``recovery_s`` (from the fault's end to the
    start of the first bin from which every faulted bin is within ``tolerance`` of its clean
    bin; ``tolerance`` = 3 binomial standard errors of a bin), counters. With ``spoof`` both
    mappers carry a :class:`~pipeline.spoofing.SpoofDetector` (nominal Pd of the swarm, not told
    of the fault) and ``spoof_flags`` counts the flags raised on these honest vehicles.
    """
    fc = FaultConfig(packet_loss=packet_loss, detector_miss=detector_miss, burst=burst,
                     active=(Span(*fault),))
    nb = math.ceil(duration / bin_s)
    hit = np.zeros((2, nb))
    n = np.zeros((2, nb))
    counters: dict[str, int] = {}
    for seed in seeds:
        sw = SyntheticSwarm(SwarmConfig(k=k), np.random.default_rng(seed))
        inj = FaultInjector(fc, np.random.default_rng([seed, 1]))
        dets = [SpoofDetector(synthetic_visibility(sw.c)) if spoof else None for _ in "cf"]
        clean, faulted = (DPIMapper(spoof_detector=d) for d in dets)
        for _ in range(round(duration / sw.c.dt)):
            ep = sw.step()
            b = min(int(ep.t / bin_s), nb - 1)
            for j, (mapper, vd, truth, beacons) in enumerate((
                    (clean, ep.vd_pids, ep.vd_truth, ep.beacons),
                    (faulted, *inj.vd(ep.t, ep.vd_pids, ep.vd_truth),
                     inj.beacons(ep.t, ep.beacons)))):
                for tr in mapper.step(ep.t, ep.observer, vd, beacons):
                    if tr.vd_index is not None:
                        n[j, b] += 1
                        hit[j, b] += tr.d_id == truth[tr.vd_index]
        for key, v in inj.counters.items():
            counters[key] = counters.get(key, 0) + v
        if spoof:
            for name, d in zip(("spoof_flags_clean", "spoof_flags_faulted"), dets, strict=True):
                counters[name] = counters.get(name, 0) + sum(
                    h[3] == "raised" for h in d.history)
    acc = hit / np.maximum(n, 1)
    t0 = np.arange(nb) * bin_s
    during = (t0 >= fault[0]) & (t0 + bin_s <= fault[1])
    after = t0 >= fault[1] + 2.0
    normal = t0 >= warmup
    se = np.sqrt(np.clip(acc[1] * (1 - acc[1]), 1e-6, None) / np.maximum(n[1], 1))
    ok = acc[1] >= acc[0] - 3 * se
    rec = None
    for i in np.flatnonzero(t0 >= fault[1]):
        if ok[i:].all():
            rec = float(t0[i] - fault[1])
            break

    def pooled(j, mask):
        return float(hit[j, mask].sum() / max(n[j, mask].sum(), 1))

    return {"bins_t": t0.tolist(), "faulted": acc[1].tolist(), "clean": acc[0].tolist(),
            "during": pooled(1, during), "clean_during": pooled(0, during),
            "normal": pooled(0, normal), "after": pooled(1, after),
            "clean_after": pooled(0, after),
            "min_bin_during": float(acc[1][during].min()), "recovery_s": rec,
            "counters": counters, "seeds": list(seeds), "k": k, "fault_s": list(fault),
            "packet_loss": packet_loss, "detector_miss": detector_miss,
            "burst": None if burst is None else dataclasses.asdict(burst)}
