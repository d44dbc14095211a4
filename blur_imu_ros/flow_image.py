"""The network's flow as a picture, and a model wrapper that keeps its last outputs. ROS-free.

Used by the node's debug topic (publish_debug) and by ``blur-imu-flow``: the same colouring in both.
"""

from __future__ import annotations

import threading

import cv2
import numpy as np

from .model import ModelMetadata
from .pipeline import FlowDepthModel


class OutputTap:
    """A model wrapper that keeps the last (flow, depth) it returned (same interface as the model)."""

    def __init__(self, model: FlowDepthModel) -> None:
        self.inner = model
        self.metadata: ModelMetadata = model.metadata
        self._local = threading.local()

    def run(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        flow, depth = self.inner.run(image)
        self._local.last = (flow, depth)
        return flow, depth

    def last(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The outputs of this thread's last run: flow (2,h,w) px and depth (h,w) m, or None."""
        return getattr(self._local, "last", None)


def flow_to_rgb(flow: np.ndarray, max_magnitude: float | None = None) -> np.ndarray:
    """(2,h,w) flow (px) -> (h,w,3) uint8 RGB: hue = direction, brightness = magnitude.

    Brightness is full at ``max_magnitude`` (default: the largest finite magnitude); non-finite
    vectors are black. The flow's sign is the network's (arbitrary for blur), not the resolved one.
    """
    if flow.ndim != 3 or flow.shape[0] != 2:
        raise ValueError(f"flow must be (2, h, w), got {flow.shape}")
    u = np.ascontiguousarray(flow[0], dtype=np.float32)
    v = np.ascontiguousarray(flow[1], dtype=np.float32)
    finite = np.isfinite(u) & np.isfinite(v)
    u = np.where(finite, u, 0).astype(np.float32)
    v = np.where(finite, v, 0).astype(np.float32)
    magnitude, angle = cv2.cartToPolar(u, v, angleInDegrees=True)
    top = float(magnitude.max()) if max_magnitude is None else float(max_magnitude)
    hsv = np.empty((*u.shape, 3), np.uint8)
    hsv[..., 0] = (angle / 2).astype(np.uint8)  # OpenCV's 8-bit hue is 0..179
    hsv[..., 1] = 255
    hsv[..., 2] = np.clip(magnitude / top * 255 if top > 0 else 0, 0, 255).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


__all__ = ["OutputTap", "flow_to_rgb"]
