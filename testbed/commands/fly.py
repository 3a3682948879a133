"""``dpi-testbed fly``: fly a scenario and write the ground truth (and, optionally, frames)."""

from __future__ import annotations

from pathlib import Path

import typer

from testbed.cli import app


@app.command()
def fly(
    scenario: str = typer.Option("paper", help="Scenario to fly: 'paper' (M300/ZF-F1200, §IV-A)."),
    trials: int = typer.Option(10, min=1, help="Number of trials (the paper flew 10)."),
    seed: int = typer.Option(0, help="Run seed: initial locations and headings, every noise draw."),
    out: Path = typer.Option(Path("recordings/fly"), help="Output folder."),
    truth_hz: float = typer.Option(30.0, min=1.0, help="Ground-truth sample rate (Hz)."),
    frames: bool = typer.Option(False, help="Also write a few camera frames with truth boxes."),
) -> None:
    """Fly the scenario's trials in PyBullet and write DIR/truth.csv and DIR/fly_summary.json."""
    from testbed.experiments.fly_run import run_fly

    run_fly(scenario=scenario, trials=trials, seed=seed, out=out, truth_hz=truth_hz,
            frames=frames)
