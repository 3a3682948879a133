"""``dpi-testbed bench``: run the registered benchmarks, print a table, write ``DIR/bench.json``."""

from __future__ import annotations

import dataclasses
import math
import platform
import time
from pathlib import Path
from typing import Annotated

import typer

from testbed.commands.common import OutputFolder, out_option


def bench(
    out: Annotated[Path, out_option("Output folder (bench.json is written there).")] = Path(
        "recordings/bench"),
    only: Annotated[str, typer.Option(
        help="Comma-separated group prefixes to run (default: all).")] = "",
    quick: Annotated[bool, typer.Option(
        help="Fewer repeats: a smoke run, not for reporting.")] = False,
    seed: Annotated[int, typer.Option(help="Seed for every random input.")] = 0,
) -> None:
    """Time the testbed's stages; report medians (and ratios against in-process baselines)."""
    from rich.console import Console

    from testbed.benchmarks.registry import BenchContext, discover
    from testbed.io import atomic

    registry = discover()
    prefixes = [p.strip() for p in only.split(",") if p.strip()]
    selected = {
        k: f for k, f in registry.items() if not prefixes or any(k.startswith(p) for p in prefixes)
    }
    if not selected:
        raise typer.BadParameter(f"--only {only!r} matches none of: {', '.join(registry)}")
    ctx = BenchContext(quick=quick, seed=seed)
    console = Console()
    with OutputFolder(out):
        rows = []
        for key, fn in selected.items():
            console.print(f"[dim]running {key}…[/dim]")
            rows.extend(fn(ctx))
        console.print(_table(rows))
        atomic.write_json(out / "bench.json", {
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "machine": {"python": platform.python_version(), "processor": platform.processor(),
                        "machine": platform.machine()},
            "quick": quick,
            "rows": [json_safe(dataclasses.asdict(r)) for r in rows],
        })


def json_safe(obj):
    """``obj`` with every float that is not finite (a row that could not be timed, a ratio
    against a missing baseline) replaced by None, so that bench.json stays strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def _table(rows):
    from rich.table import Table

    table = Table(title="dpi-testbed bench (medians)")
    for col in ("group", "name", "value", "unit", "baseline", "ratio", "note"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            r.group, r.name, f"{r.value:.4g}", r.unit,
            "" if r.baseline is None else f"{r.baseline:.4g}",
            "" if r.ratio is None else f"{r.ratio:.3g}", r.note,
        )
    return table
