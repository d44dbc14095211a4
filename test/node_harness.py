"""Helpers of the node tests: a model with known output, ROS message builders, an in-process node harness.

``KnownMotionModel`` returns the exact (rigid) flow of a known camera motion over a constant depth for
test images of IMAGE_SIZE with INTRINSICS, so estimates must equal +-(v, w) (the sign depends on the
direction check, which random textures cannot decide).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.model import ModelMetadata
from blur_imu_ros.preprocess import crop_resize

DOMAIN = int(os.environ["ROS_DOMAIN_ID"])  # the test domain (conftest.py)
IMAGE_SIZE = (96, 128)  # height, width of the test images
INTRINSICS = Intrinsics(100.0, 100.0, 63.5, 47.5)  # of IMAGE_SIZE
INPUT_SIZE = (48, 64)  # network input
STRIDE = 4
TAU = 0.01  # s, exposure the model's flow spans
OMEGA = np.array([0.3, -0.5, 0.2])  # rad/s
VELOCITY = np.array([0.1, 0.05, -0.2])  # m/s
DEPTH = 2.0  # m


def rigid_flow(depth: np.ndarray, k: Intrinsics, translation: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Exact flow (2,h,w) px of static points at ``depth`` (m) when the camera moves by (t, th) (docs/design.md)."""
    import cv2

    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x, y = (u - k.cx) / k.fx, (v - k.cy) / k.fy
    points = np.stack([x * depth, y * depth, depth.astype(np.float64)]).reshape(3, -1)
    rot, _ = cv2.Rodrigues(np.asarray(rotation, np.float64))
    p1 = rot.T @ (points - np.asarray(translation, np.float64)[:, None])
    u1 = k.fx * p1[0] / p1[2] + k.cx
    v1 = k.fy * p1[1] / p1[2] + k.cy
    return np.stack([u1.reshape(h, w) - u, v1.reshape(h, w) - v])


def grid_intrinsics() -> Intrinsics:
    """Intrinsics of the network's output grid for IMAGE_SIZE images with INTRINSICS."""
    dummy = np.zeros((*IMAGE_SIZE, 3), np.uint8)
    _, at_input = crop_resize(dummy, INTRINSICS, *INPUT_SIZE)
    return at_input.scale(1.0 / STRIDE, 1.0 / STRIDE)


