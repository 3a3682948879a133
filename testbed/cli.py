"""The ``dpi-testbed`` command line.

Commands live in :mod:`testbed.commands` (one module per command or group) and attach themselves
to :data:`app` when imported. Input errors become one line on stderr and exit status 2, never a
traceback.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys

import typer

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


def _load_commands() -> None:
    import testbed.commands as pkg

    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        importlib.import_module(f"{pkg.__name__}.{info.name}")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    _load_commands()
    try:
        app(args=argv, standalone_mode=False)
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
    return 0
