"""A texture-poor scene: flat, untextured polygons seen by a turning camera.

Few corners and many edges, the case where corner tracking leaves too few tracks and registration falls
back to the dense flow (registration.TrackerConfig.dense_points); used by its tests and timed by
``blur-imu-bench``'s stage costs.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..intrinsics import Intrinsics

FOCAL = 250.0  # px, both axes
_MARGIN = 100  # px of the scene beyond every border of the image


def flat_room_intrinsics(height: int = 224, width: int = 320) -> Intrinsics:
    """The images' pinhole intrinsics (px): focal FOCAL, principal point at the image centre."""
    return Intrinsics(FOCAL, FOCAL, (width - 1) / 2, (height - 1) / 2)


def flat_room_images(
    omega: np.ndarray, frames: int, dt: float, height: int = 224, width: int = 320, seed: int = 8, noise: float = 2.0
) -> list[np.ndarray]:
    """RGB uint8 images (height, width, 3) of four flat polygons on a plane at infinity, seen by a camera turning
    at ``omega`` (rad/s, optical frame) for ``frames`` frames ``dt`` s apart (flat_room_intrinsics), with
    ``noise`` grey levels of Gaussian noise. Seed 8 draws polygons whose vertices give LK fewer than 12 tracks
    at 224x320."""
    rng = np.random.default_rng(seed)
    size = (height + 2 * _MARGIN, width + 2 * _MARGIN)
    scene = np.full((*size, 3), 60, np.uint8)
    for _ in range(4):
        centre, radius, start = rng.uniform([0, 0], size[::-1]), rng.uniform(60, 140), rng.uniform(0, 6.3)
        angles = start + 2 * np.pi * np.arange(4) / 4
        corners = np.stack([centre[0] + radius * np.cos(angles), centre[1] + radius * np.sin(angles)], axis=1)
        cv2.fillPoly(scene, [corners.astype(np.int32)], tuple(int(c) for c in rng.integers(80, 230, 3)))
    blurred = cv2.GaussianBlur(scene, (0, 0), 1.2)
    k_image = flat_room_intrinsics(height, width).matrix()
    k_scene = k_image + np.array([[0.0, 0.0, _MARGIN], [0.0, 0.0, _MARGIN], [0.0, 0.0, 0.0]])
    images = []
    for i in range(frames):
        turned, _ = cv2.Rodrigues(np.asarray(omega, np.float64) * dt * i)  # a static direction X is seen at R^T X
        image = cv2.warpPerspective(blurred, k_image @ turned.T @ np.linalg.inv(k_scene), (width, height))
        images.append(np.clip(image + rng.normal(0, noise, image.shape), 0, 255).astype(np.uint8))
    return images


__all__ = ["FOCAL", "flat_room_images", "flat_room_intrinsics"]
