"""Benchmark of the running node: sustained output rate, latency, CPU and memory at 30/60/120 Hz input.

    PYTHONPATH=. nice -n 10 .venv/bin/python bench/bench_node.py [--model M.onnx] [--rates 30 60 120]
        [--frames 600] [--disambiguation three_frame] [--estimator E] [--num-threads 1] [--workers 2]

For each rate a fresh node process (``python -m blur_imu_ros.ros.node``, default parameters, sensor-data QoS)
receives 640x480 rgb8 images and camera_info from a publisher process over DDS on this machine; this process
subscribes to twist_with_covariance like a downstream EKF. Latency is image stamp (the publisher's clock
at publication, i.e. shutter start) -> estimate received. RSS of the node is sampled after 100 frames and
at the end (``--frames 10000`` for the issue's figure). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DOMAIN = 97
WIDTH, HEIGHT = 640, 480
K = [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]


def ros_env(log_dir: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_LOG_DIR=log_dir, PYTHONUNBUFFERED="1"
    )
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


# ------------------------------------------------------------- publisher
def textures(n: int) -> list[bytes]:
    """n 640x480 rgb8 frames of a texture sliding sideways (bytes of sensor_msgs/Image data)."""
    import cv2

    rng = np.random.default_rng(0)
    big = cv2.resize(
        rng.integers(0, 256, (HEIGHT // 8, (WIDTH + 8 * n) // 8, 3), dtype=np.uint8),
        (WIDTH + 8 * n, HEIGHT),
        interpolation=cv2.INTER_CUBIC,
    )
    return [np.ascontiguousarray(big[:, 8 * i : 8 * i + WIDTH]).tobytes() for i in range(n)]


def publish(rate: float, frames: int, reliability: str, delay: float) -> None:
    """The publisher process: camera_info + image at ``rate`` Hz, stamped with the system clock."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image

    rclpy.init()
    node = rclpy.create_node("bench_camera")
    qos = (
        qos_profile_sensor_data
        if reliability == "best_effort"
        else QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
    )
    image_pub = node.create_publisher(Image, "image", qos)
    info_pub = node.create_publisher(CameraInfo, "camera_info", qos)
    data = textures(8)
    info = CameraInfo(width=WIDTH, height=HEIGHT, k=K)
    time.sleep(delay)
    print("start", flush=True)
    start = time.monotonic()
    for i in range(frames):
        now_ns = time.time_ns()
        msg = Image(height=HEIGHT, width=WIDTH, encoding="rgb8", step=3 * WIDTH, data=data[i % len(data)])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now_ns, 1_000_000_000)
        msg.header.frame_id = "camera_optical_frame"
        info.header = msg.header
        image_pub.publish(msg)
        info_pub.publish(info)
        if (i + 1) % 100 == 0:
            print(f"sent {i + 1}", flush=True)
        time.sleep(max(0.0, start + (i + 1) / rate - time.monotonic()))
    print("done", flush=True)
    node.destroy_node()
    rclpy.shutdown()


