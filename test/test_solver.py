"""Motion-field solver: exact recovery, sign conventions, exact projection, noise, outliers, errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.solver import (
    MotionFit,
    TooFewPointsError,
    check_sampling,
    flow_from_motion,
    motion_field_matrix,
    solve_motion_field,
)

H, W = 56, 80
SQUARE = Intrinsics(70.0, 70.0, 39.5, 27.5)
ANISO = Intrinsics(68.0, 77.0, 41.2, 26.1)  # fx != fy, principal point off centre
TAU = 0.02  # s


def depth_map(rng: np.random.Generator, shape=(H, W), near=1.0, far=10.0) -> np.ndarray:
    """Smooth random depth (m): log-uniform on a coarse grid, bilinearly upsampled."""
    coarse = np.exp(rng.uniform(np.log(near), np.log(far), (6, 8)))
    return cv2.resize(coarse, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def random_motion(rng: np.random.Generator, max_speed=2.0, max_rate=5.0, tau=TAU) -> np.ndarray:
    """[t, th] over the exposure for a random direction and speed up to max_speed (m/s), max_rate (rad/s)."""
    v, w = rng.normal(size=3), rng.normal(size=3)
    v *= rng.uniform(0, max_speed) / np.linalg.norm(v)
    w *= rng.uniform(0, max_rate) / np.linalg.norm(w)
    return np.concatenate([v, w]) * tau


def exact_flow(depth: np.ndarray, k: Intrinsics, motion: np.ndarray) -> np.ndarray:
    """Flow (2,H,W) of static points under the rigid motion: X1 = R^T (X - t), R from Rodrigues."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pts = np.stack([(u - k.cx) / k.fx * depth, (v - k.cy) / k.fy * depth, depth]).reshape(3, -1)
    rot, _ = cv2.Rodrigues(motion[3:])
    p1 = rot.T @ (pts - motion[:3, None])
    u1 = (k.fx * p1[0] / p1[2] + k.cx).reshape(h, w)
    v1 = (k.fy * p1[1] / p1[2] + k.cy).reshape(h, w)
    return np.stack([u1 - u, v1 - v])


