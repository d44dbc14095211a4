"""Evaluation metrics on synthetic ground truth with known errors (numbers asserted)."""

from types import SimpleNamespace as NS

import numpy as np
import pytest

from blur_imu_ros.evaluation import (
    EvaluationOptions,
    GroundTruth,
    GroundTruthCollector,
    Series,
    axis_metrics,
    evaluate,
)
from blur_imu_ros.messages import rotation_from_parameter


def ramp(t: np.ndarray) -> np.ndarray:
    """A ground-truth signal linear in time, so linear interpolation reproduces it exactly."""
    t = np.asarray(t, dtype=float)[:, None]
    return np.array([0.5, -1.0, 2.0]) + t * np.array([1.0, 0.25, -0.5])


def test_per_axis_rmse_equals_a_constant_offset_between_samples() -> None:
    gt_t = np.arange(0.0, 2.0, 0.005)  # 200 Hz gyro
    est_t = np.linspace(0.013, 1.97, 57)  # between samples
    offset = np.array([0.1, -0.2, 0.3])
    ev = evaluate(est_t, ramp(est_t) + offset, np.zeros((57, 3)), GroundTruth(angular=Series(gt_t, ramp(gt_t))))
    m = ev.angular.metrics
    assert m.compared == 57
    np.testing.assert_allclose(m.rmse, [0.1, 0.2, 0.3], atol=1e-12)
    np.testing.assert_allclose(m.median_error_norm, np.sqrt(0.14), atol=1e-12)
    np.testing.assert_allclose(m.p90_error_norm, np.sqrt(0.14), atol=1e-12)
    assert ev.linear is None
    out = ev.metrics()
    assert out["rmse_linear"] is None and out["sign_accuracy_linear"] is None
    np.testing.assert_allclose(out["rmse_angular"], [0.1, 0.2, 0.3], atol=1e-12)


def test_zero_velocity_baseline_is_the_rms_of_the_ground_truth_and_zero_estimates_give_ratio_one() -> None:
    gt_t = np.arange(0.0, 1.0, 0.01)
    gt = Series(gt_t, np.tile([1.0, -2.0, 0.5], (gt_t.size, 1)))
    est_t = np.linspace(0.1, 0.9, 9)
    ev = evaluate(est_t, np.zeros((9, 3)), np.zeros((9, 3)), GroundTruth(linear=gt))
    m = ev.linear.metrics
    np.testing.assert_allclose(m.rmse_zero_velocity, [1.0, 2.0, 0.5])
    np.testing.assert_allclose(m.rmse, [1.0, 2.0, 0.5])
    np.testing.assert_allclose(m.rmse_ratio, [1.0, 1.0, 1.0])
    np.testing.assert_allclose(m.rmse_norm_zero_velocity, np.sqrt(1 + 4 + 0.25))
    # zero estimates have sign 0, never the ground truth's sign
    assert m.sign_accuracy == 0.0 and m.sign_compared == 9
    assert ev.metrics()["rmse_linear_zero_velocity"] == pytest.approx([1.0, 2.0, 0.5])


def test_ratio_over_a_zero_ground_truth_axis_is_null_in_json() -> None:
    gt = np.zeros((4, 3))
    gt[:, 0] = 1.0
    m = axis_metrics(gt + 0.1, gt, 0.05)
    assert m.to_dict()["rmse_ratio"][0] == pytest.approx(0.1)
    assert m.to_dict()["rmse_ratio"][1:] == [None, None]


def test_sign_accuracy_counts_the_dominant_component_and_skips_near_rest() -> None:
    gt = np.array(
        [
            [1.0, 0.2, 0.0],
            [0.0, -2.0, 0.5],
            [0.1, 0.0, -3.0],
            [1.0, 0.0, 0.0],
            [-1.0, 0.5, 0.0],
            [0.01, 0.0, 0.0],  # below the threshold: not counted
        ]
    )
    est = gt.copy()
    est[1] = [0.0, 2.0, 0.5]  # dominant (y) flipped -> wrong
    est[3] = [1.0, 0.9, -0.9]  # dominant right, others wrong -> right
    est[4] = [1.0, -0.5, 0.0]  # flipped -> wrong
    est[5] = -est[5]
    m = axis_metrics(est, gt, sign_min_magnitude=0.05)
    assert m.sign_compared == 5
    assert m.sign_accuracy == pytest.approx(3 / 5)


def test_median_and_p90_of_the_error_norm() -> None:
    errors = np.arange(1.0, 11.0)  # norms 1..10 along x
    gt = np.zeros((10, 3))
    est = np.stack([errors, np.zeros(10), np.zeros(10)], axis=1)
    m = axis_metrics(est, gt, 0.05)
    assert m.median_error_norm == pytest.approx(5.5)
    assert m.p90_error_norm == pytest.approx(9.1)
    assert m.rmse_norm == pytest.approx(np.sqrt(np.mean(errors**2)))
    assert m.sign_accuracy is None and m.sign_compared == 0


