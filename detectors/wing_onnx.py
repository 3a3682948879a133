"""ONNX Runtime backend of the second stage: the same network, exported, behind the same API.

:class:`OnnxWingHead` is a :class:`~detectors.wing_head.WingHead` whose network runs in an ONNX
Runtime CPU session (:func:`detectors.yolo.onnx_backend.open_session`); only
:meth:`~detectors.wing_head.WingHead.forward` differs, so the test-time flip, the softmax, the
rescoring, refinement and NMS are shared and its looks match the torch backend's up to float
round-off. :func:`export_wing_onnx` writes the network (eval mode: ONNX Runtime folds each batch
norm into its convolution) for a variable batch of crops.

Why: the network is small (≈ 90 M multiply-adds per crop), so at the few crops of one frame
torch's per-operator overhead is a large part of its time (``dpi-testbed bench --only
detector``, ``latency_two_stage_onnxruntime``).

Needs the optional ``onnxruntime`` package (``pip install -e ".[onnx]"``; it is in ``[test]``).
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from detectors.range_head import to_batch
from detectors.wing_head import N_APPEARANCE_GEOM, WING_HEAD_PATH, WingHead, WingNet
from detectors.yolo.onnx_backend import OPSET, _require_onnxruntime, check_threads, open_session


def export_wing_onnx(net: WingNet, path: str | Path) -> Path:
    """Write ``net`` (eval mode) as ONNX: inputs ``crops`` (B, 3, size, size) in [0, 1] and
    ``geometry`` (B, N_APPEARANCE_GEOM), output ``out`` (B, ``cfg.n_outputs``), B free;
    atomic."""
    from testbed.io import atomic

    net = net.eval()
    s = net.cfg.crop.size
    x, g = torch.zeros(2, 3, s, s), torch.zeros(2, N_APPEARANCE_GEOM)
    with atomic.atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation and tracer notes
        torch.onnx.export(net, (x, g), str(tmp), dynamo=False, opset_version=OPSET,
                          input_names=["crops", "geometry"], output_names=["out"],
                          dynamic_axes={"crops": {0: "batch"}, "geometry": {0: "batch"},
                                        "out": {0: "batch"}})
    return Path(path)


class OnnxWingHead(WingHead):
    """:class:`WingHead` with the network in ONNX Runtime (module docstring). ``threads``: ONNX
    Runtime's intra-op threads. The graph is exported once, at construction, into a private
    temporary folder: later changes to ``net``'s weights are not seen (an inference backend)."""

    def __init__(self, net: WingNet, info: dict | None = None, threads: int = 1):
        _require_onnxruntime()
        check_threads(threads, "OnnxWingHead")
        super().__init__(net, info)
        self.threads = threads
        with tempfile.TemporaryDirectory(prefix="wing_onnx_") as tmp:
            self._session = open_session(export_wing_onnx(self.net, Path(tmp) / "wing.onnx"),
                                         threads)

    @classmethod
    def load(cls, path: str | Path = WING_HEAD_PATH, threads: int = 1) -> OnnxWingHead:
        head = WingHead.load(path)
        return cls(head.net, head.info, threads)

    def forward(self, crops: np.ndarray, feats: np.ndarray) -> np.ndarray:
        x, g = to_batch(crops, feats)
        out = self._session.run(None, {"crops": x.numpy(), "geometry": g.numpy()})[0]
        return out.astype(float)
