"""Real cameras: lens distortion from camera_info, input_rectified, rolling shutter (readout_time).

Recordings (test/data, make_bags.sh): ``distorted`` and ``rolling_shutter`` are the ``rotation_compressed``
recording (seed 101, same scene, motion, exposure and sensor) through a plumb_bob lens (k1 -0.15, k2 0.02)
and through a rolling shutter read out in 30 ms; ``rotation_compressed`` is their pinhole, global-shutter twin.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from test_replay_bags import GroundTruthOracle, ratio

from blur_imu_ros.bagio import InputBag, stamp_seconds
from blur_imu_ros.baselines import visual_odometry
from blur_imu_ros.bench.accuracy import score
from blur_imu_ros.bench.methods import pipeline_run, vo_run
from blur_imu_ros.bench.recordings import load_bag
from blur_imu_ros.decoding import decode_compressed
from blur_imu_ros.inputs import DISTORTION, InputError, IntrinsicsSource
from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.model import ModelMetadata, ModelRunner, default_model_path
from blur_imu_ros.parameters import FallbackIntrinsics
from blur_imu_ros.pipeline import PipelineConfig, VisualImu
from blur_imu_ros.replay import ReplayOptions, replay
from blur_imu_ros.rolling_shutter import network_row_offsets
from blur_imu_ros.synth.cameras import LensCanvas, hat_window_weights
from blur_imu_ros.synth.oracle import rerender
from blur_imu_ros.training.validate import run_pipeline
from blur_imu_ros.undistort import (
    Distortion,
    Undistorter,
    UndistortMap,
    output_scale,
    parse_distortion,
    pinhole_intrinsics,
)

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "test" / "data"
TWIN, DISTORTED, ROLLING = DATA / "rotation_compressed", DATA / "distorted", DATA / "rolling_shutter"
K = Intrinsics(166.4, 166.0, 165.3, 124.9)
NO_FALLBACK = FallbackIntrinsics(0.0, 0.0, -1.0, -1.0)
LENSES = [
    Distortion("plumb_bob", (-0.15, 0.02, 0.001, -0.001, 0.0)),
    Distortion("rational_polynomial", (-0.2, 0.03, 0.0, 0.0, 0.0, 0.05, 0.0, 0.0)),
    Distortion("equidistant", (0.05, -0.01, 0.002, 0.0)),
]


# ------------------------------------------------------------------------ camera_info distortion
def test_parse_distortion_accepts_the_ros_models_and_names_them_for_an_unknown_one() -> None:
    assert parse_distortion("plumb_bob", [0.0] * 5) is None
    assert parse_distortion("", []) is None
    assert parse_distortion("plumb_bob", [-0.1, 0.01, 0, 0]) == Distortion("plumb_bob", (-0.1, 0.01, 0, 0, 0))
    assert parse_distortion("equidistant", [0.1, 0, 0, 0, 0]).coefficients == (0.1, 0, 0, 0)  # trailing zero
    with pytest.raises(ValueError, match=r"plumb_bob, rational_polynomial, equidistant.*input_rectified"):
        parse_distortion("kannala_brandt", [0.1, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="needs 8 coefficients"):
        parse_distortion("rational_polynomial", [0.1, 0.0, 0.0, 0.0, 0.0])


def test_intrinsics_source_undistorts_raw_images_and_takes_p_for_rectified_ones() -> None:
    source = IntrinsicsSource("/cam/camera_info")
    k = [K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1]
    p = [150.0, 0, 160.0, 0, 0, 151.0, 120.0, 0, 0, 0, 1, 0]
    source.update(k, 320, 240, NO_FALLBACK, "plumb_bob", [-0.15, 0.02, 0, 0, 0], p)
    assert source.lens() == Distortion("plumb_bob", (-0.15, 0.02, 0, 0, 0))
    assert source.for_image(320, 240, NO_FALLBACK) == K
    assert source.describe_lens() == "undistorting: plumb_bob (-0.15, 0.02, 0, 0, 0)"
    assert source.lens(rectified=True) is None
    assert source.for_image(320, 240, NO_FALLBACK, rectified=True) == Intrinsics(150.0, 151.0, 160.0, 120.0)
    source.update(k, 320, 240, NO_FALLBACK, "fisheye624", [0.1] * 6, p)
    with pytest.raises(InputError, match=r"fisheye624.*not supported.*/cam/camera_info") as info:
        source.lens()
    assert info.value.reason == DISTORTION
    assert source.describe_lens().startswith("error: camera_info distortion_model 'fisheye624'")
    assert source.lens(rectified=True) is None  # rectified input: D is not used, so it cannot be wrong
    source.update(k, 320, 240, NO_FALLBACK, "plumb_bob", [0.0] * 5, p)
    assert source.lens() is None
    assert source.describe_lens() == "none: camera_info distortion_model plumb_bob with zero D"


def _smooth_texture(height: int, width: int) -> np.ndarray:
    """A smooth (band-limited) float32 RGB image, so that bilinear resampling is nearly exact."""
    rng = np.random.default_rng(5)
    small = rng.uniform(0.0, 1.0, (height // 12 + 2, width // 12 + 2, 3)).astype(np.float32)
    return cv2.GaussianBlur(cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC), (0, 0), 3.0)


@pytest.mark.parametrize("lens", LENSES, ids=[d.model for d in LENSES])
def test_undistortion_inverts_the_renderers_lens(lens: Distortion) -> None:
    """The renderer's lens (undistortPoints per raw pixel) and the node's undistortion (initUndistortRectifyMap)
    are two implementations of one model: raw image -> undistorted must give back the pinhole image."""
    width, height = 320, 240
    canvas = LensCanvas.create(K, lens, width, height)
    pinhole_canvas = _smooth_texture(canvas.height, canvas.width)
    raw = canvas.raw(pinhole_canvas)
    undistorted, intrinsics, used = Undistorter()(raw, K, lens)
    assert used is not None and intrinsics == K  # barrel lenses: every pinhole pixel has a source, K is kept
    expected = canvas.pinhole(pinhole_canvas, height, width)
    err = np.abs(undistorted - expected)[8:-8, 8:-8]
    assert err.mean() < 0.004 and err.max() < 0.05, (err.mean(), err.max())
    assert np.abs(raw - expected).mean() > 5 * err.mean()  # the lens does move the pixels


def test_undistorting_to_a_smaller_pinhole_image_equals_undistorting_then_resizing() -> None:
    k2 = Intrinsics(2 * K.fx, 2 * K.fy, 2 * K.cx + 0.5, 2 * K.cy + 0.5)  # the camera at 640x480
    canvas = LensCanvas.create(k2, LENSES[0], 640, 480)
    raw = canvas.raw(_smooth_texture(canvas.height, canvas.width))
    full, full_k, _ = Undistorter()(raw, k2, LENSES[0])
    half, half_k, m = Undistorter()(raw, k2, LENSES[0], scale=0.5)
    assert half.shape == (240, 320, 3) and m.size == (320, 240) and m.raw_size == (640, 480)
    assert half_k == full_k.scale(0.5, 0.5)
    err = np.abs(half - cv2.resize(full, (320, 240), interpolation=cv2.INTER_AREA))[4:-4, 4:-4]
    assert err.mean() < 0.003, err.mean()
    assert output_scale((480, 640), (224, 320)) == 1.0
    assert output_scale((1440, 1920), (224, 320)) == pytest.approx(1 / 3)  # twice the input's 320 of 1920 columns


def test_pincushion_lens_gets_a_longer_focal_length_so_no_pixel_is_left_without_a_source() -> None:
    lens = Distortion("plumb_bob", (0.1, 0.0, 0.0, 0.0, 0.0))
    new = pinhole_intrinsics(K, lens, 320, 240)
    assert 1.05 < new.fx / K.fx < 1.3 and new.fy / K.fy == pytest.approx(new.fx / K.fx)
    m = UndistortMap.build(K, lens, 320, 240)
    xy = cv2.convertMaps(m.map1, m.map2, cv2.CV_32FC1)
    assert xy[0].min() >= -0.5 and xy[0].max() <= 319.5 and xy[1].min() >= -0.5 and xy[1].max() <= 239.5


def test_undistorter_builds_its_map_once_per_camera() -> None:
    undistort = Undistorter()
    image = np.zeros((240, 320, 3), np.uint8)
    first = undistort(image, K, LENSES[0])[2]
    assert undistort(image, K, LENSES[0])[2] is first
    assert undistort(image, K, LENSES[1])[2] is not first
    assert undistort(image, K, None) == (image, K, None)


# ------------------------------------------------------------------------------- rolling shutter
class _Model:
    metadata = ModelMetadata(input_height=120, input_width=160, mean=(0.5,) * 3, std=(0.25,) * 3, output_stride=4)


def test_rolling_shutter_stamps_the_middle_row_and_gives_each_network_row_its_offset() -> None:
    config = PipelineConfig(exposure_time=0.01, readout_time=0.03)
    assert config.stamp_to_middle == pytest.approx(0.005 + 0.015)
    with pytest.raises(ValueError, match="readout_time must be in"):
        PipelineConfig(readout_time=-0.01).validate()
    vimu = VisualImu(config=config, model=_Model())
    frame = vimu.prepare(np.zeros((240, 320, 3), np.uint8), 100.0, K)
    assert frame.mid_stamp == pytest.approx(100.02) and frame.readout_time == 0.03
    rows = frame.row_offsets
    assert rows.shape == (120,)
    # 320x240 is the input's aspect: input row r is raw row 2r + 0.5, exposed 0.03 * (2r + 0.5) / 240 s after row 0
    np.testing.assert_allclose(rows, 0.03 * ((2 * np.arange(120) + 0.5) / 240 - 0.5))
    # a tall image: the crop keeps its middle 240 rows (from row 120), input row r is raw row 120 + 2r + 0.5
    tall = network_row_offsets(0.03, 480, (480, 320), (120, 160))
    np.testing.assert_allclose(tall, 0.03 * ((120 + 2 * np.arange(120) + 0.5) / 480 - 0.5))
    lens = Undistorter().map_for(K, LENSES[0], 320, 240)  # barrel: the pinhole's top rows sample raw rows lower
    assert network_row_offsets(0.03, 240, (240, 320), (120, 160), lens)[0] > rows[0]
    assert not network_row_offsets(0.0, 240, (240, 320), (120, 160)).any()


def test_rolling_shutter_row_weights_integrate_each_rows_exposure() -> None:
    times = np.linspace(0.0, 0.042, 33)
    starts = 0.03 * np.arange(240) / 240
    w = hat_window_weights(times, starts, 0.012)
    np.testing.assert_allclose(w.sum(axis=0), 1.0, atol=1e-12)
    mean_time = (w * times[:, None]).sum(axis=0)  # linear radiance in time: the window's centre
    np.testing.assert_allclose(mean_time, starts + 0.006, atol=1e-12)


# ---------------------------------------------------------------------------------- recordings
TYPES = {
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/ground_truth/twist": "geometry_msgs/msg/TwistStamped",
    "/camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
}


def _messages(bag: Path, topic: str) -> list:
    with InputBag(bag) as reader:
        return [reader.deserialize(m) for m in reader.messages(reader.connections(topic, (TYPES[topic],), topic))]


def test_recordings_carry_their_lens_and_rolling_shutter() -> None:
    info = _messages(DISTORTED, "/camera/camera_info")[0]
    assert info.distortion_model == "plumb_bob"
    np.testing.assert_allclose(info.d, [-0.15, 0.02, 0, 0, 0])
    seq = yaml.safe_load((ROLLING / "sequence.yaml").read_text())
    assert seq["readout_time"] == 0.03 and seq["distortion"] is None
    opens = [stamp_seconds(m) for m in _messages(ROLLING, "/camera/image_raw/compressed")]
    mids = [stamp_seconds(m) for m in _messages(ROLLING, "/ground_truth/twist")]
    np.testing.assert_allclose(np.subtract(mids, opens), (0.012 + 0.03) / 2, atol=1e-6)  # middle row's mid-exposure


@pytest.mark.parametrize("bag", [DISTORTED, ROLLING], ids=["distorted", "rolling_shutter"])
def test_recordings_render_again_from_their_sequence_yaml(bag: Path) -> None:
    seq, _ = rerender(bag)
    assert seq.readout_time == (0.03 if bag == ROLLING else 0.0)
    assert (seq.distortion is not None) == (bag == DISTORTED)
    images = _messages(bag, "/camera/image_raw/compressed")
    twists = _messages(bag, "/ground_truth/twist")
    for frame, image, twist in zip(seq.frames, images, twists, strict=True):
        bgr = cv2.cvtColor(frame.sample.image, cv2.COLOR_RGB2BGR)
        _, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
        again = cv2.cvtColor(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB).astype(float)
        assert np.abs(again - decode_compressed(image)).mean() < 0.5  # as recorded (JPEG q 90)
        np.testing.assert_allclose(
            frame.sample.angular_velocity,
            [twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z],
            rtol=1e-9,
        )
        assert frame.mid_exposure_ns == twist.header.stamp.sec * 10**9 + twist.header.stamp.nanosec


@pytest.mark.skipif(not default_model_path().is_file(), reason="the shipped model models/blur_imu_unet.onnx is absent")
def test_benchmark_measures_real_camera_recordings_through_the_nodes_lens_and_row_times() -> None:
    """The accuracy benchmark's recordings keep the lens and the readout time, which its methods use as the node
    does: the fused estimator (shipped model) and classical VO measure as on the pinhole, global-shutter twin.
    Measured (rad/s per axis): fused twin [0.004, 0.006, 0.011], distorted [0.004, 0.006, 0.008], rolling
    shutter [0.004, 0.005, 0.010]; VO twin [0.034, 0.007, 0.045], distorted [0.034, 0.007, 0.045], rolling
    shutter (a global-shutter model, its frames at the middle row's time) [0.056, 0.011, 0.077]."""
    recordings = {bag.name: load_bag(bag) for bag in (TWIN, DISTORTED, ROLLING)}
    lens, rolling = recordings[DISTORTED.name], recordings[ROLLING.name]
    assert lens.sequence.distortion == Distortion("plumb_bob", (-0.15, 0.02, 0.0, 0.0, 0.0))
    assert "plumb_bob (-0.15, 0.02, 0, 0, 0) lens, undone as the node does" in lens.description
    assert rolling.sequence.readout_time == 0.03 and "rolling shutter read out in 30 ms" in rolling.description
    assert not lens.oracle and not rolling.oracle and recordings[TWIN.name].oracle
    opens = np.array([f.stamp_ns * 1e-9 for f in rolling.sequence.frames])
    np.testing.assert_allclose(rolling.mid_stamps - opens, (0.012 + 0.03) / 2, atol=1e-6)  # the GT twists' stamps
    model = ModelRunner(default_model_path(), num_threads=1)
    fused = {name: score([rec], [pipeline_run("fused", rec, model)]) for name, rec in recordings.items()}
    vo = {name: score([rec], [vo_run(rec)]) for name, rec in recordings.items()}
    twin = np.array(fused[TWIN.name].angular.rmse)
    for name in (DISTORTED.name, ROLLING.name):
        assert np.all(np.array(fused[name].angular.rmse) <= 1.1 * twin), (name, fused[name].angular.rmse, twin)
    assert np.all(np.array(vo[DISTORTED.name].angular.rmse) <= 1.1 * np.array(vo[TWIN.name].angular.rmse))
    assert vo[ROLLING.name].failures == 0
    with pytest.raises(ValueError, match="registered to the rectified image"):  # a raw image's depth is refused
        run_pipeline(lens.sequence, model, true_depth=True)


def _frames(bag: Path) -> tuple[list[np.ndarray], np.ndarray, IntrinsicsSource, np.ndarray, np.ndarray]:
    source = IntrinsicsSource()
    info = _messages(bag, "/camera/camera_info")[0]
    source.update(list(info.k), info.width, info.height, NO_FALLBACK, info.distortion_model, list(info.d), list(info.p))
    images = _messages(bag, "/camera/image_raw/compressed")
    gt = _messages(bag, "/ground_truth/twist")
    gt_w = np.array([[m.twist.angular.x, m.twist.angular.y, m.twist.angular.z] for m in gt])
    return (
        [decode_compressed(m) for m in images],
        np.array([stamp_seconds(m) for m in images]),
        source,
        np.array([stamp_seconds(m) for m in gt]),
        gt_w,
    )


def _vo_rmse(bag: Path, undistort: bool, readout_time: float = 0.0) -> np.ndarray:
    """Per-axis omega RMSE (rad/s) of the classical two-frame VO baseline on a recording's frames, stamped at
    the middle row's mid-exposure as the pipeline stamps them, against the GT interpolated there."""
    images, stamps, source, gt_t, gt_w = _frames(bag)
    intrinsics = source.for_image(320, 240, NO_FALLBACK)
    if undistort:  # what the node does to each frame before the crop
        undistorter = Undistorter()
        images, intrinsics = zip(*(undistorter(im, intrinsics, source.lens())[:2] for im in images), strict=True)
        intrinsics = intrinsics[0]
    mids = stamps + PipelineConfig(exposure_time=0.012, readout_time=readout_time).stamp_to_middle
    result = visual_odometry(list(images), mids, intrinsics, lambda a, b: 0.0)
    truth = np.stack([np.interp(mids, gt_t, gt_w[:, a]) for a in range(3)], axis=1)
    assert np.isfinite(result.angular).all()
    return np.sqrt(np.mean((result.angular - truth) ** 2, axis=0))


def test_undistorted_lens_recording_measures_as_well_as_its_pinhole_twin() -> None:
    """Measure: per-axis omega RMSE against GT of an image-based estimator (the two-frame VO baseline, the
    shipped network being too coarse to show geometry at this level). Measured: pinhole twin
    [0.032, 0.010, 0.045] rad/s; distorted undistorted [0.032, 0.011, 0.045]; distorted as if pinhole
    [0.461, 0.121, 0.045] (RMSE norm 8.5x the twin's)."""
    twin = _vo_rmse(TWIN, undistort=False)
    undistorted = _vo_rmse(DISTORTED, undistort=True)
    raw = _vo_rmse(DISTORTED, undistort=False)
    print(f"VO omega RMSE: twin {twin}, undistorted {undistorted}, raw {raw}")
    assert np.all(undistorted <= 1.1 * twin), (undistorted, twin)
    assert np.linalg.norm(raw) > 3 * np.linalg.norm(twin), (raw, twin)


def _params(tmp: Path, **values: object) -> Path:
    data = yaml.safe_load((ROOT / "config" / "params.yaml").read_text())
    data["blur_imu_node"]["ros__parameters"].update(values)
    path = tmp / f"params_{len(list(tmp.glob('params_*')))}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _replay(bag: Path, tmp: Path, model, **params: object) -> dict:
    result = replay(
        ReplayOptions(
            input=bag,
            image_topic="/camera/image_raw/compressed",
            params=_params(tmp, **params),
            progress=False,
            gt_imu_topic="/ground_truth/imu",
            gt_twist_topic="/ground_truth/twist",
        ),
        model=model,
    )
    assert result.status == "complete", result.error
    assert result.metrics["estimates_out"] == 12
    return result.metrics


def test_rolling_shutter_recording_with_its_readout_time_matches_the_global_shutter_twin(tmp_path: Path) -> None:
    """Measure: omega RMSE over the zero-velocity RMSE (norms over the axes) of the replay, with the oracle
    network of test_replay_bags (the flow of the GT motion of each frame at the middle row's mid-exposure; the
    direction of time comes from the rendered frames). It isolates what readout_time does to the current
    estimator: the stamp. Measured: global shutter 0.0079, rolling shutter with readout_time 0.03 0.0081,
    with readout_time 0 0.090 (stamped 15 ms early)."""
    blur = {"estimator": "blur"}  # the estimator these figures were measured with
    gs = ratio(_replay(TWIN, tmp_path, GroundTruthOracle(TWIN), **blur), "angular")
    rs = _replay(ROLLING, tmp_path, GroundTruthOracle(ROLLING), readout_time=0.03, **blur)
    rs0 = ratio(_replay(ROLLING, tmp_path, GroundTruthOracle(ROLLING), **blur), "angular")
    print(f"oracle omega ratio: global shutter {gs:.4f}, readout_time 0.03 {ratio(rs, 'angular'):.4f}, 0 {rs0:.4f}")
    assert rs["readout_time"] == 0.03
    assert ratio(rs, "angular") <= 1.1 * gs
    assert rs0 > 5 * gs


@pytest.mark.skipif(not default_model_path().is_file(), reason="the shipped model models/blur_imu_unet.onnx is absent")
def test_fused_on_the_rolling_shutter_recording_with_its_readout_time_measures_as_its_global_shutter_twin(
    tmp_path: Path,
) -> None:
    """Measure: per-axis omega RMSE against GT of the replay (node defaults, estimator fused, the shipped model).
    Each tracked point is seen at its row's time, and the twist changing over the window is integrated from that
    time. Measured: twin [0.005, 0.006, 0.011] rad/s, rolling shutter with readout_time 0.03 [0.004, 0.005,
    0.010] (before the changing twist started at each row's time: [0.051, 0.094, 0.032], its turning frames'
    tracks taken for translation: v RMSE [0.37, 0.15, 0.16] m/s), with readout_time 0 [0.039, 0.092, 0.100]."""
    twin = np.array(_replay(TWIN, tmp_path, None)["rmse_angular"])
    rolling = _replay(ROLLING, tmp_path, None, readout_time=0.03)
    assert rolling["estimator"] == "fused"
    assert np.all(np.array(rolling["rmse_angular"]) <= 1.1 * twin), (rolling["rmse_angular"], twin)
    assert np.all(np.array(rolling["rmse_linear"]) <= 0.02), rolling["rmse_linear"]  # the camera only turns
    ignored = np.array(_replay(ROLLING, tmp_path, None)["rmse_angular"])
    assert np.linalg.norm(ignored) > 3 * np.linalg.norm(twin), (ignored, twin)


@pytest.mark.skipif(not default_model_path().is_file(), reason="the shipped model models/blur_imu_unet.onnx is absent")
def test_shipped_model_on_the_lens_recording_stays_within_10_percent_of_its_pinhole_twin(tmp_path: Path) -> None:
    """Measure: per-axis omega RMSE against GT of the replay (node defaults, estimator fused: camera_info's D
    undone). Measured: twin [0.005, 0.006, 0.011] rad/s, distorted [0.005, 0.005, 0.009], distorted read as
    pinhole (input_rectified) [0.434, 0.188, 0.026]."""
    twin = np.array(_replay(TWIN, tmp_path, None)["rmse_angular"])
    metrics = _replay(DISTORTED, tmp_path, None)
    assert metrics["lens_distortion"] == "undistorting: plumb_bob (-0.15, 0.02, 0, 0, 0)"
    assert np.all(np.array(metrics["rmse_angular"]) <= 1.1 * twin), (metrics["rmse_angular"], twin)
    raw = _replay(DISTORTED, tmp_path, None, input_rectified=True)
    assert raw["lens_distortion"].startswith("none: input_rectified is set")
    assert np.any(np.array(raw["rmse_angular"]) > 1.1 * twin), (raw["rmse_angular"], twin)  # y: +22 %
