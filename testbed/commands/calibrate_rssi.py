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
    import numpy as np

    from testbed.io import atomic
    from testbed.io.config import from_mapping, load_toml
    from testbed.sensing.radio import LogDistanceChannel
    from testbed.sensing.rssi_ranging import CalibrationPlan, fit_log_distance, simulate_calibration

    tables = load_toml(sensors) if sensors is not None else {}
    where = str(sensors) if sensors is not None else "defaults"
    channel = from_mapping(LogDistanceChannel, tables.get("radio", {}), f"{where} [radio]")
    plan = from_mapping(CalibrationPlan, tables.get("calibration", {}), f"{where} [calibration]")
    data = simulate_calibration(channel, plan, np.random.default_rng(seed))
    fit = fit_log_distance(data.distance_m, data.rssi_dbm, channel.reference_distance_m)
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
        _plot(out / "rssi_vs_distance.png", data, fit, channel)
        typer.echo(
            f"P0 = {fit.p0_dbm:.2f} ± {fit.p0_se_db:.2f} dBm (true {channel.p0_dbm:.2f}), "
            f"n = {fit.exponent:.3f} ± {fit.exponent_se:.3f} (true {channel.exponent:.3f}), "
            f"σ = {fit.sigma_db:.2f} dB, {fit.n_samples} samples")


def _plot(path: Path, data, fit, channel) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from testbed.io import atomic

    d = np.geomspace(data.distance_m.min(), data.distance_m.max(), 200)
    k = -10.0 * np.log10(d / fit.reference_distance_m)
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    ax.scatter(data.distance_m, data.rssi_dbm, s=6, alpha=0.4, label="received beacons")
    ax.plot(d, fit.p0_dbm + fit.exponent * k, "C3",
            label=f"fit: P0={fit.p0_dbm:.1f} dBm, n={fit.exponent:.2f}")
    ax.fill_between(d, fit.p0_dbm + fit.exponent * k - fit.sigma_db,
                    fit.p0_dbm + fit.exponent * k + fit.sigma_db, color="C3", alpha=0.15,
                    label=f"±σ = {fit.sigma_db:.2f} dB")
    ax.plot(d, channel.mean_rx_power_dbm(d), "k--", lw=1, label="true mean")
    ax.set_xscale("log")
    ax.set_xlabel("distance (m)")
    ax.set_ylabel("RSSI (dBm)")
    ax.set_title("Simulated RSSI calibration flight")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic.atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
