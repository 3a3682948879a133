r"""BIM, the bio-inspired matching of paper §III-B: initial choice, competition, exchange.

The bats (bidders) are the P-IDs of the smaller domain, the prey (objects) those of the larger;
the paper's virtual P-IDs, added to the deficient domain with infinite cost, are the bidders that
would take the left-over objects: they never win a contested object, so they are left out of the
competition and their objects are reported unmatched (same result, no infinite arithmetic).

1. **Initial choice** (paper eq. 2): every bat takes the prey of lowest current cost
   ``c(i, j) + p_j`` (the prices ``p_j`` start at 0).
2. **Competition** (eq. 3), run one unassigned bat at a time as in Bertsekas's auction. When bat
   ``i`` goes for prey ``j`` the price of ``j`` (seen by every bat) rises by an increment:

   - ``increment="auction"`` (Bertsekas 1988): ``α·[(w_i − v_i) + ε]`` with ``v_i, w_i`` the best
     and second-best values of bat ``i``; ``i`` takes ``j`` and the holder, if any, is freed.
     With α = 1 every bat ends within ε of its best choice, so f1 is within N·ε of the optimum.
   - ``increment="paper"``: the paper's bracket with its sign corrected,
     ``α·[(second-min − min) + ε] ≥ α·ε``, min and second-min over the competing bats ``Φ`` = the
     bidder and the holder of ``j``; the one with the lower cost keeps/takes ``j``.

   The paper increment uses the competitors' spread, not the bidder's own alternatives, so when
   two bats value an object alike its price creeps up by ≈ αε per bid: the number of bids grows
   with (cost range)/(αε), so it is slow on costs that span several decades.

   Both terminate: every bid raises a price by ≥ αε, an object never bid on keeps price 0, and a
   bat only bids on ``j`` while ``c(i, j) + p_j`` ≤ its cost to an unheld object, so prices stay
   below the cost range and the number of bids is finite.
3. **Exchange** (the paper's text after eq. 3, eq. 4): for matched pairs (i, j), (p, q) swap to
   (i, q), (p, j) if ``c(i, j) ≥ max(c(i, q), c(p, j))``; among the candidates Ψ of (i, j) take
   the one with the smallest ``max(c(i, q), c(p, j))``. Pairs are visited from the costliest; we
   add a tie rule (the swapped pair of costs must be lexicographically smaller, sorted
   descending, than the old pair) so that equal costs cannot make it cycle — with it every swap
   lowers the sorted cost vector, so it terminates. It never raises the worst cost of the pair.

``gate``: a pair above it (or ``inf``) is left unmatched; such entries cost ``gate`` inside the
auction, so leaving a P-ID unmatched is never worse than forcing a pair beyond the gate.
The default increment is ``"auction"``: its f1 stays close to ``linear_sum_assignment``'s
while the paper increment's does not (``python -m testbed.experiments.bim_study`` compares
them). The exchange step trades a little f1 for a lower worst cost and spread (f2), as the paper
intends. Compiled with numba (``cache=True``).
"""

from __future__ import annotations

import numba
import numpy as np

from ._checks import check_positive
from .assignment import Matching, check_cost, finish, substitute
from .errors import InputError

INCREMENTS = ("auction", "paper")


@numba.njit(cache=True)
def _compete(C, alpha, eps, paper, max_bids):  # pragma: no cover - compiled
    nb, no = C.shape
    price = np.zeros(no)
    owner = np.full(no, -1, np.int64)
    assigned = np.full(nb, -1, np.int64)
    stack = np.arange(nb - 1, -1, -1).astype(np.int64)
    top = nb
    bids = 0
    while top > 0:
        i = stack[top - 1]
        top -= 1
        best = np.inf
        second = np.inf
        jbest = -1
        for j in range(no):
            v = C[i, j] + price[j]
            if v < best:
                second = best
                best = v
                jbest = j
            elif v < second:
                second = v
        bids += 1
        if bids > max_bids:
            return assigned, -1
        holder = owner[jbest]
        if not paper:
            spread = 0.0 if second == np.inf else second - best
            price[jbest] += alpha * (spread + eps)
            winner = i
        else:
            if holder < 0:
                price[jbest] += alpha * eps
                winner = i
            else:
                ci, ch = C[i, jbest], C[holder, jbest]
                price[jbest] += alpha * (abs(ci - ch) + eps)
                winner = i if ci < ch else holder
        if winner == i:
            if holder >= 0:
                assigned[holder] = -1
                stack[top] = holder
                top += 1
            owner[jbest] = i
            assigned[i] = jbest
        else:
            stack[top] = i
            top += 1
    return assigned, bids


