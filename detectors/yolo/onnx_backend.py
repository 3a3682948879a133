"""ONNX Runtime backend of the detector: the same network, exported, behind the same API.

:func:`export_onnx` writes the fused network for one padded input size (B = 1, the frame size
rounded up to 32) with PyTorch's TorchScript-based exporter (opset 17; the export traces the
fixed-size graph, so each input size is its own file). :class:`OnnxDetector` is a
:class:`~detectors.yolo.infer.UavDetector` whose network runs in an ONNX Runtime CPU session
(``intra_op_num_threads`` = ``threads``); padding, decoding and NMS are shared, so detections
match the torch backend's up to float round-off.

Needs the optional ``onnxruntime`` package (``pip install -e ".[onnx]"``; it is in ``[test]``).
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from detectors.errors import WeightsError
from detectors.yolo.infer import UavDetector, load_weights
from detectors.yolo.model import YoloDetector
from detectors.yolo.postprocess import NMSConfig

OPSET = 17


def _require_onnxruntime():
    try:
        import onnxruntime
    except ImportError:
        raise WeightsError("ONNX backend: onnxruntime is not installed "
                           "(pip install -e \".[onnx]\")") from None
    return onnxruntime


def check_threads(threads, what: str) -> None:
    """:class:`WeightsError` naming ``what`` unless ``threads`` is an int ≥ 1 (not a bool)."""
    if type(threads) is not int or threads < 1:
        raise WeightsError(f"{what}: threads must be an int >= 1, got {threads!r}")


def open_session(path: str | Path, threads: int):
    """An ONNX Runtime CPU session of the graph at ``path`` with ``threads`` intra-op threads
    (one inter-op thread) that do not spin while idle; :class:`WeightsError` for bad
    ``threads``. Spinning threads of one session (ONNX Runtime's default) starve the next
    one, or torch, on a small CPU."""
    ort = _require_onnxruntime()
    check_threads(threads, "ONNX backend")
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def export_onnx(model: YoloDetector, path: str | Path, height: int = 480,
                width: int = 640) -> Path:
    """Write ``model`` (fused for inference) as ONNX for a ``height`` × ``width`` frame
    (padded to multiples of 32), input ``images`` (1, 3, H, W) in [0, 1], output ``pred``
    (1, N, 5 + C); atomic."""
    from testbed.io import atomic

    H, W = -(-int(height) // 32) * 32, -(-int(width) // 32) * 32
    if H < 32 or W < 32:
        raise WeightsError(f"export_onnx: frame must be at least 32×32 px, got {width}×{height}")
    model = model.eval()
    x = torch.zeros(1, 3, H, W)
    with atomic.atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation and tracer notes
        torch.onnx.export(model, (x,), str(tmp), dynamo=False, opset_version=OPSET,
                          input_names=["images"], output_names=["pred"])
    return Path(path)


class OnnxDetector(UavDetector):
    """:class:`UavDetector` with the network in ONNX Runtime (module docstring).

    ``threads``: ONNX Runtime's intra-op threads. ``cache``: folder for the exported graphs (one
    per input size; default a private temporary folder removed with the object)."""

    def __init__(self, model: YoloDetector, nms: NMSConfig | None = None, threads: int = 1,
                 cache: str | Path | None = None):
        _require_onnxruntime()
        super().__init__(model, nms)
        check_threads(threads, "OnnxDetector")
        self.threads = threads
        self._tmp = None if cache is not None else tempfile.TemporaryDirectory(prefix="onnx_")
        self.cache = Path(cache) if cache is not None else Path(self._tmp.name)
        self.cache.mkdir(parents=True, exist_ok=True)
        self._sessions: dict[tuple[int, int], object] = {}

    @classmethod
    def load(cls, path: str | Path | None = None, nms: NMSConfig | None = None,
             threads: int = 1) -> OnnxDetector:
        return cls(load_weights(path), nms, threads)

    def _session(self, H: int, W: int):
        if (H, W) not in self._sessions:
            f = export_onnx(self.model, self.cache / f"detector_{W}x{H}.onnx", H, W)
            self._sessions[(H, W)] = open_session(f, self.threads)
        return self._sessions[(H, W)]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        sess = self._session(int(x.shape[2]), int(x.shape[3]))
        outs = [sess.run(None, {"images": x[b:b + 1].numpy()})[0] for b in range(x.shape[0])]
        return torch.from_numpy(np.concatenate(outs))
