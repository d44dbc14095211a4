"""Output messages from estimates, one implementation for rclpy (node) and rosbags (replay).

Both message families accept every field as a keyword, so the builders below fill all
fields explicitly and take the classes from a :class:`MessageTypes` bundle.
Conventions (REP 145 / REP 103): Imu has no orientation (orientation_covariance[0] = -1)
and no specific force (linear_acceleration_covariance[0] = -1); twist covariances are in
ROS order (linear x y z, angular x y z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .pipeline import Estimate

UNKNOWN_3X3 = np.array([-1.0] + [0.0] * 8)


@dataclass(frozen=True)
class MessageTypes:
    """Message classes of one ROS binding."""

    Time: Any
    Header: Any
    Vector3: Any
    Quaternion: Any
    Twist: Any
    TwistStamped: Any
    TwistWithCovariance: Any
    TwistWithCovarianceStamped: Any
    Imu: Any


def rclpy_types() -> MessageTypes:
    """The rclpy message classes (needs a ROS 2 environment)."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import (
        Quaternion,
        Twist,
        TwistStamped,
        TwistWithCovariance,
        TwistWithCovarianceStamped,
        Vector3,
    )
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Header

    return MessageTypes(
        Time, Header, Vector3, Quaternion, Twist, TwistStamped, TwistWithCovariance, TwistWithCovarianceStamped, Imu
    )


def rosbags_types(typestore: Any) -> MessageTypes:
    """The message classes of a rosbags typestore (e.g. get_typestore(Stores.ROS2_JAZZY))."""
    t = typestore.types
    return MessageTypes(
        t["builtin_interfaces/msg/Time"],
        t["std_msgs/msg/Header"],
        t["geometry_msgs/msg/Vector3"],
        t["geometry_msgs/msg/Quaternion"],
        t["geometry_msgs/msg/Twist"],
        t["geometry_msgs/msg/TwistStamped"],
        t["geometry_msgs/msg/TwistWithCovariance"],
        t["geometry_msgs/msg/TwistWithCovarianceStamped"],
        t["sensor_msgs/msg/Imu"],
    )


def stamp_parts(stamp: float) -> tuple[int, int]:
    """Seconds and nanoseconds of a stamp in s (rounded to the nanosecond)."""
    total = round(stamp * 1e9)
    return total // 1_000_000_000, total % 1_000_000_000


def rotation_from_parameter(values: list[float] | tuple[float, ...]) -> np.ndarray:
    """3x3 rotation from ``output_frame_rotation``: [] (identity), quaternion x y z w, or a row-major matrix."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return np.eye(3)
    if v.size == 4:
        n = np.linalg.norm(v)
        if not math.isfinite(n) or n < 1e-9:
            raise ValueError(f"output_frame_rotation quaternion {list(v)} has no length; give x y z w of a rotation")
        x, y, z, w = v / n
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
    if v.size == 9:
        r = v.reshape(3, 3)
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError("output_frame_rotation matrix is not a rotation (R R^T != I or det < 0)")
        return r
    raise ValueError(
        f"output_frame_rotation needs 0, 4 (quaternion x y z w) or 9 (row-major matrix) values, got {v.size}"
    )


@dataclass(frozen=True)
class OutputVectors:
    """An estimate's velocities and covariance in the output frame."""

    linear: np.ndarray  # (3,) m/s
    angular: np.ndarray  # (3,) rad/s
    covariance: np.ndarray  # (6,6) ROS order


def output_vectors(estimate: Estimate, rotation: np.ndarray) -> OutputVectors:
    """Rotate velocities and covariance (both blocks) from the optical frame by ``rotation``."""
    big = np.zeros((6, 6))
    big[:3, :3] = big[3:, 3:] = rotation
    cov = big @ estimate.covariance @ big.T
    return OutputVectors(rotation @ estimate.linear_velocity, rotation @ estimate.angular_velocity, 0.5 * (cov + cov.T))


@dataclass(frozen=True)
class OutputMessages:
    imu: Any
    twist: Any
    twist_with_covariance: Any


def build_messages(types: MessageTypes, estimate: Estimate, frame_id: str, rotation: np.ndarray) -> OutputMessages:
    """The node's three output messages for one estimate, stamped at mid-exposure."""
    vec = output_vectors(estimate, rotation)
    sec, nsec = stamp_parts(estimate.stamp)

    def header() -> Any:
        return types.Header(stamp=types.Time(sec=sec, nanosec=nsec), frame_id=frame_id)

    def vector3(v: np.ndarray) -> Any:
        return types.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def twist() -> Any:
        return types.Twist(linear=vector3(vec.linear), angular=vector3(vec.angular))

    imu = types.Imu(
        header=header(),
        orientation=types.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=UNKNOWN_3X3.copy(),
        angular_velocity=vector3(vec.angular),
        angular_velocity_covariance=np.ascontiguousarray(vec.covariance[3:, 3:]).reshape(9),
        linear_acceleration=vector3(np.zeros(3)),
        linear_acceleration_covariance=UNKNOWN_3X3.copy(),
    )
    stamped = types.TwistStamped(header=header(), twist=twist())
    with_cov = types.TwistWithCovarianceStamped(
        header=header(),
        twist=types.TwistWithCovariance(twist=twist(), covariance=np.ascontiguousarray(vec.covariance).reshape(36)),
    )
    return OutputMessages(imu, stamped, with_cov)
