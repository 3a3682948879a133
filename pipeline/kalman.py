r"""Batched constant-velocity Kalman filter (paper §III-C), one row per track.

State ``x = [p_E, p_N, p_U, v_E, v_N, v_U]`` in world ENU [m, m/s], covariance ``P`` (6×6);
with a :class:`GaussMarkovBias` the state is augmented by the sender's GNSS bias
``b = [b_E, b_N, b_U]`` [m] (9 states, ``P`` 9×9).
The maths is filterpy's ``KalmanFilter`` (the reference in the tests), vectorised over N tracks:

predict (per-track interval ``dt`` [s])::

    F = [[I, dt·I], [0, I]],   x ← F x,   P ← F P Fᵀ + Q(dt)
    Q(dt) = σ_a² [[dt⁴/4·I, dt³/2·I], [dt³/2·I, dt²·I]]   (filterpy ``Q_discrete_white_noise``,
            dim=2, block_size=3: piecewise-constant white acceleration of std σ_a [m/s²])
    bias (first-order Gauss–Markov, time constant τ, stationary std σ_b per axis and row):
    b ← a b,  a = e^{−dt/τ},  Q_b = (1 − a²) σ_b²   (exact discretisation)

update with ``z = H x + v``, ``v ~ N(0, R)``::

    ν = z − H x,   S = H P Hᵀ + R,   K = P Hᵀ S⁻¹,   x ← x + K ν,
    P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ          (Joseph form, as filterpy)

A beacon position is ``z = p + b + w`` (``H = [I 0 I]``, :data:`H_BEACON_POSITION`), a VD point
``z = p + v`` (``H = [I 0 0]``).

:class:`KalmanBank` keeps x, P and the time of each track's state. A measurement older than the
state by more than ``tolerance`` is *late*: if it is at most ``max_lag`` [s] older it is fused
out of sequence by measurement retrodiction (``H' = H F(−Δ)``, ``R' = R + H F(−Δ) Q(Δ) F(−Δ)ᵀ
Hᵀ`` with Δ the lag: the process noise over the lag is treated as measurement noise; its
correlation with the current estimate, which Bar-Shalom's exact one-lag algorithm A1 keeps, is
neglected — small while σ_a²Δ⁴/4 ≪ the measurement variance) and counted in ``late``; older
ones are counted in ``rejected`` and leave the track untouched (``strict=True`` raises
:class:`pipeline.errors.OutOfOrderError` instead). ``max_lag`` is 0 by default.

With ``analysis`` a bank also carries, per row, the true error covariance of its estimate under
a fuller error model, updated with the filter's own gains (:mod:`pipeline.error_analysis`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._checks import as_float_array, check_covariance, check_positive
from .error_analysis import ErrorAnalysis, error_rows, joseph, pad_gain, set_error_rows
from .errors import InputError, OutOfOrderError

H_POSITION = np.hstack([np.eye(3), np.zeros((3, 3))])
"""Measurement matrix of a position measurement (VD converted point, beacon GNSS position)."""
H_STATE = np.eye(6)
"""Measurement matrix of a position + velocity measurement (beacon with speed and course)."""
H_VD_BIASED = np.hstack([np.eye(3), np.zeros((3, 6))])
"""(3, 9) VD position on the bias-augmented state: ``z = p + v`` (the bias is the sender's)."""
H_BEACON_POSITION = np.hstack([np.eye(3), np.zeros((3, 3)), np.eye(3)])
"""(3, 9) beacon GNSS position on the bias-augmented state: ``z = p + b + w``."""
H_BEACON_STATE = np.vstack([H_BEACON_POSITION, np.hstack([np.zeros((3, 3)), np.eye(3),
                                                          np.zeros((3, 3))])])
"""(6, 9) beacon position + velocity on the bias-augmented state (velocity unbiased)."""


@dataclasses.dataclass(frozen=True)
class GaussMarkovBias:
    """First-order Gauss–Markov GNSS bias appended to the state (3 states per track):
    ``b_{k+1} = e^{−Δt/τ} b_k + q``, ``q ~ N(0, (1 − e^{−2Δt/τ}) σ_b²)``. ``tau`` [s] > 0;
    the stationary std σ_b [m] per axis is per track (``KalmanBank.bias_var``)."""

    tau: float

    def __post_init__(self):
        check_positive("tau", self.tau)


@dataclasses.dataclass(frozen=True)
class CorrelatedRangeError:
    """First-order Gauss–Markov errors of the VD points, carried as the last states of each
    track: the log-range error ``c_r`` alone, or with ``angle_tau`` also the line of sight's
    cross angles ``c_a`` (horizontal, along ``e_a = ẑ × u``) and ``c_e`` (along ``e_e = u ×
    e_a``) [rad]. A VD point of relative vector ``y`` (range r, direction u) measures
    ``y·e^{c_r} + r(c_a e_a + c_e e_e) ≈ y + y c_r + r c_a e_a + r c_e e_e``; each state
    ``c ← a c + q``, ``a = e^{−Δt/τ}``, ``q ~ N(0, (1 − a²) σ²)``, σ and τ per track and
    component (``KalmanBank.colour_var``, ``KalmanBank.colour_tau``: what the track's last
    point declared, else these defaults; τ = ∞ is a random constant). ``tau`` [s] > 0: the
    range error's default correlation time; ``angle_tau`` [s] > 0 or None: the angles'.
    ``consider_range``: the range error is a Schmidt *consider* state — its variance and
    cross-covariances are carried through every prediction and update, its estimate never
    (gain 0, so it stays 0): the filter accounts for the error without trying to tell it from
    the motion, which a range-only camera cannot do (Schmidt 1966; Simon, *Optimal State
    Estimation*, 2006, §7.4).

    ``angles_covariance_only`` (with ``angle_tau``): the two cross angles are carried in the
    covariance only — never estimated (gain 0) and left out of the other states' gain, which
    takes them as white noise in R (``R + H_c P_cc H_cᵀ``, their cross-covariances ignored).
    The Joseph update then makes P the error covariance of that estimator under the full error
    model: a consider covariance analysis (Tapley, Schutz & Born, *Statistical Orbit
    Determination*, 2004, §6.3). Estimating the angles instead, or the Schmidt filter, lets
    the gain use a Jacobian linearised at the track's own jittering prediction: where the
    geometry leaves an error state unobservable (a camera's bearing offset against the
    target's position across the line of sight) that jitter reads as information, the state
    covariance collapses and the estimate drifts — the EKF's observability inconsistency
    (Huang, Mourikis & Roumeliotis, IJRR 2010)."""

    tau: float
    angle_tau: float | None = None
    consider_range: bool = False
    angles_covariance_only: bool = False
    fast_tau: float | None = None

    def __post_init__(self):
        check_positive("tau", self.tau)
        if self.angle_tau is not None:
            check_positive("angle_tau", self.angle_tau)
        elif self.angles_covariance_only:
            raise InputError("angles_covariance_only: needs angle_tau (the angle states)")
        if self.fast_tau is not None:
            check_positive("fast_tau", self.fast_tau)
            if self.angle_tau is None:
                raise InputError("fast_tau: needs angle_tau (the fast range state follows the "
                                 "angles)")

    @property
    def size(self) -> int:
        """The number of error states (1: range only, 3: range and the two cross angles, 4:
        and the range's fast part, ``fast_tau``)."""
        return 1 if self.angle_tau is None else 3 if self.fast_tau is None else 4

    @property
    def taus(self) -> np.ndarray:
        """(size,) the states' default correlation times [s]."""
        return np.array([self.tau] if self.angle_tau is None
                        else [self.tau, self.angle_tau, self.angle_tau]
                        + ([] if self.fast_tau is None else [self.fast_tau]))


def error_jacobian(q: np.ndarray, size: int) -> np.ndarray:
    """(M, 3, size): how a VD point at relative ``q`` (M, 3) moves per unit of each
    :class:`CorrelatedRangeError` state: ``q`` for the log range, then ``r e_a`` and ``r e_e``
    (linearised at ``q``), and ``q`` again for the range's fast part (size 4). A vertical ``q``
    takes east as ``e_a``."""
    G = np.empty((q.shape[0], 3, size))
    G[:, :, 0] = q
    if size == 1:
        return G
    r = np.linalg.norm(q, axis=1)
    ea = np.stack([-q[:, 1], q[:, 0], np.zeros(len(q))], axis=1)
    h = np.linalg.norm(ea, axis=1)
    ea = np.where(h[:, None] > 1e-12 * np.maximum(r, 1e-300)[:, None],
                  ea / np.where(h > 0, h, 1.0)[:, None], np.array([1.0, 0.0, 0.0]))
    u = q / np.where(r > 0, r, 1.0)[:, None]
    G[:, :, 1] = r[:, None] * ea
    G[:, :, 2] = r[:, None] * np.cross(u, ea)
    if size == 4:
        G[:, :, 3] = q
    return G


def pad_columns(H: np.ndarray, n: int) -> np.ndarray:
    """``H`` (m, k) or (N, m, k) with zero columns appended up to ``n`` (the states a
    measurement does not see, e.g. the VD range error for a beacon)."""
    k = H.shape[-1]
    if k == n:
        return H
    return np.concatenate([H, np.zeros((*H.shape[:-1], n - k))], axis=-1)


def _f_times(M: np.ndarray, dt: np.ndarray, bias: GaussMarkovBias | None) -> np.ndarray:
    """F M for the CV (+ bias) transition F and a block ``M`` (N, 6 or 9, k)."""
    out = M.copy()
    out[:, :3] += dt[:, None, None] * M[:, 3:6]
    if M.shape[1] == 9:
        out[:, 6:9] *= np.exp(-dt / bias.tau)[:, None, None]
    return out


_Q_ROWS = np.array([0, 1, 2, 0, 1, 2, 3, 4, 5, 3, 4, 5])
_Q_COLS = np.array([0, 1, 2, 3, 4, 5, 0, 1, 2, 3, 4, 5])


@dataclasses.dataclass(frozen=True)
class ConstantVelocity:
    """CV motion model; ``sigma_a`` [m/s²] is the white-acceleration std per axis.

    Default 2 m/s² — an assumption: a multirotor in cruise changes speed by a few m/s per
    second (the paper's M300/ZF-F1200 manoeuvres reach 2.5 m/s in ~1 s).
    """

    sigma_a: float = 2.0

    def __post_init__(self):
        check_positive("sigma_a", self.sigma_a)

    def transition(self, dt: np.ndarray) -> np.ndarray:
        """F of shape (N, 6, 6) for intervals ``dt`` of shape (N,) [s]."""
        F = np.broadcast_to(np.eye(6), (dt.shape[0], 6, 6)).copy()
        for k in range(3):
            F[:, k, k + 3] = dt
        return F

    def noise(self, dt: np.ndarray) -> np.ndarray:
        """Q of shape (N, 6, 6) [m², m²/s, m²/s²] for intervals ``dt`` of shape (N,) [s]."""
        Q = np.zeros((dt.shape[0], 6, 6))
        Q[:, _Q_ROWS, _Q_COLS] = self.noise_entries(dt)
        return Q

    def noise_entries(self, dt: np.ndarray) -> np.ndarray:
        """The twelve non-zero entries (N, 12) of Q = σ_a²[[Δ⁴/4, Δ³/2], [Δ³/2, Δ²]] ⊗ I₃, at
        rows ``_Q_ROWS`` and columns ``_Q_COLS``."""
        q = self.sigma_a**2
        d2 = dt * dt
        a, b, c = q * d2 * d2 / 4, q * d2 * dt / 2, q * d2
        return np.stack([a, a, a, b, b, b, b, b, b, c, c, c], axis=1)


def predict(x: np.ndarray, P: np.ndarray, dt: np.ndarray, model: ConstantVelocity,
            bias: GaussMarkovBias | None = None, bias_var: np.ndarray | None = None,
            q_scale: np.ndarray | None = None, colour: CorrelatedRangeError | None = None,
            colour_var: np.ndarray | None = None, colour_tau: np.ndarray | None = None):
    """Predict states ``x`` (N, 6) or, with ``bias``, (N, 9) and covariances ``P`` (N, n, n) by
    ``dt`` (N,) [s] ≥ 0; ``bias_var`` (N, 3) [m²] the bias rows' stationary variances;
    ``q_scale`` (N,) multiplies each row's white-acceleration variance (None: 1). With
    ``colour`` the last states are the VD errors (:class:`CorrelatedRangeError`, stationary
    variances ``colour_var`` (N,) for one state or (N, m), correlation times ``colour_tau``
    (N, m) [s], default ``colour.taus``)."""
    if colour is not None:
        return _predict_coloured(x, P, np.asarray(dt, float), model, bias, bias_var, q_scale,
                                 colour, colour_var, colour_tau)
    # CV structure: x_p += dt·x_v (= F x)
    dt = np.asarray(dt, float)
    x = x.copy()
    x[:, :3] += dt[:, None] * x[:, 3:6]
    # F P Fᵀ by blocks, F = [[I, dt I], [0, I]]:
    # Ppp + dt(Ppv + Pvp) + dt² Pvv,  Ppv + dt Pvv,  Pvp + dt Pvv,  Pvv
    d = dt[:, None, None]
    Pn = P.copy()
    Pvv = P[:, 3:6, 3:6]
    Pn[:, :3, 3:6] += d * Pvv
    Pn[:, 3:6, :3] += d * Pvv
    Pn[:, :3, :3] += d * (P[:, :3, 3:6] + P[:, 3:6, :3]) + d**2 * Pvv
    q = model.noise_entries(dt)
    Pn[:, _Q_ROWS, _Q_COLS] += q if q_scale is None else q * q_scale[:, None]  # + Q, by entry
    if x.shape[1] == 9:
        # F = [[I, dt I, 0], [0, I, 0], [0, 0, a I]]: cross blocks a·(Ppb + dt Pvb), a·Pvb
        a = np.exp(-dt / bias.tau)
        x[:, 6:] *= a[:, None]
        A = a[:, None, None]
        Pn[:, :3, 6:] = A * (P[:, :3, 6:] + d * P[:, 3:6, 6:])
        Pn[:, 3:6, 6:] = A * P[:, 3:6, 6:]
        Pn[:, 6:, :6] = np.swapaxes(Pn[:, :6, 6:], 1, 2)
        Pn[:, 6:, 6:] = A**2 * P[:, 6:, 6:]
        q = -np.expm1(-2.0 * dt / bias.tau)[:, None] * bias_var  # (N, 3)
        Pn[:, 6, 6] += q[:, 0]
        Pn[:, 7, 7] += q[:, 1]
        Pn[:, 8, 8] += q[:, 2]
    return x, Pn


def _predict_coloured(x, P, dt, model, bias, bias_var, q_scale, colour, colour_var,
                      colour_tau=None):
    """:func:`predict` with the VD error states last (m of them): the rest as without them,
    the cross covariance ``F P_xc A`` and ``P_cc ← A P_cc A + (I − A²) Σ_c``,
    ``A = diag(e^{−Δt/τ})``."""
    m = colour.size
    colour_var = np.asarray(colour_var, float).reshape(len(dt), m)
    xb, Pb = predict(x[:, :-m], P[:, :-m, :-m], dt, model, bias, bias_var, q_scale)
    taus = colour.taus[None, :] if colour_tau is None else colour_tau
    e = -dt[:, None] / taus  # (N, m); τ = ∞: a = 1, no process noise
    a = np.exp(e)
    cross = a[:, None, :] * _f_times(P[:, :-m, -m:], dt, bias)
    Pn = np.empty_like(P)
    Pn[:, :-m, :-m] = Pb
    Pn[:, :-m, -m:] = cross
    Pn[:, -m:, :-m] = np.swapaxes(cross, 1, 2)
    cc = a[:, :, None] * a[:, None, :] * P[:, -m:, -m:]
    k = np.arange(m)
    cc[:, k, k] -= np.expm1(2.0 * e) * colour_var
    Pn[:, -m:, -m:] = cc
    return np.concatenate([xb, a * x[:, -m:]], axis=1), Pn


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, H: np.ndarray,
           consider: np.ndarray | None = None, folded: np.ndarray | None = None,
           with_gain: bool = False):
    """Kalman update of N tracks with measurements ``z`` (N, m) of covariance ``R`` (N, m, m).

    ``H`` (m, n) shared or (N, m, n) per row, n = the state size. Returns ``(x, P, nu, S)``:
    updated state (N, n) and covariance (N, n, n), innovation ν (N, m) and its covariance S
    (N, m, m) (for gating and NIS). ``consider``: indices of consider states, whose gain rows
    are set to 0 (the Schmidt–Kalman update; the Joseph form keeps P right for any gain).
    ``folded``: indices of covariance-only states (:class:`CorrelatedRangeError`
    ``angles_covariance_only``): gain rows 0, and the other states' gain computed without them,
    their ``H P Hᵀ`` folded into R; S stays the innovation's covariance under the full model,
    ``H P Hᵀ + R``. ``with_gain``: the gain K (N, n, m) is returned too, last.
    """
    if H.ndim == 2:
        nu = z - np.einsum("ij,nj->ni", H, x)  # not x @ H.T: a 2-D BLAS call stalls when busy
        Ht = H.T
    else:
        nu = z - np.einsum("nij,nj->ni", H, x)
        Ht = np.swapaxes(H, 1, 2)
    HP = H @ P  # (N, m, n)
    S = HP @ Ht + R
    if folded is None:
        K = np.swapaxes(np.linalg.solve(S, HP), 1, 2)  # P Hᵀ S⁻¹, S symmetric
    else:
        K = _folded_gain(P, H, R, folded)
    if consider is not None:
        K[:, consider, :] = 0.0
    x = x + np.einsum("nij,nj->ni", K, nu)
    P = joseph(P, K, H, R, symmetric=folded is not None)  # a folded gain is not P's own
    return (x, P, nu, S, K) if with_gain else (x, P, nu, S)


