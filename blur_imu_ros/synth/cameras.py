"""Real cameras for rendered sequences: a distorted lens and a rolling shutter.

- Lens (:class:`LensCanvas`): the exposure is rendered in linear light on a pinhole canvas with the camera's
  focal lengths, large enough to hold every ray the lens sees, and remapped through the lens model onto the
  raw image. Averaging sub-frames and a fixed geometric remap commute, so this equals blurring distorted
  sub-frames (up to the bilinear interpolation). The ground-truth fields (depth, flow) stay those of the
  pinhole image with the camera matrix K: the image the node's undistortion produces.
- Rolling shutter (:func:`render_rolling_exposure`): row r is exposed over
  [t0 + readout * r / H, t0 + readout * r / H + tau]. Sharp sub-frames are ray cast at evenly spaced instants
  over the whole readout and exposure, the radiance is taken piecewise linear in time between them, and each
  row integrates it exactly over its own window. The ground truth is the middle row's (row H / 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.undistort import Distortion, undistort_points

from .raycast import RayGrid, cast, lookup, object_pixels, surface, texture
from .render import Exposure, subframe_count
from .scene import Scene
from .textures import TextureAtlas
from .trajectory import Trajectory


@dataclass(frozen=True)
class LensCanvas:
    """The pinhole canvas a distorted camera is rendered on, and the remap from it to the raw image."""

    intrinsics: Intrinsics  # canvas camera matrix (px): K with the principal point moved by the padding
    width: int
    height: int
    x0: int  # column of the canvas where the raw image's K-pinhole image starts
    y0: int
    map_x: np.ndarray  # (H,W) float32 canvas column sampled by each raw pixel
    map_y: np.ndarray

    @classmethod
    def create(cls, intrinsics: Intrinsics, distortion: Distortion, width: int, height: int) -> LensCanvas:
        """The canvas for a width x height raw image of camera matrix `intrinsics` with `distortion`."""
        v, u = np.mgrid[0:height, 0:width].astype(np.float64)
        norm = undistort_points(np.stack([u.ravel(), v.ravel()], 1), intrinsics, distortion)
        px = intrinsics.fx * norm[:, 0] + intrinsics.cx
        py = intrinsics.fy * norm[:, 1] + intrinsics.cy
        if not (np.all(np.isfinite(px)) and np.all(np.isfinite(py))):
            raise ValueError(f"{distortion.describe()} maps some pixels to no ray; use smaller coefficients")
        left, top = max(0, int(np.ceil(-px.min())) + 2), max(0, int(np.ceil(-py.min())) + 2)
        right = max(0, int(np.ceil(px.max() - (width - 1))) + 2)
        bottom = max(0, int(np.ceil(py.max() - (height - 1))) + 2)
        if max(left + right - width, top + bottom - height) > 4 * max(width, height):
            raise ValueError(
                f"{distortion.describe()} sees too wide a field for a pinhole canvas; use smaller coefficients"
            )
        canvas = Intrinsics(intrinsics.fx, intrinsics.fy, intrinsics.cx + left, intrinsics.cy + top)
        return cls(
            canvas,
            width + left + right,
            height + top + bottom,
            left,
            top,
            (px + left).reshape(height, width).astype(np.float32),
            (py + top).reshape(height, width).astype(np.float32),
        )

    def raw(self, image: np.ndarray) -> np.ndarray:
        """The raw (distorted) image of a canvas image (linear light, bilinear)."""
        return cv2.remap(image, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def pinhole(self, image: np.ndarray, height: int, width: int) -> np.ndarray:
        """The K-pinhole image (height x width) inside a canvas image."""
        return image[self.y0 : self.y0 + height, self.x0 : self.x0 + width]

    def exposure(self, exp: Exposure, height: int, width: int) -> Exposure:
        """A canvas Exposure as the raw camera records it: the raw image's light, the pinhole image's geometry."""
        crop = lambda a: np.ascontiguousarray(self.pinhole(a, height, width))  # noqa: E731
        return Exposure(
            self.raw(exp.linear),
            crop(exp.first),
            crop(exp.last),
            crop(exp.depth_first),
            crop(exp.depth_last),
            exp.rotations,
            exp.positions,
        )


def hat_window_weights(times: np.ndarray, starts: np.ndarray, length: float) -> np.ndarray:
    """(N, R) weights of N evenly spaced sub-frames for R windows [start, start + length] (s).

    The radiance is taken piecewise linear between sub-frames (hat functions of the sub-frame spacing);
    weight[k, r] is the integral of hat k over window r divided by `length`, so each column sums to 1 when
    the windows lie inside [times[0], times[-1]].
    """
    step = float(times[1] - times[0])

    def antiderivative(x: np.ndarray) -> np.ndarray:  # of max(0, 1 - |x|), from -inf
        x = np.clip(x, -1.0, 1.0)
        return np.where(x <= 0, 0.5 * (x + 1) ** 2, 1.0 - 0.5 * (1 - x) ** 2)

    a = (starts[None, :] - times[:, None]) / step
    b = (starts[None, :] + length - times[:, None]) / step
    return step * (antiderivative(b) - antiderivative(a)) / length


def render_rolling_exposure(
    scene: Scene,
    traj: Trajectory,
    t0: float,
    tau: float,
    readout: float,
    intr: Intrinsics,
    height: int,
    width: int,
    atlas: TextureAtlas,
    max_step: float = 0.5,
    max_subframes: int = 96,
) -> Exposure:
    """Render a rolling-shutter frame whose first row is exposed over [t0, t0 + tau] (s).

    Row r's window starts readout * r / height later. Sub-frames are spaced as a global-shutter exposure
    of the middle row would be (max_step px apart, at most max_subframes over tau). The Exposure's sharp
    frames, depths and poses are the middle row's shutter open and close.
    """
    if tau <= 0 or readout <= 0:
        raise ValueError(f"a rolling-shutter frame needs exposure {tau} s > 0 and readout {readout} s > 0")
    mid = t0 + 0.5 * readout
    n = subframe_count(scene, traj, mid, tau, intr, height, width, max_step, max_subframes)
    count = int(np.ceil((readout + tau) / (tau / (n - 1)))) + 1
    times = t0 + np.linspace(0.0, readout + tau, count)
    rot, pos = traj.poses(times)
    rays = RayGrid.create(intr, height, width)
    subsets = object_pixels(scene, rot, pos, intr, height, width)
    weights = hat_window_weights(times, t0 + readout * np.arange(height) / height, tau).astype(np.float32)
    total = np.zeros((height, width, 3), np.float32)

    def radiance(r_wc: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        hits = cast(scene, r_wc, p, rays, subsets)
        surf = surface(scene, hits, r_wc, p, rays)
        light = texture(surf.tu, surf.tv, surf.light, lookup(scene, surf.kf, surf.level, atlas), atlas, (height, width))
        return light.reshape(height, width, 3), hits.depth.reshape(height, width)

    for k in range(count):
        rows = np.flatnonzero(weights[k] > 0)
        if rows.size:
            light, _ = radiance(rot[k], pos[k])
            total[rows] += weights[k, rows, None, None] * light[rows]
    mid_rot, mid_pos = traj.poses(mid + tau * np.linspace(0.0, 1.0, n))  # inside the span the culling covers
    first, depth_first = radiance(mid_rot[0], mid_pos[0])
    last, depth_last = radiance(mid_rot[-1], mid_pos[-1])
    return Exposure(total, first, last, depth_first, depth_last, mid_rot, mid_pos)


__all__ = ["LensCanvas", "hat_window_weights", "render_rolling_exposure"]
