r"""What a selecting EC method knew at each decision: the (message, candidate) records behind the
Hr–Dr trade-off curves (:mod:`testbed.swarm.tradeoff`).

A method that addresses receivers one by one by P(intended) ≥ τ (:mod:`testbed.swarm.selection`)
offers, at each message, every node it could address with that node's P and whether it was sent
the message. At the end of the run :meth:`CandidateLog.records` joins them with the truth: one
record per (message, node) that was a candidate or an intended receiver, with

- ``p``: the node's P(intended) (the largest when several tracks hold it; NaN: not a candidate,
  e.g. an intended receiver the sender did not know of — a miss at every threshold);
- ``intended``: the ground truth at generation; ``sent``: addressed at the run's threshold;
- ``received``: the message reached it (a sent one whose packet was lost is False).

Unintended candidates with P below ``floor`` that were not sent are left out (they matter only
for τ < floor): every sent record is kept, so the run's own threshold is always reproduced.
"""

from __future__ import annotations

import numpy as np

RECORD_FLOOR = 1e-3
"""Unintended, unsent candidates with P below this are not recorded (curves exact for τ ≥ it)."""

COLUMNS = ("message", "node", "p", "intended", "sent", "received")


class CandidateLog:
    """The candidates a method offered per message (module docstring)."""

    def __init__(self):
        self._offers: dict[int, dict[int, list]] = {}

    def offer(self, k: int, nodes, probs, sent) -> None:
        """Message ``k``: candidate ``nodes`` (m,) with P ``probs`` (m,), ``sent`` (m,) bool."""
        got = self._offers.setdefault(int(k), {})
        for j, p, s in zip(np.asarray(nodes).tolist(), np.asarray(probs, float).tolist(),
                           np.asarray(sent, bool).tolist(), strict=True):
            have = got.get(j)
            got[j] = [p, s] if have is None else [max(have[0], p), have[1] or s]

    def records(self, intended: list[np.ndarray], received: list[dict],
                floor: float = RECORD_FLOOR) -> dict[str, list]:
        """Columns :data:`COLUMNS` over every message (module docstring)."""
        out = {c: [] for c in COLUMNS}
        for k, (want, got) in enumerate(zip(intended, received, strict=True)):
            offers = self._offers.get(k, {})
            want = set(np.asarray(want).tolist())
            for j in sorted(set(offers) | want):
                p, s = offers.get(j, (float("nan"), False))
                if j not in want and not s and not p >= floor:
                    continue
                for c, v in zip(COLUMNS, (k, j, p, j in want, s, j in got), strict=True):
                    out[c].append(v)
        return out
