"""Regression of the replay's ranging-error distributions against committed reference data.

A reference (``recordings/reference/replay_reference.json``) holds, per named replay
configuration and per method, the quantiles of |error| at levels 0.00, 0.01, …, 1.00, and two
tolerances derived from the run's own variability by a *trial bootstrap* (errors within a trial are
strongly autocorrelated, so trials — not samples — are the independent units):

- ``q_se``: the bootstrap standard error of the p50 and p90 (m);
- ``ks_crit``: the 99th percentile of the Kolmogorov–Smirnov distance between a bootstrap
  resample of the trials and the full run.

:func:`compare` passes a new run when, for every method, its p50 and p90 lie within
``Z_TOL`` = 4 standard errors (+ 1 mm) of the reference and its KS distance to the reference
distribution is below ``ks_crit`` (+ 0.01, the resolution of the stored quantiles). Because the
replay is deterministic, the same code and seed on the same platform reproduce the reference
exactly; the tolerances absorb platform-level floating-point differences only, while a change of a
sensor σ moves the quantiles by many standard errors and fails.

Compare a replay with the reference, or refresh it: ``dpi-testbed regress [--run DIR] [--short]
[--update]`` (:mod:`testbed.commands.regress`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from testbed.errors import ConfigError
from testbed.io import atomic
from testbed.io.paths import REFERENCE_DIR

REFERENCE_PATH = REFERENCE_DIR / "replay_reference.json"
LEVELS = np.linspace(0.0, 1.0, 101)
Z_TOL = 4.0
N_BOOT = 400

#: The configurations the reference holds: the full default replay, and a short one for CI.
CONFIGS = {
    "full": {"trials": 10, "seed": 0, "camera_hz": 30.0},
    "short": {"trials": 2, "seed": 0, "camera_hz": 10.0},
}


def _abs_errors_by_trial(rows: Iterable[Sequence]) -> dict[str, dict[int, np.ndarray]]:
    """rows (trial, t, method, range_true, range_est) → method → trial → |error| array."""
    out: dict[str, dict[int, list[float]]] = {}
    for trial, _t, method, true, est in rows:
        out.setdefault(method, {}).setdefault(int(trial), []).append(abs(float(est) - float(true)))
    return {m: {k: np.asarray(v) for k, v in d.items()} for m, d in out.items()}


def _ks_to_quantiles(sample: np.ndarray, q: np.ndarray) -> float:
    """KS distance between the ECDF of ``sample`` and the distribution whose quantiles at
    :data:`LEVELS` are ``q`` (linear between them)."""
    xs = np.sort(sample)
    f_ref = np.interp(xs, q, LEVELS, left=0.0, right=1.0)
    n = xs.size
    upper = np.arange(1, n + 1) / n
    lower = np.arange(0, n) / n
    return float(max(np.max(np.abs(upper - f_ref)), np.max(np.abs(f_ref - lower))))


def method_reference(by_trial: dict[int, np.ndarray], seed: int = 0) -> dict:
    """Quantiles, bootstrap SEs of p50/p90 and the bootstrap KS critical value of one method."""
    trials = sorted(by_trial)
    full = np.concatenate([by_trial[k] for k in trials])
    q = np.quantile(full, LEVELS)
    rng = np.random.default_rng(seed)
    p50, p90, ks = [], [], []
    for _ in range(N_BOOT):
        pick = rng.choice(trials, size=len(trials), replace=True)
        s = np.concatenate([by_trial[k] for k in pick])
        p50.append(np.percentile(s, 50))
        p90.append(np.percentile(s, 90))
        ks.append(_ks_to_quantiles(s, q))
    return {"n": int(full.size), "trials": len(trials), "quantiles": q.tolist(),
            "p50": float(np.percentile(full, 50)), "p90": float(np.percentile(full, 90)),
            "p50_se": float(np.std(p50, ddof=1)), "p90_se": float(np.std(p90, ddof=1)),
            "ks_crit": float(np.percentile(ks, 99))}


def build_reference(rows: Iterable[Sequence]) -> dict:
    """Reference entry (method → :func:`method_reference`) for one replay's error rows."""
    return {m: method_reference(d) for m, d in sorted(_abs_errors_by_trial(rows).items())}


@dataclasses.dataclass(frozen=True)
class Check:
    """One comparison: ``method``, ``quantity`` (p50, p90, ks, n), values and whether it passed."""

    method: str
    quantity: str
    value: float
    reference: float
    tolerance: float
    passed: bool

    def __str__(self) -> str:
        mark = "ok  " if self.passed else "FAIL"
        return (f"{mark} {self.method:<10} {self.quantity:<4} {self.value:9.4f} vs "
                f"{self.reference:9.4f} (tolerance {self.tolerance:.4f})")


