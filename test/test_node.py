"""The node in this process over real DDS (the test domain): outputs, bad inputs, flooding, parameters, debug images.

The node runs around a KnownMotionModel (exact flow of a known motion), so every estimate must equal +-(v, w);
the sign depends on the direction check, which the random test textures cannot decide.
"""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest
from node_harness import (
    DEPTH,
    DOMAIN,
    IMAGE_SIZE,
    INTRINSICS,
    OMEGA,
    STRIDE,
    TAU,
    VELOCITY,
    KnownMotionModel,
    Probe,
    camera_info_msg,
    image_msg,
    spin_context,
    stamp_msg,
    stamp_of,
    status_values,
    texture,
    wait_until,
)
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import CompressedImage, Image, Imu

from blur_imu_ros import decoding
from blur_imu_ros.ros.node import BlurImuNode, StartupError

T0 = 200.0  # s, stamp of the first test frame
DT = 0.033  # s between test frames


@pytest.fixture(scope="module")
def ros():
    yield from spin_context(DOMAIN)


class Rig:
    """The node under test and a tester node in a namespace of their own."""

    count = 0

    def __init__(self, ros, model=None, compressed: bool = False, **params) -> None:
        context, self.executor = ros
        Rig.count += 1
        namespace = f"/t{Rig.count}"
        self.model = model or KnownMotionModel()
        # estimator "blur": the known-motion model's flow is the frames' whole motion (the test textures do
        # not move with it, so a registration would contradict it)
        overrides = {
            "exposure_time": TAU,
            "qos_reliability": "reliable",
            "max_frame_gap": 0.3,
            "diagnostic_period": 0.1,
            "estimator": "blur",
            **params,
        }
        self.node = BlurImuNode(
            model=self.model,
            context=context,
            namespace=namespace,
            parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()],
        )
        self.tester = Probe(context, "tester", namespace)
        self.executor.add_node(self.node)
        self.executor.add_node(self.tester.node)
        self.out = self.tester.out
        self.image_pub = self.tester.compressed if compressed else self.tester.image
        self.tester.wait_matched(self.image_pub)
        self.tester.wait_matched(self.tester.camera_info)
        assert wait_until(lambda: self.tester.node.count_publishers("imu/data_raw") > 0)
        self.sent = 0

    def close(self) -> None:
        for n in (self.node, self.tester.node):
            self.executor.remove_node(n)
            n.destroy_node()

    def camera_info(self, **kwargs) -> None:
        before = self.node.intake.intrinsics.latest
        self.tester.camera_info.publish(camera_info_msg(**kwargs))
        assert wait_until(lambda: self.node.intake.intrinsics.latest is not before)

    def frame(self, i: int, stamp: float | None = None, settle: bool = True, **kwargs) -> float:
        """Publish test frame i (stamp T0 + i*DT unless given); returns its stamp.

        With ``settle``, wait until the node has received it and the worker is idle again (no drops).
        """
        stamp = T0 + DT * i if stamp is None else stamp
        self.image_pub.publish(image_msg(texture(i), stamp, **kwargs))
        self.sent += 1
        if settle:
            self.settle()
        return stamp

    def settle(self) -> None:
        assert wait_until(lambda: self.node.monitor.images >= self.sent), "the node did not receive the image"
        assert self.node.worker.wait_idle(10)

    def estimate_at(self, image_stamp: float, timeout: float = 10.0):
        """The Imu message of the frame stamped ``image_stamp`` (waits for it)."""
        target = image_stamp + self.node.settings.config.stamp_to_middle

        def find():
            return next((m for m in list(self.out.imu) if abs(stamp_of(m) - target) < 1e-6), None)

        assert wait_until(lambda: find() is not None, timeout), f"no estimate for the frame stamped {image_stamp}"
        return find()


@pytest.fixture
def rig(ros):
    made: list[Rig] = []

    def build(**kwargs) -> Rig:
        made.append(Rig(ros, **kwargs))
        return made[-1]

    yield build
    for r in made:
        r.close()