def rel_err(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(np.linalg.norm(estimate - truth) / np.linalg.norm(truth))


# ------------------------------------------------------------------ the motion-field equations


def test_matrix_matches_paper_equation_when_fx_equals_fy():
    """A at one pixel equals the paper's A (Sec. 4.2) with p = pixel offset from the principal point."""
    f, d = SQUARE.fx, 3.0
    u, v = 61.0, 9.0
    px, py = u - SQUARE.cx, v - SQUARE.cy
    paper = np.array(
        [
            [-f / d, 0, px / d, px * py / f, -(px**2 + f**2) / f, py],
            [0, -f / d, py / d, (py**2 + f**2) / f, -px * py / f, -px],
        ]
    )
    a = motion_field_matrix([u], [v], [1 / d], SQUARE)
    assert a.shape == (1, 2, 6)
    np.testing.assert_allclose(a[0], paper, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("k", [SQUARE, ANISO], ids=["fx=fy", "fx!=fy"])
def test_linearised_flow_is_the_first_order_exact_projection(k):
    """flow_from_motion(x) = lim eps->0 exact_flow(eps x) / eps: the sign convention X1 = R^T (X - t)."""
    rng = np.random.default_rng(1)
    depth = depth_map(rng)
    motion = random_motion(rng)
    eps = 1e-5
    numeric = (exact_flow(depth, k, eps * motion) - exact_flow(depth, k, -eps * motion)) / (2 * eps)
    linear = flow_from_motion(depth, k, motion[:3], motion[3:])
    assert linear.shape == (2, H, W)
    np.testing.assert_allclose(linear, numeric, rtol=1e-6, atol=1e-8)


def test_flow_from_motion_equals_the_matrix_times_the_motion_in_float64_and_float32():
    rng = np.random.default_rng(16)
    depth = depth_map(rng)
    motion = random_motion(rng)
    v, u = np.mgrid[0:H, 0:W]
    expected = (motion_field_matrix(u, v, 1 / depth, ANISO) @ motion).T.reshape(2, H, W)
    flow64 = flow_from_motion(depth, ANISO, motion[:3], motion[3:])
    assert flow64.dtype == np.float64
    np.testing.assert_allclose(flow64, expected, rtol=1e-12, atol=1e-12)
    flow32 = flow_from_motion(depth.astype(np.float32), ANISO, motion[:3], motion[3:])
    assert flow32.dtype == np.float32
    np.testing.assert_allclose(flow32, expected, rtol=1e-4, atol=1e-4)


def test_flow_from_motion_marks_invalid_depth_nan():
    depth = np.full((4, 5), 2.0)
    depth[1, 2], depth[3, 0] = 0.0, np.inf
    flow = flow_from_motion(depth, SQUARE, [0.01, 0, 0], [0, 0.02, 0])
    assert np.isnan(flow[:, 1, 2]).all()
    assert np.isfinite(flow[:, 3, 0]).all()  # infinite depth: rotation only
    assert np.isfinite(flow).sum() == 2 * 19


# --------------------------------------------------------------------- exact recovery, signs


@pytest.mark.parametrize("k", [SQUARE, ANISO], ids=["fx=fy", "fx!=fy"])
def test_linearised_flow_recovers_motion_and_its_negation(k):
    rng = np.random.default_rng(2)
    worst = worst_neg = 0.0
    for _ in range(40):
        depth = depth_map(rng)
        motion = random_motion(rng)
        flow = flow_from_motion(depth, k, motion[:3], motion[3:])
        fit = solve_motion_field(flow, depth, k, motion_model="linear")
        neg = solve_motion_field(-flow, depth, k, motion_model="linear")
        worst = max(worst, rel_err(fit.vector, motion))
        worst_neg = max(worst_neg, rel_err(neg.vector, -motion))
        assert fit.num_points == (H - 2 * 3) * (W - 2 * 4)  # border_crop 0.05: 3 rows, 4 columns
    assert worst < 1e-6
    assert worst_neg < 1e-6


def _single_axis_motions() -> list[np.ndarray]:
    """Pure translations and pure rotations along each axis: the degenerate cases of n_i^T A_i x = 0,
    where the true motion's column of the stacked constraints is exactly zero."""
    out = []
    for j in range(6):
        m = np.zeros(6)
        m[j] = 0.03 if j < 3 else 0.05
        out.append(m)
    return out


@pytest.mark.parametrize("k", [SQUARE, ANISO], ids=["fx=fy", "fx!=fy"])
def test_per_pixel_signs_recover_motion_up_to_one_global_sign(k):
    rng = np.random.default_rng(3)
    motions = [random_motion(rng) for _ in range(40)] + _single_axis_motions()
    motions.append(np.array([0.0, 0.0, 0.0, 0.03, -0.04, 0.02]))  # pure rotation, all axes
    motions.append(np.array([0.02, -0.01, 0.03, 0.0, 0.0, 0.0]))  # pure translation, all axes
    worst = 0.0
    for motion in motions:
        depth = depth_map(rng)
        flow = flow_from_motion(depth, k, motion[:3], motion[3:])
        signs = rng.choice([-1.0, 1.0], size=(H, W))
        fit = solve_motion_field(flow * signs, depth, k, flow_sign="per_pixel", motion_model="linear")
        worst = max(worst, min(rel_err(fit.vector, motion), rel_err(fit.vector, -motion)))
    assert worst < 1e-6


def test_per_pixel_orientation_holds_under_noise_and_outliers():
    """Per-pixel signs cost (almost) nothing against a consistent field with 0.5 px noise, or with
    0.2 px noise and 20 % outliers (directions alone barely separate t_x from th_y: the
    homogeneous start by itself mis-orients whole regions here)."""
    rng = np.random.default_rng(14)
    for noise, outlier_fraction in ((0.5, 0.0), (0.2, 0.2)):
        worst_ratio = 0.0
        for _ in range(25):
            depth = depth_map(rng, near=0.5, far=3.0)
            v, w = rng.normal(size=3), rng.normal(size=3)
            motion = np.concatenate([v / np.linalg.norm(v) * rng.uniform(0.5, 2.0),
                                     w / np.linalg.norm(w) * rng.uniform(0.5, 5.0)]) * TAU  # fmt: skip
            flow = exact_flow(depth, ANISO, motion) + rng.normal(0, noise, (2, H, W))
            bad = rng.random((H, W)) < outlier_fraction
            flow[:, bad] = rng.uniform(-15, 15, (2, int(bad.sum())))
            options = dict(robust_loss="cauchy", robust_scale=0.5)
            consistent = solve_motion_field(flow, depth, ANISO, **options)
            signs = rng.choice([-1.0, 1.0], size=(H, W))
            fit = solve_motion_field(flow * signs, depth, ANISO, flow_sign="per_pixel", **options)
            if fit.vector @ motion < 0:
                fit = fit.negated()
            worst_ratio = max(worst_ratio, rel_err(fit.vector, motion) / max(rel_err(consistent.vector, motion), 0.005))
        assert worst_ratio < 2.5, (noise, outlier_fraction)


def test_per_pixel_on_a_consistent_field_keeps_the_motion():
    rng = np.random.default_rng(4)
    depth = depth_map(rng)
    motion = random_motion(rng)
    flow = flow_from_motion(depth, ANISO, motion[:3], motion[3:])
    fit = solve_motion_field(flow, depth, ANISO, flow_sign="per_pixel", motion_model="linear")
    assert min(rel_err(fit.vector, motion), rel_err(fit.vector, -motion)) < 1e-6


# ------------------------------------------------------------------------- exact projection


@pytest.mark.parametrize("flow_sign", ["consistent", "per_pixel"])
def test_exact_projection_velocity_within_3_percent(flow_sign):
    """omega up to 5 rad/s, v up to 2 m/s, tau = 20 ms: velocity error < 3 % of its magnitude."""
    rng = np.random.default_rng(5)
    worst_v = worst_w = 0.0
    for _ in range(60):
        depth = depth_map(rng)
        motion = random_motion(rng)
        flow = exact_flow(depth, ANISO, motion)
        if flow_sign == "per_pixel":
            flow = flow * rng.choice([-1.0, 1.0], size=(H, W))
        fit = solve_motion_field(flow, depth, ANISO, flow_sign=flow_sign)
        if flow_sign == "per_pixel" and fit.vector @ motion < 0:  # the other global sign
            fit = fit.negated()
        est = fit.vector
        worst_v = max(worst_v, rel_err(est[:3] / TAU, motion[:3] / TAU))
        worst_w = max(worst_w, rel_err(est[3:] / TAU, motion[3:] / TAU))
    assert worst_v < 0.03
    assert worst_w < 0.03


def test_linear_model_misreads_fast_rotation_that_rigid_model_handles():
    """At 5 rad/s the linearised equations err by far more than 3 % on the translation."""
    rng = np.random.default_rng(6)
    depth = depth_map(rng)
    motion = np.concatenate([[0.3, -0.2, 0.5], [3.0, -3.5, 1.5]]) * TAU
    flow = exact_flow(depth, SQUARE, motion)
    linear = solve_motion_field(flow, depth, SQUARE, motion_model="linear")
    rigid = solve_motion_field(flow, depth, SQUARE)
    assert rel_err(linear.translation, motion[:3]) > 0.1
    assert rel_err(rigid.translation, motion[:3]) < 1e-3


# ------------------------------------------------------------------ noise and outliers


def test_noise_spread_matches_predicted_covariance():
    """Gaussian flow noise: per-axis empirical std within a factor 2 of the predicted one, rms ~ sigma."""
    rng = np.random.default_rng(7)
    depth = depth_map(rng, near=1.0, far=4.0)
    motion = np.array([0.4, -0.3, 0.6, 1.0, 2.0, -1.5]) * TAU
    clean = exact_flow(depth, ANISO, motion)
    sigma = 0.3
    fits = [solve_motion_field(clean + rng.normal(0, sigma, clean.shape), depth, ANISO) for _ in range(300)]
    estimates = np.array([f.vector for f in fits])
    empirical = estimates.std(axis=0)
    predicted = np.sqrt(np.mean([np.diag(f.covariance) for f in fits], axis=0))
    ratio = empirical / predicted
    assert np.all(ratio > 0.5) and np.all(ratio < 2.0), ratio
    assert np.all(np.abs(estimates.mean(axis=0) - motion) < 4 * predicted / np.sqrt(len(fits)) + 1e-9)
    rms = np.array([f.residual_rms for f in fits])
    assert abs(rms.mean() - sigma) < 0.05 * sigma


def test_covariance_is_symmetric_positive_definite_even_for_an_exact_fit():
    rng = np.random.default_rng(8)
    depth = depth_map(rng)
    motion = random_motion(rng)
    fit = solve_motion_field(flow_from_motion(depth, SQUARE, motion[:3], motion[3:]), depth, SQUARE,
                             motion_model="linear")  # fmt: skip
    assert fit.covariance.shape == (6, 6)
    np.testing.assert_array_equal(fit.covariance, fit.covariance.T)
    assert np.linalg.eigvalsh(fit.covariance).min() > 0
    assert fit.residual_rms < 1e-9


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_robust_loss_keeps_error_under_5_percent_with_20_percent_outliers(loss):
    """20 % of the pixels carry random flow (+-15 px), the rest exact flow + 0.2 px noise."""
    rng = np.random.default_rng(9)
    worst_v = worst_w = plain_worst = 0.0
    for _ in range(20):
        depth = depth_map(rng, near=0.5, far=3.0)
        v, w = rng.normal(size=3), rng.normal(size=3)
        motion = np.concatenate([v / np.linalg.norm(v) * rng.uniform(1.0, 2.0),
                                 w / np.linalg.norm(w) * rng.uniform(1.0, 5.0)]) * TAU  # fmt: skip
        flow = exact_flow(depth, ANISO, motion) + rng.normal(0, 0.2, (2, H, W))
        outliers = rng.random((H, W)) < 0.2
        flow[:, outliers] = rng.uniform(-15, 15, (2, int(outliers.sum())))
        fit = solve_motion_field(flow, depth, ANISO, robust_loss=loss, robust_scale=0.5)
        plain = solve_motion_field(flow, depth, ANISO)
        worst_v = max(worst_v, rel_err(fit.translation, motion[:3]))
        worst_w = max(worst_w, rel_err(fit.rotation, motion[3:]))
        plain_worst = max(plain_worst, rel_err(plain.translation, motion[:3]))
    assert worst_v < 0.05
    assert worst_w < 0.05
    assert plain_worst > 0.2  # the outliers do hurt a plain least-squares fit


# ---------------------------------------------------------------- masking, weights, sampling


def test_masked_pixels_are_ignored():
    """Corrupted pixels removed by NaN flow, bad depth, valid=False or weight 0 do not affect the fit."""
    rng = np.random.default_rng(10)
    depth = depth_map(rng)
    motion = random_motion(rng)
    flow = flow_from_motion(depth, ANISO, motion[:3], motion[3:])
    flow[:, 10:14, 20:30] = 50.0  # corrupted, removed via valid
    valid = np.ones((H, W), bool)
    valid[10:14, 20:30] = False
    flow[:, 30, 30:40] = np.nan
    depth = depth.copy()
    depth[40, 10:20] = -1.0
    depth[41, 10:20] = np.nan
    flow[:, 45:47, 50:60] = -40.0  # corrupted, removed via weight 0
    weights = rng.uniform(0.5, 2.0, (H, W))
    weights[45:47, 50:60] = 0.0
    fit = solve_motion_field(flow, depth, ANISO, valid=valid, weights=weights, motion_model="linear")
    assert rel_err(fit.vector, motion) < 1e-6
    assert fit.num_points == 50 * 72 - 40 - 10 - 20 - 20


def test_border_crop_and_sample_stride_select_the_documented_pixels():
    rng = np.random.default_rng(11)
    depth = depth_map(rng)
    motion = random_motion(rng)
    flow = flow_from_motion(depth, ANISO, motion[:3], motion[3:])
    flow[:, :, :8] = 99.0  # only inside the 10 % border
    flow[:, :6, :] = 99.0
    fit = solve_motion_field(flow, depth, ANISO, border_crop=0.1, sample_stride=3, motion_model="linear")
    rows, cols = len(range(6, H - 6, 3)), len(range(8, W - 8, 3))
    assert fit.num_points == rows * cols
    assert rel_err(fit.vector, motion) < 1e-6
    with_border = solve_motion_field(flow, depth, ANISO, border_crop=0.0, motion_model="linear")
    assert with_border.num_points == H * W
    assert rel_err(with_border.vector, motion) > 0.1


def test_rigid_negated_is_the_rigid_fit_of_the_reversed_flow():
    """With the rigid model, negated() re-solves -flow; plain -x would keep the second-order error."""
    rng = np.random.default_rng(12)
    depth = depth_map(rng)
    motion = np.concatenate([[0.05, 0.1, -0.1], [3.0, 4.0, -1.0]]) * TAU
    flow = exact_flow(depth, ANISO, motion)
    reversed_fit = solve_motion_field(-flow, depth, ANISO, robust_loss="huber")
    assert rel_err(-reversed_fit.translation, motion[:3]) > 0.1  # plain negation is poor here
    forward = reversed_fit.negated()
    assert rel_err(forward.translation, motion[:3]) < 0.01
    assert rel_err(forward.rotation, motion[3:]) < 1e-4
    direct = solve_motion_field(flow, depth, ANISO, robust_loss="huber")
    assert rel_err(direct.translation, motion[:3]) < 0.01
    assert np.linalg.norm(forward.vector - direct.vector) < 0.01 * np.linalg.norm(motion[:3])
    assert forward.negated() is reversed_fit
    assert reversed_fit.negated() is forward  # solved once


def test_rigid_negated_matches_a_direct_fit_within_a_small_fraction_of_its_std():
    rng = np.random.default_rng(15)
    worst = 0.0
    for _ in range(20):
        depth = depth_map(rng)
        motion = random_motion(rng)
        flow = exact_flow(depth, ANISO, motion) + rng.normal(0, 0.1, (2, H, W))
        flipped = solve_motion_field(-flow, depth, ANISO, robust_loss="huber").negated()
        direct = solve_motion_field(flow, depth, ANISO, robust_loss="huber")
        worst = max(worst, float(np.linalg.norm(flipped.vector - direct.vector) / np.sqrt(np.trace(direct.covariance))))
    assert worst < 0.2


def test_linear_negated_is_exact_negation():
    rng = np.random.default_rng(13)
    depth = depth_map(rng)
    motion = random_motion(rng)
    flow = exact_flow(depth, ANISO, motion) + rng.normal(0, 0.3, (2, H, W))
    fit = solve_motion_field(flow, depth, ANISO, motion_model="linear", robust_loss="cauchy")
    neg = solve_motion_field(-flow, depth, ANISO, motion_model="linear", robust_loss="cauchy")
    np.testing.assert_allclose(fit.negated().vector, neg.vector, rtol=1e-9, atol=1e-14)
    np.testing.assert_array_equal(fit.negated().covariance, fit.covariance)


def test_motion_fit_vector_and_negated():
    fit = MotionFit(np.array([1.0, 2, 3]), np.array([4.0, 5, 6]), np.eye(6) * 2, 0.5, 10)
    np.testing.assert_array_equal(fit.vector, [1, 2, 3, 4, 5, 6])
    neg = fit.negated()
    np.testing.assert_array_equal(neg.vector, [-1, -2, -3, -4, -5, -6])
    np.testing.assert_array_equal(neg.covariance, fit.covariance)
    assert (neg.residual_rms, neg.num_points) == (0.5, 10)


# -------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(border_crop=0.5), "border_crop"),
        (dict(border_crop=-0.1), "border_crop"),
        (dict(sample_stride=0), "sample_stride"),
        (dict(sample_stride=1.5), "sample_stride"),
        (dict(robust_loss="tukey"), "robust_loss"),
        (dict(robust_scale=0.0), "robust_scale"),
        (dict(irls_iterations=-1), "irls_iterations"),
        (dict(flow_sign="unknown"), "flow_sign"),
        (dict(motion_model="affine"), "motion_model"),
        (dict(valid=np.ones((3, 3), bool)), "valid mask"),
        (dict(weights=-np.ones((H, W))), "weights"),
    ],
)
def test_bad_options_raise_clear_errors(kwargs, message):
    depth = np.full((H, W), 2.0)
    flow = flow_from_motion(depth, SQUARE, [0.01, 0, 0], [0, 0, 0.01])
    with pytest.raises(ValueError, match=message):
        solve_motion_field(flow, depth, SQUARE, **kwargs)


