"""A study run with Python's cyclic garbage collector passing less often.

A method's run allocates container objects at a high rate (event argument tuples, packets,
beacon records, a P-ID per receiver and beacon) and keeps many of them alive for the rest of
the run. Under CPython's default thresholds a young-generation pass runs every 700 net
allocations, every tenth of them a middle pass and every tenth of those a full pass over every
tracked object of the process (once the long-lived objects have grown by a quarter), so the
collector's time grows with what the run keeps. :func:`rare_collections` raises the young
threshold for the run's duration (the older ones as they were), which makes every kind of pass
rarer; the cyclic garbage held at any time grows by at most that many objects. No result can
change: the simulation reads no finaliser, weak reference or object id whose timing or value
depends on when the collector runs.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator

from testbed.errors import ConfigError

YOUNG_THRESHOLD = 20_000  # net container allocations between young-generation passes


@contextlib.contextmanager
def rare_collections(young: int = YOUNG_THRESHOLD) -> Iterator[None]:
    """Run the body with the collector's young threshold at ``young`` (an integer ≥ 1); the
    thresholds before are put back on exit, also on an error."""
    if isinstance(young, bool) or not isinstance(young, int) or young < 1:
        raise ConfigError(f"rare_collections: young must be an integer >= 1, got {young!r}")
    before = gc.get_threshold()
    gc.set_threshold(young, *before[1:])
    try:
        yield
    finally:
        gc.set_threshold(*before)
