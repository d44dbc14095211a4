"""The rclpy node ``blur_imu_node``: camera images in, REP 145 IMU / twist estimates out (docs/design.md "Node").

Threads: the executor thread runs the subscriptions (the intake, :mod:`blur_imu_ros.intake`: decode,
checks and :meth:`VisualImu.prepare`, all cheap), the parameter callbacks (the on-set callback validates a
change, the post-set callback applies it) and the diagnostics timer; ``inference_workers`` threads
(:mod:`blur_imu_ros.worker`) run the network on the newest frames, and one of them at a time moves the
inferred frames into the ring buffer and publishes the estimates. Start it with ``ros2 run blur_imu_ros
node`` or ``blur-imu-node`` (``--ros-args --params-file config/params.yaml``).
"""

from __future__ import annotations

import difflib
import logging
import re
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, ParameterException
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.logging import LoggingSeverity
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu
from std_msgs.msg import Header

from ..debug_images import OutputTap, depth_image_fields, flow_to_rgb
from ..decoding import encode_image
from ..diagnostics import LOG_THROTTLE_S, NodeMonitor, Throttle
from ..inputs import InputError, failure_reason
from ..intake import Intake
from ..messages import build_messages, rclpy_types, stamp_parts
from ..model import ModelError, ModelRunner, default_model_path
from ..parameters import NODE_NAME, PARAMETERS, READ_ONLY, SPECS, NodeSettings, ParamSpec, settings_from
from ..pipeline import Estimate, FlowDepthModel, VisualImu
from ..worker import InferenceWorker, Submission

SPIN_PERIOD_S = 0.1  # longest wait of the spin loop, so a stop signal is seen within this time
RCLError = rclpy_implementation.RCLError
UnknownROSArgsError = rclpy_implementation.UnknownROSArgsError
OUTPUT_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class StartupError(RuntimeError):
    """The node cannot start (bad parameter, unusable model); the message says what to fix."""


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(name=spec.name, description=spec.description, read_only=spec.read_only)
    if spec.choices:
        descriptor.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.limits is not None:
        lo, hi = spec.limits
        if isinstance(spec.default, int) and not isinstance(spec.default, bool):
            descriptor.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return descriptor


def _plain(value: Any) -> Any:
    """A parameter value as plain Python (arrays as lists; None, what ROS makes of an empty list, as [])."""
    if value is None:
        return []
    return value if isinstance(value, str | bool | int | float) else list(value)


class _LogBridge(logging.Handler):
    """Forwards the core's Python logging (logger 'blur_imu_ros') to the node's ROS logger, throttled."""

    def __init__(self, node: BlurImuNode) -> None:
        super().__init__(logging.INFO)
        self.node = node

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage().removeprefix("blur_imu_ros: ")
        if record.exc_info and record.exc_info[1] is not None:
            text += f" ({type(record.exc_info[1]).__name__}: {record.exc_info[1]})"
        severity = (
            "error" if record.levelno >= logging.ERROR else "warn" if record.levelno >= logging.WARNING else "info"
        )
        self.node.log_throttled(f"core:{record.msg}", text, severity)