def test_bad_shapes_and_too_few_points_raise_clear_errors():
    depth = np.full((H, W), 2.0)
    flow = flow_from_motion(depth, SQUARE, [0.01, 0, 0], [0, 0, 0.01])
    with pytest.raises(ValueError, match=r"flow must be \(2,H,W\)"):
        solve_motion_field(flow[0], depth, SQUARE)
    with pytest.raises(ValueError, match="disagree"):
        solve_motion_field(flow, depth[:-1], SQUARE)
    with pytest.raises(TooFewPointsError, match="only 5 usable"):
        few = np.full((H, W), np.nan)
        few[20, 20:25] = 2.0
        solve_motion_field(flow, few, SQUARE)
    with pytest.raises(ValueError, match="uncalibrated"):
        solve_motion_field(flow, depth, Intrinsics(0.0, 70.0, 39.5, 27.5))
    with pytest.raises(ValueError, match="degenerate"):
        line = np.full((H, W), np.nan)
        line[20, :] = 2.0  # one image row at one depth cannot separate all six components
        solve_motion_field(flow, line, SQUARE, border_crop=0.0)


def test_check_sampling_agrees_with_the_solve_and_names_the_largest_usable_border_crop():
    depth = np.full((12, 16), 2.0)
    k = Intrinsics(20.0, 20.0, 7.5, 5.5)
    flow = flow_from_motion(depth, k, [0.01, 0, 0], [0, 0, 0.01])
    with pytest.raises(
        ValueError,
        match=r"border_crop=0.499 with sample_stride=1 leaves 0 of the 12x16 flow grid "
        r"points .* lower border_crop to at most 0.406",
    ):
        check_sampling(12, 16, 0.499, 1)
    with pytest.raises(TooFewPointsError, match="only 0 usable"):
        solve_motion_field(flow, depth, k, border_crop=0.499)
    check_sampling(12, 16, 0.406, 1)  # the largest it names leaves enough points, for the solve too
    solve_motion_field(flow, depth, k, border_crop=0.406)
    with pytest.raises(ValueError, match="leaves 4 of"):
        check_sampling(12, 16, 0.407, 1)
    with pytest.raises(TooFewPointsError, match="only 4 usable"):
        solve_motion_field(flow, depth, k, border_crop=0.407)
    with pytest.raises(ValueError, match="lower sample_stride"):
        check_sampling(12, 16, 0.0, 64)  # one point at any crop


