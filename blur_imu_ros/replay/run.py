"""``replay()``: open the bag, set up the node's pipeline with the node's parameter file, run the loop, evaluate
against ground truth and write the report."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..bagio import CAMERA_INFO_TYPES, IMAGE_TYPES, IMU_TYPES, STORAGES, TWIST_TYPES, InputBag
from ..evaluation import Evaluation, EvaluationOptions, evaluate
from ..messages import rotation_from_parameter
from ..pipeline import FlowDepthModel, VisualImu
from ..report import write_report
from .interrupt import Interrupt, sigint_stops
from .loop import ReplayLoop, ReplayObserver, Topics
from .metrics import replay_metrics
from .options import DEFAULT_CAMERA_INFO_TOPIC, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, ReplayError, ReplayOptions
from .outputs import EstimateRow, check_outputs
from .params import default_params_path, node_settings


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
    check_outputs(opt)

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

        topics = Topics(opt.image_topic, info_topic, opt.gt_imu_topic, opt.gt_twist_topic, opt.depth_topic)
        run = ReplayLoop(
            opt,
            bag,
            vimu,
            dataclasses.replace(settings, config=config),  # the intake checks stamps against the bag's exposure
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
        interrupt = Interrupt()
        try:
            run.open_outputs(float(tau), selected)
            with sigint_stops(interrupt):
                run.loop(selected, start_ns, stop_ns, bag.message_count(image_conns), interrupt)
        finally:
            run.close_outputs()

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
    metrics = replay_metrics(run, status, model_name, config)
    metrics.update((evaluation or Evaluation(None, None)).metrics())
    written: list[Path] = [p for p in (opt.output, opt.csv) if p is not None]
    if opt.report is not None:
        ambiguous = np.array([r.ambiguous for r in rows], dtype=bool)
        written += write_report(opt.report, metrics, stamps, angular, linear, evaluation, ambiguous)
    return ReplayResult(status, run.error, rows, metrics, evaluation, written)


__all__ = ["ReplayResult", "replay"]
