"""The ``fly`` job: fly every trial, write truth.csv, a summary, and optional frames."""

from __future__ import annotations

import math
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table
from tqdm import tqdm

from testbed.errors import ConfigError
from testbed.experiments.flight import TRUTH_COLUMNS, fly_trial
from testbed.io import atomic
from testbed.sensing.suite import SensorLog, SensorsConfig, SensorSuite, vehicle_sensors
from testbed.sim.trajectories import paper_scenario

SCENARIOS = ("paper",)
#: D-IDs (IPv4) of the paper's vehicles; the M300 is the observer (RTK GNSS, CSM radar, H20 LRF).
PAPER_D_IDS = {"m300": "10.0.0.1", "zf_f1200": "10.0.0.2"}
OBSERVER = "m300"
TARGET = "zf_f1200"


def paper_sensor_suite(world, vehicles: dict, config: SensorsConfig | None, seed: int
                       ) -> SensorSuite:
    """The paper's sensors: the M300 carries RTK GNSS, the CSM radar and the H20 LRF aimed at the
    ZF-F1200; both vehicles broadcast beacons with standalone (ZF) or RTK (M300) GNSS."""
    specs = [vehicle_sensors(vehicles[OBSERVER], PAPER_D_IDS[OBSERVER], rtk=True, radar=True,
                             lrf_target=TARGET),
             vehicle_sensors(vehicles[TARGET], PAPER_D_IDS[TARGET])]
    return SensorSuite(specs, config, seed, world)


FRAMES_PER_TRIAL = 3


def _attach_frames(world, clock, trial, folder: Path) -> None:
    """Save FRAMES_PER_TRIAL frames of the M300's gimbal camera (looking at the ZF-F1200) with
    the ground-truth boxes drawn: at the start of the motion, half-way, and at the end."""
    from testbed.io.frame_draw import TRUTH_BGR, draw_boxes, write_png
    from testbed.sensing.gimbal import GimbalCamera, GimbalConfig

    cam = GimbalCamera(world, OBSERVER, gimbal=GimbalConfig(mode="look_at", target=TARGET))
    period = trial.duration / FRAMES_PER_TRIAL

    def shoot(t: float) -> None:
        frame = cam.capture()
        boxes = [(b.box, f"{b.name} vis {b.visible_fraction:.2f}") for b in frame.boxes]
        write_png(folder / f"trial{trial.index:02d}_t{t:05.2f}.png",
                  draw_boxes(frame.rgb, boxes, TRUTH_BGR))

    clock.every(period, shoot, name="frames", phase=trial.motion_start)


def run_fly(scenario: str, trials: int, seed: int, out: Path, truth_hz: float = 30.0,
            frames: bool = False, console: Console | None = None, sensor_hz: float = 60.0,
            sensors: SensorsConfig | None = None) -> dict:
    """Fly ``trials`` trials of ``scenario``; returns the summary written to fly_summary.json."""
    if scenario not in SCENARIOS:
        raise ConfigError(f"--scenario {scenario!r}: unknown; choose one of {', '.join(SCENARIOS)}")
    console = console or Console(stderr=True)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plan = paper_scenario(trials=trials, seed=seed)
    rows: list[list] = []
    per_trial = []
    log = SensorLog(with_trial=True)
    t_wall = time.perf_counter()
    sim_total = 0.0
    for trial in plan:
        with tqdm(total=round(trial.duration, 3), desc=f"trial {trial.index}", unit="sim s",
                  leave=False, bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s") as bar:
            def attach(world, vehicles, clock, trial=trial):
                suite = paper_sensor_suite(world, vehicles, sensors, world.seed)
                names = list(vehicles)
                clock.every(1.0 / sensor_hz, lambda t: log.add(
                    suite.observe(t, [vehicles[n].state() for n in names]), trial=trial.index),
                    name="sensors")
                if frames:
                    _attach_frames(world, clock, trial, out / "frames")

            flight = fly_trial(trial, truth_hz=truth_hz, attach=attach, progress=bar.update)
        rows.extend(flight.truth_rows())
        sim_total += flight.sim_s
        per_trial.append({"trial": trial.index, "heading_deg": math.degrees(trial.heading),
                          "vehicles": flight.summary()})
    wall = time.perf_counter() - t_wall
    atomic.write_csv(out / "truth.csv", TRUTH_COLUMNS, rows)
    log.write(out)
    summary = {"scenario": scenario, "trials": trials, "seed": seed, "truth_hz": truth_hz,
               "sim_s": sim_total, "wall_s": wall, "realtime_factor": sim_total / wall,
               "per_trial": per_trial}
    atomic.write_json(out / "fly_summary.json", summary)
    table = Table(title=f"fly {scenario}: {trials} trials, seed {seed}")
    for col in ("trial", "vehicle", "RMS err (m)", "max err (m)", "max tilt (°)"):
        table.add_column(col)
    for tr in per_trial:
        for name, s in tr["vehicles"].items():
            table.add_row(str(tr["trial"]), name, f"{s['rms_error_m']:.3f}",
                          f"{s['max_error_m']:.3f}", f"{s['max_tilt_deg']:.1f}")
    Console().print(table)
    Console().print(f"{sim_total:.1f} sim s in {wall:.1f} s wall "
                    f"({sim_total / wall:.1f}× real time); wrote {out / 'truth.csv'}")
    return summary
