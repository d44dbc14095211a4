"""Lens distortion from sensor_msgs/CameraInfo: parse the model, remap a distorted image to a pinhole one.

The motion-field equations assume a pinhole camera, so a distorted image is first remapped to the pinhole
image of the same camera (:class:`Undistorter`, an OpenCV remap built once per camera and cached). The new
camera matrix keeps K's principal point and focal lengths when every pixel of the pinhole image has a source
in the distorted image (barrel distortion, fisheye lenses: the usual case); otherwise (pincushion) the focal
lengths grow just enough that none is left without one, so no black border reaches the network. The
intrinsics returned are those of the pinhole image. ROS-free.

Models (the ones ROS drivers and camera_calibration publish):
- ``plumb_bob``: D = (k1, k2, p1, p2, k3), OpenCV's radial-tangential model
- ``rational_polynomial``: D = (k1, k2, p1, p2, k3, k4, k5, k6)
- ``equidistant``: D = (k1, k2, k3, k4), OpenCV's fisheye model (r_d = theta (1 + k1 theta^2 + ...))
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from .intrinsics import Intrinsics

COEFFICIENTS = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}
"""Supported distortion models and their number of coefficients."""
SUPPORTED_MODELS = tuple(COEFFICIENTS)


@dataclass(frozen=True)
class Distortion:
    """A lens distortion model and its coefficients (dimensionless, OpenCV's order)."""

    model: str
    coefficients: tuple[float, ...]

    @property
    def is_identity(self) -> bool:
        """True when every coefficient is zero: the image is already a pinhole image."""
        return not any(self.coefficients)

    def describe(self) -> str:
        """One line for logs and diagnostics, e.g. ``plumb_bob (-0.15, 0.02, 0, 0, 0)``."""
        if self.is_identity:
            return f"{self.model} (all coefficients 0: no remap)"
        return f"{self.model} ({', '.join(f'{c:.6g}' for c in self.coefficients)})"


def parse_distortion(model: str, d: Iterable[float]) -> Distortion | None:
    """The Distortion of a camera_info's ``distortion_model`` and ``d``; None when there is none (D empty or 0).

    A plumb_bob D of 4 values (k3 omitted) is accepted, and any model's D may carry trailing zeros.
    ValueError (saying what to do) for an unknown model or a D of the wrong length.
    """
    coeffs = tuple(float(v) for v in d)
    if not any(coeffs) and model in ("", *SUPPORTED_MODELS):
        return None
    if model not in COEFFICIENTS:
        raise ValueError(
            f"camera_info distortion_model {model!r} is not supported (supported: {', '.join(SUPPORTED_MODELS)}); "
            "rectify the images (image_proc's image_rect) and set input_rectified: true, or recalibrate with a "
            "supported model"
        )
    n = COEFFICIENTS[model]
    if model == "plumb_bob" and len(coeffs) == 4:
        coeffs = (*coeffs, 0.0)
    if len(coeffs) < n or any(coeffs[n:]):
        raise ValueError(
            f"camera_info distortion_model {model} needs {n} coefficients in D, got {len(coeffs)}: "
            f"{list(coeffs)}; check the calibration file"
        )
    if not all(math.isfinite(c) for c in coeffs):
        raise ValueError(f"camera_info D {list(coeffs)} is not finite; check the calibration file")
    return Distortion(model, coeffs[:n])


def distort_points(points: np.ndarray, intrinsics: Intrinsics, distortion: Distortion) -> np.ndarray:
    """Project normalised pinhole coordinates (N,2) (x/z, y/z) through the lens: pixels (N,2) of the raw image."""
    pts = np.ascontiguousarray(points, np.float64).reshape(-1, 1, 2)
    d = np.array(distortion.coefficients)
    if distortion.model == "equidistant":
        out = cv2.fisheye.distortPoints(pts, intrinsics.matrix(), d)
    else:
        obj = np.concatenate([pts, np.ones((len(pts), 1, 1))], axis=2)
        out, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), intrinsics.matrix(), d)
    return out.reshape(-1, 2)


def undistort_points(pixels: np.ndarray, intrinsics: Intrinsics, distortion: Distortion) -> np.ndarray:
    """Raw image pixels (N,2) -> normalised pinhole coordinates (N,2) (inverse of :func:`distort_points`)."""
    pts = np.ascontiguousarray(pixels, np.float64).reshape(-1, 1, 2)
    d = np.array(distortion.coefficients)
    if distortion.model == "equidistant":
        out = cv2.fisheye.undistortPoints(pts, intrinsics.matrix(), d)
    else:
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        out = cv2.undistortPoints(pts, intrinsics.matrix(), d, R=None, P=None, criteria=criteria)
    return out.reshape(-1, 2)


def _border(width: int, height: int, step: int = 8) -> np.ndarray:
    """Pixel centres (N,2) along the image border, every `step` px and the four corners."""
    xs = np.unique(np.r_[np.arange(0, width, step), width - 1]).astype(np.float64)
    ys = np.unique(np.r_[np.arange(0, height, step), height - 1]).astype(np.float64)
    top, bottom = (np.stack([xs, np.full_like(xs, y)], 1) for y in (0.0, height - 1.0))
    left, right = (np.stack([np.full_like(ys, x), ys], 1) for x in (0.0, width - 1.0))
    return np.concatenate([top, bottom, left, right])


