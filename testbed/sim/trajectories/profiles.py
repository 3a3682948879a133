"""Smooth scalar ramps on τ ∈ [0, 1] used to blend between rest and motion.

``smootherstep`` is the quintic s(τ) = 10τ³ − 15τ⁴ + 6τ⁵: s(0) = 0, s(1) = 1 and its first and
second derivatives vanish at both ends. Used as a *position* blend it is the minimum-jerk
rest-to-rest move (Flash & Hogan 1985); used as a *velocity* blend it ramps velocity with
continuous acceleration and jerk. It is symmetric, s(τ) + s(1 − τ) = 1, so its integral over
[0, 1] is exactly 1/2 — a velocity ramp of length T to speed v covers v·T/2.
"""

from __future__ import annotations

import numpy as np


def smootherstep(tau: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic ramp and its τ-derivatives at ``tau`` (clipped to [0, 1]).

    Returns ``(s, ds/dτ, d²s/dτ²)``, each shaped like ``tau``. Peak ds/dτ = 15/8 at τ = 1/2;
    peak |d²s/dτ²| = 10/√3 ≈ 5.77 at τ = 1/2 ∓ √3/6.
    """
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    s = t**3 * (10.0 - 15.0 * t + 6.0 * t**2)
    ds = 30.0 * t**2 * (1.0 - t) ** 2
    dds = 60.0 * t * (1.0 - t) * (1.0 - 2.0 * t)
    return s, ds, dds


def smootherstep_integral(tau: np.ndarray | float) -> np.ndarray:
    """∫₀^τ s(u) du for the quintic ramp (τ clipped to [0, 1]; 1/2 at τ = 1)."""
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return t**4 * (2.5 - 3.0 * t + t**2)
