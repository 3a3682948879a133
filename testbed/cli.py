"""The ``dpi-testbed`` command line.

Commands live in :mod:`testbed.commands` (one module per command or group) and are registered on
:data:`app` here, in one list, when this module is imported. Command modules import only typer
and the standard library at import time; the heavy imports sit inside the command functions.
Input errors become one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import sys

import typer

from testbed.commands import (
    attack,
    bench,
    calibrate_rssi,
    crowd,
    detector,
    figures,
    fly,
    keys,
    regress,
    replay,
    swarm,
)

app = typer.Typer(
    name="dpi-testbed",
    help="DPI-Mapping testbed: simulated UAVs that communicate with what they see.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """DPI-Mapping testbed: simulated UAVs that communicate with what they see."""


#: every command (a function) and command group (a typer app), in the order of --help
COMMANDS = (
    ("attack", attack.attack),
    ("bench", bench.bench),
    ("calibrate-rssi", calibrate_rssi.calibrate_rssi),
    ("crowd", crowd.crowd),
    ("detector", detector.detector_app),
    ("figures", figures.figures),
    ("fly", fly.fly),
    ("keys", keys.keys_app),
    ("regress", regress.regress),
    ("replay", replay.replay),
    ("swarm", swarm.swarm_app),
    ("swarm-report", swarm.swarm_report),
)

for _name, _command in COMMANDS:
    if isinstance(_command, typer.Typer):
        app.add_typer(_command, name=_name)
    else:
        app.command(_name)(_command)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    try:
        # without standalone mode, click returns the code of a typer.Exit raised by a command
        code = app(args=argv, standalone_mode=False)
    except typer.Abort:
        print("dpi-testbed: aborted", file=sys.stderr)
        return 130
    except typer.Exit as exc:
        return exc.exit_code
    except typer.TyperException as exc:  # usage errors, bad parameters (typer's vendored click)
        fmt = getattr(exc, "format_message", None)
        msg = fmt() if fmt else str(exc)
        if msg:
            print(f"dpi-testbed: {msg}", file=sys.stderr)
        return getattr(exc, "exit_code", 2)
    except KeyboardInterrupt:
        print("dpi-testbed: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as exc:  # typed input errors derive from ValueError
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"dpi-testbed: error: {msg}", file=sys.stderr)
        return 2
    return code if isinstance(code, int) else 0
