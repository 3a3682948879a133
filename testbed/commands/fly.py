"""``dpi-testbed fly``: fly a scenario and write the ground truth (and, optionally, frames)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from testbed.commands.common import OutputFolder, Sensors, count_option, out_option


def fly(
    scenario: Annotated[str, typer.Option(
        help="Scenario to fly: 'paper' (M300/ZF-F1200, §IV-A).")] = "paper",
    trials: Annotated[int, count_option("Number of trials (the paper flew 10).")] = 10,
    seed: Annotated[int, typer.Option(
        help="Run seed: initial locations and headings, every noise draw.")] = 0,
    out: Annotated[Path, out_option("Output folder.")] = Path("recordings/fly"),
    truth_hz: Annotated[float, typer.Option(
        min=1.0, help="Ground-truth sample rate (Hz).")] = 30.0,
    frames: Annotated[bool, typer.Option(
        help="Also write a few camera frames with truth boxes.")] = False,
    sensors: Sensors = None,
) -> None:
    """Fly the scenario's trials in PyBullet and write DIR/truth.csv and DIR/fly_summary.json."""
    from testbed.experiments.fly_run import run_fly
    from testbed.sensing.suite import load_sensors_config

    config = None if sensors is None else load_sensors_config(sensors)
    with OutputFolder(out):
        run_fly(scenario=scenario, trials=trials, seed=seed, out=out, truth_hz=truth_hz,
                frames=frames, sensors=config)
