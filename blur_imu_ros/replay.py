"""``blur-imu-replay``: run the node's pipeline over a recorded bag, offline (docs/design.md, "Offline replay").

Reads the images (header.stamp, not the recording time), camera_info and optional ground truth of a
ROS 2 (sqlite3, mcap, bare .db3/.mcap) or ROS 1 bag; pushes every frame through the same
:class:`~blur_imu_ros.pipeline.VisualImu` as the node with the node's parameter file; writes the node's
output topics (built by :func:`~blur_imu_ros.messages.build_messages`, as the node does) to a new ROS 2 bag,
one CSV row per estimate, and a report folder (metrics.json, timeseries.png, error_cdf.png, summary.md).

The input is opened read-only. Ctrl-C stops after the current frame and still closes the output bag and
writes the CSV and metrics of the part processed (exit code 130); a bag damaged part-way gives one error
line naming the message where reading failed, after the same clean-up (exit code 1).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import logging
import math
import signal
import sys
import time
from collections.abc import Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import yaml

from .bagio import (
    CAMERA_INFO_TYPES,
    EXPOSURE_TIME_KEY,
    IMAGE_TYPES,
    IMU_TYPES,
    STORAGES,
    TWIST_TYPES,
    BagError,
    BagReadError,
    InputBag,
    OutputBag,
    check_output_path,
    jazzy_typestore,
    stamp_seconds,
)
from .decoding import ImageDecodeError, ImageTooLargeError, decode_compressed, decode_depth, decode_image
from .depth_pairing import DepthPairing
from .evaluation import Evaluation, EvaluationOptions, GroundTruthCollector, evaluate
from .inputs import InputError, IntrinsicsSource, StampGuard, check_pixel_count
from .messages import build_messages, output_vectors, rosbags_types, rotation_from_parameter
from .model import ModelError
from .parameters import NODE_NAME, SPECS, NodeSettings, defaults, settings_from
from .pipeline import ESTIMATORS, Estimate, FlowDepthModel, Frame, PipelineConfig, VisualImu
from .report import error_table, write_report

LOG = logging.getLogger("blur_imu_ros")
PROG = "blur-imu-replay"
OUTPUT_TOPICS = {
    "imu": ("/imu/data_raw", "sensor_msgs/msg/Imu"),
    "twist": ("/twist", "geometry_msgs/msg/TwistStamped"),
    "twist_with_covariance": ("/twist_with_covariance", "geometry_msgs/msg/TwistWithCovarianceStamped"),
}
DEFAULT_CAMERA_INFO_TOPIC = "/camera/camera_info"
CSV_COLUMNS = (
    "stamp",
    "image_stamp",
    "frame_index",
    "angular_x",
    "angular_y",
    "angular_z",
    "linear_x",
    "linear_y",
    "linear_z",
    "var_linear_x",
    "var_linear_y",
    "var_linear_z",
    "var_angular_x",
    "var_angular_y",
    "var_angular_z",
    "ambiguous",
    "direction_margin",
    "residual_rms",
    "mode",
)
"""CSV header: stamps in s (mid-exposure, and the image's), velocities in rad/s and m/s in the output frame,
covariance diagonal in (m/s)^2 and (rad/s)^2, direction margin (> 0 favours the reported sign), solver
residual in px, what the estimate was solved from (two_neighbours, one_neighbour, blur). Deterministic:
replaying a bag twice gives the same file (timings are in metrics.json)."""
EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130


class ReplayError(RuntimeError):
    """A replay that cannot start or go on; the message says what to do."""


# ---------------------------------------------------------------- parameters
def load_node_parameters(path: str | Path, node_name: str = NODE_NAME) -> dict[str, Any]:
    """The ``ros__parameters`` of ``node_name`` in a ROS 2 parameter file (``/**`` entries first, then the
    node's own, nested mappings flattened to dotted names)."""
    path = Path(path).expanduser()
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ReplayError(f"cannot read parameter file {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ReplayError(f"parameter file {path} is not a ROS 2 parameter file (a mapping of node names)")
    found: dict[str, Any] = {}
    matched = False
    for key in sorted(data, key=lambda k: 0 if str(k) == "/**" else 1):
        name = str(key).rstrip("/")
        if name == "/**" or name.split("/")[-1] == node_name:
            entry = data[key] or {}
            params = entry.get("ros__parameters") if isinstance(entry, dict) else None
            if not isinstance(params, dict):
                raise ReplayError(f"parameter file {path}: entry {key!r} has no ros__parameters mapping")
            found.update(_flatten(params))
            matched = True
    if not matched:
        names = ", ".join(map(str, data))
        raise ReplayError(f"parameter file {path} has no entry for node {node_name} (found: {names})")
    return found


def _flatten(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def node_settings(path: Path | None) -> NodeSettings:
    """The node's validated settings from a parameter file (the node's defaults for what it leaves out)."""
    values = defaults()
    if path is not None:
        given = load_node_parameters(path)
        unknown = sorted(set(given) - set(SPECS))
        if unknown:
            LOG.warning("%s: %s in %s are not %s parameters; ignored", PROG, ", ".join(unknown), path, NODE_NAME)
        values.update({k: v for k, v in given.items() if k in SPECS})
    try:
        return settings_from(values)
    except ValueError as exc:
        raise ReplayError(f"parameter file {path}: {exc}") from None


def default_params_path() -> Path | None:
    """config/params.yaml of the installed package (ament index, sys.prefix) or the source tree, if present."""
    candidates = []
    with suppress(ImportError, LookupError, OSError):
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("blur_imu_ros")) / "config" / "params.yaml")
    candidates.append(Path(sys.prefix) / "share" / "blur_imu_ros" / "config" / "params.yaml")
    candidates.append(Path(__file__).resolve().parent.parent / "config" / "params.yaml")
    return next((p for p in candidates if p.is_file()), None)


# ---------------------------------------------------------------- options and results
@dataclass
class ReplayOptions:
    """What to replay and where to write (the command line, see ``blur-imu-replay --help``)."""

    input: Path
    image_topic: str
    camera_info_topic: str | None = None  # None: /camera/camera_info when the bag has it
    exposure_time: float | None = None  # s; None: the one recorded with the bag
    params: Path | None = None
    output: Path | None = None
    storage: str = "sqlite3"
    csv: Path | None = None
    report: Path | None = None
    gt_imu_topic: str | None = None
    gt_twist_topic: str | None = None
    gt_rotation: list[float] = field(default_factory=list)
    gt_time_offset: float = 0.0  # s, added to GT stamps
    gt_max_gap: float = 0.2  # s
    copy_input: bool = False
    start: float = 0.0  # s after the bag's first message (recording time)
    duration: float | None = None  # s
    overwrite: bool = False
    model: Path | None = None
    num_threads: int | None = None
    progress: bool = True
    estimator: str | None = None  # None: the params file's
    depth_topic: str | None = None  # measured depth (16UC1 mm or 32FC1 m) registered to the image


@dataclass
class EstimateRow:
    """One estimate as written: velocities in the output frame, stamps in s."""

    stamp: float
    image_stamp: float
    frame_index: int
    angular: np.ndarray
    linear: np.ndarray
    covariance: np.ndarray  # (6,6) ROS order
    ambiguous: bool
    margin: float
    residual_rms: float
    inference_s: float
    solve_s: float
    mode: str

    def csv_values(self) -> list[str]:
        var = np.diag(self.covariance)
        values = [self.stamp, self.image_stamp, self.frame_index, *self.angular, *self.linear, *var]
        return [repr(float(v)) if not isinstance(v, int) else str(v) for v in values] + [
            str(int(self.ambiguous)),
            repr(float(self.margin)),
            repr(float(self.residual_rms)),
            self.mode,
        ]


@dataclass
class ReplayResult:
    status: str  # complete | interrupted | failed
    error: str | None
    rows: list[EstimateRow]
    metrics: dict[str, Any]
    evaluation: Evaluation | None
    written: list[Path]

    @property
    def exit_code(self) -> int:
        return {"complete": EXIT_OK, "interrupted": EXIT_INTERRUPTED}.get(self.status, EXIT_FAILED)


class ReplayObserver(Protocol):
    """Sees what the pipeline makes of the bag (blur-imu-adapt collects its training frames this way)."""

    def frame(self, frame: Frame) -> None:
        """Every frame the pipeline accepted, with its network output (``frame.motion``), before its estimate."""

    def estimate(self, estimate: Estimate) -> None:
        """Every estimate, in the camera's optical frame (before output_frame_rotation)."""


class _Interrupt:
    """SIGINT -> stop after the current frame; a second SIGINT raises KeyboardInterrupt as usual."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True


@contextmanager
def _sigint_stops(flag: _Interrupt):
    try:
        previous = signal.signal(signal.SIGINT, flag)
    except ValueError:  # not the main thread: no handler, Ctrl-C behaves as usual
        previous = None
    try:
        yield
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


# ---------------------------------------------------------------- the replay
@dataclass
class _Timing:
    """Accumulated seconds of the replay's stages."""

    decode: float = 0.0
    pipeline: float = 0.0  # prepare + network + solve + ring buffer
    inference: float = 0.0
    solve: float = 0.0
    frames: int = 0


@dataclass
class _Topics:
    image: str
    camera_info: str | None
    gt_imu: str | None
    gt_twist: str | None
    depth: str | None = None


def _check_outputs(opt: ReplayOptions) -> None:
    """Refuse unusable output paths before anything is read or written."""
    for path, what, is_bag in ((opt.output, "output bag", True), (opt.csv, "CSV", False)):
        if path is not None:
            check_output_path(path, [opt.input], overwrite=opt.overwrite, what=what, is_bag=is_bag)
    if opt.report is None:
        return
    from .report import CDF_FILE, METRICS_FILE, SUMMARY_FILE, TIMESERIES_FILE

    folder = opt.report
    resolved, src = folder.expanduser().resolve(), opt.input.expanduser().resolve()
    if resolved == src or src in resolved.parents:
        raise ReplayError(f"--report {folder} is inside the input bag {opt.input}; choose another folder")
    if folder.exists() and not folder.is_dir():
        raise ReplayError(f"--report {folder} exists and is not a folder; choose another path")
    existing = [n for n in (METRICS_FILE, TIMESERIES_FILE, CDF_FILE, SUMMARY_FILE) if (folder / n).exists()]
    if existing and not opt.overwrite:
        raise ReplayError(f"--report {folder} already holds {', '.join(existing)}; pass --overwrite to replace them")


def replay(
    options: ReplayOptions, model: FlowDepthModel | None = None, observer: ReplayObserver | None = None
) -> ReplayResult:
    """Run the replay described by ``options``; ``model`` replaces the ONNX model (tests, benchmarks);
    ``observer`` is shown every frame and estimate.

    Raises ReplayError/BagError/ModelError before any output is written when the inputs cannot be used;
    failures part-way (a damaged bag, an interruption) return a result with that status after closing the
    output bag and writing the CSV and report of what was processed.
    """
    opt = options
    if opt.storage not in STORAGES:
        raise ReplayError(f"--storage {opt.storage!r} is not supported; use one of {', '.join(STORAGES)}")
    if opt.start < 0 or (opt.duration is not None and opt.duration <= 0):
        raise ReplayError("--start must be >= 0 s and --duration > 0 s")
    settings = node_settings(opt.params if opt.params is not None else default_params_path())
    try:
        gt_rotation = rotation_from_parameter(opt.gt_rotation)
    except ValueError as exc:
        raise ReplayError(f"--gt-rotation: {str(exc).replace('output_frame_rotation ', '')}") from None
    _check_outputs(opt)

    with InputBag(opt.input) as bag:
        image_conns = bag.connections(opt.image_topic, IMAGE_TYPES, "image")
        info_topic = opt.camera_info_topic
        if info_topic is None and DEFAULT_CAMERA_INFO_TOPIC in bag.topics():
            info_topic = DEFAULT_CAMERA_INFO_TOPIC
        info_conns = bag.connections(info_topic, CAMERA_INFO_TYPES, "camera_info") if info_topic else []
        imu_conns = bag.connections(opt.gt_imu_topic, IMU_TYPES, "--gt-imu-topic") if opt.gt_imu_topic else []
        twist_conns = bag.connections(opt.gt_twist_topic, TWIST_TYPES, "--gt-twist-topic") if opt.gt_twist_topic else []
        if not info_conns and not settings.fallback.is_set:
            raise ReplayError(
                f"no camera_info topic in {opt.input} and fx, fy are not set in the parameters; pass "
                f"--camera-info-topic or set fx, fy, cx, cy (pixels) in --params; {bag.topic_listing()}"
            )
        tau = opt.exposure_time if opt.exposure_time is not None else bag.exposure_time()
        if tau is None:
            raise ReplayError(
                f"{opt.input} records no exposure time (rosbag2 metadata custom_data blur_imu_ros.exposure_time or "
                "a sequence.yaml beside the bag); pass --exposure-time SECONDS (the camera's shutter time)"
            )
        config = dataclasses.replace(settings.config, exposure_time=float(tau))
        if opt.estimator is not None:
            config.estimator = opt.estimator
        config.exposure_stamp = bag.exposure_stamp() or config.exposure_stamp
        try:
            config.validate()
        except ValueError as exc:
            problem = str(exc).split(" (config:")[0]
            raise ReplayError(f"{problem}; check --exposure-time and the bag's metadata") from None
        model_path = opt.model or (Path(settings.model_path) if settings.model_path else None)
        # Frames run one after another here: give the one network run the threads of all the node's workers.
        threads = opt.num_threads if opt.num_threads is not None else settings.num_threads * settings.inference_workers
        vimu = VisualImu(
            config=config, model_path=model_path, providers=settings.providers, num_threads=threads, model=model
        )

        topics = _Topics(opt.image_topic, info_topic, opt.gt_imu_topic, opt.gt_twist_topic, opt.depth_topic)
        run = _Run(
            opt,
            bag,
            vimu,
            settings,
            topics,
            compressed=image_conns[0].msgtype.endswith("CompressedImage"),
            observer=observer,
        )
        if info_conns:  # camera_info recorded before --start (e.g. latched once) still counts
            first = bag.first_message(info_conns)
            if first is not None:
                run.camera_info(first)
        depth_conns = bag.connections(opt.depth_topic, IMAGE_TYPES[:1], "--depth-topic") if opt.depth_topic else []
        selected = image_conns + info_conns + imu_conns + twist_conns + depth_conns
        if opt.copy_input:
            selected = list(bag.reader.connections)
        start_ns = bag.start_ns + round(opt.start * 1e9)
        stop_ns = None if opt.duration is None else start_ns + round(opt.duration * 1e9)
        interrupt = _Interrupt()
        try:
            run.open_outputs(float(tau), selected)
            with _sigint_stops(interrupt):
                run.loop(selected, start_ns, stop_ns, bag.message_count(image_conns), interrupt)
        finally:
            run.close_outputs()  # resolves the pending frame, closes CSV and bag: also after errors and Ctrl-C

    status = "interrupted" if interrupt.requested else ("failed" if run.error else "complete")
    rows = run.rows
    stamps = np.array([r.stamp for r in rows], dtype=float)
    angular = np.array([r.angular for r in rows], dtype=float).reshape(-1, 3)
    linear = np.array([r.linear for r in rows], dtype=float).reshape(-1, 3)
    evaluation = None
    if not run.gt.empty:
        truth = run.gt.build(gt_rotation, opt.gt_time_offset)
        evaluation = evaluate(stamps, angular, linear, truth, EvaluationOptions(max_gap=opt.gt_max_gap))
    model_name = str(getattr(vimu.model, "path", None) or type(vimu.model).__name__)
    metrics = run.metrics(status, model_name, config)
    metrics.update((evaluation or Evaluation(None, None)).metrics())
    written: list[Path] = [p for p in (opt.output, opt.csv) if p is not None]
    if opt.report is not None:
        ambiguous = np.array([r.ambiguous for r in rows], dtype=bool)
        written += write_report(opt.report, metrics, stamps, angular, linear, evaluation, ambiguous)
    return ReplayResult(status, run.error, rows, metrics, evaluation, written)


class _Run:
    """One pass over the bag: the node's input checks, the pipeline, the writers, ground truth, counters."""

    def __init__(
        self,
        opt: ReplayOptions,
        bag: InputBag,
        vimu: VisualImu,
        settings: NodeSettings,
        topics: _Topics,
        *,
        compressed: bool,
        observer: ReplayObserver | None = None,
    ) -> None:
        self.opt, self.bag, self.vimu, self.settings, self.topics = opt, bag, vimu, settings, topics
        self.observer = observer
        limit = settings.max_image_pixels  # compressed: checked from the header, before decoding
        self.decode = functools.partial(decode_compressed, max_pixels=limit) if compressed else decode_image
        self.intrinsics = IntrinsicsSource(topics.camera_info or "camera_info")
        self.stamps = StampGuard()
        self.depths = DepthPairing()
        self.waiting: tuple[Any, float, Any] | None = None  # an image waiting for its depth image
        self.frames_with_depth = 0
        self.gt = GroundTruthCollector()
        self.rows: list[EstimateRow] = []
        self.frame_ids: dict[int, str] = {}
        self.rejected: dict[str, int] = {}
        self.first_rejection = ""
        self.error: str | None = None
        self.timing = _Timing()
        self.wall_s = 0.0
        self.first_stamp = self.last_stamp = math.nan
        self.out_bag: OutputBag | None = None
        self.types: Any = None
        self.csv_file: Any = None
        self.csv: Any = None

    # ------------------------------------------------------------ outputs
    def open_outputs(self, tau: float, selected: Sequence[Any]) -> None:
        opt = self.opt
        if opt.output is not None:
            self.out_bag = OutputBag(
                opt.output,
                opt.storage,
                custom_data={
                    EXPOSURE_TIME_KEY: repr(tau),
                    "blur_imu_ros.replay_input": str(opt.input),
                },
            )
            for topic, msgtype in OUTPUT_TOPICS.values():
                self.out_bag.add_topic(topic, msgtype)
            if opt.copy_input:
                self.out_bag.add_copies(self.bag, selected)
        self.types = rosbags_types(self.out_bag.typestore if self.out_bag else jazzy_typestore())
        if opt.csv is not None:
            opt.csv.parent.mkdir(parents=True, exist_ok=True)
            self.csv_file = opt.csv.open("w", newline="")
            self.csv = csv.writer(self.csv_file)
            self.csv.writerow(CSV_COLUMNS)

    def close_outputs(self) -> None:
        try:
            if self.types is not None:
                self._emit(self.vimu.finish())
        finally:
            if self.csv_file is not None:
                self.csv_file.close()
            if self.out_bag is not None:
                self.out_bag.close()

    # ------------------------------------------------------------ input
    def loop(
        self, connections: Sequence[Any], start_ns: int, stop_ns: int | None, total: int, interrupt: _Interrupt
    ) -> None:
        from tqdm import tqdm

        bar = tqdm(
            total=total or None,
            unit="frame",
            desc=PROG,
            disable=None if self.opt.progress else True,
            dynamic_ncols=True,
            leave=False,
        )
        t0 = time.perf_counter()
        try:
            for message in self.bag.messages(connections, start_ns, stop_ns):
                if interrupt.requested:
                    break
                if self.out_bag is not None and self.opt.copy_input:
                    self.out_bag.copy(message)
                topic = message.topic
                if topic == self.topics.image:
                    self.image(message)
                    bar.update(1)
                elif topic == self.topics.depth:
                    self.depth(message)
                elif topic == self.topics.camera_info:
                    self.camera_info(self.bag.deserialize(message))
                elif topic == self.topics.gt_imu:
                    msg = self.bag.deserialize(message)
                    self.gt.add_imu(stamp_seconds(msg), msg)
                elif topic == self.topics.gt_twist:
                    msg = self.bag.deserialize(message)
                    self.gt.add_twist(stamp_seconds(msg), msg)
        except BagReadError as exc:
            self.error = str(exc)
        finally:
            if self.waiting is not None:  # the last image, whose depth never came
                self._process(self.waiting)
            self.wall_s = time.perf_counter() - t0
            bar.close()

    def camera_info(self, msg: Any) -> None:
        k = msg.k if hasattr(msg, "k") else msg.K  # ROS 2 / ROS 1 field name
        d, p = (msg.d, msg.p) if hasattr(msg, "d") else (msg.D, msg.P)
        notice = self.intrinsics.update(
            [float(v) for v in np.asarray(k).reshape(-1)],
            msg.width,
            msg.height,
            self.settings.fallback,
            msg.distortion_model,
            np.asarray(d).reshape(-1),
            np.asarray(p).reshape(-1),
        )
        if notice:
            LOG.warning("%s: %s", PROG, notice)

    def depth(self, message: Any) -> None:
        """Remember a depth image; the image waiting for it is processed once it is there."""
        msg = self.bag.deserialize(message)
        try:
            self.depths.add(stamp_seconds(msg), decode_depth(msg))
        except ImageDecodeError as exc:
            self._reject(message, InputError("depth_decode_failed", str(exc)))
            return
        if self.waiting is not None and self.depths.match(self.waiting[1]) is not None:
            waiting, self.waiting = self.waiting, None
            self._process(waiting)

    def image(self, message: Any) -> None:
        """One image message; with a depth topic it waits for its depth image until the next image comes."""
        msg = self.bag.deserialize(message)
        if self.topics.depth is None:
            self._process((message, stamp_seconds(msg), msg))
            return
        waiting, self.waiting = self.waiting, (message, stamp_seconds(msg), msg)
        if waiting is not None:
            self._process(waiting)
        if self.depths.match(self.waiting[1]) is not None:
            waiting, self.waiting = self.waiting, None
            self._process(waiting)

    def _process(self, item: tuple[Any, float, Any]) -> None:
        """The node's _on_image/_accept for one bag message, then the pipeline (VisualImu.push in its steps)."""
        message, _, msg = item
        t0 = time.perf_counter()
        try:
            if hasattr(msg, "width"):
                check_pixel_count(msg.width, msg.height, self.settings.max_image_pixels)
            try:
                rgb = self.decode(msg)
            except ImageTooLargeError as exc:
                raise InputError("too_large", str(exc)) from None
            except ImageDecodeError as exc:
                raise InputError("decode_failed", str(exc)) from None
            check_pixel_count(rgb.shape[1], rgb.shape[0], self.settings.max_image_pixels)
            t1 = time.perf_counter()
            stamp = stamp_seconds(msg)
            self.stamps.check(stamp, self.vimu.config.max_frame_gap)
            rectified = self.settings.input_rectified
            intrinsics = self.intrinsics.for_image(rgb.shape[1], rgb.shape[0], self.settings.fallback, rectified)
            lens = self.intrinsics.lens(rectified)
            depth = self.depths.match(stamp) if self.topics.depth is not None else None
            try:
                frame = self.vimu.prepare(rgb, stamp, intrinsics, lens, depth)
                self.vimu.estimate_motion(frame)
            except ValueError as exc:
                raise InputError("bad_image", str(exc)) from None
        except InputError as exc:
            self._reject(message, exc)
            return
        self.stamps.accept(stamp)
        self.frames_with_depth += depth is not None
        self.frame_ids[frame.index] = self.settings.frame_id or str(msg.header.frame_id)
        if self.observer is not None:
            self.observer.frame(frame)
        estimates = self.vimu.push_frame(frame)
        t2 = time.perf_counter()
        self.timing.decode += t1 - t0
        self.timing.pipeline += t2 - t1
        self.timing.frames += 1
        self.first_stamp = stamp if math.isnan(self.first_stamp) else self.first_stamp
        self.last_stamp = stamp
        self._emit(estimates)

    def _reject(self, message: Any, exc: InputError) -> None:
        self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
        self.vimu.stats.rejected += 1
        if not self.first_rejection:
            self.first_rejection = f"{message.describe()}: {exc}"
            LOG.warning("%s: skipping %s", PROG, self.first_rejection)

    def _emit(self, estimates: list[Estimate]) -> None:
        rotation = self.settings.rotation
        for est in estimates:
            if self.observer is not None:
                self.observer.estimate(est)
            frame_id = self.frame_ids.pop(est.frame_index, self.settings.frame_id)
            vec = output_vectors(est, rotation)
            row = EstimateRow(
                est.stamp,
                est.image_stamp,
                est.frame_index,
                vec.angular,
                vec.linear,
                vec.covariance,
                est.ambiguous,
                float(est.direction.margin),
                float(est.residual_rms),
                est.inference_s,
                est.solve_s,
                est.mode,
            )
            self.rows.append(row)
            self.timing.inference += est.inference_s
            self.timing.solve += est.solve_s
            if self.csv is not None:
                self.csv.writerow(row.csv_values())
                self.csv_file.flush()
            if self.out_bag is not None:
                msgs = build_messages(self.types, est, frame_id, rotation)
                ns = round(est.stamp * 1e9)
                self.out_bag.write(OUTPUT_TOPICS["imu"][0], msgs.imu, ns)
                self.out_bag.write(OUTPUT_TOPICS["twist"][0], msgs.twist, ns)
                self.out_bag.write(OUTPUT_TOPICS["twist_with_covariance"][0], msgs.twist_with_covariance, ns)

    # ------------------------------------------------------------ results
    def metrics(self, status: str, model_name: str, config: PipelineConfig) -> dict[str, Any]:
        t = self.timing
        wall = max(self.wall_s, 1e-9)
        frames = self.vimu.stats.frames_in
        span = self.last_stamp - self.first_stamp if frames > 1 else 0.0
        n_est = max(len(self.rows), 1)
        return {
            "input": str(self.opt.input),
            "image_topic": self.opt.image_topic,
            "status": status,
            "error": self.error,
            "frames_in": frames,
            "estimates_out": len(self.rows),
            "frames_rejected": sum(self.rejected.values()),
            "rejected_by_reason": dict(self.rejected),
            "first_rejection": self.first_rejection or None,
            "ambiguous": int(sum(r.ambiguous for r in self.rows)),
            "stream_resets": self.vimu.stats.resets,
            "fps": frames / wall,
            "exposure_time": config.exposure_time,
            "exposure_stamp": config.exposure_stamp,
            "disambiguation": config.disambiguation,
            "estimator": config.estimator,
            "estimates_by_mode": dict(self.vimu.stats.modes),
            "registration_failures": self.vimu.stats.registration_failures,
            "depth_topic": self.opt.depth_topic,
            "frames_with_depth": self.frames_with_depth,
            "readout_time": config.readout_time,
            "lens_distortion": self.intrinsics.describe_lens(self.settings.input_rectified),
            "model": model_name,
            "timing": {
                "wall_s": wall,
                "sequence_s": span,
                "realtime_factor": span / wall if span > 0 else None,
                "decode_ms_mean": 1e3 * t.decode / max(t.frames, 1),
                "pipeline_ms_mean": 1e3 * t.pipeline / max(t.frames, 1),
                "inference_ms_mean": 1e3 * t.inference / n_est,
                "solve_ms_mean": 1e3 * t.solve / n_est,
            },
        }


# ---------------------------------------------------------------- command line
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Replay a recorded bag through the blur_imu_ros pipeline (the node's, offline) and write its "
        "IMU/twist outputs, a CSV and an accuracy report against ground truth.",
    )
    p.add_argument(
        "input",
        type=Path,
        metavar="INPUT_BAG",
        help="rosbag2 directory, bare .db3/.mcap file or ROS 1 .bag (opened read-only)",
    )
    p.add_argument("--image-topic", required=True, help="sensor_msgs/Image or CompressedImage topic")
    p.add_argument(
        "--camera-info-topic",
        default=None,
        help=f"sensor_msgs/CameraInfo topic (default {DEFAULT_CAMERA_INFO_TOPIC} if present, else fx fy "
        "cx cy of --params)",
    )
    p.add_argument(
        "--exposure-time",
        type=float,
        default=None,
        help="shutter time in s (default: the one recorded in the bag's metadata; required otherwise)",
    )
    p.add_argument(
        "--params",
        type=Path,
        default=None,
        help=f"ROS 2 parameter file; the {NODE_NAME} ros__parameters are used (default: the installed "
        "config/params.yaml)",
    )
    p.add_argument(
        "--output",
        type=Path,
        default=None,
        help="new ROS 2 bag with /imu/data_raw, /twist, /twist_with_covariance (not ending in .bag)",
    )
    p.add_argument("--storage", choices=STORAGES, default="sqlite3", help="storage of the output bag")
    p.add_argument("--copy-input", action="store_true", help="also copy all input topics into the output bag")
    p.add_argument("--csv", type=Path, default=None, help="CSV file, one row per estimate")
    p.add_argument(
        "--report", type=Path, default=None, help="folder for metrics.json, timeseries.png, error_cdf.png, summary.md"
    )
    p.add_argument("--gt-imu-topic", default=None, help="ground-truth sensor_msgs/Imu (angular velocity)")
    p.add_argument(
        "--gt-twist-topic",
        default=None,
        help="ground-truth TwistStamped or TwistWithCovarianceStamped (linear and angular velocity)",
    )
    p.add_argument(
        "--gt-rotation",
        type=float,
        nargs="+",
        default=[],
        metavar="V",
        help="rotation R from the ground truth's frame to the estimates' frame (the camera optical frame, "
        "or the output frame of output_frame_rotation): v = R v_gt; quaternion x y z w, or 9 values of a "
        "row-major matrix",
    )
    p.add_argument(
        "--gt-time-offset",
        type=float,
        default=0.0,
        help="seconds added to ground-truth stamps to put them on the camera's clock",
    )
    p.add_argument(
        "--gt-max-gap",
        type=float,
        default=0.2,
        help="longest gap (s) between ground-truth samples to interpolate across",
    )
    p.add_argument("--start", type=float, default=0.0, help="skip this many seconds from the bag's start")
    p.add_argument("--duration", type=float, default=None, help="replay only this many seconds")
    p.add_argument("--model", type=Path, default=None, help="ONNX model (default: params model_path, else shipped)")
    p.add_argument(
        "--num-threads",
        type=int,
        default=None,
        help="onnxruntime threads (default: the params' num_threads x inference_workers)",
    )
    p.add_argument(
        "--estimator",
        choices=ESTIMATORS,
        default=None,
        help="fused, blur or frames (default: the params file's estimator)",
    )
    p.add_argument(
        "--depth-topic",
        default=None,
        help="measured depth sensor_msgs/Image (16UC1 mm or 32FC1 m) registered to the image, paired by "
        "stamp; replaces the network's depth",
    )
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    return p


def options_from_args(args: argparse.Namespace) -> ReplayOptions:
    return ReplayOptions(
        input=args.input,
        image_topic=args.image_topic,
        camera_info_topic=args.camera_info_topic,
        exposure_time=args.exposure_time,
        params=args.params,
        output=args.output,
        storage=args.storage,
        csv=args.csv,
        report=args.report,
        gt_imu_topic=args.gt_imu_topic,
        gt_twist_topic=args.gt_twist_topic,
        gt_rotation=list(args.gt_rotation),
        gt_time_offset=args.gt_time_offset,
        gt_max_gap=args.gt_max_gap,
        copy_input=args.copy_input,
        start=args.start,
        duration=args.duration,
        overwrite=args.overwrite,
        model=args.model,
        num_threads=args.num_threads,
        progress=not args.no_progress,
        estimator=args.estimator,
        depth_topic=args.depth_topic,
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    try:
        result = replay(options_from_args(args))
    except (ReplayError, BagError, ModelError, ValueError, OSError) as exc:
        if args.debug:
            raise
        print(f"{PROG}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_FAILED
    except Exception as exc:  # a bug: still one line, the traceback on request
        if args.debug:
            raise
        print(
            f"{PROG}: internal error: {type(exc).__name__}: {' '.join(str(exc).split())} (rerun with --debug for "
            "the traceback and please report it)",
            file=sys.stderr,
        )
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(
            f"{PROG}: interrupted; an output bag or CSV already started was closed, no report written", file=sys.stderr
        )
        return EXIT_INTERRUPTED
    m = result.metrics
    print(
        f"{m['frames_in']} frames -> {m['estimates_out']} estimates at {m['fps']:.1f} frames/s "
        f"({m['ambiguous']} ambiguous, {m['frames_rejected']} rejected)"
    )
    if result.evaluation is not None:
        print(error_table(m))
    for path in result.written:
        print(f"wrote {path}")
    if result.status == "interrupted":
        print(
            f"{PROG}: interrupted after {m['frames_in']} frames; the outputs hold the part processed", file=sys.stderr
        )
    elif result.status == "failed":
        print(f"{PROG}: error: {result.error}; outputs hold the {m['frames_in']} frames before it", file=sys.stderr)
    return result.exit_code


if __name__ == "__main__":
    sys.exit(main())
