r"""Hr–Dr trade-off curves over the selection threshold, from a sweep's candidate records.

Every run file of a sweep made with ``select_probability`` = τ₀ holds, per selecting method, its
(message, candidate) records (:mod:`testbed.swarm.candidates`): P(intended) ``p``, ``intended``,
``sent`` (at τ₀) and ``received``. For a threshold τ the method would address S(τ) = {p ≥ τ},
and a run's counts are

- RI(τ) = Σ_{intended, p ≥ τ} δ, RU(τ) = Σ_{unintended, p ≥ τ} δ, NI(τ) = #intended − RI(τ),
- δ = ``received`` for a record sent at τ₀ (a lost packet is a miss at every τ), and for one not
  sent the delivery ratio ρ of the method's sent records in the same cell (pooled over its runs):
  what a unicast would have achieved on that channel. The channel load of the extra (or fewer)
  unicasts is not re-simulated; at τ₀ every δ is observed and the curve is the run exactly.

Hr(τ) = RI/(RI+NI) and Dr(τ) = RU/(RU+RI) per run, and a cell's curve is the mean over its runs
(runs without a value left out, as in ``summary.json``). Intended receivers the sender did not
know of (p NaN) are misses at every τ. Grid: τ = 0.01 … 0.99 and τ₀. Outputs: ``tradeoff.csv``
(one row per method, cell and τ) and ``tradeoff.png`` (Hr against Dr per cell, one curve per
method, its operating point at τ₀ marked, and the methods without records as points).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from pipeline.ec import disturbance_rate, hit_rate
from testbed.io import atomic
from testbed.swarm.errors import SwarmError

GRID = tuple(round(0.01 * i, 2) for i in range(1, 100))
CSV_COLUMNS = ("method", "uavs", "max_speed", "threshold", "hit_rate", "disturbance_rate", "ri",
               "ru", "ni", "runs", "unsent_delivery")


class TradeoffError(SwarmError):
    """A sweep folder without the candidate records the curves need."""


@dataclasses.dataclass
class RunRecords:
    """One run's records of one method (columns as arrays; p NaN: not a candidate)."""

    method: str
    uavs: int
    max_speed: float
    run: int
    p: np.ndarray
    intended: np.ndarray
    sent: np.ndarray
    received: np.ndarray

    @classmethod
    def from_columns(cls, method: str, uavs: int, max_speed: float, run: int, cols: dict):
        p = np.array([np.nan if v is None else v for v in cols["p"]], float)
        return cls(method, int(uavs), float(max_speed), int(run), p,
                   np.array(cols["intended"], bool), np.array(cols["sent"], bool),
                   np.array(cols["received"], bool))

    def delivery(self) -> tuple[int, int]:
        """(received, sent) over the records sent at the run's threshold."""
        return int((self.received & self.sent).sum()), int(self.sent.sum())


def run_counts(rec: RunRecords, thresholds, rho: float) -> tuple[np.ndarray, ...]:
    """(RI, RU, NI) (each (m,), float) of ``rec`` at ``thresholds`` (m,) (module docstring;
    ``rho``: the delivery ratio assumed for records not sent)."""
    tau = np.asarray(thresholds, float)[:, None]
    chosen = rec.p[None, :] >= tau  # NaN p: never chosen
    delta = np.where(rec.sent, rec.received.astype(float), rho)
    ri = (chosen & rec.intended) @ delta
    ru = (chosen & ~rec.intended) @ delta
    return ri, ru, rec.intended.sum() - ri


def read_sweep(out: str | Path) -> tuple[float, list[RunRecords], list[dict]]:
    """(τ₀, every run's records, every run's metrics rows) of the sweep folder ``out``."""
    out = Path(out)
    meta = out / "sweep.json"
    if not meta.exists():
        raise TradeoffError(f"{out}: no sweep.json (not a sweep folder)")
    tau0 = json.loads(meta.read_text()).get("select_probability")
    if tau0 is None:
        raise TradeoffError(f"{out}: swept with the mean rule: no P(intended) to threshold")
    records, rows, bare = [], [], []
    for f in sorted((out / "runs").glob("u*_v*_r*.json")):
        d = json.loads(f.read_text())
        rows += d["rows"]
        if "candidates" not in d:
            bare.append(f.name)
            continue
        r0 = d["rows"][0]
        for m, cols in d["candidates"].items():
            records.append(RunRecords.from_columns(m, r0["uavs"], r0["max_speed"], r0["run"],
                                                   cols))
    if bare:
        raise TradeoffError(f"{out}: {len(bare)} run file(s) without candidate records (e.g. "
                            f"{bare[0]}: made before they were kept); sweep into a new folder")
    if not records:
        raise TradeoffError(f"{out}: no method that selects by P(intended) was swept")
    return float(tau0), records, rows