# ----------------------------------------------------------- measurement
def proc_cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def proc_rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class Lines:
    """Collects a subprocess' output lines in a thread."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self.thread = threading.Thread(
            target=lambda: self.lines.extend(line.rstrip() for line in proc.stdout), daemon=True
        )
        self.thread.start()

    def wait_for(self, text: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in line for line in list(self.lines)):
                return True
            time.sleep(0.02)
        return False


def run_rate(args: argparse.Namespace, rate: float, log_dir: str) -> dict[str, float]:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistWithCovarianceStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    env = ros_env(log_dir)
    node_cmd = [
        sys.executable,
        "-m",
        "blur_imu_ros.ros.node",
        "--ros-args",
        "-p",
        f"model_path:={args.model}",
        "-p",
        f"disambiguation:={args.disambiguation}",
        "-p",
        f"estimator:={args.estimator}",
        "-p",
        f"num_threads:={args.num_threads}",
        "-p",
        f"inference_workers:={args.workers}",
        "-p",
        f"qos_reliability:={args.qos}",
    ]
    node = subprocess.Popen(node_cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    node_out = Lines(node)
    if not node_out.wait_for("ready:", 120):
        node.kill()
        raise SystemExit("node did not start:\n" + "\n".join(node_out.lines))

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    listener = rclpy.create_node("bench_listener", context=context)
    received: list[tuple[float, float]] = []  # (receive time, image stamp) s, system clock
    diagnostics: list[dict[str, str]] = []
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    tau = 0.01  # the node's default exposure_time; estimate stamp = image stamp + tau / 2

    def on_twist(msg: TwistWithCovarianceStamped) -> None:
        received.append((time.time(), msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec - tau / 2))

    listener.create_subscription(TwistWithCovarianceStamped, "twist_with_covariance", on_twist, qos)
    listener.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: diagnostics.extend({kv.key: kv.value for kv in s.values} for s in m.status),
        qos,
    )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(listener)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()

    pub = subprocess.Popen(
        [sys.executable, __file__, "--publisher", str(rate), str(args.frames), args.qos],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    pub_out = Lines(pub)
    pub_out.wait_for("start", 60)
    cpu0, t0 = proc_cpu_seconds(node.pid), time.monotonic()
    rss: dict[int, float] = {}  # frames sent -> node RSS (MiB): after 100 and every 1000
    for mark in [100, *range(1000, args.frames, 1000)]:
        if pub_out.wait_for(f"sent {mark}", 60 + 2 * mark / rate):
            rss[mark] = proc_rss_mib(node.pid)
    pub_out.wait_for("done", 60 + 2 * args.frames / rate)
    cpu1, t1 = proc_cpu_seconds(node.pid), time.monotonic()
    rss_end = proc_rss_mib(node.pid)
    time.sleep(1.5)  # the last estimates and a diagnostics status
    pub.wait(10)
    node.send_signal(signal.SIGINT)
    node.wait(20)
    executor.shutdown()
    listener.destroy_node()
    rclpy.shutdown(context=context)

    stamps = np.array([s for _, s in received])
    latency = np.array([r - s for r, s in received])
    duration = t1 - t0
    steady = stamps >= stamps.min() + 1.0 if len(stamps) else stamps.astype(bool)
    span = stamps[steady].max() - stamps[steady].min() if steady.sum() > 1 else float("nan")
    quarter = max(1, len(latency) // 4)
    last = diagnostics[-1] if diagnostics else {}
    return {
        "rate": rate,
        "sent": args.frames,
        "received_by_node": float(last.get("frames received", "nan")),
        "dropped": float(last.get("dropped frames", "nan")),
        "estimates": len(received),
        "output_hz": (steady.sum() - 1) / span if span == span and span > 0 else float("nan"),
        "p50_ms": 1e3 * float(np.percentile(latency, 50)) if len(latency) else float("nan"),
        "p99_ms": 1e3 * float(np.percentile(latency, 99)) if len(latency) else float("nan"),
        "first_quarter_p50_ms": 1e3 * float(np.median(latency[:quarter])) if len(latency) else float("nan"),
        "last_quarter_p50_ms": 1e3 * float(np.median(latency[-quarter:])) if len(latency) else float("nan"),
        "cpu_cores": (cpu1 - cpu0) / duration,
        "rss_100_mib": rss.get(100, float("nan")),
        "rss_end_mib": rss_end,
        "rss_series": rss,
        "inference_ms": float(
            np.nanmedian([float(d.get("inference time (ms)", "nan")) for d in diagnostics] or [np.nan])
        ),
    }


def main() -> None:
    if len(sys.argv) == 5 and sys.argv[1] == "--publisher":
        publish(float(sys.argv[2]), int(sys.argv[3]), sys.argv[4], delay=2.0)
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="", help="ONNX model (default: the shipped one)")
    parser.add_argument("--rates", type=float, nargs="+", default=[30.0, 60.0, 120.0], help="input rates (Hz)")
    parser.add_argument("--frames", type=int, default=600, help="frames per rate (10000 for the RSS figure)")
    parser.add_argument("--disambiguation", default="three_frame", choices=["three_frame", "previous_only", "none"])
    from blur_imu_ros.parameters import defaults

    node_defaults = defaults()
    parser.add_argument(
        "--estimator",
        default=node_defaults["estimator"],
        choices=["fused", "blur", "frames"],
        help="the node's estimator (default: the node's)",
    )
    parser.add_argument(
        "--num-threads",
        type=int,
        default=node_defaults["num_threads"],
        help="onnxruntime threads per inference thread of the node (default: the node's)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=node_defaults["inference_workers"],
        help="inference threads of the node (its inference_workers; default: the node's)",
    )
    parser.add_argument(
        "--qos",
        default="reliable",
        choices=["reliable", "best_effort"],
        help="image QoS of publisher and node (best effort loses large images in transport)",
    )
    args = parser.parse_args()
    if not args.model:
        from blur_imu_ros.model import default_model_path

        args.model = str(default_model_path())
    if not Path(args.model).is_file():
        raise SystemExit(f"model {args.model} not found; pass --model")
    print(
        f"model {args.model}, {WIDTH}x{HEIGHT} rgb8, {args.frames} frames per rate, {args.disambiguation}, "
        f"estimator {args.estimator}, "
        f"num_threads {args.num_threads} x {args.workers} workers, {args.qos} QoS, {os.cpu_count()} CPUs, "
        f"load {os.getloadavg()[0]:.1f}"
    )
    with tempfile.TemporaryDirectory(prefix="bench_node_log_") as log_dir:
        for rate in args.rates:
            r = run_rate(args, rate, log_dir)
            growth = 100 * (r["rss_end_mib"] / r["rss_100_mib"] - 1)
            print(
                f"input {r['rate']:5.0f} Hz: output {r['output_hz']:5.1f} Hz sustained, {r['estimates']} estimates "
                f"of {r['sent']} sent ({r['received_by_node']:.0f} received, {r['dropped']:.0f} dropped), latency "
                f"p50 {r['p50_ms']:.1f} ms p99 {r['p99_ms']:.1f} ms (first/last quarter p50 "
                f"{r['first_quarter_p50_ms']:.1f}/{r['last_quarter_p50_ms']:.1f} ms), inference "
                f"{r['inference_ms']:.1f} ms, CPU {r['cpu_cores']:.2f} cores, RSS {r['rss_100_mib']:.1f} MiB "
                f"after 100 frames -> {r['rss_end_mib']:.1f} MiB after {r['sent']} ({growth:+.1f} %)",
                flush=True,
            )
            if len(r["rss_series"]) > 1:
                series = ", ".join(f"{k}: {v:.1f}" for k, v in r["rss_series"].items())
                print(f"  RSS (MiB) by frames sent: {series}, {r['sent']}: {r['rss_end_mib']:.1f}", flush=True)


if __name__ == "__main__":
    main()