class BlurImuNode(Node):
    """Visual IMU node. ``model`` replaces the ONNX model (tests); other keywords go to rclpy's Node."""

    def __init__(self, *, model: FlowDepthModel | None = None, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self._throttle = Throttle(LOG_THROTTLE_S)
        self._worker: InferenceWorker | None = None  # started last in __init__, stopped by destroy_node
        self._bridge: _LogBridge | None = None
        try:
            self._values = self._declare_parameters()
            try:
                self.settings: NodeSettings = settings_from(self._values)
            except ValueError as exc:
                raise StartupError(f"invalid parameter: {exc}") from None
            if model is None:
                model = self._load_model(self.settings)
            self.tap = OutputTap(model)
            try:
                self.vimu = VisualImu(config=self.settings.config, model=self.tap)
            except ValueError as exc:
                raise StartupError(f"invalid parameter: {exc}") from None
        except StartupError:
            self.destroy_node()
            raise
        s = self.settings
        self._warn_unknown_parameters()
        self.monitor = NodeMonitor()
        self._types = rclpy_types()

        self._imu_pub = self.create_publisher(Imu, "imu/data_raw", OUTPUT_QOS)
        self._twist_pub = self.create_publisher(TwistStamped, "twist", OUTPUT_QOS)
        self._twist_cov_pub = self.create_publisher(TwistWithCovarianceStamped, "twist_with_covariance", OUTPUT_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", OUTPUT_QOS)
        self._flow_pub: Publisher | None = None
        self._depth_pub: Publisher | None = None
        if s.publish_debug:
            self._create_debug_publishers()

        reliable = s.qos_reliability == "reliable"
        input_qos = QoSProfile(
            history=qos_profile_sensor_data.history,
            depth=qos_profile_sensor_data.depth,
            durability=qos_profile_sensor_data.durability,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        )
        info_sub = self.create_subscription(CameraInfo, "camera_info", self._on_camera_info, input_qos)
        self.intake = Intake(self.vimu, s, self.log_throttled, info_sub.topic_name)
        if s.image_transport == "compressed":
            self._image_sub = self.create_subscription(
                CompressedImage, "image/compressed", self._on_compressed, input_qos
            )
        else:
            self._image_sub = self.create_subscription(Image, "image", self._on_image, input_qos)
        # measured depth registered to the colour image (optional: nothing arrives unless it is remapped)
        self._depth_sub = self.create_subscription(Image, "depth", self._on_depth, input_qos)

        self._bridge = _LogBridge(self)
        core_log = logging.getLogger("blur_imu_ros")
        self._core_log_state = (core_log.level, core_log.propagate)  # restored by destroy_node
        core_log.addHandler(self._bridge)
        core_log.setLevel(logging.INFO)
        core_log.propagate = False
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        # process-wide: OpenCV's pool on top of the inference threads spends CPU handing out small images' work
        cv2.setNumThreads(s.opencv_threads if s.opencv_threads > 0 else -1)  # -1: OpenCV's default
        self.spun_by = "the caller's (not blur-imu-node's own loop)"  # the executor, for diagnostics
        self._worker = InferenceWorker(self.vimu, self, workers=s.inference_workers)
        self._worker.start()
        self.create_timer(s.diagnostic_period, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))
        meta = model.metadata
        self.get_logger().info(
            f"ready: {self._image_sub.topic_name} ({s.image_transport}, {s.qos_reliability}) -> imu/data_raw, twist, "
            f"twist_with_covariance; network input {meta.input_height}x{meta.input_width}, exposure_time "
            f"{s.config.exposure_time} s ({s.config.exposure_stamp}), estimator {s.config.estimator}, disambiguation "
            f"{s.config.disambiguation}"
        )

    # ------------------------------------------------------------ start-up
    def _declare_parameters(self) -> dict[str, Any]:
        values: dict[str, Any] = {}
        for spec in PARAMETERS:
            try:
                param = self.declare_parameter(spec.name, spec.default, _descriptor(spec))
            except InvalidParameterTypeException as exc:
                hint = " (write doubles with a decimal point, e.g. 500.0)" if isinstance(spec.default, float) else ""
                raise StartupError(f"parameter {spec.name}: {exc}{hint}") from None
            except ParameterException as exc:
                raise StartupError(f"parameter {spec.name}: {exc} ({spec.description})") from None
            values[spec.name] = _plain(param.value)
        return values

    def _warn_unknown_parameters(self) -> None:
        """Warn about values given for this node (params file, -p) that are none of its parameters."""
        known = set(SPECS) | set(self._parameters)  # the table, plus rclpy's own (use_sim_time, ...)
        for name in sorted(set(self._parameter_overrides) - known):
            if name.startswith("qos_overrides."):
                continue
            close = difflib.get_close_matches(name, SPECS, n=1)
            hint = f"; did you mean {close[0]}?" if close else "; see config/params.yaml for the parameters"
            self.get_logger().warning(f"{name} is not a parameter of {NODE_NAME}: its value is ignored{hint}")

    @property
    def worker(self) -> InferenceWorker:
        """The inference worker (running from the end of __init__ until destroy_node)."""
        if self._worker is None:
            raise RuntimeError("the node's inference worker has not been started")
        return self._worker

    def _load_model(self, s: NodeSettings) -> FlowDepthModel:
        path = s.model_path or str(default_model_path())
        try:
            runner = ModelRunner(path, s.providers, s.num_threads)
        except (ModelError, OSError) as exc:
            raise StartupError(f"{exc}") from None
        self.get_logger().info(f"model {path} on {', '.join(runner.providers_in_use)}")
        return runner

    def _create_debug_publishers(self) -> None:
        if self._flow_pub is None:
            self._flow_pub = self.create_publisher(Image, "debug/flow", OUTPUT_QOS)
            self._depth_pub = self.create_publisher(Image, "debug/depth", OUTPUT_QOS)

    # ------------------------------------------------------------- logging
    def log_throttled(self, key: str, text: str, severity: str = "warn") -> None:
        """Log ``text`` at most once per LOG_THROTTLE_S for ``key``, saying how many were held back."""
        message = self._throttle.message(key, text)
        if message is None:
            return
        logger = self.get_logger()
        # one call site per severity: rclpy refuses a severity change at the same call site
        if severity == "error":
            logger.error(message)
        elif severity == "warn":
            logger.warning(message)
        else:
            logger.info(message)

    def _reject(self, error: InputError) -> None:
        self.monitor.rejected_frame(error.reason, str(error))
        self.log_throttled(error.reason, f"skipped frame ({error.reason}): {error}")

    # -------------------------------------------------------------- inputs
    def _on_camera_info(self, msg: CameraInfo) -> None:
        self._take(self.intake.camera_info, msg)

    def _on_depth(self, msg: Image) -> None:
        self._take(self.intake.depth, msg)

    def _on_image(self, msg: Image) -> None:
        self.monitor.image_received()
        self._take(self.intake.image, msg)

    def _on_compressed(self, msg: CompressedImage) -> None:
        self.monitor.image_received()
        self._take(self.intake.compressed, msg)

    def _take(self, step: Any, *args: Any) -> None:
        """Run an intake step; submit the frame it hands on, count and log the one it rejects."""
        try:
            submission = step(*args)
        except InputError as exc:
            self._reject(exc)
            return
        if submission is not None:
            if submission.new_stream:
                self.monitor.stream_reset(submission.new_stream)
            self.worker.submit(submission)

    # ------------------------------------------- worker results (worker thread)
    def estimates(self, results: list[tuple[Estimate, Submission]]) -> None:
        rotation = self.settings.rotation
        for estimate, submission in results:
            msgs = build_messages(self._types, estimate, submission.frame_id, rotation)
            self._imu_pub.publish(msgs.imu)
            self._twist_pub.publish(msgs.twist)
            self._twist_cov_pub.publish(msgs.twist_with_covariance)
            latency = self.get_clock().now().nanoseconds * 1e-9 - estimate.image_stamp
            self.monitor.estimate(latency, estimate.ambiguous, estimate.residual_rms)

    def inferred(self, submission: Submission) -> None:
        self.monitor.inference(submission.inference_s)
        outputs = self.tap.last()
        if not self.settings.publish_debug or outputs is None or self._flow_pub is None or self._depth_pub is None:
            return
        flow, depth = outputs
        sec, nanosec = stamp_parts(submission.frame.stamp)
        header = Header(stamp=self._types.Time(sec=sec, nanosec=nanosec), frame_id=submission.frame_id)
        self._flow_pub.publish(Image(header=header, **encode_image(flow_to_rgb(flow), "rgb8")))
        self._depth_pub.publish(Image(header=header, **depth_image_fields(depth)))

    def failed(self, submission: Submission, error: Exception) -> None:
        self._reject(InputError(failure_reason(error), f"frame stamped {submission.frame.stamp:.6f} s: {error}"))

    def dropped(self, submission: Submission) -> None:
        self.monitor.dropped_frame()

    def stream_ended(self, reason: str) -> None:
        self.log_throttled("stream_end", f"{reason}: published the last estimate of the stream", "info")

    # ---------------------------------------------------------- parameters
    @staticmethod
    def _changes(params: Sequence[Parameter]) -> dict[str, Any]:
        """The values of this node's parameters among ``params``, as plain Python."""
        return {p.name: _plain(p.value) for p in params if p.name in SPECS}

    def _on_set_parameters(self, params: Sequence[Parameter]) -> SetParametersResult:
        """Accept or refuse a change as a whole; validation only (:meth:`_on_parameters_set` applies it)."""
        changes = self._changes(params)
        if not changes:
            return SetParametersResult(successful=True)
        fixed = sorted(set(changes) & READ_ONLY)
        if fixed:
            return SetParametersResult(successful=False, reason=f"{', '.join(fixed)} can only be set at start-up")
        try:
            self.intake.check_settings({**self._values, **changes})
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _on_parameters_set(self, params: Sequence[Parameter]) -> None:
        """An accepted change takes effect: the intake's settings, the estimator's config, the debug publishers."""
        changes = self._changes(params)
        if not changes:
            return
        values = {**self._values, **changes}
        settings = self.intake.check_settings(values)  # accepted by _on_set_parameters: it cannot raise
        self._values = values
        self.settings = self.intake.settings = settings
        if settings.config != self.vimu.config:
            self.worker.apply_config(settings.config)
        if settings.publish_debug:
            self._create_debug_publishers()
        self.get_logger().info("parameters set: " + ", ".join(f"{k}={v}" for k, v in changes.items()))

    # --------------------------------------------------------- diagnostics
    def _publish_diagnostics(self) -> None:
        s = self.settings
        info = self.intake.intrinsics.latest
        source = (
            "camera_info"
            if info is not None and info.calibrated
            else "fx/fy/cx/cy parameters"
            if s.fallback.is_set
            else "none"
        )
        extra = [
            ("backlog (frames)", str(self.worker.backlog)),
            (
                "skipped frames left without an estimate",
                f"{self.worker.stats.skipped_unestimated} (more than one frame per inference thread waited behind "
                "them)",
            ),
            ("inference threads", f"{len(self.worker.threads)} x {s.num_threads} onnxruntime thread(s)"),
            ("opencv threads", str(cv2.getNumThreads())),
            ("executor", self.spun_by),
            ("exposure time (s)", f"{s.config.exposure_time}"),
            ("estimator", s.config.estimator),
            (
                "depth",
                f"{self._depth_sub.topic_name}: {self.intake.depths.received} received, "
                f"{self.intake.frames_with_depth} frames paired"
                if self.intake.depths.received
                else "network",
            ),
            ("disambiguation", s.config.disambiguation),
            ("estimates by mode", ", ".join(f"{m} {n}" for m, n in self.vimu.stats.modes.items())),
            ("registration failures", str(self.vimu.stats.registration_failures)),
            ("last registration failure", self.vimu.stats.last_registration_failure or "none"),
            ("dense-flow registrations", str(self.vimu.stats.dense_registrations)),
            ("estimates from disagreeing tracks", str(self.vimu.stats.disagreeing_tracks)),
            ("intrinsics", source),
            ("lens distortion", self.intake.intrinsics.describe_lens(s.input_rectified)),
            ("readout time (s)", f"{s.config.readout_time}"),
            ("input topic", self._image_sub.topic_name),
            *(
                (f"subscribers {pub.topic_name}", str(pub.get_subscription_count()))
                for pub in (self._imu_pub, self._twist_pub, self._twist_cov_pub)
            ),
        ]
        report = self.monitor.report(s.image_timeout, extra)
        now = self.get_clock().now().to_msg()
        status = DiagnosticStatus(
            level=bytes([report.level]),
            name=f"{self.get_fully_qualified_name().lstrip('/')}: visual IMU",
            message=report.message,
            hardware_id=s.frame_id or self._image_sub.topic_name,
            values=[KeyValue(key=k, value=v) for k, v in report.values],
        )
        self._diag_pub.publish(DiagnosticArray(header=Header(stamp=now), status=[status]))

    def destroy_node(self) -> None:
        if self._worker is not None:
            self._worker.stop()
        if self._bridge is not None:
            core_log = logging.getLogger("blur_imu_ros")
            core_log.removeHandler(self._bridge)
            if not any(isinstance(h, _LogBridge) for h in core_log.handlers):
                core_log.setLevel(self._core_log_state[0])
                core_log.propagate = self._core_log_state[1]
            self._bridge = None
        super().destroy_node()


def _rcl_error_text(exc: Exception) -> str:
    """An RCLError from rclpy.init as one line, without rcl's source locations."""
    text = re.sub(r",? at \S+:\d+", "", " ".join(str(exc).split()))
    named = re.search(r"'--params-file (.*?)'", text)
    if named is None:
        return text
    path = Path(named.group(1))
    if not path.is_file():
        return f"--params-file {path}: no such file; give the path of a ROS 2 parameter file, e.g. config/params.yaml"
    return (
        f"--params-file {path} is not a valid ROS 2 parameter file ({text.split('Error: ', 1)[-1].strip()}); "
        f"write it as {NODE_NAME}: ros__parameters: name: value, as config/params.yaml does"
    )


def create_executor(node: BlurImuNode) -> Executor:
    """The executor the node's ``executor`` parameter names, holding the node (recorded in node.spun_by).

    ``events``: rclpy's EventsExecutor, which dispatches each message from C++ where SingleThreadedExecutor
    rebuilds its wait set in Python for every callback; at 120 Hz of 640x480 images in that is most of the
    executor thread's time, and the GIL it holds is what the inference threads wait for. Where this rclpy
    has none (a Jazzy older than its 7.1 releases), SingleThreadedExecutor with a warning.
    """
    if node.settings.executor == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            node.get_logger().warning(
                "executor events: this rclpy has no rclpy.experimental.EventsExecutor; spinning with "
                "SingleThreadedExecutor instead (update rclpy, or set executor: single_threaded)"
            )
        else:
            executor = EventsExecutor(context=node.context)
            node.spun_by = "events (rclpy.experimental.EventsExecutor)"
            executor.add_node(node)
            return executor
    executor = SingleThreadedExecutor(context=node.context)
    node.spun_by = "single_threaded (SingleThreadedExecutor)"
    executor.add_node(node)
    return executor


def main(args: list[str] | None = None) -> int:
    """Entry point of ``blur-imu-node`` and ``lib/blur_imu_ros/node``; returns the exit status.

    SIGINT and SIGTERM end the spin loop; the inference threads stop (results after that are dropped) and
    the node leaves the executor before the ROS context shuts down.
    """
    log = rclpy.logging.get_logger(NODE_NAME)
    # rcl logs its own line about arguments it cannot parse; the line below says it, with the remedy
    rclpy.logging.set_logger_level("rcl", LoggingSeverity.FATAL)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as exc:  # a missing or unparsable --params-file
        log.fatal(f"cannot start: {_rcl_error_text(exc)}")
        return 1
    except UnknownROSArgsError as exc:
        log.fatal(
            f"cannot start: unknown ROS arguments {exc}; --ros-args takes -p name:=value, "
            "--params-file FILE, -r from:=to and --log-level LEVEL"
        )
        return 1
    finally:
        if rclpy.logging.get_logger_effective_level("rcl") == LoggingSeverity.FATAL:  # not set by --log-level
            rclpy.logging.set_logger_level("rcl", LoggingSeverity.UNSET)
    try:
        node = BlurImuNode()
    except StartupError as exc:
        log.fatal(f"cannot start: {exc}")
        rclpy.try_shutdown()
        return 1
    stop = threading.Event()
    handlers = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    executor = create_executor(node)
    try:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_PERIOD_S)
    finally:
        executor.remove_node(node)
        node.destroy_node()  # stops the inference threads first
        executor.shutdown()
        rclpy.try_shutdown()
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    return 0


if __name__ == "__main__":
    sys.exit(main())