def curves(records: list[RunRecords], tau0: float, grid=GRID) -> list[dict]:
    """The CSV rows: per (method, cell) and threshold of ``grid`` ∪ {τ₀} (module docstring)."""
    taus = np.array(sorted(set(grid) | {tau0}))
    cells: dict = {}
    for r in records:
        cells.setdefault((r.method, r.uavs, r.max_speed), []).append(r)
    out = []
    for (m, u, v), rs in sorted(cells.items()):
        got, sent = np.sum([r.delivery() for r in rs], axis=0)
        rho = got / sent if sent else 1.0
        counts = [run_counts(r, taus, rho) for r in rs]
        for q, tau in enumerate(taus):
            hr = [hit_rate(c[0][q], c[2][q]) for c in counts]
            dr = [disturbance_rate(c[1][q], c[0][q]) for c in counts]
            out.append({"method": m, "uavs": u, "max_speed": v, "threshold": float(tau),
                        "hit_rate": _nanmean(hr), "disturbance_rate": _nanmean(dr),
                        "ri": float(sum(c[0][q] for c in counts)),
                        "ru": float(sum(c[1][q] for c in counts)),
                        "ni": float(sum(c[2][q] for c in counts)), "runs": len(rs),
                        "unsent_delivery": float(rho)})
    return out


def _nanmean(values) -> float:
    v = [x for x in values if math.isfinite(x)]
    return float(np.mean(v)) if v else float("nan")


def operating_points(rows: list[dict]) -> dict:
    """{(method, uavs, max_speed): (Hr, Dr)}: every method's cell means of the online rows."""
    cells: dict = {}
    for r in rows:
        cells.setdefault((r["method"], int(r["uavs"]), float(r["max_speed"])), []).append(r)
    return {k: (_nanmean([_num(r["hit_rate"]) for r in rs]),
                _nanmean([_num(r["disturbance_rate"]) for r in rs])) for k, rs in cells.items()}


def _num(x) -> float:
    return float("nan") if x is None else float(x)


def write_tradeoff(out: str | Path) -> dict:
    """Write ``tradeoff.csv`` and ``tradeoff.png`` into the sweep folder ``out``; returns
    {"threshold": τ₀, "points": {method@cell: [Hr, Dr]}} of the online operating points."""
    out = Path(out)
    tau0, records, rows = read_sweep(out)
    table = curves(records, tau0)
    with atomic.atomic_path(out / "tradeoff.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, CSV_COLUMNS)
        w.writeheader()
        w.writerows(table)
    points = operating_points(rows)
    _plot(table, points, tau0, out / "tradeoff.png")
    named = {f"{m}@{u}/{v:g}": list(hr_dr) for (m, u, v), hr_dr in sorted(points.items())}
    return {"threshold": tau0, "points": named}


def _plot(table: list[dict], points: dict, tau0: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from testbed.swarm.report import STYLE

    grid_u = sorted({u for _, u, _ in points})
    grid_v = sorted({v for _, _, v in points})
    fig, axes = plt.subplots(len(grid_u), len(grid_v), figsize=(4.4 * len(grid_v),
                                                                3.8 * len(grid_u)),
                             squeeze=False)
    curved = {r["method"] for r in table}
    for i, u in enumerate(grid_u):
        for j, v in enumerate(grid_v):
            ax = axes[i][j]
            for m in sorted({k[0] for k in points}):
                col, mk = STYLE.get(m, ("tab:purple", "x"))
                rs = [r for r in table if r["method"] == m and r["uavs"] == u
                      and r["max_speed"] == v]
                if m in curved and rs:
                    ax.plot([r["disturbance_rate"] for r in rs], [r["hit_rate"] for r in rs],
                            color=col, lw=1.2, label=m)
                    ends = (rs[0], rs[-1])
                    for r in ends:
                        ax.annotate(f"{r['threshold']:g}", (r["disturbance_rate"], r["hit_rate"]),
                                    fontsize=6, color=col)
                if (m, u, v) in points:
                    hr, dr = points[(m, u, v)]
                    ax.plot([dr], [hr], marker=mk, color=col, ms=8, ls="none",
                            markeredgecolor="black",
                            label=f"{m} at τ={tau0:g}" if m in curved else m)
            ax.set_title(f"{u} UAVs, max speed {v:g} m/s", fontsize=9)
            ax.set_xlabel("disturbance rate Dr")
            ax.set_ylabel("hit rate Hr")
            ax.set_xlim(-0.02, 1.02)
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="lower right")
    atomic.write_figure(fig, path, dpi=110)
