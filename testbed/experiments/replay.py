"""The main job: replay the paper's M300/ZF-F1200 experiment (§IV-A, Fig. 5b) end to end.

``run_replay`` flies every trial (:mod:`testbed.experiments.replay_trial`) — in parallel worker
processes, one trial per task, so both cores work — and writes to ``out``:

- ``errors.csv``: trial, t, method, range_true, range_est, error (= est − true, m, signed); the
  method ``dpi_smoothed`` is the offline (non-causal) RTS smoothing of the ``dpi`` track
  (:mod:`testbed.experiments.replay_smoothing`), never mixed into the causal methods;
- ``lrf.csv``: trial, t, lrf_range, range_true (the H20 laser reading beside the truth);
- ``summary.json``: per method p50, p90 (of |error|), rmse, n; the p90 reductions of ``dpi``
  against ``ad_only`` and ``vd_only``; the paper's figures; sim/wall seconds, real-time factor,
  wall seconds per stage;
- ``ranging_cdf.png``: CDF of |error| per method with the 90th percentiles, the paper's beside;
- ``consistency.csv`` / ``consistency.png`` and ``summary.json`` ``consistency``: NEES and NIS
  of the fused tracks against the truth (:mod:`testbed.experiments.replay_consistency`);
  ``summary.json`` ``reference.methods_vs_lrf`` and ``ranging_cdf_lrf.png``: every method's
  errors against the H20's laser range finder (the paper's reference, where it has a return)
  beside ``reference.lrf_minus_truth``;
- ``replay.rrd`` (unless ``record=False``): the rerun recording (:mod:`testbed.io.recorder`), trials
  one after another on the ``sim`` timeline (trial k starts at k·slot seconds, ``slot`` = the
  longest trial rounded up to whole seconds, + 1 s).

Recorded flights (``trajectory``, :mod:`testbed.experiments.recorded_scenario`): no paper figures
in the summary, table or plot (the paper flew another scenario); instead ``summary.json`` gains
``fidelity`` (per vehicle, the simulated truth's deviation from its recording and the shaping
report, :mod:`testbed.experiments.replay_fidelity`), ``fidelity.png`` plots it, and each vehicle
whose deviation exceeds the threshold gets a one-line warning on stderr.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import multiprocessing as mp
import os
import queue
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from pipeline.mapper_config import MapperConfig, mapper_overrides
from testbed.errors import ConfigError
from testbed.experiments.recorded_scenario import RecordedOptions, RecordedPlan, recorded_plan
from testbed.experiments.replay_consistency import (
    consistency_summary,
    plot_consistency,
    write_consistency_csv,
)
from testbed.experiments.replay_fidelity import fidelity_summary, fidelity_warnings, plot_fidelity
from testbed.experiments.replay_trial import (
    METHODS,
    STAGES,
    TrialOutcome,
    TrialSettings,
    replay_mapper_config,
)
from testbed.io import atomic
from testbed.sensing.rssi_ranging import RssiFit, fit_log_distance, simulate_calibration
from testbed.sensing.suite import SensorsConfig
from testbed.sim.trajectories import ScenarioTrial, paper_scenario
from testbed.trust.faults import FaultConfig

#: The paper's figures (§IV-A): 90th-percentile ranging error of DPI-Mapping 0.68 m, 51.18 % below
#: AD-only and 25.49 % below VD-only; the AD/VD p90s follow from those.
PAPER = {
    "dpi_p90_m": 0.68,
    "p90_reduction_vs_ad": 0.5118,
    "p90_reduction_vs_vd": 0.2549,
    "ad_only_p90_m": round(0.68 / (1 - 0.5118), 4),
    "vd_only_p90_m": round(0.68 / (1 - 0.2549), 4),
}
#: One colour and line style per method, used by every plot of the replay. Colours from the
#: colour-blind-safe Okabe–Ito palette; methods with neighbouring hues differ in line style.
METHOD_STYLE: dict[str, dict[str, object]] = {
    "ad_only": {"color": "#D55E00", "ls": "-"},  # vermillion
    "vd_only": {"color": "#E69F00", "ls": "--"},  # orange
    "radar_only": {"color": "#CC79A7", "ls": "-."},  # reddish purple
    "dpi": {"color": "#0072B2", "ls": "-"},  # blue
    "dpi_radar": {"color": "#009E73", "ls": "--"},  # bluish green
    "vd_learned": {"color": "#56B4E9", "ls": ":"},  # sky blue
    "dpi_learned": {"color": "#000000", "ls": (0, (5, 1, 1, 1, 1, 1))},  # black, dash-dot-dot
    "dpi_smoothed": {"color": "#999999", "ls": (0, (1, 1))},  # grey, dotted: offline, non-causal
}
ERROR_COLUMNS = ["trial", "t", "method", "range_true", "range_est", "error"]
LRF_COLUMNS = ["trial", "t", "lrf_range", "range_true"]


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """Options of ``dpi-testbed replay`` (defaults: the paper's experiment)."""

    trials: int = 10
    seed: int = 0
    camera_hz: float = 30.0
    width: int = 640
    height: int = 480
    record: bool = True
    record_image_hz: float = 5.0
    workers: int = 2
    trajectory: tuple[str, str] | None = None
    sensors: SensorsConfig = dataclasses.field(default_factory=SensorsConfig)
    calibration_error: bool = True
    faults: FaultConfig | None = None  # fault injection on the observer's inputs
    weights: str | None = None  # detector weights (default: the shipped assets/detectors file)
    range_model: str | None = None  # range-from-box constants (default: the shipped file)
    recorded: RecordedOptions = dataclasses.field(default_factory=RecordedOptions)  # trajectory
    mapper: MapperConfig = dataclasses.field(default_factory=replay_mapper_config)  # every mapper

    def __post_init__(self) -> None:
        check_run_options(self)


def check_run_options(cfg) -> None:
    """One-line errors for the options every rendered experiment has: ``trials``,
    ``camera_hz``, the image ``width``/``height`` and ``workers``."""
    if cfg.trials < 1:
        raise ConfigError(f"--trials must be >= 1, got {cfg.trials}")
    if not cfg.camera_hz > 0:
        raise ConfigError(f"--camera-hz must be > 0, got {cfg.camera_hz}")
    if cfg.width < 32 or cfg.height < 32:
        raise ConfigError(f"--width/--height must be >= 32 px, got {cfg.width}×{cfg.height}")
    if cfg.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {cfg.workers}")


def calibrate_rssi(sensors: SensorsConfig, seed: int) -> RssiFit:
    """The AD-only method's RSSI–distance fit from a simulated calibration flight (Fig. 5a)."""
    data = simulate_calibration(sensors.radio, sensors.calibration,
                                np.random.default_rng([seed, 5]))
    return fit_log_distance(data.distance_m, data.rssi_dbm)


def plan_trials(cfg: ReplayConfig) -> tuple[list[ScenarioTrial], RecordedPlan | None]:
    """The paper scenario's trials, or the recorded flights replayed ``trials`` times with their
    plan (shaping, samples, origin; None for the paper)."""
    if cfg.trajectory is None:
        return paper_scenario(trials=cfg.trials, seed=cfg.seed), None
    plan = recorded_plan(cfg.trajectory, cfg.trials, cfg.seed, cfg.recorded)
    return plan.trials, plan


def trial_settings(cfg: ReplayConfig, plan: RecordedPlan | None) -> TrialSettings:
    """What every trial worker needs; recorded flights add the world's origin and the samples
    the truth is scored against."""
    settings = TrialSettings(camera_hz=cfg.camera_hz, width=cfg.width, height=cfg.height,
                             sensors=cfg.sensors, calibration_error=cfg.calibration_error,
                             record=cfg.record, record_image_hz=cfg.record_image_hz,
                             faults=cfg.faults, mapper=cfg.mapper)
    if plan is None:
        return settings
    refs = {n: (s.sample_times, s.samples) for n, s in plan.shaping.items()}
    return dataclasses.replace(settings, origin=plan.origin, fidelity_refs=refs)


# -- workers -------------------------------------------------------------------------------------
_WORKER: dict = {}


def _init_worker(progress_q, weights: str | None, range_model: str | None) -> None:
    import signal

    import torch

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles interrupts

    from detectors.vd_features import RangeModel
    from detectors.yolo.infer import UavDetector

    torch.set_num_threads(1)
    _WORKER["detector"] = UavDetector.load(weights)
    _WORKER["range_model"] = RangeModel.load() if range_model is None else RangeModel.load(
        range_model)
    _WORKER["q"] = progress_q


def _work(args) -> TrialOutcome:
    from testbed.experiments.replay_trial import run_trial

    trial, settings, fit = args
    q = _WORKER["q"]
    return run_trial(trial, settings, fit, _WORKER["detector"], _WORKER["range_model"],
                     progress=lambda dt: q.put((trial.index, dt)))


# -- statistics ----------------------------------------------------------------------------------
def method_stats(errors: np.ndarray) -> dict[str, float]:
    """p50 and p90 of |error|, RMSE (m) and count of signed errors (N,)."""
    e = np.asarray(errors, float)
    if e.size == 0:
        return {"p50": None, "p90": None, "rmse": None, "n": 0}
    a = np.abs(e)
    return {"p50": float(np.percentile(a, 50)), "p90": float(np.percentile(a, 90)),
            "rmse": float(np.sqrt(np.mean(e**2))), "n": int(e.size)}


def _reduction(ours: float | None, theirs: float | None) -> float | None:
    if ours is None or theirs is None or theirs == 0:
        return None
    return 1.0 - ours / theirs


def summarise(outcomes: list[TrialOutcome], cfg: ReplayConfig, wall_s: float) -> dict:
    rows = [r for o in outcomes for r in o.rows]
    methods = {}
    for m in METHODS:
        err = np.array([est - true for (_, _, mm, true, est) in rows if mm == m])
        methods[m] = method_stats(err)
    lrf = np.array([rng - true for o in outcomes for (_, _, rng, true) in o.lrf
                    if math.isfinite(rng)])
    sim_s = float(sum(o.sim_s for o in outcomes))
    stages = {s: float(sum(o.stage_s[s] for o in outcomes)) for s in STAGES}
    return {
        "scenario": "paper" if cfg.trajectory is None else "recorded",
        "trials": cfg.trials,
        "seed": cfg.seed,
        "camera_hz": cfg.camera_hz,
        "resolution": [cfg.width, cfg.height],
        "methods": methods,
        "p90_reduction_vs_ad": _reduction(methods["dpi"]["p90"], methods["ad_only"]["p90"]),
        "p90_reduction_vs_vd": _reduction(methods["dpi"]["p90"], methods["vd_only"]["p90"]),
        "dpi_radar_p90_reduction_vs_ad": _reduction(methods["dpi_radar"]["p90"],
                                                    methods["ad_only"]["p90"]),
        "dpi_radar_p90_reduction_vs_vd": _reduction(methods["dpi_radar"]["p90"],
                                                    methods["vd_only"]["p90"]),
        "dpi_learned_p90_reduction_vs_vd_learned": _reduction(methods["dpi_learned"]["p90"],
                                                              methods["vd_learned"]["p90"]),
        "vd_learned_p90_reduction_vs_vd": _reduction(methods["vd_learned"]["p90"],
                                                     methods["vd_only"]["p90"]),
        "reference": {"lrf_minus_truth": method_stats(lrf),
                      "methods_vs_lrf": lrf_referenced(outcomes)},
        "consistency": consistency_summary([r for o in outcomes for r in o.consistency]),
        "paper": PAPER,
        "sim_s": sim_s,
        "wall_s": wall_s,
        "realtime_factor": sim_s / wall_s if wall_s > 0 else None,
        "workers": cfg.workers,
        "stage_cpu_s": stages,
        "faults": None if cfg.faults is None else dataclasses.asdict(cfg.faults),
        "mapper_options": mapper_overrides(cfg.mapper, replay_mapper_config()),
        "calibration_errors": {o.index: dataclasses.asdict(o.calibration) for o in outcomes},
        "counters": {o.index: o.counters for o in outcomes},
    }


def lrf_referenced(outcomes: list[TrialOutcome]) -> dict[str, dict[str, float]]:
    """Per method the error statistics against the H20's laser range (the paper's reference)
    instead of the physics truth, over the epochs where the LRF has a return."""
    return {m: method_stats(_errors(outcomes, m, "lrf")) for m in METHODS}


#: summary keys that compare with the paper's figures (left out for recorded flights)
PAPER_KEYS = ("paper", "p90_reduction_vs_ad", "p90_reduction_vs_vd")


def recorded_summary(summary: dict, outcomes: list[TrialOutcome], plan: RecordedPlan) -> dict:
    """``summary`` of a recorded-flight run: the paper's figures out, the logs and the
    ``fidelity`` block in."""
    out = {k: v for k, v in summary.items() if k not in PAPER_KEYS}
    out["trajectory"] = {n: s.source for n, s in plan.shaping.items()}
    out["follow"] = next(iter(plan.shaping.values())).follow
    out["origin"] = None if plan.origin is None else dataclasses.asdict(plan.origin)
    out["fidelity"] = fidelity_summary([o.fidelity for o in outcomes], plan.shaping)
    return out


def _recorded_title(summary: dict) -> str:
    return ", ".join(f"{Path(p).name} ({n})" for n, p in summary["trajectory"].items())


# -- outputs -------------------------------------------------------------------------------------
def _errors(outcomes: list[TrialOutcome], method: str, reference: str) -> np.ndarray:
    """Signed errors of ``method`` against the physics truth (``reference="truth"``) or the
    H20's laser range where it has a return (``"lrf"``)."""
    if reference == "truth":
        return np.array([est - true for o in outcomes for (_, _, mm, true, est) in o.rows
                         if mm == method])
    lrf = {(o.index, t): rng for o in outcomes for (_, t, rng, _) in o.lrf if math.isfinite(rng)}
    return np.array([est - lrf[(k, t)] for o in outcomes for (k, t, mm, _, est) in o.rows
                     if mm == method and (k, t) in lrf])


def plot_cdf(outcomes: list[TrialOutcome], summary: dict, path: Path,
             reference: str = "truth") -> None:
    """CDF of |error| per method against ``reference`` (``"truth"`` or ``"lrf"``), p90 marked;
    the paper's p90s as dashed lines (not for recorded flights, whose files the title names)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stats = (summary["methods"] if reference == "truth"
             else summary["reference"]["methods_vs_lrf"])
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    xmax = 0.0
    for m in METHODS:
        a = np.sort(np.abs(_errors(outcomes, m, reference)))
        if a.size == 0:
            continue
        y = np.arange(1, a.size + 1) / a.size
        p90 = stats[m]["p90"]
        style = METHOD_STYLE[m]
        ax.step(a, y, where="post", color=style["color"], ls=style["ls"],
                label=f"{m} (p90 {p90:.2f} m)")
        ax.plot([p90], [0.9], "o", color=style["color"])
        xmax = max(xmax, float(np.percentile(a, 99)))
    paper = "paper" in summary
    if paper:
        for key, m in (("ad_only_p90_m", "ad_only"), ("vd_only_p90_m", "vd_only"),
                       ("dpi_p90_m", "dpi")):
            ax.axvline(PAPER[key], color=METHOD_STYLE[m]["color"], ls=(0, (2, 2)), lw=0.8,
                       alpha=0.8)
        ax.plot([], [], "k", ls=(0, (2, 2)), lw=0.8, label="paper's p90 (thin vertical)")
    ax.axhline(0.9, color="grey", lw=0.5)
    ax.set_xlim(0, max(xmax, PAPER["ad_only_p90_m"] if paper else 0.0) * 1.05 or 1.0)
    ax.set_ylim(0, 1.0)
    ax.set_xlabel("absolute ranging error |r̂ − r| (m)" if reference == "truth" else
                  "absolute ranging error against the H20 LRF |r̂ − r_LRF| (m)")
    ax.set_ylabel("CDF")
    if paper:
        ax.set_title(f"Ranging error, {summary['trials']} trials, seed {summary['seed']} "
                     + ("(paper Fig. 5b)" if reference == "truth" else
                        "— against the LRF, as the paper measured"))
    else:
        ax.set_title(f"Ranging error, {summary['trials']} trial(s), seed {summary['seed']}\n"
                     f"recorded: {_recorded_title(summary)}", fontsize=9)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    atomic.write_figure(fig, path)


def write_recording(outcomes: list[TrialOutcome], path: Path, seed: int) -> Path:
    """All trials' epoch logs into one .rrd, trials one after another on the sim timeline."""
    from testbed.io.recorder import Recorder
    from testbed.sim.airframe import load_airframe

    slot = math.ceil(max(o.sim_s for o in outcomes)) + 1.0
    with Recorder(path, recording_id=f"dpi-replay-seed{seed}") as rec:
        for name in ("m300", "zf_f1200"):
            af = load_airframe(name)
            rec.log_airframe(name, af.rotor_positions, 0.5 * af.geometry.prop_diameter,
                             af.colour)
        rec.log_series_styles({m: str(s["color"]) for m, s in METHOD_STYLE.items()})
        for o in sorted(outcomes, key=lambda o: o.index):
            rec.set_time(o.index * slot)
            rec.restart_paths()
            for e in o.log:
                rec.set_time(o.index * slot + e.t)
                for name, (p, q) in e.poses.items():
                    rec.log_pose(name, p, q)
                rec.log_camera(e.cam_position, e.cam_rotation, e.K, None, e.detections,
                               e.truth_boxes)
                if e.jpeg is not None:
                    rec.log_jpeg(e.jpeg)
                rec.log_points("radar", e.radar_points, colour=(255, 200, 0, 255))
                rec.log_points("beacons", e.beacon_claimed, labels=e.beacon_labels,
                               colour=(255, 80, 200, 255), radius=0.2)
                rec.log_segments("beacons/gnss_error", e.beacon_true, e.beacon_claimed,
                                 colour=(255, 80, 200, 255))
                rec.log_tracks([lbl for lbl, _, _ in e.tracks],
                               np.array([m for _, m, _ in e.tracks]).reshape(-1, 3),
                               np.array([c for _, _, c in e.tracks]).reshape(-1, 3, 3))
                rec.log_scalars(e.errors)
                rec.log_scalars(e.mode_probabilities, prefix="plots/imm_mode_probability")
    return path


def _fmt(v) -> str:
    return "—" if v is None else f"{v:.3f}"


def _pct(v) -> str:
    return "—" if v is None else f"{100 * v:.2f} %"


def print_table(summary: dict, console) -> None:
    """The methods' errors (the paper's p90s beside, for the paper scenario), then the
    reductions, the fidelity of recorded flights and the run's speed."""
    from rich.table import Table

    paper = "paper" in summary
    title = (f"Ranging error vs. physics truth — {summary['trials']} trials, seed "
             f"{summary['seed']} " + ("(paper §IV-A beside)" if paper else
                                      f"— recorded: {_recorded_title(summary)}"))
    table = Table(title=title)
    cols = ("method", "n", "p50 (m)", "p90 (m)", "RMSE (m)") + (("paper p90 (m)",) if paper
                                                                else ())
    for col in cols:
        table.add_column(col, justify="right" if col != "method" else "left")
    paper_p90 = {"ad_only": PAPER["ad_only_p90_m"], "vd_only": PAPER["vd_only_p90_m"],
                 "dpi": PAPER["dpi_p90_m"]}
    for m, s in summary["methods"].items():
        row = [m, str(s["n"]), _fmt(s["p50"]), _fmt(s["p90"]), _fmt(s["rmse"])]
        table.add_row(*row, *((_fmt(paper_p90.get(m)),) if paper else ()))
    console.print(table)
    if paper:
        console.print(f"dpi p90 reduction vs ad_only: {_pct(summary['p90_reduction_vs_ad'])} "
                      f"(paper 51.18 %); vs vd_only: {_pct(summary['p90_reduction_vs_vd'])} "
                      f"(paper 25.49 %)")
    else:
        print_fidelity(summary["fidelity"], console)
    _print_tail(summary, console)


def print_fidelity(fidelity: dict, console) -> None:
    """One line per vehicle: deviation from its recording, shaping, peak acceleration."""
    for name, f in fidelity.items():
        lam = "" if f["lambda"] is None else " λ " + "/".join(f"{v:.3g}" for v in f["lambda"])
        console.print(
            f"fidelity {name} ({f['follow']}, smoothing {f['smoothing']}{lam}): deviation from "
            f"the recording p50 {_fmt(f['p50_m'])} p95 {_fmt(f['p95_m'])} max {_fmt(f['max_m'])} "
            f"m ({'ok' if f['ok'] else 'ABOVE'} {f['threshold_m']} m); trajectory peak accel "
            f"{f['peak_accel_m_s2']:.2f}/{f['accel_limit_m_s2']:.2f} m/s², jerk "
            f"{f['peak_jerk_m_s3']:.1f}/{f['jerk_limit_m_s3']:.1f} m/s³, tilt "
            f"{f['peak_tilt_deg']:.1f}/{f['tilt_limit_deg']:.0f}°")


def _print_tail(summary: dict, console) -> None:
    """The learned range's reductions and the run's real-time factor."""
    console.print(f"learned range (ours): vd_learned p90 reduction vs vd_only: "
                  f"{_pct(summary['vd_learned_p90_reduction_vs_vd'])}; dpi_learned vs "
                  f"vd_learned: {_pct(summary['dpi_learned_p90_reduction_vs_vd_learned'])}")
    rtf = summary["realtime_factor"]
    console.print(f"{summary['sim_s']:.1f} sim s, {summary['wall_s']:.1f} s wall: real-time "
                  f"factor {'—' if rtf is None else f'{rtf:.2f}'} with {summary['workers']} "
                  "worker(s)")


def run_replay(cfg: ReplayConfig, out: Path, console=None) -> dict:
    """Run the replay and write its outputs into ``out``; returns the summary."""
    from rich.console import Console

    console = console or Console()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    trials, plan = plan_trials(cfg)
    fit = calibrate_rssi(cfg.sensors, cfg.seed)
    settings = trial_settings(cfg, plan)
    cache = TrialCache(out, cfg)
    done = cache.load()
    todo = [t for t in trials if t.index not in done]
    if done:
        console.print(f"resuming: {len(done)} finished trial(s) found in {cache.folder}")
    t0 = time.perf_counter()
    outcomes = list(done.values()) + _run_trials(cfg, todo, settings, fit, cache)
    outcomes.sort(key=lambda o: o.index)
    wall = time.perf_counter() - t0
    summary = summarise(outcomes, cfg, wall)
    # the real-time factor counts only the trials simulated by this invocation
    sim_now = sum(o.sim_s for o in outcomes if o.index not in done)
    summary["realtime_factor"] = sim_now / wall if sim_now > 0 else None
    summary["resumed_trials"] = sorted(done)
    if plan is not None:
        summary = recorded_summary(summary, outcomes, plan)
    write_outputs(outcomes, summary, cfg, out)
    cache.clear()
    print_table(summary, console)
    for line in fidelity_warnings(summary.get("fidelity") or {}):
        print(line, file=sys.stderr)
    return summary


def _run_trials(cfg: ReplayConfig, todo: list[ScenarioTrial], settings: TrialSettings,
                fit: RssiFit, cache: TrialCache, work=_work) -> list[TrialOutcome]:
    """Fly the trials ``todo`` in worker processes with a progress line each; every finished trial
    goes into ``cache`` at once (it survives an interruption). Returns them as they finished.
    ``work((trial, settings, fit))`` runs one trial in a worker (default: a replay trial); other
    experiments pass their own, with a config that has ``workers``, ``weights``, ``range_model``."""
    from testbed.io.progress import TrialProgress

    ctx = mp.get_context("spawn")
    progress_q = ctx.Queue()
    progress = TrialProgress({t.index: t.duration for t in todo})
    stop = threading.Event()

    def pump():
        while not stop.is_set():
            try:
                idx, dt = progress_q.get(timeout=0.1)
            except queue.Empty:
                continue
            progress.update(idx, dt)

    pumper = threading.Thread(target=pump, daemon=True)
    pumper.start()
    workers = max(1, min(cfg.workers, len(todo), os.cpu_count() or 1))
    outcomes = []
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        if todo:
            with ctx.Pool(workers, initializer=_init_worker,
                         initargs=(progress_q, cfg.weights, cfg.range_model)) as pool:
                for outcome in pool.imap_unordered(work, [(t, settings, fit) for t in todo]):
                    cache.save(outcome)
                    outcomes.append(outcome)
    finally:
        signal.signal(signal.SIGTERM, previous)
        stop.set()
        pumper.join()
        progress.close()
    return outcomes


def write_outputs(outcomes: list[TrialOutcome], summary: dict, cfg: ReplayConfig,
                  out: Path) -> None:
    """errors.csv, lrf.csv, the CDF plot, the recording (charged to the recording stage) and
    summary.json, into ``out``."""
    rows = sorted((r for o in outcomes for r in o.rows), key=lambda r: (r[0], r[1], r[2]))
    atomic.write_csv(out / "errors.csv", ERROR_COLUMNS,
                     ([*r, r[4] - r[3]] for r in rows), "{!r}")
    atomic.write_csv(out / "lrf.csv", LRF_COLUMNS,
                     (r for o in outcomes for r in o.lrf), "{!r}")
    plot_cdf(outcomes, summary, out / "ranging_cdf.png")
    if any(o.lrf for o in outcomes):
        plot_cdf(outcomes, summary, out / "ranging_cdf_lrf.png", reference="lrf")
    consistency = [r for o in outcomes for r in o.consistency]
    write_consistency_csv(consistency, out / "consistency.csv")
    if consistency:
        plot_consistency(consistency, summary["consistency"], out / "consistency.png")
    if "fidelity" in summary:
        plot_fidelity([o.fidelity for o in outcomes], summary["fidelity"], out / "fidelity.png")
    if cfg.record:
        t1 = time.perf_counter()
        write_recording(outcomes, out / "replay.rrd", cfg.seed)
        summary["stage_cpu_s"]["recording"] += time.perf_counter() - t1
    atomic.write_json(out / "summary.json", summary)


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


@functools.cache
def code_digest(roots: tuple[Path, ...] | None = None) -> str:
    """SHA-256 over the relative paths and bytes of every ``*.py`` under ``roots`` (default: the
    project's ``pipeline``, ``detectors`` and ``testbed`` packages): what a cached trial was
    computed with."""
    import hashlib

    from testbed.io.paths import REPO_ROOT

    roots = roots or tuple(REPO_ROOT / d for d in ("pipeline", "detectors", "testbed"))
    h = hashlib.sha256()
    for root in roots:
        for f in sorted(Path(root).rglob("*.py")):
            h.update(str(f.relative_to(root.parent)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


class TrialCache:
    """Finished trials of an unfinished run, under ``out/.partial/<hash>/``, the hash of the
    configuration and of the code (``code``, default :func:`code_digest`).

    Each trial is pickled atomically when it finishes; a rerun with the same configuration and the
    same code loads them and runs only the rest (a trial cached by other code is not mixed in).
    The folder is removed once the run's outputs are written. ``outcome``: the class a cached
    trial must be (a subclass sets its experiment's).
    """

    outcome: type = TrialOutcome

    def __init__(self, out: Path, cfg: ReplayConfig, code: str | None = None):
        import hashlib

        code = code_digest() if code is None else code
        key = hashlib.sha256((repr(cfg) + code).encode()).hexdigest()[:16]
        self.folder = Path(out) / ".partial" / key

    def load(self) -> dict[int, TrialOutcome]:
        import pickle

        found = {}
        for p in sorted(self.folder.glob("trial*.pkl")):
            try:
                o = pickle.loads(p.read_bytes())
            except Exception:  # a corrupt cache entry is recomputed, never trusted
                continue
            if isinstance(o, self.outcome):
                found[o.index] = o
        return found

    def save(self, outcome: TrialOutcome) -> None:
        import pickle

        atomic.write_bytes(self.folder / f"trial{outcome.index:03d}.pkl", pickle.dumps(outcome))

    def clear(self) -> None:
        import shutil

        shutil.rmtree(self.folder.parent, ignore_errors=True)
