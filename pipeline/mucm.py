r"""Polar-to-Cartesian measurement conversion for the Kalman filter (paper §III-C).

A sensor reports range ``r`` [m], azimuth ``θ = atan2(y, x)`` [rad] and elevation
``φ = asin(z / r)`` [rad] in the observer's local level frame (ENU axes at the observer), with
independent Gaussian errors of standard deviation ``σ_r, σ_θ, σ_φ``.

Derivation (the one the ``"mucm"`` variant implements)
-------------------------------------------------------
Write the true values as the measured ones minus the errors, ``θ = θ_m − e_θ`` with
``e_θ ~ N(0, σ_θ²)``. For a Gaussian error ``E[cos(θ_m − e)] = λ_θ cos θ_m`` and
``E[cos 2(θ_m − e)] = λ'_θ cos 2θ_m`` with ``λ = exp(−σ²/2)``, ``λ' = exp(−2σ²)``. So, conditioned
on the *measurement* (Duan, Han & Li 2004, "Comments on unbiased converted measurements for
tracking"), the mean of the true position is

    E[x | r_m, θ_m, φ_m] = λ_θ λ_φ r_m cos φ_m cos θ_m
    E[y | r_m, θ_m, φ_m] = λ_θ λ_φ r_m cos φ_m sin θ_m
    E[z | r_m, θ_m, φ_m] = λ_φ r_m sin φ_m

— the converted point *multiplies* by the λ's. Dividing by them (Mo et al. 1998, "UCM") is unbiased
in the other sense, ``E[p_conv | true position] = true position``; the measurement-conditioned
covariance that the paper prints (its eq. 5, Duan's R) belongs to the multiplying conversion, so
only that pair is consistent. With ``E[r²] = r_m² + σ_r²``, ``E[cos² θ] = (1 + λ'_θ cos 2θ_m)/2``
and ``E[sin² θ] = (1 − λ'_θ cos 2θ_m)/2`` the covariance is

    R11 = (r²+σr²)(1+λ'θ cos2θ)(1+λ'φ cos2φ)/4 − λθ²λφ² r² cos²θ cos²φ
    R22 = (r²+σr²)(1−λ'θ cos2θ)(1+λ'φ cos2φ)/4 − λθ²λφ² r² sin²θ cos²φ
    R12 = (r²+σr²) λ'θ sin2θ (1+λ'φ cos2φ)/4 − λθ²λφ² r² sinθ cosθ cos²φ
    R13 = (r²+σr²) λθ λ'φ cosθ sin2φ / 2 − λθ λφ² r² cosθ sinφ cosφ
    R23 = (r²+σr²) λθ λ'φ sinθ sin2φ / 2 − λθ λφ² r² sinθ sinφ cosφ
    R33 = (r²+σr²)(1−λ'φ cos2φ)/2 − λφ² r² sin²φ

(all angles and r measured). Finding: the paper's printed R(2,2) has ``(1 + λ'_θ cos 2θ)``; the
derivation (and the Monte Carlo test) give ``(1 − λ'_θ cos 2θ)``. The other five entries match.

Variants
--------
``"mucm"`` (default)
    the consistent pair above: unbiased conditioned on the measurement, R its covariance.
``"paper"``
    as printed in §III-C: ``p1,2 = r cosφ (cosθ, sinθ) / (λ_φ λ_θ)``, ``p3 = r sinφ / λ_θ``
    (the paper's MUCM p2 already has sinθ; the cosθ typo is only in its plain conversion), with
    the printed R including its R(2,2). Biased in the measurement-conditioned sense (test shows).
``"standard"``
    plain conversion ``r cosφ cosθ, r cosφ sinθ, r sinφ`` (p2 typo fixed) with the linearised
    covariance ``J diag(σ_r², σ_θ², σ_φ²) Jᵀ``.
"""

from __future__ import annotations

import numpy as np

from ._checks import as_float_array, check_nonnegative
from .errors import InputError

VARIANTS = ("mucm", "paper", "standard")


def _inputs(r, theta, phi, sigma_r, sigma_theta, sigma_phi):
    names = ("r", "theta", "phi", "sigma_r", "sigma_theta", "sigma_phi")
    arrs = [as_float_array(n, v) for n, v in zip(names, (r, theta, phi, sigma_r, sigma_theta,
                                                          sigma_phi), strict=True)]
    try:
        arrs = np.broadcast_arrays(*arrs)
    except ValueError:
        raise InputError(
            "r, theta, phi, sigma_*: shapes do not broadcast: " + str([a.shape for a in arrs])
        ) from None
    if arrs[0].ndim > 1:
        raise InputError(f"r: expected a scalar or shape (N,), got {arrs[0].shape}")
    check_nonnegative("r", arrs[0])
    for n, a in zip(names[3:], arrs[3:], strict=True):
        check_nonnegative(n, a)
    return [np.atleast_1d(a) for a in arrs], arrs[0].ndim == 0


