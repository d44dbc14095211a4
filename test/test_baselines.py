"""The classical two-frame VO baseline recovers known camera motion from sharp rendered frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from blur_imu_ros.baselines import VoConfig, pair_motion, visual_odometry
from blur_imu_ros.baselines.two_frame_vo import ESSENTIAL, FAILED, ROTATION, PairMotion, finite_difference_velocities
from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.synth.render import SynthConfig, render_training_exposure
from blur_imu_ros.synth.sequence import render_sequence


def sharp_pair(seed: int, kind: str):
    """The sharp first and last sub-frames of a 30 ms rendered exposure (uint8) and its exact motion."""
    cfg = SynthConfig(exposure_range=(0.03, 0.03), static_fraction=0.0, max_linear_speed=6.0,
                      rotation_only_fraction=1.0 if kind == "rotation" else 0.0,
                      translation_only_fraction=1.0 if kind == "translation" else 0.0)  # fmt: skip
    sample, exposure = render_training_exposure(seed, cfg)

    def to_uint8(linear: np.ndarray) -> np.ndarray:
        return (np.clip(linear, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8)

    return to_uint8(exposure.first), to_uint8(exposure.last), sample


@pytest.mark.parametrize("seed", [0, 3])
def test_rotating_camera_is_recovered_by_the_rotation_only_homography(seed):
    first, last, sample = sharp_pair(seed, "rotation")
    motion = pair_motion(first, last, sample.intrinsics)
    assert motion.model == ROTATION
    assert np.linalg.norm(sample.rotation) > 0.03  # 0.03-0.14 rad: 8-40 px of image motion
    error = np.linalg.norm(motion.rotation - sample.rotation)
    assert error < 1e-3
    assert error < 0.03 * np.linalg.norm(sample.rotation)
    assert np.all(motion.direction == 0)  # the direction of translation is unobservable here


@pytest.mark.parametrize("seed", [1, 4])
def test_translating_camera_is_recovered_by_the_essential_matrix(seed):
    first, last, sample = sharp_pair(seed, "translation")
    motion = pair_motion(first, last, sample.intrinsics)
    assert motion.model == ESSENTIAL
    assert motion.gric_essential < motion.gric_rotation
    truth = sample.translation / np.linalg.norm(sample.translation)
    assert np.degrees(np.arccos(np.clip(motion.direction @ truth, -1, 1))) < 3.0
    assert np.linalg.norm(motion.rotation - sample.rotation) < 1.5e-3
    assert motion.inliers >= 0.8 * motion.tracks


def test_velocities_of_a_sharp_sequence_match_ground_truth():
    """Centred differences over 33 ms of a 1.4 rad/s rotation: interior frames within 5 % of |w|."""
    seq = render_sequence(800_000, SynthConfig(height=240, width=320), 6, 30.0, "rotation", exposure_time=0.0)
    stamps = np.array([f.mid_exposure_ns * 1e-9 for f in seq.frames])
    w_gt = np.array([f.sample.angular_velocity for f in seq.frames])
    v_gt = np.array([f.sample.linear_velocity for f in seq.frames])
    speed = np.linalg.norm(v_gt, axis=1)
    result = visual_odometry([f.sample.image for f in seq.frames], stamps, seq.intrinsics,
                             lambda a, b: float(np.interp(0.5 * (a + b), stamps, speed)) * (b - a))  # fmt: skip
    assert result.failed_frames == 0 and result.failed_pairs == 0
    assert result.model_counts()[ROTATION] == 5
    error = np.linalg.norm(result.angular - w_gt, axis=1)
    interior = slice(1, -1)
    assert np.all(np.linalg.norm(w_gt[interior], axis=1) > 1.0)
    assert np.all(error[interior] < 0.05 * np.linalg.norm(w_gt[interior], axis=1) + 0.01)
    assert np.all(error < 0.2 * np.linalg.norm(w_gt, axis=1))  # one-sided differences at the two ends
    # rotation-only pairs report no translation: linear velocity zero, off by the (small) true speed
    assert np.allclose(result.linear, 0.0) and np.max(speed) < 0.05


def exact_pair(omega: np.ndarray, velocity: np.ndarray, dt: float) -> tuple[PairMotion, float]:
    """Pair motion (and distance) of a camera with constant body twist over dt (integrated finely)."""
    steps = 1000
    r = np.eye(3)
    t = np.zeros(3)
    for _ in range(steps):
        t += r @ velocity * (dt / steps)
        r = r @ cv2.Rodrigues(omega * dt / steps)[0]
    distance = float(np.linalg.norm(t))
    return PairMotion(cv2.Rodrigues(r)[0].ravel(), t / distance, ESSENTIAL, 100, 100), distance


def test_finite_differences_of_a_constant_twist_give_the_twist():
    omega, velocity, dt = np.array([0.5, -1.0, 2.0]), np.array([0.3, 0.1, -0.8]), 1 / 30
    pair, distance = exact_pair(omega, velocity, dt)
    stamps = np.arange(4) * dt
    angular, linear = finite_difference_velocities(stamps, [pair] * 3, np.full(3, distance))
    np.testing.assert_allclose(angular, np.tile(omega, (4, 1)), atol=1e-9)
    np.testing.assert_allclose(linear[1:3], np.tile(velocity, (2, 1)), atol=2e-3)  # centred: O(dt^2)
    np.testing.assert_allclose(linear[[0, 3]], np.tile(velocity, (2, 1)), atol=0.05)  # one-sided: O(dt)


def test_failed_pairs_leave_frames_without_estimate_and_are_counted():
    omega, velocity, dt = np.array([0.0, 1.0, 0.0]), np.array([0.1, 0.0, 0.0]), 1 / 30
    good, _ = exact_pair(omega, velocity, dt)
    bad = PairMotion(np.zeros(3), np.zeros(3), FAILED, 3, reason="3 good tracks")
    stamps = np.arange(5) * dt
    angular, linear = finite_difference_velocities(stamps, [good, bad, bad, good], np.full(4, np.nan))
    assert np.isnan(angular[2]).all()  # both of its pairs failed
    np.testing.assert_allclose(angular[[0, 1, 3, 4]], np.tile(omega, (4, 1)), atol=1e-9)  # one-sided next to a gap
    assert np.isnan(linear).all()  # no distance known: no linear velocity


def test_textureless_frames_fail_with_a_reason():
    flat = np.full((120, 160, 3), 128, np.uint8)
    motion = pair_motion(flat, flat, Intrinsics(150.0, 150.0, 79.5, 59.5))
    assert motion.model == FAILED and not motion.ok
    assert "good tracks" in motion.reason
    result = visual_odometry([flat, flat, flat], [0.0, 0.033, 0.066], Intrinsics(150.0, 150.0, 79.5, 59.5),
                             lambda a, b: 0.01)  # fmt: skip
    assert result.failed_frames == 3 and result.failed_pairs == 2
    assert result.model_counts() == {ESSENTIAL: 0, ROTATION: 0, FAILED: 2}


def test_bad_settings_and_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="estimator"):
        VoConfig(estimator="lmeds").validate()
    with pytest.raises(ValueError, match="uint8"):
        pair_motion(np.zeros((10, 10), np.float32), np.zeros((10, 10), np.float32), Intrinsics(10, 10, 5, 5))
    with pytest.raises(ValueError, match="increasing stamps"):
        visual_odometry([np.zeros((8, 8), np.uint8)] * 2, [1.0, 1.0], Intrinsics(10, 10, 4, 4), lambda a, b: 0.0)
