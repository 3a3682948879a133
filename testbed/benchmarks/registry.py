"""Benchmark registry behind ``dpi-testbed bench``.

Benchmarks are not tests. Each module in :mod:`testbed.benchmarks` registers functions with
:func:`register`; a function takes a :class:`BenchContext` and returns a list of :class:`BenchRow`.
Timings are medians over repeats; where a baseline exists it is timed in the same process and the
row carries the ratio, so numbers compare across machines.
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
import statistics
import time
from collections.abc import Callable
from typing import Any


@dataclasses.dataclass
class BenchRow:
    """One line of the benchmark table. ``value`` is in ``unit``; ``extra`` holds context."""

    group: str
    name: str
    value: float
    unit: str
    baseline: float | None = None  # same quantity for the baseline, same process
    ratio: float | None = None  # value / baseline (or as the row's note says)
    note: str = ""
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class BenchContext:
    """Options shared by every benchmark: ``quick`` shrinks repeats for a smoke run."""

    quick: bool = False
    seed: int = 0

    def repeats(self, full: int) -> int:
        return max(3, full // 10) if self.quick else full


BenchFn = Callable[[BenchContext], list[BenchRow]]
_REGISTRY: dict[str, BenchFn] = {}


def register(group: str) -> Callable[[BenchFn], BenchFn]:
    """Decorator: register ``fn`` under ``group`` (the name ``--only`` selects by)."""

    def deco(fn: BenchFn) -> BenchFn:
        _REGISTRY[f"{group}.{fn.__name__}"] = fn
        return fn

    return deco


def discover() -> dict[str, BenchFn]:
    """Import every module of :mod:`testbed.benchmarks` and return the registry."""
    import testbed.benchmarks as pkg

    for info in pkgutil.iter_modules(pkg.__path__):
        importlib.import_module(f"{pkg.__name__}.{info.name}")
    return dict(sorted(_REGISTRY.items()))


def median_time(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in seconds over ``repeats`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)