def convert(r, theta, phi, sigma_r, sigma_theta, sigma_phi, variant: str = "mucm"):
    """Convert range/azimuth/elevation to a Cartesian point and its covariance.

    Parameters: ``r`` [m], ``theta`` [rad] = atan2(y, x), ``phi`` [rad] = asin(z/r), and the
    error standard deviations ``sigma_r`` [m], ``sigma_theta``, ``sigma_phi`` [rad], each a scalar
    or shape (N,) (broadcast together). ``variant``: ``"mucm"``, ``"paper"`` or ``"standard"``
    (module docstring).

    Returns ``(p, R)``: p of shape (N, 3) [m] and R of shape (N, 3, 3) [m²] in the observer's
    local level frame (shapes (3,) and (3, 3) for scalar inputs).
    Raises :class:`pipeline.errors.InputError` on NaN/inf, negative r or σ, or an unknown variant.
    """
    if variant not in VARIANTS:
        raise InputError(f"variant: expected one of {VARIANTS}, got {variant!r}")
    (r, th, ph, sr, st, sp), scalar = _inputs(r, theta, phi, sigma_r, sigma_theta, sigma_phi)
    ct, s_t, cp, s_p = np.cos(th), np.sin(th), np.cos(ph), np.sin(ph)
    n = r.shape[0]
    p = np.empty((n, 3))
    R = np.empty((n, 3, 3))
    if variant == "standard":
        p[:, 0], p[:, 1], p[:, 2] = r * cp * ct, r * cp * s_t, r * s_p
        # Jacobian of (x, y, z) with respect to (r, θ, φ)
        J = np.empty((n, 3, 3))
        J[:, 0] = np.stack([cp * ct, -r * cp * s_t, -r * s_p * ct], axis=1)
        J[:, 1] = np.stack([cp * s_t, r * cp * ct, -r * s_p * s_t], axis=1)
        J[:, 2] = np.stack([s_p, np.zeros(n), r * cp], axis=1)
        var = np.stack([sr**2, st**2, sp**2], axis=1)
        R = np.einsum("nik,nk,njk->nij", J, var, J)
    else:
        lt, lp = np.exp(-(st**2) / 2), np.exp(-(sp**2) / 2)
        lt2, lp2 = np.exp(-2 * st**2), np.exp(-2 * sp**2)
        if variant == "mucm":
            p[:, 0], p[:, 1], p[:, 2] = lt * lp * r * cp * ct, lt * lp * r * cp * s_t, lp * r * s_p
            r22_sign = -1.0
        else:  # "paper"
            p[:, 0] = r * cp * ct / (lp * lt)
            p[:, 1] = r * cp * s_t / (lp * lt)
            p[:, 2] = r * s_p / lt
            r22_sign = 1.0  # as printed
        q = r**2 + sr**2
        c2t, s2t, c2p, s2p = np.cos(2 * th), np.sin(2 * th), np.cos(2 * ph), np.sin(2 * ph)
        m2 = (lt * lp * r) ** 2
        R[:, 0, 0] = q * (1 + lt2 * c2t) * (1 + lp2 * c2p) / 4 - m2 * ct**2 * cp**2
        R[:, 1, 1] = q * (1 + r22_sign * lt2 * c2t) * (1 + lp2 * c2p) / 4 - m2 * s_t**2 * cp**2
        R[:, 0, 1] = q * lt2 * s2t * (1 + lp2 * c2p) / 4 - m2 * s_t * ct * cp**2
        R[:, 0, 2] = q * lt * lp2 * ct * s2p / 2 - lt * lp**2 * r**2 * ct * s_p * cp
        R[:, 1, 2] = q * lt * lp2 * s_t * s2p / 2 - lt * lp**2 * r**2 * s_t * s_p * cp
        R[:, 2, 2] = q * (1 - lp2 * c2p) / 2 - lp**2 * r**2 * s_p**2
        R[:, 1, 0], R[:, 2, 0], R[:, 2, 1] = R[:, 0, 1], R[:, 0, 2], R[:, 1, 2]
    if scalar:
        return p[0], R[0]
    return p, R


def to_polar(p):
    """Inverse geometry: Cartesian ``p`` of shape (N, 3) [m] → ``(r, theta, phi)`` each (N,).

    ``theta = atan2(y, x)``, ``phi = asin(z / r)`` (``phi = 0`` where ``r = 0``).
    """
    p = as_float_array("p", p)
    if p.shape[-1] != 3:
        raise InputError(f"p: expected shape (N, 3), got {p.shape}")
    r = np.linalg.norm(p, axis=-1)
    theta = np.arctan2(p[..., 1], p[..., 0])
    phi = np.arcsin(np.divide(p[..., 2], r, out=np.zeros_like(r), where=r > 0))
    return r, theta, phi