def test_direction_and_scale_tell_a_wrong_scale_from_a_wrong_direction() -> None:
    gt = np.array([[0.3, 0.0, 0.0], [0.0, 0.4, 0.0], [0.0, 0.0, -0.5], [0.01, 0.0, 0.0]])  # the last near rest
    scaled = 2.0 * gt  # a depth twice too far: right direction, twice the speed
    m = axis_metrics(scaled, gt, 0.02)
    assert m.direction_error_deg == pytest.approx(0.0, abs=1e-6) and m.magnitude_ratio == pytest.approx(2.0)
    turned = np.array([[0.0, 0.3, 0.0], [0.0, 0.4 * np.cos(0.5), 0.4 * np.sin(0.5)], [0.0, 0.0, 0.5], [1.0, 0, 0]])
    m = axis_metrics(turned, gt, 0.02)  # 90, 28.6 and 180 deg off at the truth's speed
    assert m.direction_error_deg == pytest.approx(90.0) and m.magnitude_ratio == pytest.approx(1.0)
    m = axis_metrics(np.zeros((4, 3)), gt, 0.02)  # no estimate: no direction, no speed
    assert m.direction_error_deg == pytest.approx(90.0) and m.magnitude_ratio == 0.0
    m = axis_metrics(gt, gt, 1.0)  # nothing moves faster than the threshold
    assert m.direction_error_deg is None and m.to_dict()["magnitude_ratio"] is None


def test_gt_rotation_and_time_offset_bring_ground_truth_onto_the_estimates() -> None:
    gt_t = np.arange(0.0, 2.0, 0.002)
    signal = np.stack([np.sin(3 * gt_t), np.cos(2 * gt_t), 0.3 * gt_t], axis=1)
    rot = rotation_from_parameter([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 deg about z
    offset = 0.05  # GT clock is 50 ms behind the camera: t_camera = t_gt + offset
    est_t = np.linspace(0.2, 1.8, 41)
    truth_at_est = np.stack([np.sin(3 * (est_t - offset)), np.cos(2 * (est_t - offset)), 0.3 * (est_t - offset)], 1)
    estimate = truth_at_est @ rot.T
    raw = Series(gt_t, signal)
    aligned = evaluate(est_t, estimate, estimate, GroundTruth(raw.transformed(rot, offset), None))
    assert aligned.angular.metrics.rmse.max() < 2e-5  # only the interpolation error of a 500 Hz sine
    unaligned = evaluate(est_t, estimate, estimate, GroundTruth(raw, None))
    assert unaligned.angular.metrics.rmse.max() > 0.5


def test_estimates_outside_the_ground_truth_or_across_a_gap_are_not_compared() -> None:
    gt_t = np.concatenate([np.arange(0.0, 1.0, 0.01), np.arange(1.5, 2.0, 0.01)])  # 0.5 s gap after 0.99 s
    gt = Series(gt_t, ramp(gt_t))
    est_t = np.array([-0.1, 0.5, 1.2, 1.6, 2.5, 0.0])
    ev = evaluate(est_t, ramp(est_t), ramp(est_t), GroundTruth(gt, gt), EvaluationOptions(max_gap=0.2))
    np.testing.assert_array_equal(ev.angular.covered, [False, True, False, True, False, True])
    assert ev.angular.metrics.compared == 3
    np.testing.assert_allclose(ev.angular.metrics.rmse, 0.0, atol=1e-12)
    assert np.isnan(ev.angular.truth[0]).all()


def test_a_frame_stamped_at_the_last_sample_is_covered_despite_float_rounding_at_epoch_stamps() -> None:
    """A frame's mid-exposure computed from its header stamp near 1.7e9 s can land a step of float rounding
    (about 0.24 us there) past the ground-truth sample stamped at the same instant: still that instant."""
    gt_t = 1.7e9 + np.arange(12) / 30.0
    gt = Series(gt_t, ramp(gt_t - gt_t[0]))
    frames = gt_t.copy()
    frames[-1], frames[0] = np.nextafter(gt_t[-1], np.inf), np.nextafter(gt_t[0], -np.inf)  # one rounding step out
    values, covered = gt.interpolate(frames, 0.2)
    assert covered.all()
    np.testing.assert_allclose(values, ramp(gt_t - gt_t[0]), atol=1e-5)
    assert not gt.interpolate(np.array([gt_t[-1] + 1e-3, gt_t[0] - 1e-3]), 0.2)[1].any()  # 1 ms out: not covered


def test_series_sorts_and_drops_repeated_and_non_finite_samples() -> None:
    s = Series.from_samples([0.2, 0.1, 0.1, 0.3, 0.4], [[2, 0, 0], [1, 0, 0], [9, 9, 9], [np.nan, 0, 0], [4, 0, 0]])
    np.testing.assert_allclose(s.stamps, [0.1, 0.2, 0.4])
    np.testing.assert_allclose(s.values[:, 0], [9, 2, 4])  # the later of two samples with one stamp wins


def vec(x: float, y: float, z: float) -> NS:
    return NS(x=x, y=y, z=z)


def test_collector_takes_angular_from_the_gyro_and_linear_from_the_twist() -> None:
    c = GroundTruthCollector()
    assert c.empty
    for k in range(3):
        c.add_imu(0.1 * k, NS(angular_velocity=vec(1.0 + k, 0, 0)))
        twist = NS(linear=vec(0, 2.0 * k, 0), angular=vec(-5, -5, -5))
        c.add_twist(0.1 * k, NS(twist=NS(twist=twist, covariance=[0.0] * 36)))  # TwistWithCovarianceStamped
    gt = c.build(time_offset=1.0)
    np.testing.assert_allclose(gt.angular.values[:, 0], [1, 2, 3])
    np.testing.assert_allclose(gt.linear.values[:, 1], [0, 2, 4])
    np.testing.assert_allclose(gt.linear.stamps, [1.0, 1.1, 1.2])
    only_twist = GroundTruthCollector()
    only_twist.add_twist(0.0, NS(twist=NS(linear=vec(1, 2, 3), angular=vec(4, 5, 6))))  # TwistStamped
    gt2 = only_twist.build(rotation=np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_allclose(gt2.angular.values, [[4, -5, -6]])
    np.testing.assert_allclose(gt2.linear.values, [[1, -2, -3]])
