"""``dpi-testbed crowd``: DPI-Mapping from pixels with many UAVs in the observer's view.

``run_crowd`` flies every trial (:mod:`testbed.experiments.crowd_trial`) in worker processes —
the replay's worker pool, progress lines and trial cache (:mod:`testbed.experiments.replay`), so
an interrupted run resumes — scores them (:mod:`testbed.experiments.crowd_metrics`) and writes
to ``out``:

- ``mapping.csv``: per eligible (epoch, target): the holder of its D-ID, the target that track
  is on, the verdict (correct / wrong / unmapped), the cause of a wrong one, true and mapped
  range (m);
- ``tracks.csv``: per epoch and mapper track: P-ID, D-ID, position (ENU m), hits, the target
  it is paired with;
- ``gospa.csv``: per epoch GOSPA (m) and its parts;
- ``summary.json``: motmetrics' IDF1/IDSW/MOTA/MOTP (P-ID and D-ID labels) per trial and
  overall, GOSPA means, mapping accuracy, causes, D-ID switches, time to first correct mapping,
  ranging errors, the thresholds, per-stage cost per frame;
- ``mapping_accuracy.png`` (the shares over time) and ``ranging_cdf.png``
  (:mod:`testbed.experiments.crowd_report`, which prints the table too);
- ``crowd.rrd`` (with ``record``): the rerun recording (:mod:`testbed.experiments.crowd_record`).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from detectors.colour_confusion import COLOUR_CONFUSION_PATH, ColourConfusion
from testbed.errors import ConfigError
from testbed.experiments import crowd_metrics as cm
from testbed.experiments.crowd_ec import EC_COLUMNS, ec_rows, ec_summary
from testbed.experiments.crowd_report import plot_accuracy, plot_ec, plot_ranging, print_summary
from testbed.experiments.crowd_scenario import (
    CrowdScenarioConfig,
    CrowdTrial,
    crossing_aim,
    crossing_trial,
    crowd_trial,
)
from testbed.experiments.crowd_trial import STAGES, CrowdOutcome, CrowdSettings
from testbed.experiments.replay import (
    TrialCache,
    _run_trials,
    calibrate_rssi,
    check_run_options,
)
from testbed.experiments.replay_epoch import BOX, LEARNED
from testbed.experiments.replay_inputs import PALETTE, colour_name
from testbed.io import atomic
from testbed.sensing.camera_rig import CubeRig
from testbed.sensing.suite import SensorsConfig

SCENES = ("random", "crossing")
RANGE_ESTIMATORS = (LEARNED, BOX)
RIGS = ("gimbal", "omni")
TRACK_COLUMNS = ["trial", "t", "p_id", "d_id", "x", "y", "z", "hits", "on"]
GOSPA_COLUMNS = ["trial", "t", "gospa_m", "localisation_m2", "missed", "false", "truths",
                 "tracks"]


@dataclasses.dataclass(frozen=True)
class CrowdConfig:
    """Options of ``dpi-testbed crowd``. ``camera_hz`` 10 Hz: the rate the mapper's track
    deletion assumes (ten missed frames in its 1 s coast) at a third of the replay's cost."""

    trials: int = 3
    seed: int = 0
    scenario: CrowdScenarioConfig = dataclasses.field(default_factory=CrowdScenarioConfig)
    scene: str = "random"
    camera_hz: float = 10.0
    width: int = 640
    height: int = 480
    workers: int = 2
    record: bool = False
    record_image_hz: float = 2.0
    sensors: SensorsConfig = dataclasses.field(default_factory=SensorsConfig)
    calibration_error: bool = True
    weights: str | None = None
    range_model: str | None = None
    range_estimator: str = "learned"
    colour_confusion: str | None = str(COLOUR_CONFUSION_PATH)
    rig: str = "gimbal"
    rig_size: int = 640

    def __post_init__(self) -> None:
        check_run_options(self)
        if self.rig not in RIGS:
            raise ConfigError(f"--rig {self.rig!r}: choose one of {', '.join(RIGS)}")
        CubeRig(self.rig_size)  # checks the face size
        if self.range_estimator not in RANGE_ESTIMATORS:
            raise ConfigError(f"--range {self.range_estimator!r}: choose one of "
                              f"{', '.join(RANGE_ESTIMATORS)}")
        if self.scene not in SCENES:
            raise ConfigError(f"--scene {self.scene!r}: choose one of {', '.join(SCENES)}")
        if not self.record_image_hz > 0:
            raise ConfigError(f"record_image_hz must be > 0, got {self.record_image_hz}")


    @property
    def image_width(self) -> int:
        """The width of one camera image (px): the gimbal camera's or a rig face's."""
        return self.rig_size if self.rig == "omni" else self.width


