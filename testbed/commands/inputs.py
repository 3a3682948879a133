"""Checks of the files a command reads, run before any work starts.

Each raises a typed one-line error naming the option and the file, so a wrong file fails at once
rather than after minutes of rendering or simulation.
"""

from __future__ import annotations

import zipfile
from collections.abc import Sequence
from pathlib import Path

from testbed.errors import ConfigError


class TrajectoryOptionError(ConfigError):
    """``--trajectory`` was not given exactly two files."""


def _torch_file(path: Path, option: str, what: str) -> None:
    """``path`` exists and is a torch archive (what ``torch.save`` writes)."""
    from detectors.errors import WeightsError

    if not path.is_file():
        raise WeightsError(f"{option} {path}: file not found")
    if not zipfile.is_zipfile(path):
        raise WeightsError(f"{option} {path}: not a {what} file (a .pt file written by "
                           "dpi-testbed detector)")


def check_weights(path: Path | None, option: str = "--weights") -> None:
    """Detector weights: a readable file of the model's format (None: the shipped ones)."""
    if path is None:
        return
    _torch_file(Path(path), option, "detector weights")
    from detectors.yolo.infer import load_weights

    load_weights(path)


def check_wing(paths: Sequence[Path] | None, option: str = "--wing") -> None:
    """Second-stage head files (None or empty: the shipped ones)."""
    if not paths:
        return
    for p in paths:
        _torch_file(Path(p), option, "second-stage head")
    from detectors.wing_loader import load_wing

    load_wing(list(paths))


def check_range_model(path: Path | None, option: str = "--range-model") -> None:
    """A range-from-box model JSON (None: the shipped one)."""
    if path is None:
        return
    if not Path(path).is_file():
        from detectors.errors import DatasetError

        raise DatasetError(f"{option} {path}: file not found")
    from detectors.vd_features import RangeModel

    RangeModel.load(path, head=None)


def check_trajectory(paths: Sequence[Path] | None) -> tuple[str, str] | None:
    """``--trajectory`` given twice (the M300's file, then the ZF-F1200's) → the two paths;
    None when not given."""
    if not paths:
        return None
    if len(paths) != 2:
        raise TrajectoryOptionError(
            "--trajectory: give two files, the observer's (M300) then the target's (ZF-F1200)"
            f"; got {len(paths)}")
    return str(paths[0]), str(paths[1])


class RecordedOptionError(ConfigError):
    """A recorded-flight option (``--smoothing``, ``--follow``, …) is malformed or given
    without ``--trajectory``."""


def parse_smoothing(text: str | None, follow: str):
    """``--smoothing``: ``auto`` (GCV), ``none`` (the exact spline) or a penalty λ ≥ 0; not
    given (None): the follow mode's default (``auto`` when flown, ``none`` when kinematic)."""
    import math

    from testbed.experiments.recorded_scenario import default_smoothing
    from testbed.sim.trajectories.recorded import AUTO

    if text is None:
        return default_smoothing(follow)
    word = text.strip().lower()
    if word == AUTO:
        return AUTO
    if word == "none":
        return None
    try:
        lam = float(word)
    except ValueError:
        raise RecordedOptionError(f"--smoothing {text!r}: expected auto, none or a number "
                                  ">= 0") from None
    if not (math.isfinite(lam) and lam >= 0):
        raise RecordedOptionError(f"--smoothing {text!r}: λ must be a finite number >= 0")
    return lam


def check_recorded_options(trajectory: object, given: dict[str, object]) -> None:
    """Options that only mean something for recorded flights (``given``: option → value, None
    when not given) are refused without ``--trajectory``."""
    if trajectory:
        return
    for option, value in given.items():
        if value is not None:
            raise RecordedOptionError(f"{option}: only with --trajectory (recorded flights)")