# ------------------------------------------------------------------ the zero-mean motion prior


def test_prior_step_is_the_map_estimate_of_the_linear_model():
    """One step with a prior solves (A^T A + s^2 P) x = A^T f, s^2 the residual variance of the plain fit."""
    rng = np.random.default_rng(31)
    depth = depth_map(rng)
    motion = np.array([0.3, -0.2, 0.5, 1.0, -2.0, 0.5]) * TAU
    flow = flow_from_motion(depth, SQUARE, motion[:3], motion[3:]) + rng.normal(0, 0.5, (2, H, W))
    sd = np.array([0.05, 0.05, 0.05, np.inf, np.inf, np.inf]) * TAU
    kw = dict(border_crop=0.0, motion_model="linear")
    fit = solve_motion_field(flow, depth, SQUARE, prior_stddev=sd, irls_iterations=1, **kw)
    v, u = np.mgrid[0:H, 0:W].astype(float)
    a = motion_field_matrix(u, v, 1.0 / depth, SQUARE).transpose(1, 0, 2).reshape(-1, 6)  # rows: all u, then all v
    f = flow.reshape(-1)
    plain = np.linalg.lstsq(a, f, rcond=None)[0]
    s2 = float(np.sum((f - a @ plain) ** 2)) / a.shape[0]
    expected = np.linalg.solve(a.T @ a + s2 * np.diag(1.0 / sd**2), a.T @ f)
    np.testing.assert_allclose(fit.vector, expected, rtol=1e-9, atol=1e-12)
    assert np.linalg.norm(fit.translation) < 0.7 * np.linalg.norm(plain[:3])  # shrunk towards zero (here 0.64)


