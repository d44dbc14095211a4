"""The node as its own process (``python -m blur_imu_ros.ros.node``, the installed launcher) over DDS (test domain).

A recorded bag from test/data is played into the running node at its own rate (raw CDR, recording order) and
the node's outputs are compared with the offline pipeline (VisualImu.push / finish) on the same frames, with
the same ONNX test graph as the model. The player never runs more than two frames ahead of the node's output,
so a machine too busy to keep up slows playback instead of dropping frames.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from node_harness import DOMAIN, Outputs, ros_env, spin_context, stamp_msg, stamp_of, texture, wait_until
from onnx_graphs import pooling_model, save
from rclpy.qos import QoSProfile, ReliabilityPolicy

from blur_imu_ros.bagio import InputBag, stamp_seconds
from blur_imu_ros.decoding import decode_compressed, decode_image, encode_image
from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.messages import stamp_parts
from blur_imu_ros.pipeline import Estimate, PipelineConfig, VisualImu

DATA = Path(__file__).resolve().parent / "data"
ROOT = Path(__file__).resolve().parent.parent
RAW_BAG = DATA / "rotation"
COMPRESSED_BAG = DATA / "rotation_compressed"
QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
OUTPUT_TOPICS = ("imu/data_raw", "twist", "twist_with_covariance")


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    """A contract-meeting ONNX graph (flow and depth pooled from the image), input 96x128 like the bags' 4:3."""
    return save(pooling_model(96, 128, 4), tmp_path_factory.mktemp("model") / "pooling.onnx")


@pytest.fixture(scope="module")
def log_dir(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("ros_log"))


@pytest.fixture(scope="module")
def ros():
    yield from spin_context(DOMAIN)


