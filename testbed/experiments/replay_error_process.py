"""The camera's range error process measured on a replay run: the per-frame range errors of
``vd_only`` (box size) and ``vd_learned`` (range head) in its ``errors.csv``, fitted per
estimator by :func:`detectors.range_error_process.fit_error_process`, written into a range
model file (``correlated_fraction``, ``correlation_time``) with a plot of the autocovariances.

Measure on a replay whose seed is not the one the results are quoted on: its flights are the
calibration flights, the way the RSSI fit has its own (``dpi-testbed calibrate-rssi``).
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np

from detectors.errors import DatasetError
from detectors.range_error_process import (
    RangeErrorProcess,
    empirical_autocovariance,
    fit_error_process,
)
from detectors.vd_features import RangeModel
from testbed.io import atomic

#: range model index → the replay method whose per-frame range it is
ESTIMATOR_METHODS = {0: "vd_only", 1: "vd_learned"}
ESTIMATOR_NAMES = {0: "box_size", 1: "learned"}


def replay_log_errors(run: Path) -> tuple[dict[str, list[np.ndarray]], float, dict]:
    """``({method: one array per trial of ln(r̂/r) per camera frame, NaN for none}, dt,
    summary)`` from the replay folder ``run`` (``errors.csv``; the camera rate in
    ``summary.json``)."""
    run = Path(run)
    try:
        summary = json.loads((run / "summary.json").read_text())
        hz = float(summary["camera_hz"])
        rows = list(csv.DictReader((run / "errors.csv").open()))
    except (OSError, KeyError, ValueError, json.JSONDecodeError) as exc:
        raise DatasetError(f"replay run {run}: unreadable ({exc})") from None
    dt = 1.0 / hz
    out: dict[str, list[np.ndarray]] = {}
    for method in ESTIMATOR_METHODS.values():
        by_trial: dict[int, dict[int, float]] = {}
        for line, r in enumerate(rows, start=2):
            if r.get("method") != method:
                continue
            try:
                true, est = float(r["range_true"]), float(r["range_est"])
                trial, frame = int(r["trial"]), round(float(r["t"]) / dt)
            except (KeyError, TypeError, ValueError) as exc:
                raise DatasetError(f"replay run {run}: errors.csv line {line}: {exc}") from None
            if true > 0 and est > 0:
                by_trial.setdefault(trial, {})[frame] = float(np.log(est / true))
        series = []
        for k in sorted(by_trial):
            frames = by_trial[k]
            x = np.full(max(frames) + 1, np.nan)
            x[list(frames)] = list(frames.values())
            series.append(x)
        if series:
            out[method] = series
    return out, dt, summary


def fit_replay_error_process(run: Path, model: RangeModel
                             ) -> tuple[RangeModel, dict[int, RangeErrorProcess], dict]:
    """``(model with the measured ρ and τ, {estimator index: fit}, series by method)``; an
    estimator the run did not use keeps the model's values."""
    series, dt, summary = replay_log_errors(run)
    if not series:
        raise DatasetError(f"replay run {run}: errors.csv has no camera range rows "
                           f"({', '.join(ESTIMATOR_METHODS.values())})")
    rho, tau = list(model.correlated_fraction), list(model.correlation_time)
    fast, fast_tau = list(model.fast_fraction), list(model.fast_time)
    fits = {}
    for i, method in ESTIMATOR_METHODS.items():
        if method not in series:
            continue
        fits[i] = p = fit_error_process(series[method], dt)
        rho[i], tau[i] = round(p.correlated_fraction, 4), p.correlation_time
        if tau[i] is not None:
            tau[i] = round(tau[i], 3)
        fast[i] = round(p.fast_fraction, 4)
        fast_tau[i] = round(p.fast_tau, 4) if fast[i] > 0 else None
    note = (f"; correlation measured on replay flights (seed {summary.get('seed')}, "
            f"{summary.get('trials')} trials: {', '.join(series)})")
    new = dataclasses.replace(model, correlated_fraction=tuple(rho), correlation_time=tuple(tau),
                              fast_fraction=tuple(fast), fast_time=tuple(fast_tau),
                              source=model.source.split("; correlation measured")[0] + note)
    return new, fits, {"series": series, "dt": dt}


def plot_error_process(fits: dict[int, RangeErrorProcess], data: dict, path: Path) -> Path:
    """Empirical and fitted autocovariance of each estimator's log range error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(fits), figsize=(5.2 * len(fits), 3.6), squeeze=False)
    dt = data["dt"]
    for ax, (i, p) in zip(axes[0], sorted(fits.items()), strict=True):
        x = data["series"][ESTIMATOR_METHODS[i]]
        L = max(3, min(len(s) for s in x) // 2)
        lag = np.arange(L + 1) * dt
        ax.plot(lag, empirical_autocovariance(x, L), ".", ms=3, label="measured")
        ax.plot(lag[1:], p.autocovariance(lag[1:]), "-", label="fit")
        tau = "not resolved" if p.correlation_time is None else f"{p.correlation_time:.2f} s"
        ax.set_title(f"{ESTIMATOR_NAMES[i]}: ρ = {p.correlated_fraction:.2f}, τ = {tau}",
                     fontsize=10)
        ax.set_xlabel("lag (s)")
        ax.set_ylabel("E[x_t x_(t+lag)], x = ln(r̂/r)")
        ax.axhline(0, color="0.6", lw=0.6)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out = atomic.write_figure(fig, path, dpi=110)
    plt.close(fig)
    return out
