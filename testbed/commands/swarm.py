"""``dpi-testbed swarm``: the large-scale EC study (paper §IV-B, Fig. 6) as a Dask sweep.

Runs every (uavs, max_speed, run) of the grid with the chosen EC methods, appends each finished
run to ``OUT/runs/`` (resumable: rerun the same command to finish a killed sweep), merges
``OUT/runs.parquet`` and writes ``OUT/summary.json``, ``OUT/latency.png`` and ``OUT/rates.png``
(:mod:`testbed.swarm.sweep`, :mod:`testbed.swarm.report`).
"""

from __future__ import annotations

from pathlib import Path

import typer

from testbed.cli import app


@app.command()
def swarm(
    out: Path = typer.Option(..., help="Output folder (runs/, runs.parquet, summary.json, PNGs)."),
    uavs: str = typer.Option("40,60,80,100,120,140", help="Swarm sizes, comma-separated."),
    max_speed: str = typer.Option("20,40,60", help="Maximum speeds [m/s], comma-separated."),
    runs: int = typer.Option(200, help="Runs per (uavs, max_speed) cell."),
    duration: float = typer.Option(10.0, help="Seconds of EC traffic per run."),
    methods: str = typer.Option("broadcast,feedback,dpi",
                                help="EC methods: broadcast, feedback, feedback_rssi, dpi, "
                                     "dpi_confirmed, dpi_fallback, dpi_ad."),
    seed: int = typer.Option(0, help="Sweep seed (a run's seed: seed, uavs, max_speed, run)."),
    workers: int = typer.Option(1, help="LocalCluster workers (ignored with --scheduler)."),
    scheduler: str = typer.Option("", help="Dask scheduler address, e.g. tcp://HOST:8786."),
    processes: bool = typer.Option(None, "--processes/--threads",
                                   help="Worker processes or threads (default: threads for "
                                        "one worker, processes for more)."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
    vd_coverage: str = typer.Option("ring", help="VD coverage: ring (cameras' ±27.9° elevation "
                                                 "band) or sphere (every direction)."),
    detector_eval: Path = typer.Option(None, help="detector_eval.json whose camera recall, "
                                                  "false positives and errors replace the "
                                                  "assumed defaults."),
    packet_loss: float = typer.Option(0.0, help="Fault: beacon loss probability per link "
                                      "(i.i.d.) at the DPI receivers."),
    burst_length: float = typer.Option(0.0, help="Fault: mean burst length in beacons "
                                       "(Gilbert–Elliott per link at --packet-loss mean loss)."),
    detector_miss: float = typer.Option(0.0, help="Fault: probability a VD detection is lost."),
    fault_span: str = typer.Option("", help="Fault: when loss/misses apply, START:END s "
                                   "(default: always)."),
    sensor_dropout: list[str] = typer.Option(None, help="Fault: SENSOR:START:END (camera|radar), "
                                             "every UAV."),
    gnss_outage: list[str] = typer.Option(None, help="Fault: [D_ID:]START:END s, a sender's "
                                          "GNSS out (no D-ID: every UAV)."),
    gnss_outage_mode: str = typer.Option("drop", help="GNSS outage: drop (no beacon) or hold "
                                         "(last fix dead-reckoned)."),
    clock_offset: list[str] = typer.Option(None, help="Fault: [D_ID:]SECONDS offset of a "
                                           "sender's beacon stamps (no D-ID: every UAV)."),
    manoeuvre: list[str] = typer.Option(None, help="Fault: D_ID:T:DVE,DVN,DVU[:DURATION], a "
                                        "velocity step [m/s] at T s."),
    select_probability: str = typer.Option(
        "0.1", help="DPI addresses a track when P(intended receiver) under its estimate is at "
                    "least this (0.1: a miss costs 9 disturbances), or 'mean': when its mean "
                    "satisfies the rule (the paper's)."),
    auth: str = typer.Option("none", help="Beacon authentication: none, ed25519 or hmac "
                                          "(signed at the sender, verified at every DPI "
                                          "receiver); unsigned: v1 wire packets, no tag."),
) -> None:
    """Sweep the EC study (latency, hit rate, disturbance rate) on Dask; resumable."""
    from testbed.swarm.report import write_report
    from testbed.swarm.sweep import SweepSpec, parse_list, read_parquet_rows, run_sweep
    from testbed.trust.faults import faults_from_options

    faults = faults_from_options(packet_loss, burst_length, detector_miss, fault_span,
                                 sensor_dropout or [], gnss_outage or [], gnss_outage_mode,
                                 clock_offset or [], manoeuvre or [])
    spec = SweepSpec(uavs=parse_list(uavs, int, "uavs"),
                     max_speeds=parse_list(max_speed, float, "max-speed"), runs=runs,
                     duration_s=duration, methods=parse_list(methods, str, "methods"), seed=seed,
                     vd_coverage=vd_coverage,
                     detector_eval=str(detector_eval) if detector_eval else None,
                     faults=faults, auth=auth,
                     select_probability=_probability_or_mean(select_probability))
    path = run_sweep(spec, out, workers=workers, scheduler=scheduler or None,
                     processes=processes, progress=progress)
    s = write_report(read_parquet_rows(path), out)
    floors = s["comparison"]["floors"]
    typer.echo(f"wrote {path}, {out / 'summary.json'}, latency.png, rates.png")
    for k, v in s["comparison"]["mean_over_cells"].items():
        typer.echo(f"  {k}: {v:.4f}")
    for k, v in floors.items():
        typer.echo(f"  floor {k}: {'met' if v else 'NOT met'}")


def _probability_or_mean(text: str) -> float | None:
    from testbed.swarm.sweep import SweepError

    if text.strip().lower() == "mean":
        return None
    try:
        return float(text)
    except ValueError:
        raise SweepError(f"--select-probability: a probability in (0, 1) or 'mean', got "
                         f"{text!r}") from None


@app.command("swarm-report")
def swarm_report(
    out: Path = typer.Option(..., help="Folder for summary.json, latency.png, rates.png."),
    sweep: list[str] = typer.Option(..., help="A sweep folder, optionally DIR=SUFFIX: its "
                                              "methods are renamed METHOD@SUFFIX (repeat)."),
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
    write_report(rows, out)
    typer.echo(f"wrote {out / 'summary.json'}, latency.png, rates.png from {len(rows)} rows")
