"""Debug outputs: the network's flow as a colour image and its depth map (publish_debug). ROS-free.

The flow colouring and the model tap live in :mod:`blur_imu_ros.flow_image` (shared with blur-imu-flow).

:class:`OutputTap` wraps the model so the node can show what the network returned for the frame the
worker just inferred, without a second inference.
"""

from __future__ import annotations

import numpy as np

from .flow_image import OutputTap, flow_to_rgb


def depth_image_fields(depth: np.ndarray) -> dict[str, object]:
    """sensor_msgs/Image fields of a (h,w) depth map in metres, encoding 32FC1 (REP 118), little-endian."""
    d = np.ascontiguousarray(depth, dtype="<f4")
    h, w = d.shape
    return {"height": h, "width": w, "encoding": "32FC1", "is_bigendian": 0, "step": 4 * w, "data": d.tobytes()}


__all__ = ["OutputTap", "depth_image_fields", "flow_to_rgb"]
