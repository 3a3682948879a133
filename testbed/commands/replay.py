"""``dpi-testbed replay``: the paper's M300/ZF-F1200 experiment end to end (the main job)."""

from __future__ import annotations

from pathlib import Path

import typer

from testbed.cli import app


@app.command()
def replay(
    trials: int = typer.Option(10, min=1, help="Trials (the paper flew 10)."),
    seed: int = typer.Option(0, help="Run seed: trial geometry, every noise draw."),
    out: Path = typer.Option(Path("recordings/replay"), help="Output folder."),
    camera_hz: float = typer.Option(30.0, help="Camera frame rate (Hz)."),
    width: int = typer.Option(640, help="Camera image width (px)."),
    height: int = typer.Option(480, help="Camera image height (px)."),
    trajectory: tuple[Path, Path] | None = typer.Option(
        None, help="Replay recorded flights instead: M300.csv ZF.csv (CSV import format)."),
    no_rrd: bool = typer.Option(False, "--no-rrd", help="Skip the rerun recording."),
    workers: int = typer.Option(2, min=1, help="Worker processes (one trial each at a time)."),
    no_calibration_error: bool = typer.Option(
        False, "--no-calibration-error", help="Perfect camera calibration (ablation)."),
    sensors: Path = typer.Option(None, help="Sensor config TOML (default configs/sensors.toml)."),
    weights: Path = typer.Option(None, help="Detector weights (default: the shipped model)."),
    range_model: Path = typer.Option(None, help="Range-from-box model JSON (default: shipped)."),
) -> None:
    """Replay the M300/ZF-F1200 experiment: ranging-error CDFs of AD, VD, radar and DPI."""
    from testbed.experiments.replay import ReplayConfig, run_replay
    from testbed.sensors import load_sensors_config

    traj = None if not trajectory or trajectory[0] is None else tuple(str(p) for p in trajectory)
    cfg = ReplayConfig(trials=trials, seed=seed, camera_hz=camera_hz, width=width,
                       height=height, record=not no_rrd, workers=workers, trajectory=traj,
                       sensors=load_sensors_config(sensors),
                       calibration_error=not no_calibration_error,
                       weights=None if weights is None else str(weights),
                       range_model=None if range_model is None else str(range_model))
    run_replay(cfg, out)
