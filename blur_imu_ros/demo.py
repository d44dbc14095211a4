"""``make demo``: the node itself, fed the bundled sample bag over DDS on this machine (docs/design.md, "The two
commands").

Starts the installed node executable (``<prefix>/lib/blur_imu_ros/node``, what ``ros2 run blur_imu_ros node``
runs), plays the bag's camera topics into it at their recorded rate with a small rclpy player, listens to
its ``twist_with_covariance`` output, prints a line per second (input and output rates, latest omega and v),
and at the end the per-axis error against the bag's ground truth, with a report folder (metrics.json and
plots, written by :mod:`blur_imu_ros.report` from the estimates received over DDS).

DDS stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) in a demo domain (ROS_DOMAIN_ID,
default 73) unless the environment sets them.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .bagio import CAMERA_INFO_TYPES, IMAGE_TYPES, BagError, InputBag, stamp_seconds
from .evaluation import Evaluation, GroundTruthCollector, evaluate
from .replay import node_settings
from .report import error_table, write_report

PROG = "blur-imu-demo"
DEMO_DOMAIN_ID = "73"
DEFAULT_BAG = Path("samples/demo")
DEFAULT_REPORT = Path("out/demo")
NODE_READY_TIMEOUT_S = 60.0  # node start-up: imports and model load
DRAIN_S = 2.0  # s without a new estimate after the last frame: the node is done (max_frame_gap + inference)


@dataclass
class Received:
    """Estimates received over DDS: stamps (s) and velocities in the node's output frame."""

    stamps: list[float] = field(default_factory=list)
    angular: list[tuple[float, float, float]] = field(default_factory=list)
    linear: list[tuple[float, float, float]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    last_wall: float = 0.0

    def add(self, msg: Any) -> None:
        t = msg.twist.twist
        with self.lock:
            self.stamps.append(stamp_seconds(msg))
            self.angular.append((t.angular.x, t.angular.y, t.angular.z))
            self.linear.append((t.linear.x, t.linear.y, t.linear.z))
            self.last_wall = time.monotonic()

    def count(self) -> int:
        with self.lock:
            return len(self.stamps)

    def latest(self) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        with self.lock:
            return (self.angular[-1], self.linear[-1]) if self.stamps else None

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with self.lock:
            order = np.argsort(self.stamps, kind="stable")
            return (
                np.asarray(self.stamps, float)[order],
                np.asarray(self.angular, float).reshape(-1, 3)[order],
                np.asarray(self.linear, float).reshape(-1, 3)[order],
            )


@dataclass
class Recording:
    """What the player publishes: (recording time ns, topic, raw CDR bytes), and the ground truth."""

    image_topic: str
    image_type: str
    info_topic: str | None
    exposure_time: float
    messages: list[tuple[int, str, bytes]]
    truth: GroundTruthCollector
    frames: int


def load_recording(path: Path) -> Recording:
    """Read the sample bag: camera topics to play, ground truth to compare with."""
    with InputBag(path) as bag:
        if bag.is_ros1:
            raise BagError(f"{path} is a ROS 1 bag; the demo plays ROS 2 bags")
        topics = bag.topics()
        named = (bag.sequence_info().get("topics") or {}).get("image")
        image_topic = named if named in topics else next((t for t, ty in topics.items() if ty in IMAGE_TYPES), None)
        if image_topic is None:
            raise BagError(f"{path} has no image topic; {bag.topic_listing()}")
        image_conns = bag.connections(image_topic, IMAGE_TYPES, "image")
        info_topic = next((t for t, ty in topics.items() if ty in CAMERA_INFO_TYPES), None)
        info_conns = bag.connections(info_topic, CAMERA_INFO_TYPES, "camera_info") if info_topic else []
        tau = bag.exposure_time()
        if tau is None:
            raise BagError(f"{path} records no exposure time (metadata custom_data blur_imu_ros.exposure_time)")
        messages = [(m.recorded_ns, m.topic, bytes(m.raw)) for m in bag.messages(image_conns + info_conns)]
        truth = GroundTruthCollector()
        gt = [c for c in bag.reader.connections if c.topic in ("/ground_truth/imu", "/ground_truth/twist")]
        for m in bag.messages(gt):
            msg = bag.deserialize(m)
            (truth.add_imu if m.topic.endswith("imu") else truth.add_twist)(stamp_seconds(msg), msg)
        frames = sum(1 for _, topic, _ in messages if topic == image_topic)
        return Recording(image_topic, image_conns[0].msgtype, info_topic, tau, messages, truth, frames)


def node_command(rec: Recording, params: Path | None) -> list[str]:
    """The installed node executable (as ``ros2 run blur_imu_ros node``) with remaps for the bag's topics."""
    exe = None
    with suppress(ImportError, LookupError, OSError):
        from ament_index_python.packages import get_package_prefix

        candidate = Path(get_package_prefix("blur_imu_ros")) / "lib" / "blur_imu_ros" / "node"
        exe = [str(candidate)] if candidate.is_file() else None
    cmd = exe or [sys.executable, "-m", "blur_imu_ros.ros.node"]
    compressed = rec.image_type.endswith("CompressedImage")
    image_remap = f"image/compressed:={rec.image_topic}" if compressed else f"image:={rec.image_topic}"
    cmd += ["--ros-args"]
    if params is not None:
        cmd += ["--params-file", str(params)]
    cmd += [
        "-p",
        f"exposure_time:={rec.exposure_time!r}",
        "-p",
        "qos_reliability:=reliable",
        "-p",
        f"image_transport:={'compressed' if compressed else 'raw'}",
        "-r",
        image_remap,
    ]
    if rec.info_topic:
        cmd += ["-r", f"camera_info:={rec.info_topic}"]
    return cmd


def installed_params() -> Path | None:
    with suppress(ImportError, LookupError, OSError):
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory("blur_imu_ros")) / "config" / "params.yaml"
        return path if path.is_file() else None
    return None


