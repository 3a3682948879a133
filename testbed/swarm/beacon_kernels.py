"""Compiled neighbour-table query of the swarm's beacon service
(:class:`~testbed.swarm.beacons.BeaconService`).

:func:`max_relative_speed_sq` is, node by node, what ``np.max(np.einsum("ij,ij->i", rel,
rel))`` over the fresh rows ``rel`` of a neighbour table gives, bit for bit: numpy's einsum
sums a row of three products as ``(p0 + p2) + p1`` (its two-lane inner loop), and the kernel
adds them in that order (no fused multiply-add: numba leaves products and sums apart unless
fastmath is asked for). It replaces half a dozen numpy calls per beacon.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def max_relative_speed_sq(heard_t, heard_velocity, t_min, own_velocity):  # pragma: no cover
    """Over the neighbours ``j`` heard at or after ``t_min`` (``heard_t`` (n,)), the largest
    squared speed of ``heard_velocity[j]`` (n, 3) relative to ``own_velocity`` (3,). Returns
    (whether any was heard, that square; NaN if a square is NaN)."""
    found = False
    best = 0.0
    for j in range(heard_t.shape[0]):
        if heard_t[j] >= t_min:
            r0 = heard_velocity[j, 0] - own_velocity[0]
            r1 = heard_velocity[j, 1] - own_velocity[1]
            r2 = heard_velocity[j, 2] - own_velocity[2]
            s = (r0 * r0 + r2 * r2) + r1 * r1
            if s != s:
                return True, np.nan
            if not found or s > best:
                best = s
                found = True
    return found, best
