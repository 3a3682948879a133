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
    packet_loss: float = typer.Option(0.0, help="Fault: beacon loss probability (i.i.d.)."),
    burst_length: float = typer.Option(0.0, help="Fault: mean burst length in beacons "
                                       "(Gilbert–Elliott at --packet-loss mean loss)."),
    detector_miss: float = typer.Option(0.0, help="Fault: probability a camera detection is lost."),
    fault_span: str = typer.Option("", help="Fault: when loss/misses apply, START:END s "
                                   "(default: always)."),
    sensor_dropout: list[str] = typer.Option(None, help="Fault: SENSOR:START:END (camera|radar)."),
    gnss_outage: list[str] = typer.Option(None, help="Fault: the ZF's GNSS out, START:END s."),
    clock_offset: float = typer.Option(0.0, help="Fault: ZF clock offset (s) in its beacons."),
    weights: Path = typer.Option(None, help="Detector weights (default: the shipped model)."),
    range_model: Path = typer.Option(None, help="Range-from-box model JSON (default: shipped)."),
) -> None:
    """Replay the M300/ZF-F1200 experiment: ranging-error CDFs of AD, VD, radar and DPI."""
    from testbed.experiments.replay import ReplayConfig, run_replay
    from testbed.sensing.suite import load_sensors_config

    faults = _faults(packet_loss, burst_length, detector_miss, fault_span, sensor_dropout or [],
                     gnss_outage or [], clock_offset)
    traj = None if not trajectory or trajectory[0] is None else tuple(str(p) for p in trajectory)
    cfg = ReplayConfig(trials=trials, seed=seed, camera_hz=camera_hz, width=width,
                       height=height, record=not no_rrd, workers=workers, trajectory=traj,
                       sensors=load_sensors_config(sensors),
                       calibration_error=not no_calibration_error, faults=faults,
                       weights=None if weights is None else str(weights),
                       range_model=None if range_model is None else str(range_model))
    run_replay(cfg, out)


def _faults(packet_loss, burst_length, detector_miss, fault_span, dropouts, outages, offset):
    """The fault model of the CLI options (None when every option is off): the shared parser of
    :func:`testbed.trust.faults.faults_from_options`, with the GNSS outages and the clock offset on
    the
    ZF-F1200 (the only beacon sender the M300 hears)."""
    from testbed.experiments.fly_run import PAPER_D_IDS, TARGET
    from testbed.trust.faults import faults_from_options

    zf = PAPER_D_IDS[TARGET]
    return faults_from_options(
        packet_loss=packet_loss, burst_length=burst_length, detector_miss=detector_miss,
        fault_span=fault_span, sensor_dropouts=dropouts,
        gnss_outages=[f"{zf}:{o}" for o in outages],
        clock_offsets=[f"{zf}:{offset}"] if offset else [])
