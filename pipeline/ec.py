r"""Emergency communication (EC): who should hear a message, whom each method sends it to, scores.

Paper §IV-B: "the approaching neighbours behind are denoted as intended receivers". Our rule,
written once here (:func:`within_mask`, :func:`behind_mask`, :func:`approaching_mask`) and used
both vectorised over candidates (:func:`intended_mask`) and as the per-track predicates
:meth:`~pipeline.mapper.DPIMapper.select` takes (:func:`within`, :func:`behind`,
:func:`approaching`, :func:`all_of`): node j is an intended receiver of sender s iff

- **within**: ``|p_j − p_s| ≤ radius_m`` (3-D). The paper gives no radius; ``radius_m`` = 50 m
  is an assumption: at the 10–20 m/s closing speeds of the 5–20 m/s swarm it is a 2.5–5 s
  warning horizon, and it lies inside the VD reach (camera 80 m, radar 30 m), so a UAV can
  address its intended receivers from what it sees;
- **behind**: the horizontal bearing of j from s, measured from s's backward axis
  (heading + π; heading = atan2(v_y, v_x) of s's velocity in :func:`intended_mask`, the
  observer's ``heading`` in the predicate :func:`behind`), is within ``half_angle_rad``
  (π/2: the rear half plane);
- **approaching**: the range rate is negative, ``(p_j − p_s)·(v_j − v_s) < 0``.

Ground truth applies the rule to the true states at the message's generation time; the
feedback method applies it to the states its neighbours reported; DPI-Mapping applies it to its
tracks (:meth:`DPIMapper.select`).

Scores (paper's definitions, counted per (message, receiver)): RI = intended receivers that
received the message, RU = unintended ones that received it, NI = intended ones that did not.
Hit rate ``Hr = RI / (RI + NI)``, disturbance rate ``Dr = RU / (RU + RI)``.

Pure numpy; positions [m] and velocities [m/s] in one Cartesian frame (world ENU).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import numpy as np

from .errors import InputError
from .pids import ObserverState
from .tracks import Track


@dataclasses.dataclass(frozen=True)
class IntendedRule:
    """The intended-receiver rule (module docstring): ``radius_m`` [m] (assumption, 50 m) and
    ``half_angle_rad`` [rad] of the rear sector (π/2 = rear half plane, the mapper's default)."""

    radius_m: float = 50.0
    half_angle_rad: float = float(np.pi / 2)

    def __post_init__(self):
        if not (np.isfinite(self.radius_m) and self.radius_m > 0):
            raise InputError(f"EC radius_m must be > 0 m, got {self.radius_m!r}")
        if not 0 < self.half_angle_rad <= np.pi:
            raise InputError(f"EC half_angle_rad must be in (0, π], got {self.half_angle_rad!r}")


def intended_mask(sender_position, sender_velocity, positions, velocities,
                  rule: IntendedRule, distances=None) -> np.ndarray:
    """Boolean (k,): which of k candidates satisfy the rule for the sender.

    ``sender_position``, ``sender_velocity``: (3,) [m, m/s], or (k, 3) for one sender state
    per candidate; ``positions``, ``velocities``: (k, 3). A candidate at the sender's
    horizontal position is not behind it. The caller removes the sender itself from the
    candidates (or its zero offset makes it fail "behind").
    ``distances`` (k,) [m]: if given, the "within" test uses these (e.g. RSSI ranges) instead of
    the distances between the positions.
    """
    p = np.asarray(positions, float).reshape(-1, 3)
    v = np.asarray(velocities, float).reshape(-1, 3)
    if p.shape != v.shape:
        raise InputError(f"positions {p.shape} and velocities {v.shape} differ in shape")
    ps = np.asarray(sender_position, float)
    vs = np.asarray(sender_velocity, float)
    if ps.shape == (1, 3) and vs.shape == (1, 3):  # one sender as a row: every candidate's
        ps, vs = ps[0], vs[0]
    if ps.shape not in ((3,), p.shape) or vs.shape != ps.shape:
        raise InputError(f"sender state: (3,) or {p.shape} arrays, got {ps.shape} and "
                         f"{vs.shape}")
    vs = np.broadcast_to(vs, p.shape)
    d = p - ps
    if distances is None:
        dist = offset_lengths(d)
    else:
        dist = np.asarray(distances, float).reshape(-1)
        if dist.shape[0] != p.shape[0]:
            raise InputError(f"distances: {dist.shape[0]} values for {p.shape[0]} candidates")
    within = within_mask(dist, rule.radius_m)
    behind = behind_mask(d, np.arctan2(vs[:, 1], vs[:, 0]), rule.half_angle_rad)
    return within & behind & approaching_mask(d, v - vs)


# -- the rule's three tests, on k candidates' offsets d = p_j − p_s (k, 3) -------------------
def offset_lengths(d: np.ndarray) -> np.ndarray:
    """|d| (k,) [m] of offsets ``d`` (k, 3)."""
    return np.sqrt(np.einsum("ij,ij->i", d, d))


def within_mask(dist: np.ndarray, radius_m: float) -> np.ndarray:
    """**within**: distance (k,) [m] at most ``radius_m``."""
    return dist <= radius_m


def behind_mask(d: np.ndarray, heading: np.ndarray, half_angle_rad: float) -> np.ndarray:
    """**behind**: the horizontal bearing of offset ``d`` (k, 3) from the backward axis of
    ``heading`` (k,) [rad] (heading + π) is within ``half_angle_rad``; an offset with no
    horizontal part is not behind."""
    h = np.hypot(d[:, 0], d[:, 1])
    back = -np.stack([np.cos(heading), np.sin(heading)], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_b = np.where(h > 0, np.einsum("ij,ij->i", d[:, :2], back) / h, -2.0)
    return cos_b >= np.cos(half_angle_rad) - 1e-12


def approaching_mask(d: np.ndarray, dv: np.ndarray) -> np.ndarray:
    """**approaching**: negative range rate, ``d · dv < 0`` with ``dv = v_j − v_s`` (k, 3)."""
    return np.einsum("ij,ij->i", d, dv) < 0


# -- the same tests as predicates on one track (DPIMapper.select) ----------------------------
Predicate = Callable[[Track, ObserverState], bool]


def _offset(tr: Track, o: ObserverState) -> np.ndarray:
    return (tr.position - o.position)[None]


def within(distance: float) -> Predicate:
    """Neighbour within ``distance`` [m] of the observer (3-D)."""
    if not distance > 0:
        raise InputError(f"distance: must be > 0, got {distance!r}")
    return lambda tr, o: bool(within_mask(offset_lengths(_offset(tr, o)), distance)[0])


def behind(half_angle: float = np.pi / 2) -> Predicate:
    """Neighbour behind the observer: the horizontal bearing of the neighbour, measured from the
    observer's backward axis (its ``heading`` + π), is within ``half_angle`` [rad] (π/2 = the
    rear half plane)."""
    if not 0 < half_angle <= np.pi:
        raise InputError(f"half_angle: must be in (0, π], got {half_angle!r}")
    return lambda tr, o: bool(behind_mask(_offset(tr, o), np.array([o.heading]), half_angle)[0])


def approaching() -> Predicate:
    """Neighbour closing in: range rate (p − p_o)·(v − v_o) / |p − p_o| < 0."""
    return lambda tr, o: bool(approaching_mask(_offset(tr, o), (tr.velocity - o.velocity)[None])[0])


def all_of(*predicates: Predicate) -> Predicate:
    """Conjunction of predicates."""
    return lambda tr, o: all(p(tr, o) for p in predicates)


def intended_receivers(sender: int, positions, velocities, rule: IntendedRule) -> np.ndarray:
    """Ground truth: indices (sorted int array) of the nodes intended by ``sender``.

    ``positions``, ``velocities``: (n, 3) true states of every node [m, m/s].
    """
    p = np.asarray(positions, float)
    v = np.asarray(velocities, float)
    if not 0 <= sender < p.shape[0]:
        raise InputError(f"sender {sender!r} is not a node index in [0, {p.shape[0]})")
    mask = intended_mask(p[sender], v[sender], p, v, rule)
    mask[sender] = False
    return np.flatnonzero(mask)


@dataclasses.dataclass
class ECCounts:
    """Totals over messages: ``ri``, ``ru``, ``ni`` (see the module docstring) and the latency
    samples [s] of every (message, intended receiver) reception."""

    ri: int = 0
    ru: int = 0
    ni: int = 0
    messages: int = 0
    latencies_s: list[float] = dataclasses.field(default_factory=list)

    def add(self, intended, received: dict[int, float], t_generated: float) -> None:
        """Score one message: ``intended`` node indices, ``received`` {node: first reception
        time [s]}, generated at ``t_generated`` [s]."""
        want = {int(i) for i in intended}
        got = set(received)
        hit = want & got
        self.ri += len(hit)
        self.ru += len(got - want)
        self.ni += len(want - got)
        self.messages += 1
        self.latencies_s.extend(received[i] - t_generated for i in sorted(hit))

    @property
    def hit_rate(self) -> float:
        """Hr = RI / (RI + NI) (nan when no message had an intended receiver)."""
        return hit_rate(self.ri, self.ni)

    @property
    def disturbance_rate(self) -> float:
        """Dr = RU / (RU + RI) (nan when nothing was received)."""
        return disturbance_rate(self.ru, self.ri)


def hit_rate(ri: int, ni: int) -> float:
    """Hr = RI / (RI + NI); nan for 0 / 0."""
    return ri / (ri + ni) if ri + ni else float("nan")


def disturbance_rate(ru: int, ri: int) -> float:
    """Dr = RU / (RU + RI); nan for 0 / 0."""
    return ru / (ru + ri) if ru + ri else float("nan")


def feedback_reply_window_s(n_expected: int, reply_worst_s: float) -> float:
    """How long [s] a feedback sender waits for replies after its query left the air: the
    replies are serialised on one channel, so ``n_expected`` replies, each taking at most
    ``reply_worst_s`` (its first attempt's worst case: DIFS + the largest first backoff
    CWmin·slot + data airtime + SIFS + ACK airtime), need at most their sum. The sender stops
    waiting earlier when ``n_expected`` replies arrived."""
    if n_expected < 0 or not reply_worst_s > 0:
        raise InputError(f"feedback window: n_expected >= 0 and reply_worst_s > 0 needed, got "
                         f"{n_expected!r}, {reply_worst_s!r}")
    return n_expected * reply_worst_s


INTENDED_DRAWS = 256
"""Monte Carlo draws per candidate in :func:`intended_probability`."""
_DRAW_SEED = 20261214  # a fixed constant: the draws are common random numbers, not a stream


@functools.lru_cache(maxsize=8)
def _standard_normal_draws(n: int, stream: int = 0) -> np.ndarray:
    """(n, 6) fixed antithetic standard-normal draws (n/2 draws and their negatives), made once
    per (n, stream) (read-only); stream 0 for the candidates, 1 for the sender."""
    half = np.random.default_rng([_DRAW_SEED, stream] if stream else _DRAW_SEED) \
        .standard_normal((n // 2, 6))
    z = np.concatenate([half, -half])
    z.flags.writeable = False
    return z


def _draws_of(mu: np.ndarray, S: np.ndarray, n_draws: int) -> np.ndarray:
    """(k, n, 6) states x = μ + L z of the fixed draws z (L: Cholesky factor of the
    symmetrised covariance + 1e-9 on the diagonal)."""
    try:
        L = np.linalg.cholesky(0.5 * (S + np.swapaxes(S, 1, 2)) + 1e-9 * np.eye(6))
    except np.linalg.LinAlgError:
        raise InputError("covs: a covariance is not positive semi-definite") from None
    return mu[:, None, :] + np.einsum("kij,nj->kni", L, _standard_normal_draws(n_draws))


def gaussian_draws(means, covs, n_draws: int = INTENDED_DRAWS) -> np.ndarray:
    """(k, n_draws, 6) states ``[p, v]`` drawn from N(``means`` (k, 6), ``covs`` (k, 6, 6)) by
    :func:`intended_probability`'s fixed antithetic draws (common random numbers): a caller
    with a rule of its own averages its test over axis 1."""
    mu = np.asarray(means, float).reshape(-1, 6)
    S = np.asarray(covs, float).reshape(-1, 6, 6)
    if S.shape[0] != mu.shape[0] or not (np.isfinite(mu).all() and np.isfinite(S).all()):
        raise InputError(f"gaussian_draws: {mu.shape[0]} finite means need as many finite "
                         f"covariances, got {S.shape[0]}")
    if not (isinstance(n_draws, int) and n_draws >= 2 and n_draws % 2 == 0):
        raise InputError(f"n_draws: an even int >= 2, got {n_draws!r}")
    return _draws_of(mu, S, n_draws) if mu.shape[0] else np.zeros((0, n_draws, 6))


def intended_probability(sender_position, sender_velocity, means, covs, rule: IntendedRule,
                         n_draws: int = INTENDED_DRAWS, sender_cov=None) -> np.ndarray:
    """P(the rule holds) (k,) for candidates whose state ``[p, v]`` is Gaussian with ``means``
    (k, 6) [m, m/s] and ``covs`` (k, 6, 6) (a tracker's estimate). The sender's state
    ``[sender_position, sender_velocity]`` is exact, or with ``sender_cov`` (6, 6) Gaussian and
    independent of the candidates' (e.g. the white part of its own GNSS fix, which the tracks,
    kept in the frame of its earlier fixes, do not share).

    Monte Carlo over ``n_draws`` fixed antithetic standard-normal draws, ``x = μ + L z`` (L the
    Cholesky factor; a singular covariance is regularised by 1e-9 m² on the diagonal; the
    sender's from a second fixed set): the same draws for every candidate and call (common
    random numbers), so the result is deterministic and consumes no random state. Standard
    error ≤ 0.5/√(n_draws/2) (0.044 at 256; the mean of n/2 antithetic pair means, each of
    variance ≤ 1/4)."""
    mu = np.asarray(means, float).reshape(-1, 6)
    S = np.asarray(covs, float).reshape(-1, 6, 6)
    if S.shape[0] != mu.shape[0]:
        raise InputError(f"covs: {S.shape[0]} covariances for {mu.shape[0]} means")
    if not (np.isfinite(mu).all() and np.isfinite(S).all()):
        raise InputError("intended_probability: means and covs must be finite")
    if not (isinstance(n_draws, int) and n_draws >= 2 and n_draws % 2 == 0):
        raise InputError(f"n_draws: an even int >= 2, got {n_draws!r}")
    k = mu.shape[0]
    if k == 0:
        return np.zeros(0)
    x = _draws_of(mu, S, n_draws)
    ps, vs = np.asarray(sender_position, float), np.asarray(sender_velocity, float)
    if sender_cov is not None:
        C = np.asarray(sender_cov, float)
        if C.shape != (6, 6) or not np.isfinite(C).all():
            raise InputError(f"sender_cov: a finite (6, 6) covariance, got shape {C.shape}")
        try:
            Ls = np.linalg.cholesky(0.5 * (C + C.T) + 1e-9 * np.eye(6))
        except np.linalg.LinAlgError:
            raise InputError("sender_cov: not positive semi-definite") from None
        s = np.concatenate([ps.reshape(3), vs.reshape(3)]) + \
            _standard_normal_draws(n_draws, 1) @ Ls.T  # (n, 6)
        ps, vs = np.tile(s[:, :3], (k, 1)), np.tile(s[:, 3:], (k, 1))
    m = intended_mask(ps, vs, x[..., :3].reshape(-1, 3), x[..., 3:].reshape(-1, 3), rule)
    return m.reshape(k, n_draws).mean(axis=1)
