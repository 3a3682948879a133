"""``dpi-testbed attack``: spoofing attacks against DPI-Mapping and what the spoof detector does.

``attack --scenario ghost|liar|replay|thief --out DIR [--trials N] [--seed S]
[--offset-sigma K]`` runs ``N`` trials of :func:`testbed.experiments.attacks.run_trial` (trial
``i`` seeded ``S + i``) and writes ``DIR/attack.json``: detection rate (trials whose attack was
in view), time to detection (median, p90) [s], share detected within 1 s, false alarms on honest
vehicles per 1000 vehicle-seconds (held in the AD table, and in view), EC messages that reached
an attacker before and after detection and without the detector, the per-trial records and every
parameter.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from testbed.commands.common import OutputFolder, count_option, out_option


def attack(
    scenario: Annotated[str, typer.Option(
        help="ghost, liar, replay, thief (or none: honest only).")],
    out: Annotated[Path, out_option("Output folder (attack.json is written there).")],
    trials: Annotated[int, count_option("Number of trials.")] = 50,
    seed: Annotated[int, typer.Option(help="Seed of trial 0 (trial i uses seed + i).")] = 0,
    offset_sigma: Annotated[float, typer.Option(
        help="Liar offset in σ of the GNSS error (Mahalanobis units of its covariance).")] = 3.0,
    duration: Annotated[float, typer.Option(
        help="Trial length (s); the attack starts at 5 s.")] = 15.0,
    restamp: Annotated[bool, typer.Option(
        help="Replay: restamp the replayed beacons (--no-restamp keeps the original time "
             "stamps).")] = True,
) -> None:
    """Run attack trials and write DIR/attack.json."""
    from tqdm import tqdm

    from testbed.errors import ConfigError
    from testbed.experiments.attacks import AttackConfig, run_trial, summarise
    from testbed.io.atomic import write_json

    try:
        cfg = AttackConfig(scenario=scenario, offset_sigma=offset_sigma, duration=duration,
                           replay_restamp=restamp)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    with OutputFolder(out):
        results = [run_trial(cfg, seed + i)
                   for i in tqdm(range(trials), desc=f"attack {scenario}", unit="trial")]
        summary = summarise(results, cfg)
        summary["seed"] = seed
        summary["trial_records"] = [
            {k: (None if isinstance(v, float) and v != v else v) for k, v in r.items()}
            for r in results]
        write_json(out / "attack.json", summary)
        rate = summary["detection_rate"]
        typer.echo(f"detection rate {'n/a' if rate is None else f'{rate:.3f}'} over "
                   f"{summary['trials_in_view']} trials in view, false alarms "
                   f"{summary['false_alarms_per_1000_vehicle_s']} per 1000 vehicle-s, EC to "
                   f"attacker after detection {summary['ec_to_attacker_after_detection']}")