class Player:
    """An rclpy node publishing the recording and collecting the node's estimates."""

    def __init__(self, rec: Recording) -> None:
        import rclpy
        from geometry_msgs.msg import TwistWithCovarianceStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image

        self.rclpy = rclpy
        rclpy.init(args=["--ros-args", "--disable-external-lib-logs"])
        self.node = rclpy.create_node("blur_imu_demo_player")
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        image_cls = CompressedImage if rec.image_type.endswith("CompressedImage") else Image
        self.publishers = {rec.image_topic: self.node.create_publisher(image_cls, rec.image_topic, qos)}
        if rec.info_topic:
            self.publishers[rec.info_topic] = self.node.create_publisher(CameraInfo, rec.info_topic, qos)
        self.received = Received()
        self.output_sub = self.node.create_subscription(
            TwistWithCovarianceStamped,
            "/twist_with_covariance",
            self.received.add,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
        )
        self.image_pub = self.publishers[rec.image_topic]
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def matched(self) -> bool:
        """The node's image subscription and our output subscription are both matched (DDS discovery done)."""
        return self.image_pub.get_subscription_count() > 0 and self.output_sub.get_publisher_count() > 0

    def publish(self, topic: str, raw: bytes) -> None:
        self.publishers[topic].publish(raw)  # the bag's CDR bytes are the message as serialized by ROS 2

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def _vec(v: Sequence[float]) -> str:
    return "[" + " ".join(f"{x:+.2f}" for x in v) + "]"


def play(rec: Recording, player: Player, node: subprocess.Popen, rate: float) -> tuple[int, float]:
    """Publish at the recorded rate (times ``rate``); prints a line per second. Returns (frames sent, seconds)."""
    t_rec0 = rec.messages[0][0]
    start = time.monotonic()
    next_print, frames, last_frames, last_out = start + 1.0, 0, 0, 0
    for ns, topic, raw in rec.messages:
        due = start + (ns - t_rec0) * 1e-9 / rate
        while True:
            now = time.monotonic()
            if now >= next_print:
                out = player.received.count()
                latest = player.received.latest()
                state = f"\u03c9 {_vec(latest[0])} rad/s  v {_vec(latest[1])} m/s" if latest else "no estimate yet"
                print(
                    f"[{now - start:5.1f} s] in {frames - last_frames:3d} frames/s  out {out - last_out:3d} "
                    f"estimates/s  {state}",
                    flush=True,
                )
                last_frames, last_out, next_print = frames, out, next_print + 1.0
            if now >= due:
                break
            time.sleep(min(due - now, next_print - now, 0.05))
        if node.poll() is not None:
            raise RuntimeError(f"the node exited (code {node.returncode}) during playback")
        player.publish(topic, raw)
        frames += topic == rec.image_topic
    return frames, time.monotonic() - start