def _folded_gain(P: np.ndarray, H: np.ndarray, R: np.ndarray, folded: np.ndarray) -> np.ndarray:
    """The gain (N, n, m) of the states other than ``folded`` from their own block of P with
    the folded states' ``H_f P_ff H_fᵀ`` added to R (cross-covariances left out), 0 for the
    folded states."""
    n = P.shape[-1]
    if H.ndim == 2:
        H = np.broadcast_to(H, (P.shape[0], *H.shape))
    kept = np.setdiff1d(np.arange(n), folded)
    Hf, Hk = H[:, :, folded], H[:, :, kept]
    Rf = R + Hf @ P[:, folded][:, :, folded] @ np.swapaxes(Hf, 1, 2)
    HPk = Hk @ P[:, kept][:, :, kept]
    S = HPk @ np.swapaxes(Hk, 1, 2) + Rf
    K = np.zeros((P.shape[0], n, H.shape[1]))
    K[:, kept] = np.swapaxes(np.linalg.solve(S, HPk), 1, 2)
    return K


def nis(nu: np.ndarray, S: np.ndarray, dims: int | None = None) -> np.ndarray:
    """Normalised innovation squared ``νᵀ S⁻¹ ν`` (N,) over the first ``dims`` components
    (None: all) of innovations ``nu`` (N, m) with covariances ``S`` (N, m, m)."""
    g = nu.shape[1] if dims is None else dims
    w = np.linalg.solve(S[:, :g, :g], nu[:, :g, None])[:, :, 0]
    return np.einsum("ni,ni->n", nu[:, :g], w)


