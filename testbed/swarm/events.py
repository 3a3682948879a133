"""The swarm network's discrete-event clock: a binary heap of ``(t_ns, seq, fn, args)``.

Events at the same nanosecond run in the order they were scheduled (``seq``), the order a
SimPy environment gives timeouts of one priority, so a run is the same event for event as it
was on SimPy; one event costs a heap push and pop and one call instead of a SimPy
``Timeout``, its callback list and a bound partial (the 802.11 MACs schedule ~10⁵ per
simulated second at 140 nodes, most of them backoff expiries that the next busy period makes
stale: those are deferred, below).

Deferred events: a caller that reschedules one event many times before it is due (a MAC's
backoff expiry, frozen and resumed by every busy period) may take the event's ``seq`` now
(:meth:`EventQueue.take_seq`) and push it later with that ``seq`` (:meth:`push_keyed`), as
long as it is pushed before the clock passes it; one it drops unpushed is still counted as the
no-op event it would have been (:meth:`count_unrun`), so ``events`` and the order of every
event are what pushing each one at once gives.
"""

from __future__ import annotations

from collections.abc import Callable
from heapq import heappop, heappush
from typing import Any


class EventQueue:
    """Integer-ns clock and event heap. ``events``: how many events have run (unpushed
    deferred events counted at their time, module docstring)."""

    __slots__ = ("_heap", "_seq", "_unrun_later", "_until", "_virtual", "events", "now")

    def __init__(self) -> None:
        self._heap: list[tuple[int, int, Callable, tuple]] = []
        self._seq = 0
        self.now = 0  # ns
        self.events = 0
        self._until: int | None = None  # while running: the run's end
        self._virtual = 0  # unpushed events counted in this run
        self._unrun_later: list[int] = []  # times of unpushed events at or after a run's end

    def push(self, t_ns: int, fn: Callable, args: tuple[Any, ...]) -> None:
        """Run ``fn(t_ns, *args)`` at ``t_ns`` (≥ now; the caller checks)."""
        self._seq += 1
        heappush(self._heap, (t_ns, self._seq, fn, args))

    def take_seq(self) -> int:
        """The ``seq`` an event pushed now would get, taken for a deferred event."""
        self._seq += 1
        return self._seq

    @property
    def last_seq(self) -> int:
        """The ``seq`` last taken or pushed with (the next is one more)."""
        return self._seq

    def take_seqs(self, k: int) -> None:
        """Take the next ``k`` seqs at once (for deferred events numbered ``last_seq + 1``
        onwards by their caller, in the order :meth:`take_seq` would have given them)."""
        self._seq += k

    def push_keyed(self, t_ns: int, seq: int, fn: Callable, args: tuple[Any, ...]) -> None:
        """Push a deferred event with the ``seq`` taken for it (``t_ns`` ≥ now, and the
        clock has not run past ``(t_ns, seq)``)."""
        heappush(self._heap, (t_ns, seq, fn, args))

    def count_unrun(self, t_ns: int) -> None:
        """A deferred event at ``t_ns`` dropped unpushed: count it as the no-op event it would
        have been when the clock reaches it."""
        if self._until is not None and t_ns < self._until:
            self._virtual += 1
        else:
            self._unrun_later.append(t_ns)

    @property
    def run_end(self) -> int:
        """The end of the run in progress (ns), −1 outside a run."""
        return -1 if self._until is None else self._until

    def count_unrun_many(self, before_end: int, later: list[int]) -> None:
        """:meth:`count_unrun` of many dropped deferred events: ``before_end`` of them before
        the end of the run in progress, and the times ``later`` of those at or after it (all
        of them when no run is in progress)."""
        self._virtual += before_end
        self._unrun_later.extend(later)

    def run(self, until_ns: int) -> None:
        """Run every event before ``until_ns`` (one at exactly ``until_ns`` waits, as under
        SimPy's ``run(until)``), then set the clock to ``until_ns``."""
        heap = self._heap
        n = 0
        if self._unrun_later:
            due = [t for t in self._unrun_later if t < until_ns]
            self._unrun_later = [t for t in self._unrun_later if t >= until_ns]
            n += len(due)
        self._until, self._virtual = until_ns, 0
        try:
            while heap and heap[0][0] < until_ns:
                t, _, fn, args = heappop(heap)
                self.now = t
                n += 1
                fn(t, *args)
        finally:
            self.events += n + self._virtual
            self._until, self._virtual = None, 0
        self.now = until_ns
