"""Bring a camera frame to the model's input: centre crop to its aspect ratio, area resize, normalisation."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from .intrinsics import Intrinsics


def _check_size(name: str, height: int, width: int) -> None:
    if int(height) != height or int(width) != width or height <= 0 or width <= 0:
        raise ValueError(f"{name} size must be positive integers, got height={height}, width={width}")


def crop_to_aspect(height: int, width: int, out_h: int, out_w: int) -> tuple[int, int, int, int]:
    """The centred crop (y0, x0, h, w) of a height x width image whose aspect w/h is closest to out_w/out_h.

    The cropped side is rounded to whole pixels; the other side is kept entire.
    """
    _check_size("image", height, width)
    _check_size("output", out_h, out_w)
    if width * out_h > height * out_w:  # too wide: crop columns
        h, w = height, max(1, min(width, round(height * out_w / out_h)))
    else:  # too tall (or exact): crop rows
        h, w = max(1, min(height, round(width * out_h / out_w))), width
    return (height - h) // 2, (width - w) // 2, h, w


def crop_resize(rgb: np.ndarray, intrinsics: Intrinsics, out_h: int, out_w: int) -> tuple[np.ndarray, Intrinsics]:
    """Centre crop `rgb` (H, W, C) to the aspect out_w/out_h and resize it to (out_h, out_w) with cv2.INTER_AREA.

    Returns the resized image and the intrinsics (pixels) of that image, transformed exactly: the crop
    shifts the principal point, the resize scales each axis by its own factor (fx != fy stays exact).
    """
    if rgb.ndim not in (2, 3) or rgb.size == 0:
        raise ValueError(f"crop_resize needs an (H, W) or (H, W, C) image, got shape {rgb.shape}")
    height, width = rgb.shape[:2]
    y0, x0, h, w = crop_to_aspect(height, width, out_h, out_w)
    cropped = rgb[y0 : y0 + h, x0 : x0 + w]
    if (h, w) == (out_h, out_w):
        resized = np.ascontiguousarray(cropped)
    else:
        resized = cv2.resize(cropped, (out_w, out_h), interpolation=cv2.INTER_AREA)
    return resized, intrinsics.crop(x0, y0).scale(out_w / w, out_h / h)


def normalize(rgb: np.ndarray, mean: Sequence[float], std: Sequence[float]) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (1, 3, H, W) float32 network input, (rgb / 255 - mean) / std per channel."""
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"normalize needs an (H, W, 3) RGB image, got shape {rgb.shape}")
    mean_a = np.asarray(mean, dtype=np.float64).reshape(-1)
    std_a = np.asarray(std, dtype=np.float64).reshape(-1)
    if mean_a.size != 3 or std_a.size != 3 or not np.all(std_a > 0):
        raise ValueError(f"mean and std need 3 values each with std > 0, got mean={list(mean)}, std={list(std)}")
    scale = (1.0 / (255.0 * std_a)).astype(np.float32)
    offset = (-mean_a / std_a).astype(np.float32)
    out = np.empty((1, 3, *rgb.shape[:2]), dtype=np.float32)
    for c in range(3):  # three channel planes, each one vectorised pass
        np.multiply(rgb[:, :, c], scale[c], out=out[0, c], casting="unsafe")
        out[0, c] += offset[c]
    return out
