"""testbed.io.progress: a trial's progress line starts with the trial; plain, bounded output
off a terminal."""

from __future__ import annotations

import io

from testbed.io.progress import TrialProgress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_plain_output_starts_with_each_trial_and_stays_short():
    stream = io.StringIO()
    progress = TrialProgress({0: 10.0, 1: 10.0, 2: 10.0}, stream=stream)
    assert stream.getvalue() == ""  # nothing before a trial starts
    for _ in range(100):
        progress.update(1, 0.1)
    progress.close()
    lines = stream.getvalue().splitlines()
    assert all(line.startswith("trial 1: ") for line in lines)
    assert [line.split(": ")[1].split(" (")[0] for line in lines] == [
        "started", "1/4", "2/4", "3/4", "done"]
    assert "\r" not in stream.getvalue() and "\x1b" not in stream.getvalue()


def test_terminal_bars_are_created_when_their_trial_starts():
    stream = _Terminal()
    progress = TrialProgress({0: 5.0, 1: 5.0, 2: 5.0}, stream=stream)
    assert progress._bars == {}
    progress.update(2, 1.0)
    progress.update(0, 1.0)
    progress.update(2, 1.0)
    assert list(progress._bars) == [2, 0]
    assert progress._bars[2].n == 2.0
    progress.close()
    assert "trial 2" in stream.getvalue() and "trial 1" not in stream.getvalue()
