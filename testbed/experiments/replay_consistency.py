r"""Filter consistency on the replay: NEES of the fused tracks against the physics truth and NIS of
their VD updates (Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and
Navigation*, 2001, §5.4).

Per camera epoch and mapper (``dpi``, ``dpi_learned``, ``dpi_radar``), the track holding the
target's D-ID gives

- position NEES ``ε_p = (p̂ − p)ᵀ P_pp⁻¹ (p̂ − p)`` (3 dof) and state NEES over position and
  velocity (6 dof) against the target's true state. The track lives in the frame of the observer's
  RTK fix, whose bias (≈ 1 cm) is far below the track's position σ, so the truth is taken as is;
- the NIS of the epoch's VD point against the track's prediction (3 dof);
- the position NEES split by the line of sight from the observer to the target: its marginal
  along the line (1 dof: range) and across it (2 dof: bearing). A missed range error shows in the
  first, a missed bearing error in the second (the two need not add up to the whole: the
  marginals leave out their cross-covariance). The along-line error is also kept signed, in
  units of its σ (``along_z``).

For a consistent filter ε ~ χ²_n. Pooled over N samples the mean ``ε̄`` has ``N ε̄ ~ χ²_{Nn}``
*if the samples were independent*; successive 30 Hz epochs are not, so the summary gives beside
that interval one for ``N_eff = N (1 − ρ₁)/(1 + ρ₁)`` (ρ₁ the lag-one autocorrelation of ε
within a trial, the AR(1) effective sample size), and the Monte Carlo view of the textbook: per
epoch the average over the trials (independent runs) against its χ²_{Rn}/R interval, with the
share of epochs inside it (≈ 95 % when consistent).

Every interval above takes the trials as independent draws of the error. An error common to
every trial (the trials fly the same geometry, so an estimator's bias in that view is the same
in all of them) is one draw, however many trials there are. ``along_shared`` splits the
along-line NEES: per epoch, the square of the signed error's mean over the trials (``shared``)
and the trials' spread about that mean (``within``, unbiased). For independent consistent
trials ``within`` ≈ 1 and ``shared`` ≈ ``within``/R (``shared_if_independent``); a larger
``shared`` is a bias common to the trials, of ≈ √(shared − within/R) σ.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from pipeline.kalman import error_jacobian
from testbed.experiments.replay_epoch import Epoch
from testbed.experiments.replay_estimators import best_track
from testbed.io import atomic

#: (trial, t, mapper, nees_position, nees_state, nis, nees_along, nees_across, along_z)
ConsistencyRow = tuple[int, float, str, float, float, float, float, float, float]
COLUMNS = ["trial", "t", "mapper", "nees_position", "nees_state", "nis", "nees_along",
           "nees_across", "along_z"]
ALONG_Z = COLUMNS.index("along_z")
#: column → degrees of freedom
MEASURES = {"nees_position": 3, "nees_state": 6, "nis": 3, "nees_along": 1, "nees_across": 2}


def line_of_sight_nees(d: np.ndarray, P: np.ndarray, los: np.ndarray) -> tuple[float, float]:
    """``(along, across)``: the NEES of position error ``d`` (3,) under covariance ``P`` (3, 3)
    marginalised along the unit line of sight ``los`` (1 dof) and across it (2 dof)."""
    B = error_jacobian(np.asarray(los, float)[None], 3)[0].T  # rows: los, e_a, e_e (unit)
    dl, Pl = B @ d, B @ P @ B.T
    return (float(dl[0] ** 2 / Pl[0, 0]),
            float(dl[1:] @ np.linalg.solve(Pl[1:, 1:], dl[1:])))


class ConsistencyStage:
    """Appends each mapper's NEES and NIS of the target's track to ``rows`` every epoch."""

    def __init__(self, rows: list, trial_index: int, target_d_id: str,
                 mappers: Sequence[str]):
        self.rows, self.trial, self.d_id, self.mappers = rows, trial_index, target_d_id, mappers

    def __call__(self, epoch: Epoch) -> None:
        truth = epoch.states[epoch.target]
        los = None if epoch.own is None else truth.position - epoch.own
        if los is not None and np.linalg.norm(los) > 0:
            los = los / np.linalg.norm(los)
        for name in self.mappers:
            tr = best_track(epoch.tracks.get(name, ()), self.d_id)
            if tr is None:
                continue
            d = np.r_[tr.position - truth.position, tr.velocity - truth.velocity]
            split, z = (math.nan, math.nan), math.nan
            if los is not None:
                split = line_of_sight_nees(d[:3], tr.P[:3, :3], los)
                z = math.copysign(math.sqrt(split[0]), float(d[:3] @ los))
            self.rows.append((self.trial, round(epoch.t, 6), name,
                              float(d[:3] @ np.linalg.solve(tr.P[:3, :3], d[:3])),
                              float(d @ np.linalg.solve(tr.P, d)), float(tr.nis), *split, z))


def _interval(n_samples: float, dof: int) -> list[float]:
    """The two-sided 95 % interval of the mean of ``n_samples`` independent χ²_dof values."""
    k = n_samples * dof
    return [float(chi2.ppf(0.025, k) / n_samples), float(chi2.ppf(0.975, k) / n_samples)]


def _lag_one(values_by_trial: Sequence[np.ndarray]) -> float:
    """Pooled lag-one autocorrelation of the series (each trial's own mean removed)."""
    num = den = 0.0
    for v in values_by_trial:
        if v.size < 3:
            continue
        d = v - v.mean()
        num += float(d[1:] @ d[:-1])
        den += float(d @ d)
    return num / den if den > 0 else 0.0


def _measure(rows: Sequence[ConsistencyRow], col: int, dof: int) -> dict:
    trials = sorted({r[0] for r in rows})
    by_trial = {k: np.array([r[col] for r in rows if r[0] == k and math.isfinite(r[col])])
                for k in trials}
    allv = np.concatenate([v for v in by_trial.values()]) if by_trial else np.zeros(0)
    if allv.size == 0:
        return {"n": 0, "mean": None}
    rho = _lag_one(list(by_trial.values()))
    n_eff = max(1.0, allv.size * (1 - rho) / (1 + rho))
    lo, hi = _interval(n_eff, dof)
    mc = _monte_carlo(rows, col, dof, len(trials))
    return {
        "dof": dof, "n": int(allv.size), "mean": float(allv.mean()),
        "median": float(np.median(allv)),
        "interval95_independent": _interval(allv.size, dof),
        "lag1_autocorrelation": rho, "n_effective": n_eff, "interval95": [lo, hi],
        "consistent": bool(lo <= allv.mean() <= hi),
        "share_above_chi2_95": float(np.mean(allv > chi2.ppf(0.95, dof))),
        "per_trial": {int(k): (float(v.mean()) if v.size else None)
                      for k, v in by_trial.items()},
        "monte_carlo": mc,
    }


def _by_epoch(rows, col: int, runs: int) -> list[list[float]]:
    """Per epoch time with a finite value from every one of the ``runs`` trials, the values."""
    by_t: dict[float, list[float]] = {}
    for r in rows:
        if math.isfinite(r[col]):
            by_t.setdefault(r[1], []).append(r[col])
    return [v for v in by_t.values() if len(v) == runs]


def _monte_carlo(rows, col: int, dof: int, runs: int) -> dict:
    """Per epoch time, the average over the trials that have a value, against its χ² 95 %
    interval; the share of epochs (with every trial present) inside."""
    full = [np.mean(v) for v in _by_epoch(rows, col, runs)]
    if not full or runs < 2:
        return {"epochs": 0, "share_inside": None}
    lo, hi = _interval(runs, dof)
    a = np.array(full)
    return {"runs": runs, "epochs": len(full), "interval95": [lo, hi],
            "share_inside": float(np.mean((a >= lo) & (a <= hi)))}


def shared_part(rows: Sequence[ConsistencyRow], runs: int) -> dict:
    """The along-line NEES split into the part common to the ``runs`` trials and their spread
    about it (module docstring), over the epochs every trial has."""
    full = _by_epoch(rows, ALONG_Z, runs)
    if not full or runs < 2:
        return {"epochs": 0, "shared": None, "within": None}
    a = np.array(full)
    m = a.mean(axis=1)
    within = float(np.mean(((a - m[:, None]) ** 2).sum(axis=1) / (runs - 1)))
    return {"runs": runs, "epochs": len(full), "shared": float(np.mean(m ** 2)),
            "within": within, "shared_if_independent": within / runs}


def consistency_summary(rows: Sequence[ConsistencyRow]) -> dict:
    """Per mapper and measure (:data:`MEASURES`): pooled statistics with their χ² intervals,
    and the along-line NEES's part common to the trials (module docstring)."""
    out = {}
    for name in sorted({r[2] for r in rows}):
        mine = [r for r in rows if r[2] == name]
        out[name] = {m: _measure(mine, 3 + k, dof) for k, (m, dof) in enumerate(MEASURES.items())}
        out[name]["along_shared"] = shared_part(mine, len({r[0] for r in mine}))
    return out


def write_consistency_csv(rows: Sequence[ConsistencyRow], path: Path) -> None:
    atomic.write_csv(path, COLUMNS, sorted(rows, key=lambda r: (r[0], r[1], r[2])), "{!r}")


def plot_consistency(rows: Sequence[ConsistencyRow], summary: Mapping[str, dict],
                     path: Path) -> None:
    """Per measure, the per-epoch average over the trials of each mapper against the χ² 95 %
    band of that average (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(MEASURES), figsize=(4.3 * len(MEASURES), 4), dpi=110,
                             sharex=True)
    for ax, (k, (measure, dof)) in zip(axes, enumerate(MEASURES.items()), strict=True):
        for name in summary:
            by_t: dict[float, list[float]] = {}
            for r in rows:
                if r[2] == name and math.isfinite(r[3 + k]):
                    by_t.setdefault(r[1], []).append(r[3 + k])
            if not by_t:
                continue
            ts = np.array(sorted(by_t))
            ax.semilogy(ts, [np.mean(by_t[t]) for t in ts], lw=1, label=name)
        mc = next((s[measure]["monte_carlo"] for s in summary.values()
                   if s[measure].get("monte_carlo", {}).get("interval95")), None)
        if mc is not None:
            ax.axhspan(*mc["interval95"], color="0.8", alpha=0.6,
                       label=f"χ² 95 % ({mc['runs']} runs)")
        ax.axhline(dof, color="k", lw=0.8, ls="--")
        ax.set_title(f"{measure.replace('_', ' ')} ({dof} dof)")
        ax.set_xlabel("t (s)")
    axes[0].set_ylabel("average over trials")
    axes[0].legend(fontsize=8)
    atomic.write_figure(fig, path)
