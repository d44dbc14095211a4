"""Exact ground-truth flow between two camera poses from depth (no small-motion approximation)."""

from __future__ import annotations

import cv2
import numpy as np

from blur_imu_ros.intrinsics import Intrinsics

OCCLUSION_TOLERANCE = 0.01  # relative depth excess that counts as occluded


def _pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    return u, v


def project_flow(
    depth: np.ndarray, intrinsics: Intrinsics, rotation: np.ndarray, translation: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flow (2,H,W) px of each pixel of a view with z-depth `depth` (H,W) m into a second view whose
    camera moved by (rotation matrix R, translation t) in the first view's optical frame, so that
    X1 = R^T (X0 - t). Returns (flow, depth of the point in the second view, in_front mask)."""
    h, w = depth.shape
    u, v = _pixel_grid(h, w)
    z = depth.astype(np.float64)
    pts = np.stack([(u - intrinsics.cx) / intrinsics.fx * z, (v - intrinsics.cy) / intrinsics.fy * z, z], axis=-1)
    moved = (pts - translation) @ rotation  # row-vector form of R^T (X - t)
    z1 = moved[..., 2]
    in_front = z1 > 1e-6
    safe = np.where(in_front, z1, 1.0)
    u1 = intrinsics.fx * moved[..., 0] / safe + intrinsics.cx
    v1 = intrinsics.fy * moved[..., 1] / safe + intrinsics.cy
    flow = np.stack([u1 - u, v1 - v]).astype(np.float32)
    return flow, z1.astype(np.float32), in_front


def flow_and_validity(
    depth_a: np.ndarray, depth_b: np.ndarray, intrinsics: Intrinsics, rotation: np.ndarray, translation: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Flow from view a to view b on a's grid and its validity: the point stays in front of the
    camera, inside b's image (with bilinear support), and is not occluded in b (its depth is not
    beyond b's depth at the nearest pixel by more than OCCLUSION_TOLERANCE)."""
    h, w = depth_a.shape
    flow, z_in_b, in_front = project_flow(depth_a, intrinsics, rotation, translation)
    u, v = _pixel_grid(h, w)
    ub = (u + flow[0]).astype(np.float32)
    vb = (v + flow[1]).astype(np.float32)
    eps = 1e-3  # px: round-off must not push border pixels out
    inside = in_front & (ub >= -eps) & (ub <= w - 1 + eps) & (vb >= -eps) & (vb <= h - 1 + eps)
    seen = cv2.remap(depth_b.astype(np.float32), ub, vb, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
    visible = z_in_b <= seen * (1 + OCCLUSION_TOLERANCE) + 1e-4
    return flow, inside & visible