def vec(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def up_to_sign(actual: np.ndarray, expected: np.ndarray, atol: float = 1e-3) -> int:
    """+1 or -1 when actual == +-expected within atol, else fail."""
    for sign in (1, -1):
        if np.allclose(actual, sign * expected, atol=atol):
            return sign
    raise AssertionError(f"{actual} is not +-{expected}")


def assert_spd(matrix: np.ndarray) -> None:
    np.testing.assert_allclose(matrix, matrix.T, atol=1e-12)
    assert np.linalg.eigvalsh(matrix).min() > 0


# ------------------------------------------------------------------ outputs
def test_estimates_follow_rep145_one_per_frame_at_mid_exposure(rig) -> None:
    r = rig(ambiguity_threshold=0.0, image_timeout=0.3)
    assert wait_until(lambda: r.tester.last_status() is not None and r.tester.last_status().level == b"\x02")
    assert r.tester.last_status().message == "no image received yet"  # ERROR after image_timeout without images
    r.camera_info()
    stamps = []
    for i in range(6):
        stamps.append(r.frame(i))
        time.sleep(DT)
    assert wait_until(lambda: len(r.out.imu) == 6 and len(r.out.twist_cov) == 6, 10)  # the last after the stream idles
    assert [stamp_of(m) for m in r.out.imu] == pytest.approx([s + TAU / 2 for s in stamps], abs=1e-9)
    for imu, twist, cov in zip(r.out.imu, r.out.twist, r.out.twist_cov, strict=True):
        assert imu.header.frame_id == twist.header.frame_id == cov.header.frame_id == "camera_optical_frame"
        assert imu.header.stamp == twist.header.stamp == cov.header.stamp
        assert imu.orientation_covariance[0] == -1 and imu.linear_acceleration_covariance[0] == -1
        sign = up_to_sign(vec(imu.angular_velocity), OMEGA)
        assert up_to_sign(vec(cov.twist.twist.linear), VELOCITY) == sign  # one sign for the whole motion
        np.testing.assert_array_equal(vec(twist.twist.angular), vec(imu.angular_velocity))
        np.testing.assert_array_equal(vec(cov.twist.twist.angular), vec(imu.angular_velocity))
        full = np.array(cov.twist.covariance).reshape(6, 6)
        assert_spd(full)
        assert_spd(np.array(imu.angular_velocity_covariance).reshape(3, 3))
        np.testing.assert_array_equal(full[3:, 3:].ravel(), imu.angular_velocity_covariance)
    statuses = [a.status[0] for a in r.out.diagnostics]
    assert any(s.level == b"\x00" and s.message.startswith("estimating at") for s in statuses)  # OK, no ambiguity
    assert wait_until(lambda: status_values(r.tester.last_status())["estimates published"] == "6")
    values = status_values(r.tester.last_status())
    assert values["estimates published"] == "6" and values["frames received"] == "6"
    assert values["dropped frames"] == "0" and values["intrinsics"] == "camera_info"
    assert values["inference threads"] == "2 x 1 onnxruntime thread(s)"  # the defaults: one per core of two
    assert values["opencv threads"] == "1"  # opencv_threads: the inference threads keep the cores busy
    assert values["lens distortion"] == "none: camera_info distortion_model plumb_bob with zero D"
    assert values["readout time (s)"] == "0.0"


def test_compressed_input_gives_the_same_estimates_and_survives_corrupt_data(rig) -> None:
    r = rig(compressed=True, image_transport="compressed", disambiguation="previous_only", fx=100.0, fy=100.0)
    for i in range(3):
        _, jpeg = cv2.imencode(".jpg", cv2.cvtColor(texture(i), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
        msg = CompressedImage(format="jpeg", data=jpeg.tobytes())
        msg.header.stamp = stamp_msg(T0 + DT * i)
        msg.header.frame_id = "cam"
        if i == 1:
            bad = CompressedImage(format="jpeg", data=b"\xff\xd8 not a jpeg")
            bad.header.stamp = stamp_msg(T0 + DT * i - 0.01)
            r.image_pub.publish(bad)
            r.sent += 1
        r.image_pub.publish(msg)
        r.sent += 1
        r.settle()
        up_to_sign(vec(r.estimate_at(T0 + DT * i).angular_velocity), OMEGA)
    assert r.node.monitor.rejected == {"decode_failed": 1}
    assert r.out.imu[0].header.frame_id == "cam"


def test_a_compressed_image_announcing_20000x20000_is_rejected_from_its_header(rig, monkeypatch) -> None:
    decoded = []
    real_imdecode = cv2.imdecode
    monkeypatch.setattr(decoding.cv2, "imdecode", lambda *a: decoded.append(1) or real_imdecode(*a))
    r = rig(compressed=True, image_transport="compressed", disambiguation="previous_only", fx=100.0, fy=100.0)
    _, small = cv2.imencode(".jpg", np.zeros((16, 16, 3), np.uint8))
    sof = small.tobytes().index(b"\xff\xc0")
    huge = small.tobytes()[: sof + 5] + (20000).to_bytes(2, "big") * 2 + small.tobytes()[sof + 9 :]
    bad = CompressedImage(format="jpeg", data=huge)
    bad.header.stamp = stamp_msg(T0)
    r.image_pub.publish(bad)
    _, jpeg = cv2.imencode(".jpg", cv2.cvtColor(texture(1), cv2.COLOR_RGB2BGR))
    good = CompressedImage(format="jpeg", data=jpeg.tobytes())
    good.header.stamp = stamp_msg(T0 + DT)
    r.image_pub.publish(good)
    r.sent += 2
    r.settle()
    up_to_sign(vec(r.estimate_at(T0 + DT).angular_velocity), OMEGA)
    assert r.node.monitor.rejected == {"too_large": 1}
    assert "20000x20000 = 400000000 pixels (from its header)" in r.node.monitor.last_error
    assert decoded == [1]  # the good image only: the huge one was never decoded


def test_frames_closer_together_than_the_exposure_are_estimated_with_one_throttled_warning(rig, capfd) -> None:
    r = rig(disambiguation="previous_only", fx=100.0, fy=100.0)
    stamps = [r.frame(i, T0 + i * TAU / 2) for i in range(3)]
    for stamp in stamps:
        up_to_sign(vec(r.estimate_at(stamp).angular_velocity), OMEGA)
    time.sleep(0.05)
    err = capfd.readouterr().err
    assert err.count("ms apart are closer than exposure_time 10.000 ms") == 1, err  # two intervals, one line


def test_a_border_crop_the_model_grid_cannot_take_stops_the_start(ros) -> None:
    context, _ = ros
    with pytest.raises(StartupError, match=r"invalid parameter: border_crop=0.499 .* lower border_crop to at most"):
        BlurImuNode(
            model=KnownMotionModel(),
            context=context,
            namespace="/border_crop",
            parameter_overrides=[Parameter("border_crop", value=0.499)],
        )


# -------------------------------------------------------------- bad inputs
def _raw(rgb: np.ndarray, stamp: float, **fields) -> Image:
    msg = image_msg(rgb, stamp)
    for key, value in fields.items():
        setattr(msg, key, value)
    return msg


BAD_INPUTS = [
    # (case, reason counted, text of the log line)
    ("no_intrinsics", "no_intrinsics", "no intrinsics for the 128x96 image"),
    ("encoding", "unsupported_encoding", "unsupported image encoding 'yuv420'"),
    ("truncated", "data_size", "image data has"),
    ("zero_size", "empty_image", "image is empty"),
    ("too_large", "too_large", "exceeds max_image_pixels=20000"),
    ("camera_info_size", "camera_info_size", "but camera_info on"),
    ("nan_intrinsics", "bad_intrinsics", "not finite"),
    ("distortion_model", "unsupported_distortion", "'fisheye624' is not supported (supported: plumb_bob"),
    ("repeated_stamp", "stamp_repeated", "repeats the previous image's"),
    ("backwards_stamp", "stamp_backwards", "older than the previous image's"),
    ("nan_model_output", "model_output", "NaN or Inf"),
    ("few_points", "too_few_points", "only 3 usable flow/depth pixels"),
    ("gap", None, "exceeds max_frame_gap"),
]


@pytest.fixture(scope="module")
def bad_rig(ros):
    r = Rig(ros, disambiguation="previous_only", max_image_pixels=20000, max_frame_gap=1.0)
    r.last_stamp = T0
    yield r
    r.close()


@pytest.mark.parametrize(("case", "reason", "log_text"), BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_is_skipped_logged_counted_and_the_next_frame_estimated(
    bad_rig, capfd, case, reason, log_text
) -> None:
    r = bad_rig
    before = dict(r.node.monitor.rejected)
    resets = r.node.monitor.stream_resets
    before_images = r.node.monitor.images
    rgb = texture(1)
    stamp = r.last_stamp + DT
    pub = r.image_pub.publish
    if case == "no_intrinsics":  # the first image waits for camera_info; a second one pushes it out
        pub(image_msg(rgb, stamp))
        pub(image_msg(rgb, stamp + DT))
    elif case == "encoding":
        pub(_raw(rgb, stamp, encoding="yuv420"))
    elif case == "truncated":
        msg = image_msg(rgb, stamp)
        msg.data = bytes(msg.data)[:-100]
        pub(msg)
    elif case == "zero_size":
        pub(Image(height=0, width=0, encoding="rgb8", step=0))
    elif case == "too_large":
        pub(image_msg(texture(1, (160, 200)), stamp))
    elif case == "camera_info_size":
        r.camera_info(size=(480, 640))
        pub(image_msg(rgb, stamp))
    elif case == "nan_intrinsics":
        r.camera_info(k=[float("nan"), 0.0, 63.5, 0.0, 100.0, 47.5, 0.0, 0.0, 1.0])
        pub(image_msg(rgb, stamp))
    elif case == "distortion_model":
        r.camera_info(distortion_model="fisheye624", d=[0.1] * 6)
        pub(image_msg(rgb, stamp))
    elif case == "repeated_stamp":
        pub(image_msg(rgb, r.last_stamp))
    elif case == "backwards_stamp":
        pub(image_msg(rgb, r.last_stamp - 0.01))
    elif case == "nan_model_output":
        r.model.nan_next = True
        pub(image_msg(rgb, stamp))
        stamp += DT
    elif case == "few_points":
        r.model.few_next = True
        pub(image_msg(rgb, stamp))
        stamp += DT
    elif case == "gap":
        stamp += 5.0
    r.sent = before_images + {"gap": 0, "no_intrinsics": 2}.get(case, 1)  # the bad messages
    if reason is not None:
        assert wait_until(lambda: r.node.monitor.rejected[reason] == before.get(reason, 0) + 1), r.node.monitor.rejected
        assert r.node.monitor.last_error.startswith(reason)
    if case in ("no_intrinsics", "camera_info_size", "nan_intrinsics", "distortion_model"):
        r.camera_info()  # a good camera_info again
    if case == "no_intrinsics":
        up_to_sign(vec(r.estimate_at(stamp + DT).angular_velocity), OMEGA)  # the image that waited
        stamp += 2 * DT
    r.frame(2, stamp)  # a good frame
    imu = r.estimate_at(stamp)
    up_to_sign(vec(imu.angular_velocity), OMEGA)
    r.last_stamp = stamp
    after = dict(r.node.monitor.rejected)
    expected = dict(before)
    if reason is not None:
        expected[reason] = expected.get(reason, 0) + 1
    assert after == expected  # nothing else rejected
    if case == "gap":
        assert r.node.monitor.stream_resets == resets + 1
    time.sleep(0.05)
    assert log_text in capfd.readouterr().err


def test_bad_inputs_are_reported_on_diagnostics(bad_rig) -> None:
    r = bad_rig
    assert r.node.monitor.images > 0, "run after the bad-input cases"
    n = len(r.out.diagnostics)
    assert wait_until(lambda: len(r.out.diagnostics) > n)
    values = status_values(r.tester.last_status())
    for _, reason, _ in BAD_INPUTS:
        if reason is not None and reason in r.node.monitor.rejected:
            assert values[f"rejected: {reason}"] == str(r.node.monitor.rejected[reason])
    assert int(values["rejected frames"]) == sum(r.node.monitor.rejected.values())
    assert values["stream resets"] == str(r.node.monitor.stream_resets)


# ------------------------------------------------------------------ flood
def test_flood_at_four_times_the_throughput_drops_frames_and_keeps_latency_bounded(rig) -> None:
    delay = 0.04  # s per inference: the node manages about 25 Hz with one inference thread
    r = rig(model=KnownMotionModel(delay=delay), inference_workers=1)
    r.camera_info()
    client = AsyncParameterClient(r.tester.node, r.node.get_fully_qualified_name())
    assert client.wait_for_services(10)
    received_at: list[tuple[int, int]] = []  # (frames sent when an estimate arrived, its frame number)
    r.tester.node.create_subscription(
        Imu, "imu/data_raw", lambda m: received_at.append((r.sent, round((stamp_of(m) - TAU / 2 - T0) / DT))), 50
    )
    frames = 150
    period = delay / 4
    start = time.monotonic()
    answer = None
    for i in range(frames):
        r.frame(i, settle=False)
        if i == frames // 2:
            answer = client.get_parameters(["exposure_time"])
        time.sleep(max(0.0, start + (i + 1) * period - time.monotonic()))
    assert wait_until(lambda: answer.done(), 10), "the node did not answer a parameter request during the flood"
    assert answer.result().values[0].double_value == TAU
    assert r.node.worker.wait_idle(10)
    stats = r.node.worker.stats
    images = r.node.monitor.images
    assert wait_until(lambda: len(r.out.imu) == stats.inferred, 5)  # the last one after the stream idles
    # reliable QoS: most frames reach the node (a KEEP_LAST history still overwrites some when a loaded
    # machine starves the executor thread)
    assert images >= frames * 0.6
    assert stats.submitted == images and stats.inferred + stats.dropped + stats.failed == images
    assert stats.dropped > images / 2, stats
    assert r.node.monitor.dropped == stats.dropped
    assert stats.max_pick_lag == 0  # always the newest frame
    # Frames between the one in inference and the newest: about 4 (up to ~20 when a loaded machine slows the
    # inference); a queue would hold ~110.
    assert stats.peak_backlog <= 30, stats
    lags = [sent - number - 1 for sent, number in received_at]
    assert max(lags[:-1]) <= 30, lags  # estimates trail the camera by a bounded number of frames
    warned = [s for s in (a.status[0] for a in r.out.diagnostics) if "frames dropped" in s.message]
    assert warned and all(s.level == b"\x01" for s in warned)


# -------------------------------------------------------------- parameters
def test_parameter_change_takes_effect_on_the_next_frame_and_bad_values_are_rejected(rig) -> None:
    r = rig(disambiguation="previous_only", linear_velocity_prior=0.0, angular_velocity_prior=0.0)  # v = x / tau
    r.camera_info()
    client = AsyncParameterClient(r.tester.node, r.node.get_fully_qualified_name())
    assert client.wait_for_services(10)

    def set_params(*typed: Parameter, **values):
        future = client.set_parameters([*typed, *(Parameter(k, value=v) for k, v in values.items())])
        assert wait_until(future.done, 10)
        return future.result().results

    first = r.estimate_at(r.frame(0))
    (result,) = set_params(exposure_time=2 * TAU)
    assert result.successful
    second = r.estimate_at(r.frame(1))  # stamped at image stamp + the new tau / 2
    np.testing.assert_allclose(np.abs(vec(second.angular_velocity)), np.abs(vec(first.angular_velocity)) / 2, rtol=1e-9)
    for values, text in [
        ({"exposure_time": 5.0}, "exposure_time"),
        ({"exposure_time": 0.0}, "exposure_time"),
        ({"disambiguation": "sometimes"}, "disambiguation"),
        ({"output_frame_rotation": [1.0, 2.0]}, "output_frame_rotation"),
        ({"border_crop": 0.499}, "border_crop=0.499 with sample_stride=1 leaves 0 of the 12x16 flow grid points"),
        ({"model_path": "/other.onnx"}, "read-only"),
    ]:
        (result,) = set_params(**values)
        assert not result.successful and text in result.reason, (values, result.reason)
    (result,) = set_params(Parameter("output_frame_rotation", Parameter.Type.DOUBLE_ARRAY, []))  # typed empty list
    assert not result.successful and "output_frame_rotation=[]: give [0.0, 0.0, 0.0, 1.0]" in result.reason
    assert r.node.settings.config.exposure_time == 2 * TAU
    optical_to_body = [0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0]  # REP 103: x forward, y left, z up
    assert all(res.successful for res in set_params(output_frame_rotation=optical_to_body, frame_id="base_link"))
    rotated = r.estimate_at(r.frame(2))
    assert rotated.header.frame_id == "base_link"
    rot = np.array(optical_to_body).reshape(3, 3)
    up_to_sign(vec(rotated.angular_velocity), rot @ OMEGA / 2)
    cov = np.array(rotated.angular_velocity_covariance).reshape(3, 3)
    assert_spd(cov)
    before = np.array(second.angular_velocity_covariance).reshape(3, 3)
    np.testing.assert_allclose(cov, rot @ before @ rot.T, rtol=1e-6, atol=1e-12)


def test_the_on_set_callback_only_validates_and_the_post_set_callback_applies(rig) -> None:
    r = rig(disambiguation="previous_only")
    before = r.node.settings
    change = [Parameter("exposure_time", value=2 * TAU), Parameter("publish_debug", value=True)]
    assert r.node._on_set_parameters(change).successful
    assert r.node.settings is before and r.node.intake.settings is before and r.node._flow_pub is None
    r.node._on_parameters_set(change)
    assert r.node.settings is r.node.intake.settings and r.node.settings.config.exposure_time == 2 * TAU
    assert r.node.vimu.config.exposure_time == 2 * TAU and r.node._flow_pub is not None


# ------------------------------------------------------------ debug images
def test_debug_images_show_the_network_flow_and_depth(rig) -> None:
    r = rig(publish_debug=True, disambiguation="previous_only")
    r.camera_info()
    r.estimate_at(r.frame(0))
    assert wait_until(lambda: r.out.flow and r.out.depth)
    flow, depth = r.out.flow[0], r.out.depth[0]
    grid = (IMAGE_SIZE[0] // 2 // STRIDE, IMAGE_SIZE[1] // 2 // STRIDE)
    assert (flow.encoding, flow.height, flow.width) == ("rgb8", *grid)
    assert (depth.encoding, depth.height, depth.width) == ("32FC1", *grid)
    np.testing.assert_array_equal(np.frombuffer(bytes(depth.data), "<f4"), np.full(grid[0] * grid[1], DEPTH))
    assert stamp_of(flow) == pytest.approx(T0, abs=1e-9) and flow.header.frame_id == "camera_optical_frame"
    rgb = np.frombuffer(bytes(flow.data), np.uint8).reshape(*grid, 3)
    assert rgb.max() == 255  # brightest at the largest flow


def test_fallback_intrinsics_are_used_without_camera_info(rig) -> None:
    r = rig(fx=INTRINSICS.fx, fy=INTRINSICS.fy, disambiguation="previous_only")
    up_to_sign(vec(r.estimate_at(r.frame(0)).angular_velocity), OMEGA)  # cx, cy = -1: the image centre
    r.camera_info(k=[0.0] * 9)  # uncalibrated camera_info: still the parameters
    up_to_sign(vec(r.estimate_at(r.frame(1)).angular_velocity), OMEGA)
    assert not r.node.monitor.rejected


def test_camera_info_lens_is_undone_and_readout_time_moves_the_stamp(rig) -> None:
    r = rig(readout_time=0.02, disambiguation="previous_only")
    r.camera_info(d=[-0.1, 0.01, 0.0, 0.0, 0.0])
    stamp = r.frame(0)
    imu = r.estimate_at(stamp)
    assert stamp_of(imu) == pytest.approx(stamp + TAU / 2 + 0.01, abs=1e-9)  # the middle row's mid-exposure
    up_to_sign(vec(imu.angular_velocity), OMEGA)

    def lens() -> str:
        status = r.tester.last_status()
        return "" if status is None else status_values(status)["lens distortion"]

    assert wait_until(lambda: lens().startswith("undistorting"))
    assert lens() == "undistorting: plumb_bob (-0.1, 0.01, 0, 0, 0)"
    client = AsyncParameterClient(r.tester.node, r.node.get_fully_qualified_name())
    assert client.wait_for_services(10)
    future = client.set_parameters([Parameter("input_rectified", value=True)])  # image_rect: not undistorted twice
    assert wait_until(future.done, 10) and future.result().results[0].successful
    assert wait_until(lambda: lens().startswith("none: input_rectified is set"))
    up_to_sign(vec(r.estimate_at(r.frame(1)).angular_velocity), OMEGA)
    assert not r.node.monitor.rejected


def test_use_sim_time_measures_latency_on_the_bag_clock(rig) -> None:
    from rosgraph_msgs.msg import Clock

    r = rig(use_sim_time=True, disambiguation="previous_only")
    clock_pub = r.tester.node.create_publisher(Clock, "/clock", 10)
    assert wait_until(lambda: clock_pub.get_subscription_count() > 0)
    r.camera_info()
    for i in range(3):
        clock_pub.publish(Clock(clock=stamp_msg(T0 + DT * i + 0.020)))  # the bag's clock, 20 ms after the image
        assert wait_until(lambda i=i: abs(r.node.get_clock().now().nanoseconds * 1e-9 - (T0 + DT * i + 0.020)) < 1e-6)
        r.estimate_at(r.frame(i))

    def latencies() -> list[float]:
        values = [status_values(a.status[0])["latency p50 (ms)"] for a in list(r.out.diagnostics)]
        return [float(v) for v in values if v != "nan"]

    assert wait_until(lambda: latencies(), 5)
    assert latencies()[-1] == pytest.approx(20.0, abs=1.0)  # image stamp -> publication, on /clock