class KnownMotionModel:
    """A FlowDepthModel whose flow is the exact flow of (VELOCITY, OMEGA) over TAU at constant DEPTH.

    ``delay`` (s) slows each run; ``nan_next`` makes the next run return NaN, ``few_next`` a depth map finite
    at only three grid points; ``gate`` (an Event), when
    set, makes each run wait for it (cleared after each run); ``calls`` counts runs.
    """

    def __init__(self, delay: float = 0.0) -> None:
        h, w = INPUT_SIZE[0] // STRIDE, INPUT_SIZE[1] // STRIDE
        self.metadata = ModelMetadata(
            input_height=INPUT_SIZE[0],
            input_width=INPUT_SIZE[1],
            mean=(0.5, 0.5, 0.5),
            std=(0.25, 0.25, 0.25),
            output_stride=STRIDE,
        )
        self.depth = np.full((h, w), DEPTH, np.float32)
        grid_flow = rigid_flow(self.depth, grid_intrinsics(), VELOCITY * TAU, OMEGA * TAU)
        self.flow = (STRIDE * grid_flow).astype(np.float32)
        self.delay = delay
        self.nan_next = False
        self.few_next = False
        self.gate: threading.Event | None = None
        self.entered = threading.Event()
        self.calls = 0

    def run(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        assert image.shape == (1, 3, *INPUT_SIZE) and image.dtype == np.float32
        self.calls += 1
        self.entered.set()
        if self.gate is not None:
            self.gate.wait(10.0)
            self.gate.clear()
        if self.delay:
            time.sleep(self.delay)
        if self.nan_next:
            self.nan_next = False
            return np.full_like(self.flow, np.nan), np.full_like(self.depth, np.inf)
        depth = self.depth.copy()
        if self.few_next:
            self.few_next = False
            depth[:] = np.nan
            depth[5, 4:7] = DEPTH
        return self.flow.copy(), depth


def texture(seed: int, size: tuple[int, int] = IMAGE_SIZE) -> np.ndarray:
    """A smooth random RGB texture (uint8)."""
    import cv2

    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (size[0] // 8, size[1] // 8, 3), dtype=np.uint8)
    return cv2.resize(small, (size[1], size[0]), interpolation=cv2.INTER_CUBIC)


def ros_env(domain: int, log_dir: str) -> dict[str, str]:
    """Environment for a node subprocess on this machine only, in a test domain."""
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_LOG_DIR=log_dir,
        RCUTILS_LOGGING_BUFFERED_STREAM="0",
        PYTHONUNBUFFERED="1",
    )
    return env


def stamp_msg(seconds: float):
    from builtin_interfaces.msg import Time

    total = round(seconds * 1e9)
    return Time(sec=total // 1_000_000_000, nanosec=total % 1_000_000_000)


def stamp_of(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def image_msg(rgb: np.ndarray, stamp: float, frame_id: str = "camera_optical_frame", encoding: str = "rgb8"):
    from sensor_msgs.msg import Image

    from blur_imu_ros.decoding import encode_image

    msg = Image(**encode_image(rgb, encoding))
    msg.header.stamp = stamp_msg(stamp)
    msg.header.frame_id = frame_id
    return msg


def camera_info_msg(
    intrinsics: Intrinsics = INTRINSICS,
    size: tuple[int, int] = IMAGE_SIZE,
    k: list[float] | None = None,
    frame_id: str = "camera_optical_frame",
    distortion_model: str = "plumb_bob",
    d: list[float] | None = None,
):
    from sensor_msgs.msg import CameraInfo

    i = intrinsics
    msg = CameraInfo(height=size[0], width=size[1], distortion_model=distortion_model)
    msg.k = k if k is not None else [i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0]
    msg.d = [0.0] * 5 if d is None else d
    msg.header.frame_id = frame_id
    return msg


def wait_until(predicate: Callable[[], bool], timeout: float = 10.0, period: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return predicate()


@dataclass
class Outputs:
    """Messages received from the node."""

    imu: list = field(default_factory=list)
    twist: list = field(default_factory=list)
    twist_cov: list = field(default_factory=list)
    diagnostics: list = field(default_factory=list)
    flow: list = field(default_factory=list)
    depth: list = field(default_factory=list)

    def clear(self) -> None:
        for value in self.__dict__.values():
            value.clear()


class Probe:
    """A node that publishes inputs to the node under test and collects its outputs (reliable QoS)."""

    def __init__(self, context, name: str = "node_tester", namespace: str | None = None) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu

        self.node = rclpy.create_node(name, context=context, namespace=namespace)
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.out = Outputs()
        sub = self.node.create_subscription
        sub(Imu, "imu/data_raw", self.out.imu.append, qos)
        sub(TwistStamped, "twist", self.out.twist.append, qos)
        sub(TwistWithCovarianceStamped, "twist_with_covariance", self.out.twist_cov.append, qos)
        sub(DiagnosticArray, "/diagnostics", self.out.diagnostics.append, qos)
        sub(Image, "debug/flow", self.out.flow.append, qos)
        sub(Image, "debug/depth", self.out.depth.append, qos)
        self.image = self.node.create_publisher(Image, "image", qos)
        self.compressed = self.node.create_publisher(CompressedImage, "image/compressed", qos)
        self.camera_info = self.node.create_publisher(CameraInfo, "camera_info", qos)

    def wait_matched(self, publisher, timeout: float = 10.0) -> None:
        assert wait_until(lambda: publisher.get_subscription_count() > 0, timeout), "node did not subscribe"

    def last_status(self):
        return self.out.diagnostics[-1].status[0] if self.out.diagnostics else None


def status_values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def spin_context(domain: int):
    """Generator for a module fixture: an rclpy context on ``domain`` spun by an executor thread.

    The tests destroy their nodes from their own thread while the executor spins; a node destroyed while the
    executor was collecting its entities raises rclpy's InvalidHandle in that one spin, which is skipped, so
    that it does not end the spinning for every later test of the module.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.impl.implementation_singleton import rclpy_implementation

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    executor = SingleThreadedExecutor(context=context)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set() and context.ok():
            try:
                executor.spin_once(timeout_sec=0.05)
            except rclpy_implementation.InvalidHandle:
                continue

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    yield context, executor
    stop.set()
    thread.join(5)
    executor.shutdown()
    rclpy.shutdown(context=context)
