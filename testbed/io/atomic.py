"""Atomic output files: write to a temporary file in the target folder, then rename.

A reader never sees a half-written file, and an interrupted run leaves either the old file or the
new one. ``os.replace`` is atomic on POSIX when source and target are on the same file system,
which holds because the temporary file is created beside the target.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def default_mode() -> int:
    """File mode a plain ``open(..., "w")`` would give under the current umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_DEFAULT_MODE = default_mode()


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str], suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success rename it onto ``target``.

    The temporary path keeps the target's suffix (libraries such as matplotlib or rerun choose the
    format from it). On an exception the temporary file is removed and ``target`` is untouched.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{target.name}.", suffix=suffix if suffix is not None else target.suffix,
        dir=target.parent,
    )
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, _DEFAULT_MODE)  # mkstemp makes 0600; outputs get the usual umask mode
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_figure(fig, target: str | os.PathLike[str], **savefig_kwargs: Any) -> Path:
    """Lay out the matplotlib figure ``fig`` tightly, save it to ``target`` atomically (the
    format from the suffix, ``savefig_kwargs`` passed on) and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    with atomic_path(target) as tmp:
        fig.savefig(tmp, **savefig_kwargs)
    plt.close(fig)
    return Path(target)


_TEMP_NAME = re.compile(r"^\.(?P<target>.+)\.[a-z0-9_]{8}(\.[^.]*)?$")


def remove_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporary files an interrupted :func:`atomic_path` left in ``folder`` (a
    process killed with SIGKILL cannot clean up; its target was never touched). Returns them."""
    removed = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    for p in folder.iterdir():
        if p.is_file() and _TEMP_NAME.match(p.name):
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
                removed.append(p)
    return removed


def write_bytes(target: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``target`` atomically (fsynced before the rename)."""
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return Path(target)


def write_text(target: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``target`` atomically."""
    return write_bytes(target, text.encode("utf-8"))


def write_json(target: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON (keys in insertion order) atomically."""
    return write_text(target, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def write_csv(
    target: str | os.PathLike[str], header: list[str], rows: Any, float_fmt: str = "{:.6f}"
) -> Path:
    """Write a CSV with ``header`` and an iterable of row sequences atomically.

    Floats are written with ``float_fmt`` (6 decimals by default: micrometres for metres); other
    values with ``str``.
    """
    import csv

    with atomic_path(target) as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(header)
            for row in rows:
                writer.writerow(
                    [float_fmt.format(v) if isinstance(v, float) else v for v in row]
                )
            fh.flush()
            os.fsync(fh.fileno())
    return Path(target)
