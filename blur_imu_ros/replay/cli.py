"""The ``blur-imu-replay`` command line: arguments to :class:`ReplayOptions`, the run, one summary or error line."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from ..bagio import STORAGES, BagError
from ..model import ModelError
from ..parameters import NODE_NAME
from ..pipeline import ESTIMATORS
from ..report import error_table
from .options import DEFAULT_CAMERA_INFO_TOPIC, EXIT_FAILED, EXIT_INTERRUPTED, PROG, ReplayError, ReplayOptions
from .run import replay


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``blur-imu-replay``."""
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
    """The options of parsed arguments."""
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
    """Entry point of ``blur-imu-replay``, ``python -m blur_imu_ros.replay`` and ``ros2 run blur_imu_ros replay``;
    returns the exit status."""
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


__all__ = ["build_parser", "main", "options_from_args"]
