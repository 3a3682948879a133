"""Typed errors of the testbed. Every one names the input and what was wrong with it.

All derive from ``ValueError`` so callers that only know the standard library still catch them;
the CLI turns any of them into a one-line message.
"""

from __future__ import annotations


class TestbedError(ValueError):
    """Base class of every input error raised by ``testbed``."""

    __test__ = False  # not a pytest test class despite the name


class ConfigError(TestbedError):
    """A configuration file or value is missing, of the wrong type, or out of range."""


class AssetError(TestbedError):
    """An asset file (airframe URDF or parameter file, detector weights) is missing or invalid."""


class TrajectoryFileError(TestbedError):
    """A trajectory CSV file is malformed. The message names the file, the row and the column."""

    def __init__(self, path: str, row: int | None, column: str | None, problem: str):
        self.path, self.row, self.column, self.problem = str(path), row, column, problem
        where = [self.path]
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column {column!r}")
        super().__init__(f"{', '.join(where)}: {problem}")
