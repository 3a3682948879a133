"""``dpi-testbed swarm``: the large-scale EC study (paper §IV-B, Fig. 6) as a Dask sweep.

``swarm --out DIR …`` runs every (uavs, max_speed, run) of the grid with the chosen EC methods,
appends each finished run to ``OUT/runs/`` (resumable: rerun the same command to finish a killed
sweep), merges ``OUT/runs.parquet`` and writes ``OUT/summary.json``, ``OUT/latency.png`` and
``OUT/rates.png`` (:mod:`testbed.swarm.sweep`, :mod:`testbed.swarm.report`).

``--tradeoff`` (or ``swarm tradeoff DIR`` on a finished sweep) also writes ``OUT/tradeoff.csv``
and ``OUT/tradeoff.png``: Hr and Dr of every method that selects by P(intended) over the
threshold, from the runs' candidate records (:mod:`testbed.swarm.tradeoff`).

``swarm diagnose --out DIR …`` puts every miss and disturbance of DPI-Mapping into one cause
(:mod:`testbed.experiments.swarm_diagnose`) and writes ``OUT/diagnose.json``.
``swarm-report`` merges several sweeps into one summary.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from testbed.commands.common import (
    NO_FAULTS,
    FaultOptions,
    OutputFolder,
    count_option,
    out_option,
    with_fault_options,
)

swarm_app = typer.Typer(no_args_is_help=False)

Methods = Annotated[str, typer.Option(
    help="EC methods, comma-separated: broadcast, feedback, feedback_rssi, dpi, dpi_confirmed, "
         "dpi_fallback, dpi_ad.")]
Runs = Annotated[int, count_option("Runs per (uavs, max_speed) cell.")]
Seed = Annotated[int, typer.Option(
    help="Sweep seed (a run's seed: seed, uavs, max_speed, run).")]
Duration = Annotated[float, typer.Option(help="Seconds of EC traffic per run.")]
VdCoverage = Annotated[str, typer.Option(
    help="VD coverage: ring (cameras' ±27.9° elevation band) or sphere (every direction).")]
DetectorEval = Annotated[Path | None, typer.Option(
    "--detector-eval", "--vd-profile",
    exists=True, dir_okay=False, help="detector_eval.json (dpi-testbed detector eval) or "
    "vd_profile.json (dpi-testbed crowd) whose camera recall, false positives and errors "
    "replace the assumed defaults.")]
SelectProbability = Annotated[str, typer.Option(
    help="DPI addresses a track, feedback a replying neighbour, when P(intended receiver) "
         "under its estimate (the track's; the reply's GNSS and, for feedback_rssi, RSSI "
         "error) is at least this (0.1: a miss costs 9 disturbances), or 'mean': when its mean "
         "satisfies the rule (the paper's).")]


@swarm_app.callback(invoke_without_command=True)
@with_fault_options
def swarm(
    ctx: typer.Context,
    out: Annotated[Path | None, out_option(
        "Output folder (runs/, runs.parquet, summary.json, PNGs); required for a sweep.")] = None,
    uavs: Annotated[str, typer.Option(help="Swarm sizes, comma-separated.")] = (
        "40,60,80,100,120,140"),
    max_speed: Annotated[str, typer.Option(
        help="Maximum speeds (m/s), comma-separated.")] = "20,40,60",
    runs: Runs = 200,
    duration: Duration = 10.0,
    methods: Methods = "broadcast,feedback,dpi",
    seed: Seed = 0,
    workers: Annotated[int, typer.Option(
        min=1, help="LocalCluster workers (ignored with --scheduler).")] = 1,
    scheduler: Annotated[str, typer.Option(
        help="Dask scheduler address, e.g. tcp://HOST:8786: runs go to its workers (which "
             "need this package installed); an error if it does not answer within 5 s.")] = "",
    processes: Annotated[bool | None, typer.Option(
        "--processes/--threads", help="Worker processes or threads (default: threads for one "
        "worker, processes for more).")] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
    vd_coverage: VdCoverage = "ring",
    detector_eval: DetectorEval = None,
    select_probability: SelectProbability = "0.1",
    auth: Annotated[str, typer.Option(
        help="Beacon authentication: none, unsigned (v1 wire packets, no tag), ed25519 or "
             "hmac (signed at the sender, verified at every DPI receiver; the names of keys "
             "generate --scheme).")] = "none",
    faults: FaultOptions = NO_FAULTS,
    tradeoff: Annotated[bool, typer.Option(
        "--tradeoff", help="Also write tradeoff.csv and tradeoff.png: Hr against Dr over the "
        "selection threshold for every method that selects by P(intended).")] = False,
) -> None:
    """Sweep the EC study (latency, hit rate, disturbance rate) on Dask; resumable."""
    if ctx.invoked_subcommand is not None:
        return
    if out is None:
        raise typer.BadParameter("required for a sweep", param_hint="'--out'")
    from testbed.swarm.report import write_report
    from testbed.swarm.sweep import SweepSpec, parse_list, read_parquet_rows, run_sweep

    spec = SweepSpec(uavs=parse_list(uavs, int, "uavs"),
                     max_speeds=parse_list(max_speed, float, "max-speed"), runs=runs,
                     duration_s=duration, methods=parse_list(methods, str, "methods"), seed=seed,
                     vd_coverage=vd_coverage,
                     detector_eval=str(detector_eval) if detector_eval else None,
                     faults=faults.config(), auth=auth,
                     select_probability=_probability_or_mean(select_probability))
    with OutputFolder(out):
        path = run_sweep(spec, out, workers=workers, scheduler=scheduler or None,
                         processes=processes, progress=progress)
        s = write_report(read_parquet_rows(path), out)
        for k, v in s["comparison"]["mean_over_cells"].items():
            typer.echo(f"  {k}: {v:.4f}")
        for k, v in s["comparison"]["floors"].items():
            typer.echo(f"  floor {k}: {'met' if v else 'NOT met'}")
        if tradeoff:
            _write_tradeoff(out)


@swarm_app.command("tradeoff")
def tradeoff_command(
    folder: Annotated[Path, typer.Argument(
        exists=True, file_okay=False, help="A sweep folder (made with a selection threshold).")],
) -> None:
    """Hr–Dr trade-off over the selection threshold of a finished sweep: writes
    FOLDER/tradeoff.csv and FOLDER/tradeoff.png from its runs' candidate records."""
    _write_tradeoff(folder)


