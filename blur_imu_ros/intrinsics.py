"""Pinhole camera intrinsics and their exact transformation under crop and resize."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels.

    Pixel convention of ROS / OpenCV: integer pixel coordinates are pixel centres,
    so an ideal centred principal point of a W-pixel-wide image is cx = (W - 1) / 2.
    """

    fx: float
    fy: float
    cx: float
    cy: float

    def validate(self, remedy: str = "calibrate the camera or set fx, fy, cx, cy") -> None:
        """Raise ValueError, ending in ``remedy``, when the intrinsics cannot be used."""
        values = {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}
        bad = [k for k, v in values.items() if not math.isfinite(v)]
        if bad:
            raise ValueError(f"intrinsics {', '.join(bad)} not finite ({values}); {remedy}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal length fx={self.fx}, fy={self.fy} must be > 0 (an uncalibrated camera?); {remedy}")

    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K (px)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def crop(self, x0: float, y0: float) -> Intrinsics:
        """Intrinsics of the sub-image whose top-left pixel is (x0, y0) of this image."""
        return Intrinsics(self.fx, self.fy, self.cx - x0, self.cy - y0)

    def scale(self, sx: float, sy: float) -> Intrinsics:
        """Intrinsics after resizing by sx horizontally, sy vertically (pixel-area aligned).

        A pixel centre u maps to (u + 0.5) * sx - 0.5, as in cv2.resize.
        """
        return Intrinsics(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)

    @classmethod
    def from_k(cls, k: list[float] | tuple[float, ...]) -> Intrinsics:
        """From a row-major 3x3 camera matrix (sensor_msgs/CameraInfo.k)."""
        if len(k) != 9:
            raise ValueError(f"camera matrix K needs 9 values, got {len(k)}")
        if k[0] == 0:
            raise ValueError("camera_info K[0] == 0: the camera is uncalibrated; set fx, fy, cx, cy")
        return cls(float(k[0]), float(k[4]), float(k[2]), float(k[5]))
