"""The paper's figures that the testbed reproduces, made by one call (``dpi-testbed figures``).

:func:`make_figures` runs the RSSI calibration flight (Fig. 5a), the replay (Fig. 5b) and an EC
sweep (Fig. 6) through the same library functions the ``calibrate-rssi``, ``replay`` and
``swarm`` commands use, then copies their plots into one folder under stable names:
``fig5a_rssi_fit.png``, ``fig5b_ranging_cdf.png``, ``fig6_latency.png``, ``fig6_rates.png``.

The default recipe is the paper's replay (10 trials, seed 0) and a modest sweep (40 and 140 UAVs
at 20 and 60 m/s, 5 runs per cell, ring cameras); ``quick`` is the replay's short configuration
(2 trials, camera at 10 Hz) and a 1-cell, 2-run sweep.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

from testbed.experiments.replay import ReplayConfig, run_replay
from testbed.io import atomic
from testbed.swarm.sweep import SweepSpec, read_parquet_rows, run_sweep

#: The names of the copied figures, by the output each is taken from.
FIGURE_NAMES = {
    "rssi_vs_distance.png": "fig5a_rssi_fit.png",
    "ranging_cdf.png": "fig5b_ranging_cdf.png",
    "latency.png": "fig6_latency.png",
    "rates.png": "fig6_rates.png",
}


class FiguresError(ValueError):
    """A bad input of :func:`make_figures` (named in the message)."""


@dataclasses.dataclass(frozen=True)
class FigureRecipe:
    """What :func:`make_figures` runs: the calibration seed, the replay and the sweep."""

    rssi_seed: int = 1
    replay: ReplayConfig = dataclasses.field(
        default_factory=lambda: ReplayConfig(record=False))
    sweep: SweepSpec = dataclasses.field(
        default_factory=lambda: SweepSpec(uavs=(40, 140), max_speeds=(20.0, 60.0), runs=5))
    workers: int = 2


def quick_recipe() -> FigureRecipe:
    """The short replay (2 trials, camera at 10 Hz) and a 1-cell, 2-run sweep."""
    return FigureRecipe(replay=ReplayConfig(trials=2, camera_hz=10.0, record=False),
                        sweep=SweepSpec(uavs=(40,), max_speeds=(20.0,), runs=2))


def make_figures(out: Path, quick: bool = False, progress: bool = True,
                 replay_dir: Path | None = None, recipe: FigureRecipe | None = None,
                 work_dir: Path | None = None) -> list[Path]:
    """Make the four figures into ``out``; returns their paths.

    ``replay_dir``: reuse that replay folder's ``ranging_cdf.png`` instead of running the replay.
    ``recipe``: what to run (default: :func:`quick_recipe` when ``quick``, else
    :class:`FigureRecipe`). ``work_dir``: where the runs write their outputs (default: a
    temporary folder, removed at the end).
    """
    recipe = recipe or (quick_recipe() if quick else FigureRecipe())
    if replay_dir is not None and not (Path(replay_dir) / "ranging_cdf.png").is_file():
        raise FiguresError(f"replay_dir {replay_dir}: no ranging_cdf.png (run the replay first)")
    with tempfile.TemporaryDirectory(prefix="dpi-figures-") as tmp:
        work = Path(work_dir) if work_dir is not None else Path(tmp)
        sources = [rssi_figure(work / "calibrate-rssi", recipe.rssi_seed),
                   replay_figure(work / "replay", recipe.replay, replay_dir, progress),
                   *swarm_figures(work / "swarm", recipe.sweep, recipe.workers, progress)]
        return copy_figures(sources, Path(out))


def rssi_figure(folder: Path, seed: int) -> Path:
    """Fig. 5a as ``calibrate-rssi`` draws it, with the built-in radio and calibration plan."""
    from testbed.sensing.radio import LogDistanceChannel
    from testbed.sensing.rssi_ranging import CalibrationPlan, calibrate, plot_calibration

    channel = LogDistanceChannel()
    data, fit = calibrate(channel, CalibrationPlan(), seed)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "rssi_vs_distance.png"
    plot_calibration(path, data, fit, channel)
    return path


def replay_figure(folder: Path, cfg: ReplayConfig, replay_dir: Path | None,
                  progress: bool) -> Path:
    """Fig. 5b: the replay's ranging-error CDF, from ``replay_dir`` or a new run."""
    if replay_dir is not None:
        return Path(replay_dir) / "ranging_cdf.png"
    from rich.console import Console

    run_replay(cfg, folder, console=Console(quiet=not progress))
    return folder / "ranging_cdf.png"


def swarm_figures(folder: Path, spec: SweepSpec, workers: int, progress: bool) -> list[Path]:
    """Fig. 6 (a) and (b): the sweep's latency and Hr/Dr plots."""
    from testbed.swarm.report import write_report

    path = run_sweep(spec, folder, workers=workers, progress=progress)
    write_report(read_parquet_rows(path), folder)
    return [folder / "latency.png", folder / "rates.png"]


def copy_figures(sources: list[Path], out: Path) -> list[Path]:
    """Copy each source plot into ``out`` under its name in :data:`FIGURE_NAMES`."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for src in sources:
        written.append(atomic.write_bytes(out / FIGURE_NAMES[src.name], src.read_bytes()))
    return written