class CrowdCache(TrialCache):
    """The replay's trial cache, holding crowd trials."""

    outcome = CrowdOutcome


def plan_trials(cfg: CrowdConfig) -> list[CrowdTrial]:
    """The run's trials: trial i of seed s is drawn from (s, i) alone."""
    if cfg.scene == "crossing":
        return [crossing_trial(i, cfg.seed, duration=cfg.scenario.duration)
                for i in range(cfg.trials)]
    return [crowd_trial(i, cfg.seed, cfg.scenario) for i in range(cfg.trials)]


def settings_of(cfg: CrowdConfig) -> CrowdSettings:
    """What every worker needs; the gimbal first looks at the box's centre."""
    sc = cfg.scenario
    aim = (sc.corner + sc.size / 2) if cfg.scene == "random" else crossing_aim()
    colour = None if cfg.colour_confusion is None else ColourConfusion.load(
        cfg.colour_confusion)
    return CrowdSettings(aim=tuple(map(float, aim)), camera_hz=cfg.camera_hz, width=cfg.width,
                         height=cfg.height, sensors=cfg.sensors,
                         calibration_error=cfg.calibration_error, record=cfg.record,
                         record_image_hz=cfg.record_image_hz,
                         range_estimator=cfg.range_estimator, colour=colour, rig=cfg.rig,
                         rig_size=cfg.rig_size)


def _work(args) -> CrowdOutcome:
    """One crowd trial in a replay worker (its detector and range model)."""
    from testbed.experiments import replay
    from testbed.experiments.crowd_trial import run_crowd_trial

    trial, settings, fit = args
    w = replay._WORKER
    return run_crowd_trial(trial, settings, fit, w["detector"], w["range_model"],
                           progress=lambda dt: w["q"].put((trial.index, dt)))


# -- scoring -------------------------------------------------------------------------------------
@dataclasses.dataclass
class Scored:
    """A trial's scores: mapping rows, GOSPA rows, track rows, first entries, MOT accumulators."""

    mapping: list[cm.MappingRow]
    gospa: list[list]
    tracks: list[list]
    first_seen: dict[str, float]
    acc_pid: object
    acc_did: object
    ec: list[list] = dataclasses.field(default_factory=list)


def score(o: CrowdOutcome, width: int) -> Scored:
    """Every per-epoch score of trial outcome ``o``."""
    tracks = []
    for e, gt in zip(o.epochs, cm.truth_sets(o.epochs), strict=True):
        pairs = cm.associate(e, np.flatnonzero(gt))
        for k, tr in enumerate(e.tracks):
            on = pairs.get(k)
            tracks.append([o.index, round(e.t, 6), tr.p_id, tr.d_id or "", *map(float,
                           tr.position), tr.hits, "" if on is None else o.targets[on]])
    return Scored(cm.mapping_rows(o.index, o.epochs, o.targets, o.d_ids, o.airframes, width),
                  cm.gospa_rows(o.index, o.epochs), tracks, cm.first_entries(o.epochs, o.targets),
                  cm.mot_accumulator(o.epochs, o.d_ids, "p_id"),
                  cm.mot_accumulator(o.epochs, o.d_ids, "d_id"),
                  ec_rows(o.index, o.epochs, o.d_ids))


def _mean(values) -> float | None:
    a = np.asarray(list(values), float)
    return float(a.mean()) if a.size else None


