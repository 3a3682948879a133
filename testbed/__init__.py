"""dpi-testbed: the simulated world (PyBullet), its sensors and radios, experiments and the CLI.

Layering: ``pipeline`` (DPI-Mapping maths) and ``detectors`` (raw sensor data to VD features) know
nothing of the experiments; ``testbed`` wires them together. This ``__init__`` only imports
pybullet once with its banner silenced; keep everything else out of it.
"""

from __future__ import annotations

import os
import sys

__version__ = "0.1.0"


def _import_pybullet_quietly() -> None:
    """Import pybullet with the C-level stderr silenced: its import prints a build-time banner
    that would break the CLI's one-line error contract."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # pytest capture, notebooks
        return
    sys.stderr.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        import pybullet  # noqa: F401
    except ImportError:
        pass
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


if "pybullet" not in sys.modules:
    _import_pybullet_quietly()
