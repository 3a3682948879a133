"""What the commands share: option types, the output folder, and the fault options.

Every command writes into an ``--out`` folder (:func:`out_option`, :class:`OutputFolder`), reads
the sensors TOML from ``--sensors`` (:data:`Sensors`) and counts trials or runs from 1
(:func:`count_option`). ``replay`` and ``swarm`` take the same fault options
(:func:`with_fault_options`), parsed by :func:`testbed.trust.faults.faults_from_options`.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import Annotated, Any

import typer

from testbed.errors import ConfigError


def out_option(help: str) -> Any:
    """The ``--out`` option: always a folder (a path naming a file is refused)."""
    return typer.Option("--out", help=help, file_okay=False, dir_okay=True)


def count_option(help: str) -> Any:
    """A number of trials or runs: an integer of at least 1."""
    return typer.Option(min=1, help=help)


#: The sensors TOML (configs/sensors.toml-style), checked to exist before anything runs.
Sensors = Annotated[Path | None, typer.Option(
    "--sensors", exists=True, dir_okay=False, readable=True,
    help="Sensors TOML (as configs/sensors.toml); default: the built-in models.")]


class OutputFolder:
    """Context manager around a command's writes into ``path``.

    On success it prints each top-level entry of ``path`` that was written (new or changed). On
    failure it removes the folders it created (``path`` and missing parents) while they are
    still empty, so a failed run leaves no empty ``--out`` folder behind.
    """

    def __init__(self, path: Path, echo: Callable[[str], None] = typer.echo):
        self.path = Path(path)
        self.echo = echo
        self._created: list[Path] = []
        self._before: dict[str, int] = {}

    def __enter__(self) -> Path:
        if self.path.exists() and not self.path.is_dir():
            raise ConfigError(f"--out {self.path}: is a file, not a folder")
        p = self.path
        while not p.exists():
            self._created.append(p)
            p = p.parent
        self._before = _stamps(self.path)
        return self.path

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            for p in self._created:  # deepest first
                if p.is_dir() and not any(p.iterdir()):
                    p.rmdir()
            return
        for line in self.written():
            self.echo(f"wrote {line}")

    def written(self) -> list[str]:
        """The top-level entries written since entering (a folder ends with ``/``)."""
        after = _stamps(self.path)
        out = []
        for name in sorted({k.split("/", 1)[0] for k, v in after.items()
                            if self._before.get(k) != v}):
            p = self.path / name
            out.append(f"{p}/" if p.is_dir() else str(p))
        return out


def _stamps(folder: Path) -> dict[str, int]:
    """Relative path → modification time [ns] of every file under ``folder``."""
    if not folder.is_dir():
        return {}
    return {p.relative_to(folder).as_posix(): p.stat().st_mtime_ns
            for p in folder.rglob("*") if p.is_file()}


# -- fault options -------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class FaultOptions:
    """The fault options of a command line, as given (see :func:`with_fault_options`)."""

    packet_loss: float = 0.0
    burst_length: float = 0.0
    detector_miss: float = 0.0
    fault_span: str = ""
    sensor_dropout: list[str] | None = None
    gnss_outage: list[str] | None = None
    gnss_outage_mode: str = "drop"
    clock_offset: list[str] | None = None
    manoeuvre: list[str] | None = None

    def config(self, default_d_id: str | None = None, senders: Collection[str] | None = None,
               unsupported: Mapping[str, str] | None = None):
        """The :class:`~testbed.trust.faults.FaultConfig` (None: no fault). ``default_d_id``
        and ``senders``: as :func:`~testbed.trust.faults.faults_from_options`. ``unsupported``:
        option (field name) → why the command cannot honour it; giving one raises."""
        from testbed.trust.faults import faults_from_options

        defaults = {f.name: f.default for f in dataclasses.fields(FaultOptions)}
        for name, why in (unsupported or {}).items():
            value = getattr(self, name)
            if value and value != defaults[name]:
                raise ConfigError(f"--{name.replace('_', '-')}: not supported here ({why})")
        return faults_from_options(
            self.packet_loss, self.burst_length, self.detector_miss, self.fault_span,
            self.sensor_dropout or [], self.gnss_outage or [], self.gnss_outage_mode,
            self.clock_offset or [], self.manoeuvre or [],
            default_d_id=default_d_id, senders=senders)


#: no fault: the default of a command's ``faults`` parameter
NO_FAULTS = FaultOptions()

_FAULT_OPTIONS = {
    "packet_loss": Annotated[float, typer.Option(
        min=0.0, max=1.0, help="Fault: beacon loss probability (i.i.d. per link).",
        rich_help_panel="Faults")],
    "burst_length": Annotated[float, typer.Option(
        min=0.0, help="Fault: mean burst length in beacons (Gilbert–Elliott at --packet-loss "
        "mean loss).", rich_help_panel="Faults")],
    "detector_miss": Annotated[float, typer.Option(
        min=0.0, max=1.0, help="Fault: probability a VD detection is lost.",
        rich_help_panel="Faults")],
    "fault_span": Annotated[str, typer.Option(
        help="Fault: when loss and misses apply, START:END s (default: always).",
        rich_help_panel="Faults")],
    "sensor_dropout": Annotated[list[str] | None, typer.Option(
        help="Fault: SENSOR:START:END s, camera or radar out (repeat).",
        rich_help_panel="Faults")],
    "gnss_outage": Annotated[list[str] | None, typer.Option(
        help="Fault: [D_ID:]START:END s, a sender's GNSS out (repeat; default D-ID: the "
        "command's, replay: the ZF-F1200, swarm: every UAV).", rich_help_panel="Faults")],
    "gnss_outage_mode": Annotated[str, typer.Option(
        help="GNSS outage: drop (no beacon) or hold (last fix dead-reckoned).",
        rich_help_panel="Faults")],
    "clock_offset": Annotated[list[str] | None, typer.Option(
        help="Fault: [D_ID:]SECONDS offset of a sender's beacon stamps (repeat; default D-ID "
        "as for --gnss-outage).", rich_help_panel="Faults")],
    "manoeuvre": Annotated[list[str] | None, typer.Option(
        help="Fault: D_ID:T:DVE,DVN,DVU[:DURATION], a velocity step (m/s) at T s (repeat).",
        rich_help_panel="Faults")],
}


def with_fault_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Give command ``fn`` the fault options (one definition for every command that has them).

    ``fn`` takes a ``faults: FaultOptions`` parameter; the command line shows the options of
    :class:`FaultOptions` in its place and ``fn`` receives them collected.
    """
    sig = inspect.signature(fn)
    hints = dict(inspect.get_annotations(fn, eval_str=True))
    hints.pop("faults")
    own = [p.replace(annotation=hints[p.name]) for p in sig.parameters.values()
           if p.name != "faults"]
    added = [inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY,
                               annotation=_FAULT_OPTIONS[f.name], default=f.default)
             for f in dataclasses.fields(FaultOptions)]

    @functools.wraps(fn)
    def command(**kwargs):
        faults = FaultOptions(**{f.name: kwargs.pop(f.name) for f in dataclasses.fields(
            FaultOptions)})
        return fn(faults=faults, **kwargs)

    params = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own] + added
    command.__signature__ = sig.replace(parameters=params)
    command.__annotations__ = {**{p.name: p.annotation for p in params},
                               "return": hints.get("return")}
    return command
