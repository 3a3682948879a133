r"""Interacting multiple model (IMM) bank: every track runs M constant-velocity models that differ
in their white-acceleration std, mixed by a Markov chain of modes (Blom & Bar-Shalom, IEEE TAC
1988; Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and Navigation*,
2001, §11.6).

A neighbour cruises (low process noise) and manoeuvres (high); one CV model with one σ_a must
either lag the manoeuvre or stay noisy in cruise. Per track, with mode probabilities μ (M,):

- **mode switching** in continuous time: a mode ``j`` lasts on average ``sojourn[j]`` [s] and
  then switches to each other mode alike, generator ``Λ_jj = −1/T_j``, ``Λ_jk = 1/((M−1)T_j)``;
  over an interval Δ the transition matrix is ``Π(Δ) = expm(ΛΔ)`` (rows: from, columns: to),
  so the chain does not depend on how often measurements arrive, and Δ = 0 changes nothing;
- **mixing** before each prediction: ``c̄_j = Σ_i Π_ij μ_i``, ``μ_{i|j} = Π_ij μ_i / c̄_j``,
  ``x0_j = Σ_i μ_{i|j} x_i``, ``P0_j = Σ_i μ_{i|j} (P_i + (x_i − x0_j)(x_i − x0_j)ᵀ)``;
- **mode-matched** predict and update: mode ``j``'s rows of the inner
  :class:`~pipeline.kalman.KalmanBank` scale the model's white-acceleration variance by
  ``(σ_j / σ_0)²``; all modes of all tracks go through one batched call;
- **mode update**: ``μ_j ∝ c̄_j N(ν_j; 0, S_j)``, floored at :data:`MU_FLOOR`;
- **output** (what the mapper, BIM and EC read): the moment-matched mixture
  ``x = Σ μ_j x_j``, ``P = Σ μ_j (P_j + (x_j − x)(x_j − x)ᵀ)``.

A gate (:meth:`update_gated`) tests the measurement against the mixture's predicted measurement
``ẑ = Σ c̄_j ẑ_j``, ``S = Σ c̄_j (S_j + (ẑ_j − ẑ)(ẑ_j − ẑ)ᵀ)``, so all modes accept or reject
it together. Late measurements are retrodicted per mode as in the inner bank. With an error
analysis (:mod:`pipeline.error_analysis`) each mode's analysis covariance is mixed with the same
weights and the spread of the same means, predicted with its mode's noise and updated with its
mode's gain; the mode probabilities stay the filter's.

Cost: the mixing, the mixture and, for tracks without VD error states, the CV prediction of
the mixed modes run as numba kernels that read the rows in place and repeat numpy's operations
in numpy's order (no fused multiply-add), so every result is the einsum / :func:`pipeline.kalman
.predict` one bit for bit; the Kalman update and the likelihoods stay numpy's. Doubling the rows
then costs little more than one CV model's filter.
"""

from __future__ import annotations

import dataclasses
import functools

import numba
import numpy as np
from scipy.linalg import expm

from ._checks import check_positive
from .errors import InputError
from .kalman import (
    ConstantVelocity,
    CorrelatedRangeError,
    GaussMarkovBias,
    KalmanBank,
    _check_alike,
    fuse_in_rounds,
    nis,
    pad_columns,
    predict,
    update,
)

MU_FLOOR = 1e-10
"""Smallest mode probability after an update (a likelihood ratio beyond e^−23 would underflow
the mixing weights of the unlikely mode)."""


