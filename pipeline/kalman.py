r"""Batched constant-velocity Kalman filter (paper §III-C), one row per track.

State ``x = [p_E, p_N, p_U, v_E, v_N, v_U]`` in world ENU [m, m/s], covariance ``P`` (6×6).
The maths is filterpy's ``KalmanFilter`` (the reference in the tests), vectorised over N tracks:

predict (per-track interval ``dt`` [s])::

    F = [[I, dt·I], [0, I]],   x ← F x,   P ← F P Fᵀ + Q(dt)
    Q(dt) = σ_a² [[dt⁴/4·I, dt³/2·I], [dt³/2·I, dt²·I]]   (filterpy ``Q_discrete_white_noise``,
            dim=2, block_size=3: piecewise-constant white acceleration of std σ_a [m/s²])

update with ``z = H x + v``, ``v ~ N(0, R)``::

    ν = z − H x,   S = H P Hᵀ + R,   K = P Hᵀ S⁻¹,   x ← x + K ν,
    P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ          (Joseph form, as filterpy)

:class:`KalmanBank` keeps x, P and the time of each track's state and rejects out-of-order
measurements (time earlier than the state's time by more than ``tolerance``): by default it
counts them in ``rejected`` and leaves the track untouched; with ``strict=True`` it raises
:class:`pipeline.errors.OutOfOrderError`. (A retrodiction step is not implemented.)
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._checks import as_float_array, check_covariance, check_positive
from .errors import InputError, OutOfOrderError

H_POSITION = np.hstack([np.eye(3), np.zeros((3, 3))])
"""Measurement matrix of a position measurement (VD converted point, beacon GNSS position)."""
H_STATE = np.eye(6)
"""Measurement matrix of a position + velocity measurement (beacon with speed and course)."""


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
        q = self.sigma_a**2
        blocks = np.stack([dt**4 / 4, dt**3 / 2, dt**3 / 2, dt**2], axis=1) * q  # (N, 4)
        # Q = [[a, b], [b, c]] ⊗ I₃
        return (blocks.reshape(-1, 2, 1, 2, 1) * np.eye(3)[None, None, :, None, :]).reshape(
            -1, 6, 6)


def predict(x: np.ndarray, P: np.ndarray, dt: np.ndarray, model: ConstantVelocity):
    """Predict states ``x`` (N, 6) and covariances ``P`` (N, 6, 6) by ``dt`` (N,) [s] ≥ 0."""
    # CV structure: x_p += dt·x_v (= F x)
    dt = np.asarray(dt, float)
    x = x.copy()
    x[:, :3] += dt[:, None] * x[:, 3:]
    # F P Fᵀ by blocks, F = [[I, dt I], [0, I]]:
    # Ppp + dt(Ppv + Pvp) + dt² Pvv,  Ppv + dt Pvv,  Pvp + dt Pvv,  Pvv
    d = dt[:, None, None]
    Pn = P.copy()
    Pvv = P[:, 3:, 3:]
    Pn[:, :3, 3:] += d * Pvv
    Pn[:, 3:, :3] += d * Pvv
    Pn[:, :3, :3] += d * (P[:, :3, 3:] + P[:, 3:, :3]) + d**2 * Pvv
    return x, Pn + model.noise(dt)


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, H: np.ndarray):
    """Kalman update of N tracks with measurements ``z`` (N, m) of covariance ``R`` (N, m, m).

    ``H`` (m, 6) is shared. Returns ``(x, P, nu, S)``: updated state (N, 6) and covariance
    (N, 6, 6), innovation ν (N, m) and its covariance S (N, m, m) (for gating and NIS).
    """
    nu = z - np.einsum("ij,nj->ni", H, x)  # not x @ H.T: a 2-D BLAS call stalls when busy
    HP = H @ P  # (N, m, 6)
    S = HP @ H.T + R
    K = np.swapaxes(np.linalg.solve(S, HP), 1, 2)  # P Hᵀ S⁻¹, S symmetric
    x = x + np.einsum("nij,nj->ni", K, nu)
    IKH = np.eye(6) - K @ H
    P = IKH @ P @ np.swapaxes(IKH, 1, 2) + K @ R @ np.swapaxes(K, 1, 2)
    return x, P, nu, S


class KalmanBank:
    """States of many tracks, each with its own time; predict and update subsets by index.

    ``x`` (N, 6) [m, m/s], ``P`` (N, 6, 6), ``t`` (N,) [s]. Rows are added with :meth:`add` and
    removed with :meth:`remove`; indices are row positions (the mapper keeps its own ids).
    """

    def __init__(self, model: ConstantVelocity | None = None, tolerance: float = 1e-9,
                 strict: bool = False):
        self.model = model or ConstantVelocity()
        self.tolerance = float(tolerance)
        self.strict = strict
        self.x = np.zeros((0, 6))
        self.P = np.zeros((0, 6, 6))
        self.t = np.zeros(0)
        self.rejected = 0  # out-of-order measurements dropped (non-strict mode)

    def __len__(self) -> int:
        return self.t.shape[0]

    def add(self, x0, P0, t0) -> None:
        """Append tracks: ``x0`` (M, 6), ``P0`` (M, 6, 6), ``t0`` (M,) [s]."""
        x0 = as_float_array("x0", x0, ndim=2)
        P0 = check_covariance("P0", P0, 6)
        t0 = np.atleast_1d(as_float_array("t0", t0))
        if x0.shape[1] != 6 or P0.shape != (x0.shape[0], 6, 6) or t0.shape != (x0.shape[0],):
            raise InputError(f"add: shapes x0 {x0.shape}, P0 {P0.shape}, t0 {t0.shape} differ")
        self.x = np.concatenate([self.x, x0])
        self.P = np.concatenate([self.P, P0])
        self.t = np.concatenate([self.t, t0])

    def remove(self, keep: np.ndarray) -> None:
        """Keep only rows where the boolean mask ``keep`` (N,) is true."""
        self.x, self.P, self.t = self.x[keep], self.P[keep], self.t[keep]

    def _in_order(self, idx: np.ndarray, t: np.ndarray) -> np.ndarray:
        late = t < self.t[idx] - self.tolerance
        if late.any():
            if self.strict:
                k = int(np.flatnonzero(late)[0])
                raise OutOfOrderError(
                    f"measurement at t={t[k]!r} s is older than track row {idx[k]} "
                    f"(state at t={self.t[idx[k]]!r} s)")
            self.rejected += int(late.sum())
        return ~late

    def predicted(self, idx: np.ndarray, t: float | np.ndarray):
        """Predicted ``(x, P)`` of rows ``idx`` at time(s) ``t`` [s] without changing the bank
        (rows whose state is newer than ``t`` are returned as they are)."""
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        dt = np.maximum(t - self.t[idx], 0.0)
        return predict(self.x[idx], self.P[idx], dt, self.model)

    def predict_to(self, idx: np.ndarray, t: float | np.ndarray) -> np.ndarray:
        """Advance rows ``idx`` to time(s) ``t`` [s]; returns the mask of rows advanced."""
        idx = np.asarray(idx, np.intp)
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        ok = self._in_order(idx, t)
        i, ti = idx[ok], t[ok]
        dt = np.maximum(ti - self.t[i], 0.0)
        self.x[i], self.P[i] = predict(self.x[i], self.P[i], dt, self.model)
        self.t[i] = np.maximum(ti, self.t[i])
        return ok

    def update_gated(self, idx, t, z, R, H: np.ndarray, gate: float, gate_dims: int = 3):
        """Like :meth:`update`, but a row whose normalised innovation squared over its first
        ``gate_dims`` measurement components exceeds ``gate`` is left as it is. Returns the
        masks ``(accepted, gated)`` (M,); out-of-order rows are in neither (counted in
        ``rejected``)."""
        idx = np.asarray(idx, np.intp)
        t = np.asarray(t, float)
        ok = self._in_order(idx, t)
        i, ti = idx[ok], t[ok]
        dt = np.maximum(ti - self.t[i], 0.0)
        xp, Pp = predict(self.x[i], self.P[i], dt, self.model)
        xu, Pu, nu, S = update(xp, Pp, z[ok], R[ok], H)
        g = gate_dims
        w = np.linalg.solve(S[:, :g, :g], nu[:, :g, None])[:, :, 0]
        nis = np.einsum("ni,ni->n", nu[:, :g], w)
        keep = nis <= gate
        self.x[i[keep]], self.P[i[keep]] = xu[keep], Pu[keep]
        self.t[i[keep]] = np.maximum(ti[keep], self.t[i[keep]])
        accepted = np.zeros(idx.shape, bool)
        gated = np.zeros(idx.shape, bool)
        accepted[np.flatnonzero(ok)[keep]] = True
        gated[np.flatnonzero(ok)[~keep]] = True
        return accepted, gated

    def update(self, idx, t, z, R, H: np.ndarray = H_POSITION, check: bool = True) -> np.ndarray:
        """Predict rows ``idx`` (M,) to times ``t`` (M,) [s] and update them with ``z`` (M, m),
        ``R`` (M, m, m); ``H`` (m, 6). Rows must be distinct. Returns the accepted mask (M,).
        ``check=False`` skips the input validation (for callers whose inputs are built valid)."""
        idx = np.asarray(idx, np.intp)
        m = H.shape[0]
        if check:
            z = as_float_array("z", z, ndim=2)
            R = check_covariance("R", R, m)
            t = np.broadcast_to(as_float_array("t", t), idx.shape)
            if z.shape != (idx.shape[0], m) or R.shape[0] != idx.shape[0]:
                raise InputError(
                    f"update: z {z.shape} / R {R.shape} do not fit {idx.shape[0]} rows")
            if len(np.unique(idx)) != len(idx):
                raise InputError("update: a track row appears twice in one batch")
        t = np.broadcast_to(np.asarray(t, float), idx.shape)
        ok = self.predict_to(idx, t)
        i = idx[ok]
        if i.size:
            self.x[i], self.P[i], _, _ = update(self.x[i], self.P[i], z[ok], R[ok], H)
        return ok