@numba.njit(cache=True)
def _exchange(C, rows, cols, max_swaps):  # pragma: no cover - compiled
    m = rows.shape[0]
    swaps = 0
    while swaps < max_swaps:
        costs = np.empty(m)
        for a in range(m):
            costs[a] = C[rows[a], cols[a]]
        order = np.argsort(-costs)
        done = True
        for a in order:
            i, j = rows[a], cols[a]
            cij = C[i, j]
            best = np.inf
            bidx = -1
            for b in range(m):
                if b == a:
                    continue
                p, q = rows[b], cols[b]
                x, y = C[i, q], C[p, j]
                hi = max(x, y)
                if cij < hi:
                    continue
                lo = min(x, y)
                cpq = C[p, q]
                old_hi, old_lo = max(cij, cpq), min(cij, cpq)
                if hi < old_hi or (hi == old_hi and lo < old_lo):
                    if hi < best:
                        best = hi
                        bidx = b
            if bidx >= 0:
                cols[a], cols[bidx] = cols[bidx], cols[a]
                swaps += 1
                done = False
                break
        if done:
            return swaps
    return swaps


def bim_match(
    cost,
    alpha: float = 1.0,
    epsilon: float = 0.02,
    gate: float | None = None,
    increment: str = "auction",
    exchange: bool = True,
) -> Matching:
    """Match VD P-IDs (rows) to AD P-IDs (columns) by BIM.

    ``cost``: (K_v, K_a) dimensionless costs ``1/s`` (≥ 0, ``np.inf`` = impossible).
    ``alpha`` (> 0) is the competing rate and ``epsilon`` (> 0, in cost units) the paper's ε
    (defaults α = 1, ε = 0.02 as in the paper's simulations). ``gate``: pairs above it stay
    unmatched. ``increment``: ``"auction"`` (default) or ``"paper"`` (module docstring).
    ``exchange``: run the exchange step. Returns a :class:`~pipeline.assignment.Matching`.
    """
    c, g = check_cost(cost, gate)
    alpha = check_positive("alpha", alpha)
    epsilon = check_positive("epsilon", epsilon)
    if increment not in INCREMENTS:
        raise InputError(f"increment: expected one of {INCREMENTS}, got {increment!r}")
    if 0 in c.shape:
        return finish(c, g, [], [])
    sub = substitute(c, g)
    transposed = c.shape[0] > c.shape[1]
    C = np.ascontiguousarray(sub.T if transposed else sub)
    span = float(C.max() - C.min())
    max_bids = int(C.shape[0] * (span / (alpha * epsilon) + 2) * (C.shape[0] + 1)) + 1000
    assigned, bids = _compete(C, alpha, epsilon, increment == "paper", max_bids)
    if bids < 0:  # pragma: no cover - excluded by the termination argument
        raise RuntimeError("BIM competition exceeded its bid bound")
    bidders = np.arange(C.shape[0])
    rows, cols = (assigned, bidders) if transposed else (bidders, assigned)
    m = finish(c, g, rows, cols)
    if exchange and len(m) > 1:
        rows, cols = m.rows.astype(np.int64), m.cols.astype(np.int64).copy()
        _exchange(np.ascontiguousarray(c), rows, cols, 100 * len(rows) ** 2 + 100)
        m = finish(c, g, rows, cols)
    return m
