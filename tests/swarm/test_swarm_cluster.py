"""The sweep on a real Dask cluster: a scheduler and two workers, each its own OS process started
through the ``dask`` CLI, and ``dpi-testbed swarm --scheduler`` submitting to them. One worker
is SIGKILLed while it runs a task; every run must still end up exactly once, with the same
records as a local run of the same spec."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from testbed.swarm.sweep import SweepSpec, read_parquet_rows, run_file, run_sweep

DASK = str(Path(sys.executable).with_name("dask"))
SPEC = SweepSpec(uavs=(10, 12), max_speeds=(20.0,), runs=6, duration_s=0.5,
                 methods=("broadcast", "feedback"), seed=7)
ARGS = ["--uavs", "10,12", "--max-speed", "20", "--runs", "6", "--duration", "0.5",
        "--methods", "broadcast,feedback", "--seed", "7"]
WORKERS = ("w0", "w1")


def _start(cmd: list[str], log: Path) -> subprocess.Popen:
    """``cmd`` in its own process group (so one killpg ends it and its children), output to
    ``log``."""
    with open(log, "wb") as fh:
        return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)


def _kill(proc: subprocess.Popen) -> None:
    """SIGKILL ``proc``'s process group (if still there) and reap it."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(timeout=10)


def _wait(cond, what: str, timeout: float, procs=()):
    """Poll ``cond()`` until it returns something truthy; fail naming ``what`` after ``timeout``
    seconds or as soon as one of ``procs`` has exited."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := cond():
            return value
        if dead := [p.args for p in procs if p.poll() is not None]:
            pytest.fail(f"exited while waiting for {what}: {dead}")
        time.sleep(0.05)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


def _scheduler_address(path: Path) -> str | None:
    try:
        return json.loads(path.read_text())["address"]
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return None  # not written yet, or half-written


@pytest.fixture
def cluster(tmp_path):
    """(address, {name: worker process}, client) of a scheduler and two one-thread workers on
    free ports of 127.0.0.1; every process is killed at the end, whatever happened."""
    from dask.distributed import Client

    procs: list[subprocess.Popen] = []
    client = None
    try:
        info = tmp_path / "scheduler.json"
        procs.append(_start([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0",
                             "--no-dashboard", "--dashboard-address", "127.0.0.1:0",
                             "--scheduler-file", str(info)],
                            tmp_path / "scheduler.log"))
        address = _wait(lambda: _scheduler_address(info), "the scheduler", 30, procs)
        workers = {}
        for name in WORKERS:
            workers[name] = _start([DASK, "worker", address, "--name", name, "--nworkers", "1",
                                    "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                    "--host", "127.0.0.1",
                                    "--local-directory", str(tmp_path / name)],
                                   tmp_path / f"{name}.log")
            procs.append(workers[name])
        client = Client(address, timeout=10)
        client.wait_for_workers(len(WORKERS), timeout=30)
        yield address, workers, client
    finally:
        if client is not None:
            client.close()
        for p in procs:
            _kill(p)


def _busy_worker(client) -> str | None:
    """The name of a worker that is processing a task right now, if any."""
    names = {a: w["name"] for a, w in client.scheduler_info()["workers"].items()}
    return next((names[a] for a, keys in client.processing().items() if keys and a in names),
                None)


def _finished(out: Path) -> list[Path]:
    return sorted((out / "runs").glob("u*.json")) if (out / "runs").is_dir() else []


@pytest.mark.slow
def test_sweep_on_a_cluster_survives_a_killed_worker(tmp_path, cluster):
    address, workers, client = cluster
    out, local = tmp_path / "cluster", tmp_path / "local"
    sweep = _start([sys.executable, "-m", "testbed", "swarm", "--out", str(out), *ARGS,
                    "--scheduler", address], tmp_path / "sweep.log")
    try:
        _wait(lambda: _finished(out), "the first finished run", 40, [sweep])
        victim = _wait(lambda: _busy_worker(client), "a busy worker", 10, [sweep])
        done_at_kill = len(_finished(out))
        _kill(workers[victim])
        assert sweep.wait(timeout=60) == 0, (tmp_path / "sweep.log").read_text()
    finally:
        _kill(sweep)
    assert done_at_kill < len(SPEC.keys()), "the worker must die mid-sweep to mean anything"
    assert len(client.scheduler_info()["workers"]) == 1  # the scheduler saw it die
    log = (tmp_path / "sweep.log").read_text()  # not a terminal: progress as plain lines
    assert f"Dask dashboard: {client.dashboard_link}" in log
    assert f"swarm runs: {len(SPEC.keys())}/{len(SPEC.keys())}" in log

    # complete and not duplicated: one file per run, nothing else, one row per (run, method)
    names = sorted(p.name for p in (out / "runs").iterdir())
    assert names == sorted(run_file(out, k).name for k in SPEC.keys())
    rows = read_parquet_rows(out / "runs.parquet")
    ids = [(r["uavs"], r["max_speed"], r["run"], r["method"]) for r in rows]
    assert len(ids) == len(set(ids)) == len(SPEC.keys()) * len(SPEC.methods)

    # identical to a local run: every run's records, and the merged file byte for byte
    run_sweep(SPEC, local, progress=False)
    for k in SPEC.keys():
        got = json.loads(run_file(out, k).read_text())["rows"]
        assert got == json.loads(run_file(local, k).read_text())["rows"], k
    assert (out / "runs.parquet").read_bytes() == (local / "runs.parquet").read_bytes()


def test_unreachable_scheduler_is_a_one_line_error(tmp_path, capsys):
    """No scheduler at the address, or no address at all: exit status 2 within seconds, one
    line naming it, no output folder."""
    from testbed.cli import main

    for address in ("tcp://127.0.0.1:1", "nohost"):
        t0 = time.monotonic()
        assert main(["swarm", "--out", str(tmp_path / "o"), *ARGS, "--scheduler", address]) == 2
        assert time.monotonic() - t0 < 15
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"scheduler {address}:" in err, err
        assert not (tmp_path / "o").exists()  # nothing is written before the scheduler answers
