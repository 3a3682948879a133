"""The swarm network's discrete-event clock: a binary heap of ``(t_ns, seq, fn, args)``.

Events at the same nanosecond run in the order they were scheduled (``seq``), the order a
SimPy environment gives timeouts of one priority, so a run is the same event for event as it
was on SimPy; one event costs a heap push and pop and one call instead of a SimPy
``Timeout``, its callback list and a bound partial (the 802.11 MACs schedule ~10⁵ per
simulated second at 140 nodes, most of them backoff expiries that find their token stale).
"""

from __future__ import annotations

from collections.abc import Callable
from heapq import heappop, heappush
from typing import Any


class EventQueue:
    """Integer-ns clock and event heap. ``events``: how many events have run."""

    __slots__ = ("_heap", "_seq", "events", "now")

    def __init__(self) -> None:
        self._heap: list[tuple[int, int, Callable, tuple]] = []
        self._seq = 0
        self.now = 0  # ns
        self.events = 0

    def push(self, t_ns: int, fn: Callable, args: tuple[Any, ...]) -> None:
        """Run ``fn(t_ns, *args)`` at ``t_ns`` (≥ now; the caller checks)."""
        self._seq += 1
        heappush(self._heap, (t_ns, self._seq, fn, args))

    def run(self, until_ns: int) -> None:
        """Run every event before ``until_ns`` (one at exactly ``until_ns`` waits, as under
        SimPy's ``run(until)``), then set the clock to ``until_ns``."""
        heap = self._heap
        n = 0
        try:
            while heap and heap[0][0] < until_ns:
                t, _, fn, args = heappop(heap)
                self.now = t
                n += 1
                fn(t, *args)
        finally:
            self.events += n
        self.now = until_ns
