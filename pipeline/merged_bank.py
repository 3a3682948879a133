"""Several :class:`~pipeline.imm.IMMBank` objects run as one: their rows side by side in a
temporary bank, one batched call instead of one per bank, the results written back.

Every IMM operation is row by row (a row's mixing, prediction and update read only that row),
so a row comes out of the merged call bit for bit as out of its own bank's call; what batching
saves is the fixed cost of the few dozen numpy calls an operation makes, which at ten tracks
per bank is most of its time. Per-bank bookkeeping (the ``late`` and ``rejected`` counts of
out-of-sequence measurements) is attributed back to the bank each row came from.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .imm import IMMBank
from .kalman import KalmanBank

_INNER_ROWS = ("x", "P", "t", "bias_var", "q_scale", "colour_var", "colour_tau")


def mergeable(banks: Sequence[object]) -> bool:
    """Whether ``banks`` can run merged: IMM banks of one mode set, motion model, bias and
    range-error models, tolerances and lag, none with an observer-following mode (whose input
    is each bank's own observer's) or an error analysis."""
    if not banks or not all(type(b) is IMMBank for b in banks):
        return False
    b0 = banks[0]
    i0 = b0.inner
    return not b0.modes.followers.any() and all(
        b.modes == b0.modes and b.inner.model == i0.model and b.inner.bias == i0.bias
        and b.inner.colour == i0.colour and b.inner.analysis is None
        and b.inner.tolerance == i0.tolerance
        and b.inner.strict == i0.strict and b.inner.max_lag == i0.max_lag for b in banks)


class MergedBanks:
    """The rows of ``banks`` (see :func:`mergeable`) as one :class:`IMMBank` (``bank``); bank
    ``k``'s row ``r`` is row ``offset[k] + r``. Call :meth:`scatter` after a mutating call."""

    def __init__(self, banks: Sequence[IMMBank]):
        self.banks = list(banks)
        sizes = np.array([len(b) for b in self.banks], np.intp)
        self.offset = np.concatenate([[0], np.cumsum(sizes)])
        m = self.banks[0].modes.m
        self._inner_offset = self.offset * m
        b0 = self.banks[0]
        bank = IMMBank.__new__(IMMBank)
        bank.__dict__.update(b0.__dict__)
        inner = KalmanBank.__new__(KalmanBank)
        inner.__dict__.update(b0.inner.__dict__)
        for name in _INNER_ROWS:
            setattr(inner, name, np.concatenate([getattr(b.inner, name) for b in self.banks]))
        inner.late = inner.rejected = 0
        self._late = np.zeros(len(self.banks), np.int64)
        self._rejected = np.zeros(len(self.banks), np.int64)
        inner._in_order = self._counted_in_order
        bank.inner = inner
        bank.mu = np.concatenate([b.mu for b in self.banks])
        self.bank = bank
        self._viewed: tuple[np.ndarray, ...] = ()  # the merged arrays the banks view

    @classmethod
    def shared(cls, banks: Sequence[IMMBank]) -> MergedBanks:
        """The merge of ``banks`` with every bank's rows made views of the merged arrays at
        once (:meth:`scatter`): the operations change rows in place, so either side sees the
        other's changes, and one merge serves every call until a bank adds or removes rows
        (which gives it arrays of its own again)."""
        merged = cls(banks)
        merged.scatter()
        return merged

    def _counted_in_order(self, idx, t, lag: float = 0.0):
        """The inner bank's order check, its late and rejected rows booked per source bank."""
        inner = self.bank.inner
        ok, late = KalmanBank._in_order(inner, idx, t, lag)
        owner = np.searchsorted(self._inner_offset, idx, side="right") - 1
        k = len(self.banks)
        self._late += np.bincount(owner[late], minlength=k)
        self._rejected += np.bincount(owner[~ok], minlength=k)
        return ok, late

    def rows(self, per_bank: Sequence[np.ndarray]) -> np.ndarray:
        """Bank-local row indices (one array per bank) as merged rows."""
        return np.concatenate([np.asarray(r, np.intp) + o
                               for r, o in zip(per_bank, self.offset[:-1], strict=True)])

    def rows_of(self, ks: Sequence[int], per_bank: Sequence[np.ndarray]) -> np.ndarray:
        """Rows of the banks ``ks`` (positions in ``banks``; bank-local indices, one array
        each) as merged rows, in that order."""
        off = self.offset
        return np.concatenate([np.asarray(r, np.intp) + off[k]
                               for k, r in zip(ks, per_bank, strict=True)])

    def split(self, a: np.ndarray, per_bank_sizes: Sequence[int]) -> list[np.ndarray]:
        """``a`` (rows in the order :meth:`rows` gave) cut back into one piece per bank."""
        return np.split(a, np.cumsum(per_bank_sizes)[:-1])

    def scatter(self) -> None:
        """Write the merged rows (states, times, per-row model figures) and mode
        probabilities back to their banks (views into the merged arrays) and add each bank's
        late and rejected counts."""
        inner, m = self.bank.inner, self.bank.modes.m
        for k, b in enumerate(self.banks):
            a, e = self.offset[k] * m, self.offset[k + 1] * m
            for name in _INNER_ROWS:
                setattr(b.inner, name, getattr(inner, name)[a:e])
            b.mu = self.bank.mu[self.offset[k]:self.offset[k + 1]]
        self._book_counts()
        self._viewed = self._arrays()

    def settle(self) -> None:
        """After a mutating call on a merge whose banks view its rows (:meth:`shared`, or
        after :meth:`scatter`): each bank's late and rejected counts added; the views are
        re-made (:meth:`scatter`) only if the call replaced a merged array instead of
        changing its rows in place."""
        if any(a is not b for a, b in zip(self._arrays(), self._viewed, strict=True)):
            self.scatter()
        else:
            self._book_counts()

    def _book_counts(self) -> None:
        """Add the late and rejected rows counted since the last booking to their banks."""
        for k in np.flatnonzero(self._late | self._rejected).tolist():
            self.banks[k].inner.late += int(self._late[k])
            self.banks[k].inner.rejected += int(self._rejected[k])
        self._late[:] = 0
        self._rejected[:] = 0

    def _arrays(self) -> tuple[np.ndarray, ...]:
        inner = self.bank.inner
        return (*(getattr(inner, name) for name in _INNER_ROWS), self.bank.mu)
