"""Synthetic blur generator: ground truth is geometrically exact and rendering is deterministic."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from blur_imu_ros.synth.render import SynthConfig, render_training_exposure, render_training_sample
from blur_imu_ros.synth.shards import Shard, read_dataset, sample_seed, write_dataset
from blur_imu_ros.synth.textures import linear_to_srgb

SMALL = SynthConfig(height=96, width=128)
SEEDS = range(8)


def _srgb8(linear: np.ndarray, gain: float) -> np.ndarray:
    return np.round(linear_to_srgb(linear * gain) * 255.0).astype(np.float32)


def _linearised_flow(sample, translation, rotation):
    """docs/design.md motion-field equations at depth `sample.depth`."""
    k = sample.intrinsics
    h, w = sample.depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x, y, z = (u - k.cx) / k.fx, (v - k.cy) / k.fy, sample.depth.astype(np.float64)
    t, th = translation, rotation
    du = k.fx * ((x * t[2] - t[0]) / z + th[0] * x * y - th[1] * (1 + x * x) + th[2] * y)
    dv = k.fy * ((y * t[2] - t[1]) / z + th[0] * (1 + y * y) - th[1] * x * y - th[2] * x)
    return np.stack([du, dv])


@pytest.mark.parametrize("seed", SEEDS)
def test_warping_last_sharp_subframe_by_gt_flow_reproduces_first(seed):
    sample, exp = render_training_exposure(seed, SMALL)
    gain = 0.25 / float(exp.linear.mean())
    first, last = _srgb8(exp.first, gain), _srgb8(exp.last, gain)
    h, w = sample.depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    warped = cv2.remap(last, u + sample.flow_fw[0], v + sample.flow_fw[1], cv2.INTER_LINEAR)
    # Sub-frames are point-sampled: a pixel on a silhouette or crease flips between two surfaces under
    # sub-pixel motion, so those are left out. Inverse depth is affine in pixel coordinates on a
    # plane, so its Laplacian marks them.
    inv = 1.0 / sample.depth.astype(np.float64)
    edge = np.abs(cv2.Laplacian(inv, cv2.CV_64F)) > 1e-3 * inv
    check = sample.valid & ~cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    err = np.abs(warped - first).mean(axis=2)[check]
    assert check.mean() > 0.5
    assert err.mean() < 2.0, f"seed {seed}: mean abs error {err.mean():.2f} gray levels on {check.mean():.0%}"


@pytest.mark.parametrize("seed", SEEDS)
def test_backward_flow_inverts_forward_flow_on_valid_pixels(seed):
    sample = render_training_sample(seed, SMALL)
    h, w = sample.depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    fw = sample.flow_fw
    bw_at_target = np.stack([cv2.remap(sample.flow_bw[i], u + fw[0], v + fw[1], cv2.INTER_LINEAR) for i in range(2)])
    residual = bw_at_target + fw
    assert np.median(np.abs(residual[:, sample.valid])) < 0.01


def test_gt_flow_matches_motion_field_equations_at_gt_velocities_for_small_motion():
    cfg = dataclasses.replace(
        SMALL, max_angular_speed=2.0, max_linear_speed=0.5, exposure_range=(0.005, 0.015), static_fraction=0.0
    )
    checked = 0
    for seed in range(14):
        s = render_training_sample(seed, cfg)
        tau = s.exposure_time
        lin = _linearised_flow(s, s.linear_velocity * tau, s.angular_velocity * tau)
        rms = float(np.sqrt(np.mean(np.sum((lin - s.flow_fw) ** 2, axis=0)[s.valid])))
        assert rms < 0.2, f"seed {seed}: {rms:.3f} px RMS"
        checked += np.abs(s.flow_fw).max() > 0.3
    assert checked >= 5  # most frames actually move


def test_motion_convention_static_point_seen_at_rt_x_minus_t():
    """X1 = R^T (X0 - t): the flow of the principal point follows from t and R exactly."""
    s = render_training_sample(3, SMALL)
    k = s.intrinsics
    iy, ix = round(k.cy), round(k.cx)
    x0 = np.array([(ix - k.cx) / k.fx, (iy - k.cy) / k.fy, 1.0]) * s.depth[iy, ix]
    theta = np.linalg.norm(s.rotation)
    kx = np.array([[0, -s.rotation[2], s.rotation[1]], [s.rotation[2], 0, -s.rotation[0]],
                   [-s.rotation[1], s.rotation[0], 0]]) / max(theta, 1e-12)  # fmt: skip
    r = np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx
    x1 = r.T @ (x0 - s.translation)
    expected = np.array([k.fx * x1[0] / x1[2] + k.cx - ix, k.fy * x1[1] / x1[2] + k.cy - iy])
    np.testing.assert_allclose(s.flow_fw[:, iy, ix], expected, atol=1e-3)


def test_subframes_are_at_most_about_half_a_pixel_apart():
    for seed in range(6):
        s = render_training_sample(seed, SMALL)
        longest = float(np.max(np.hypot(*s.flow_fw)[s.valid]))
        if s.num_subframes < SMALL.max_subframes:
            assert longest / (s.num_subframes - 1) <= 0.6, f"seed {seed}: {longest:.1f} px over {s.num_subframes}"


def test_same_seed_gives_identical_sample_and_other_seed_differs():
    a, b, c = (render_training_sample(s, SMALL) for s in (11, 11, 12))
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            assert np.array_equal(va, vb), f.name
        else:
            assert va == vb, f.name
    assert not np.array_equal(a.image, c.image)


def test_sharp_frame_with_zero_exposure_has_zero_flow():
    s = render_training_sample(5, dataclasses.replace(SMALL, exposure_range=(0.0, 0.0)))
    assert s.num_subframes == 1 and s.exposure_time == 0.0
    assert np.abs(s.flow_fw).max() < 1e-6 and s.valid.all()


def test_sample_fields_have_documented_shapes_and_ranges():
    s = render_training_sample(2, SMALL)
    h, w = SMALL.height, SMALL.width
    assert s.image.shape == (h, w, 3) and s.image.dtype == np.uint8
    assert s.depth.shape == (h, w) and s.depth.dtype == np.float32
    assert s.flow_fw.shape == s.flow_bw.shape == (2, h, w) and s.flow_fw.dtype == np.float32
    assert s.valid.shape == (h, w) and s.valid.dtype == bool
    assert s.depth.min() > 0.1 and s.depth.max() < 20.0
    assert 0.002 <= s.exposure_time <= 0.030
    assert np.all(np.abs(s.angular_velocity) <= SMALL.max_angular_speed * 1.5)


def test_static_fraction_one_gives_near_static_frames():
    cfg = dataclasses.replace(SMALL, static_fraction=1.0)
    for seed in range(3):
        s = render_training_sample(seed, cfg)
        assert np.abs(s.angular_velocity).max() < 0.05 and np.abs(s.linear_velocity).max() < 0.02


def test_shards_round_trip_and_do_not_depend_on_worker_count(tmp_path):
    cfg = dataclasses.replace(SMALL, sensor=dataclasses.replace(SMALL.sensor, jpeg_probability=0.0))
    index_path = write_dataset(tmp_path / "a", count=3, seed=9, config=cfg, workers=1, shard_size=2, codec="png")
    index, shards = read_dataset(index_path)
    assert index["count"] == 3 and len(shards) == 2
    got = Shard(shards[1])[0]  # sample 2 of the set
    ref = render_training_sample(sample_seed(9, 2), cfg)
    assert np.array_equal(got.image, ref.image)
    np.testing.assert_allclose(got.depth, ref.depth, rtol=2e-3)
    np.testing.assert_allclose(got.flow_fw[:, ref.valid], ref.flow_fw[:, ref.valid], atol=0.02)
    assert (got.valid != ref.valid).mean() < 0.01
    np.testing.assert_allclose(got.angular_velocity, ref.angular_velocity)
    write_dataset(tmp_path / "b", count=3, seed=9, config=cfg, workers=2, shard_size=2, codec="png")
    a = np.load(tmp_path / "a" / "shard_00000.npz")
    b = np.load(tmp_path / "b" / "shard_00000.npz")
    assert all(np.array_equal(a[k], b[k]) for k in a.files)


def test_interpolating_between_key_subframes_matches_ray_casting_every_subframe():
    exact_cfg = dataclasses.replace(SMALL, key_step_px=0.0, exposure_range=(0.02, 0.03), static_fraction=0.0)
    fast_cfg = dataclasses.replace(exact_cfg, key_step_px=2.0)
    for seed in range(4):
        _, exact = render_training_exposure(seed, exact_cfg)
        _, fast = render_training_exposure(seed, fast_cfg)
        assert exact.num_subframes == fast.num_subframes
        gain = 0.25 / float(exact.linear.mean())
        diff = np.abs(_srgb8(exact.linear, gain) - _srgb8(fast.linear, gain))
        # linear interpolation misses the curvature of strongly accelerating motion by a few 1/100 px,
        # which on pixel-scale texture detail is well below the sensor noise
        assert diff.mean() < 0.75, f"seed {seed}: {diff.mean():.3f} gray levels"
        assert np.percentile(diff, 99) <= 6, f"seed {seed}: {np.percentile(diff, 99)} gray levels"
        assert np.array_equal(exact.first, fast.first) and np.array_equal(exact.last, fast.last)


def test_worker_processes_start_after_the_caller_has_run_opencv_on_several_threads(tmp_path):
    """A caller whose OpenCV threads are at work (the node, a benchmark, earlier tests) can render with worker
    processes: they are not forked from it (a child forked there deadlocks in OpenCV)."""
    import subprocess
    import sys

    script = (
        "import cv2, numpy as np, sys\n"
        "from blur_imu_ros.synth.render import SynthConfig\n"
        "from blur_imu_ros.synth.shards import write_dataset\n"
        "import threading\n"
        "cv2.setNumThreads(2)\n"
        "image = np.zeros((1000, 1000), np.float32)\n"
        "stop = threading.Event()\n"
        "def busy():\n"
        "    while not stop.is_set():\n"
        "        cv2.resize(image, (1500, 1500))  # OpenCV's threads at work while the workers start\n"
        "thread = threading.Thread(target=busy)\n"
        "thread.start()\n"
        "try:\n"
        "    write_dataset(sys.argv[1], count=2, seed=3, config=SynthConfig(height=48, width=64), workers=2,\n"
        "                  shard_size=1, codec='png')\n"
        "finally:\n"
        "    stop.set()\n"
        "    thread.join()\n"
    )
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "d")], timeout=240, capture_output=True)
    assert done.returncode == 0, done.stderr.decode()
    assert len(list((tmp_path / "d").glob("shard_*.npz"))) == 2