@dataclasses.dataclass(frozen=True)
class IMMModes:
    """The modes of an :class:`IMMBank`: ``sigma_a`` [m/s²] per mode (CV white-acceleration
    stds, at least two), ``sojourn`` [s] each mode's mean duration.

    Defaults (assumptions about multirotor flight, not fitted to any run): cruise 0.5 m/s²
    (wind gusts and position-hold corrections), manoeuvre 6 m/s² (a multirotor reaches its
    cruise speed of a few m/s within about a second); a manoeuvre lasts ≈ 1 s, a cruise ≈ 5 s."""

    sigma_a: tuple[float, ...] = (0.5, 6.0)
    sojourn: tuple[float, ...] = (5.0, 1.0)
    follows_observer: tuple[bool, ...] | None = None

    def __post_init__(self):
        if len(self.sigma_a) < 2 or len(self.sojourn) != len(self.sigma_a):
            raise InputError(f"IMMModes: sigma_a and sojourn need the same length >= 2, got "
                             f"{self.sigma_a!r} and {self.sojourn!r}")
        f = self.follows_observer
        if f is not None and len(f) != len(self.sigma_a):
            raise InputError(f"IMMModes: follows_observer needs one flag per mode, got {f!r}")
        for name in ("sigma_a", "sojourn"):
            for v in getattr(self, name):
                check_positive(name, v)

    @property
    def m(self) -> int:
        return len(self.sigma_a)

    def generator(self) -> np.ndarray:
        """Λ (M, M) [1/s]: the continuous-time Markov chain of the modes."""
        m = self.m
        rate = 1.0 / np.asarray(self.sojourn, float)
        L = np.repeat((rate / (m - 1))[:, None], m, axis=1)
        L[np.diag_indices(m)] = -rate
        return L

    def transition(self, dt: float) -> np.ndarray:
        """Π(Δ) = expm(ΛΔ) (M, M) for one interval ``dt`` [s] ≥ 0."""
        return expm(self.generator() * float(dt))

    @property
    def followers(self) -> np.ndarray:
        """(M,) bool: the modes whose target changes velocity as the observer does."""
        f = self.follows_observer
        return np.zeros(self.m, bool) if f is None else np.asarray(f, bool)

    def stationary(self) -> np.ndarray:
        """The chain's stationary mode probabilities (M,): ∝ the sojourn times (every mode
        leaves to the others alike)."""
        s = np.asarray(self.sojourn, float)
        return s / s.sum()


def _mixture(w: np.ndarray, x: np.ndarray, P: np.ndarray | None):
    """Moment-matched mixture of weights ``w`` (N, M) over ``x`` (N·M, n), ``P`` (N·M, n, n)
    (rows ``k·M … k·M + M − 1`` the components of row ``k``; None: the mean only)."""
    if P is None:
        return _mean_kernel(w, x), None
    return _mixture_kernel(w, x, P)


# The kernels below do the arithmetic of the einsum expressions they replace in the same order
# (products first, then sums over the modes from 0 in mode order, no fused multiply-add), so
# they give the same bits; what they save is the temporaries and the calls.
@numba.njit(cache=True)
def _mean_kernel(w, x):  # pragma: no cover - compiled
    """``Σ_j w_j x_j`` per row: ``w`` (N, M), ``x`` (N·M, n) -> (N, n)."""
    nr, m = w.shape
    n = x.shape[1]
    xm = np.zeros((nr, n))
    for k in range(nr):
        for j in range(m):
            wj = w[k, j]
            for a in range(n):
                xm[k, a] += wj * x[k * m + j, a]
    return xm


@numba.njit(cache=True)
def _mixture_kernel(w, x, P):  # pragma: no cover - compiled
    """The moment-matched mixture (:func:`_mixture`) of every row."""
    nr, m = w.shape
    n = x.shape[1]
    xm = _mean_kernel(w, x)
    Pm = np.zeros((nr, n, n))
    d = np.empty(n)
    for k in range(nr):
        for j in range(m):
            r, wj = k * m + j, w[k, j]
            for a in range(n):
                d[a] = x[r, a] - xm[k, a]
            for a in range(n):
                da = d[a]
                for b in range(n):
                    Pm[k, a, b] += wj * (P[r, a, b] + da * d[b])
    return xm, Pm


