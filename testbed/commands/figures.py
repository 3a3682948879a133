"""``dpi-testbed figures``: the paper's figures from the testbed's own runs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from testbed.commands.common import OutputFolder, out_option


def figures(
    out: Annotated[Path, out_option("Folder for the figures.")],
    quick: Annotated[bool, typer.Option(
        help="Small runs: a smoke test of the figures, not for reporting.")] = False,
    replay: Annotated[Path | None, typer.Option(
        exists=True, file_okay=False, help="Reuse this replay folder's ranging_cdf.png instead "
        "of running the replay.")] = None,
) -> None:
    """Make the paper's figures (RSSI calibration, ranging-error CDFs, the swarm study)."""
    from testbed.experiments.figures import make_figures

    with OutputFolder(out):
        make_figures(out, quick=quick, replay_dir=replay)
