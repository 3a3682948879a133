"""Sweeps of the EC study on Dask: one task per run, resumable, every finished run kept once.

Layout of the output folder ``DIR``:

- ``DIR/sweep.json``: the sweep's definition (grid, runs, seed, duration, methods). A rerun with a
  different definition into the same folder is refused (:class:`SweepError`), so resumed runs
  always belong to the same experiment.
- ``DIR/runs/u{uavs}_v{max_speed}_r{run}.json``: one file per finished run, written atomically
  (temp file + rename, :mod:`testbed.io.atomic`) by the client as each task completes: its metric
  rows (one per method), its wall times and, under ``candidates``, the (message, candidate)
  records of every method that selects by P(intended) (:mod:`testbed.swarm.candidates`; the
  trade-off curves of :mod:`testbed.swarm.tradeoff` are computed from them). A killed sweep
  leaves only whole files; rerunning the command skips every run whose file exists, so each run
  ends up exactly once.
- ``DIR/runs.parquet``: all runs' rows merged at the end (sorted by uavs, max_speed, run,
  method; written atomically). It holds no wall times, so the same seed gives the identical
  file. Columns: :func:`testbed.swarm.study.run_study`'s rows.

Execution: ``scheduler=None`` starts an in-process ``dask.distributed.LocalCluster`` — with one
worker a thread in this process (``processes=False``: no start-up cost, nothing to pickle);
with more workers, worker processes (one thread each: a run is pure-Python work that holds the
GIL, so threads would not run in parallel). ``scheduler="tcp://HOST:8786"`` submits the same
tasks to a running cluster (e.g. one started by dask-jobqueue on Slurm/PBS); the workers need
this package installed; an address where no scheduler answers within a few seconds is a
:class:`SweepError`. A run's seed depends only on (seed, uavs, max_speed, run), so results do
not depend on the worker or the order of completion.

Workers may die: Dask runs a dead worker's tasks again on the others, and the client writes each
run once, as its task first completes, then releases the task (a run already on disk is not
recomputed when the worker that held its result dies). A progress bar over runs goes to stderr
(plain lines when stderr is not a terminal), and the dashboard's address when there is one.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from testbed.io import atomic
from testbed.swarm.errors import SwarmError
from testbed.swarm.methods import METHODS
from testbed.swarm.sensing import CameraPerformance, SensingConfig
from testbed.swarm.study import StudyConfig, run_study
from testbed.swarm.trust import AUTH, check_targets
from testbed.trust.faults import FaultConfig


class SweepError(SwarmError):
    """A sweep definition is invalid or does not match the folder's existing sweep."""


SELECTION_MODEL = "track-and-sender-fix"
"""What P(intended) accounts for (:func:`pipeline.ec.intended_probability` with the sender's
``sender_cov``), written to ``sweep.json`` with ``select_probability``: a folder of runs made
when the sender's fix was taken as exact does not resume under the current model."""

AD_SELECTION_MODEL = "beacon-probability"
"""How ``dpi_ad`` selects its beacon-only neighbours under ``select_probability``: by
P(intended) under :meth:`~testbed.swarm.methods.DpiAd.ad_candidates` (written to
``sweep.json`` for sweeps with ``dpi_ad``: their folders made with the mean rule for those
neighbours do not resume)."""


FEEDBACK_SELECTION_MODEL = "reply-probability"
"""How ``feedback`` and ``feedback_rssi`` select under ``select_probability``: by P(intended)
under each reply's GNSS error (and its RSSI range's, for ``feedback_rssi``;
:mod:`testbed.swarm.selection`) instead of on the reply's mean (written to ``sweep.json`` for
sweeps with either: their folders made with the mean rule for feedback do not resume)."""