@numba.njit(cache=True)
def _mix_kernel(mu, e, V, Vi, x, P, i):  # pragma: no cover - compiled
    """:meth:`IMMBank._mixed` of tracks ``i`` (K,): ``mu`` (N, M) every track's mode
    probabilities, ``e`` (K, M) the factors ``e^{dΔ}`` of Π(Δ) = V diag(e^{dΔ}) V⁻¹, ``x``
    (N·M, n), ``P`` (N·M, n, n) every mode's state. Returns ``(c̄ (K, M), x0 (K·M, n),
    P0 (K·M, n, n))``."""
    kn, m = e.shape
    n = x.shape[1]
    c = np.zeros((kn, m))
    x0 = np.zeros((kn * m, n))
    P0 = np.zeros((kn * m, n, n))
    pi = np.empty((m, m))
    w = np.empty((m, m))
    d = np.empty(n)
    for k in range(kn):
        t = i[k]
        for a in range(m):
            for b in range(m):
                s = 0.0
                for j in range(m):
                    s += V[a, j] * e[k, j] * Vi[j, b]
                pi[a, b] = s
        for b in range(m):
            for a in range(m):
                c[k, b] += mu[t, a] * pi[a, b]
        for b in range(m):
            cb = 1e-300 if c[k, b] < 1e-300 else c[k, b]  # np.maximum: a NaN stays NaN
            for a in range(m):
                w[a, b] = pi[a, b] * mu[t, a] / cb  # μ_{a|b}
        for b in range(m):
            o = k * m + b
            for a in range(m):
                wa, r = w[a, b], t * m + a
                for p in range(n):
                    x0[o, p] += wa * x[r, p]
            for a in range(m):
                wa, r = w[a, b], t * m + a
                for p in range(n):
                    d[p] = x[r, p] - x0[o, p]
                for p in range(n):
                    dp = d[p]
                    for q in range(n):
                        P0[o, p, q] += wa * (P[r, p, q] + dp * d[q])
    return c, x0, P0


@numba.njit(cache=True)
def _cv_predict_kernel(x, P, dt, q, q_scale, ab, qb, bias_var):  # pragma: no cover - compiled
    """:func:`pipeline.kalman.predict` of the CV model without VD error states, operation for
    operation: ``q`` = σ_a²; with the bias states (n = 9) ``ab`` = e^{−Δ/τ_b} and ``qb`` =
    −expm1(−2Δ/τ_b) (N,)."""
    nr, n = x.shape
    xn = x.copy()
    Pn = P.copy()
    for r in range(nr):
        d = dt[r]
        for a in range(3):
            xn[r, a] = x[r, a] + d * x[r, 3 + a]
        # F P Fᵀ by blocks, then + Q by entry (Q = σ_a² q_scale [[Δ⁴/4, Δ³/2], [Δ³/2, Δ²]] ⊗ I₃)
        for a in range(3):
            for b in range(3):
                pvv = P[r, 3 + a, 3 + b]
                Pn[r, a, 3 + b] = P[r, a, 3 + b] + d * pvv
                Pn[r, 3 + a, b] = P[r, 3 + a, b] + d * pvv
                Pn[r, a, b] = P[r, a, b] + (d * (P[r, a, 3 + b] + P[r, 3 + a, b]) + d * d * pvv)
        d2 = d * d
        s = q_scale[r]
        q_pp, q_pv, q_vv = q * d2 * d2 / 4 * s, q * d2 * d / 2 * s, q * d2 * s
        for a in range(3):
            Pn[r, a, a] += q_pp
            Pn[r, a, 3 + a] += q_pv
            Pn[r, 3 + a, a] += q_pv
            Pn[r, 3 + a, 3 + a] += q_vv
        if n == 9:
            A = ab[r]
            for a in range(3):
                xn[r, 6 + a] = x[r, 6 + a] * A
                for b in range(3):
                    Pn[r, a, 6 + b] = A * (P[r, a, 6 + b] + d * P[r, 3 + a, 6 + b])
                    Pn[r, 3 + a, 6 + b] = A * P[r, 3 + a, 6 + b]
                    Pn[r, 6 + a, 6 + b] = A * A * P[r, 6 + a, 6 + b]
            for a in range(6):
                for b in range(3):
                    Pn[r, 6 + b, a] = Pn[r, a, 6 + b]
            for k in range(3):
                Pn[r, 6 + k, 6 + k] += qb[r] * bias_var[r, k]
    return xn, Pn


def _compiled_predict(x, P, dt, model, bias, bias_var, q_scale):
    """:func:`pipeline.kalman.predict` without VD error states (same arguments) by
    :func:`_cv_predict_kernel`; the exponentials are numpy's, as there."""
    dt = np.asarray(dt, float)
    ab = qb = np.zeros(0)
    if bias is not None:
        ab, qb = np.exp(-dt / bias.tau), -np.expm1(-2.0 * dt / bias.tau)
    return _cv_predict_kernel(x, P, dt, model.sigma_a**2, q_scale, ab, qb,
                              np.zeros((0, 3)) if bias_var is None else bias_var)