def summarise(outcomes: list[CrowdOutcome], scored: list[Scored], cfg: CrowdConfig,
              wall_s: float) -> dict:
    """summary.json's content (module docstring)."""
    names = [f"trial{o.index}" for o in outcomes]
    mot = {"p_id": cm.mot_summary([s.acc_pid for s in scored], names),
           "d_id": cm.mot_summary([s.acc_did for s in scored], names)}
    rows = [r for s in scored for r in s.mapping]
    first = {o.index: s.first_seen for o, s in zip(outcomes, scored, strict=True)}
    g = [r for s in scored for r in s.gospa]
    frames = sum(o.frames for o in outcomes)
    stages = {k: float(sum(o.stage_s[k] for o in outcomes)) for k in STAGES}
    sim_s = float(sum(o.sim_s for o in outcomes))
    per_trial = {}
    for o, s in zip(outcomes, scored, strict=True):
        m = cm.mapping_summary(s.mapping, {o.index: s.first_seen})
        per_trial[o.index] = {"mapping_accuracy": m["accuracy"],
                              "mapping_accuracy_seen": m["accuracy_seen"],
                              "eligible": m["eligible"], "eligible_seen": m["eligible_seen"],
                              "correct": m["counts"]["correct"],
                              "correct_seen": sum(r.seen and r.verdict == "correct"
                                                  for r in s.mapping),
                              "idf1": mot["p_id"][f"trial{o.index}"]["idf1"],
                              "idf1_d_id": mot["d_id"][f"trial{o.index}"]["idf1"],
                              "did_switches": m["did_switches"],
                              "gospa_mean_m": _mean(r[2] for r in s.gospa)}
    pt = list(per_trial.values())
    idf = [mot["p_id"][f"trial{o.index}"] for o in outcomes]
    ci = {"level": 0.9, "method": "percentile bootstrap over trials (pooled ratios)",
          "mapping_accuracy": cm.trial_ratio_ci([p["correct"] for p in pt],
                                                [p["eligible"] for p in pt], seed=cfg.seed),
          "mapping_accuracy_seen": cm.trial_ratio_ci([p["correct_seen"] for p in pt],
                                                     [p["eligible_seen"] for p in pt],
                                                     seed=cfg.seed),
          "idf1": cm.trial_ratio_ci([2 * m["idtp"] for m in idf],
                                    [2 * m["idtp"] + m["idfp"] + m["idfn"] for m in idf],
                                    seed=cfg.seed)}
    return {
        "scene": cfg.scene,
        "ci": ci,
        "ec": ec_summary([r for s in scored for r in s.ec], cfg.seed),
        "rig": cfg.rig,
        "range_estimator": cfg.range_estimator,
        "colour_confusion": cfg.colour_confusion,
        "scenario": dataclasses.asdict(cfg.scenario),
        "targets": len(outcomes[0].targets),
        "trials": cfg.trials,
        "seed": cfg.seed,
        "camera_hz": cfg.camera_hz,
        "resolution": ([cfg.rig_size, cfg.rig_size] if cfg.rig == "omni"
                       else [cfg.width, cfg.height]),
        "mot": mot,
        "mapping": cm.mapping_summary(rows, first),
        "gospa": {"c_m": cm.GOSPA_C_M, "p": 2, "alpha": 2, "mean_m": _mean(r[2] for r in g),
                  "mean_missed": _mean(r[4] for r in g), "mean_false": _mean(r[5] for r in g),
                  "mean_truths": _mean(r[6] for r in g)},
        "per_trial": per_trial,
        "thresholds": {"gate_min_m": cm.GATE_MIN_M, "gate_fraction": cm.GATE_FRACTION,
                       "grace_s": cm.GRACE_S, "seen_s": cm.SEEN_S,
                       "cause_window_s": cm.CAUSE_WINDOW_S,
                       "look_alike_px": cm.LOOK_ALIKE_FRACTION * cfg.image_width},
        "frames": frames,
        "frame_ms": {k: 1e3 * v / frames if frames else None for k, v in stages.items()},
        "stage_cpu_s": stages,
        "sim_s": sim_s,
        "wall_s": wall_s,
        "workers": cfg.workers,
        "counters": {o.index: o.counters for o in outcomes},
        "calibration_errors": {o.index: dataclasses.asdict(o.calibration) for o in outcomes},
    }


