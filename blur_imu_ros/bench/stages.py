"""Per-frame cost of each stage of the pipeline, and how it scales with input resolution and sample_stride.

One frame goes through what the node does with it: decode the sensor_msgs/Image (rgb8), undistort (the
camera_info lens remapped to a pinhole image, :class:`~blur_imu_ros.undistort.Undistorter`, the step
:meth:`VisualImu.prepare` starts with; 0 without a lens), preprocess
(:meth:`VisualImu.prepare`: crop, resize, normalise, gray copy), inference (the ONNX model), solve (the
motion-field least squares and the fitted flow for the direction check), registration (corners tracked
from the previous frame, for the fused and frames estimators), resolve (the rest of
:meth:`VisualImu.push_frame`: ring buffer and the photometric direction check or the fused solve) and message building
(Imu, TwistStamped, TwistWithCovarianceStamped). Frames are rendered once and resized to each input size
(intrinsics scaled to match), so the content is the same at every size, and played back and forth
(:func:`back_and_forth`), so that each registration is between neighbouring frames. Apart from them, the registration of
a texture-poor pair (:mod:`~blur_imu_ros.synth.flat_room`) with and without the dense-flow fallback that such
frames take (registration.TrackerConfig.dense_points).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import SimpleNamespace

import cv2
import numpy as np

from ..decoding import decode_image, encode_image
from ..intrinsics import Intrinsics
from ..messages import build_messages, rclpy_types, rosbags_types
from ..pipeline import FlowDepthModel, PipelineConfig, VisualImu
from ..registration import TrackerConfig, register
from ..synth.flat_room import flat_room_images
from ..undistort import Distortion, Undistorter, output_scale
from .tables import markdown_table, number, percentile_ms

STAGES = ("decode", "undistort", "preprocess", "inference", "solve", "registration", "resolve", "messages", "total")
WARMUP = 5  # frames not counted (onnxruntime's first runs, caches)
BENCH_LENS = Distortion("plumb_bob", (-0.15, 0.02, 0.0, 0.0, 0.0))
"""The lens of the stage runs: a moderate wide-angle barrel distortion, as camera_info would carry it."""


@dataclass
class StageTimes:
    """Seconds per frame of each stage (lists of equal length)."""

    size: tuple[int, int]  # input (height, width)
    seconds: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STAGES})

    def p(self, stage: str, q: float) -> float:
        return percentile_ms(self.seconds[stage], q)

    @property
    def frames(self) -> int:
        return len(self.seconds["total"])

    @property
    def fps(self) -> float:
        total = self.seconds["total"]
        return len(total) / sum(total) if total else float("nan")

    def to_dict(self) -> dict:
        return {
            "size": list(self.size),
            "frames": self.frames,
            "fps": self.fps,
            **{s: {"p50_ms": self.p(s, 50), "p99_ms": self.p(s, 99)} for s in STAGES},
        }


def message_types():
    """rclpy's message classes (what the node publishes) when rclpy is installed, else rosbags'."""
    try:
        return rclpy_types()
    except ImportError:
        from ..bagio import jazzy_typestore

        return rosbags_types(jazzy_typestore())


def image_message(rgb: np.ndarray):
    """A sensor_msgs/Image (rgb8) of the frame: rclpy's class when available, else a plain namespace."""
    fields = encode_image(rgb, "rgb8")
    try:
        from sensor_msgs.msg import Image
    except ImportError:
        return SimpleNamespace(**fields)
    return Image(**fields)


def resized_depths(depths: Sequence[np.ndarray], height: int, width: int) -> list[np.ndarray]:
    """Depth maps (m) resized to height x width, each pixel the nearest one's depth (no blend across edges)."""
    return [cv2.resize(d, (width, height), interpolation=cv2.INTER_NEAREST) for d in depths]


def resized(frames: Sequence[np.ndarray], intrinsics: Intrinsics, height: int, width: int):
    """The frames resized to height x width and their intrinsics there."""
    h, w = frames[0].shape[:2]
    out = [
        cv2.resize(f, (width, height), interpolation=cv2.INTER_AREA if width < w else cv2.INTER_LINEAR) for f in frames
    ]
    return out, intrinsics.scale(width / w, height / h)


def back_and_forth(k: int, n: int) -> int:
    """Index of the k-th frame when n frames are played forwards, backwards, forwards... (0 1 2 1 0 1 ...):
    every frame follows one that is next to it in the recording, so registration times a continuous stream
    (played round in a circle, the last frame would be registered to the first, a jump across the room)."""
    if n < 2:
        return 0
    k %= 2 * (n - 1)
    return k if k < n else 2 * (n - 1) - k


