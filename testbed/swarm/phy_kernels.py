"""Compiled per-node loops of the swarm PHY (:class:`~testbed.swarm.phy.Medium`).

Each kernel does, node by node and in place, the arithmetic the medium used to do with a
dozen whole-array numpy operations per frame start, frame end and carrier-sense check (each
numpy call costs about a microsecond at 140 nodes, more than the work). Only additions,
subtractions, products, square roots (correctly rounded in both), maxima and comparisons, in
the same order as the array expressions they replace, so every value is the same bit for bit;
the channel draws and the dB ↔ mW conversions stay in numpy (their transcendental functions
are numpy's).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def distances_from(pos, s):  # pragma: no cover
    """``np.linalg.norm(pos - pos[s], axis=1)``: each node's distance [m] from node ``s``
    (``pos`` (n, 3)), its squares summed in numpy's order, ``(dx² + dy²) + dz²``."""
    n = pos.shape[0]
    d = np.empty(n)
    for i in range(n):
        dx = pos[i, 0] - pos[s, 0]
        dy = pos[i, 1] - pos[s, 1]
        dz = pos[i, 2] - pos[s, 2]
        d[i] = np.sqrt((dx * dx + dy * dy) + dz * dz)
    return d


@numba.njit(cache=True)
def frame_start(s, fid, mw, rssi, rx_total_mw, tx_active, lock, lock_sig_mw,  # pragma: no cover
                lock_max_interf_mw, sens_dbm, lock_thr, noise_mw):
    """A frame ``fid`` of node ``s`` with received powers ``mw``/``rssi`` goes on the air:
    total power, the locked receivers' worst interference and new locks (module docstring of
    :mod:`testbed.swarm.phy`). Returns (receptions aborted, audible nodes not locked)."""
    n = mw.shape[0]
    mw[s] = 0.0
    rssi[s] = -np.inf
    aborted = 0
    if lock[s] >= 0:
        lock[s] = -1
        aborted = 1
    tx_active[s] = True
    not_locked = 0
    for i in range(n):
        total = rx_total_mw[i] + mw[i]
        rx_total_mw[i] = total
        if lock[i] >= 0:
            interf = max(total - lock_sig_mw[i], 0.0)
            if interf > lock_max_interf_mw[i]:
                lock_max_interf_mw[i] = interf
        elif 0.0 > lock_max_interf_mw[i]:
            lock_max_interf_mw[i] = 0.0
        if rssi[i] >= sens_dbm:
            others = max(total - mw[i], 0.0)
            if lock[i] < 0 and not tx_active[i] and mw[i] >= lock_thr * (noise_mw + others):
                lock[i] = fid
                lock_sig_mw[i] = mw[i]
                lock_max_interf_mw[i] = others
            else:
                not_locked += 1
    return aborted, not_locked


@numba.njit(cache=True)
def frame_end(fid, mw, any_left, rx_total_mw, lock, lock_sig_mw,  # pragma: no cover
              lock_max_interf_mw, rx_error, thr, noise_mw):
    """Frame ``fid`` (powers ``mw``) leaves the air: its power off the total (all zeros when
    ``any_left`` is false: no float residue on an empty air), its locked receivers decode it
    iff signal ≥ ``thr`` · (noise + worst interference). Returns (ok, failed) node indices."""
    n = mw.shape[0]
    ok = np.empty(n, np.int64)
    failed = np.empty(n, np.int64)
    k_ok = 0
    k_failed = 0
    for i in range(n):
        if any_left:
            rx_total_mw[i] = max(rx_total_mw[i] - mw[i], 0.0)
        else:
            rx_total_mw[i] = 0.0
        if lock[i] == fid:
            lock[i] = -1
            if lock_sig_mw[i] >= thr * (noise_mw + lock_max_interf_mw[i]):
                ok[k_ok] = i
                k_ok += 1
                rx_error[i] = False
            else:
                failed[k_failed] = i
                k_failed += 1
                rx_error[i] = True
    return ok[:k_ok], failed[:k_failed]


@numba.njit(cache=True)
def carrier_sense(now, tx_active, lock, rx_total_mw, cs_mw, nav_until, busy,  # pragma: no cover
                  idle_since, watch):
    """New carrier-sense state of every node, in place in ``busy``: transmitting, locked, total
    power ≥ ``cs_mw`` or NAV set; a node turning idle gets ``idle_since`` = ``now``. Returns
    the watched nodes whose state changed, in node order."""
    n = busy.shape[0]
    out = np.empty(n, np.int64)
    k = 0
    for i in range(n):
        b = tx_active[i] or lock[i] >= 0 or rx_total_mw[i] >= cs_mw or nav_until[i] > now
        if b != busy[i]:
            busy[i] = b
            if not b:
                idle_since[i] = now
            if watch[i]:
                out[k] = i
                k += 1
    return out[:k]