class NodeProcess:
    """The node in a subprocess; collects its console output."""

    def __init__(self, command: list[str], env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(
            command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_ready(self, timeout: float = 60.0) -> None:
        ok = wait_until(lambda: any("ready:" in line for line in self.lines) or self.proc.poll() is not None, timeout)
        assert ok and self.proc.poll() is None, f"node did not start:\n{self.output}"

    def stop(self, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        self._reader.join(5)
        return rc


def node_command(*ros_args: str) -> list[str]:
    return [sys.executable, "-m", "blur_imu_ros.ros.node", "--ros-args", *ros_args]


def source_env(log_dir: str) -> dict[str, str]:
    env = ros_env(DOMAIN, log_dir)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def params_file(tmp_path: Path, **params) -> Path:
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({"blur_imu_node": {"ros__parameters": params}}))
    return path


class Player:
    """Plays a bag's image and camera_info topics into the node and collects its outputs."""

    def __init__(self, ros, bag: Path, image_topic: str, image_type: str) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu

        context, self.executor = ros
        self.bag, self.image_topic = bag, image_topic
        self.node = rclpy.create_node("bag_player", context=context)
        self.got = Outputs()
        self.node.create_subscription(Imu, "/imu/data_raw", self.got.imu.append, QOS)
        self.node.create_subscription(TwistStamped, "/twist", self.got.twist.append, QOS)
        self.node.create_subscription(
            TwistWithCovarianceStamped, "/twist_with_covariance", self.got.twist_cov.append, QOS
        )
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.got.diagnostics.append, QOS)
        image_class = CompressedImage if image_type.endswith("CompressedImage") else Image
        self.pubs = {
            image_topic: self.node.create_publisher(image_class, image_topic, QOS),
            "/camera/camera_info": self.node.create_publisher(CameraInfo, "/camera/camera_info", QOS),
        }
        self.executor.add_node(self.node)

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()

    def wait_matched(self) -> None:
        for pub in self.pubs.values():
            assert wait_until(lambda pub=pub: pub.get_subscription_count() > 0, 30), "node did not subscribe"
        assert wait_until(lambda: self.node.count_publishers("/twist_with_covariance") > 0, 30)

    def handshake(self, timeout: float = 30.0) -> None:
        """Re-publish the bag's first camera_info until the node reports on /diagnostics intrinsics from it
        and a subscriber on each output topic.

        Both sides have then matched each other's endpoints (discovery finishes on the node's side later
        than on ours when the machine is busy); repeating an identical camera_info changes nothing.
        """
        with InputBag(self.bag) as bag:
            conns = [c for c in bag.reader.connections if c.topic == "/camera/camera_info"]
            first = bytes(next(iter(bag.messages(conns))).raw)

        def ready() -> bool:
            for array in list(self.got.diagnostics):
                values = {kv.key: kv.value for kv in array.status[0].values}
                outputs = [values.get(f"subscribers /{t}", "0") for t in OUTPUT_TOPICS]
                if values.get("intrinsics") == "camera_info" and all(int(n) >= 1 for n in outputs):
                    return True
            self.pubs["/camera/camera_info"].publish(first)
            return False

        assert wait_until(ready, timeout, period=0.1), "the node never received camera_info"

    def play(self) -> int:
        """Publish the bag at its recording rate; returns the number of images."""
        images = 0
        with InputBag(self.bag) as bag:
            conns = [c for c in bag.reader.connections if c.topic in self.pubs]
            start_wall, start_rec = time.monotonic(), None
            for message in bag.messages(conns):
                start_rec = message.recorded_ns if start_rec is None else start_rec
                time.sleep(max(0.0, start_wall + (message.recorded_ns - start_rec) * 1e-9 - time.monotonic()))
                if message.topic == self.image_topic:
                    # Frame n once frame n-2's estimate is out: three_frame publishes it when frame n-1 enters
                    # the ring buffer, by then taken for inference, so frame n cannot supersede it however
                    # slowly a loaded machine infers (the node would rightly drop it: one estimate per frame
                    # needs a node that keeps up). The stream's first estimate leaves with the second, when
                    # frame 2 enters: frame 2 waits for nothing.
                    wait_until(lambda n=images: len(self.got.twist_cov) >= (n - 1 if n > 2 else 0), 10)
                    images += 1
                self.pubs[message.topic].publish(bytes(message.raw))
        return images


def offline(bag_path: Path, image_topic: str, model: Path, decode, **config) -> list[Estimate]:
    """VisualImu.push / finish over the bag's frames (intrinsics from the latest camera_info)."""
    with InputBag(bag_path) as bag:
        conns = [c for c in bag.reader.connections if c.topic in (image_topic, "/camera/camera_info")]
        cfg = PipelineConfig(
            exposure_time=bag.exposure_time(), exposure_stamp=bag.exposure_stamp() or "start", **config
        )
        vimu = VisualImu(config=cfg, model_path=model, num_threads=2)
        out: list[Estimate] = []
        pending = []  # images before the first camera_info, as the node holds them
        intrinsics = None
        for message in bag.messages(conns):
            msg = bag.deserialize(message)
            if message.topic != image_topic:
                intrinsics = Intrinsics.from_k(list(msg.k))
                for rgb, stamp in pending:
                    out += vimu.push(rgb, stamp, intrinsics)
                pending = []
            elif intrinsics is None:
                pending = [(decode(msg), stamp_seconds(msg))]
            else:
                out += vimu.push(decode(msg), stamp_seconds(msg), intrinsics)
        return out + vimu.finish()


def vec(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def run_bag(
    ros, tmp_path, log_dir, model_file, bag: Path, image_topic: str, image_type: str, transport: str, **extra
) -> tuple[Outputs, NodeProcess, int]:
    with InputBag(bag) as b:
        tau = b.exposure_time()
    params = params_file(
        tmp_path,
        model_path=str(model_file),
        exposure_time=tau,
        qos_reliability="reliable",
        image_transport=transport,
        num_threads=2,
        diagnostic_period=0.2,
        **extra,
    )
    remap = "image" if transport == "raw" else "image/compressed"
    node = NodeProcess(
        node_command(
            "--params-file", str(params), "-r", f"{remap}:={image_topic}", "-r", "camera_info:=/camera/camera_info"
        ),
        source_env(log_dir),
    )
    player = Player(ros, bag, image_topic, image_type)
    try:
        node.wait_ready()
        player.wait_matched()
        player.handshake()
        images = player.play()
        # the last estimate comes after the stream idles for max_frame_gap
        assert wait_until(lambda: len(player.got.twist_cov) >= images, 15), (
            len(player.got.twist_cov),
            images,
            node.output,
        )
        assert wait_until(lambda: len(player.got.imu) == len(player.got.twist) == len(player.got.twist_cov), 5)
        time.sleep(0.3)  # nothing more may come
    except BaseException:
        node.stop(signal.SIGKILL)
        raise
    finally:
        player.close()
    return player.got, node, images


def compare(got: Outputs, expected: list[Estimate], rtol: float, atol: float) -> None:
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in got.twist_cov] == [
        stamp_parts(e.stamp) for e in expected
    ]
    for imu, twist, cov, est in zip(got.imu, got.twist, got.twist_cov, expected, strict=True):
        np.testing.assert_allclose(vec(imu.angular_velocity), est.angular_velocity, rtol=rtol, atol=atol)
        np.testing.assert_allclose(vec(cov.twist.twist.linear), est.linear_velocity, rtol=rtol, atol=atol)
        np.testing.assert_allclose(vec(twist.twist.angular), est.angular_velocity, rtol=rtol, atol=atol)
        full = np.array(cov.twist.covariance).reshape(6, 6)
        np.testing.assert_allclose(full, est.covariance, rtol=rtol, atol=atol**2)


def check_conventions(got: Outputs, tau: float, image_stamps: list[float]) -> None:
    for imu, twist, cov, image_stamp in zip(got.imu, got.twist, got.twist_cov, image_stamps, strict=True):
        for msg in (imu, twist, cov):
            assert msg.header.frame_id == "camera_optical_frame"
            # mid-exposure; stamps are float seconds in the core: 0.24 us resolution at today's epoch
            assert stamp_of(msg) == pytest.approx(image_stamp + tau / 2, abs=1e-6)
        assert imu.orientation_covariance[0] == -1 and imu.linear_acceleration_covariance[0] == -1
        full = np.array(cov.twist.covariance).reshape(6, 6)
        np.testing.assert_allclose(full, full.T, atol=1e-15)
        assert np.linalg.eigvalsh(full).min() > 0
        np.testing.assert_array_equal(full[3:, 3:].ravel(), imu.angular_velocity_covariance)


def _bag_image_stamps(bag_path: Path, topic: str) -> list[float]:
    with InputBag(bag_path) as bag:
        conns = [c for c in bag.reader.connections if c.topic == topic]
        return [stamp_seconds(bag.deserialize(m)) for m in bag.messages(conns)]


@pytest.mark.skipif(not RAW_BAG.is_dir(), reason="test/data/rotation not recorded (test/data/make_bags.sh)")
@pytest.mark.parametrize("executor", ["events", "single_threaded"])
def test_recorded_bag_gives_the_offline_pipelines_estimates_one_per_frame(
    ros, tmp_path, log_dir, model_file, executor
) -> None:
    topic = "/camera/image_raw"
    got, node, images = run_bag(
        ros, tmp_path, log_dir, model_file, RAW_BAG, topic, "sensor_msgs/msg/Image", "raw", executor=executor
    )
    rc = node.stop(signal.SIGINT)
    assert rc == 0, node.output
    assert "Traceback" not in node.output
    expected = offline(RAW_BAG, topic, model_file, decode_image)
    assert len(got.twist_cov) == images == len(expected) == 12  # one estimate per frame
    compare(got, expected, rtol=1e-6, atol=1e-9)
    with InputBag(RAW_BAG) as bag:
        check_conventions(got, bag.exposure_time(), _bag_image_stamps(RAW_BAG, topic))
    last = [a.status[0] for a in got.diagnostics if a.status[0].name == "blur_imu_node: visual IMU"]
    assert last, "no diagnostics from the node"
    values = {kv.key: kv.value for kv in last[-1].values}
    assert values["frames received"] == "12" and values["dropped frames"] == "0" and values["rejected frames"] == "0"
    assert values["executor"].startswith(f"{executor} (")
    assert "has no rclpy.experimental.EventsExecutor" not in node.output, node.output  # this rclpy has it


@pytest.mark.skipif(not (COMPRESSED_BAG.is_dir() and RAW_BAG.is_dir()), reason="test/data/rotation* not recorded")
def test_compressed_bag_gives_the_same_estimates_within_jpeg_tolerance(ros, tmp_path, log_dir, model_file) -> None:
    topic = "/camera/image_raw/compressed"
    got, node, images = run_bag(
        ros, tmp_path, log_dir, model_file, COMPRESSED_BAG, topic, "sensor_msgs/msg/CompressedImage", "compressed"
    )
    rc = node.stop(signal.SIGTERM)
    assert rc == 0, node.output
    assert len(got.twist_cov) == images == 12
    compare(got, offline(COMPRESSED_BAG, topic, model_file, decode_compressed), rtol=1e-6, atol=1e-9)
    raw = offline(RAW_BAG, "/camera/image_raw", model_file, decode_image)
    angular = np.array([vec(m.angular_velocity) for m in got.imu])
    raw_angular = np.array([e.angular_velocity for e in raw])
    scale = np.abs(raw_angular).max()
    assert np.abs(angular - raw_angular).max() < JPEG_TOLERANCE * scale
    assert np.all(np.einsum("ij,ij->i", angular, raw_angular) > 0)  # the same direction of motion in every frame


JPEG_TOLERANCE = 0.1  # of the largest angular rate (4 % measured with this graph): JPEG changes what the network sees


def test_missing_or_invalid_model_ends_the_node_with_one_clear_line(tmp_path, log_dir) -> None:
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"not an onnx file")
    for path, text in [
        (tmp_path / "missing.onnx", "not found"),
        (broken, "could not load"),
        (tmp_path, "is a directory (it holds broken.onnx); set model_path to the .onnx file itself"),
    ]:
        out = subprocess.run(
            node_command("-p", f"model_path:={path}"),
            env=source_env(log_dir),
            capture_output=True,
            text=True,
            timeout=60,
        )
        lines = [line for line in (out.stdout + out.stderr).splitlines() if line.strip()]
        assert out.returncode != 0
        assert len(lines) == 1 and "cannot start" in lines[0] and text in lines[0] and str(path) in lines[0], lines


