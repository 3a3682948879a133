"""YOLOv5n's network (the v6.0 layout of ``yolov5n.yaml``: width 0.25, depth 0.33), for latency
comparison on this machine only.

YOLOv5n's published CPU latency comes from a larger CPU; this module lets
``dpi-testbed bench --only detector`` time that architecture beside ours in the same process, on
the same 640×480 input. The weights are random (nothing is downloaded; latency does not depend on
the values), so it detects nothing. Built from our own blocks, which are YOLOv5's: ``ConvBNAct``
is its ``Conv`` (conv without bias, BN eps 1e-3, SiLU), ``CSPBlock`` its ``C3`` (half the
channels through bottlenecks of a 1×1 and a 3×3 conv), ``SPPF`` its ``SPPF``.

Layout (channels after width 0.25, repeats after depth 0.33):
backbone 6×6/2 conv (padding 2) → 16, 3×3/2 → 32, C3 ×1, 3×3/2 → 64, C3 ×2, 3×3/2 → 128,
C3 ×3, 3×3/2 → 256, C3 ×1, SPPF; head (PANet): 1×1 → 128, upsample, concat P4, C3 ×1 (no
shortcut) → 128, 1×1 → 64, upsample, concat P3, C3 → 64 (out, stride 8), 3×3/2, concat, C3 →
128 (out, 16), 3×3/2, concat, C3 → 256 (out, 32); Detect: a 1×1 conv per level to 3 anchors ×
(5 + classes).
"""

from __future__ import annotations

import torch
from torch import nn

from detectors.yolo.model import SPPF, ConvBNAct, CSPBlock

N_ANCHORS = 3


class Yolov5nArch(nn.Module):
    """YOLOv5n's network for ``num_classes`` classes (module docstring). Input (B, 3, H, W), H
    and W multiples of 32; output the three raw Detect maps (B, 3·(5 + C), H/s, W/s), s = 8,
    16, 32."""

    def __init__(self, num_classes: int = 80):
        super().__init__()
        c1, c2, c3, c4, c5 = 16, 32, 64, 128, 256
        self.b0 = ConvBNAct(3, c1, 6, 2, p=2)
        self.b1 = nn.Sequential(ConvBNAct(c1, c2, 3, 2), CSPBlock(c2, c2, 1, True, False))
        self.b2 = nn.Sequential(ConvBNAct(c2, c3, 3, 2), CSPBlock(c3, c3, 2, True, False))  # P3
        self.b3 = nn.Sequential(ConvBNAct(c3, c4, 3, 2), CSPBlock(c4, c4, 3, True, False))  # P4
        self.b4 = nn.Sequential(ConvBNAct(c4, c5, 3, 2), CSPBlock(c5, c5, 1, True, False),
                                SPPF(c5, c5))
        self.h10 = ConvBNAct(c5, c4, 1)
        self.h13 = CSPBlock(2 * c4, c4, 1, False, False)
        self.h14 = ConvBNAct(c4, c3, 1)
        self.h17 = CSPBlock(2 * c3, c3, 1, False, False)
        self.h18 = ConvBNAct(c3, c3, 3, 2)
        self.h20 = CSPBlock(2 * c3, c4, 1, False, False)
        self.h21 = ConvBNAct(c4, c4, 3, 2)
        self.h23 = CSPBlock(2 * c4, c5, 1, False, False)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        out = N_ANCHORS * (5 + num_classes)
        self.detect = nn.ModuleList(nn.Conv2d(c, out, 1) for c in (c3, c4, c5))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        p3 = self.b2(self.b1(self.b0(x)))
        p4 = self.b3(p3)
        p5 = self.b4(p4)
        t10 = self.h10(p5)
        t14 = self.h14(self.h13(torch.cat([self.up(t10), p4], 1)))
        o3 = self.h17(torch.cat([self.up(t14), p3], 1))
        o4 = self.h20(torch.cat([self.h18(o3), t14], 1))
        o5 = self.h23(torch.cat([self.h21(o4), t10], 1))
        return [d(o) for d, o in zip(self.detect, (o3, o4, o5), strict=True)]

    def fuse(self) -> Yolov5nArch:
        """Fold every batch norm into its convolution (YOLOv5 does so for inference); eval
        mode; returns self."""
        self.eval()
        for m in self.modules():
            if isinstance(m, ConvBNAct):
                m.fuse()
        return self
