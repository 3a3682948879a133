"""EC queries answered from pixels: whom the observer would address, scored against the truth.

At every epoch from :data:`~testbed.experiments.crowd_metrics.SEEN_S` s on, the observer asks
four queries of :mod:`pipeline.ec`'s rule (radius R = :data:`RADIUS_M`, the rule's default):
``within`` (|p_j − p_o| ≤ R), ``behind`` (within and in the rear half plane of the observer's
heading), ``approaching`` (within and closing in) and ``approaching_behind`` (all three: the
paper's intended receivers).

- **Truth**: the query on the targets' true states and the observer's true position and heading
  (the observer hovers: its heading, not its velocity, gives "behind"; the mapper knows the
  heading too, from the observer's own navigation).
- **DPI** (``dpi``): the query on the mapper's tracks that hold a D-ID — their positions and
  velocities relative to the observer's own state as the mapper knew it (its fix, its
  heading) — through the same three tests :meth:`~pipeline.mapper.DPIMapper.select` applies,
  on the tracks' means; the receivers are those tracks' D-IDs.
- **DPI, P(query) ≥ 0.1** (``dpi_p``): the EC study's rule — a track is addressed when the
  query holds with probability at least :data:`SELECT_PROBABILITY` under its Gaussian state
  (position and velocity, :func:`pipeline.ec.gaussian_draws`' fixed draws): a miss is taken to
  cost nine disturbances, so P·9 ≥ (1 − P) ⇔ P ≥ 0.1.
- **DPI with the heard neighbours** (``dpi_ad``, ``dpi_ad_p``): ``dpi`` (``dpi_p``) plus the
  neighbours the mapper only hears — D-IDs no track holds, with a fresh beacon
  (:meth:`~pipeline.mapper.DPIMapper.ad_only`) — judged by the same rule on their beacon moved
  on to the epoch: on its mean, or with probability ≥ 0.1 under the beacon's GNSS error plus
  the observer's own GNSS bias (the EC study's ``dpi_ad``). What the camera has not seen or
  not mapped, the radio still tells.
- **Broadcast**: every target receives.

Per (epoch, query, method): RI (intended and addressed), RU (addressed, not intended), NI
(intended, not addressed); Hr = RI/(RI + NI), Dr = RU/(RU + RI), pooled over epochs and trials
(pipeline.ec's definitions). Delivery is taken as perfect for both methods: what is scored
here is whom each method addresses; the radio's losses are the EC study's part.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pipeline.ec import (
    approaching_mask,
    behind_mask,
    gaussian_draws,
    offset_lengths,
    within_mask,
)
from testbed.experiments.crowd_metrics import SEEN_S, trial_ratio_ci
from testbed.experiments.crowd_stages import CrowdEpoch

RADIUS_M = 50.0
QUERIES = ("within", "behind", "approaching", "approaching_behind")
METHODS = ("broadcast", "dpi", "dpi_p", "dpi_ad", "dpi_ad_p")
SELECT_PROBABILITY = 0.1
EC_COLUMNS = ["trial", "t", "query", "method", "ri", "ru", "ni"]
_EPS = 1e-9


def query_masks(d: np.ndarray, dv: np.ndarray, heading: float) -> dict[str, np.ndarray]:
    """Each query's mask (k,) for offsets ``d`` (k, 3) and relative velocities ``dv`` (k, 3)
    from an observer with ``heading`` (rad)."""
    near = within_mask(offset_lengths(d), RADIUS_M)
    back = behind_mask(d, np.full(len(d), heading), np.pi / 2)
    closing = approaching_mask(d, dv)
    return {"within": near, "behind": near & back, "approaching": near & closing,
            "approaching_behind": near & back & closing}


def _likely(offsets: np.ndarray, covs: np.ndarray, heading: float) -> dict[str, np.ndarray]:
    """Per query, which of the states ``offsets`` (k, 6) relative to the observer (position,
    velocity) hold it with probability ≥ :data:`SELECT_PROBABILITY` under their Gaussian error
    ``covs`` (k, 6, 6)."""
    x = gaussian_draws(offsets, covs)
    k, n = x.shape[:2]
    masks = query_masks(x[..., :3].reshape(-1, 3), x[..., 3:].reshape(-1, 3), heading)
    return {q: m.reshape(k, n).mean(axis=1) >= SELECT_PROBABILITY for q, m in masks.items()}


def _addressed(items, index: dict[str, int], n: int, own: np.ndarray, own_v: np.ndarray,
               heading: float) -> tuple[dict, dict | None]:
    """Per query, the targets addressed among ``items`` — ``(d_id, state (6,), cov (6, 6) or
    None)`` in world ENU — by the rule on their means, and with probability ≥
    :data:`SELECT_PROBABILITY` (None when an item has no covariance on record)."""
    mean = {q: np.zeros(n, bool) for q in QUERIES}
    likely = {q: np.zeros(n, bool) for q in QUERIES}
    if not items:
        return mean, likely
    rows = np.array([index[d] for d, _, _ in items])
    rel = np.array([np.concatenate([x[:3] - own, x[3:] - own_v]) for _, x, _ in items])
    for q, m in query_masks(rel[:, :3], rel[:, 3:], heading).items():
        np.logical_or.at(mean[q], rows, m)
    if any(c is None for _, _, c in items):
        return mean, None
    for q, m in _likely(rel, np.array([c for _, _, c in items]), heading).items():
        np.logical_or.at(likely[q], rows, m)
    return mean, likely


def ec_rows(trial: int, epochs: Sequence[CrowdEpoch], d_ids: Sequence[str]) -> list[list]:
    """The trial's (trial, t, query, method, RI, RU, NI) rows (module docstring)."""
    rows = []
    index = {d: i for i, d in enumerate(d_ids)}
    n = len(d_ids)
    t0 = epochs[0].t if epochs else 0.0
    for e in epochs:
        if e.t - t0 < SEEN_S - _EPS or e.velocities is None:
            continue
        truth = query_masks(e.positions - e.observer, e.velocities, e.heading)
        own_v = e.own_velocity if e.own_velocity is not None else np.zeros(3)
        tracks = [(tr.d_id, np.r_[tr.position, tr.velocity], tr.state_cov) for tr in e.tracks
                  if tr.d_id in index and tr.velocity is not None]
        heard = [(h.d_id, h.state, h.state_cov) for h in e.heard if h.d_id in index]
        dpi, dpi_p = _addressed(tracks, index, n, e.own, own_v, e.heading)
        ad, ad_p = _addressed(heard, index, n, e.own, own_v, e.heading)
        for q in QUERIES:
            intended = truth[q]
            chosen = {"broadcast": np.ones(n, bool), "dpi": dpi[q], "dpi_ad": dpi[q] | ad[q]}
            if dpi_p is not None:  # records without the tracks' covariances: no P rule
                chosen["dpi_p"] = dpi_p[q]
                chosen["dpi_ad_p"] = dpi_p[q] | ad_p[q]
            for m in METHODS:
                if m in chosen:
                    c = chosen[m]
                    rows.append([trial, round(e.t, 6), q, m, int((c & intended).sum()),
                                 int((c & ~intended).sum()), int((~c & intended).sum())])
    return rows