def stage_costs(
    model: FlowDepthModel,
    frames: Sequence[np.ndarray],
    intrinsics: Intrinsics,
    count: int,
    config: PipelineConfig | None = None,
    fps: float = 30.0,
    distortion: Distortion | None = None,
    depths: Sequence[np.ndarray] | None = None,
) -> StageTimes:
    """Time each stage on ``count`` frames (``frames``, all of one size, played back and forth) after a warm-up.

    distortion: the frames' lens, undone as prepare() would (timed on its own as "undistort"). depths: a
    measured depth (m) per frame, registered to it as an RGB-D camera's aligned depth is (give no distortion
    with it: the node takes rectified colour and depth); registration counts every registration the frame's
    push makes (with a measured depth also the one to the frame before the previous neighbour).
    """
    cfg = dataclasses.replace(config or PipelineConfig())
    vimu = VisualImu(config=cfg, model=model)
    undistort = Undistorter()
    types = message_types()
    messages = [image_message(f) for f in frames]
    rotation = np.eye(3)
    times = StageTimes(frames[0].shape[:2])
    for k in range(count + WARMUP):
        index = back_and_forth(k, len(messages))
        msg = messages[index]
        registered = vimu.stats.registration_seconds
        t0 = time.perf_counter()
        rgb = decode_image(msg)
        t1 = time.perf_counter()
        scale = output_scale(rgb.shape[:2], vimu.input_shape)
        pinhole, pinhole_intrinsics, _ = undistort(rgb, intrinsics, distortion, scale)
        t1u = time.perf_counter()
        frame = vimu.prepare(pinhole, k / fps, pinhole_intrinsics, depth=None if depths is None else depths[index])
        t2 = time.perf_counter()
        motion = vimu.estimate_motion(frame)
        t3 = time.perf_counter()
        estimates = vimu.push_frame(frame)
        t4 = time.perf_counter()
        for est in estimates:
            build_messages(types, est, "camera_optical_frame", rotation)
        t5 = time.perf_counter()
        if k < WARMUP:
            continue
        solve = (t3 - t2) - motion.inference_s
        register = vimu.stats.registration_seconds - registered
        for stage, seconds in zip(
            STAGES,
            (t1 - t0, t1u - t1, t2 - t1u, motion.inference_s, solve, register, t4 - t3 - register, t5 - t4, t5 - t0),
            strict=True,
        ):
            times.seconds[stage].append(seconds)
    return times


def dense_fallback_costs(count: int) -> dict[str, dict[str, float]]:
    """register() on a texture-poor 224x320 pair (the network input's size, as the pipeline registers), timed
    ``count`` times after WARMUP, alternately with corners only (dense_points 0) and with the dense-flow
    fallback (the default): p50 / p99 ms and the correspondences each returns."""
    images = flat_room_images(np.array([0.3, -0.6, 0.4]), 2, 1 / 30)  # rad/s, 30 Hz
    gray = [cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in images]
    configs = {"corners only": TrackerConfig(dense_points=0), "with the dense-flow fallback": TrackerConfig()}
    seconds: dict[str, list[float]] = {name: [] for name in configs}
    found: dict[str, tuple[int, bool]] = {}
    for k in range(count + WARMUP):
        for name, cfg in configs.items():
            t0 = time.perf_counter()
            reg = register(gray[0], gray[1], cfg)
            if k >= WARMUP:
                seconds[name].append(time.perf_counter() - t0)
            found.setdefault(name, (reg.tracks, reg.ok))  # the same pair: the same result every time
    costs = {}
    for name, t in seconds.items():
        tracks, registered = found[name]
        costs[name] = {"p50_ms": percentile_ms(t, 50), "p99_ms": percentile_ms(t, 99), "correspondences": tracks,
                       "registered": registered}  # fmt: skip
    return costs


def dense_fallback_table(costs: dict[str, dict[str, float]]) -> str:
    rows = [[name, number(c["p50_ms"], 2), number(c["p99_ms"], 2), str(c["correspondences"]),
             "yes" if c["registered"] else "no (too few)"] for name, c in costs.items()]  # fmt: skip
    return markdown_table(["registration", "p50 (ms)", "p99 (ms)", "correspondences", "registered"], rows)


def stage_table(times: StageTimes) -> str:
    rows = [[s, number(times.p(s, 50), 2), number(times.p(s, 99), 2)] for s in STAGES]
    return markdown_table(["stage", "p50 (ms)", "p99 (ms)"], rows)


def resolution_table(results: list[StageTimes]) -> str:
    headers = ["input", *(f"{s} p50 (ms)" for s in STAGES), "total p99 (ms)", "frames/s"]
    rows = [
        [
            f"{t.size[1]}x{t.size[0]}",
            *(number(t.p(s, 50), 2) for s in STAGES),
            number(t.p("total", 99), 2),
            number(t.fps),
        ]
        for t in results
    ]
    return markdown_table(headers, rows)


def stride_table(results: list[tuple[int, StageTimes]]) -> str:
    rows = [
        [str(k), number(t.p("solve", 50), 2), number(t.p("solve", 99), 2), number(t.p("total", 50), 2), number(t.fps)]
        for k, t in results
    ]
    return markdown_table(["sample_stride", "solve p50 (ms)", "solve p99 (ms)", "total p50 (ms)", "frames/s"], rows)
