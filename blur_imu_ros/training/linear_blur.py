"""Bootstrap samples: the texture bank's tiles under a uniform linear blur of known orientation and length.

Rendered rooms teach the whole task but carry a weak, confounded blur signal at first (large flat
faces, texture edges); a network trained on them alone sits at the prior for thousands of steps.
A share of these simple samples in every batch (rich texture everywhere, one blur per crop, blurred
in linear light, camera noise and 8-bit quantisation) gives the early layers the blur detectors to
start from. They carry no depth and no camera motion: those losses ignore them.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..synth.textures import TextureConfig, linear_to_srgb, srgb_to_linear, texture_tiles


def line_kernel(length: float, angle: float) -> np.ndarray:
    """Normalised kernel of a line segment of ``length`` px at ``angle`` rad, anti-aliased (bilinear splats)."""
    half = math.ceil(length / 2) + 2
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float64)
    t = np.linspace(-length / 2, length / 2, max(2, int(4 * length) + 1))
    x, y = half + t * math.cos(angle), half + t * math.sin(angle)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(k, (y0 + dy, x0 + dx), w)
    return (k / k.sum()).astype(np.float32)


class LinearBlurSource:
    """Endless bootstrap samples of a given size from the renderer's texture bank: textures' tiles
    (default: the default textures with procedural seed `seed`; with photo folders, give the training
    shards' TextureConfig, so that the bootstrap shows no photo held back for validation)."""

    def __init__(self, seed: int = 0, max_length: float = 40.0, textures: TextureConfig | None = None) -> None:
        self.tiles = [srgb_to_linear(t) for t in texture_tiles(textures or TextureConfig(seed=seed))[0]]
        self.max_length = max_length

    def _texture(self, rng: np.random.Generator, height: int, width: int) -> np.ndarray:
        """A linear-light (H,W,3) texture: a tile of the bank, or multi-scale colour noise (detail everywhere)."""
        if rng.random() < 0.5:
            cell = int(rng.choice([2, 3, 4, 6, 8]))
            coarse = rng.random((height // cell + 2, width // cell + 2, 3)).astype(np.float32)
            noise = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
            noise = noise + np.float32(rng.uniform(0, 0.6)) * rng.random((height, width, 3)).astype(np.float32)
            return srgb_to_linear(np.clip(noise / max(float(noise.max()), 1e-6), 0, 1))
        tile = self.tiles[int(rng.integers(len(self.tiles)))]
        scale = float(np.exp(rng.uniform(math.log(0.4), math.log(2.0))))
        interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        src = cv2.resize(tile, None, fx=scale, fy=scale, interpolation=interpolation)
        big = np.tile(src, (height // src.shape[0] + 2, width // src.shape[1] + 2, 1))
        y0 = int(rng.integers(0, big.shape[0] - height + 1))
        x0 = int(rng.integers(0, big.shape[1] - width + 1))
        return big[y0 : y0 + height, x0 : x0 + width]

    def sample(self, rng: np.random.Generator, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
        """(H,W,3) uint8 image and its (2,) flow vector in px (sign arbitrary)."""
        pad = int(self.max_length) + 4
        patch = self._texture(rng, height + 2 * pad, width + 2 * pad) * np.float32(rng.uniform(0.3, 1.5))
        length = float(np.exp(rng.uniform(math.log(1.0), math.log(self.max_length))))
        angle = float(rng.uniform(0, math.pi))
        blurred = cv2.filter2D(patch, -1, line_kernel(length, angle), borderType=cv2.BORDER_REFLECT)
        out = linear_to_srgb(np.clip(blurred[pad : pad + height, pad : pad + width], 0, 1))
        out = out + rng.normal(0, rng.uniform(0.0, 0.02), out.shape)
        image = np.clip(np.round(out * 255), 0, 255).astype(np.uint8)
        return image, np.array([length * math.cos(angle), length * math.sin(angle)], np.float32)
