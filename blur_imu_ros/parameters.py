"""The node's parameters (docs/design.md "Node"): one table with defaults, descriptions, ranges and mutability.

The table is the single source: the node declares from it, ``config/params.yaml`` lists exactly these
defaults (a test checks), and run-time changes are validated by rebuilding :class:`NodeSettings` from it.
Estimator settings default to :class:`~blur_imu_ros.pipeline.PipelineConfig`'s own defaults. This module
imports no rclpy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .intrinsics import Intrinsics
from .messages import rotation_from_parameter
from .pipeline import DISAMBIGUATION_MODES, ESTIMATORS, EXPOSURE_STAMPS, ROBUST_LOSSES, PipelineConfig

NODE_NAME = "blur_imu_node"
IMAGE_TRANSPORTS = ("raw", "compressed")
QOS_RELIABILITIES = ("best_effort", "reliable")
EXECUTORS = ("events", "single_threaded")
_CONFIG_DEFAULTS = PipelineConfig()


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter. ``limits`` is an inclusive (min, max) for numbers; ``choices`` for strings."""

    name: str
    default: Any
    description: str
    read_only: bool = False
    limits: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None


def _cfg(name: str) -> Any:
    return getattr(_CONFIG_DEFAULTS, name)


PARAMETERS: tuple[ParamSpec, ...] = (
    # model (read-only: loaded once at start-up)
    ParamSpec(
        "model_path",
        "",
        "ONNX flow+depth model meeting docs/design.md's contract; empty: the shipped model",
        read_only=True,
    ),
    ParamSpec(
        "providers",
        ["CPUExecutionProvider"],
        "onnxruntime execution providers in order of preference (CPU is always the last fallback)",
        read_only=True,
    ),
    ParamSpec(
        "num_threads",
        1,
        "onnxruntime intra-op threads per inference thread (0: onnxruntime's default)",
        read_only=True,
        limits=(0, 256),
    ),
    ParamSpec(
        "inference_workers",
        2,
        "threads that run the network and the solve on the newest frames at the same time (one per core)",
        read_only=True,
        limits=(1, 64),
    ),
    ParamSpec(
        "opencv_threads",
        1,
        "threads of OpenCV's own pool for the image work (undistortion, resizing, tracking; 0: OpenCV's default, "
        "one per core): the inference threads already keep the cores busy",
        read_only=True,
        limits=(0, 256),
    ),
    ParamSpec(
        "executor",
        "events",
        "rclpy executor that runs the callbacks: events (rclpy.experimental.EventsExecutor, far less Python per "
        "message; single_threaded where this rclpy lacks it) or single_threaded (SingleThreadedExecutor)",
        read_only=True,
        choices=EXECUTORS,
    ),
    # inputs (read-only: they choose subscriptions)
    ParamSpec(
        "image_transport",
        "raw",
        "subscribe to 'image' (raw) or 'image/compressed' (jpeg/png)",
        read_only=True,
        choices=IMAGE_TRANSPORTS,
    ),
    ParamSpec(
        "qos_reliability",
        "best_effort",
        "reliability of the image and camera_info subscriptions (sensor-data QoS otherwise)",
        read_only=True,
        choices=QOS_RELIABILITIES,
    ),
    ParamSpec(
        "max_image_pixels", 4096 * 4096, "images with more pixels (width*height) are rejected", limits=(64, 1 << 30)
    ),
    # camera
    ParamSpec("exposure_time", _cfg("exposure_time"), "shutter open time tau (s)", limits=(1e-6, 1.0)),
    ParamSpec(
        "exposure_stamp",
        _cfg("exposure_stamp"),
        "what an image's header.stamp marks: the shutter opening (start), middle or end of the exposure",
        choices=EXPOSURE_STAMPS,
    ),
    ParamSpec(
        "fx", 0.0, "fallback focal length x (px) when no calibrated camera_info arrives; 0: unset", limits=(0.0, 1e7)
    ),
    ParamSpec("fy", 0.0, "fallback focal length y (px); 0: unset", limits=(0.0, 1e7)),
    ParamSpec("cx", -1.0, "fallback principal point x (px); -1: image centre (width-1)/2", limits=(-1.0, 1e7)),
    ParamSpec("cy", -1.0, "fallback principal point y (px); -1: image centre (height-1)/2", limits=(-1.0, 1e7)),
    ParamSpec(
        "input_rectified",
        False,
        "the images are already rectified (image_proc's image_rect): no undistortion, intrinsics from "
        "camera_info P; false: undo camera_info's distortion (plumb_bob, rational_polynomial, equidistant)",
    ),
    ParamSpec(
        "readout_time",
        _cfg("readout_time"),
        "rolling-shutter readout (s): row r starts readout_time*r/height after row 0 (line time x rows); "
        "0: global shutter",
        limits=(0.0, 0.999),
    ),
    # estimator (PipelineConfig)
    ParamSpec(
        "estimator",
        _cfg("estimator"),
        "fused: the frame's blur and its registrations to the neighbouring frames in one solve; blur: the "
        "frame's blur alone (the paper's method); frames: the registrations alone",
        choices=ESTIMATORS,
    ),
    ParamSpec(
        "disambiguation",
        _cfg("disambiguation"),
        "direction-of-time check: previous and next frame, previous only, or none",
        choices=DISAMBIGUATION_MODES,
    ),
    ParamSpec(
        "max_frame_gap",
        _cfg("max_frame_gap"),
        "a longer interval between image stamps (s) starts a new stream",
        limits=(1e-3, 3600.0),
    ),
    ParamSpec(
        "border_crop",
        _cfg("border_crop"),
        "fraction of the flow grid dropped at each border before the solve",
        limits=(0.0, 0.499),
    ),
    ParamSpec("sample_stride", _cfg("sample_stride"), "use every k-th flow grid point in the solve", limits=(1, 64)),
    ParamSpec("robust_loss", _cfg("robust_loss"), "IRLS loss of the motion-field solve", choices=ROBUST_LOSSES),
    ParamSpec(
        "robust_scale", _cfg("robust_scale"), "scale of the robust loss (px of the flow grid)", limits=(1e-6, 1e3)
    ),
    ParamSpec(
        "linear_velocity_prior",
        _cfg("linear_velocity_prior"),
        "stddev of a zero-mean prior on the linear velocity in the solve (m/s); 0: no prior",
        limits=(0.0, 1e3),
    ),
    ParamSpec(
        "angular_velocity_prior",
        _cfg("angular_velocity_prior"),
        "stddev of a zero-mean prior on the angular velocity in the solve (rad/s); 0: no prior",
        limits=(0.0, 1e3),
    ),
    ParamSpec(
        "ambiguity_threshold",
        _cfg("ambiguity_threshold"),
        "|photometric margin| below which the direction of motion counts as ambiguous",
        limits=(0.0, 0.999),
    ),
    ParamSpec(
        "covariance_scale", _cfg("covariance_scale"), "factor on the least-squares covariance", limits=(1e-6, 1e6)
    ),
    ParamSpec(
        "min_angular_stddev",
        _cfg("min_angular_stddev"),
        "floor of the reported angular stddev (rad/s)",
        limits=(1e-9, 1e3),
    ),
    ParamSpec(
        "min_linear_stddev", _cfg("min_linear_stddev"), "floor of the reported linear stddev (m/s)", limits=(1e-9, 1e3)
    ),
    # outputs
    ParamSpec("frame_id", "", "frame_id of the outputs; empty: the image's (its optical frame)"),
    ParamSpec(
        "output_frame_rotation",
        [0.0, 0.0, 0.0, 1.0],
        "rotation from the camera optical frame into the output frame: quaternion x y z w or a row-major "
        "3x3 matrix (9 values); rotates velocities and covariances",
    ),
    ParamSpec("publish_debug", False, "also publish debug/flow (colour-coded, rgb8) and debug/depth (32FC1, m)"),
    ParamSpec(
        "image_timeout", 2.0, "diagnostics report ERROR after this long without an image (s)", limits=(0.01, 3600.0)
    ),
    ParamSpec("diagnostic_period", 1.0, "period of the /diagnostics status (s)", read_only=True, limits=(0.05, 60.0)),
)
"""Every parameter of the node, in params.yaml order."""

