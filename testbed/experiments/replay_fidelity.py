"""How faithfully a replay of recorded flights reproduced them: the simulated truth against the log.

Every method's error is measured against the simulated truth (the state the physics flew), so a
truth that drifts from the recording makes the run answer a different question than the log asks.
:class:`FidelityProbe` measures, per vehicle, the distance between the simulated position and each
recorded sample at that sample's time (positions linearly interpolated between physics steps).
:func:`fidelity_summary` reduces it to p50/p95/max beside the shaping report; a vehicle whose p95
deviation exceeds :data:`FIDELITY_THRESHOLD_M` is flagged (:func:`fidelity_warnings`).

Threshold: the ranging errors the replay reports are ~0.1–2 m at p90; a truth off from the
recording by more than 0.5 m at p95 would be as large as the smaller of them, so comparisons
between methods would be about the simulator's flight rather than the log's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pybullet as pb

from testbed.io import atomic
from testbed.sim.world import World

FIDELITY_THRESHOLD_M = 0.5
OVER_TIME_BIN_S = 1.0  # the summary's deviation over time: the largest per bin of this length


class FidelityProbe:
    """A world participant (added last, so vehicles have moved) that, after every step, scores
    the recorded samples whose times fall inside the step.

    ``bodies``: vehicle name → PyBullet body id; ``refs``: name → (times (N,) s on the world's
    clock from now, samples (N, 3) ENU m).
    """

    name = "fidelity_probe"

    def __init__(self, world: World, bodies: Mapping[str, int],
                 refs: Mapping[str, tuple[np.ndarray, np.ndarray]]):
        self.client = world.client
        self.t0 = world.time
        self.bodies = dict(bodies)
        self.refs = {n: (np.asarray(t, float), np.asarray(p, float)) for n, (t, p) in refs.items()}
        self.next = dict.fromkeys(self.refs, 0)
        self.times: dict[str, list[float]] = {n: [] for n in self.refs}
        self.deviations: dict[str, list[float]] = {n: [] for n in self.refs}
        self.prev = {n: (0.0, self._position(n)) for n in self.refs}
        for n in self.refs:
            self._score(n, 0.0, self.prev[n][1])
        world.add(self)

    def _position(self, name: str) -> np.ndarray:
        pos, _ = pb.getBasePositionAndOrientation(self.bodies[name], physicsClientId=self.client)
        return np.array(pos)

    def _score(self, name: str, t_now: float, p_now: np.ndarray) -> None:
        """Every sample of ``name`` up to ``t_now``: its distance from the interpolated truth."""
        times, samples = self.refs[name]
        t_prev, p_prev = self.prev[name]
        i = self.next[name]
        while i < times.size and times[i] <= t_now + 1e-12:
            span = t_now - t_prev
            a = 0.0 if span <= 0 else min(max((times[i] - t_prev) / span, 0.0), 1.0)
            p = p_prev + a * (p_now - p_prev)
            self.times[name].append(float(times[i]))
            self.deviations[name].append(float(np.linalg.norm(p - samples[i])))
            i += 1
        self.next[name] = i

    def pre_step(self, world: World, dt: float) -> None:
        """Nothing: the probe only reads."""

    def post_step(self, world: World, dt: float) -> None:
        t = world.time - self.t0
        for n in self.refs:
            p = self._position(n)
            self._score(n, t, p)
            self.prev[n] = (t, p)

    def result(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """name → (sample times s, deviations m) of the samples reached so far."""
        return {n: (np.array(self.times[n]), np.array(self.deviations[n])) for n in self.refs}


def _over_time(t: np.ndarray, d: np.ndarray) -> dict[str, list[float]]:
    """The largest deviation per :data:`OVER_TIME_BIN_S` bin (bin start times)."""
    if t.size == 0:
        return {"t_s": [], "max_m": []}
    bins = np.floor(t / OVER_TIME_BIN_S).astype(int)
    keys = np.unique(bins)
    return {"t_s": [float(k * OVER_TIME_BIN_S) for k in keys],
            "max_m": [float(d[bins == k].max()) for k in keys]}


def vehicle_fidelity(deviations: np.ndarray, shaping, series: tuple[np.ndarray, np.ndarray],
                     threshold: float = FIDELITY_THRESHOLD_M) -> dict:
    """One vehicle's fidelity block: p50/p95/max (m) of ``deviations`` (every sample inside the
    run, all trials), whether p95 is within ``threshold``, the shaping used and its limit check,
    and ``series`` (times, deviations) as the largest deviation over time. ``shaping``: a
    :class:`~testbed.experiments.recorded_scenario.VehicleShaping`."""
    d = np.asarray(deviations, float)
    stats = ({"p50_m": None, "p95_m": None, "max_m": None} if d.size == 0 else
             {"p50_m": float(np.percentile(d, 50)), "p95_m": float(np.percentile(d, 95)),
              "max_m": float(d.max())})
    ok = d.size > 0 and stats["p95_m"] <= threshold
    return {**stats, "n_samples": int(d.size), "threshold_m": threshold, "ok": bool(ok),
            "source": shaping.source, "follow": shaping.follow, "smoothing": shaping.mode,
            "lambda": None if shaping.lambdas is None else list(shaping.lambdas),
            **shaping.check.as_dict(), "over_time": _over_time(*series)}


def fidelity_summary(per_trial: list[dict[str, tuple[np.ndarray, np.ndarray]]],
                     shaping: Mapping, threshold: float = FIDELITY_THRESHOLD_M) -> dict:
    """The ``fidelity`` block of the summary: per vehicle, the deviations of every trial in
    ``per_trial`` (name → (times, deviations)) pooled; the series over time of the first."""
    empty = (np.zeros(0), np.zeros(0))
    return {name: vehicle_fidelity(
        np.concatenate([r[name][1] for r in per_trial]) if per_trial else empty[1], shape,
        per_trial[0][name] if per_trial else empty, threshold) for name, shape in shaping.items()}


def fidelity_warnings(fidelity: Mapping[str, dict]) -> list[str]:
    """One line per vehicle whose simulated truth strays from its recording (p95 > threshold)."""
    lines = []
    for name, f in fidelity.items():
        if f["ok"]:
            continue
        p95 = "—" if f["p95_m"] is None else f"{f['p95_m']:.2f} m"
        hint = ("; the trajectory exceeds the airframe's limits (" +
                ", ".join(f["limits_exceeded"]) + "): try --smoothing auto or --follow kinematic"
                if f["limits_exceeded"] else "")
        lines.append(f"warning: {name} strays from its recording {f['source']}: deviation p95 "
                     f"{p95} > {f['threshold_m']} m (max {_m(f['max_m'])}); every method's "
                     f"error is measured against the flown truth{hint}")
    return lines


def _m(v: float | None) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.2f} m"


def plot_fidelity(per_trial: list[dict[str, tuple[np.ndarray, np.ndarray]]], fidelity: Mapping,
                  path: Path) -> None:
    """Deviation of the simulated truth from the recording over time (first trial), per vehicle,
    with the threshold line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    for name, f in fidelity.items():
        t, d = per_trial[0][name] if per_trial else (np.zeros(0), np.zeros(0))
        p95 = "—" if f["p95_m"] is None else f"{f['p95_m']:.3f} m"
        ax.plot(t, d, lw=0.9, label=f"{name}: {Path(f['source']).name} ({f['follow']}, "
                                    f"smoothing {f['smoothing']}; p95 {p95})")
    threshold = next(iter(fidelity.values()))["threshold_m"] if fidelity else FIDELITY_THRESHOLD_M
    ax.axhline(threshold, color="red", ls="--", lw=0.8, label=f"threshold {threshold} m (p95)")
    ax.set_yscale("symlog", linthresh=0.01)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|simulated − recorded| (m)")
    ax.set_title("Replay fidelity: simulated truth vs. recording", fontsize=10)
    ax.legend(loc="upper left", fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic.atomic_path(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
