"""Control allocation: the allocation matrix from rotor geometry, and mixing with saturation.

The allocation matrix ``A`` (4, N) maps squared rotor speeds ``u = omega**2`` (rad²/s²) to the
body wrench ``w = [T, tau_x, tau_y, tau_z]`` (N, N·m, body FLU) for rotors at positions
``p_i = (x_i, y_i, z_i)`` whose thrust ``kf u_i`` points along body +z:

    T     = sum kf u_i
    tau_x = sum  y_i kf u_i          (r × F with F = (0, 0, kf u_i))
    tau_y = sum -x_i kf u_i
    tau_z = sum -spin_i km u_i       (reaction torque; spin +1 = CCW from above)

Mixing solves ``A u = w`` within ``0 <= u <= u_max`` with priorities: collective thrust and
roll/pitch torque first, yaw last.

1. Unconstrained minimum-norm solution ``u = A⁺ w``; if it is within bounds, done (the usual case).
2. Otherwise solve the thrust/roll/pitch part ``w0 = [T, tau_x, tau_y, 0]`` by the redistributed
   pseudo-inverse: rotors that leave their bounds are clipped and fixed, and the remaining rotors
   re-solve the residual wrench, until every free rotor is within bounds (at most N rounds). The
   least-squares fallback weighs torques divided by the mean arm length, so thrust (N) and
   roll/pitch (N·m / m) count alike.
3. Then add as much of the missing yaw torque ``dtau = tau_z - (A u0)_z`` as fits, using only
   the rotors that are strictly inside their bounds: ``u = u0 + k d`` with
   ``d = A_free⁺ [0, 0, 0, dtau]`` (a yaw-only direction: it changes neither thrust nor roll/pitch
   torque; skipped when the free rotors cannot make one) and the largest ``k`` in [0, 1] that keeps
   every rotor within bounds.
"""

from __future__ import annotations

import numpy as np

from testbed.errors import ConfigError


def allocation_matrix(positions: np.ndarray, spin: np.ndarray, kf: float, km: float) -> np.ndarray:
    """(4, N) matrix from ``u = omega**2`` (N,) to body ``[T, tau_x, tau_y, tau_z]``.

    ``positions`` (N, 3) m in body FLU relative to the centre of mass, ``spin`` (N,) ±1,
    ``kf`` N/(rad/s)², ``km`` N·m/(rad/s)².
    """
    p = np.asarray(positions, dtype=float)
    s = np.asarray(spin, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or s.shape != (p.shape[0],):
        raise ConfigError(f"allocation: positions must be (N, 3) and spin (N,), got {p.shape}, "
                          f"{s.shape}")
    return np.vstack([np.full(len(s), kf), kf * p[:, 1], -kf * p[:, 0], -km * s])


class Mixer:
    """Maps a requested body wrench (4,) to squared rotor speeds (N,) within per-rotor bounds."""

    def __init__(self, allocation: np.ndarray):
        self.A = np.asarray(allocation, dtype=float)
        if self.A.ndim != 2 or self.A.shape[0] != 4 or self.A.shape[1] < 4:
            raise ConfigError(f"mixer: allocation must be (4, N >= 4), got {self.A.shape}")
        if np.linalg.matrix_rank(self.A) < 4:
            raise ConfigError("mixer: allocation matrix has rank < 4 (rotor layout cannot produce "
                              "every wrench; check positions and spin directions)")
        self.n = self.A.shape[1]
        self.A_pinv = np.linalg.pinv(self.A)  # (N, 4)
        arm = float(np.mean(np.hypot(self.A[1], self.A[2]) / self.A[0]))
        self._row_w = np.array([1.0, 1.0 / arm, 1.0 / arm])  # weights of T, tau_x, tau_y rows
        self._bits = 1 << np.arange(self.n)
        self._pinv_cache: dict[int, np.ndarray] = {}
        self._yaw_cache: dict[int, np.ndarray | None] = {}

    def _yaw_dir(self, free: np.ndarray) -> np.ndarray | None:
        """(n_free,) u per N·m of pure yaw torque using only the ``free`` rotors, or None."""
        key = int(np.dot(free, self._bits))
        if key not in self._yaw_cache:
            d = None
            if free.sum() >= 4:
                sub = self.A[:, free]
                cand = np.linalg.pinv(sub)[:, 3]
                got = sub @ cand
                if np.allclose(got, [0.0, 0.0, 0.0, 1.0], atol=1e-6):
                    d = cand
            self._yaw_cache[key] = d
        return self._yaw_cache[key]

    def _sub_pinv(self, free: np.ndarray) -> np.ndarray:
        key = int(np.dot(free, self._bits))
        m = self._pinv_cache.get(key)
        if m is None:
            m = np.linalg.pinv(self._row_w[:, None] * self.A[:3, free]) * self._row_w[None, :]
            self._pinv_cache[key] = m
        return m

    def _thrust_roll_pitch(self, w3: np.ndarray, u_max: np.ndarray) -> np.ndarray:
        """Redistributed pseudo-inverse of ``A[:3] u = w3`` within ``[0, u_max]``."""
        u = np.zeros(self.n)
        free = np.ones(self.n, dtype=bool)
        for _ in range(self.n):
            residual = w3 - self.A[:3, ~free] @ u[~free]
            u[free] = self._sub_pinv(free) @ residual
            low, high = u < 0.0, u > u_max
            bad = (low | high) & free
            if not bad.any():
                break
            u[low] = 0.0
            u[high] = u_max[high]
            free &= ~bad
            if free.sum() == 0:
                break
        return np.clip(u, 0.0, u_max)

    def mix(self, wrench: np.ndarray, u_max: np.ndarray) -> np.ndarray:
        """Squared rotor speeds (N,) for ``wrench`` = [T, tau_x, tau_y, tau_z] (4,).

        ``u_max`` (N,) rad²/s² is each rotor's maximum squared speed.
        """
        u = self.A_pinv @ wrench
        if u.min() >= 0.0 and (u <= u_max).all():
            return u
        u0 = self._thrust_roll_pitch(np.asarray(wrench[:3], dtype=float), u_max)
        tol = 1e-9 * u_max
        free = (u0 > tol) & (u0 < u_max - tol)
        unit = self._yaw_dir(free)
        if unit is None:
            return u0
        d = np.zeros(self.n)
        d[free] = unit * (wrench[3] - self.A[3] @ u0)
        # largest k in [0, 1] with 0 <= u0 + k d <= u_max, rotor by rotor
        with np.errstate(divide="ignore", invalid="ignore"):
            up = np.where(d > 0, (u_max - u0) / d, np.inf)
            dn = np.where(d < 0, -u0 / d, np.inf)
        k = float(min(1.0, up.min(), dn.min()))
        return np.clip(u0 + max(k, 0.0) * d, 0.0, u_max)
