"""BlurNet: a compact encoder-decoder that reads local blur as classes, plus metric depth.

Per cell of a stride-4 grid the flow head gives logits over blur orientation bins
(0-180 deg, the blur's sign is unknowable) and over log-spaced blur length bins (px of the
input image). The readout is part of the network (and so of the ONNX graph): orientation
from the probability-weighted doubled-angle vector, length as the geometric mean of the
length distribution (exp of the expected log-length) times the orientation's concentration
(the length of the mean doubled-angle vector, 1 for a sure orientation, 0 for a uniform one),
so the ``flow`` output is a vector field in pixels whose per-pixel sign is arbitrary
(``flow_sign: per_pixel`` in docs/design.md). Both choices keep uncertain cells short: the
arithmetic mean over log-spaced bins is pulled to the long end by any spread, and a cell that
cannot see its blur (a flat face) then claimed a long blur in a random direction. The depth
head regresses log-depth (metres).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class NetConfig:
    """Architecture settings (stored in checkpoints and the ONNX provenance)."""

    widths: tuple[int, ...] = (24, 32, 48, 64, 96, 128)  # stem (stride 2), then strides 4..32
    orientation_bins: int = 16
    length_bins: int = 14
    min_length: float = 0.3  # px, centre of the first length bin (blur below this reads as none)
    max_length: float = 80.0  # px, centre of the last length bin
    min_depth: float = 0.1  # m, floor of the depth output
    structure_scales: tuple[int, ...] = (1, 2, 4)  # px scales of the fixed structure-tensor features
    # Windows (stride-4 cells) of the wide structure-tensor features fed straight to the flow head
    # (WideStructureTensor); () for none.
    context_windows: tuple[int, ...] = ()

    def length_centres(self) -> torch.Tensor:
        """Blur length bin centres in px, log-spaced."""
        return torch.logspace(math.log10(self.min_length), math.log10(self.max_length), self.length_bins)

    def orientation_centres(self) -> torch.Tensor:
        """Orientation bin centres in rad, in [0, pi)."""
        return (torch.arange(self.orientation_bins) + 0.5) * (math.pi / self.orientation_bins)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> NetConfig:
        """The config of a YAML or checkpoint dict (lists become the tuples the fields hold)."""
        fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
        return cls(**fields)


def _block(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, 1, 1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


def _orientation_features(j: torch.Tensor) -> list[torch.Tensor]:
    """log trace and the doubled-angle components (Jxx - Jyy, 2 Jxy) / trace of averaged products J."""
    trace = j[:, :1] + j[:, 1:2] + 1e-4
    return [torch.log(trace), (j[:, :1] - j[:, 1:2]) / trace, 2 * j[:, 2:] / trace]


class StructureTensor(nn.Module):
    """Fixed multi-scale structure-tensor features of the luminance, at stride 2.

    Blur along a direction suppresses the image gradients along it, so the locally averaged
    gradient outer product J = [[gx^2, gx gy], [gx gy, gy^2]] at a few scales carries the blur's
    orientation (doubled-angle components (Jxx - Jyy, 2 Jxy) / trace) and, through the energy
    across scales (log trace), its length. Three channels per scale; nothing here is learned.
    """

    kernels: torch.Tensor  # buffers (register_buffer)
    luma: torch.Tensor

    def __init__(self, scales: tuple[int, ...]) -> None:
        super().__init__()
        self.scales = scales
        sobel = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]]) / 8.0
        self.register_buffer("kernels", torch.stack([sobel, sobel.t()]).unsqueeze(1), persistent=False)
        self.register_buffer("luma", torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1), persistent=False)

    @property
    def channels(self) -> int:
        return 3 * len(self.scales)

    def outer_products(self, image: torch.Tensor, scales: tuple[int, ...]) -> dict[int, torch.Tensor]:
        """Per scale s: (gx^2, gy^2, gx gy) (B,3,H/s,W/s) of the luminance averaged over s x s pixels."""
        gray = (image * self.luma).sum(1, keepdim=True)
        out = {}
        for s in scales:
            g = F.avg_pool2d(gray, s) if s > 1 else gray
            grad = F.conv2d(F.pad(g, (1, 1, 1, 1), mode="replicate"), self.kernels)
            gx, gy = grad[:, :1], grad[:, 1:]
            out[s] = torch.cat([gx * gx, gy * gy, gx * gy], 1)
        return out

    def forward(self, image: torch.Tensor, products: dict[int, torch.Tensor] | None = None) -> torch.Tensor:
        """Features (B, channels, H/2, W/2); products: outer_products of the image, if already computed."""
        products = products if products is not None else self.outer_products(image, self.scales)
        size = (image.shape[-2] // 2, image.shape[-1] // 2)
        out = []
        for s in self.scales:
            j = F.avg_pool2d(products[s], 5, stride=1, padding=2, count_include_pad=False)
            out += _orientation_features(F.interpolate(j, size=size, mode="bilinear", align_corners=False))
        return torch.cat(out, 1)


class WideStructureTensor(StructureTensor):
    """Fixed structure-tensor features over wide windows, on the stride-4 grid of the flow head.

    A long blur leaves its orientation over a region wider than the 5x5 windows of
    :class:`StructureTensor`: here the gradient outer products (of the luminance and of its 2x
    average) are averaged over each stride-4 cell, then over ``windows`` cells around it (a window of
    7 cells spans 28 px). Three channels per gradient scale and window: log trace and the
    doubled-angle components (Jxx - Jyy, 2 Jxy) / trace, whose length is the coherence.
    """

    gradient_scales = (1, 2)

    def __init__(self, windows: tuple[int, ...]) -> None:
        super().__init__(scales=())
        self.windows = windows

    @property
    def channels(self) -> int:
        return 3 * len(self.gradient_scales) * len(self.windows)

    def forward(self, image: torch.Tensor, products: dict[int, torch.Tensor] | None = None) -> torch.Tensor:
        """Features (B, channels, H/4, W/4); products: outer_products of the image, if already computed."""
        products = products if products is not None else self.outer_products(image, self.gradient_scales)
        out = []
        for scale in self.gradient_scales:
            cells = F.avg_pool2d(products[scale], 4 // scale)
            for w in self.windows:
                out += _orientation_features(F.avg_pool2d(cells, w, stride=1, padding=w // 2, count_include_pad=False))
        return torch.cat(out, 1)


class _Up(nn.Module):
    def __init__(self, cin: int, cskip: int, cout: int) -> None:
        super().__init__()
        self.fuse = _block(cin + cskip, cout, 1)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.fuse(torch.cat([x, skip], dim=1))


def _softmax_means(logits: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """Means (B,M,h,w) of per-bin values under softmax(logits) over dim 1; values (M+1,K,1,1), last row ones.

    The same as (softmax(logits) * value).sum(1) per value row, as exp, one 1x1 convolution and a
    division: onnxruntime's channel-axis Softmax and the Mul/ReduceSum pairs cost ~9 % of the
    network's inference time, this ~1 %.
    """
    moments = F.conv2d(torch.exp(logits - logits.amax(1, keepdim=True)), values)
    return moments[:, :-1] / moments[:, -1:]


class BlurNet(nn.Module):
    """Shared encoder, a blur-class head and a log-depth head, all at stride 4."""

    orientation_values: torch.Tensor  # buffers (register_buffer)
    length_values: torch.Tensor

    output_stride = 4

    def __init__(self, config: NetConfig | None = None) -> None:
        super().__init__()
        self.config = config or NetConfig()
        w = self.config.widths
        self.stem = _block(3, w[0], 2)  # /2
        self.structure = StructureTensor(self.config.structure_scales)
        self.down = nn.ModuleList(
            _block(w[i] + (self.structure.channels if i == 0 else 0), w[i + 1], 2) for i in range(len(w) - 1)
        )  # /4 ... /64
        self.context = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(w[-1], w[-1], 1), nn.ReLU(inplace=True))
        self.up = nn.ModuleList(_Up(w[i + 1], w[i], w[i]) for i in reversed(range(1, len(w) - 1)))
        head_in = w[1]
        self.wide = WideStructureTensor(self.config.context_windows) if self.config.context_windows else None
        self.flow_head = nn.Sequential(
            nn.Conv2d(head_in + (self.wide.channels if self.wide else 0), head_in, 3, 1, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(head_in, self.config.orientation_bins + self.config.length_bins, 1),
        )
        self.depth_head = nn.Sequential(
            nn.Conv2d(head_in, head_in, 3, 1, 1), nn.ReLU(inplace=True), nn.Conv2d(head_in, 1, 1)
        )
        centres = self.config.orientation_centres()
        ones = torch.ones_like(centres)
        # Per-bin values whose probability-weighted means the readout takes, as 1x1 convolution weights
        # with a last row of ones (the softmax normaliser): (cos 2a, sin 2a, 1) and (log length, 1).
        orientation_values = torch.stack([torch.cos(2 * centres), torch.sin(2 * centres), ones])
        length_values = torch.stack([torch.log(self.config.length_centres()), torch.ones(self.config.length_bins)])
        self.register_buffer("orientation_values", orientation_values[:, :, None, None], persistent=False)
        self.register_buffer("length_values", length_values[:, :, None, None], persistent=False)

    def features(self, image: torch.Tensor, structure: torch.Tensor) -> torch.Tensor:
        """Decoder features at stride 4, (B, widths[1], H/4, W/4); structure: the image's StructureTensor features."""
        skips = [torch.cat([self.stem(image), structure], 1)]
        for layer in self.down:
            skips.append(layer(skips[-1]))
        x = skips[-1] + self.context(skips[-1])
        for layer, skip in zip(self.up, reversed(skips[1:-1]), strict=True):
            x = layer(x, skip)
        return x

    def forward_logits(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Orientation logits (B,Ko,h,w), length logits (B,Kl,h,w), log-depth (B,1,h,w), all float32.

        The fixed structure-tensor features are computed in float32 even under autocast (training
        with ``bf16``): in bfloat16 their 8-bit mantissa would lose the small differences of the
        gradient products that carry the blur's orientation. Only the learned layers follow autocast.
        """
        with torch.autocast(image.device.type, enabled=False):
            scales = set(self.structure.scales) | (set(self.wide.gradient_scales) if self.wide is not None else set())
            products = self.structure.outer_products(image, tuple(sorted(scales)))  # shared by both feature sets
            structure = self.structure(image, products)
            wide = self.wide(image, products) if self.wide is not None else None
        x = self.features(image, structure)
        logits = self.flow_head(torch.cat([x, wide], 1) if wide is not None else x).float()
        k = self.config.orientation_bins
        return logits[:, :k], logits[:, k:], self.depth_head(x).float()

    def readout(self, orientation_logits: torch.Tensor, length_logits: torch.Tensor) -> torch.Tensor:
        """Flow (B,2,h,w) in px from the class logits; per-pixel sign arbitrary."""
        c, s = _softmax_means(orientation_logits, self.orientation_values).split(1, dim=1)
        angle = 0.5 * torch.atan2(s, c)
        concentration = torch.sqrt(c * c + s * s + 1e-12)
        length = concentration * torch.exp(_softmax_means(length_logits, self.length_values))
        return torch.cat([length * torch.cos(angle), length * torch.sin(angle)], dim=1)

    def depth_from_log(self, log_depth: torch.Tensor) -> torch.Tensor:
        return torch.exp(log_depth).clamp_min(self.config.min_depth)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The ONNX contract: flow (B,2,H/4,W/4) px, depth (B,1,H/4,W/4) m."""
        orientation, length, log_depth = self.forward_logits(image)
        return self.readout(orientation, length), self.depth_from_log(log_depth)
