"""The DCF MACs' backoff state as one integer table, and the carrier-sense pass over it compiled.

Every node's :class:`~testbed.swarm.mac.DcfMac` keeps the state its countdown needs in its row
of one ``(n, NCOL)`` int64 table (columns below; ``NONE`` where the MAC's attribute would be
None). A carrier-sense check is then one compiled pass (:func:`sense_and_react`) that finds the
nodes whose medium turned busy or idle and runs, for the watched ones, what
:meth:`DcfMac.on_busy` / :meth:`DcfMac.on_idle` do (freeze or resume the countdown), node by
node in node order, instead of one Python call per node. What the pass cannot do itself, it
hands back: the backoff expiries to push on the event heap and the counters to redraw (each
MAC's own generator).
"""

from __future__ import annotations

import numba
import numpy as np

# columns of the MAC table
STATE, BO, IMMEDIATE, COUNT_START, EXPIRY, TOKEN, ACK_END, LIVE_T, LIVE_SEQ, HEAP_T, HEAP_SEQ = \
    range(11)
NCOL = 11
NONE = -1  # COUNT_START, EXPIRY, LIVE_SEQ, HEAP_SEQ: no value (times and seqs are >= 0)
IDLE, CONTEND, TX, WAIT_ACK = range(4)  # MAC states; a contending MAC watches the medium


@numba.njit(cache=True)
def sense_and_react(now, tx_active, lock, rx_total_mw, cs_mw, nav_until, busy,  # pragma: no cover
                    idle_since, watch, rx_error, mac, seq0, run_end, slot, difs, eifs):
    """New carrier-sense state of every node in place (as
    :func:`~testbed.swarm.phy_kernels.carrier_sense`), and for each watched node whose state
    changed, in node order, its MAC's reaction on its row of ``mac``: a busy medium freezes a
    running countdown (whole idle slots subtracted), an idle one resumes it, taking the
    event seqs ``seq0, seq0 + 1, …``. A live expiry dropped unpushed counts as an unrun event
    of the clock's run ending at ``run_end`` (−1: none running) when it lies before that end.

    Returns one int64 array: the numbers of heap pushes ``kp``, redrawn counters ``kd``,
    dropped expiries at or after the run's end ``kx``, seqs taken, dropped expiries before
    the end; then ``kp`` triples (node, t, seq) to push, the ``kd`` nodes whose counter is
    redrawn (each MAC's own generator) and the ``kx`` times."""
    n = busy.shape[0]
    pushes = np.empty(3 * n, np.int64)
    draws = np.empty(n, np.int64)
    later = np.empty(n, np.int64)
    kp = 0
    kd = 0
    kx = 0
    before_end = 0
    seq = seq0
    for i in range(n):
        b = tx_active[i] or lock[i] >= 0 or rx_total_mw[i] >= cs_mw or nav_until[i] > now
        if b == busy[i]:
            continue
        busy[i] = b
        if not b:
            idle_since[i] = now
        if not watch[i] or mac[i, STATE] != CONTEND:
            continue
        if b:  # DcfMac.on_busy
            e = mac[i, EXPIRY]
            if e == NONE or now >= e:
                continue
            s = mac[i, COUNT_START]
            if now > s:
                mac[i, BO] -= (now - s) // slot
        # DcfMac._bump: stale callbacks, the live expiry dropped (counted if never pushed)
        mac[i, TOKEN] += 1
        if mac[i, LIVE_SEQ] != NONE:
            if mac[i, LIVE_SEQ] != mac[i, HEAP_SEQ]:
                t = mac[i, LIVE_T]
                if run_end >= 0 and t < run_end:
                    before_end += 1
                else:
                    later[kx] = t
                    kx += 1
            mac[i, LIVE_SEQ] = NONE
        if b:
            mac[i, COUNT_START] = NONE
            mac[i, EXPIRY] = NONE
            if mac[i, IMMEDIATE]:
                draws[kd] = i
                kd += 1
            continue
        # DcfMac._schedule_expiry (its _bump done above) with DcfMac._count_start
        s = idle_since[i] + (eifs if rx_error[i] else difs)
        a = mac[i, ACK_END] + difs
        if a > s:
            s = a
        if s < now:
            s = now
        e = s + mac[i, BO] * slot
        mac[i, COUNT_START] = s
        mac[i, EXPIRY] = e
        mac[i, LIVE_T] = e
        mac[i, LIVE_SEQ] = seq
        hs = mac[i, HEAP_SEQ]
        if hs == NONE or e < mac[i, HEAP_T] or (e == mac[i, HEAP_T] and seq < hs):
            mac[i, HEAP_T] = e
            mac[i, HEAP_SEQ] = seq
            pushes[3 * kp] = i
            pushes[3 * kp + 1] = e
            pushes[3 * kp + 2] = seq
            kp += 1
        seq += 1
    out = np.empty(5 + 3 * kp + kd + kx, np.int64)
    out[0] = kp
    out[1] = kd
    out[2] = kx
    out[3] = seq - seq0
    out[4] = before_end
    out[5:5 + 3 * kp] = pushes[:3 * kp]
    out[5 + 3 * kp:5 + 3 * kp + kd] = draws[:kd]
    out[5 + 3 * kp + kd:] = later[:kx]
    return out
