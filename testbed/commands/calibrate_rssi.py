"""``dpi-testbed calibrate-rssi``: simulate a calibration flight, fit the RSSI–distance model.

Writes ``DIR/rssi_fit.json`` (the fit, its standard errors, the residual σ, the sample counts and
the true simulated values) and ``DIR/rssi_vs_distance.png`` (RSSI against log distance with the
fitted and true curves).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from testbed.commands.common import OutputFolder, Sensors, out_option


def calibrate_rssi(
    out: Annotated[Path, out_option("Output folder for rssi_fit.json and the plot.")],
    seed: Annotated[int, typer.Option(help="Seed of the shadowing draws.")] = 0,
    sensors: Sensors = None,
) -> None:
    """Fit P0 and the path-loss exponent to a simulated calibration flight (paper Fig. 5a).

    The radio and calibration tables of --sensors define the channel and the flight.
    """
    from testbed.io import atomic
    from testbed.io.config import from_mapping, load_toml
    from testbed.sensing.radio import LogDistanceChannel
    from testbed.sensing.rssi_ranging import CalibrationPlan, calibrate, plot_calibration

    tables = load_toml(sensors) if sensors is not None else {}
    where = str(sensors) if sensors is not None else "defaults"
    channel = from_mapping(LogDistanceChannel, tables.get("radio", {}), f"{where} [radio]")
    plan = from_mapping(CalibrationPlan, tables.get("calibration", {}), f"{where} [calibration]")
    data, fit = calibrate(channel, plan, seed)
    result = {
        **fit.to_dict(),
        "lost": data.lost,
        "seed": seed,
        "truth": {"p0_dbm": channel.p0_dbm, "exponent": channel.exponent,
                  "sigma_db": channel.shadowing_sigma_db},
        "plan": {"min_distance_m": plan.min_distance_m, "max_distance_m": plan.max_distance_m,
                 "steps": plan.steps, "beacons_per_step": plan.beacons_per_step},
    }
    with OutputFolder(out):
        atomic.write_json(out / "rssi_fit.json", result)
        plot_calibration(out / "rssi_vs_distance.png", data, fit, channel)
        typer.echo(
            f"P0 = {fit.p0_dbm:.2f} ± {fit.p0_se_db:.2f} dBm (true {channel.p0_dbm:.2f}), "
            f"n = {fit.exponent:.3f} ± {fit.exponent_se:.3f} (true {channel.exponent:.3f}), "
            f"σ = {fit.sigma_db:.2f} dB, {fit.n_samples} samples")
