"""Training batches from rendered sample shards: random crops, zooms, flips and photometric jitter.

Crops keep the full-resolution blur statistics (the flow is local) and vary the field of
view and principal point; a zoom resamples the crop as a camera of other focal lengths would see
the same motion (the flow in px and the intrinsics scale, depth and motion stay), so that the
same surfaces show blur of other lengths; flips mirror the motion exactly; photometric jitter
covers the exposure, gain and response curves of real cameras.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ..intrinsics import Intrinsics
from ..synth.shards import Shard
from .linear_blur import LinearBlurSource

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
MIRROR_FLOW = np.array([[[-1.0]], [[1.0]]], np.float32)


@dataclass
class Batch:
    """A training batch (torch tensors); flow px, depth m, intrinsics (B,4) at the crop."""

    image: torch.Tensor  # (B,3,h,w) normalised
    flow: torch.Tensor  # (B,2,h,w)
    depth: torch.Tensor  # (B,h,w)
    valid: torch.Tensor  # (B,h,w) bool
    intrinsics: torch.Tensor  # (B,4) fx fy cx cy, px of the crop
    motion: torch.Tensor  # (B,6) t (m), theta (rad) over the exposure
    has_motion: torch.Tensor  # (B,) bool: False for bootstrap samples (no depth, no camera motion)

    def cat(self, other: Batch) -> Batch:
        """Both batches in one (same crop size)."""
        return Batch(*(torch.cat([getattr(self, f), getattr(other, f)]) for f in self.__dataclass_fields__))

    def to(self, device: torch.device) -> Batch:
        """The same batch on ``device``."""
        return Batch(*(getattr(self, f).to(device) for f in self.__dataclass_fields__))


class SamplePool:
    """All samples of the shards in a folder, held in memory (uint8 / float16)."""

    def __init__(self, folder: str | Path, max_samples: int = 12000, blur_sampling: float = 0.0) -> None:
        """blur_sampling > 0 (px): draw samples with probability ~ min(median blur, blur_sampling),
        so that frames whose blur is too small to read (the static end) do not dominate early training."""
        self.folder = Path(folder)
        self.max_samples = max_samples
        self.blur_sampling = blur_sampling
        self.probabilities: np.ndarray | None = None
        self._loaded: set[Path] = set()
        self.arrays: dict[str, np.ndarray] = {}
        self.refresh()

    def __len__(self) -> int:
        return 0 if not self.arrays else len(self.arrays["image"])

    def refresh(self) -> int:
        """Load shards that appeared since the last call; returns how many samples were added."""
        added = 0
        for path in sorted(self.folder.glob("shard_*.npz")):
            if path in self._loaded or path.name.endswith(".tmp.npz") or len(self) >= self.max_samples:
                continue
            try:
                shard = Shard(path)
            except (OSError, ValueError, KeyError):
                continue  # still being written: picked up next time
            self._loaded.add(path)
            samples = [shard[i] for i in range(len(shard))]
            keep = {
                "image": np.stack([s.image for s in samples]),
                "depth": np.stack([s.depth for s in samples]).astype(np.float16),
                "flow_fw": np.stack([np.nan_to_num(s.flow_fw) for s in samples]).astype(np.float16),
                "valid": np.stack([s.valid for s in samples]),
                "intrinsics": np.array(
                    [[s.intrinsics.fx, s.intrinsics.fy, s.intrinsics.cx, s.intrinsics.cy] for s in samples], np.float32
                ),
                "translation": np.stack([s.translation for s in samples]).astype(np.float32),
                "rotation": np.stack([s.rotation for s in samples]).astype(np.float32),
            }
            if self.arrays:
                self.arrays = {k: np.concatenate([self.arrays[k], v]) for k, v in keep.items()}
            else:
                self.arrays = keep
            added += len(samples)
        if added and self.blur_sampling > 0:
            flow = self.arrays["flow_fw"]
            median = np.array([np.median(np.hypot(f[0].astype(np.float32), f[1].astype(np.float32))) for f in flow])
            weight = np.clip(median, 0.05 * self.blur_sampling, self.blur_sampling)
            self.probabilities = weight / weight.sum()
        return added

    def batch(
        self,
        rng: np.random.Generator,
        size: int,
        crop: tuple[int, int] | None,
        augment: bool,
        zoom: tuple[float, float] = (1.0, 1.0),
    ) -> Batch:
        """Random samples, each randomly cropped (to ``crop`` = (h, w)), zoomed and augmented.

        zoom: range of the zoom factor (log-uniform; > 1 magnifies): a window of crop / zoom px of the frame
        is resampled to ``crop`` (:func:`resample_view`); factors below crop / frame size are raised to it.
        """
        idx = rng.choice(len(self), size, p=self.probabilities) if augment else rng.integers(0, len(self), size)
        a = self.arrays
        full_h, full_w = a["image"].shape[1:3]
        ch, cw = crop or (full_h, full_w)
        smallest = max(ch / full_h, cw / full_w)
        zooming = augment and tuple(zoom) != (1.0, 1.0)  # no draw otherwise: unzoomed runs keep their batches
        images, flows, depths, valids, intr, motion = [], [], [], [], [], []
        for i in idx:
            factor = max(smallest, float(np.exp(rng.uniform(*np.log(zoom))))) if zooming else 1.0
            wh, ww = min(full_h, round(ch / factor)), min(full_w, round(cw / factor))
            y0 = int(rng.integers(0, full_h - wh + 1)) if augment else (full_h - wh) // 2
            x0 = int(rng.integers(0, full_w - ww + 1)) if augment else (full_w - ww) // 2
            sl = (slice(y0, y0 + wh), slice(x0, x0 + ww))
            img = a["image"][i][sl]
            flo = a["flow_fw"][i][:, sl[0], sl[1]].astype(np.float32)
            dep = a["depth"][i][sl].astype(np.float32)
            val = a["valid"][i][sl]
            k = Intrinsics(*(float(x) for x in a["intrinsics"][i])).crop(x0, y0)
            if (wh, ww) != (ch, cw):
                img, flo, dep, val, k = resample_view(img, flo, dep, val, k, (ch, cw))
            fx, fy, cx, cy = k.fx, k.fy, k.cx, k.cy
            t = a["translation"][i].astype(np.float32).copy()
            th = a["rotation"][i].astype(np.float32).copy()
            if augment and rng.random() < 0.5:  # mirror x: flow u, t_x, th_y, th_z change sign
                img, flo, dep, val = img[:, ::-1], flo[:, :, ::-1] * MIRROR_FLOW, dep[:, ::-1], val[:, ::-1]
                cx = cw - 1 - cx
                t[0], th[1], th[2] = -t[0], -th[1], -th[2]
            images.append(np.ascontiguousarray(img))
            flows.append(np.ascontiguousarray(flo))
            depths.append(np.ascontiguousarray(dep))
            valids.append(np.ascontiguousarray(val))
            intr.append((fx, fy, cx, cy))
            motion.append(np.concatenate([t, th]))
        return Batch(
            image=to_network_input(np.stack(images), rng if augment else None),
            flow=torch.from_numpy(np.stack(flows)),
            depth=torch.from_numpy(np.stack(depths)),
            valid=torch.from_numpy(np.stack(valids)),
            intrinsics=torch.tensor(np.array(intr, np.float32)),
            motion=torch.from_numpy(np.stack(motion).astype(np.float32)),
            has_motion=torch.ones(len(images), dtype=torch.bool),
        )


def resample_view(
    image: np.ndarray,
    flow: np.ndarray,
    depth: np.ndarray,
    valid: np.ndarray,
    intrinsics: Intrinsics,
    size: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Intrinsics]:
    """A view resampled to ``size`` = (h, w): what a camera with its focal lengths scaled by w / W and h / H
    sees of the same motion. Image (H,W,3), flow (2,H,W) px and intrinsics (px, Intrinsics.scale) scale;
    depth (H,W) m, taken at the nearest pixel, stays; a pixel is valid where all the pixels it is drawn
    from are (area averaging when shrinking, bilinear when magnifying)."""
    h, w = size
    sx, sy = w / image.shape[1], h / image.shape[0]
    interpolation = cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR

    def resized(a: np.ndarray, how: int = interpolation) -> np.ndarray:
        return cv2.resize(a, (w, h), interpolation=how)

    flow = np.stack([resized(flow[0]) * sx, resized(flow[1]) * sy]).astype(np.float32)
    return (
        resized(image),
        flow,
        resized(depth, cv2.INTER_NEAREST),
        resized(valid.astype(np.float32)) > 0.999,
        intrinsics.scale(sx, sy),
    )


def linear_blur_batch(source: LinearBlurSource, rng: np.random.Generator, size: int, crop: tuple[int, int]) -> Batch:
    """Bootstrap samples (uniform linear blur on texture) as a Batch; depth 0 and no motion (ignored by the losses)."""
    h, w = crop
    pairs = [source.sample(rng, h, w) for _ in range(size)]
    flow = np.stack([np.broadcast_to(f[:, None, None], (2, h, w)) for _, f in pairs]).astype(np.float32)
    return Batch(
        image=to_network_input(np.stack([img for img, _ in pairs]), rng),
        flow=torch.from_numpy(flow),
        depth=torch.zeros(size, h, w),
        valid=torch.ones(size, h, w, dtype=torch.bool),
        intrinsics=torch.tensor([[w / 2, w / 2, (w - 1) / 2, (h - 1) / 2]] * size, dtype=torch.float32),
        motion=torch.zeros(size, 6),
        has_motion=torch.zeros(size, dtype=torch.bool),
    )


def to_network_input(images: np.ndarray, rng: np.random.Generator | None) -> torch.Tensor:
    """(B,H,W,3) uint8 -> normalised (B,3,H,W), photometrically jittered when ``rng`` is given."""
    image = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0
    if rng is not None:
        image = photometric_jitter(image, rng)
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (image - mean) / std


def photometric_jitter(image: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
    """Gain, gamma, per-channel white balance, desaturation and noise on (B,3,H,W) in [0,1]."""
    b = image.shape[0]

    def uniform(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return torch.from_numpy(rng.uniform(lo, hi, (b, *shape)).astype(np.float32))

    gamma = uniform(0.7, 1.4, 1, 1, 1)
    gain = uniform(0.6, 1.5, 1, 1, 1)
    balance = uniform(0.85, 1.15, 3, 1, 1)
    out = (image.clamp(0, 1) ** gamma) * gain * balance
    gray = out.mean(1, keepdim=True)
    sat = uniform(0.0, 1.2, 1, 1, 1)
    out = gray + (out - gray) * sat
    noise = uniform(0.0, 0.03, 1, 1, 1)
    out = out + noise * torch.from_numpy(rng.standard_normal(out.shape).astype(np.float32))
    return out.clamp(0, 1)