def fuse_in_rounds(fuse, idx, t, z, R, H, gate, gate_dims, model=None):
    """``(accepted, gated)`` masks of ``fuse(idx, t, z, R, H, gate, gate_dims)`` run once per
    round of distinct rows (:func:`_rounds`), ``H`` shared or sliced per row; ``model`` (the
    measurements' ``(Ha, Ra)`` for an error analysis, per row) is sliced and passed on."""
    accepted = np.zeros(idx.shape, bool)
    gated = np.zeros(idx.shape, bool)
    for r in _rounds(idx, t):
        extra = {} if model is None else {"model": (model[0][r], model[1][r])}
        accepted[r], gated[r] = fuse(idx[r], t[r], z[r], R[r], H if H.ndim == 2 else H[r],
                                     gate, gate_dims, **extra)
    return accepted, gated


def _rounds(idx: np.ndarray, t: np.ndarray) -> list[np.ndarray]:
    """Positions of ``idx`` split into rounds of distinct rows, each row's entries in time order
    (round r holds every row's r-th measurement by time; ties keep the input order)."""
    if np.unique(idx).size == idx.size:
        return [np.arange(idx.size)]
    order = np.lexsort((np.arange(idx.size), t, idx))  # by row, then time, then input order
    srt = idx[order]
    start = np.r_[0, np.flatnonzero(srt[1:] != srt[:-1]) + 1]
    rank = np.arange(idx.size) - np.repeat(start, np.diff(np.r_[start, idx.size]))
    return [order[rank == r] for r in range(int(rank.max()) + 1)]