def run_demo(bag: Path, report: Path, rate: float = 1.0, params: Path | None = None) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", DEMO_DOMAIN_ID)
    report.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("ROS_LOG_DIR", str(report / "ros_log"))
    rec = load_recording(bag)
    print(
        f"{PROG}: {bag}: {rec.frames} frames on {rec.image_topic}, exposure {rec.exposure_time * 1e3:.1f} ms; "
        f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}",
        flush=True,
    )
    params = params or installed_params()
    estimator = node_settings(params).config.estimator
    cmd = node_command(rec, params)
    log_path = report / "node.log"
    with log_path.open("w") as log:
        node = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy())
    player = Player(rec)
    try:
        print(f"{PROG}: started the node: {' '.join(cmd[:1])} (log: {log_path}); waiting for it", flush=True)
        deadline = time.monotonic() + NODE_READY_TIMEOUT_S
        while not player.matched():
            if node.poll() is not None or time.monotonic() > deadline:
                tail = log_path.read_text().strip().splitlines()[-5:]
                raise RuntimeError("the node did not come up: " + (" | ".join(tail) or "no output"))
            time.sleep(0.1)
        time.sleep(0.5)  # let the camera_info subscription match too
        frames, seconds = play(rec, player, node, rate)
        ended = time.monotonic()
        while time.monotonic() - max(ended, player.received.last_wall) < DRAIN_S and time.monotonic() - ended < 15:
            time.sleep(0.1)  # the last estimates: the stream ends max_frame_gap after the last frame
    finally:
        with suppress(ProcessLookupError):
            node.send_signal(signal.SIGINT)
        try:
            node.wait(timeout=10)
        except subprocess.TimeoutExpired:
            node.kill()
            node.wait()
        player.close()
    stamps, angular, linear = player.received.arrays()
    if not stamps.size:
        print(f"{PROG}: error: no estimate arrived from the node; see {log_path}", file=sys.stderr)
        return 1
    evaluation = evaluate(stamps, angular, linear, rec.truth.build()) if not rec.truth.empty else None
    metrics = {
        "input": str(bag),
        "image_topic": rec.image_topic,
        "status": "complete",
        "frames_in": frames,
        "estimates_out": int(stamps.size),
        "fps": stamps.size / seconds,
        "exposure_time": rec.exposure_time,
        "estimator": estimator,
        "timing": {"wall_s": seconds, "rate_factor": rate},
        "transport": "DDS (node subprocess, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST)",
        **(evaluation or Evaluation(None, None)).metrics(),
    }
    written = write_report(report, metrics, stamps, angular, linear, evaluation)
    print(
        f"\n{PROG}: {frames} frames played in {seconds:.1f} s, {stamps.size} estimates received "
        f"({stamps.size / seconds:.1f} /s); estimator {estimator}; error against the bag's ground truth:\n"
    )
    print(error_table(metrics))
    print(f"\nreport: {report.resolve()} ({', '.join(p.name for p in written)})")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("--bag", type=Path, default=DEFAULT_BAG, help=f"ROS 2 bag to play (default {DEFAULT_BAG})")
    parser.add_argument("--report", type=Path, default=DEFAULT_REPORT, help=f"report folder (default {DEFAULT_REPORT})")
    parser.add_argument("--rate", type=float, default=1.0, help="playback rate factor (1: as recorded)")
    parser.add_argument("--params", type=Path, default=None, help="node parameter file (default: installed)")
    args = parser.parse_args(argv)
    if not args.rate > 0:
        parser.error("--rate must be > 0")
    try:
        return run_demo(args.bag, args.report, args.rate, args.params)
    except (BagError, RuntimeError, OSError) as exc:
        print(f"{PROG}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
