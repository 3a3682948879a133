"""Progress of trials that run in parallel (the replay's workers report simulated seconds).

A trial's line appears when the trial reports its first progress, so its clock starts when the
trial does. On a terminal each trial gets a tqdm bar; on anything else (a log file, a pipe) a
plain line is printed when a trial starts, at each quarter of its length and when it ends.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

BAR_FORMAT = "{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}]"


class TrialProgress:
    """Progress of the trials ``totals`` (trial index → length [sim s]), written to ``stream``
    (default: stderr). Call :meth:`update` as a trial advances and :meth:`close` at the end."""

    def __init__(self, totals: dict[int, float], stream: TextIO | None = None,
                 steps: int = 4):
        self.totals = {i: round(float(d), 2) for i, d in totals.items()}
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.steps = steps
        self._bars: dict = {}
        self._done: dict[int, float] = {}
        self._shown: dict[int, int] = {}
        self._start: dict[int, float] = {}

    def update(self, index: int, dt: float) -> None:
        """Trial ``index`` advanced by ``dt`` simulated seconds."""
        if self.tty:
            self._bar(index).update(dt)
            return
        if index not in self._start:
            self._start[index] = time.perf_counter()
            self._shown[index] = 0
            self._line(index, "started")
        self._done[index] = self._done.get(index, 0.0) + dt
        total = self.totals[index]
        step = self.steps if total <= 0 else min(self.steps, int(
            self._done[index] / total * self.steps + 1e-9))
        if step > self._shown[index]:
            self._shown[index] = step
            self._line(index, "done" if step == self.steps else f"{step}/{self.steps}")

    def close(self) -> None:
        """Close the bars (a no-op for plain lines)."""
        for bar in self._bars.values():
            bar.close()
        self._bars.clear()

    def _bar(self, index: int):
        bar = self._bars.get(index)
        if bar is None:
            from tqdm import tqdm

            bar = tqdm(total=self.totals[index], desc=f"trial {index}", unit="sim s",
                       position=len(self._bars), leave=True, file=self.stream,
                       bar_format=BAR_FORMAT)
            self._bars[index] = bar
        return bar

    def _line(self, index: int, what: str) -> None:
        wall = time.perf_counter() - self._start[index]
        print(f"trial {index}: {what} ({self._done.get(index, 0.0):.1f}/"
              f"{self.totals[index]:.1f} sim s, {wall:.0f} s)", file=self.stream, flush=True)