# -- outputs -------------------------------------------------------------------------------------
def write_outputs(outcomes: list[CrowdOutcome], scored: list[Scored], summary: dict,
                  cfg: CrowdConfig, out: Path) -> None:
    """The CSVs, PNGs, the recording and summary.json (last) into ``out``."""
    atomic.write_csv(out / "mapping.csv", cm.MAPPING_COLUMNS,
                     (r.cells() for s in scored for r in s.mapping), "{!r}")
    atomic.write_csv(out / "tracks.csv", TRACK_COLUMNS,
                     (r for s in scored for r in s.tracks), "{!r}")
    atomic.write_csv(out / "gospa.csv", GOSPA_COLUMNS,
                     (r for s in scored for r in s.gospa), "{!r}")
    atomic.write_csv(out / "ec.csv", EC_COLUMNS, (r for s in scored for r in s.ec), "{!r}")
    measured_colour_confusion(outcomes).save(out / "colour_confusion.json")
    atomic.write_json(out / "vd_profile.json", sensing_profile(outcomes, cfg))
    plot_accuracy(scored, summary, out / "mapping_accuracy.png")
    plot_ec(summary, out / "ec.png")
    plot_ranging(scored, summary, out / "ranging_cdf.png")
    if cfg.record:
        from testbed.experiments.crowd_record import write_recording

        write_recording(outcomes, scored, out / "crowd.rrd", cfg.seed)
    atomic.write_json(out / "summary.json", summary)


def declared_colour(airframe: str) -> str:
    """The colour name a vehicle of ``airframe`` declares in its beacons."""
    from testbed.sensing.beacon import colour_to_rgb8
    from testbed.sim.airframe import load_airframe

    return colour_name(colour_to_rgb8(load_airframe(airframe, check_urdf=False).colour))


def measured_colour_confusion(outcomes: list[CrowdOutcome]) -> ColourConfusion:
    """The camera's colour confusion measured on the trials' detections
    (:func:`~testbed.experiments.crowd_metrics.colour_pairs`)."""
    colours = {a: declared_colour(a) for o in outcomes for a in o.airframes}
    pairs = [p for o in outcomes
             for p in cm.colour_pairs(o.epochs, [colours[a] for a in o.airframes])]
    trials = ", ".join(f"{o.seed}/{o.index}" for o in outcomes)
    return ColourConfusion.from_pairs(pairs, PALETTE, f"crowd trials (seed/index) {trials}: "
                                      f"{len(pairs)} detections holding one target's centre")


def sensing_profile(outcomes: list[CrowdOutcome], cfg: CrowdConfig) -> dict:
    """The camera's sensing profile measured on the trials
    (:func:`~testbed.experiments.crowd_profile.measure_profile`)."""
    from testbed.experiments.crowd_profile import measure_profile
    from testbed.sim.airframe import load_airframe

    names = {a for o in outcomes for a in o.airframes}
    kinds = {a: load_airframe(a, check_urdf=False).kind for a in names}
    profile = measure_profile(outcomes, kinds, {a: declared_colour(a) for a in names},
                              cfg.camera_hz, cfg.seed)
    profile["command"] = (f"dpi-testbed crowd --targets {len(outcomes[0].targets)} --trials "
                          f"{cfg.trials} --seed {cfg.seed} --duration {cfg.scenario.duration:g}")
    return profile


def run_crowd(cfg: CrowdConfig, out: Path, console=None) -> dict:
    """Run the crowd experiment and write its outputs into ``out``; returns the summary."""
    from rich.console import Console

    console = console or Console()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    trials = plan_trials(cfg)
    fit = calibrate_rssi(cfg.sensors, cfg.seed)
    cache = CrowdCache(out, cfg)
    done = cache.load()
    todo = [t for t in trials if t.index not in done]
    if done:
        console.print(f"resuming: {len(done)} finished trial(s) found in {cache.folder}")
    t0 = time.perf_counter()
    outcomes = list(done.values()) + _run_trials(cfg, todo, settings_of(cfg), fit, cache,
                                                 work=_work)
    outcomes.sort(key=lambda o: o.index)
    wall = time.perf_counter() - t0
    scored = [score(o, cfg.image_width) for o in outcomes]
    summary = summarise(outcomes, scored, cfg, wall)
    summary["resumed_trials"] = sorted(done)
    write_outputs(outcomes, scored, summary, cfg, out)
    cache.clear()
    print_summary(summary, console)
    return summary