@functools.cache
def _compiled_predict_agrees(model, bias) -> bool:
    """Whether :func:`_compiled_predict` gives :func:`pipeline.kalman.predict`'s bits for this
    motion and bias model (checked once on random rows, Δ = 0 among them): should the numpy
    prediction change, the bank falls back to it rather than drift from it."""
    if type(model) is not ConstantVelocity:
        return False
    rng = np.random.default_rng(0)
    n, k = 6 if bias is None else 9, 16
    A = rng.standard_normal((k, n, n))
    args = (rng.normal(0, 30, (k, n)), A @ A.transpose(0, 2, 1) + np.eye(n),
            np.r_[0.0, rng.uniform(0, 2, k - 1)], model, bias, rng.uniform(0, 9, (k, 3)),
            rng.uniform(0.5, 150, k))
    return all(a.shape == b.shape and a.tobytes() == b.tobytes()
               for a, b in zip(predict(*args), _compiled_predict(*args), strict=True))


class IMMBank:
    """M-mode IMM over many tracks with the interface of :class:`~pipeline.kalman.KalmanBank`
    (``x``, ``P``, ``t`` are the mixture's; ``mu`` (N, M) the mode probabilities).

    Row ``k`` of the bank is rows ``k·M … k·M + M − 1`` of ``inner``, one per mode."""

    def __init__(self, modes: IMMModes | None = None, tolerance: float = 1e-9,
                 strict: bool = False, bias: GaussMarkovBias | None = None,
                 max_lag: float = 0.0, colour: CorrelatedRangeError | None = None,
                 analysis: CorrelatedRangeError | None = None):
        self.modes = modes or IMMModes()
        s0 = self.modes.sigma_a[0]
        self._scale = (np.asarray(self.modes.sigma_a, float) / s0) ** 2
        self.inner = KalmanBank(ConstantVelocity(s0), tolerance, strict, bias, max_lag, colour,
                                analysis)
        self.mu = np.zeros((0, self.modes.m))
        # Λ = V diag(d) V⁻¹ (the chain is reversible, so d is real): Π(Δ) for many Δ at once
        d, V = np.linalg.eig(self.modes.generator())
        self._eig = tuple(np.ascontiguousarray(a.real) for a in (d, V, np.linalg.inv(V)))
        self._own_t = np.zeros(0)
        self._own_v = np.zeros((0, 3))
        # constants read on every call: the mode count, the following modes, a track's rows
        self._m = self.modes.m
        self._followers = self.modes.followers
        self._follow = bool(self._followers.any())
        self._offsets = np.arange(self._m)

    def observe_own(self, t: float, velocity: np.ndarray) -> None:
        """The observer's velocity [m/s] at ``t`` [s] (its navigation solution): the known
        input of the modes that follow the observer. Between samples it is interpolated
        linearly, after the last one held. Kept only when a mode follows the observer."""
        if not self._follow:
            return
        if self._own_t.size and t <= self._own_t[-1]:
            self._own_v[-1] = velocity
            return
        self._own_t = np.append(self._own_t[-63:], t)
        self._own_v = np.vstack([self._own_v[-63:], velocity])

    def _own_dv(self, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
        """The observer's velocity change (K, 3) over the intervals [t0, t1] (K,)."""
        if self._own_t.size < 2:
            return np.zeros((t0.size, 3))
        return np.stack([np.interp(t1, self._own_t, self._own_v[:, k])
                         - np.interp(t0, self._own_t, self._own_v[:, k]) for k in range(3)], 1)

    def _with_input(self, i: np.ndarray, t1: np.ndarray, dt: np.ndarray, x0: np.ndarray):
        """Mixed states ``x0`` (K·M, n) of tracks ``i`` with the observer's velocity change
        over [t, t1] applied to the following modes as a pre-shift: ``v += Δv``,
        ``p −= Δv·dt/2``, so the CV prediction gives ``p + v dt + Δv dt/2`` (a constant
        acceleration over the interval) and ``v + Δv``."""
        if not self._follow or not i.size:
            return x0
        dv = self._own_dv(t1 - dt, t1)  # (K, 3)
        x0 = self._modal(x0.copy())
        f = self._followers
        x0[:, f, 3:6] += dv[:, None, :]
        x0[:, f, 0:3] -= (dv * (dt / 2)[:, None])[:, None, :]
        return x0.reshape(-1, self.dim)

    # -- the KalmanBank interface ---------------------------------------------------------------
    @property
    def bias(self) -> GaussMarkovBias | None:
        return self.inner.bias

    @property
    def dim(self) -> int:
        return self.inner.dim

    @property
    def colour(self) -> CorrelatedRangeError | None:
        return self.inner.colour

    @property
    def colour_var(self) -> np.ndarray:
        return self.inner.colour_var[::self._m]

    @property
    def analysis(self):
        """The inner bank's :class:`~pipeline.error_analysis.ErrorAnalysis` (one row per mode),
        or None."""
        return self.inner.analysis

    def set_analysis_var(self, idx, var, tau=None) -> None:
        """As :meth:`KalmanBank.set_analysis_var`, for every mode of rows ``idx``."""
        idx = np.asarray(idx, np.intp)
        var = np.repeat(np.asarray(var, float).reshape(idx.size, -1), self._m, axis=0)
        tau = None if tau is None else np.repeat(np.asarray(tau, float).reshape(idx.size, -1),
                                                 self._m, axis=0)
        self.inner.set_analysis_var(self._rows(idx), var, tau)

    @property
    def colour_tau(self) -> np.ndarray:
        return self.inner.colour_tau[::self._m]

    def set_colour_var(self, idx, var, tau=None) -> None:
        """The VD error states' stationary variances (and with ``tau`` correlation times) of
        rows ``idx`` (every mode), as :meth:`KalmanBank.set_colour_var` takes them."""
        idx = np.asarray(idx, np.intp)
        var = np.asarray(var, float)
        if var.ndim == 0:
            var = np.full(idx.size, var)
        tau = None if tau is None else np.repeat(np.asarray(tau, float).reshape(idx.size, -1),
                                                 self._m, axis=0)
        self.inner.set_colour_var(self._rows(idx), np.repeat(var, self._m, axis=0), tau)

    @property
    def late(self) -> int:
        return self.inner.late

    @property
    def rejected(self) -> int:
        return self.inner.rejected

    @property
    def bias_var(self) -> np.ndarray:
        return self.inner.bias_var[::self._m]

    @property
    def t(self) -> np.ndarray:
        return self.inner.t[::self._m]

    @property
    def x(self) -> np.ndarray:
        return _mixture(self.mu, self.inner.x, None)[0]

    @property
    def P(self) -> np.ndarray:
        return self.estimate()[1]

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """The mixture's ``(x, P)`` of every row, computed once."""
        return _mixture(self.mu, self.inner.x, self.inner.P)

    def error_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`KalmanBank.error_estimate`: the mixture of the modes' analysis
        covariances (the same weights and spread of the means), else :meth:`estimate`."""
        a = self.analysis
        if a is None:
            return self.estimate()
        return _mixture(self.mu, pad_columns(self.inner.x, a.dim), a.P)

    def __len__(self) -> int:
        return self.mu.shape[0]

    def add(self, x0, P0, t0, bias_var=None, colour_var=None, colour_cross=None,
            colour_tau=None, analysis_P0=None, analysis_var=None, analysis_cross=None,
            analysis_tau=None) -> None:
        """Append tracks (as :meth:`KalmanBank.add`); every mode starts at ``x0``, ``P0``,
        the mode probabilities at the chain's stationary ones."""
        m = self._m
        x0 = np.asarray(x0, float)
        k = x0.shape[0] if x0.ndim == 2 else 0
        def rep(a):
            return None if a is None else np.repeat(np.asarray(a, float), m, axis=0)

        self.inner.add(rep(x0), rep(P0), rep(np.atleast_1d(np.asarray(t0, float))),
                       rep(bias_var), np.tile(self._scale, k), rep(colour_var),
                       rep(colour_cross), rep(colour_tau), rep(analysis_P0), rep(analysis_var),
                       rep(analysis_cross), rep(analysis_tau))
        self.mu = np.concatenate([self.mu, np.tile(self.modes.stationary(), (k, 1))])

    @classmethod
    def add_many(cls, banks, counts, x0, P0, t0, bias_var=None) -> None:
        """``banks[k].add`` of the ``counts[k]`` consecutive rows of ``x0``, ``P0``, ``t0``
        and ``bias_var`` for every bank at once (:meth:`KalmanBank.add_many` of their inner
        banks); the banks must share one mode set."""
        _check_alike("add_many", banks, counts)
        b0 = banks[0]
        if any(b.modes != b0.modes for b in banks):
            raise InputError("add_many: the banks have different mode sets")
        m = b0._m

        def rep(a):
            return None if a is None else np.repeat(np.asarray(a, float), m, axis=0)

        KalmanBank.add_many([b.inner for b in banks], [int(c) * m for c in counts], rep(x0),
                            rep(P0), rep(np.atleast_1d(np.asarray(t0, float))), rep(bias_var),
                            np.tile(b0._scale, int(sum(counts))))
        for b, c in zip(banks, counts, strict=True):
            b.mu = np.concatenate([b.mu, np.tile(b.modes.stationary(), (int(c), 1))])

    def remove(self, keep: np.ndarray) -> None:
        self.inner.remove(np.repeat(np.asarray(keep, bool), self._m))
        self.mu = self.mu[keep]

    def reset_bias(self, idx, bias_var) -> None:
        idx = np.asarray(idx, np.intp)
        self.inner.reset_bias(self._rows(idx), np.repeat(
            np.asarray(bias_var, float).reshape(idx.size, 3), self._m, axis=0))

    def add_frame_noise(self, D: np.ndarray) -> None:
        self.inner.add_frame_noise(D)

    def predicted(self, idx, t):
        """The mixture's predicted ``(x, P)`` of rows ``idx`` at ``t`` [s]; bank unchanged."""
        c, xp, Pp = self._predicted_modes(idx, t)[:3]
        return _mixture(c, xp, Pp)

    def predicted_error(self, idx, t) -> tuple[np.ndarray, np.ndarray]:
        """The mixture's predicted ``(x, Pa)`` of rows ``idx`` at ``t`` [s] with the analysis
        covariance (bank unchanged; :meth:`KalmanBank.predicted_error`)."""
        c, xp, _, rows, dt = self._predicted_modes(idx, t)
        idx = np.asarray(idx, np.intp)
        Pa = self.inner.predict_analysis(rows, np.repeat(dt, self._m),
                                         self._mixed_analysis(idx, dt))
        return _mixture(c, pad_columns(xp, self.analysis.dim), Pa)

    def _predicted_modes(self, idx, t):
        """``(c̄, x, P, inner rows, Δ)``: every mode of rows ``idx`` mixed and predicted to
        ``t`` [s] (bank unchanged)."""
        idx = np.asarray(idx, np.intp)
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        dt = np.maximum(t - self.t[idx], 0.0)
        c, x0, P0 = self._mixed(idx, dt)
        x0 = self._with_input(idx, t, dt, x0)
        rows = self._rows(idx)
        xp, Pp = self._predict_rows(rows, np.repeat(dt, self._m), x0, P0)
        return c, xp, Pp, rows, dt

    def predict_to(self, idx, t) -> np.ndarray:
        """Advance rows ``idx`` to ``t`` [s] (mix, predict each mode, μ ← c̄); returns the
        mask of rows advanced."""
        idx = np.asarray(idx, np.intp)
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        ok, _ = self.inner._in_order(idx * self._m, t)
        i, ti = idx[ok], t[ok]
        dt = np.maximum(ti - self.t[i], 0.0)
        c, x0, P0 = self._mixed(i, dt)
        x0 = self._with_input(i, ti, dt, x0)
        rows = self._rows(i)
        dtr = np.repeat(dt, self._m)
        Pa = (None if self.analysis is None
              else self.inner.predict_analysis(rows, dtr, self._mixed_analysis(i, dt)))
        xp, Pp = self._predict_rows(rows, dtr, x0, P0)
        self.inner.commit(rows, np.repeat(ti, self._m), xp, Pp, Pa)
        self.mu[i] = c
        return ok

    def update(self, idx, t, z, R, H: np.ndarray, check: bool = True,
               model=None) -> np.ndarray:
        """Predict rows ``idx`` to ``t`` and update them with ``z``, ``R``, ``H`` (as
        :meth:`KalmanBank.update`: distinct rows, ``model`` for the analysis); returns the
        accepted mask."""
        if check:
            idx, t, z, R = self.inner._validate(self._rows_first(idx), t, z, R, H, True)
            idx = idx // self._m
        idx = np.asarray(idx, np.intp)
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        return self._fuse(idx, t, np.asarray(z, float), np.asarray(R, float), H,
                          model=model)[0]

    def update_gated(self, idx, t, z, R, H: np.ndarray, gate: float, gate_dims: int = 3,
                     check: bool = True, model=None):
        """As :meth:`KalmanBank.update_gated`, the gate on the mixture (module docstring)."""
        if check:
            idx, t, z, R = self.inner._validate(self._rows_first(idx), t, z, R, H, False)
            idx = idx // self._m
            gate = check_positive("gate", gate)
        idx = np.asarray(idx, np.intp)
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        z, R = np.asarray(z, float), np.asarray(R, float)
        return fuse_in_rounds(self._fuse, idx, t, z, R, H, gate, gate_dims, model)

    # -- the IMM cycle ----------------------------------------------------------------------
    def _rows(self, idx: np.ndarray) -> np.ndarray:
        return (idx[:, None] * self._m + self._offsets).ravel()

    def _rows_first(self, idx) -> np.ndarray:
        idx = np.asarray(idx)
        if idx.ndim != 1 or (idx.size and (not np.issubdtype(idx.dtype, np.integer) or
                                           idx.min() < 0 or idx.max() >= len(self))):
            raise InputError(f"idx: expected row indices in [0, {len(self)}), got {idx!r}")
        return idx.astype(np.intp) * self._m

    def _modal(self, a: np.ndarray) -> np.ndarray:
        return a.reshape(-1, self._m, *a.shape[1:])

    def transition(self, dt: np.ndarray) -> np.ndarray:
        """Π(Δ) (N, M, M) for intervals ``dt`` (N,) [s]: ``V diag(e^{dΔ}) V⁻¹`` from the
        generator's eigendecomposition (:meth:`IMMModes.transition` is the same by expm)."""
        d, V, Vi = self._eig
        return np.einsum("ij,nj,jk->nik", V, np.exp(np.outer(dt, d)), Vi)

    def _mixed(self, i: np.ndarray, dt: np.ndarray):
        """``(c̄ (K, M), x0 (K·M, n), P0 (K·M, n, n))``: the predicted mode probabilities and
        the mixed initial conditions of rows ``i`` for intervals ``dt`` (K,) (module
        docstring; one compiled pass that reads the rows in place)."""
        d, V, Vi = self._eig
        e = np.exp(np.outer(dt, d))  # numpy's exp, as in :meth:`transition`
        inner = self.inner
        return _mix_kernel(self.mu, e, V, Vi, inner.x, inner.P, i)

    def _mixed_analysis(self, i: np.ndarray, dt: np.ndarray) -> np.ndarray:
        """The analysis covariances (K·M, na, na) mixed as :meth:`_mixed` mixes the modes'
        states: the same weights, the spread of the same means."""
        d, V, Vi = self._eig
        a = self.analysis
        e = np.exp(np.outer(dt, d))
        return _mix_kernel(self.mu, e, V, Vi, pad_columns(self.inner.x, a.dim), a.P, i)[2]

    def _predict_rows(self, rows, dt, x0, P0):
        """The CV prediction of the mixed states ``x0``, ``P0`` of inner rows ``rows``."""
        inner = self.inner
        if self._compiled():
            return _compiled_predict(x0, P0, dt, inner.model, inner.bias, inner.bias_var[rows],
                                     inner.q_scale[rows])
        return predict(x0, P0, dt, inner.model, inner.bias, inner.bias_var[rows],
                       inner.q_scale[rows], inner.colour, inner.colour_var[rows],
                       inner.colour_tau[rows])

    def _compiled(self) -> bool:
        """Whether the CV prediction runs compiled (:func:`_compiled_predict`): no VD error
        states, and the kernel agrees with :func:`pipeline.kalman.predict`."""
        inner = self.inner
        return (inner.colour is None and type(inner.model) is ConstantVelocity
                and _compiled_predict_agrees(inner.model, inner.bias))

    def _updated(self, rows, t, x0, P0, z, R, H, late):
        """:meth:`KalmanBank.updated` of inner rows ``rows`` started from the mixed states
        ``x0``, ``P0`` instead of the rows' own (the same steps, the prediction compiled)."""
        inner = self.inner
        xp, Pp = self._predict_rows(rows, np.maximum(t - inner.t[rows], 0.0), x0, P0)
        Hi = H
        if late.any():
            Hi = (H if H.ndim == 3 else np.broadcast_to(H, (rows.size, *H.shape))).copy()
            R = R.copy()
            r = rows[late]
            Hi[late], R[late] = inner._retrodicted(r, inner.t[r] - t[late], R[late], Hi[late])
        return update(xp, Pp, z, R, Hi, with_gain=self.analysis is not None)

    def _fuse(self, idx, t, z, R, H, gate=None, gate_dims=3, model=None):
        """One round (distinct tracks): mix, mode-matched update, gate on the mixture, mode
        probabilities from the likelihoods."""
        m, inner = self._m, self.inner
        ok, late = inner._in_order(idx * m, t, inner.max_lag)
        i, ti = idx[ok], t[ok]
        dt = np.maximum(ti - self.t[i], 0.0)
        c, x0, P0 = self._mixed(i, dt)
        x0 = self._with_input(i, ti, dt, x0)
        rows = self._rows(i)

        def rep(a):
            return np.repeat(a, m, axis=0)

        Hr = H if H.ndim == 2 else rep(H[ok])
        args = rep(ti), rep(z[ok]), rep(R[ok]), Hr, rep(late[ok])
        saved = None
        mo = None if model is None else (rep(model[0][ok]), rep(model[1][ok]))
        Pa0 = None if self.analysis is None else self._mixed_analysis(i, dt)
        if self._compiled():
            xu, Pu, nu, S, *K = self._updated(rows, args[0], x0, P0, *args[1:])
            Pa = (None if Pa0 is None
                  else inner.updated_analysis(rows, args[0], K[0], Hr, args[2], args[4], mo, Pa0))
        else:
            # the inner update starts from the mixed states; a gated row gets its own back below
            saved = None if gate is None else (inner.x[rows], inner.P[rows])
            inner.x[rows], inner.P[rows] = x0, P0
            xu, Pu, nu, S, Pa = inner.updated(rows, *args, model=mo, Pa=Pa0)
        if gate is None:
            keep = np.ones(i.size, bool)
        else:
            # ẑ_j − z = −ν_j: the mixture's ẑ − z and spread need only the differences
            zm, Sm = _mixture(c, -nu, S)
            keep = nis(-zm, Sm, gate_dims) <= gate
        logl = -0.5 * (nis(nu, S) + np.linalg.slogdet(S)[1]).reshape(-1, m)
        logl -= logl.max(axis=1, keepdims=True)
        post = c * np.exp(logl)
        post /= post.sum(axis=1, keepdims=True)
        # a mode never becomes impossible: μ_j = 0 would leave its mixing weights 0/0
        post = np.maximum(post, MU_FLOOR)
        post /= post.sum(axis=1, keepdims=True)
        if keep.all():
            inner.commit(rows, rep(ti), xu, Pu, Pa)
            self.mu[i] = post
        else:
            kr = self._rows(i[keep])
            keep_rows = rep(keep)
            inner.commit(kr, rep(ti[keep]), xu[keep_rows], Pu[keep_rows],
                         None if Pa is None else Pa[keep_rows])
            self.mu[i[keep]] = post[keep]
            if saved is not None:
                gone = ~keep_rows
                inner.x[rows[gone]], inner.P[rows[gone]] = saved[0][gone], saved[1][gone]
        accepted = np.zeros(idx.shape, bool)
        gated = np.zeros(idx.shape, bool)
        accepted[np.flatnonzero(ok)[keep]] = True
        gated[np.flatnonzero(ok)[~keep]] = True
        return accepted, gated
