"""Per-link shadowing that is reciprocal and coherent as the nodes move (optional PHY model).

The default PHY draws shadowing independently for every packet and receiver (the paper's RSSI
model). This alternative keeps one shadowing value X_ij = X_ji (dB) per unordered link and
evolves it with the distance the two ends moved since the link was last used, after Gudmundson's
exponential autocorrelation (M. Gudmundson, "Correlation model for shadow fading in mobile radio
systems", Electronics Letters 27(23), 1991):

    X ← ρ X + √(1 − ρ²) σ Z,      ρ = exp(−Δ / d_c),      Z ~ N(0, 1)

with Δ = |Δp_i| + |Δp_j| the displacements of both ends (m) and d_c the decorrelation distance.
The marginal of every X stays N(0, σ²); static nodes keep their value forever. Stored state:
``X`` (n, n) and the position of each end at the link's last update, ``(n, n, 3)``.
"""

from __future__ import annotations

import numpy as np

from testbed.swarm.errors import NetworkError


class CorrelatedShadowing:
    """Reciprocal, movement-correlated shadowing of ``n`` nodes (σ in dB, d_c in m)."""

    def __init__(self, n: int, sigma_db: float, decorrelation_m: float,
                 rng: np.random.Generator):
        if not decorrelation_m > 0:
            raise NetworkError(f"phy.decorrelation_m must be > 0 m, got {decorrelation_m}")
        self.n = n
        self.sigma = float(sigma_db)
        self.d_c = float(decorrelation_m)
        self._rng = rng
        self.x: np.ndarray | None = None
        self._end_pos: np.ndarray | None = None  # [i, j]: position of i at link (i, j)'s update

    def row(self, s: int, pos: np.ndarray) -> np.ndarray:
        """Shadowing (dB, shape (n,)) of the links from node ``s`` at positions ``pos`` (n, 3)."""
        if self.x is None:
            z = np.triu(self._rng.standard_normal((self.n, self.n)), 1)
            self.x = self.sigma * (z + z.T)
            self._end_pos = np.repeat(pos[:, None, :], self.n, axis=1)
            return self.x[s].copy()
        moved = (np.linalg.norm(pos[s] - self._end_pos[s], axis=1)
                 + np.linalg.norm(pos - self._end_pos[:, s], axis=1))
        rho = np.exp(-moved / self.d_c)
        x = rho * self.x[s] + np.sqrt(1.0 - rho**2) * self.sigma * self._rng.standard_normal(
            self.n)
        x[s] = 0.0
        self.x[s] = x
        self.x[:, s] = x
        self._end_pos[s] = pos[s]
        self._end_pos[:, s] = pos
        return x.copy()