def _write_tradeoff(folder: Path) -> None:
    from testbed.swarm.tradeoff import write_tradeoff

    t = write_tradeoff(folder)
    typer.echo(f"tradeoff.csv, tradeoff.png in {folder}; operating points at "
               f"{t['threshold']:g} (Hr, Dr):")
    for name, (hr, dr) in t["points"].items():
        typer.echo(f"  {name}: {hr:.4f}, {dr:.4f}")


def _probability_or_mean(text: str) -> float | None:
    from testbed.swarm.sweep import SweepError

    if text.strip().lower() == "mean":
        return None
    try:
        return float(text)
    except ValueError:
        raise SweepError(f"--select-probability: a probability in (0, 1) or 'mean', got "
                         f"{text!r}") from None


@swarm_app.command("diagnose")
def diagnose(
    out: Annotated[Path, out_option("Output folder (diagnose.json is written there).")],
    uavs: Annotated[int, typer.Option(min=10, help="Swarm size.")] = 40,
    max_speed: Annotated[float, typer.Option(help="Maximum speed (m/s).")] = 20.0,
    runs: Runs = 1,
    duration: Duration = 10.0,
    methods: Annotated[str, typer.Option(
        help="DPI variants to diagnose, comma-separated: dpi, dpi_confirmed, dpi_fallback, "
             "dpi_ad.")] = "dpi",
    seed: Seed = 0,
    vd_coverage: VdCoverage = "ring",
    detector_eval: DetectorEval = None,
    select_probability: SelectProbability = "0.1",
) -> None:
    """Why DPI-Mapping misses intended receivers and disturbs unintended ones: every miss and
    disturbance of runs 0…RUNS−1 of the (uavs, max_speed) cell in one cause, summed."""
    import dataclasses

    from testbed.swarm.sweep import SweepError, SweepSpec, parse_list

    names = parse_list(methods, str, "methods")
    if bad := [m for m in names if not m.startswith("dpi")]:
        raise SweepError(f"--methods: only DPI variants can be diagnosed, not {', '.join(bad)}")
    spec = SweepSpec(uavs=(uavs,), max_speeds=(max_speed,), runs=runs, duration_s=duration,
                     methods=names, seed=seed, vd_coverage=vd_coverage,
                     detector_eval=str(detector_eval) if detector_eval else None,
                     select_probability=_probability_or_mean(select_probability))
    cell = spec.study_config(uavs, max_speed)
    result = {"uavs": uavs, "max_speed": max_speed, "runs": runs, "duration_s": duration,
              "seed": seed, "vd_coverage": vd_coverage, "methods": {}}
    for method in names:
        d = _diagnosis(dataclasses.replace(cell, methods=(method,)), seed, runs, method)
        result["methods"][method] = d
        typer.echo(f"{method}: hit rate {_rate(d['hit_rate'])}, disturbance rate "
                   f"{_rate(d['disturbance_rate'])}, mapping accuracy "
                   f"{_rate(d['mapping_accuracy'])}")
    from testbed.io import atomic

    with OutputFolder(out):
        atomic.write_json(out / "diagnose.json", result)


def _diagnosis(cfg, seed: int, runs: int, method: str) -> dict:
    """The summed breakdown of runs 0…runs−1 of ``method``, with its rates."""
    import numpy as np

    from testbed.experiments.swarm_diagnose import diagnose_run

    total, rows = None, []
    for run in range(runs):
        b, row = diagnose_run(cfg, seed, run, method)
        total = b if total is None else total + b
        rows.append(row)
    d = total.as_dict()
    d["hit_rate"] = d["ri"] / (d["ri"] + d["ni"]) if d["ri"] + d["ni"] else None
    d["disturbance_rate"] = d["ru"] / (d["ru"] + d["ri"]) if d["ru"] + d["ri"] else None
    d["mapping_accuracy"] = float(np.nanmean([r["mapping_accuracy"] for r in rows]))
    return d


def _rate(value: float | None) -> str:
    return "-" if value is None else f"{value:.4f}"


def swarm_report(
    out: Annotated[Path, out_option("Folder for summary.json, latency.png, rates.png.")],
    sweep: Annotated[list[str], typer.Option(
        help="A sweep folder, optionally DIR=SUFFIX: its methods are renamed METHOD@SUFFIX "
             "(repeat).")],
) -> None:
    """One summary of several sweeps of the same grid (e.g. variants run separately)."""
    from testbed.swarm.report import write_report
    from testbed.swarm.sweep import SweepError, read_parquet_rows

    rows = []
    for item in sweep:
        folder, _, suffix = item.partition("=")
        path = Path(folder) / "runs.parquet"
        if not path.exists():
            raise SweepError(f"--sweep {folder}: no runs.parquet (run the sweep first)")
        for r in read_parquet_rows(path):
            if suffix:
                r["method"] = f"{r['method']}@{suffix}"
            rows.append(r)
    with OutputFolder(out):
        write_report(rows, out)
        typer.echo(f"{len(rows)} rows")
