"""``dpi-testbed crowd``: DPI-Mapping from pixels with many UAVs in the observer's view."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from testbed.commands.common import OutputFolder, Sensors, count_option, out_option
from testbed.commands.inputs import check_range_model, check_weights


def crowd(
    targets: Annotated[list[int] | None, typer.Option(
        help="Targets N in front of the observer (mixed quad/hex airframes); repeat it "
             "(--targets 4 --targets 8 …) for one run per N in OUT/nN and the figures "
             "against N in OUT.")] = None,
    trials: Annotated[int, count_option("Trials (trial i is drawn from the seed and i).")] = 3,
    seed: Annotated[int, typer.Option(help="Run seed: paths, every noise draw.")] = 0,
    duration: Annotated[float, typer.Option(help="Trial length (s).")] = 30.0,
    scene: Annotated[str, typer.Option(
        help="random (N targets on random waypoints) or crossing (two hexes crossing in front "
             "of the observer; --targets is ignored).")] = "random",
    out: Annotated[Path, out_option("Output folder.")] = Path("recordings/crowd"),
    camera_hz: Annotated[float, typer.Option(help="Camera frame rate (Hz).")] = 10.0,
    width: Annotated[int, typer.Option(help="Camera image width (px).")] = 640,
    height: Annotated[int, typer.Option(help="Camera image height (px).")] = 480,
    workers: Annotated[int, typer.Option(
        min=1, help="Worker processes (one trial each at a time).")] = 2,
    rrd: Annotated[bool, typer.Option(
        help="Write the rerun recording crowd.rrd (boxes labelled with their D-IDs).")] = False,
    calibration_error: Annotated[bool, typer.Option(
        help="Camera calibration errors (--no-calibration-error: perfect calibration).")] = True,
    sensors: Sensors = None,
    weights: Annotated[Path | None, typer.Option(
        help="Detector weights (default: the shipped model).")] = None,
    range_model: Annotated[Path | None, typer.Option(
        help="Range-from-box model JSON (default: shipped).")] = None,
    range_estimator: Annotated[str, typer.Option(
        "--range", help="The camera's range: learned (the shipped range head) or box "
                        "(from the box size).")] = "learned",
    rig: Annotated[str, typer.Option(
        help="The observer's cameras: gimbal (the H20-like camera, pointed at the heard crowd) "
             "or omni (six body-fixed 90° cameras covering the sphere).")] = "gimbal",
    rig_size: Annotated[int, typer.Option(help="The omni rig's face size (px).")] = 640,
    layout: Annotated[str, typer.Option(
        help="front (the targets' box ahead of the observer) or around (a box centred on it, "
             "for the omni rig).")] = "front",
    colour_confusion: Annotated[str, typer.Option(
        help="Measured colour confusion JSON that sets the camera's colour confidence "
             "(default: shipped; 'none': labels taken as certain).")] = "shipped",
) -> None:
    """Many UAVs in view: IDF1/MOTA/GOSPA of the fused tracks and D-ID mapping accuracy."""
    from detectors.colour_confusion import COLOUR_CONFUSION_PATH
    from testbed.experiments.crowd import CrowdConfig, run_crowd
    from testbed.experiments.crowd_scenario import CrowdScenarioConfig
    from testbed.sensing.suite import load_sensors_config

    check_weights(weights)
    check_range_model(range_model)
    confusion = {"shipped": str(COLOUR_CONFUSION_PATH), "none": None}.get(
        colour_confusion, colour_confusion)
    if confusion is not None and not Path(confusion).is_file():
        from detectors.errors import DatasetError

        raise DatasetError(f"--colour-confusion {confusion}: file not found")
    counts = [2] if scene == "crossing" else (targets or [8])
    cfgs = [CrowdConfig(trials=trials, seed=seed, scene=scene, camera_hz=camera_hz,
                        scenario=CrowdScenarioConfig(targets=n, duration=duration,
                                                     layout=layout),
                        width=width, height=height, workers=workers, record=rrd,
                        sensors=load_sensors_config(sensors),
                        calibration_error=calibration_error,
                        weights=None if weights is None else str(weights),
                        range_model=None if range_model is None else str(range_model),
                        range_estimator=range_estimator, colour_confusion=confusion, rig=rig,
                        rig_size=rig_size) for n in counts]
    with OutputFolder(out):
        if len(cfgs) == 1:
            run_crowd(cfgs[0], out)
        else:
            from testbed.experiments.crowd_report import plot_against_targets

            runs = {c.scenario.targets: run_crowd(c, out / f"n{c.scenario.targets}")
                    for c in cfgs}
            plot_against_targets(runs, out)