def test_invalid_parameter_ends_the_node_naming_it(tmp_path, log_dir, model_file) -> None:
    out = subprocess.run(
        node_command("-p", f"model_path:={model_file}", "-p", "disambiguation:=sometimes"),
        env=source_env(log_dir),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode != 0 and "disambiguation" in out.stderr and "Traceback" not in out.stderr


def _one_line_failure(args: list[str], log_dir: str) -> str:
    """Start the node with ``args``; it must end with exit status 1 and one 'cannot start:' line, returned."""
    out = subprocess.run(node_command(*args), env=source_env(log_dir), capture_output=True, text=True, timeout=60)
    lines = [line for line in (out.stdout + out.stderr).splitlines() if line.strip()]
    assert out.returncode == 1 and len(lines) == 1 and "cannot start: " in lines[0], (out.returncode, lines)
    return lines[0]


@pytest.mark.parametrize("where", ["params_file", "command_line"])
@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("output_frame_rotation", "output_frame_rotation=[]: give [0.0, 0.0, 0.0, 1.0]"),
        ("providers", "providers is empty; list at least CPUExecutionProvider"),
    ],
)
def test_an_empty_list_parameter_ends_the_node_with_one_line(tmp_path, log_dir, model_file, where, name, text) -> None:
    if where == "params_file":
        path = tmp_path / "params.yaml"
        path.write_text(f"blur_imu_node:\n  ros__parameters:\n    {name}: []\n")
        args = ["--params-file", str(path)]
    else:
        args = ["-p", f"{name}:=[]"]
    assert text in _one_line_failure([*args, "-p", f"model_path:={model_file}"], log_dir)