SPECS: dict[str, ParamSpec] = {spec.name: spec for spec in PARAMETERS}
CONFIG_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(PipelineConfig) if f.name in SPECS)
READ_ONLY: frozenset[str] = frozenset(s.name for s in PARAMETERS if s.read_only)


@dataclass(frozen=True)
class FallbackIntrinsics:
    """fx fy cx cy parameters (px); used when no calibrated camera_info arrives."""

    fx: float
    fy: float
    cx: float  # < 0: image centre
    cy: float

    @property
    def is_set(self) -> bool:
        return self.fx > 0 and self.fy > 0

    def at(self, width: int, height: int) -> Intrinsics:
        """The intrinsics for a width x height image (the centre where cx / cy are negative)."""
        return Intrinsics(
            self.fx,
            self.fy,
            self.cx if self.cx >= 0 else (width - 1) / 2.0,
            self.cy if self.cy >= 0 else (height - 1) / 2.0,
        )


@dataclass(frozen=True)
class NodeSettings:
    """Validated parameter values (the estimator's in ``config``); replaced whole on a run-time change."""

    config: PipelineConfig
    model_path: str
    providers: tuple[str, ...]
    num_threads: int
    inference_workers: int
    opencv_threads: int
    executor: str
    image_transport: str
    qos_reliability: str
    max_image_pixels: int
    fallback: FallbackIntrinsics
    input_rectified: bool
    frame_id: str
    rotation: np.ndarray  # (3,3) optical frame -> output frame
    publish_debug: bool
    image_timeout: float  # s
    diagnostic_period: float  # s