def measured_colour_accuracy(path: str) -> float | None:
    """``colour_accuracy`` of a camera-performance JSON, None when it holds none."""
    try:
        v = json.loads(Path(path).read_text()).get("colour_accuracy")
    except (OSError, ValueError, AttributeError) as exc:
        raise SweepError(f"detector eval {path}: unreadable ({exc})") from None
    if v is None:
        return None
    if not (isinstance(v, int | float) and 0 <= v <= 1):
        raise SweepError(f"detector eval {path}: colour_accuracy must be in [0, 1], got {v!r}")
    return float(v)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A sweep: the grid ``uavs`` × ``max_speeds`` [m/s], ``runs`` per cell, ``duration_s`` [s]
    of EC traffic per run, the ``methods``, the sweep ``seed`` and the VD coverage
    (:class:`~testbed.swarm.sensing.SensingConfig`'s ``vd_coverage``) and ``detector_eval``,
    a ``detector_eval.json`` whose camera numbers replace the assumed defaults
    (:meth:`~testbed.swarm.sensing.CameraPerformance.from_eval`); ``faults`` and ``auth``
    (:class:`~testbed.swarm.study.StudyConfig`'s, :mod:`testbed.swarm.trust`) and
    ``select_probability`` (StudyConfig's; None: the rule on the track's mean), part of the
    sweep's identity in ``sweep.json`` like every other field."""

    uavs: tuple[int, ...] = (40, 60, 80, 100, 120, 140)
    max_speeds: tuple[float, ...] = (20.0, 40.0, 60.0)
    runs: int = 200
    duration_s: float = 10.0
    methods: tuple[str, ...] = ("broadcast", "feedback", "dpi")
    seed: int = 0
    vd_coverage: str = "ring"
    detector_eval: str | None = None
    faults: FaultConfig | None = None
    auth: str = "none"
    select_probability: float | None = 0.1

    def __post_init__(self):
        if not self.uavs or any(isinstance(u, bool) or int(u) != u or u < 10 for u in self.uavs):
            raise SweepError(f"sweep.uavs must be integers >= 10 (10 UAVs start an EC message "
                             f"every second), got {self.uavs}")
        if not self.max_speeds or any(not (math.isfinite(v) and v >= 5) for v in self.max_speeds):
            raise SweepError(f"sweep.max_speeds must be >= 5 m/s (the minimum speed), got "
                             f"{self.max_speeds}")
        if isinstance(self.runs, bool) or int(self.runs) != self.runs or self.runs < 1:
            raise SweepError(f"sweep.runs must be an integer >= 1, got {self.runs!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise SweepError(f"sweep.duration_s must be > 0 s, got {self.duration_s}")
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise SweepError(f"sweep.methods: unknown {bad}; choose from {', '.join(METHODS)}")
        if self.vd_coverage not in ("ring", "sphere"):
            raise SweepError(f"sweep.vd_coverage must be 'ring' or 'sphere', got "
                             f"{self.vd_coverage!r}")
        if self.auth not in AUTH:
            raise SweepError(f"sweep.auth must be one of {', '.join(AUTH)}, got {self.auth!r}")
        if self.faults is not None:
            check_targets(self.faults, min(int(u) for u in self.uavs), "sweep.faults")
        sp = self.select_probability
        if sp is not None and not (isinstance(sp, int | float) and 0 < sp < 1):
            raise SweepError(f"sweep.select_probability must be None or in (0, 1), got {sp!r}")

    def keys(self) -> list[tuple[int, float, int]]:
        """Every run as (uavs, max_speed, run), in grid order."""
        return [(int(u), float(v), r) for u in self.uavs for v in self.max_speeds
                for r in range(self.runs)]

    def study_config(self, uavs: int, max_speed: float) -> StudyConfig:
        return StudyConfig(uavs=int(uavs), max_speed=float(max_speed),
                           duration_s=self.duration_s, methods=tuple(self.methods),
                           sensing=self.sensing_config(), faults=self.faults, auth=self.auth,
                           select_probability=self.select_probability)

    def sensing_config(self) -> SensingConfig:
        """The sensing of every run: the assumed camera, or the one of ``detector_eval``; a
        measured ``colour_accuracy`` there (a crowd's ``vd_profile.json``) replaces the
        assumed one too."""
        if self.detector_eval is None:
            return SensingConfig(vd_coverage=self.vd_coverage)
        extra = {}
        colour = measured_colour_accuracy(self.detector_eval)
        if colour is not None:
            extra["colour_accuracy"] = colour
        return SensingConfig(vd_coverage=self.vd_coverage,
                             camera=CameraPerformance.from_eval(self.detector_eval), **extra)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["uavs"] = [int(u) for u in self.uavs]
        d["max_speeds"] = [float(v) for v in self.max_speeds]
        d["methods"] = list(self.methods)
        if self.vd_coverage == "ring":  # defaults are left out: older folders stay valid
            del d["vd_coverage"]
        if self.detector_eval is None:
            del d["detector_eval"]
        if self.faults is None:
            del d["faults"]
        else:  # tuples → lists, as the JSON read back has them
            d["faults"] = json.loads(json.dumps(d["faults"]))
        if self.auth == "none":
            del d["auth"]
        if self.select_probability is None:  # the rule on the mean: folders made before it
            del d["select_probability"]
        else:  # P(intended) with the sender's own fix error: folders made before it differ
            d["selection_model"] = SELECTION_MODEL
            if "dpi_ad" in self.methods:  # its beacon-only neighbours by P(intended) too
                d["ad_selection_model"] = AD_SELECTION_MODEL
            if {"feedback", "feedback_rssi"} & set(self.methods):  # the same rule for feedback
                d["feedback_selection_model"] = FEEDBACK_SELECTION_MODEL
        return d


def jsonable(obj):
    """``obj`` with every non-finite float replaced by None (JSON has no NaN; parquet gets
    nulls)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    return obj


def run_file(out: Path, key: tuple[int, float, int]) -> Path:
    """Where run ``key`` = (uavs, max_speed, run) is stored under ``out``."""
    u, v, r = key
    return Path(out) / "runs" / f"u{u}_v{v:g}_r{r:04d}.json"


def one_run(spec: SweepSpec, key: tuple[int, float, int]) -> tuple[list[dict], dict, dict]:
    """The task: run ``key`` of ``spec`` → (rows, timing, candidates) (:func:`run_study`)."""
    u, v, r = key
    candidates: dict = {}
    rows, timing = run_study(spec.study_config(u, v), spec.seed, r, candidates)
    return rows, timing, candidates


def _check_folder(spec: SweepSpec, out: Path) -> None:
    """Refuse ``out`` when it holds another sweep (nothing is written)."""
    meta = out / "sweep.json"
    if meta.exists():
        have = json.loads(meta.read_text())
        if have != spec.to_json():
            raise SweepError(f"{out}: holds a different sweep ({have}); use another --out")


def _init_folder(spec: SweepSpec, out: Path) -> None:
    """Create ``out/runs`` and write ``out/sweep.json`` if it is not there yet."""
    (out / "runs").mkdir(parents=True, exist_ok=True)
    if not (out / "sweep.json").exists():
        atomic.write_json(out / "sweep.json", spec.to_json())


def pending(spec: SweepSpec, out: Path) -> list[tuple[int, float, int]]:
    """Runs of ``spec`` without a finished file under ``out``."""
    return [k for k in spec.keys() if not run_file(out, k).exists()]


CONNECT_TIMEOUT_S = 5
"""How long a sweep waits for the scheduler at ``scheduler=`` to answer before giving up."""


def _client(workers: int, scheduler: str | None, processes: bool | None):
    from dask.distributed import Client, LocalCluster

    if scheduler:
        return _connect(scheduler), None
    procs = workers > 1 if processes is None else processes
    # the dashboard on a free local port: sweeps side by side do not fight over 8787
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=procs,
                           dashboard_address=":0")
    return Client(cluster), cluster


def _connect(address: str):
    """A client of the scheduler at ``address``; a :class:`SweepError` naming the address when
    it is malformed or nothing answers within :data:`CONNECT_TIMEOUT_S`."""
    from dask.distributed import Client

    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S)
    except ValueError as exc:
        raise SweepError(f"scheduler {address}: not a Dask address ({_first_line(exc)})") from None
    except OSError as exc:  # TimeoutError included
        raise SweepError(f"scheduler {address}: no answer within {CONNECT_TIMEOUT_S} s "
                         f"({_first_line(exc)})") from None


def _first_line(exc: Exception) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def dashboard_link(client) -> str | None:
    """The address of the scheduler's dashboard (its HTTP server; without bokeh there its
    page says what to install), or None when the scheduler serves none."""
    try:
        return client.dashboard_link or None
    except KeyError:  # the scheduler runs no HTTP server
        return None


def run_sweep(spec: SweepSpec, out: str | Path, workers: int = 1, scheduler: str | None = None,
              processes: bool | None = None, progress: bool = True,
              limit: int | None = None) -> Path:
    """Run every pending run of ``spec`` into ``out`` and merge ``runs.parquet``; returns its path.

    ``workers``: LocalCluster workers (ignored with ``scheduler``); ``processes``: force worker
    processes (True) or threads (False); default: threads for 1 worker, else processes.
    ``progress``: a bar over runs on stderr. ``limit``: run at most this many pending runs (then
    merge what exists) — for tests and benchmarks.
    """
    out = Path(out)
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise SweepError(f"workers must be an integer >= 1, got {workers!r}")
    _check_folder(spec, out)
    atomic.remove_temporaries(out / "runs")  # left by a killed sweep; finished runs are whole
    todo = pending(spec, out)
    total = len(spec.keys())
    done = total - len(todo)
    if limit is not None:
        todo = todo[:limit]
    if not todo:
        _init_folder(spec, out)
        return merge(spec, out)
    # connect before writing anything: a scheduler that does not answer leaves no folder behind
    client, cluster = _client(workers, scheduler, processes)
    bar = run_progress(total, done, progress)
    try:
        _init_folder(spec, out)
        if link := dashboard_link(client):
            print(f"Dask dashboard: {link}", file=sys.stderr, flush=True)
        _collect(client, spec, todo, out, bar)
    finally:
        bar.close()
        client.close()
        if cluster is not None:
            cluster.close()
    return merge(spec, out)


def _collect(client, spec: SweepSpec, todo: list, out: Path, bar) -> None:
    """Submit one task per run of ``todo`` and keep each result as its task completes.

    A worker that dies takes its tasks with it and Dask runs them again elsewhere; a future is
    released once its run is on disk, so a dead worker's copy of it is not recomputed."""
    from dask.distributed import as_completed

    futs = {client.submit(one_run, spec, k, pure=False): k for k in todo}
    for fut in as_completed(list(futs)):
        key = futs.pop(fut)
        rows, timing, candidates = fut.result()
        fut.release()
        keep_run(out, key, rows, timing, candidates)
        bar.update(1)


def keep_run(out: Path, key: tuple[int, float, int], rows: list[dict], timing: dict,
             candidates: dict | None = None) -> bool:
    """Write run ``key``'s result under ``out`` atomically unless it is there already (a run
    finished by a second completion or a concurrent sweep of the same folder keeps its first
    result). ``candidates``: per method its candidate records, kept beside the rows. True when
    written."""
    target = run_file(out, key)
    if target.exists():
        return False
    d = {"rows": rows, "timing": timing}
    if candidates:
        d["candidates"] = candidates
    atomic.write_json(target, jsonable(d))
    return True


class PlainProgress:
    """Progress over runs as plain lines, for a log file or a pipe (where a bar's carriage
    returns pile up on one line): a line at each tenth of the runs and at the end."""

    def __init__(self, total: int, done: int, stream: TextIO):
        self.total, self.done, self.stream = total, done, stream
        self._shown = self._tenth()

    def update(self, n: int = 1) -> None:
        self.done += n
        if (tenth := self._tenth()) > self._shown:
            self._shown = tenth
            print(f"swarm runs: {self.done}/{self.total}", file=self.stream, flush=True)

    def close(self) -> None:
        """Nothing to close: every line is already written."""

    def _tenth(self) -> int:
        return self.done * 10 // self.total if self.done < self.total else 10


def run_progress(total: int, done: int, enabled: bool, stream: TextIO | None = None):
    """A progress bar over ``total`` runs with ``done`` finished, on ``stream`` (stderr): a tqdm
    bar on a terminal, :class:`PlainProgress` elsewhere; a silent one when not ``enabled``."""
    from tqdm import tqdm

    stream = stream if stream is not None else sys.stderr
    if enabled and not getattr(stream, "isatty", lambda: False)():
        return PlainProgress(total, done, stream)
    return tqdm(total=total, initial=done, desc="swarm runs", unit="run", file=stream,
                disable=not enabled)


def load_runs(spec: SweepSpec, out: Path) -> tuple[list[dict], list[dict]]:
    """(rows, timings) of the finished runs of ``spec`` under ``out``, in grid order."""
    rows, timings = [], []
    for k in spec.keys():
        f = run_file(out, k)
        if f.exists():
            d = json.loads(f.read_text())
            rows += d["rows"]
            timings.append({"uavs": k[0], "max_speed": k[1], "run": k[2], **d["timing"]})
    return rows, timings


def merge(spec: SweepSpec, out: str | Path) -> Path:
    """Write ``out/runs.parquet`` from the run files (atomically); returns its path."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    rows, _ = load_runs(spec, out)
    order = {m: i for i, m in enumerate(METHODS)}
    rows.sort(key=lambda r: (r["uavs"], r["max_speed"], r["run"], order[r["method"]]))
    target = out / "runs.parquet"
    table = pa.Table.from_pylist(rows) if rows else pa.table({})
    with atomic.atomic_path(target) as tmp:
        pq.write_table(table, tmp)
    return target


def read_parquet_rows(path: str | Path) -> list[dict]:
    """The rows of a ``runs.parquet`` as dicts."""
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


def parse_list(text: str, kind: type, name: str) -> tuple:
    """``"40,60"`` → (40, 60) of ``kind``; a typed error naming ``name`` otherwise."""
    try:
        vals = tuple(kind(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise SweepError(f"--{name}: expected a comma-separated list, got {text!r}") from None
    if not vals:
        raise SweepError(f"--{name}: empty list")
    return vals


def summary_cells(rows: Sequence[dict]) -> dict:
    """Group rows by (method, uavs, max_speed) → list of rows."""
    cells: dict = {}
    for r in rows:
        cells.setdefault((r["method"], int(r["uavs"]), float(r["max_speed"])), []).append(r)
    return cells
