"""``dpi-testbed regress``: the replay's ranging-error distributions against the reference.

``regress --run DIR`` compares a finished replay folder (``errors.csv``, ``summary.json``);
without ``--run`` it runs the reference's ``full`` configuration (the default replay, or
``short`` with ``--short``) into ``--out``. It prints one row per method (p50 and p90 with the
reference's and their tolerances, the KS distance and its tolerance) and exits 1 when any method
drifted (:func:`testbed.experiments.regression.compare`). ``--update`` rewrites the compared
configuration's entry of the reference (atomically) instead of failing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from testbed.commands.common import OutputFolder, Sensors, out_option
from testbed.errors import ConfigError

HEADER = (f"{'method':<12} {'p50':>8} {'ref p50':>8} {'± tol':>7} {'p90':>8} {'ref p90':>8} "
          f"{'± tol':>7} {'KS':>6} {'KS tol':>6}  result")


def regress(
    run: Annotated[Path | None, typer.Option(
        exists=True, file_okay=False, help="A finished replay folder (errors.csv, "
        "summary.json) to compare; default: run the replay now.")] = None,
    short: Annotated[bool, typer.Option(
        help="Run the reference's short configuration (2 trials, 10 Hz camera) instead of the "
             "full default replay.")] = False,
    out: Annotated[Path | None, out_option(
        "Folder for the replay it runs (default: recordings/regression/full or short).")] = None,
    sensors: Sensors = None,
    workers: Annotated[int, typer.Option(
        min=1, help="Worker processes of the replay it runs.")] = 2,
    reference: Annotated[Path | None, typer.Option(
        dir_okay=False, help="Reference JSON (default: "
        "recordings/reference/replay_reference.json).")] = None,
    update: Annotated[bool, typer.Option(
        help="Rewrite the compared configuration's reference entry from this run.")] = False,
) -> None:
    """Compare the replay's error distributions with the committed reference; exit 1 on drift."""
    from testbed.experiments import regression

    ref_path = reference if reference is not None else regression.REFERENCE_PATH
    if run is not None and (short or out is not None or sensors is not None):
        raise ConfigError("--run: compares an existing replay; --short, --out and --sensors "
                          "apply only when regress runs the replay itself")
    if update and sensors is not None:
        raise ConfigError("--update: the reference is of the default sensors; drop --sensors")
    if run is not None:
        name, rows = regression.config_of_run(run), regression.read_errors(run)
    else:
        name, rows = _run_replay("short" if short else "full", out, sensors, workers)
    entry = _entry(ref_path, name, update)
    failed = False
    if entry is not None:
        rows_ = regression.method_rows(regression.compare(rows, entry["methods"]))
        _print_table(name, rows_)
        failed = not all(r["passed"] for r in rows_)
    if update:
        typer.echo(f"wrote {regression.update_reference(name, rows, ref_path)} ({name})")
    elif failed:
        typer.echo(f"regress: the {name} replay drifted from the reference")
        raise typer.Exit(1)


def _run_replay(name: str, out: Path | None, sensors: Path | None, workers: int):
    from testbed.experiments.regression import run_config
    from testbed.sensing.suite import load_sensors_config

    out = out if out is not None else Path("recordings/regression") / name
    with OutputFolder(out):
        rows = run_config(name, out, sensors=load_sensors_config(sensors), workers=workers)
    return name, rows


def _entry(path: Path, name: str, update: bool) -> dict | None:
    """Configuration ``name``'s reference entry; None when ``update`` creates it."""
    from testbed.experiments.regression import load_reference

    if update and not Path(path).exists():
        return None
    entry = load_reference(path).get("configs", {}).get(name)
    if entry is None and not update:
        raise ConfigError(f"{path}: no {name!r} configuration (make it: dpi-testbed regress "
                          f"--update{' --short' if name == 'short' else ''})")
    return entry


def _print_table(name: str, rows: list[dict]) -> None:
    typer.echo(f"{name} replay against the reference (|error| in m):")
    typer.echo(HEADER)
    for r in rows:
        if r.get("missing"):
            typer.echo(f"{r['method']:<12} {'missing from the run':>57}  FAIL")
            continue
        typer.echo(f"{r['method']:<12} {r['p50']:8.4f} {r['ref_p50']:8.4f} {r['p50_tol']:7.4f} "
                   f"{r['p90']:8.4f} {r['ref_p90']:8.4f} {r['p90_tol']:7.4f} {r['ks']:6.3f} "
                   f"{r['ks_tol']:6.3f}  {'pass' if r['passed'] else 'FAIL'}")