def compare(rows: Iterable[Sequence], reference: dict) -> list[Check]:
    """Compare a run's error rows with one reference entry; see the module docstring."""
    new = _abs_errors_by_trial(rows)
    checks: list[Check] = []
    for method, ref in reference.items():
        if method not in new:
            checks.append(Check(method, "n", 0.0, ref["n"], 0.0, False))
            continue
        full = np.concatenate(list(new[method].values()))
        for name in ("p50", "p90"):
            v = float(np.percentile(full, int(name[1:])))
            tol = Z_TOL * ref[f"{name}_se"] + 1e-3
            checks.append(Check(method, name, v, ref[name], tol, abs(v - ref[name]) <= tol))
        ks = _ks_to_quantiles(full, np.asarray(ref["quantiles"]))
        tol = ref["ks_crit"] + 0.01
        checks.append(Check(method, "ks", ks, 0.0, tol, ks <= tol))
    return checks


def method_rows(checks: Iterable[Check]) -> list[dict]:
    """The checks of :func:`compare` per method: its p50, p90 and KS distance, the reference's
    p50 and p90, each tolerance and whether every check of the method passed."""
    rows: dict[str, dict] = {}
    for c in checks:
        r = rows.setdefault(c.method, {"method": c.method, "passed": True})
        r["passed"] = r["passed"] and c.passed
        if c.quantity in ("p50", "p90"):
            r[c.quantity], r[f"ref_{c.quantity}"] = c.value, c.reference
            r[f"{c.quantity}_tol"] = c.tolerance
        elif c.quantity == "ks":
            r["ks"], r["ks_tol"] = c.value, c.tolerance
        else:  # the method is missing from the run
            r["missing"] = True
    return list(rows.values())


def load_reference(path: str | Path = REFERENCE_PATH) -> dict:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: reference not found (make it: dpi-testbed regress "
                          "--update)") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc})") from None


def read_errors(folder: str | Path) -> list[tuple]:
    """The error rows (trial, t, method, range_true, range_est) of a replay folder's
    ``errors.csv``."""
    path = Path(folder) / "errors.csv"
    try:
        with open(path, newline="") as fh:
            return [(int(r["trial"]), float(r["t"]), r["method"], float(r["range_true"]),
                     float(r["range_est"])) for r in csv.DictReader(fh)]
    except FileNotFoundError:
        raise ConfigError(f"{path}: not found (is {folder} a replay folder?)") from None
    except (KeyError, ValueError) as exc:
        raise ConfigError(f"{path}: not a replay errors.csv ({exc})") from None


def config_of_run(folder: str | Path) -> str:
    """The name of the :data:`CONFIGS` entry a replay folder's ``summary.json`` was run with."""
    path = Path(folder) / "summary.json"
    try:
        summary = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: not found (is {folder} a replay folder?)") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc})") from None
    ran = {k: summary.get(k) for k in ("trials", "seed", "camera_hz")}
    for name, params in CONFIGS.items():
        if ran == params:
            return name
    known = "; ".join(f"{n}: {p}" for n, p in CONFIGS.items())
    raise ConfigError(f"{path}: the run ({ran}) is none of the reference's configurations "
                      f"({known})")


def run_config(name: str, out: Path, **overrides):
    """Run the replay configuration ``name`` of :data:`CONFIGS` (no recording) into ``out``;
    returns its error rows."""
    from rich.console import Console

    from testbed.experiments.replay import ReplayConfig, run_replay

    cfg = ReplayConfig(record=False, **{**CONFIGS[name], **overrides})
    run_replay(cfg, out, console=Console(quiet=True))
    return read_errors(out)


def update_reference(name: str, rows: Iterable[Sequence],
                     path: str | Path = REFERENCE_PATH) -> Path:
    """Replace configuration ``name``'s entry of the reference at ``path`` (created when
    missing) by the reference of ``rows``; written atomically."""
    path = Path(path)
    doc = load_reference(path) if path.exists() else {
        "about": "replay ranging-error reference; see testbed/experiments/regression.py",
        "levels": LEVELS.tolist(), "configs": {}}
    doc["configs"][name] = {"params": CONFIGS[name], "methods": build_reference(rows)}
    return atomic.write_json(path, doc)


def make(out_root: Path = Path("recordings/regression"),
         path: str | Path = REFERENCE_PATH) -> Path:
    """Run every configuration and write the reference file (atomically)."""
    for name in CONFIGS:
        update_reference(name, run_config(name, out_root / name), path)
    return Path(path)
