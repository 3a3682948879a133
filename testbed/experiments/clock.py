"""Multi-rate epochs on top of the fixed physics step.

Sensors run at their own rates (camera 30 Hz, radar 10 Hz, beacons at an adaptive interval) while
the physics advances at 240 Hz. :class:`EpochClock` steps the world to the next due time and fires
every task due then, in registration order; a task's next time is kept on its own grid
(``phase + k·period``), so rates do not drift. Epoch times are rounded to whole physics steps.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

from testbed.errors import ConfigError
from testbed.sim.world import World

Task = Callable[[float], None]


@dataclasses.dataclass
class _Periodic:
    name: str
    period: float
    fn: Task
    next_k: int
    phase: float

    def due_time(self) -> float:
        return self.phase + self.next_k * self.period


class EpochClock:
    """Fire callbacks ``fn(t)`` at their rates while stepping ``world``."""

    def __init__(self, world: World):
        self.world = world
        self._tasks: list[_Periodic] = []
        self.physics_s = 0.0  # wall seconds spent stepping the physics (for stage timings)

    def every(self, period: float, fn: Task, name: str = "", phase: float = 0.0) -> None:
        """Call ``fn(t)`` every ``period`` s, first at ``world.time + phase``."""
        if not (period > 0 and math.isfinite(period)):
            raise ConfigError(f"clock: period of task {name or fn!r} must be > 0, got {period}")
        self._tasks.append(_Periodic(name or getattr(fn, "__name__", "task"), float(period), fn, 0,
                                     self.world.time + float(phase)))

    def _step_of(self, t: float) -> int:
        return round(t / self.world.dt)

    def _advance(self, n: int) -> None:
        if n > 0:
            t0 = time.perf_counter()
            self.world.step(n)
            self.physics_s += time.perf_counter() - t0

    def run(self, duration: float) -> None:
        """Advance the world by ``duration`` seconds, firing every task due in ``[now, end]``."""
        end_step = self.world.step_count + self._step_of(duration)
        while True:
            if not self._tasks:
                self._advance(end_step - self.world.step_count)
                return
            next_step = min(self._step_of(t.due_time()) for t in self._tasks)
            if next_step > end_step:
                self._advance(end_step - self.world.step_count)
                return
            self._advance(next_step - self.world.step_count)
            now = self.world.time
            for task in self._tasks:
                while self._step_of(task.due_time()) <= self.world.step_count:
                    if self._step_of(task.due_time()) == self.world.step_count:
                        task.fn(now)
                    task.next_k += 1
