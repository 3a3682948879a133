"""Reproducible measurement of BIM against exact optima (the figures in the report).

:func:`f1_gap_study` compares every BIM variant with ``linear_sum_assignment`` on random square
instances (costs uniform in [low, high]); :func:`brute_force_study` compares every matcher with
the exact minimum of f1 + f2 found by enumerating all permutations (small n only).
Run ``python -m testbed.experiments.bim_study`` for the table.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np

from pipeline.assignment import Matching, bottleneck, greedy, hungarian, objective
from pipeline.bim import bim_match


def bim_variants() -> dict[str, Callable[[np.ndarray], Matching]]:
    """Named matchers: the four BIM variants (increment × exchange) and the baselines."""
    return {
        "bim-auction+exchange": lambda c: bim_match(c),
        "bim-auction": lambda c: bim_match(c, exchange=False),
        "bim-paper+exchange": lambda c: bim_match(c, increment="paper"),
        "bim-paper": lambda c: bim_match(c, increment="paper", exchange=False),
        "hungarian": hungarian,
        "greedy": greedy,
        "bottleneck": bottleneck,
    }


def f1_gap_study(n_instances: int = 1000, size: int = 20, low: float = 1.0, high: float = 10.0,
                 seed: int = 0) -> dict[str, dict[str, float]]:
    """Per matcher: mean relative f1 gap to the optimum, mean worst cost, mean f2 (dimensionless).

    Instances: ``size × size`` costs uniform in [low, high] from ``default_rng(seed)``.
    """
    rng = np.random.default_rng(seed)
    names = bim_variants()
    acc = {k: {"f1_gap": [], "worst": [], "f2": []} for k in names}
    for _ in range(n_instances):
        c = rng.uniform(low, high, (size, size))
        opt = objective(c, hungarian(c))[0]
        for k, fn in names.items():
            m = fn(c)
            f1, f2, _ = objective(c, m)
            acc[k]["f1_gap"].append(f1 / opt - 1)
            acc[k]["worst"].append(c[m.rows, m.cols].max())
            acc[k]["f2"].append(f2)
    return {k: {q: float(np.mean(v)) for q, v in d.items()} for k, d in acc.items()}


def brute_force_study(n_instances: int = 200, size: int = 6, seed: int = 1
                      ) -> dict[str, dict[str, float]]:
    """Per matcher: mean and max relative gap of f1 + f2 to its exact minimum (all permutations)."""
    rng = np.random.default_rng(seed)
    names = bim_variants()
    perms = np.array(list(itertools.permutations(range(size))))
    gaps = {k: [] for k in names}
    idx = np.arange(size)
    for _ in range(n_instances):
        c = rng.uniform(1.0, 10.0, (size, size))
        v = c[idx, perms]  # (P, n)
        f1 = v.sum(axis=1) / size
        f2 = np.sqrt(((v - f1[:, None]) ** 2).sum(axis=1)) / size
        best = float((f1 + f2).min())
        for k, fn in names.items():
            gaps[k].append(objective(c, fn(c))[2] / best - 1)
    return {k: {"mean_gap": float(np.mean(g)), "max_gap": float(np.max(g))}
            for k, g in gaps.items()}


def main() -> None:  # pragma: no cover - manual report
    print("f1 gap to linear_sum_assignment, 1000 random 20x20, costs U[1, 10]")
    for k, d in f1_gap_study().items():
        print(f"  {k:22s} gap {100 * d['f1_gap']:7.3f} %  worst {d['worst']:.3f}  f2 {d['f2']:.4f}")
    print("f1+f2 gap to brute-force optimum, 200 random 6x6")
    for k, d in brute_force_study().items():
        print(f"  {k:22s} mean {100 * d['mean_gap']:7.3f} %  max {100 * d['max_gap']:7.3f} %")


if __name__ == "__main__":  # pragma: no cover
    main()