def test_infinite_prior_changes_nothing():
    rng = np.random.default_rng(32)
    depth = depth_map(rng)
    flow = exact_flow(depth, ANISO, random_motion(rng)) + rng.normal(0, 0.2, (2, H, W))
    for kw in (dict(), dict(flow_sign="per_pixel", robust_loss="cauchy")):
        free = solve_motion_field(flow, depth, ANISO, **kw)
        prior = solve_motion_field(flow, depth, ANISO, prior_stddev=np.full(6, np.inf), **kw)
        np.testing.assert_allclose(prior.vector, free.vector, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(prior.covariance, free.covariance, rtol=1e-9, atol=1e-20)


def test_tight_translation_prior_gives_the_rotation_only_fit():
    """Pure rotation with depth 30 % wrong: the free fit leaks into translation, the prior holds it at ~0."""
    rng = np.random.default_rng(33)
    depth = depth_map(rng)
    motion = np.array([0, 0, 0, 2.0, -1.0, 0.5]) * TAU
    flow = exact_flow(depth, SQUARE, motion) + rng.normal(0, 0.3, (2, H, W))
    wrong_depth = depth * np.exp(rng.normal(0, 0.3, depth.shape))
    sd = np.array([1e-4, 1e-4, 1e-4, np.inf, np.inf, np.inf]) * TAU
    fit = solve_motion_field(flow, wrong_depth, SQUARE, prior_stddev=sd, flow_sign="per_pixel", robust_loss="cauchy")
    fit = fit if fit.rotation @ motion[3:] > 0 else fit.negated()
    assert np.linalg.norm(fit.translation) < 1e-3 * np.linalg.norm(motion[3:])
    assert rel_err(fit.rotation, motion[3:]) < 0.01
    # the posterior covariance of the held components is at most the prior's
    assert np.all(np.sqrt(np.diag(fit.covariance)[:3]) <= sd[:3] * 1.0001)


@pytest.mark.parametrize("sd", [np.zeros(6), np.ones(5), -np.ones(6), [1, 1, 1, 1, 1, np.nan]])
def test_bad_prior_raises_a_clear_error(sd):
    depth = np.full((H, W), 2.0)
    flow = flow_from_motion(depth, SQUARE, [0.01, 0, 0], [0, 0, 0.01])
    with pytest.raises(ValueError, match="prior_stddev"):
        solve_motion_field(flow, depth, SQUARE, prior_stddev=sd)


def test_a_fit_and_its_flipped_fit_are_freed_without_the_garbage_collector():
    """No reference cycle between a rigid fit and its flipped fit: dropping them frees them at once."""
    import gc
    import weakref

    rng = np.random.default_rng(40)
    depth = depth_map(rng)
    flow = exact_flow(depth, SQUARE, random_motion(rng))
    gc.disable()
    try:
        fit = solve_motion_field(flow, depth, SQUARE, flow_sign="per_pixel", robust_loss="cauchy")
        other = fit.negated()
        assert other.negated() is fit and fit.negated() is other
        refs = weakref.ref(fit), weakref.ref(other)
        del fit, other
        assert refs[0]() is None and refs[1]() is None
    finally:
        gc.enable()