def ec_summary(rows: Sequence[Sequence], seed: int = 0) -> dict:
    """Hr and Dr per query and method, pooled, with trial-bootstrap 90 % CIs, and DPI's Hr
    points and Dr reduction against broadcast."""
    out: dict = {"radius_m": RADIUS_M, "delivery": "perfect (addressing only)"}
    for q in QUERIES:
        out[q] = {}
        for m in METHODS:
            sel = [r for r in rows if r[2] == q and r[3] == m]
            trials = sorted({r[0] for r in sel})
            per = {k: np.sum([r[4:7] for r in sel if r[0] == k], axis=0) for k in trials}
            ri, ru, ni = (np.sum([per[k][j] for k in trials]) for j in range(3)) if trials \
                else (0, 0, 0)
            out[q][m] = {
                "ri": int(ri), "ru": int(ru), "ni": int(ni),
                "hit_rate": float(ri / (ri + ni)) if ri + ni else None,
                "disturbance_rate": float(ru / (ru + ri)) if ru + ri else None,
                "hit_rate_ci90": trial_ratio_ci([per[k][0] for k in trials],
                                                [per[k][0] + per[k][2] for k in trials], seed=seed),
                "disturbance_rate_ci90": trial_ratio_ci(
                    [per[k][1] for k in trials], [per[k][1] + per[k][0] for k in trials],
                    seed=seed)}
        b = out[q]["broadcast"]
        for m in METHODS[1:]:
            d, tag = out[q][m], "" if m == "dpi" else f"_{m}"
            if b["hit_rate"] is not None and d["hit_rate"] is not None:
                out[q][f"hr_points_below_broadcast{tag}"] = 100 * (b["hit_rate"] - d["hit_rate"])
            if b["disturbance_rate"] and d["disturbance_rate"] is not None:
                out[q][f"dr_reduction_vs_broadcast{tag}"] = 1 - d["disturbance_rate"] / b[
                    "disturbance_rate"]
    return out
