"""``dpi-testbed replay``: the paper's M300/ZF-F1200 experiment end to end (the main job).

The fault options are those of ``swarm`` (:func:`testbed.commands.common.with_fault_options`);
a GNSS outage or clock offset without a D-ID applies to the ZF-F1200, the only beacon sender the
M300 hears. Manoeuvres are refused: the replay's flights are fixed trajectories.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from testbed.commands.common import (
    NO_FAULTS,
    FaultOptions,
    OutputFolder,
    Sensors,
    count_option,
    out_option,
    with_fault_options,
)
from testbed.commands.inputs import check_range_model, check_trajectory, check_weights


@with_fault_options
def replay(
    trials: Annotated[int, count_option("Trials (the paper flew 10).")] = 10,
    seed: Annotated[int, typer.Option(help="Run seed: trial geometry, every noise draw.")] = 0,
    out: Annotated[Path, out_option("Output folder.")] = Path("recordings/replay"),
    camera_hz: Annotated[float, typer.Option(help="Camera frame rate (Hz).")] = 30.0,
    width: Annotated[int, typer.Option(help="Camera image width (px).")] = 640,
    height: Annotated[int, typer.Option(help="Camera image height (px).")] = 480,
    trajectory: Annotated[list[Path] | None, typer.Option(
        exists=True, dir_okay=False,
        help="Replay recorded flights instead (CSV import format): give it twice, the M300's "
             "file then the ZF-F1200's.")] = None,
    rrd: Annotated[bool, typer.Option(help="Write the rerun recording replay.rrd.")] = True,
    workers: Annotated[int, typer.Option(
        min=1, help="Worker processes (one trial each at a time).")] = 2,
    calibration_error: Annotated[bool, typer.Option(
        help="Camera calibration errors (--no-calibration-error: perfect calibration, an "
             "ablation).")] = True,
    sensors: Sensors = None,
    weights: Annotated[Path | None, typer.Option(
        help="Detector weights (default: the shipped model).")] = None,
    range_model: Annotated[Path | None, typer.Option(
        help="Range-from-box model JSON (default: shipped).")] = None,
    faults: FaultOptions = NO_FAULTS,
) -> None:
    """Replay the M300/ZF-F1200 experiment: ranging-error CDFs of AD, VD, radar and DPI."""
    from testbed.experiments.fly_run import PAPER_D_IDS, TARGET
    from testbed.experiments.replay import ReplayConfig, run_replay
    from testbed.sensing.suite import load_sensors_config

    zf = PAPER_D_IDS[TARGET]
    fault_config = faults.config(default_d_id=zf, senders={zf}, unsupported={
        "manoeuvre": "the replay flies fixed trajectories"})
    traj = check_trajectory(trajectory)
    check_weights(weights)
    check_range_model(range_model)
    cfg = ReplayConfig(trials=trials, seed=seed, camera_hz=camera_hz, width=width,
                       height=height, record=rrd, workers=workers, trajectory=traj,
                       sensors=load_sensors_config(sensors),
                       calibration_error=calibration_error, faults=fault_config,
                       weights=None if weights is None else str(weights),
                       range_model=None if range_model is None else str(range_model))
    with OutputFolder(out):
        run_replay(cfg, out)
