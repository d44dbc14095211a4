"""Camera image formation after the optics: exposure gain, sensor noise, clipping, response, JPEG.

Input is the exposure-averaged linear-light image (paper Eq. 2, before g); output the 8-bit
frame a camera would deliver.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .textures import linear_to_srgb


def _rgb(values: np.ndarray) -> tuple[float, float, float]:
    """An (3,) array as an (R, G, B) tuple of floats."""
    return float(values[0]), float(values[1]), float(values[2])


@dataclass(frozen=True)
class SensorConfig:
    """Ranges that random sensors are drawn from."""

    brightness: tuple[float, float] = (0.04, 0.45)  # mean linear value after auto exposure (log-uniform)
    full_well: tuple[float, float] = (400.0, 40000.0)  # electrons at linear 1.0 (log-uniform): low = dim light
    read_noise: tuple[float, float] = (0.0003, 0.01)  # std in linear units (log-uniform)
    white_balance: float = 0.12  # max relative per-channel gain error
    optical_blur: tuple[float, float] = (0.0, 0.8)  # Gaussian PSF sigma, px
    vignetting: tuple[float, float] = (0.0, 0.4)  # relative fall-off at the corners
    jpeg_probability: float = 0.3
    jpeg_quality: tuple[int, int] = (40, 95)
    gray_probability: float = 0.05


@dataclass(frozen=True)
class Sensor:
    """One concrete camera: fixed over a sequence, random per training sample."""

    brightness: float
    full_well: float
    read_noise: float
    wb_gain: tuple[float, float, float]
    optical_blur: float
    vignetting: float
    response: str  # "srgb" | "gamma" | "filmic"
    gamma: float
    jpeg_quality: int  # 0: no JPEG
    gray: bool

    @classmethod
    def random(cls, rng: np.random.Generator, cfg: SensorConfig) -> Sensor:
        def log_uniform(lo: float, hi: float) -> float:
            return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

        response = str(rng.choice(["srgb", "gamma", "filmic"], p=[0.5, 0.3, 0.2]))
        use_jpeg = rng.random() < cfg.jpeg_probability
        jpeg = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1)) if use_jpeg else 0
        return cls(
            brightness=log_uniform(*cfg.brightness),
            full_well=log_uniform(*cfg.full_well),
            read_noise=log_uniform(*cfg.read_noise),
            wb_gain=_rgb(1 + rng.uniform(-cfg.white_balance, cfg.white_balance, 3)),
            optical_blur=float(rng.uniform(*cfg.optical_blur)) if rng.random() < 0.6 else 0.0,
            vignetting=float(rng.uniform(*cfg.vignetting)),
            response=response,
            gamma=float(rng.uniform(1.8, 2.6)),
            jpeg_quality=jpeg,
            gray=bool(rng.random() < cfg.gray_probability),
        )

    def exposure_gain(self, linear: np.ndarray) -> float:
        """Auto-exposure gain that brings the mean of `linear` to self.brightness."""
        return self.brightness / max(float(linear.mean()), 1e-6)

    def respond(self, x: np.ndarray) -> np.ndarray:
        """Camera response g: linear [0,1] -> encoded [0,1]."""
        if self.response == "srgb":
            return linear_to_srgb(x)
        if self.response == "gamma":
            return np.power(np.clip(x, 0, 1), 1.0 / self.gamma).astype(np.float32)
        mapped = x * 1.6 / (x * 1.6 + 0.6) * (1.6 + 0.6) / 1.6  # Reinhard-style shoulder, 1 -> 1
        return np.power(np.clip(mapped, 0, 1), 1.0 / self.gamma).astype(np.float32)

    def capture(self, linear: np.ndarray, gain: float, rng: np.random.Generator | None) -> np.ndarray:
        """8-bit RGB (H,W,3) frame from a linear radiance image (H,W,3); rng None: no noise."""
        x = linear.astype(np.float32) * np.float32(gain) * np.asarray(self.wb_gain, np.float32)
        if self.optical_blur > 0.05:
            x = cv2.GaussianBlur(x, (0, 0), self.optical_blur)
        if self.vignetting > 0:
            h, w = x.shape[:2]
            v, u = np.mgrid[0:h, 0:w].astype(np.float32)
            r2 = ((u - w / 2) ** 2 + (v - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
            x = x * (1 - self.vignetting * r2)[..., None]
        if self.gray:
            x = (x @ np.array([0.2126, 0.7152, 0.0722], np.float32))[..., None]
        if rng is not None:
            x = np.clip(x, 0, None)
            std = np.sqrt(x / self.full_well + self.read_noise**2)
            x = x + std * rng.standard_normal(x.shape, dtype=np.float32)
        if self.gray:
            x = np.repeat(x, 3, axis=2)
        img = np.round(self.respond(np.clip(x, 0, 1)) * 255).astype(np.uint8)
        if self.jpeg_quality:
            _, buf = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR)
            if decoded is None:
                raise RuntimeError("OpenCV could not decode the JPEG it encoded")
            img = decoded[..., ::-1].copy()
        return img
