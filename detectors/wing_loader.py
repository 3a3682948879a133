"""Loading the second stage on either backend: torch (:class:`detectors.wing_head.WingHead`)
or ONNX Runtime (:class:`detectors.wing_onnx.OnnxWingHead`)."""

from __future__ import annotations

from pathlib import Path

from detectors.errors import ModelConfigError
from detectors.wing_head import SecondStage, WingEnsemble, WingHead, wing_files
from detectors.wing_onnx import OnnxWingHead

BACKENDS = ("torch", "onnxruntime")


def load_wing(wing: str | Path | list | tuple | None = "auto", backend: str = "torch",
              threads: int = 1) -> SecondStage | None:
    """The second stage: ``"auto"``: the shipped heads (:data:`SHIPPED_WING_HEADS`) that exist
    (None if none; one head alone, several as a :class:`WingEnsemble`); a path: that head; a
    list of paths: their ensemble (:class:`WeightsError` if a file is missing or unreadable);
    None: None. ``backend``: ``"torch"`` (the process's torch threads) or ``"onnxruntime"``
    (:class:`detectors.wing_onnx.OnnxWingHead` with ``threads`` intra-op threads)."""
    if backend not in BACKENDS:
        raise ModelConfigError(f"load_wing: backend must be one of {BACKENDS}, got {backend!r}")
    if type(threads) is not int or threads < 1:
        raise ModelConfigError(f"load_wing: threads must be an int >= 1, got {threads!r}")
    if backend == "onnxruntime":
        def read(p):
            return OnnxWingHead.load(p, threads)
    else:
        read = WingHead.load
    paths = wing_files(wing)
    if not paths:
        if wing is None or (isinstance(wing, str) and wing == "auto"):
            return None
        raise ModelConfigError("load_wing: an empty list of head files")
    heads = [read(p) for p in paths]
    return heads[0] if len(heads) == 1 else WingEnsemble(heads)


