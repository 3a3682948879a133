"""Mapping accuracy and association quality of DPI-Mapping on synthetic swarms.

:func:`mapping_study` scores one mapper over one swarm; :func:`mapping_table` produces the
report's table (per K: matcher variants × association rules). Run
``python -m testbed.experiments.mapping_study`` to print it. Noise levels:
:mod:`testbed.experiments.synthetic_swarm`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from pipeline.assignment import greedy, hungarian
from pipeline.bim import bim_match
from pipeline.mapper import DPIMapper, MapperConfig
from testbed.experiments.synthetic_swarm import SwarmConfig, SyntheticSwarm


def mapping_study(make_mapper: Callable[[], object], config: SwarmConfig, n_epochs: int,
                  seed: int, warmup: int = 20) -> dict[str, float]:
    """Run ``make_mapper()`` (a :class:`~pipeline.mapper.DPIMapper`) over a swarm and score it.

    Returns: ``correct`` = fraction of VD P-IDs (after ``warmup`` epochs) whose track carries the
    true D-ID; ``precision`` = correct / VD P-IDs whose track carries any D-ID;
    ``id_switches_per_1000`` = changes of the track (P-ID) that takes a UAV's measurements
    between consecutive detections, per 1000 epochs (all UAVs together); ``d_id_switches_per_1000``
    the same for the D-ID a UAV's track carries; ``ms_per_epoch`` the mean step time [ms].
    """
    swarm = SyntheticSwarm(config, np.random.default_rng(seed))
    mapper = make_mapper()
    correct = assigned = total = 0
    last_pid: dict[str, int] = {}
    last_did: dict[str, str | None] = {}
    sw = dsw = 0
    elapsed = 0.0
    for n in range(n_epochs):
        ep = swarm.step()
        t0 = time.perf_counter()
        tracks = mapper.step(ep.t, ep.observer, ep.vd_pids, ep.beacons)
        elapsed += time.perf_counter() - t0
        if n < warmup:
            continue
        for tr in tracks:
            if tr.vd_index is None:
                continue
            true = ep.vd_truth[tr.vd_index]
            total += 1
            assigned += tr.d_id is not None
            correct += tr.d_id == true
            if true in last_pid and last_pid[true] != tr.p_id:
                sw += 1
            if true in last_did and last_did[true] != tr.d_id:
                dsw += 1
            last_pid[true], last_did[true] = tr.p_id, tr.d_id
    scored = max(n_epochs - warmup, 1)
    return {"correct": correct / max(total, 1), "precision": correct / max(assigned, 1),
            "id_switches_per_1000": 1000 * sw / scored,
            "d_id_switches_per_1000": 1000 * dsw / scored,
            "ms_per_epoch": 1000 * elapsed / max(n_epochs, 1)}


MATCHERS: dict[str, Callable] = {
    "bim-auction": lambda c, gate=None: bim_match(c, gate=gate),
    "bim-paper": lambda c, gate=None: bim_match(c, gate=gate, increment="paper"),
    "hungarian": hungarian,
    "greedy": greedy,
}


def mapping_table(k_values: Sequence[int] = (5, 20, 40, 80, 140), n_epochs: int = 300,
                  seed: int = 0, matchers: Sequence[str] = tuple(MATCHERS),
                  bim_inputs: Sequence[str] = ("track", "measurement"),
                  progress: bool = False) -> list[dict]:
    """Rows ``{k, bim_input, matcher, association, **mapping_study(...)}``.

    For every K and BIM input (:class:`~pipeline.mapper.MapperConfig` ``bim_input``): each
    matcher with the Mahalanobis association, and BIM (auction) with the paper's cosine
    association. The same swarm (seed + K) for every method at one K; ``n_epochs`` at 10 Hz.
    The mapper's GNSS bias time constant is the swarm's (``SwarmConfig.gnss_tau``; the beacons
    carry their bias/white split).
    """
    rows = []
    for k in k_values:
        for bim_input in bim_inputs:
            runs = [(name, "mahalanobis") for name in matchers] + [("bim-auction", "cosine")]
            for name, assoc in runs:
                fn = MATCHERS[name]
                sc = SwarmConfig(k=k)
                res = mapping_study(lambda fn=fn, assoc=assoc, bi=bim_input, sc=sc: DPIMapper(
                    MapperConfig(bim_input=bi, gnss_tau=sc.gnss_tau), matcher=fn,
                    associator=assoc), sc, n_epochs, seed + k)
                rows.append({"k": k, "bim_input": bim_input, "matcher": name,
                             "association": assoc, **res})
                if progress:
                    print(rows[-1], flush=True)
    return rows


def main() -> None:  # pragma: no cover - manual report
    rows = mapping_table(progress=False)
    print(f"{'K':>4} {'bim_input':11} {'matcher':12} {'assoc':12} "
          f"{'correct':>8} {'prec':>6} {'IDsw/1k':>8} "
          f"{'DIDsw/1k':>9} {'ms':>6}")
    for r in rows:
        print(f"{r['k']:4d} {r['bim_input']:11} {r['matcher']:12} {r['association']:12} "
              f"{r['correct']:8.4f} "
              f"{r['precision']:6.3f} {r['id_switches_per_1000']:8.1f} "
              f"{r['d_id_switches_per_1000']:9.1f} {r['ms_per_epoch']:6.2f}")


if __name__ == "__main__":  # pragma: no cover
    main()
