"""blur_imu_ros: a camera as an IMU (Chen & Clark, "Image as an IMU", ICCV 2025).

The ROS-free core: ``VisualImu`` (the per-frame pipeline), ``Intrinsics`` and the
motion-field solver ``solve_motion_field``. The rclpy layer lives in ``blur_imu_ros.ros``.
Exports load lazily, so ``blur_imu_ros.synth`` or ``.training`` do not pull in onnxruntime.
"""

from importlib import import_module
from typing import Any

_EXPORTS = {
    "Estimate": "pipeline",
    "Intrinsics": "intrinsics",
    "MotionFit": "solver",
    "PipelineConfig": "pipeline",
    "VisualImu": "pipeline",
    "solve_motion_field": "solver",
}
__all__ = sorted(_EXPORTS)
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    """The lazily imported export ``name`` (its own module's type)."""
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
