"""The YOLO-style detector network: CSP backbone, PAFPN neck, decoupled anchor-free head.

Layout after YOLOX (Ge et al. 2021, arXiv 2107.08430): a CSPDarknet-like backbone gives features
at strides 8, 16 and 32; a path-aggregation neck mixes them top-down and bottom-up; each level has a
decoupled head (one branch for class scores, one for box and objectness). The model size is set by
two multipliers, ``width`` (channels) and ``depth`` (bottleneck repeats), never by a separate class.

Output of :meth:`YoloDetector.forward` for an input of shape (B, 3, H, W), H and W multiples of 32:
a tensor (B, N, 5 + C) of *raw* predictions over all N = Σ_s (H/s)(W/s) grid points, levels in
order of stride, row-major inside a level. Columns: (dx, dy, log w, log h) in grid units, the
objectness logit, C class logits. :func:`detectors.yolo.postprocess.decode` turns them into boxes.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import nn

from detectors.errors import ModelConfigError

CLASS_NAMES: tuple[str, ...] = ("quadrotor", "hexacopter")
"""Detector classes: the airframe type, i.e. the paper's "wing type" P-ID feature."""

STRIDES: tuple[int, ...] = (8, 16, 32)


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Size of the network.

    ``width`` scales the channel counts (64·width at the stem ... 1024·width at stride 32 in
    YOLOX); ``depth`` scales the number of bottlenecks per CSP block (3, 9, 9, 3 at depth 1).
    The defaults are our own "pico" setting, smaller than YOLOX-Nano (width 0.25, depth 0.33),
    chosen for a ≤ 15 ms latency budget at 640×480 on two CPU threads (``dpi-testbed bench
    --only detector`` times it). ``depthwise`` uses depthwise-separable 3×3 convolutions
    as YOLOX-Nano does.
    """

    width: float = 0.125
    depth: float = 0.33
    num_classes: int = len(CLASS_NAMES)
    depthwise: bool = False
    head_width: float = 0.125  # head channels = 256·head_width (YOLOX: 256·width)
    head_convs: int = 1  # 3×3 convolutions per head branch (YOLOX: 2)

    def __post_init__(self) -> None:
        if not 0.0 < self.width <= 2.0:
            raise ModelConfigError(f"model width must be in (0, 2], got {self.width}")
        if not 0.0 < self.depth <= 2.0:
            raise ModelConfigError(f"model depth must be in (0, 2], got {self.depth}")
        if self.num_classes < 1:
            raise ModelConfigError(f"model num_classes must be >= 1, got {self.num_classes}")
        if not 1 <= self.head_convs <= 4:
            raise ModelConfigError(f"model head_convs must be in 1..4, got {self.head_convs}")
        if not 0.0 < self.head_width <= 2.0:
            raise ModelConfigError(f"model head_width must be in (0, 2], got {self.head_width}")

    def channels(self, base: int) -> int:
        """``base`` scaled by ``width``, rounded to a multiple of 8 (at least 8)."""
        return max(8, math.ceil(base * self.width / 8.0) * 8)

    def repeats(self, base: int) -> int:
        return max(1, round(base * self.depth))


class ConvBNAct(nn.Module):
    """Convolution (no bias) → batch norm → SiLU. Padding ``p``, by default k // 2 ('same'
    for an odd ``k``)."""

    def __init__(self, c_in: int, c_out: int, k: int = 1, s: int = 1, groups: int = 1,
                 p: int | None = None):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, k, s, k // 2 if p is None else p, groups=groups,
                              bias=False)
        self.bn = nn.BatchNorm2d(c_out, eps=1e-3, momentum=0.03)
        self.act = nn.SiLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.bn is None:
            return self.act(self.conv(x))
        return self.act(self.bn(self.conv(x)))

    @torch.no_grad()
    def fuse(self) -> None:
        """Fold the batch norm into the convolution (inference only; same outputs)."""
        if self.bn is None:
            return
        bn, conv = self.bn, self.conv
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        fused = nn.Conv2d(
            conv.in_channels,
            conv.out_channels,
            conv.kernel_size,
            conv.stride,
            conv.padding,
            groups=conv.groups,
            bias=True,
        )
        fused.weight.copy_(conv.weight * scale.reshape(-1, 1, 1, 1))
        fused.bias.copy_(bn.bias - bn.running_mean * scale)
        self.conv, self.bn = fused, None


class DWConv(nn.Module):
    """Depthwise k×k convolution followed by a pointwise 1×1 convolution."""

    def __init__(self, c_in: int, c_out: int, k: int = 3, s: int = 1):
        super().__init__()
        self.dw = ConvBNAct(c_in, c_in, k, s, groups=c_in)
        self.pw = ConvBNAct(c_in, c_out, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pw(self.dw(x))


def _conv3(c_in: int, c_out: int, s: int, depthwise: bool) -> nn.Module:
    return DWConv(c_in, c_out, 3, s) if depthwise else ConvBNAct(c_in, c_out, 3, s)


class Bottleneck(nn.Module):
    def __init__(self, c: int, shortcut: bool, depthwise: bool):
        super().__init__()
        self.cv1 = ConvBNAct(c, c, 1)
        self.cv2 = _conv3(c, c, 1, depthwise)
        self.add = shortcut

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class CSPBlock(nn.Module):
    """Cross-stage partial block: half the channels through ``n`` bottlenecks, then concatenate."""

    def __init__(self, c_in: int, c_out: int, n: int, shortcut: bool, depthwise: bool):
        super().__init__()
        hidden = c_out // 2
        self.cv1 = ConvBNAct(c_in, hidden, 1)
        self.cv2 = ConvBNAct(c_in, hidden, 1)
        self.m = nn.Sequential(*(Bottleneck(hidden, shortcut, depthwise) for _ in range(n)))
        self.cv3 = ConvBNAct(2 * hidden, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.cv3(torch.cat([self.m(self.cv1(x)), self.cv2(x)], dim=1))


class SPPF(nn.Module):
    """Spatial pyramid pooling (fast form: three chained 5×5 max-pools)."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        hidden = c_in // 2
        self.cv1 = ConvBNAct(c_in, hidden, 1)
        self.pool = nn.MaxPool2d(5, 1, 2)
        self.cv2 = ConvBNAct(4 * hidden, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.cv1(x)
        y1 = self.pool(x)
        y2 = self.pool(y1)
        return self.cv2(torch.cat([x, y1, y2, self.pool(y2)], dim=1))


class Backbone(nn.Module):
    """CSPDarknet-like backbone; returns features at strides 8, 16, 32."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        c1, c2, c3, c4, c5 = (cfg.channels(b) for b in (64, 128, 256, 512, 1024))
        dw = cfg.depthwise
        self.stem = ConvBNAct(3, c1, 3, 2)
        self.dark2 = nn.Sequential(
            _conv3(c1, c2, 2, dw), CSPBlock(c2, c2, cfg.repeats(3), True, dw)
        )
        self.dark3 = nn.Sequential(
            _conv3(c2, c3, 2, dw), CSPBlock(c3, c3, cfg.repeats(9), True, dw)
        )
        self.dark4 = nn.Sequential(
            _conv3(c3, c4, 2, dw), CSPBlock(c4, c4, cfg.repeats(9), True, dw)
        )
        self.dark5 = nn.Sequential(
            _conv3(c4, c5, 2, dw), SPPF(c5, c5), CSPBlock(c5, c5, cfg.repeats(3), False, dw)
        )
        self.out_channels = (c3, c4, c5)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.dark2(self.stem(x))
        p3 = self.dark3(x)
        p4 = self.dark4(p3)
        p5 = self.dark5(p4)
        return p3, p4, p5


class PAFPN(nn.Module):
    """Path-aggregation neck: top-down (upsample + CSP) then bottom-up (strided conv + CSP)."""

    def __init__(self, cfg: ModelConfig, chans: tuple[int, int, int]):
        super().__init__()
        c3, c4, c5 = chans
        n = cfg.repeats(3)
        dw = cfg.depthwise
        self.lat5 = ConvBNAct(c5, c4, 1)
        self.td4 = CSPBlock(2 * c4, c4, n, False, dw)
        self.lat4 = ConvBNAct(c4, c3, 1)
        self.td3 = CSPBlock(2 * c3, c3, n, False, dw)
        self.down3 = _conv3(c3, c3, 2, dw)
        self.bu4 = CSPBlock(2 * c3, c4, n, False, dw)
        self.down4 = _conv3(c4, c4, 2, dw)
        self.bu5 = CSPBlock(2 * c4, c5, n, False, dw)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")

    def forward(
        self, feats: tuple[torch.Tensor, torch.Tensor, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        p3, p4, p5 = feats
        l5 = self.lat5(p5)
        t4 = self.td4(torch.cat([self.up(l5), p4], 1))
        l4 = self.lat4(t4)
        o3 = self.td3(torch.cat([self.up(l4), p3], 1))
        o4 = self.bu4(torch.cat([self.down3(o3), l4], 1))
        o5 = self.bu5(torch.cat([self.down4(o4), l5], 1))
        return o3, o4, o5


class DecoupledHead(nn.Module):
    """One head per level: 1×1 stem, then a class branch and a box/objectness branch."""

    def __init__(self, cfg: ModelConfig, chans: tuple[int, int, int]):
        super().__init__()
        hidden = max(16, int(256 * cfg.head_width))
        dw = cfg.depthwise
        self.stems = nn.ModuleList(ConvBNAct(c, hidden, 1) for c in chans)
        n = cfg.head_convs
        self.cls_convs = nn.ModuleList(
            nn.Sequential(*(_conv3(hidden, hidden, 1, dw) for _ in range(n))) for _ in chans
        )
        self.reg_convs = nn.ModuleList(
            nn.Sequential(*(_conv3(hidden, hidden, 1, dw) for _ in range(n))) for _ in chans
        )
        self.cls_preds = nn.ModuleList(nn.Conv2d(hidden, cfg.num_classes, 1) for _ in chans)
        self.reg_preds = nn.ModuleList(nn.Conv2d(hidden, 4, 1) for _ in chans)
        self.obj_preds = nn.ModuleList(nn.Conv2d(hidden, 1, 1) for _ in chans)
        self._init_bias()

    def _init_bias(self, prior: float = 1e-2) -> None:
        # Focal-loss style prior (Lin et al. 2017): start with P(object) ≈ 1 % everywhere so the
        # many background cells do not swamp the first iterations.
        b = -math.log((1.0 - prior) / prior)
        for conv in (*self.cls_preds, *self.obj_preds):
            nn.init.constant_(conv.bias, b)

    def forward(self, feats: tuple[torch.Tensor, ...]) -> torch.Tensor:
        outs = []
        for i, x in enumerate(feats):
            x = self.stems[i](x)
            c = self.cls_preds[i](self.cls_convs[i](x))
            r = self.reg_convs[i](x)
            out = torch.cat([self.reg_preds[i](r), self.obj_preds[i](r), c], 1)  # (B, 5+C, h, w)
            outs.append(out.flatten(2))
        return torch.cat(outs, 2).permute(0, 2, 1).contiguous()


class YoloDetector(nn.Module):
    """Backbone + neck + head. Input: float (B, 3, H, W) RGB in [0, 1], H, W multiples of 32."""

    def __init__(self, cfg: ModelConfig | None = None):
        super().__init__()
        self.cfg = cfg or ModelConfig()
        self.backbone = Backbone(self.cfg)
        self.neck = PAFPN(self.cfg, self.backbone.out_channels)
        self.head = DecoupledHead(self.cfg, self.backbone.out_channels)
        self.strides = STRIDES

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 3 or x.shape[2] % 32 or x.shape[3] % 32:
            raise ModelConfigError(
                f"detector input must be (B, 3, H, W), H, W multiples of 32, got {tuple(x.shape)}"
            )
        return self.head(self.neck(self.backbone(x)))

    def fuse(self) -> YoloDetector:
        """Fold every batch norm into its convolution and switch to eval mode; returns self."""
        self.eval()
        for m in self.modules():
            if isinstance(m, ConvBNAct):
                m.fuse()
        return self


def num_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def make_grids(height: int, width: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """Grid points of all levels for an (H, W) input: (N, 3) rows of (gx, gy, stride).

    Same order as the model's output rows; ``gx, gy`` are integer cell indices at that stride.
    """
    rows = []
    for s in STRIDES:
        h, w = height // s, width // s
        yy, xx = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
        g = torch.stack([xx.reshape(-1), yy.reshape(-1), torch.full((h * w,), s)], 1)
        rows.append(g)
    return torch.cat(rows, 0).to(device=device, dtype=torch.float32)