def test_a_missing_or_broken_params_file_ends_the_node_with_one_line(tmp_path, log_dir) -> None:
    missing = tmp_path / "missing.yaml"
    assert f"--params-file {missing}: no such file" in _one_line_failure(["--params-file", str(missing)], log_dir)
    broken = tmp_path / "broken.yaml"
    broken.write_text("blur_imu_node:\n  ros__parameters:\n    [border_crop: 0.1\n")
    line = _one_line_failure(["--params-file", str(broken)], log_dir)
    assert f"--params-file {broken} is not a valid ROS 2 parameter file" in line


def test_a_parameter_the_node_does_not_have_is_warned_about(tmp_path, log_dir, model_file) -> None:
    params = params_file(tmp_path, model_path=str(model_file), borde_crop=0.1)
    node = NodeProcess(node_command("--params-file", str(params)), source_env(log_dir))
    try:
        node.wait_ready()
    finally:
        rc = node.stop(signal.SIGINT)
    assert rc == 0, node.output
    assert (
        "borde_crop is not a parameter of blur_imu_node: its value is ignored; did you mean border_crop?" in node.output
    )


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_while_frames_arrive_at_60_hz_stops_the_node_cleanly(ros, log_dir, sig) -> None:
    from geometry_msgs.msg import TwistWithCovarianceStamped
    from sensor_msgs.msg import Image

    # the shipped model, debug images and three inference threads: results in flight at any instant (the old
    # shutdown, rclpy's signal handler ending the context first, logged publish errors in 3 of 3 runs so)
    params = {"qos_reliability": "reliable", "fx": 100.0, "fy": 100.0, "publish_debug": True, "inference_workers": 3}
    args = [arg for k, v in params.items() for arg in ("-p", f"{k}:={v}")]
    node = NodeProcess(node_command(*args, "-r", "__ns:=/load"), source_env(log_dir))
    context, executor = ros
    camera = rclpy.create_node("camera", context=context, namespace="/load")
    publisher = camera.create_publisher(Image, "image", QOS)
    estimates: list = []
    camera.create_subscription(TwistWithCovarianceStamped, "twist_with_covariance", estimates.append, QOS)
    executor.add_node(camera)
    frames = [Image(**encode_image(texture(i), "rgb8")) for i in range(4)]
    stop = threading.Event()

    def stream() -> None:
        k = 0
        while not stop.wait(1 / 60):
            frames[k % 4].header.stamp = stamp_msg(100.0 + k / 60)
            publisher.publish(frames[k % 4])
            k += 1

    streamer = threading.Thread(target=stream, daemon=True)
    try:
        node.wait_ready()
        streamer.start()
        assert wait_until(lambda: len(estimates) >= 10, 30), node.output
        rc = node.stop(sig)  # the camera keeps publishing
    except BaseException:
        node.stop(signal.SIGKILL)
        raise
    finally:
        stop.set()
        if streamer.is_alive():
            streamer.join(5)
        executor.remove_node(camera)
        camera.destroy_node()
    assert rc == 0, node.output
    assert "[ERROR]" not in node.output and "Traceback" not in node.output, node.output


