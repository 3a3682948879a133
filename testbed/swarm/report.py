"""Summary and figures of an EC sweep: ``summary.json``, ``latency.png``, ``rates.png``.

Per (method, uavs, max_speed) cell and metric, the mean over runs and its 90 % confidence
interval ``mean ± t_{0.95, n−1} · s / √n`` (Student t, s the sample std of the per-run values,
as the paper's "200 simulations … 90 % confidence interval"). A run without a value (no
intended receiver reached: no latency; no intended receiver: no hit rate) is left out of that
metric, and ``n`` says how many runs remained.

Comparisons (``comparison``), per cell and averaged over cells, beside the paper's numbers:
DPI's (and, under ``comparison_variants``, each DPI variant's)
mean-latency reduction against feedback (1 − L_dpi / L_fb; paper 66.54 %), its
disturbance-rate reduction against broadcast (1 − Dr_dpi / Dr_bc; paper 75.72 %) and against
feedback (paper 36.29 %), and its hit-rate gain over feedback (Hr_dpi / Hr_fb − 1, paper
16.14 %; the paper does not say whether its 36.29 % and 16.14 % are relative or in points, so
both are given), plus pass/fail floors: broadcast latency < 10 ms and DPI latency < 20 ms in
every cell, DPI latency ≥ 60 % below feedback and disturbance rate ≥ 70 % below broadcast on
average, and DPI's hit rate within 2 points of broadcast in every cell.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy import stats

from testbed.io import atomic
from testbed.swarm.sweep import jsonable, summary_cells

METRICS = ("latency_mean_ms", "latency_p90_ms", "hit_rate", "disturbance_rate")
DPI_METRICS = ("mapping_accuracy", "mapping_precision")
PAPER = {"latency_reduction_vs_feedback": 0.6654, "dr_reduction_vs_broadcast": 0.7572,
         "dr_improvement_vs_feedback": 0.3629, "hr_improvement_vs_feedback": 0.1614}


def mean_ci90(values: Sequence[float]) -> dict:
    """{mean, ci90: [lo, hi], n} of the finite values (nan mean for none; ci = mean for n=1)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return {"mean": float("nan"), "ci90": [float("nan"), float("nan")], "n": 0}
    m = float(v.mean())
    if v.size == 1:
        return {"mean": m, "ci90": [m, m], "n": 1}
    h = float(stats.t.ppf(0.95, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return {"mean": m, "ci90": [m - h, m + h], "n": int(v.size)}


def summarise(rows: Sequence[dict]) -> dict:
    """The ``summary.json`` content from the sweep's rows (module docstring)."""
    cells = []
    for (method, u, v), rs in sorted(summary_cells(rows).items(),
                                     key=lambda kv: (kv[0][1], kv[0][2], kv[0][0])):
        cell = {"method": method, "uavs": u, "max_speed": v, "runs": len(rs)}
        names = METRICS + (DPI_METRICS if method.startswith("dpi") else ())
        for name in names:
            cell[name] = mean_ci90([r[name] for r in rs])
        cell["intended_per_message"] = float(np.mean([r["intended_per_message"] for r in rs]))
        cells.append(cell)
    variants = sorted({c["method"] for c in cells
                       if c["method"].startswith("dpi") and c["method"] != "dpi"})
    return {"cells": cells, "comparison": compare(cells),
            "comparison_variants": {v: compare(cells, v) for v in variants},
            "definitions": {"hit_rate": "RI/(RI+NI)", "disturbance_rate": "RU/(RU+RI)",
                            "latency": "generation to first reception by an intended UAV",
                            "ci": "90 % Student-t interval of the per-run means"}}


def _get(cells, method, u, v, name):
    for c in cells:
        if c["method"] == method and c["uavs"] == u and c["max_speed"] == v:
            return c[name]["mean"]
    return float("nan")


def _nanmean(values) -> float:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else float("nan")


def _all(values, test) -> bool | None:
    """``test`` holds for every finite value (None when there is none: no evidence)."""
    v = [x for x in values if x is not None and math.isfinite(x)]
    return bool(all(test(x) for x in v)) if v else None


def compare(cells: Sequence[dict], dpi: str = "dpi") -> dict:
    """Per-cell and mean comparisons of the DPI variant ``dpi`` against feedback and broadcast,
    and the floors."""
    grid = sorted({(c["uavs"], c["max_speed"]) for c in cells})
    names = {c["method"] for c in cells}
    methods = sorted(names)  # a fixed key order in summary.json
    per = []
    for u, v in grid:
        g = {m: {k: _get(cells, m, u, v, k) for k in METRICS} for m in methods}
        row = {"uavs": u, "max_speed": v}
        if {dpi, "feedback"} <= names:
            d, f = g[dpi], g["feedback"]
            row["latency_reduction_vs_feedback"] = 1 - d["latency_mean_ms"] / f["latency_mean_ms"]
            row["dr_improvement_vs_feedback"] = 1 - d["disturbance_rate"] / f["disturbance_rate"] \
                if f["disturbance_rate"] else float("nan")
            row["dr_points_vs_feedback"] = f["disturbance_rate"] - d["disturbance_rate"]
            row["hr_improvement_vs_feedback"] = d["hit_rate"] / f["hit_rate"] - 1 \
                if f["hit_rate"] else float("nan")
            row["hr_points_vs_feedback"] = d["hit_rate"] - f["hit_rate"]
        if {dpi, "broadcast"} <= names:
            d, b = g[dpi], g["broadcast"]
            row["dr_reduction_vs_broadcast"] = 1 - d["disturbance_rate"] / b["disturbance_rate"]
            row["hr_points_vs_broadcast"] = d["hit_rate"] - b["hit_rate"]
        for m in methods:
            row[f"{m}_latency_mean_ms"] = g[m]["latency_mean_ms"]
        per.append(row)
    keys = [k for k in (per[0] if per else {}) if k not in ("uavs", "max_speed")]
    mean = {k: _nanmean([r[k] for r in per]) for k in keys}
    floors = {}
    if "broadcast" in methods:
        floors["broadcast_latency_below_10ms_everywhere"] = _all(
            [r["broadcast_latency_mean_ms"] for r in per], lambda x: x < 10)
    if dpi in methods:
        floors["dpi_latency_below_20ms_everywhere"] = _all(
            [r[f"{dpi}_latency_mean_ms"] for r in per], lambda x: x < 20)
    if "latency_reduction_vs_feedback" in mean:
        floors["dpi_latency_60pc_below_feedback"] = _all(
            [mean["latency_reduction_vs_feedback"]], lambda x: x >= 0.6)
    if "dr_reduction_vs_broadcast" in mean:
        floors["dpi_dr_70pc_below_broadcast"] = _all([mean["dr_reduction_vs_broadcast"]],
                                                     lambda x: x >= 0.7)
        floors["dpi_hr_within_2pts_of_broadcast"] = _all(
            [r["hr_points_vs_broadcast"] for r in per], lambda x: abs(x) <= 0.02)
    return {"dpi_variant": dpi, "per_cell": per, "mean_over_cells": mean, "paper": PAPER,
            "floors": floors}


STYLE = {"broadcast": ("tab:blue", "o"), "feedback": ("tab:orange", "s"),
         "feedback_rssi": ("tab:brown", "P"), "dpi": ("tab:green", "^"),
         "dpi_confirmed": ("tab:red", "D"), "dpi_fallback": ("tab:olive", "v")}


def _plot(cells, names, ylabels, path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    speeds = sorted({c["max_speed"] for c in cells})
    present = {c["method"] for c in cells}
    methods = [m for m in STYLE if m in present] + sorted(present - set(STYLE))
    extra = iter(("tab:purple", "tab:pink", "tab:gray", "tab:cyan", "black"))
    style = dict(STYLE)
    fig, axes = plt.subplots(len(names), len(speeds), figsize=(4.2 * len(speeds),
                                                                3.2 * len(names)),
                             squeeze=False, sharex=True)
    for i, (name, ylab) in enumerate(zip(names, ylabels, strict=True)):
        for j, v in enumerate(speeds):
            ax = axes[i][j]
            for m in methods:
                cs = sorted((c for c in cells if c["method"] == m and c["max_speed"] == v),
                            key=lambda c: c["uavs"])
                x = [c["uavs"] for c in cs]
                y = np.array([c[name]["mean"] for c in cs])
                lo = np.array([c[name]["ci90"][0] for c in cs])
                hi = np.array([c[name]["ci90"][1] for c in cs])
                if m not in style:
                    style[m] = (next(extra, "black"), "x")
                col, mk = style[m]
                ax.errorbar(x, y, yerr=[y - lo, hi - y], color=col, marker=mk, capsize=3,
                            label=m)
            ax.set_title(f"{title}, max speed {v:g} m/s", fontsize=9)
            ax.set_ylabel(ylab)
            ax.grid(alpha=0.3)
            if i == len(names) - 1:
                ax.set_xlabel("number of UAVs")
    axes[0][0].legend(fontsize=8)
    atomic.write_figure(fig, path, dpi=110)
    return path


def write_report(rows: Sequence[dict], out: str | Path) -> dict:
    """Write ``summary.json``, ``latency.png``, ``rates.png`` under ``out``; returns the summary."""
    out = Path(out)
    s = summarise(rows)
    atomic.write_json(out / "summary.json", jsonable(s))
    if s["cells"]:
        _plot(s["cells"], ["latency_mean_ms"], ["EC latency (ms), mean ± 90 % CI"],
              out / "latency.png", "EC latency")
        _plot(s["cells"], ["hit_rate", "disturbance_rate"], ["hit rate Hr", "disturbance rate Dr"],
              out / "rates.png", "Hr / Dr")
    return s