def defaults() -> dict[str, Any]:
    """Parameter name -> default value (copies of lists)."""
    return {s.name: list(s.default) if isinstance(s.default, list) else s.default for s in PARAMETERS}


def _check_spec(spec: ParamSpec, value: Any) -> None:
    if spec.choices is not None and value not in spec.choices:
        raise ValueError(f"{spec.name}={value!r} must be one of {', '.join(spec.choices)}")
    if spec.limits is not None:
        lo, hi = spec.limits
        if not (isinstance(value, int | float) and math.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"{spec.name}={value!r} must be in [{lo}, {hi}] ({spec.description})")


def settings_from(values: Mapping[str, Any]) -> NodeSettings:
    """Validate a complete set of parameter values; ValueError names the parameter and its allowed range."""
    missing = [s.name for s in PARAMETERS if s.name not in values]
    if missing:
        raise ValueError(f"parameters {missing} have no value")
    for spec in PARAMETERS:
        _check_spec(spec, values[spec.name])
    config = PipelineConfig(**{name: values[name] for name in CONFIG_FIELDS})
    try:
        config.validate()
    except ValueError as exc:  # drop the config dump: the message names the parameter
        raise ValueError(str(exc).split(" (config:")[0]) from None
    providers = tuple(str(p) for p in values["providers"])
    if not providers:
        raise ValueError("providers is empty; list at least CPUExecutionProvider")
    rotation = list(values["output_frame_rotation"])
    if not rotation or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in rotation):
        raise ValueError(
            f"output_frame_rotation={rotation!r}: give [0.0, 0.0, 0.0, 1.0] for no rotation, else a "
            "quaternion x y z w or the 9 values of a row-major rotation matrix"
        )
    return NodeSettings(
        config=config,
        model_path=str(values["model_path"]),
        providers=providers,
        num_threads=int(values["num_threads"]),
        inference_workers=int(values["inference_workers"]),
        opencv_threads=int(values["opencv_threads"]),
        executor=values["executor"],
        image_transport=values["image_transport"],
        qos_reliability=values["qos_reliability"],
        max_image_pixels=int(values["max_image_pixels"]),
        fallback=FallbackIntrinsics(*(float(values[k]) for k in ("fx", "fy", "cx", "cy"))),
        input_rectified=bool(values["input_rectified"]),
        frame_id=str(values["frame_id"]),
        rotation=rotation_from_parameter(rotation),
        publish_debug=bool(values["publish_debug"]),
        image_timeout=float(values["image_timeout"]),
        diagnostic_period=float(values["diagnostic_period"]),
    )


__all__ = [
    "CONFIG_FIELDS",
    "IMAGE_TRANSPORTS",
    "NODE_NAME",
    "PARAMETERS",
    "QOS_RELIABILITIES",
    "READ_ONLY",
    "SPECS",
    "FallbackIntrinsics",
    "NodeSettings",
    "ParamSpec",
    "defaults",
    "settings_from",
]
