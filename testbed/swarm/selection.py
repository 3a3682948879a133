r"""Selection by P(intended): the one probability every selecting EC method thresholds.

With ``StudyConfig.select_probability`` = τ set, ``dpi`` (and its variants), ``dpi_ad``,
``feedback`` and ``feedback_rssi`` address a candidate receiver j when
``P_j = P(j is intended | what the sender knows of j) ≥ τ``. What differs between the methods
is only what the sender knows, i.e. the Gaussian handed to :func:`intended_chance`:

- a DPI track: its own estimate predicted to the message time;
- a GNSS report (``dpi_ad``'s beacon, ``feedback``'s reply): :func:`report_gaussian`, the
  reporter's whole GNSS error plus the sender's own bias, predicted to the decision time with the
  tracks' CV model;
- ``feedback_rssi``: the reply's Gaussian for *behind* and *approaching*, and the RSSI range for
  *within*: ``ln r̂ = ln d + ε``, ε ~ N(0, σ_ln²) (log-normal shadowing, σ_ln = σ_dB·ln10/(10 n),
  :attr:`~testbed.sensing.radio.LogDistanceChannel.sigma_ln_range`), so with a flat prior on
  ln d, ``P(d ≤ R) = Φ(ln(R / r̂) / σ_ln)``. Shadowing and GNSS errors are independent, so
  ``P_j = P(behind ∧ approaching) · P(d ≤ R)``.

The Monte Carlo is :func:`pipeline.ec.intended_probability`'s (fixed antithetic draws,
deterministic); it is called from here only.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
from scipy.special import ndtr

from pipeline.ec import INTENDED_DRAWS, IntendedRule, intended_probability
from pipeline.kalman import ConstantVelocity, predict
from testbed.swarm.errors import SwarmError


class SelectionError(SwarmError):
    """Bad input to the selection probability (ranges, their σ)."""


def intended_chance(sender_position, sender_velocity, means, covs, rule: IntendedRule,
                    sender_cov=None, ranges=None, range_sigma_ln: float | None = None,
                    n_draws: int = INTENDED_DRAWS) -> np.ndarray:
    """P(intended) (k,) of k candidates with Gaussian states ``means`` (k, 6) and ``covs``
    (k, 6, 6) [m, m/s] for the sender ``[sender_position, sender_velocity]`` with its fresh
    error ``sender_cov`` (6, 6) (:func:`~pipeline.ec.intended_probability`). ``ranges`` (k,)
    [m]: the *within* test on these RSSI ranges, log-normal with ``range_sigma_ln`` (module
    docstring), instead of on the states' distance. ``n_draws``: the Monte Carlo's."""
    if ranges is None:
        return intended_probability(sender_position, sender_velocity, means, covs, rule,
                                    n_draws=n_draws, sender_cov=sender_cov)
    # behind ∧ approaching: the same Monte Carlo with the within test switched off
    open_rule = dataclasses.replace(rule, radius_m=sys.float_info.max)
    ba = intended_probability(sender_position, sender_velocity, means, covs, open_rule,
                              n_draws=n_draws, sender_cov=sender_cov)
    return ba * within_chance(ranges, rule.radius_m, range_sigma_ln)


def within_chance(ranges, radius_m: float, sigma_ln: float | None) -> np.ndarray:
    """P(d ≤ ``radius_m``) (k,) given RSSI ranges ``ranges`` (k,) [m] with log-normal error
    σ_ln: Φ(ln(R / r̂) / σ_ln); σ_ln = 0: the plain test r̂ ≤ R."""
    r = np.asarray(ranges, float).reshape(-1)
    if not (np.isfinite(r).all() and (r > 0).all()):
        raise SelectionError("ranges: finite distances > 0 m needed")
    if sigma_ln is None or not (np.isfinite(sigma_ln) and sigma_ln >= 0):
        raise SelectionError(f"range_sigma_ln: a finite σ >= 0 needed, got {sigma_ln!r}")
    if sigma_ln == 0:
        return (r <= radius_m).astype(float)
    return ndtr(np.log(radius_m / r) / sigma_ln)


def report_gaussian(states, position_covs, velocity_covs, dt, sender_bias_cov,
                    cv: ConstantVelocity) -> tuple[np.ndarray, np.ndarray]:
    """States (k, 6) and covariances (k, 6, 6) [m, m/s] of k neighbours known by a GNSS report
    (``states`` (k, 6): reported position and velocity; ``position_covs``, ``velocity_covs``
    (k, 3, 3): the report's whole fix error), ``dt`` (k,) [s] after the fix, as error of the
    relative state against the sender's fix less its fresh part: the report's error plus the
    sender's own GNSS bias ``sender_bias_cov`` (3, 3) (a report is not in the frame of the
    sender's earlier fixes, as tracks are), predicted with ``cv`` (white acceleration)."""
    x0 = np.asarray(states, float)
    P0 = np.zeros((x0.shape[0], 6, 6))
    P0[:, :3, :3] = position_covs + sender_bias_cov
    P0[:, 3:, 3:] = velocity_covs
    return predict(x0, P0, np.maximum(np.asarray(dt, float), 0.0), cv)


def beacon_gaussian(beacons, t: float, sender_bias_cov, cv: ConstantVelocity
                    ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`report_gaussian` of ``beacons`` (AD P-IDs with a velocity: their position,
    velocity and covariances) at ``t`` [s], each as old as ``t`` less its time stamp."""
    x0 = np.array([np.r_[b.position, b.velocity] for b in beacons], float)
    return report_gaussian(x0, np.array([b.position_cov for b in beacons]),
                           np.array([b.velocity_cov for b in beacons]),
                           t - np.array([b.t for b in beacons], float), sender_bias_cov, cv)