def pinhole_intrinsics(intrinsics: Intrinsics, distortion: Distortion, width: int, height: int) -> Intrinsics:
    """The camera matrix of the undistorted image: K itself when every pixel of that image has a source in the
    raw width x height image, else K with both focal lengths scaled up by the smallest factor that achieves it."""
    border = _border(width, height)

    def inside(scale: float) -> bool:
        k = Intrinsics(intrinsics.fx * scale, intrinsics.fy * scale, intrinsics.cx, intrinsics.cy)
        norm = np.stack([(border[:, 0] - k.cx) / k.fx, (border[:, 1] - k.cy) / k.fy], 1)
        src = distort_points(norm, intrinsics, distortion)
        return bool(
            np.all(np.isfinite(src))
            and np.all(src >= -0.5)
            and np.all(src[:, 0] <= width - 0.5)
            and np.all(src[:, 1] <= height - 0.5)
        )

    if inside(1.0):
        return intrinsics
    lo, hi = 1.0, 2.0
    while not inside(hi):
        lo, hi = hi, hi * 2
        if hi > 64:
            raise ValueError(
                f"the undistorted image of {distortion.describe()} has no valid region even at 64x "
                "the focal length; check the calibration"
            )
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if inside(mid) else (mid, hi)
    return Intrinsics(intrinsics.fx * hi, intrinsics.fy * hi, intrinsics.cx, intrinsics.cy)


@dataclass(frozen=True)
class UndistortMap:
    """A remap from a raw (distorted) image to its pinhole image (cv2.remap maps, fixed-point)."""

    map1: np.ndarray
    map2: np.ndarray
    raw: Intrinsics  # camera matrix of the raw image (px)
    distortion: Distortion
    raw_size: tuple[int, int]  # (width, height) of the raw image
    intrinsics: Intrinsics  # of the pinhole image (px)
    size: tuple[int, int]  # (width, height) of the pinhole image

    @classmethod
    def build(
        cls,
        intrinsics: Intrinsics,
        distortion: Distortion,
        width: int,
        height: int,
        size: tuple[int, int] | None = None,
    ) -> UndistortMap:
        """The map of a width x height raw image to its pinhole image of `size` (width, height; default the
        raw size: a smaller one resamples as it undistorts, for an image that is downscaled next anyway)."""
        out_w, out_h = size or (width, height)
        new = pinhole_intrinsics(intrinsics, distortion, width, height).scale(out_w / width, out_h / height)
        k, d, k_new = intrinsics.matrix(), np.array(distortion.coefficients), new.matrix()
        if distortion.model == "equidistant":
            map1, map2 = cv2.fisheye.initUndistortRectifyMap(k, d, np.eye(3), k_new, (out_w, out_h), cv2.CV_16SC2)
        else:
            map1, map2 = cv2.initUndistortRectifyMap(k, d, None, k_new, (out_w, out_h), cv2.CV_16SC2)
        return cls(map1, map2, intrinsics, distortion, (width, height), new, (out_w, out_h))

    def apply(self, image: np.ndarray) -> np.ndarray:
        """The pinhole image (of ``size``, same dtype) of a raw image, bilinear."""
        return cv2.remap(image, self.map1, self.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def source_rows(self, rows: np.ndarray, column: float) -> np.ndarray:
        """Raw-image rows (px) that pinhole-image rows `rows` (px) sample at pinhole column `column` (px)."""
        k = self.intrinsics
        v = np.asarray(rows, np.float64)
        norm = np.stack([np.full_like(v, (column - k.cx) / k.fx), (v - k.cy) / k.fy], 1)
        return distort_points(norm, self.raw, self.distortion)[:, 1]


def output_scale(raw_shape: tuple[int, int], input_shape: tuple[int, int], oversample: float = 2.0) -> float:
    """Scale (<= 1) of the pinhole image for a network input of input_shape (H, W): the remap keeps
    `oversample` times the input's resolution, so the area resize after it still averages and the remap's
    cost follows the network's resolution rather than the camera's."""
    return min(1.0, oversample * max(input_shape[0] / raw_shape[0], input_shape[1] / raw_shape[1]))


class Undistorter:
    """Remaps raw images of one camera at a time to pinhole images; the map is rebuilt only when the camera
    (intrinsics, distortion, image size or output scale) changes. Not thread-safe: one per image stream."""

    def __init__(self) -> None:
        self._map: UndistortMap | None = None

    def map_for(
        self, intrinsics: Intrinsics, distortion: Distortion, width: int, height: int, scale: float = 1.0
    ) -> UndistortMap:
        """The cached map of this camera (built on the first call and after a change)."""
        size = (max(8, round(width * scale)), max(8, round(height * scale)))
        m = self._map
        if m is None or (m.raw, m.distortion, m.raw_size, m.size) != (intrinsics, distortion, (width, height), size):
            self._map = m = UndistortMap.build(intrinsics, distortion, width, height, size)
        return m

    def __call__(
        self, image: np.ndarray, intrinsics: Intrinsics, distortion: Distortion | None, scale: float = 1.0
    ) -> tuple[np.ndarray, Intrinsics, UndistortMap | None]:
        """(pinhole image, its intrinsics, the map used or None): the input itself without distortion.

        scale (<= 1): the pinhole image's size relative to the raw image's (see :func:`output_scale`).
        """
        if distortion is None or distortion.is_identity:
            return image, intrinsics, None
        m = self.map_for(intrinsics, distortion, image.shape[1], image.shape[0], scale)
        return m.apply(image), m.intrinsics, m


__all__ = [
    "COEFFICIENTS",
    "SUPPORTED_MODELS",
    "Distortion",
    "UndistortMap",
    "Undistorter",
    "distort_points",
    "output_scale",
    "parse_distortion",
    "pinhole_intrinsics",
    "undistort_points",
]
