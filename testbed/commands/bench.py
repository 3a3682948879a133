"""``dpi-testbed bench``: run the registered benchmarks, print a table, write ``bench.json``."""

from __future__ import annotations

import dataclasses
import platform
import time
from pathlib import Path

import typer

from testbed.cli import app


@app.command()
def bench(
    out: Path = typer.Option(Path("bench.json"), help="Where to write the JSON results."),
    only: str = typer.Option("", help="Comma-separated group prefixes to run (default: all)."),
    quick: bool = typer.Option(False, help="Fewer repeats: a smoke run, not for reporting."),
    seed: int = typer.Option(0, help="Seed for every random input."),
) -> None:
    """Time the testbed's stages; report medians (and ratios against in-process baselines)."""
    from rich.console import Console
    from rich.table import Table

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
    rows = []
    for key, fn in selected.items():
        console.print(f"[dim]running {key}…[/dim]")
        rows.extend(fn(ctx))
    table = Table(title="dpi-testbed bench (medians)")
    for col in ("group", "name", "value", "unit", "baseline", "ratio", "note"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            r.group, r.name, f"{r.value:.4g}", r.unit,
            "" if r.baseline is None else f"{r.baseline:.4g}",
            "" if r.ratio is None else f"{r.ratio:.3g}", r.note,
        )
    console.print(table)
    atomic.write_json(out, {
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": {"python": platform.python_version(), "processor": platform.processor(),
                    "machine": platform.machine()},
        "quick": quick,
        "rows": [dataclasses.asdict(r) for r in rows],
    })
    console.print(f"wrote {out}")