def _installed_launcher() -> Path:
    return Path(sys.prefix) / "lib/blur_imu_ros/node"


@pytest.mark.skipif(
    not _installed_launcher().is_file(), reason="blur_imu_ros is not installed in this venv (run `make install`)"
)
def test_installed_launcher_starts_the_node_with_only_ament_prefix_path(ros, tmp_path, log_dir, model_file) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    # the shell environment of a fresh terminal: no PATH, PYTHONPATH or LD_LIBRARY_PATH, only the ament prefix
    # (plus the test's DDS isolation: this machine only, a test domain, a temporary log folder)
    env = {
        "AMENT_PREFIX_PATH": sys.prefix,
        "ROS_DOMAIN_ID": str(DOMAIN),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_LOG_DIR": log_dir,
    }
    node = NodeProcess(
        [
            "/bin/sh",
            "-c",
            f'exec "{_installed_launcher()}" --ros-args -p model_path:={model_file} -r __node:=installed_node',
        ],
        env,
    )
    context, executor = ros
    listener = rclpy.create_node("diagnostics_listener", context=context)
    statuses = []
    listener.create_subscription(DiagnosticArray, "/diagnostics", lambda m: statuses.extend(m.status), QOS)
    executor.add_node(listener)
    try:
        node.wait_ready()
        assert wait_until(lambda: any(s.name.startswith("installed_node") for s in statuses), 20), node.output
    finally:
        executor.remove_node(listener)
        listener.destroy_node()
        rc = node.stop(signal.SIGINT)
    assert rc == 0, node.output
