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
it together. Late measurements are retrodicted per mode as in the inner bank.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.linalg import expm

from ._checks import check_positive
from .errors import InputError
from .kalman import (
    ConstantVelocity,
    CorrelatedRangeError,
    GaussMarkovBias,
    KalmanBank,
    fuse_in_rounds,
    nis,
    predict,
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
    """Moment-matched mixture of weights ``w`` (N, M) over ``x`` (N, M, n), ``P`` (N, M, n, n)
    (None: the mean only)."""
    xm = np.einsum("nj,nji->ni", w, x)
    if P is None:
        return xm, None
    d = x - xm[:, None, :]
    Pm = np.einsum("nj,njab->nab", w, P + d[..., :, None] * d[..., None, :])
    return xm, Pm


class IMMBank:
    """M-mode IMM over many tracks with the interface of :class:`~pipeline.kalman.KalmanBank`
    (``x``, ``P``, ``t`` are the mixture's; ``mu`` (N, M) the mode probabilities).

    Row ``k`` of the bank is rows ``k·M … k·M + M − 1`` of ``inner``, one per mode."""

    def __init__(self, modes: IMMModes | None = None, tolerance: float = 1e-9,
                 strict: bool = False, bias: GaussMarkovBias | None = None,
                 max_lag: float = 0.0, colour: CorrelatedRangeError | None = None):
        self.modes = modes or IMMModes()
        s0 = self.modes.sigma_a[0]
        self._scale = (np.asarray(self.modes.sigma_a, float) / s0) ** 2
        self.inner = KalmanBank(ConstantVelocity(s0), tolerance, strict, bias, max_lag, colour)
        self.mu = np.zeros((0, self.modes.m))
        # Λ = V diag(d) V⁻¹ (the chain is reversible, so d is real): Π(Δ) for many Δ at once
        d, V = np.linalg.eig(self.modes.generator())
        self._eig = (d.real, V.real, np.linalg.inv(V).real)
        self._own_t = np.zeros(0)
        self._own_v = np.zeros((0, 3))

    def observe_own(self, t: float, velocity: np.ndarray) -> None:
        """The observer's velocity [m/s] at ``t`` [s] (its navigation solution): the known
        input of the modes that follow the observer. Between samples it is interpolated
        linearly, after the last one held. Kept only when a mode follows the observer."""
        if not self.modes.followers.any():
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
        if not self.modes.followers.any() or not i.size:
            return x0
        dv = self._own_dv(t1 - dt, t1)  # (K, 3)
        x0 = self._modal(x0.copy())
        f = self.modes.followers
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
        return self.inner.colour_var[::self.modes.m]

    def set_colour_var(self, idx, var) -> None:
        """The range-error stationary variance of rows ``idx`` (every mode)."""
        self.inner.colour_var[self._rows(np.asarray(idx, np.intp))] = np.repeat(var,
                                                                                self.modes.m)

    @property
    def late(self) -> int:
        return self.inner.late

    @property
    def rejected(self) -> int:
        return self.inner.rejected

    @property
    def bias_var(self) -> np.ndarray:
        return self.inner.bias_var[::self.modes.m]

    @property
    def t(self) -> np.ndarray:
        return self.inner.t[::self.modes.m]

    @property
    def x(self) -> np.ndarray:
        return _mixture(self.mu, self._modal(self.inner.x), None)[0]

    @property
    def P(self) -> np.ndarray:
        return self.estimate()[1]

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """The mixture's ``(x, P)`` of every row, computed once."""
        return _mixture(self.mu, self._modal(self.inner.x), self._modal(self.inner.P))

    def __len__(self) -> int:
        return self.mu.shape[0]

    def add(self, x0, P0, t0, bias_var=None, colour_var=None, colour_cross=None) -> None:
        """Append tracks (as :meth:`KalmanBank.add`); every mode starts at ``x0``, ``P0``,
        the mode probabilities at the chain's stationary ones."""
        m = self.modes.m
        x0 = np.asarray(x0, float)
        k = x0.shape[0] if x0.ndim == 2 else 0
        def rep(a):
            return None if a is None else np.repeat(np.asarray(a, float), m, axis=0)

        self.inner.add(rep(x0), rep(P0), rep(np.atleast_1d(np.asarray(t0, float))),
                       rep(bias_var), np.tile(self._scale, k), rep(colour_var),
                       rep(colour_cross))
        self.mu = np.concatenate([self.mu, np.tile(self.modes.stationary(), (k, 1))])

    def remove(self, keep: np.ndarray) -> None:
        self.inner.remove(np.repeat(np.asarray(keep, bool), self.modes.m))
        self.mu = self.mu[keep]

    def reset_bias(self, idx, bias_var) -> None:
        idx = np.asarray(idx, np.intp)
        self.inner.reset_bias(self._rows(idx), np.repeat(
            np.asarray(bias_var, float).reshape(idx.size, 3), self.modes.m, axis=0))

    def add_frame_noise(self, D: np.ndarray) -> None:
        self.inner.add_frame_noise(D)

    def predicted(self, idx, t):
        """The mixture's predicted ``(x, P)`` of rows ``idx`` at ``t`` [s]; bank unchanged."""
        idx = np.asarray(idx, np.intp)
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        dt = np.maximum(t - self.t[idx], 0.0)
        c, x0, P0 = self._mixed(idx, dt)
        x0 = self._with_input(idx, t, dt, x0)
        rows = self._rows(idx)
        xp, Pp = self._predict_rows(rows, np.repeat(dt, self.modes.m), x0, P0)
        return _mixture(c, self._modal(xp), self._modal(Pp))

    def predict_to(self, idx, t) -> np.ndarray:
        """Advance rows ``idx`` to ``t`` [s] (mix, predict each mode, μ ← c̄); returns the
        mask of rows advanced."""
        idx = np.asarray(idx, np.intp)
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        ok, _ = self.inner._in_order(idx * self.modes.m, t)
        i, ti = idx[ok], t[ok]
        dt = np.maximum(ti - self.t[i], 0.0)
        c, x0, P0 = self._mixed(i, dt)
        x0 = self._with_input(i, ti, dt, x0)
        rows = self._rows(i)
        xp, Pp = self._predict_rows(rows, np.repeat(dt, self.modes.m), x0, P0)
        self.inner.commit(rows, np.repeat(ti, self.modes.m), xp, Pp)
        self.mu[i] = c
        return ok

    def update(self, idx, t, z, R, H: np.ndarray, check: bool = True) -> np.ndarray:
        """Predict rows ``idx`` to ``t`` and update them with ``z``, ``R``, ``H`` (as
        :meth:`KalmanBank.update`: distinct rows); returns the accepted mask."""
        if check:
            idx, t, z, R = self.inner._validate(self._rows_first(idx), t, z, R, H, True)
            idx = idx // self.modes.m
        idx = np.asarray(idx, np.intp)
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        return self._fuse(idx, t, np.asarray(z, float), np.asarray(R, float), H)[0]

    def update_gated(self, idx, t, z, R, H: np.ndarray, gate: float, gate_dims: int = 3,
                     check: bool = True):
        """As :meth:`KalmanBank.update_gated`, the gate on the mixture (module docstring)."""
        if check:
            idx, t, z, R = self.inner._validate(self._rows_first(idx), t, z, R, H, False)
            idx = idx // self.modes.m
            gate = check_positive("gate", gate)
        idx = np.asarray(idx, np.intp)
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        z, R = np.asarray(z, float), np.asarray(R, float)
        return fuse_in_rounds(self._fuse, idx, t, z, R, H, gate, gate_dims)

    # -- the IMM cycle ----------------------------------------------------------------------
    def _rows(self, idx: np.ndarray) -> np.ndarray:
        m = self.modes.m
        return (idx[:, None] * m + np.arange(m)).ravel()

    def _rows_first(self, idx) -> np.ndarray:
        idx = np.asarray(idx)
        if idx.ndim != 1 or (idx.size and (not np.issubdtype(idx.dtype, np.integer) or
                                           idx.min() < 0 or idx.max() >= len(self))):
            raise InputError(f"idx: expected row indices in [0, {len(self)}), got {idx!r}")
        return idx.astype(np.intp) * self.modes.m

    def _modal(self, a: np.ndarray) -> np.ndarray:
        return a.reshape(-1, self.modes.m, *a.shape[1:])

    def transition(self, dt: np.ndarray) -> np.ndarray:
        """Π(Δ) (N, M, M) for intervals ``dt`` (N,) [s]: ``V diag(e^{dΔ}) V⁻¹`` from the
        generator's eigendecomposition (:meth:`IMMModes.transition` is the same by expm)."""
        d, V, Vi = self._eig
        return np.einsum("ij,nj,jk->nik", V, np.exp(np.outer(dt, d)), Vi)

    def _mixed(self, i: np.ndarray, dt: np.ndarray):
        """``(c̄ (K, M), x0 (K·M, n), P0 (K·M, n, n))``: the predicted mode probabilities and
        the mixed initial conditions of rows ``i`` for intervals ``dt`` (K,)."""
        mu = self.mu[i]
        pi = self.transition(dt)
        c = np.einsum("ki,kij->kj", mu, pi)
        w = pi * mu[:, :, None] / np.maximum(c, 1e-300)[:, None, :]  # μ_{i|j}: (K, from, to)
        x = self._modal(self.inner.x[self._rows(i)])
        P = self._modal(self.inner.P[self._rows(i)])
        x0 = np.einsum("kij,kia->kja", w, x)
        d = x[:, :, None, :] - x0[:, None, :, :]  # (K, from, to, n)
        P0 = np.einsum("kij,kijab->kjab", w, P[:, :, None] + d[..., :, None] * d[..., None, :])
        n = self.dim
        return c, x0.reshape(-1, n), P0.reshape(-1, n, n)

    def _predict_rows(self, rows, dt, x0, P0):
        inner = self.inner
        return predict(x0, P0, dt, inner.model, inner.bias, inner.bias_var[rows],
                       inner.q_scale[rows], inner.colour, inner.colour_var[rows])

    def _fuse(self, idx, t, z, R, H, gate=None, gate_dims=3):
        """One round (distinct tracks): mix, mode-matched update, gate on the mixture, mode
        probabilities from the likelihoods."""
        m, inner = self.modes.m, self.inner
        ok, late = inner._in_order(idx * m, t, inner.max_lag)
        i, ti = idx[ok], t[ok]
        dt = np.maximum(ti - self.t[i], 0.0)
        c, x0, P0 = self._mixed(i, dt)
        x0 = self._with_input(i, ti, dt, x0)
        rows = self._rows(i)
        saved = inner.x[rows], inner.P[rows]
        inner.x[rows], inner.P[rows] = x0, P0  # the mixed states, then the inner update
        def rep(a):
            return np.repeat(a, m, axis=0)

        Hr = H if H.ndim == 2 else rep(H[ok])
        xu, Pu, nu, S = inner.updated(rows, rep(ti), rep(z[ok]), rep(R[ok]), Hr, rep(late[ok]))
        inner.x[rows], inner.P[rows] = saved
        nu, S = self._modal(nu), self._modal(S)
        if gate is None:
            keep = np.ones(i.size, bool)
        else:
            zh = -nu  # ẑ_j − z: the mixture's ẑ − z and spread need only the differences
            zm, Sm = _mixture(c, zh, S)
            keep = nis(-zm, Sm, gate_dims) <= gate
        logl = -0.5 * (nis(nu.reshape(-1, nu.shape[-1]), S.reshape(-1, *S.shape[-2:]))
                       + np.linalg.slogdet(S.reshape(-1, *S.shape[-2:]))[1]).reshape(-1, m)
        logl -= logl.max(axis=1, keepdims=True)
        post = c * np.exp(logl)
        post /= post.sum(axis=1, keepdims=True)
        # a mode never becomes impossible: μ_j = 0 would leave its mixing weights 0/0
        post = np.maximum(post, MU_FLOOR)
        post /= post.sum(axis=1, keepdims=True)
        kr = self._rows(i[keep])
        keep_rows = np.repeat(keep, m)
        inner.commit(kr, np.repeat(ti[keep], m), xu[keep_rows], Pu[keep_rows])
        self.mu[i[keep]] = post[keep]
        accepted = np.zeros(idx.shape, bool)
        gated = np.zeros(idx.shape, bool)
        accepted[np.flatnonzero(ok)[keep]] = True
        gated[np.flatnonzero(ok)[~keep]] = True
        return accepted, gated