def _check_alike(what: str, banks, counts) -> None:
    """Banks that take rows together: as many as ``counts`` (integers >= 0), configured alike
    (state size, motion, bias and VD error models)."""
    if not banks or len(banks) != len(counts):
        raise InputError(f"{what}: {len(banks)} banks but {len(counts)} counts")
    if any(isinstance(c, bool) or int(c) != c or c < 0 for c in counts):
        raise InputError(f"{what}: counts must be integers >= 0, got {list(counts)}")
    b0 = banks[0]
    for b in banks:
        if type(b) is not type(b0):
            raise InputError(f"{what}: banks of types {type(b0).__name__} and "
                             f"{type(b).__name__}")
        inner, inner0 = getattr(b, "inner", b), getattr(b0, "inner", b0)
        if (inner.dim, inner.model, inner.bias, inner.colour) != \
                (inner0.dim, inner0.model, inner0.bias, inner0.colour):
            raise InputError(f"{what}: the banks are not configured alike")


class KalmanBank:
    """States of many tracks, each with its own time; predict and update subsets by index.

    ``x`` (N, n) [m, m/s (, m)], ``P`` (N, n, n), ``t`` (N,) [s]; n = 6, or 9 with ``bias`` (a
    :class:`GaussMarkovBias`; ``bias_var`` (N, 3) [m²] holds each row's stationary bias
    variance). Rows are added with :meth:`add` and removed with :meth:`remove`; indices are row
    positions (the mapper keeps its own ids). ``max_lag`` [s]: late measurements up to this much
    older than the state are fused out of sequence (module docstring), counted in ``late``.

    ``analysis`` (a :class:`CorrelatedRangeError` layout with the bearing's states): every row
    also carries the true error covariance of its estimate under that fuller error model
    (:mod:`pipeline.error_analysis`, ``analysis.P``), updated with the filter's own gains; the
    filter itself (``x``, ``P``, gains, gates) is as without it. The bank's own VD error states
    (``colour``), if any, must be the range error alone.
    """

    def __init__(self, model: ConstantVelocity | None = None, tolerance: float = 1e-9,
                 strict: bool = False, bias: GaussMarkovBias | None = None,
                 max_lag: float = 0.0, colour: CorrelatedRangeError | None = None,
                 analysis: CorrelatedRangeError | None = None):
        self.model = model or ConstantVelocity()
        self.colour = colour
        self.tolerance = float(tolerance)
        self.strict = strict
        self.bias = bias
        self.max_lag = float(max_lag)
        if not (np.isfinite(self.max_lag) and self.max_lag >= 0):
            raise InputError(f"max_lag: must be a finite number >= 0, got {max_lag!r}")
        self.base = 6 if bias is None else 9  # states before the VD range error
        self.dim = self.base + (0 if colour is None else colour.size)
        # the states whose estimate is never updated (CorrelatedRangeError.consider_range)
        self.consider = (np.array([self.base]) if colour is not None and colour.consider_range
                         else None)
        # the states carried in the covariance only (CorrelatedRangeError.angles_covariance_only)
        self.folded = (np.array([self.base + 1, self.base + 2])
                       if colour is not None and colour.angles_covariance_only else None)
        self.x = np.zeros((0, self.dim))
        self.P = np.zeros((0, self.dim, self.dim))
        self.t = np.zeros(0)
        self.bias_var = np.zeros((0, 3))
        self.q_scale = np.zeros(0)  # per row: factor on the model's white-acceleration variance
        # per row and VD error state: its stationary variance and correlation time
        self.colour_var = np.zeros((0, 0 if colour is None else colour.size))
        self.colour_tau = np.zeros_like(self.colour_var)
        self.analysis = None
        if analysis is not None:
            if colour is not None and (colour.size != 1 or colour.consider_range):
                raise InputError("analysis: the bank's own VD error states must be the "
                                 "estimated range error alone")
            self.analysis = ErrorAnalysis(analysis, self.base, self.dim)
        self.rejected = 0  # out-of-order measurements dropped (non-strict mode)
        self.late = 0  # late measurements fused out of sequence (within max_lag)

    def __len__(self) -> int:
        return self.t.shape[0]

    def add(self, x0, P0, t0, bias_var=None, q_scale=None, colour_var=None,
            colour_cross=None, colour_tau=None, analysis_P0=None, analysis_var=None,
            analysis_cross=None, analysis_tau=None) -> None:
        """Append tracks: ``x0`` (M, 6), ``P0`` (M, 6, 6), ``t0`` (M,) [s]. With a bias model
        the bias starts at 0 with covariance diag(``bias_var``) ((M, 3) [m²], default 0),
        uncorrelated with the rest (or give ``x0``/``P0`` of the full size). ``q_scale`` (M,)
        > 0: each row's factor on the model's white-acceleration variance (default 1). With a
        VD error states they start at 0 with variances ``colour_var`` ((M,) for one state or
        (M, m)), correlation times ``colour_tau`` ((M, m) [s], default the model's) and
        covariance ``colour_cross`` with the position ((M, 3) or (M, 3, m); default 0). With an
        ``analysis``: its error states' variances ``analysis_var`` (M, size), correlation times
        ``analysis_tau`` (M, size) [s] and, given ``analysis_P0`` (M, 6, 6), the analysis
        covariance built from it as P0 is, with ``analysis_cross`` (M, 3, size); default:
        the bank's own covariance with the left-out states' variances on the diagonal."""
        rows = self._new_rows(x0, P0, t0, bias_var, q_scale, colour_var, colour_cross,
                              colour_tau)
        self._append(rows)
        if self.analysis is not None:
            self.analysis.append(*self._analysis_rows(rows, analysis_P0, analysis_var,
                                                      analysis_cross, analysis_tau))

    def _analysis_rows(self, rows, P0, var, cross, tau):
        """``(Pa, var, tau)`` of the analysis for new bank rows ``rows`` (:meth:`_new_rows`),
        see :meth:`add`."""
        a, n = self.analysis, self.dim
        va, ta = a.rows(rows[0].shape[0], var, tau)
        if P0 is not None:
            P0 = check_covariance("analysis_P0", P0, 6)
            return self._embedded(P0, a.dim, rows[3], va, cross), va, ta
        Pa = np.zeros((va.shape[0], a.dim, a.dim))
        Pa[:, :n, :n] = rows[1]
        k = np.arange(n, a.dim)
        Pa[:, k, k] = va[:, n - self.base:]
        va[:, :n - self.base] = rows[5]
        return Pa, va, ta

    def _embedded(self, P0, dim, bias_var, err_var, err_cross=None) -> np.ndarray:
        """(M, dim, dim): position and velocity covariances ``P0`` (M, 6, 6) with the bias
        states' diag(``bias_var``) and the VD error states' diag(``err_var``) (M, dim − base),
        their covariance with the position ``err_cross`` ((M, 3) or (M, 3, dim − base))."""
        m = P0.shape[0]
        full = np.zeros((m, dim, dim))
        full[:, :6, :6] = P0
        if self.bias is not None:
            full[:, 6:9, 6:9] = bias_var[:, :, None] * np.eye(3)
        if dim > self.base:
            k = np.arange(self.base, dim)
            full[:, k, k] = err_var
            if err_cross is not None:
                cc = np.asarray(err_cross, float).reshape(m, 3, dim - self.base)
                full[:, :3, self.base:] = cc
                full[:, self.base:, :3] = np.swapaxes(cc, 1, 2)
        return full

    @classmethod
    def add_many(cls, banks, counts, x0, P0, t0, bias_var=None, q_scale=None) -> None:
        """``banks[k].add`` of the ``counts[k]`` consecutive rows of ``x0``, ``P0``, ``t0``,
        ``bias_var`` and ``q_scale`` (as :meth:`add`; no VD error states) for every bank at
        once: the rows checked and made full size once, then each bank's appended. The banks
        must be configured alike; a bad row raises before any bank changes."""
        _check_alike("add_many", banks, counts)
        if banks[0].colour is not None or banks[0].analysis is not None:
            raise InputError("add_many: banks with VD error states take their rows by add")
        rows = banks[0]._new_rows(x0, P0, t0, bias_var, q_scale)
        if rows[0].shape[0] != sum(counts):
            raise InputError(f"add_many: {rows[0].shape[0]} rows for counts summing to "
                             f"{sum(counts)}")
        cut = np.cumsum(counts)[:-1]
        pieces = [np.split(a, cut) for a in rows]
        for k, b in enumerate(banks):
            b._append(tuple(p[k] for p in pieces))

    def _new_rows(self, x0, P0, t0, bias_var=None, q_scale=None, colour_var=None,
                  colour_cross=None, colour_tau=None) -> tuple[np.ndarray, ...]:
        """The checked rows :meth:`add` appends, full size: (x, P, t, bias_var, q_scale,
        colour_var, colour_tau)."""
        x0 = as_float_array("x0", x0, ndim=2)
        n = x0.shape[1]
        if n not in (6, self.dim):
            raise InputError(f"add: x0 has {n} columns, expected 6 or {self.dim}")
        P0 = check_covariance("P0", P0, n)
        t0 = np.atleast_1d(as_float_array("t0", t0))
        m = x0.shape[0]
        if P0.shape != (m, n, n) or t0.shape != (m,):
            raise InputError(f"add: shapes x0 {x0.shape}, P0 {P0.shape}, t0 {t0.shape} differ")
        bv = np.zeros((m, 3)) if bias_var is None else as_float_array("bias_var", bias_var)
        if bv.shape != (m, 3) or (bv < 0).any():
            raise InputError(f"add: bias_var must be (M, 3) >= 0, got {bv.shape}")
        qs = np.ones(m) if q_scale is None else np.broadcast_to(
            as_float_array("q_scale", q_scale), (m,))
        if not (np.isfinite(qs).all() and (qs > 0).all()):
            raise InputError("add: q_scale must be finite and > 0")
        mc = self.colour_var.shape[1]
        cv, ct = error_rows(m, mc, None if colour_var is None
                            else as_float_array("colour_var", colour_var), colour_tau,
                            self.colour.taus if self.colour is not None else np.zeros(0))
        if n < self.dim:
            x0 = np.hstack([x0, np.zeros((m, self.dim - 6))])
            P0 = self._embedded(P0, self.dim, bv, cv, colour_cross)
        return x0, P0, t0, bv, qs, cv, ct

    def _append(self, rows: tuple[np.ndarray, ...]) -> None:
        x0, P0, t0, bv, qs, cv, ct = rows
        self.x = np.concatenate([self.x, x0])
        self.P = np.concatenate([self.P, P0])
        self.t = np.concatenate([self.t, t0])
        self.bias_var = np.concatenate([self.bias_var, bv])
        self.q_scale = np.concatenate([self.q_scale, qs])
        self.colour_var = np.concatenate([self.colour_var, cv])
        self.colour_tau = np.concatenate([self.colour_tau, ct])

    def reset_bias(self, idx, bias_var) -> None:
        """Restart the bias of rows ``idx`` (M,) at 0 with covariance diag(``bias_var``) (M, 3)
        [m²], uncorrelated with position and velocity (a new sender: its bias is unknown)."""
        if self.bias is None:
            raise InputError("reset_bias: this bank has no bias model")
        idx = np.asarray(idx, np.intp)
        bv = np.asarray(bias_var, float).reshape(idx.size, 3)
        self.x[idx, 6:9] = 0.0
        for P in self._covariances():
            P[idx, 6:9, :] = 0.0
            P[idx, :, 6:9] = 0.0
            P[idx, 6:9, 6:9] = bv[:, :, None] * np.eye(3)
        self.bias_var[idx] = bv

    def _covariances(self) -> list[np.ndarray]:
        """The covariance arrays the rows carry: the filter's, and the analysis's if any."""
        return [self.P] if self.analysis is None else [self.P, self.analysis.P]

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x, P)`` of every row (the bank's own arrays)."""
        return self.x, self.P

    def error_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x, P)`` of every row with P the error covariance the tracks report: the
        analysis's (``x`` zero-padded to its states) if there is one, else the filter's."""
        if self.analysis is None:
            return self.estimate()
        return pad_columns(self.x, self.analysis.dim), self.analysis.P

    def set_analysis_var(self, idx, var, tau=None) -> None:
        """The analysis's error-state variances (M, size) and, with ``tau``, correlation times
        of rows ``idx`` (M,)."""
        self.analysis.set_var(idx, var, tau)

    def set_colour_var(self, idx, var, tau=None) -> None:
        """The VD error states' stationary variances of rows ``idx`` (M,): ``var`` (M,) for
        one state or (M, m); with ``tau`` (M, m) [s] their correlation times too."""
        set_error_rows(self.colour_var, self.colour_tau, idx, var, tau)

    def remove(self, keep: np.ndarray) -> None:
        """Keep only rows where the boolean mask ``keep`` (N,) is true."""
        self.x, self.P, self.t = self.x[keep], self.P[keep], self.t[keep]
        self.bias_var, self.q_scale = self.bias_var[keep], self.q_scale[keep]
        self.colour_var, self.colour_tau = self.colour_var[keep], self.colour_tau[keep]
        if self.analysis is not None:
            self.analysis.remove(keep)

    def add_frame_noise(self, D: np.ndarray) -> None:
        """A random shift of variance ``D`` (3, 3) [m²] of the frame every row is kept in: it
        adds to every position and, with a bias model, subtracts from every bias state
        (covariance ``[[D, −D], [−D, D]]`` on (p, b); :meth:`TrackStore.drift_own_bias`)."""
        for P in self._covariances():
            P[:, :3, :3] += D
            if self.bias is not None:
                P[:, 6:9, 6:9] += D
                P[:, :3, 6:9] -= D
                P[:, 6:9, :3] -= D

    def _predict(self, i: np.ndarray, dt: np.ndarray):
        return predict(self.x[i], self.P[i], dt, self.model, self.bias, self.bias_var[i],
                       self.q_scale[i], self.colour, self.colour_var[i], self.colour_tau[i])

    def predict_analysis(self, i: np.ndarray, dt: np.ndarray, Pa: np.ndarray | None = None):
        """The analysis covariance of rows ``i`` (from ``Pa``, default the rows' own) predicted
        by ``dt`` (M,) [s] under the full error model."""
        a = self.analysis
        Pa = a.P[i] if Pa is None else Pa
        return predict(np.zeros(Pa.shape[:2]), Pa, dt, self.model, self.bias,
                       self.bias_var[i], self.q_scale[i], a.layout, a.var[i], a.tau[i])[1]

    def updated_analysis(self, i: np.ndarray, t: np.ndarray, K: np.ndarray, H: np.ndarray,
                         R: np.ndarray, late: np.ndarray, model=None, Pa=None) -> np.ndarray:
        """The analysis covariance of rows ``i`` (from ``Pa``, default their own) after the
        update with gain ``K`` (M, n, m) of a measurement the filter takes as ``H``, ``R``
        (``model``: its ``(Ha, Ra)`` under the full error model; default ``H`` with zero
        columns for the left-out states and ``R``, a measurement those errors do not touch,
        e.g. a beacon), the ``late`` ones retrodicted."""
        a = self.analysis
        if model is None:
            Ha = pad_columns(H, a.dim)
            Ha, Ra = (np.broadcast_to(Ha, (R.shape[0], *Ha.shape)) if Ha.ndim == 2 else Ha), R
        else:
            Ha, Ra = model
        if late.any():
            Ha, Ra = Ha.copy(), Ra.copy()
            Ha[late], Ra[late] = self._retrodicted(i[late], self.t[i[late]] - t[late], Ra[late],
                                                   Ha[late], analysis=True)
        Pp = self.predict_analysis(i, np.maximum(t - self.t[i], 0.0), Pa)
        return joseph(Pp, pad_gain(K, a.dim), Ha, Ra)

    def _in_order(self, idx: np.ndarray, t: np.ndarray, lag: float = 0.0):
        """Masks ``(ok, late)``: measurements usable (in order, or late by at most ``lag``) and
        the late ones among them; the rest are rejected (counted, or raised if strict)."""
        behind = self.t[idx] - t
        late = behind > self.tolerance
        bad = behind > max(lag, self.tolerance)
        if bad.any():
            if self.strict:
                k = int(np.flatnonzero(bad)[0])
                raise OutOfOrderError(
                    f"measurement at t={t[k]!r} s is older than track row {idx[k]} "
                    f"(state at t={self.t[idx[k]]!r} s)")
            self.rejected += int(bad.sum())
        late &= ~bad
        self.late += int(late.sum())
        return ~bad, late

    def predicted(self, idx: np.ndarray, t: float | np.ndarray):
        """Predicted ``(x, P)`` of rows ``idx`` at time(s) ``t`` [s] without changing the bank
        (rows whose state is newer than ``t`` are returned as they are)."""
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        dt = np.maximum(t - self.t[idx], 0.0)
        return self._predict(idx, dt)

    def predict_to(self, idx: np.ndarray, t: float | np.ndarray) -> np.ndarray:
        """Advance rows ``idx`` to time(s) ``t`` [s]; returns the mask of rows advanced."""
        idx = np.asarray(idx, np.intp)
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        ok, _ = self._in_order(idx, t)
        i, ti = idx[ok], t[ok]
        dt = np.maximum(ti - self.t[i], 0.0)
        self.x[i], self.P[i] = self._predict(i, dt)
        if self.analysis is not None:
            self.analysis.P[i] = self.predict_analysis(i, dt)
        self.t[i] = np.maximum(ti, self.t[i])
        return ok

    def predicted_error(self, idx: np.ndarray, t: float | np.ndarray):
        """Predicted ``(x, Pa)`` of rows ``idx`` at ``t`` [s]: the state zero-padded to the
        analysis's states and the analysis covariance (bank unchanged)."""
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        dt = np.maximum(t - self.t[idx], 0.0)
        x, _ = self._predict(idx, dt)
        return pad_columns(x, self.analysis.dim), self.predict_analysis(idx, dt)

    def _retrodicted(self, i: np.ndarray, lag: np.ndarray, R: np.ndarray, H: np.ndarray,
                     analysis: bool = False):
        """Per-row ``H F(−Δ)`` (M, m, n) and ``R + H F(−Δ) Q(Δ) F(−Δ)ᵀ Hᵀ`` for rows ``i``
        whose measurement is ``lag`` (M,) [s] older than the state (module docstring); with
        ``analysis`` on the analysis's states and error processes."""
        an = self.analysis if analysis else None
        n = self.dim if an is None else an.dim
        F = np.broadcast_to(np.eye(n), (i.size, n, n)).copy()
        for k in range(3):
            F[:, k, k + 3] = -lag
        Q = np.zeros((i.size, n, n))
        Q[:, :6, :6] = self.model.noise(lag) * self.q_scale[i, None, None]
        if self.bias is not None:
            a = np.exp(-lag / self.bias.tau)
            for k in range(3):
                F[:, 6 + k, 6 + k] = 1.0 / a
                Q[:, 6 + k, 6 + k] = -np.expm1(-2.0 * lag / self.bias.tau) * self.bias_var[i, k]
        if self.colour is not None or an is not None:
            k = np.arange(self.base, n)
            taus, var = ((self.colour_tau[i], self.colour_var[i]) if an is None
                         else (an.tau[i], an.var[i]))
            F[:, k, k] = np.exp(lag[:, None] / taus)
            Q[:, k, k] = -np.expm1(-2.0 * lag[:, None] / taus) * var
        HF = H @ F
        return HF, R + HF @ Q @ np.swapaxes(HF, 1, 2)

    def _validate(self, idx, t, z, R, H, distinct: bool):
        if not isinstance(H, np.ndarray) or H.ndim not in (2, 3) or \
                H.shape[-1] != self.dim or not np.isfinite(H).all():
            raise InputError(f"H: expected a finite (m, {self.dim}) array, got "
                             f"{getattr(H, 'shape', type(H).__name__)}")
        m = H.shape[-2]
        idx = np.asarray(idx)
        if idx.ndim != 1 or (idx.size and (not np.issubdtype(idx.dtype, np.integer) or
                                           idx.min() < 0 or idx.max() >= len(self))):
            raise InputError(f"idx: expected row indices in [0, {len(self)}), got {idx!r}")
        z = as_float_array("z", z, ndim=2)
        R = check_covariance("R", R, m)
        t = np.broadcast_to(as_float_array("t", t), idx.shape)
        if z.shape != (idx.shape[0], m) or R.shape != (idx.shape[0], m, m):
            raise InputError(f"update: z {z.shape} / R {R.shape} do not fit {idx.shape[0]} rows "
                             f"and H {H.shape}")
        if distinct and len(np.unique(idx)) != len(idx):
            raise InputError("update: a track row appears twice in one batch")
        return idx.astype(np.intp), t, z, R

    def updated(self, i: np.ndarray, t: np.ndarray, z: np.ndarray, R: np.ndarray,
                H: np.ndarray, late: np.ndarray, model=None, Pa=None):
        """``(x, P, ν, S, Pa)`` of rows ``i`` (distinct, M,) predicted to ``t`` (M,) [s] and
        updated with ``z``, ``R``, ``H``, the ``late`` ones (M,) by retrodiction; ``Pa`` the
        analysis covariance after the same update (``model``: the measurement's ``(Ha, Ra)``;
        started from ``Pa``, default the rows' own; None without an analysis). The bank is
        unchanged."""
        dt = np.maximum(t - self.t[i], 0.0)
        xp, Pp = self._predict(i, dt)
        Hi, Ri = H, R
        if late.any():
            Hi = (H if H.ndim == 3 else np.broadcast_to(H, (i.size, *H.shape))).copy()
            Ri = R.copy()
            Hi[late], Ri[late] = self._retrodicted(i[late], self.t[i[late]] - t[late], Ri[late],
                                                   Hi[late])
        if self.analysis is None:
            return (*update(xp, Pp, z, Ri, Hi, self.consider, self.folded), None)
        x, P, nu, S, K = update(xp, Pp, z, Ri, Hi, self.consider, self.folded, with_gain=True)
        return x, P, nu, S, self.updated_analysis(i, t, K, H, R, late, model, Pa)

    def commit(self, i: np.ndarray, t: np.ndarray, x: np.ndarray, P: np.ndarray,
               Pa: np.ndarray | None = None) -> None:
        """Store states ``x``, ``P`` (and the analysis covariance ``Pa``) of rows ``i`` as of
        times ``t`` (a late one keeps its newer time)."""
        self.x[i], self.P[i] = x, P
        if Pa is not None:
            self.analysis.P[i] = Pa
        self.t[i] = np.maximum(t, self.t[i])

    def _fuse(self, idx, t, z, R, H, gate=None, gate_dims=3, model=None):
        """One round (distinct rows): predict, retrodict late rows, update, gate."""
        ok, late = self._in_order(idx, t, self.max_lag)
        i, ti = idx[ok], t[ok]
        mo = None if model is None else (model[0][ok], model[1][ok])
        xu, Pu, nu, S, Pa = self.updated(i, ti, z[ok], R[ok], H if H.ndim == 2 else H[ok],
                                         late[ok], mo)
        keep = np.ones(i.size, bool) if gate is None else nis(nu, S, gate_dims) <= gate
        self.commit(i[keep], ti[keep], xu[keep], Pu[keep], None if Pa is None else Pa[keep])
        accepted = np.zeros(idx.shape, bool)
        gated = np.zeros(idx.shape, bool)
        accepted[np.flatnonzero(ok)[keep]] = True
        gated[np.flatnonzero(ok)[~keep]] = True
        return accepted, gated

    def update_gated(self, idx, t, z, R, H: np.ndarray, gate: float, gate_dims: int = 3,
                     check: bool = True, model=None):
        """Like :meth:`update`, but a row whose normalised innovation squared over its first
        ``gate_dims`` measurement components exceeds ``gate`` is left as it is. A row may
        appear several times: its measurements are fused one after the other in time order
        (rounds of distinct rows; a gated one leaves the state for the next). Returns the masks
        ``(accepted, gated)`` (M,); rejected out-of-order rows are in neither (counted in
        ``rejected``). ``check=False`` skips the input validation; ``model`` as in
        :meth:`update`."""
        if check:
            idx, t, z, R = self._validate(idx, t, z, R, H, distinct=False)
            gate = check_positive("gate", gate)
        else:
            idx = np.asarray(idx, np.intp)
            t = np.broadcast_to(np.asarray(t, float), idx.shape)
        return fuse_in_rounds(self._fuse, idx, t, z, R, H, gate, gate_dims, model)

    def update(self, idx, t, z, R, H: np.ndarray = H_POSITION, check: bool = True,
               model=None) -> np.ndarray:
        """Predict rows ``idx`` (M,) to times ``t`` (M,) [s] and update them with ``z`` (M, m),
        ``R`` (M, m, m); ``H`` (m, n). Rows must be distinct. Returns the accepted mask (M,).
        ``check=False`` skips the input validation (for callers whose inputs are built valid).
        ``model``: with an analysis, the measurements' ``(Ha, Ra)`` under its error model
        ((M, m, na), (M, m, m)); default ``H`` padded with zero columns and ``R``."""
        if check:
            idx, t, z, R = self._validate(idx, t, z, R, H, distinct=True)
        else:
            idx = np.asarray(idx, np.intp)
            t = np.broadcast_to(np.asarray(t, float), idx.shape)
        return self._fuse(idx, t, z, R, H, model=model)[0]
