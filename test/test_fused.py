"""The fused and frames estimators: inter-frame equations, the blur term, model selection and the degraded
cases of the pipeline (one neighbour, failed registration, gaps, frames the drop policy skipped)."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from scipy.linalg import expm

import blur_imu_ros.pipeline as pipeline_module
from blur_imu_ros.fused import BlurSamples, Correspondences, FusedConfig, bilinear, se3_inverse_apply, solve_fused
from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.pipeline import (
    MODE_BLUR,
    MODE_NOT_INFERRED,
    MODE_ONE_NEIGHBOUR,
    MODE_TWO_NEIGHBOURS,
    PipelineConfig,
    VisualImu,
    _TwoSidedSolve,
)
from blur_imu_ros.registration import MEASURED_DEPTH_TRACKER, TrackerConfig, phase_shift, register
from blur_imu_ros.solver import flow_from_motion
from blur_imu_ros.synth.flat_room import flat_room_images, flat_room_intrinsics
from blur_imu_ros.synth.render import SynthConfig
from blur_imu_ros.synth.sequence import render_sequence
from blur_imu_ros.training.validate import OracleModel

K = Intrinsics(250.0, 240.0, 160.0, 112.0)


def _twist_matrix(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    m = np.zeros((4, 4))
    m[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    m[:3, 3] = v
    return m


def seen_after(points: np.ndarray, depth: np.ndarray, v, w, dt) -> np.ndarray:
    """Pixels (N,2) where a camera moving with constant body twist (v, w) sees the points dt (N,) s later
    (pose by the 4x4 matrix exponential, independent of the solver's closed form)."""
    x = (points[:, 0] - K.cx) / K.fx
    y = (points[:, 1] - K.cy) / K.fy
    out = []
    for xi, yi, d, t in zip(x, y, depth, dt, strict=True):
        pose = expm(_twist_matrix(np.asarray(v) * t, np.asarray(w) * t))
        p = pose[:3, :3].T @ (np.array([xi, yi, 1.0]) * d - pose[:3, 3])
        out.append([K.fx * p[0] / p[2] + K.cx, K.fy * p[1] / p[2] + K.cy])
    return np.array(out)


def correspondences(v, w, dt, n=150, seed=0, noise=0.0) -> Correspondences:
    rng = np.random.default_rng(seed)
    points = rng.uniform([20, 20], [300, 204], size=(n, 2))
    depth = rng.uniform(1.0, 5.0, n)
    dts = np.broadcast_to(np.asarray(dt, float), (n,)).copy()
    targets = seen_after(points, depth, v, w, dts) + rng.normal(0, noise, (n, 2))
    return Correspondences(points, targets, depth, dts)


def test_one_neighbour_with_the_adjacent_frames_rate_gives_the_velocity_at_the_frame():
    # the twist changes linearly in time: 60 rad/s^2 about z, 3 m/s^2 along x; one interval's tracks
    # alone show its average, half an interval (16.5 ms) away from the frame
    v, w, a, alpha = (
        np.array([0.3, -0.2, 0.5]),
        np.array([2.0, -1.0, 4.0]),
        np.array([3.0, 0, 0]),
        np.array([0, 0, 60.0]),
    )
    rng = np.random.default_rng(5)
    points, depth = rng.uniform([20, 20], [300, 204], size=(150, 2)), rng.uniform(1.0, 5.0, 150)
    dt = np.full(150, 0.033)
    targets = []
    for p, d, t in zip(points, depth, dt, strict=True):  # pose exp(t xi + t^2/2 xi') by the matrix exponential
        pose = expm(_twist_matrix(v * t + a * t * t / 2, w * t + alpha * t * t / 2))
        x = pose[:3, :3].T @ (np.array([(p[0] - K.cx) / K.fx, (p[1] - K.cy) / K.fy, 1.0]) * d - pose[:3, 3])
        targets.append([K.fx * x[0] / x[2] + K.cx, K.fy * x[1] / x[2] + K.cy])
    next_only = [Correspondences(points, np.array(targets), depth, dt)]
    exact = FusedConfig(tolerance=1e-7)
    held = solve_fused(next_only, K, config=exact, rate=np.concatenate([a, alpha]))
    np.testing.assert_allclose(held.angular, w, atol=1e-4)
    np.testing.assert_allclose(held.linear, v, atol=1e-4)
    np.testing.assert_allclose(held.angular_acceleration, alpha, atol=1e-9)  # held
    average = solve_fused(next_only, K, config=exact)  # no rate: the velocity 16.5 ms after the frame
    np.testing.assert_allclose(average.angular, w + alpha * 0.0165, atol=0.01)


def test_one_neighbour_keeps_the_translation_its_adjacent_frame_observed():
    """One 33 ms interval of a camera translating at 0.2 m/s past points 4-8 m away: its parallax stays under the
    translation test, so alone the tracks are solved as a rotation, which absorbs the translation; told that the
    adjacent frame's solve over both of its neighbours saw translation, the same tracks give it back."""
    rng = np.random.default_rng(3)
    v, w = np.array([0.2, 0.05, 0.0]), np.array([0.2, -0.3, 0.1])
    points, depth = rng.uniform([20, 20], [300, 204], size=(150, 2)), rng.uniform(4.0, 8.0, 150)
    dt = np.full(150, 0.033)
    targets = seen_after(points, depth, v, w, dt) + rng.normal(0, 0.2, (150, 2))
    next_only = [Correspondences(points, targets, depth, dt)]
    alone = solve_fused(next_only, K)
    assert not alone.translation_observed
    np.testing.assert_array_equal(alone.linear, 0.0)
    assert np.abs(alone.angular - w).max() > 0.025  # the translation turned into rotation (0.032 rad/s)
    kept = solve_fused(next_only, K, adjacent_translation=True)
    assert kept.translation_observed
    assert np.abs(kept.angular - w).max() < 0.01  # 0.003 rad/s
    # with neighbours on both sides the test decides: a rotating camera's noisy tracks stay a rotation
    rotating = [correspondences(0, w, -0.033, seed=3, noise=0.5), correspondences(0, w, 0.033, seed=4, noise=0.5)]
    assert not solve_fused(rotating, K, adjacent_translation=True).translation_observed


def test_se3_inverse_apply_matches_the_matrix_exponential():
    v, w, dt = np.array([0.4, -0.2, 0.9]), np.array([3.0, -6.0, 2.0]), np.array([0.033, -0.05, 1e-9, 0.0])
    points = np.array([[0.3, -0.2, 2.0], [-1.0, 0.5, 4.0], [0.1, 0.1, 1.0], [0.2, -0.4, 3.0]]).T
    moved = se3_inverse_apply(np.outer(v, dt), np.outer(w, dt), points)
    for k in range(len(dt)):
        pose = expm(_twist_matrix(v * dt[k], w * dt[k]))
        np.testing.assert_allclose(moved[:, k], pose[:3, :3].T @ (points[:, k] - pose[:3, 3]), atol=1e-12)


@pytest.mark.parametrize(
    ("v", "w"),
    [
        ((0.0, 0.0, 0.0), (2.0, -6.0, 1.5)),  # rotation only, 0.2 rad per frame interval
        ((0.8, -0.3, 1.2), (0.0, 0.0, 0.0)),  # translation only
        ((0.3, -0.2, 0.5), (4.0, -2.0, 8.0)),  # mixed, 8 rad/s about z
    ],
    ids=["rotation", "translation", "mixed"],
)
def test_inter_frame_equations_give_back_a_known_motion_from_exact_displacements(v, w):
    # unequal intervals: the previous frame 40 ms before, the next one 30 ms after
    terms = [correspondences(v, w, -0.040, seed=1), correspondences(v, w, 0.030, seed=2)]
    # run to convergence: the default tolerance stops at steps of 0.01 (below real data's noise)
    fit = solve_fused(terms, K, config=FusedConfig(tolerance=1e-7))
    np.testing.assert_allclose(fit.angular, w, atol=1e-4)
    np.testing.assert_allclose(fit.linear, v, atol=1e-4)
    assert fit.translation_observed == bool(np.any(v))


def test_clear_translation_skips_the_rotation_only_comparison_with_the_same_answer(monkeypatch):
    import blur_imu_ros.fused as fused

    v, w = (0.8, -0.3, 1.2), (0.5, -1.0, 0.3)
    terms = [correspondences(v, w, -0.033, seed=1, noise=0.2), correspondences(v, w, 0.033, seed=2, noise=0.2)]
    shortcut = solve_fused(terms, K)
    monkeypatch.setattr(fused, "_CLEAR_TRANSLATION", math.inf)  # always the exact test
    exact = solve_fused(terms, K)
    assert shortcut.translation_observed and exact.translation_observed
    np.testing.assert_allclose(shortcut.vector, exact.vector, atol=1e-12)
    np.testing.assert_allclose(shortcut.covariance, exact.covariance, rtol=1e-9)
    assert exact.iterations == shortcut.iterations + FusedConfig().refine_iterations  # the skipped solve


def test_a_rotating_camera_reports_no_translation_from_noisy_tracks():
    w = np.array([1.0, -3.0, 0.5])
    terms = [correspondences(0, w, -0.033, seed=3, noise=0.5), correspondences(0, w, 0.033, seed=4, noise=0.5)]
    fit = solve_fused(terms, K)
    assert not fit.translation_observed
    np.testing.assert_array_equal(fit.linear, 0.0)
    np.testing.assert_allclose(fit.angular, w, atol=0.05)
    assert 0.3 < fit.track_sigma < 0.8  # the 0.5 px noise, estimated from the residuals


def test_tracks_that_no_rigid_motion_explains_are_weighed_down_by_the_robust_loss():
    # registration applies no epipolar check: a fifth of the tracks 5-30 px off (a moving object, a
    # wrong LK match) must not pull the solve away from the motion the others show
    v, w = np.array([0.2, -0.1, 0.4]), np.array([1.0, -3.0, 0.5])
    rng = np.random.default_rng(7)
    terms = []
    for dt, seed in ((-0.033, 8), (0.033, 9)):
        c = correspondences(v, w, dt, seed=seed, noise=0.3)
        bad = rng.random(len(c.dt)) < 0.2
        angle = rng.uniform(0, 2 * np.pi, int(bad.sum()))
        targets = c.targets.copy()
        targets[bad] += rng.uniform(5, 30, (len(angle), 1)) * np.column_stack([np.cos(angle), np.sin(angle)])
        terms.append(Correspondences(c.points, targets, c.depth, c.dt))
    fit = solve_fused(terms, K)
    np.testing.assert_allclose(fit.angular, w, atol=0.03)  # without the robust loss: errors up to 0.14 rad/s
    np.testing.assert_allclose(fit.linear, v, atol=0.05)  # and 0.32 m/s
    assert fit.track_sigma < 0.45  # the 0.3 px of the good tracks, not the outliers' spread (1.2 px)


def test_a_consistent_group_of_wrong_tracks_is_dropped_and_its_spread_stays_in_the_covariance():
    # LK locked one period of a lattice off: 45 % of the previous frame's tracks moved by the same 8 px, in
    # tracks of 1 px noise; the Cauchy loss alone settles between the two motions
    w = np.array([1.0, 3.3, 6.3])
    previous = correspondences(0, w, -0.033, seed=11, noise=1.0)
    following = correspondences(0, w, 0.033, seed=12, noise=1.0)
    aliased = np.random.default_rng(13).random(len(previous.dt)) < 0.45
    targets = previous.targets.copy()
    targets[aliased] += [8.0, 0.0]
    terms = [Correspondences(previous.points, targets, previous.depth, previous.dt), following]
    kept = solve_fused(terms, K)
    pulled = solve_fused(terms, K, config=FusedConfig(outlier_sigmas=0.0))
    assert np.linalg.norm(pulled.angular - w) > 0.06 and pulled.tracks == 300  # 0.087 rad/s
    assert np.linalg.norm(kept.angular - w) < 0.03  # 0.022 rad/s
    assert 300 - kept.tracks >= 0.7 * aliased.sum()  # 43 of the 60 dropped
    clean = solve_fused([previous, following], K)
    assert np.all(np.diag(kept.covariance) > np.diag(clean.covariance))  # dropping them gains no confidence


def test_tracks_that_disagree_far_beyond_tracking_noise_widen_the_covariance():
    # LK sliding along heavy streaks: each track gets a random 30-100 % of its true displacement
    w = np.array([1.0, 6.0, 2.0])

    def slid(dt: float, seed: int, least: float) -> Correspondences:
        c = correspondences(np.zeros(3), w, dt, seed=seed, noise=0.3)
        share = np.random.default_rng(seed + 10).uniform(least, 1.0, (len(c.dt), 1))
        return Correspondences(c.points, c.points + share * (c.targets - c.points), c.depth, c.dt)

    never = FusedConfig(suspect_track_sigma=0.0)
    clean = [slid(-0.033, 1, 1.0), slid(0.033, 2, 1.0)]
    fit = solve_fused(clean, K)
    assert not fit.disagreeing and fit.track_sigma < 0.5
    np.testing.assert_array_equal(fit.covariance, solve_fused(clean, K, config=never).covariance)
    locked = [slid(-0.033, 1, 0.3), slid(0.033, 2, 0.3)]
    fit, unwidened = solve_fused(locked, K), solve_fused(locked, K, config=never)
    assert fit.disagreeing and fit.track_sigma > 3 * FusedConfig().suspect_track_sigma  # 9.4 px
    np.testing.assert_allclose(np.diag(fit.covariance) / np.diag(unwidened.covariance),
                               (fit.track_sigma / FusedConfig().suspect_track_sigma) ** 2)  # fmt: skip
    assert np.linalg.norm(fit.angular - w) > 2.0  # the compromise is far off (0.61 / 3.87 / 1.29 rad/s) ...
    z = np.abs(fit.angular - w) / np.sqrt(np.diag(fit.covariance)[3:])
    z_unwidened = np.abs(unwidened.angular - w) / np.sqrt(np.diag(unwidened.covariance)[3:])
    assert z.max() < 1.5 < 3.0 < z_unwidened.max()  # ... and says so: 1.07 against 3.34 stddevs on y


def _with_wrong_depth(c: Correspondences, seed: int, depth_sigma: float) -> Correspondences:
    """The same tracks with their depths off by a factor exp(N(0, 0.5)) each, as a network's can be."""
    factor = np.exp(np.random.default_rng(seed).normal(0.0, 0.5, len(c.dt)))
    return dataclasses.replace(c, depth=c.depth * factor, depth_sigma=depth_sigma)


def test_wrong_depths_solved_for_do_not_turn_translation_into_rotation():
    v, w = np.array([0.6, -0.2, 0.3]), np.array([0.1, 0.2, 0.0])
    exact = [correspondences(v, w, -0.033, seed=11, noise=0.2), correspondences(v, w, 0.033, seed=12, noise=0.2)]
    held = solve_fused([_with_wrong_depth(c, k, 0.0) for k, c in enumerate(exact)], K)
    solved = solve_fused([_with_wrong_depth(c, k, 1.0) for k, c in enumerate(exact)], K)
    # wrong depths held: part of the translation comes out as rotation (0.10 rad/s, 0.34 m/s off)
    assert np.abs(held.angular - w).max() > 0.08 and np.abs(held.linear - v).max() > 0.25
    np.testing.assert_allclose(solved.angular, w, atol=0.02)  # 0.005 off
    np.testing.assert_allclose(solved.linear, v, atol=0.05)  # 0.018 off


def _slanted(c: Correspondences, gradient: float, depth_sigma: float) -> Correspondences:
    """The same tracks with their depths off by exp(gradient * x), x the normalised image column: a depth map
    that slants the wrong way across the frame, an error that every point shares."""
    return dataclasses.replace(c, depth=c.depth * np.exp(gradient * (c.points[:, 0] - K.cx) / K.fx),
                               depth_sigma=depth_sigma)  # fmt: skip


def test_the_covariance_spans_what_a_slanted_network_depth_does_to_the_twist():
    v, w = np.array([0.4, 0.2, 0.0]), np.array([0.0, 1.5, 0.5])
    exact = [correspondences(v, w, -0.033, seed=21, noise=0.2), correspondences(v, w, 0.033, seed=22, noise=0.2)]
    network = [_slanted(c, 0.7, 1.0) for c in exact]
    fits = {s: solve_fused(network, K, config=FusedConfig(depth_mode_sigma=s)) for s in (0.0, 0.3)}
    np.testing.assert_array_equal(fits[0.3].linear, fits[0.0].linear)  # the estimate is the same ...
    z = {s: np.abs(f.linear - v) / np.sqrt(np.diag(f.covariance)[:3]) for s, f in fits.items()}
    # ... its v z 0.18 m/s off: 3.6 of its stddevs without the depth's shared errors, 1.8 with them
    assert np.abs(fits[0.3].linear - v)[2] > 0.1
    assert z[0.3].max() < 2.0 < 3.0 < z[0.0].max()
    measured = [_slanted(c, 0.7, 0.0) for c in exact]  # a measured depth: no network errors to add
    np.testing.assert_array_equal(*(solve_fused(measured, K, config=FusedConfig(depth_mode_sigma=s)).covariance
                                    for s in (0.0, 0.3)))  # fmt: skip
    turning = [_slanted(correspondences(np.zeros(3), w, dt, seed=23, noise=0.2), 0.7, 1.0) for dt in (-0.033, 0.033)]
    rotation_only = [solve_fused(turning, K, config=FusedConfig(depth_mode_sigma=s)) for s in (0.0, 0.3)]
    assert not rotation_only[0].translation_observed  # a depth moves no pixel without translation
    np.testing.assert_array_equal(rotation_only[0].covariance, rotation_only[1].covariance)


def test_depths_stay_as_given_where_the_rotation_moves_the_tracks_far_more_than_the_translation():
    # 6 rad/s and 0.3 m/s: the translation's share of the displacement is below free_depth_share
    v, w = np.array([0.3, 0.0, 0.15]), np.array([2.0, -5.0, 1.0])
    exact = [correspondences(v, w, -0.033, seed=13, noise=0.3), correspondences(v, w, 0.033, seed=14, noise=0.3)]
    held = solve_fused([_with_wrong_depth(c, k, 0.0) for k, c in enumerate(exact)], K)
    free = solve_fused([_with_wrong_depth(c, k, 1.0) for k, c in enumerate(exact)], K)
    assert held.translation_observed
    np.testing.assert_array_equal(free.angular, held.angular)
    np.testing.assert_array_equal(free.linear, held.linear)


def test_one_pose_per_neighbour_gives_the_solve_of_one_pose_per_point():
    # a global shutter's neighbours are applied as one pose each; times that differ by 1e-12 s per point (a
    # rolling shutter's path) must give the same twist
    v, w = np.array([0.3, -0.1, 0.4]), np.array([1.5, -2.0, 0.5])
    sides = [correspondences(v, w, dt, seed=seed, noise=0.2) for dt, seed in ((-0.033, 21), (0.033, 22))]
    jittered = [dataclasses.replace(c, dt=c.dt + 1e-12 * np.arange(len(c.dt))) for c in sides]
    for depth_sigma in (0.0, 1.0):  # depths held, and solved for
        runs = solve_fused([_with_wrong_depth(c, k, depth_sigma) for k, c in enumerate(sides)], K)
        points = solve_fused([_with_wrong_depth(c, k, depth_sigma) for k, c in enumerate(jittered)], K)
        np.testing.assert_allclose(runs.vector, points.vector, atol=1e-8)
        np.testing.assert_allclose(runs.covariance, points.covariance, rtol=1e-6, atol=1e-12)


def test_per_pixel_times_of_a_rolling_shutter_enter_the_inter_frame_terms():
    v, w = np.array([0.1, 0.0, 0.3]), np.array([1.0, 5.0, -1.0])
    base = correspondences(v, w, 0.033, seed=5)
    # rows read out over 30 ms: each target is seen at its own row's time
    dt = 0.033 + 0.03 * (base.targets[:, 1] - base.points[:, 1]) / 224.0
    exact = Correspondences(base.points, seen_after(base.points, base.depth, v, w, dt), base.depth, dt)
    np.testing.assert_allclose(solve_fused([exact], K).angular, w, atol=1e-4)
    ignored = Correspondences(exact.points, exact.targets, exact.depth, np.full(len(dt), 0.033))
    assert np.abs(solve_fused([ignored], K).angular - w).max() > 0.1  # the row times matter


def _rolling_shutter_side(w, alpha, interval, seed, readout=0.03, noise=0.2) -> Correspondences:
    """A rotating camera's tracks into a neighbour interval s away, rows read out over ``readout`` s: each point is
    seen at its row's time in both frames; the body angular velocity w + t alpha changes linearly in time (t from
    frame k's mid-exposure), its pose a product of small matrix exponentials. Points on a wall 4-5 m away."""
    rng = np.random.default_rng(seed)
    points, depth = rng.uniform([20, 20], [300, 204], size=(100, 2)), rng.uniform(4.0, 5.0, 100)
    seen = readout * (points[:, 1] / 224.0 - 0.5)
    targets, dts = [], []
    for p, d, s0 in zip(points, depth, seen, strict=True):
        x = np.array([(p[0] - K.cx) / K.fx, (p[1] - K.cy) / K.fy, 1.0]) * d
        t1 = interval + s0
        for _ in range(4):  # the neighbour sees the point at the time of the row it lands on
            steps = np.linspace(s0, t1, 11)
            rotation = np.eye(3)
            for a, b in itertools.pairwise(steps):
                rotation = rotation @ expm(_twist_matrix(np.zeros(3), (w + 0.5 * (a + b) * alpha) * (b - a)))[:3, :3]
            q = rotation.T @ x
            target = [K.fx * q[0] / q[2] + K.cx, K.fy * q[1] / q[2] + K.cy]
            t1 = interval + readout * (target[1] / 224.0 - 0.5)
        targets.append(target)
        dts.append(t1 - s0)
    return Correspondences(points, np.array(targets) + rng.normal(0, noise, (100, 2)), depth, np.array(dts),
                           seen_at=seen)  # fmt: skip


def test_a_rolling_shutters_row_times_start_the_changing_twists_motion_where_each_row_was_seen():
    """A rolling shutter sees a row s0 after the frame's mid-exposure: the motion to the neighbour is the integral
    of the changing twist from s0, dt w + (dt^2 / 2 + dt s0) alpha. Measured: 0.0026 rad/s of error and no
    translation; taking the motion from the frame's mid-exposure (seen_at None, the estimators before) let a
    turning camera's tracks pass for 0.51 m/s of translation with 0.074 rad/s of error."""
    w, alpha = np.array([0.5, 1.0, 1.5]), np.array([-6.0, 0.0, -10.0])
    sides = [_rolling_shutter_side(w, alpha, interval, seed) for interval, seed in ((-0.033, 1), (0.033, 2))]
    fit = solve_fused(sides, K)
    assert not fit.translation_observed
    assert np.abs(fit.angular - w).max() < 0.01
    np.testing.assert_allclose(fit.angular_acceleration, alpha, atol=1.0)
    from_the_middle = solve_fused([dataclasses.replace(c, seen_at=None) for c in sides], K)
    assert from_the_middle.translation_observed
    assert np.abs(from_the_middle.angular - w).max() > 0.05


def _blur(v, w, tau, scale=1.0, per_pixel=True) -> BlurSamples:
    """The exact blur flow of (v, w) over tau on a 56x80 grid, lengths times scale, signs scrambled."""
    grid = K.scale(0.25, 0.25)
    depth = np.full((56, 80), 2.5)
    flow = flow_from_motion(depth, grid, np.asarray(v) * tau, np.asarray(w) * tau) * scale
    vv, uu = np.mgrid[0:56, 0:80]
    signs = np.where(np.random.default_rng(0).random(56 * 80) < 0.5, -1.0, 1.0)
    return BlurSamples(
        uu.ravel().astype(float),
        vv.ravel().astype(float),
        flow.reshape(2, -1) * signs,
        depth.ravel(),
        grid,
        tau,
        per_pixel,
    )


def test_a_rolling_shutters_rows_blur_with_the_twist_of_their_own_time():
    """Each row of a rolling shutter is exposed about its own time s: its blur is the motion field of tau (w + s
    alpha). A blur term weighing far more than the tracks (weights 1) gives back the turn with the rows' times
    (0.0026 rad/s off) and not with every row at the frame's mid-exposure (0.032 rad/s off)."""
    w, alpha, tau = np.array([0.5, 1.0, 1.5]), np.array([-6.0, 0.0, -60.0]), 0.03
    grid = K.scale(0.25, 0.25)
    rows, columns = np.mgrid[0:56, 0:80]
    seen_at = 0.03 * (((rows + 0.5) * 4 - 0.5) / 224.0 - 0.5)  # the grid rows' centres read out over 30 ms
    depth = np.full((56, 80), 4.5)
    flow = np.stack([flow_from_motion(depth, grid, np.zeros(3), (w + s * alpha) * tau)[:, r]
                     for r, s in enumerate(seen_at[:, 0])], axis=1)  # fmt: skip
    blur = BlurSamples(columns.ravel().astype(float), rows.ravel().astype(float), flow.reshape(2, -1), depth.ravel(),
                       grid, tau, True, seen_at.ravel())  # fmt: skip
    sides = [_rolling_shutter_side(w, alpha, interval, seed, noise=0.0) for interval, seed in ((-0.033, 1), (0.033, 2))]
    heavy = FusedConfig(blur_length_weight=1.0, blur_orientation_weight=1.0, tolerance=1e-7)
    assert np.abs(solve_fused(sides, K, blur, heavy).angular - w).max() < 0.005
    at_the_middle = solve_fused(sides, K, dataclasses.replace(blur, seen_at=None), heavy)
    assert np.abs(at_the_middle.angular - w).max() > 0.02


def test_the_blur_term_joins_the_solve_and_a_short_read_blur_cannot_outweigh_the_tracks():
    v, w = np.zeros(3), np.array([2.0, -4.0, 1.0])
    terms = [correspondences(v, w, 0.033, seed=6, noise=0.3)]
    exact = solve_fused(terms, K, _blur(v, w, 0.01))
    assert np.abs(exact.angular - w).max() < 0.05 and exact.blur_pixels == 56 * 80
    # a network that reads a third of the blur length: the estimate stays within 10 % of the truth
    short = solve_fused(terms, K, _blur(v, w, 0.01, scale=1 / 3))
    assert np.linalg.norm(short.angular - w) < 0.1 * np.linalg.norm(w)
    without = solve_fused(terms, K, _blur(v, w, 0.01), FusedConfig(blur_length_weight=0, blur_orientation_weight=0))
    assert without.blur_pixels == 0 and np.isnan(without.blur_sigma)


def test_too_few_correspondences_with_depth_are_refused():
    c = correspondences(0, (1.0, 0, 0), 0.033, n=10)
    c = Correspondences(c.points, c.targets, np.where(np.arange(10) < 6, np.nan, c.depth), c.dt)
    with pytest.raises(ValueError, match="only 4 inter-frame correspondences"):
        solve_fused([c], K)


def test_registration_tracks_a_shifted_texture_and_fails_on_a_flat_wall():
    rng = np.random.default_rng(7)
    texture = (rng.random((240, 340)) * 255).astype(np.uint8)
    import cv2

    texture = cv2.GaussianBlur(texture, (0, 0), 1.5)
    a, b = texture[8:232, 10:330], texture[5:229, 2:322]  # the scene moves by (+8, +3) px
    reg = register(a, b)
    assert reg.ok and reg.tracks >= 50
    np.testing.assert_allclose(np.median(reg.points_b - reg.points_a, axis=0), [8.0, 3.0], atol=0.05)
    flat = np.full((224, 320), 128, np.uint8)
    failed = register(flat, flat, TrackerConfig())
    assert not failed.ok and "good tracks" in failed.reason


def _zoomed_texture(smoothing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random texture (224x320 uint8, Gaussian-smoothed by this many px), the same under a 5 % zoom about the
    centre, and that zoom (2x3: x' = c + 1.05 (x - c))."""
    import cv2

    rng = np.random.default_rng(11)
    texture = cv2.GaussianBlur((rng.random((224, 320)) * 255).astype(np.float32), (0, 0), smoothing)
    a = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    zoom = np.array([[1.05, 0.0, -0.05 * 160.0], [0.0, 1.05, -0.05 * 112.0]])
    b = cv2.warpAffine(a, zoom, (320, 224), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return a, b, zoom


def test_registration_puts_tracks_where_they_are_at_half_resolution():
    """A zoom moves each pixel by 5 % of its offset from the centre, so a track's displacement shows where it
    is: half-size pixel i is full-size pixel 2i (pyrDown), and a half-pixel slip would cost 0.025 px."""
    a, b, zoom = _zoomed_texture(2.0)
    reg = register(a, b, TrackerConfig(half_resolution=True))
    assert reg.ok and reg.tracks >= 40
    expected = reg.points_a @ zoom[:, :2].T + zoom[:, 2]
    slip = np.median(reg.points_b - expected, axis=0)
    assert np.abs(slip).max() < 0.01, slip


def test_refining_half_size_tracks_at_full_size_halves_their_spread_under_a_known_zoom():
    a, b, zoom = _zoomed_texture(1.0)
    errors = {}
    for window in (0, 13):
        reg = register(a, b, TrackerConfig(refine_window=window))
        assert reg.ok and reg.tracks >= 100
        errors[window] = np.linalg.norm(reg.points_b - (reg.points_a @ zoom[:, :2].T + zoom[:, 2]), axis=1)
    assert np.percentile(errors[13], 90) < 0.6 * np.percentile(errors[0], 90)  # 0.109 against 0.199 px
    assert np.median(errors[13]) < 0.7 * np.median(errors[0])  # 0.058 against 0.094 px
    assert MEASURED_DEPTH_TRACKER.refine_window and not TrackerConfig().refine_window
    with pytest.raises(ValueError, match="refine_window"):
        TrackerConfig(refine_window=3).validate()


def test_measured_depth_tracker_tracks_nearly_twice_the_corners_of_a_texture_rich_pair():
    a, b, zoom = _zoomed_texture(1.0)
    default, measured = register(a, b), register(a, b, MEASURED_DEPTH_TRACKER)
    assert default.tracks <= TrackerConfig().max_corners < measured.tracks
    assert measured.tracks > 1.8 * default.tracks  # 265 against 133
    errors = np.linalg.norm(measured.points_b - (measured.points_a @ zoom[:, :2].T + zoom[:, 2]), axis=1)
    assert np.median(errors) < 0.08 and np.percentile(errors, 90) < 0.16  # 0.060 and 0.130 px


def test_registration_retries_with_weaker_corners_when_one_strong_feature_hides_the_texture():
    import cv2

    rng = np.random.default_rng(7)
    weak = cv2.GaussianBlur(rng.random((240, 340)), (0, 0), 1.5)
    image = 128 + 8 * (weak - weak.mean()) / weak.std()  # faint texture, 8 grey levels rms
    image[100:140, 150:190], image[110:130, 160:180] = 255, 0  # a black-and-white frame: its corners are far stronger
    image = np.clip(image, 0, 255).astype(np.uint8)
    a, b = image[8:232, 10:330], image[5:229, 2:322]  # the scene moves by (+8, +3) px
    first_try = register(a, b, TrackerConfig(retry_corner_quality=0.0, dense_points=0))
    assert not first_try.ok and first_try.tracks < 12  # only the strong frame's corners pass the quality
    reg = register(a, b)
    assert reg.ok and reg.tracks >= 100
    np.testing.assert_allclose(np.median(reg.points_b - reg.points_a, axis=0), [8.0, 3.0], atol=0.05)
    with pytest.raises(ValueError, match="retry_corner_quality"):
        TrackerConfig(retry_corner_quality=0.05).validate()


def test_a_texture_poor_pair_registers_on_the_dense_flow_where_too_few_corners_track():
    import cv2

    omega, dt = np.array([0.3, -0.6, 0.4]), 1 / 30
    a, b = (cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in flat_room_images(omega, 2, dt))
    corners_only = register(a, b, TrackerConfig(dense_points=0))
    assert not corners_only.ok and corners_only.tracks < 12  # the polygons' vertices alone
    reg = register(a, b)
    assert reg.ok and reg.dense and reg.tracks >= 30  # 41 samples on the polygons' edges
    turned, _ = cv2.Rodrigues(omega * dt)
    k = flat_room_intrinsics().matrix()
    expected = cv2.perspectiveTransform(reg.points_a[None], k @ turned.T @ np.linalg.inv(k))[0]
    assert np.median(np.linalg.norm(reg.points_b - expected, axis=1)) < 0.5  # px (0.32), of 6 px of motion
    flat = np.full((224, 320), 128, np.uint8)  # no edge at all: no dense sample either
    failed = register(flat, flat)
    assert not failed.ok and not failed.tracks and "dense-flow samples" in failed.reason
    with pytest.raises(ValueError, match="dense_points"):
        TrackerConfig(dense_points=-1).validate()


def test_a_texture_poor_room_gives_back_its_rotation_from_dense_registrations_and_counts_them():
    omega, dt = np.array([0.3, -0.6, 0.4]), 1 / 30
    images = flat_room_images(omega, 6, dt)
    model = OracleModel(224, 320)
    vimu = VisualImu(config=PipelineConfig(exposure_time=0.001, estimator="frames"), model=model)
    estimates = []
    for i, image in enumerate(images):
        frame = vimu.prepare(image, 100.0 + i * dt, flat_room_intrinsics())
        model.queue.append((np.zeros((2, 224, 320), np.float32), np.full((224, 320), 3.0, np.float32)))
        vimu.estimate_motion(frame)
        estimates += vimu.push_frame(frame)
    estimates += vimu.finish()
    assert [e.mode for e in estimates] == [MODE_ONE_NEIGHBOUR] + [MODE_TWO_NEIGHBOURS] * 4 + [MODE_ONE_NEIGHBOUR]
    assert vimu.stats.dense_registrations == 5 and vimu.stats.registration_failures == 0
    errors = np.array([e.angular_velocity - omega for e in estimates])
    assert np.sqrt((errors**2).sum(axis=1).mean()) < 0.1  # rad/s RMS (0.065), of |w| = 0.78


def test_a_far_off_prediction_is_rescued_by_the_phase_correlation_start(monkeypatch):
    """A prediction 48 px from the truth leaves LK a few wrong tracks; the whole-image shift that phase
    correlation finds starts it where the scene really moved."""
    import cv2

    rng = np.random.default_rng(7)
    texture = cv2.GaussianBlur((rng.random((240, 340)) * 255).astype(np.uint8), (0, 0), 1.5)
    a, b = texture[8:232, 10:330], texture[5:229, 2:322]  # the scene moves by (+8, +3) px
    np.testing.assert_allclose(phase_shift(a, b), [8.0, 3.0], atol=0.6)
    wrong = np.array([[1.0, 0.0, -40.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # predicted: 40 px to the left
    alone = register(a, b, TrackerConfig(shift_start_px=0.0), wrong)
    assert alone.tracks < 50 and abs(np.median(alone.points_b - alone.points_a, axis=0)[0] - 8.0) > 10
    reg = register(a, b, TrackerConfig(), wrong)
    assert reg.ok and reg.tracks >= 100
    np.testing.assert_allclose(np.median(reg.points_b - reg.points_a, axis=0), [8.0, 3.0], atol=0.05)
    import blur_imu_ros.registration as registration

    calls = []
    monkeypatch.setattr(registration, "phase_shift", lambda *images: calls.append(1) or phase_shift(*images))
    near = np.array([[1.0, 0.0, 6.0], [0.0, 1.0, 3.0], [0.0, 0.0, 1.0]])  # within shift_start_px: LK alone
    assert register(a, b, TrackerConfig(), near).ok and not calls
    assert register(a, b, TrackerConfig()).ok and len(calls) == 1  # no prediction: both starts tried
    with pytest.raises(ValueError, match="shift_start_px"):
        TrackerConfig(shift_start_px=-1.0).validate()


def test_frames_closer_than_short_interval_are_tracked_from_the_prediction_on_fewer_pyramid_levels(monkeypatch):
    """At 60 fps and more the prediction is close enough for one pyramid level (TrackerConfig.short_interval);
    at 30 fps, or with no interval given, LK keeps predicted_lk_levels."""
    import cv2

    import blur_imu_ros.registration as registration

    rng = np.random.default_rng(7)
    texture = cv2.GaussianBlur((rng.random((240, 340)) * 255).astype(np.uint8), (0, 0), 1.5)
    a, b = texture[8:232, 10:330], texture[5:229, 2:322]  # the scene moves by (+8, +3) px
    near = np.array([[1.0, 0.0, 6.0], [0.0, 1.0, 2.0], [0.0, 0.0, 1.0]])  # predicted 2 px off
    levels: list[int] = []
    lucas_kanade = cv2.calcOpticalFlowPyrLK

    def spy(*args, **kwargs):
        levels.append(kwargs["maxLevel"])
        return lucas_kanade(*args, **kwargs)

    monkeypatch.setattr(registration.cv2, "calcOpticalFlowPyrLK", spy)
    for interval, expected in ((1 / 30, 2), (None, 2), (1 / 60, 1), (1 / 120, 1)):
        levels.clear()
        reg = register(a, b, TrackerConfig(), near, interval)
        assert reg.ok and reg.tracks >= 100
        np.testing.assert_allclose(np.median(reg.points_b - reg.points_a, axis=0), [8.0, 3.0], atol=0.05)
        assert levels == [expected, expected], (interval, levels)  # forward and backward
    with pytest.raises(ValueError, match="short_interval"):
        TrackerConfig(short_interval=-0.01).validate()


def test_the_start_kept_is_the_one_whose_tracks_one_homography_explains():
    """Between the two LK starts the registration keeps the tracks that agree on one image motion: 100 tracks
    under a known homography and 60 scattered ones count 100, not 160."""
    from blur_imu_ros.registration import _consensus

    rng = np.random.default_rng(3)
    points = rng.uniform([0, 0], [160, 112], (160, 2))
    homography = np.array([[1.01, 0.01, 6.0], [-0.01, 1.0, 2.5], [1e-5, 0.0, 1.0]])
    moved = _perspective(points, homography)
    moved[100:] += rng.uniform(-20, 20, (60, 2))  # tracks that locked on something else
    assert 98 <= _consensus(points, moved, 1.0) <= 105
    assert _consensus(points[:3], moved[:3], 1.0) == 0  # too few to fit a homography


def _perspective(points: np.ndarray, homography: np.ndarray) -> np.ndarray:
    """(N,2) points through a 3x3 homography."""
    import cv2

    return cv2.perspectiveTransform(points.reshape(-1, 1, 2), homography).reshape(-1, 2)


def test_bilinear_samples_more_points_than_one_remap_row_holds():
    image = np.arange(224 * 320, dtype=np.float32).reshape(224, 320)  # value = 320 v + u
    v, u = np.mgrid[0:223, 0:319].reshape(2, -1) + np.array([[0.5], [0.25]])  # 71 137 points, all inside
    np.testing.assert_allclose(bilinear(image, u, v), 320 * v + u, atol=1e-3)
    assert np.isnan(bilinear(image, np.array([-1.0]), np.array([5.0]))).all()  # outside the image
    assert bilinear(image, np.zeros(0), np.zeros(0)).shape == (0,)


def _tracks_per_cell(points: np.ndarray, shape: tuple[int, int], grid: tuple[int, int] = (4, 3)) -> np.ndarray:
    cells = np.zeros(grid[::-1], int)
    for x, y in points:
        cells[int(y * grid[1] // shape[0]), int(x * grid[0] // shape[1])] += 1
    return cells


def test_coverage_tops_up_the_grid_cells_that_the_strongest_corners_leave_bare():
    import cv2

    rng = np.random.default_rng(7)
    weak = cv2.GaussianBlur(rng.random((240, 340)), (0, 0), 1.5)
    image = 128 + 12 * (weak - weak.mean()) / weak.std()  # faint texture, 12 grey levels rms
    image[:, 250:] = 128  # flat: the grid's right column (x >= 240 of the crop) holds no corner at all
    image[100:140, 100:140], image[110:130, 110:130] = 255, 0  # one strong feature
    image = np.clip(image, 0, 255).astype(np.uint8)
    a, b = image[8:232, 10:330], image[5:229, 2:322]  # the scene moves by (+8, +3) px
    strongest = register(a, b, TrackerConfig(retry_corner_quality=0.0, dense_points=0))
    assert (_tracks_per_cell(strongest.points_a, a.shape) > 0).sum() <= 3  # all at the strong feature
    covered = register(a, b, TrackerConfig(retry_corner_quality=0.0, coverage_grid=(4, 3)))
    cells = _tracks_per_cell(covered.points_a, a.shape)
    assert (cells[:, :3] >= 2).all() and (cells[:, 3] == 0).all()  # every textured cell, no flat one
    assert covered.ok and covered.tracks >= 30
    np.testing.assert_allclose(np.median(covered.points_b - covered.points_a, axis=0), [8.0, 3.0], atol=0.05)
    with pytest.raises(ValueError, match="coverage_grid"):
        TrackerConfig(coverage_grid=(4, 0)).validate()


def test_a_measured_depth_reports_the_covariance_of_its_own_calibration(sequence, monkeypatch):
    """FusedConfig.measured_depth_covariance_scale, not covariance_scale, scales the fit where the depth is
    measured: the same frames, reported with the two factors, differ by their ratio once the floors are off."""

    def estimates(measured_scale: float) -> list:
        fused = FusedConfig(measured_depth_covariance_scale=measured_scale)
        monkeypatch.setattr(PipelineConfig, "fused", property(lambda self: fused))
        cfg = PipelineConfig(exposure_time=sequence.exposure_time, min_angular_stddev=1e-9, min_linear_stddev=1e-9)
        model = OracleModel(sequence.height, sequence.width)
        vimu = VisualImu(config=cfg, model=model)
        out = []
        for f in sequence.frames[:4]:
            model.queue.append((f.sample.flow_fw, f.sample.depth))
            out += vimu.push(f.sample.image, f.stamp_ns * 1e-9, sequence.intrinsics, depth=f.sample.depth)
        return [e for e in out if e.mode == MODE_TWO_NEIGHBOURS]

    shipped, other = estimates(FusedConfig().measured_depth_covariance_scale), estimates(17.8)
    assert shipped and len(shipped) == len(other)
    for a, b in zip(shipped, other, strict=True):
        np.testing.assert_allclose(np.diag(a.covariance), np.diag(b.covariance) * 2.5 / 17.8, rtol=1e-6)
        np.testing.assert_allclose(a.angular_velocity, b.angular_velocity, atol=1e-12)


def test_measured_depth_registers_with_the_coverage_tracker(sequence):
    cfg = PipelineConfig(exposure_time=sequence.exposure_time)
    counts = {}
    for measured in (False, True):
        model = OracleModel(sequence.height, sequence.width)
        vimu = VisualImu(config=cfg, model=model)
        frames = []
        for f in sequence.frames[:3]:
            depth = f.sample.depth if measured else None
            frame = vimu.prepare(f.sample.image, f.stamp_ns * 1e-9, sequence.intrinsics, depth=depth)
            model.queue.append((f.sample.flow_fw, f.sample.depth))
            vimu.estimate_motion(frame)
            vimu.push_frame(frame)
            frames.append(frame)
        counts[measured] = frames[1].registration.tracks
        # registered when frame 0 was resolved, before any estimate: LK started from no predicted rotation
        corners = register(frames[0].track_gray, frames[1].track_gray, MEASURED_DEPTH_TRACKER if measured else None)
        assert frames[1].registration.tracks == corners.tracks
    assert counts[True] > counts[False]


def test_a_second_interval_on_one_side_gives_back_a_known_motion_from_exact_displacements():
    """The terms a frame with a measured depth gets: its previous neighbour 33 ms before, the frame before that
    67 ms before, its next neighbour 33 ms after."""
    v, w = (0.3, -0.2, 0.5), (1.0, -0.5, 2.0)
    terms = [correspondences(v, w, dt, seed=k) for k, dt in enumerate((-0.033, -0.067, 0.033))]
    fit = solve_fused(terms, K, config=FusedConfig(tolerance=1e-7))
    np.testing.assert_allclose(fit.angular, w, atol=1e-4)
    np.testing.assert_allclose(fit.linear, v, atol=1e-4)
    assert fit.rate_measured


def test_a_measured_depth_also_registers_each_frame_to_the_one_before_its_previous_neighbour(sequence, monkeypatch):
    """With a measured depth, every frame that has two earlier frames in the stream (here 2-5, the last one at the
    stream's end) is also registered to the frame before its previous neighbour, over two intervals; its
    neighbours, and so its mode, stay the same. Without one, only neighbours are registered."""
    intervals: list[float] = []
    original = pipeline_module.register

    def spy(gray_a, gray_b, config=None, predicted=None, interval=None):
        intervals.append(interval)
        return original(gray_a, gray_b, config, predicted, interval)

    monkeypatch.setattr(pipeline_module, "register", spy)
    cfg = PipelineConfig(exposure_time=sequence.exposure_time)
    spans = {}
    for measured in (False, True):
        model = OracleModel(sequence.height, sequence.width)
        vimu = VisualImu(config=cfg, model=model)
        intervals.clear()
        out = []
        for f in sequence.frames[:6]:
            model.queue.append((f.sample.flow_fw, f.sample.depth))
            out += vimu.push(f.sample.image, f.stamp_ns * 1e-9, sequence.intrinsics,
                             depth=f.sample.depth if measured else None)  # fmt: skip
        out += vimu.finish()
        assert [e.mode for e in out] == [MODE_ONE_NEIGHBOUR] + [MODE_TWO_NEIGHBOURS] * 4 + [MODE_ONE_NEIGHBOUR]
        spans[measured] = np.round(np.array(intervals) * 30.0)  # in frame intervals
    np.testing.assert_array_equal(spans[False], [1, 1, 1, 1, 1])
    assert sorted(spans[True].tolist()) == [1] * 5 + [2] * 4


# ------------------------------------------------------------------ pipeline
@pytest.fixture(scope="module")
def sequence():
    """A rendered rotating camera (GT flow and depth available), 224x320 like the network input."""
    return render_sequence(800_050, SynthConfig(height=224, width=320), 8, 30.0, "rotation", 0.008)


@pytest.fixture(scope="module")
def mixed_sequence():
    """A rendered camera turning and translating (GT flow and depth available), 224x320 like the network input."""
    return render_sequence(800_050, SynthConfig(height=224, width=320), 8, 30.0, "mixed", 0.008)


def run(sequence, drop=(), flat=(), skip=(), late=(), measured_depth=False, **config):
    """Every frame through VisualImu with the oracle as the network, except the frames in drop and skip, which
    the network does not see (skip: marked as the worker marks the frames its drop policy skips); the frames in
    late are inferred after their push, as the node's pushes can overtake the inference."""
    cfg = PipelineConfig(exposure_time=sequence.exposure_time, **config)
    model = OracleModel(sequence.height, sequence.width)
    vimu = VisualImu(config=cfg, model=model)
    out = []
    for i, f in enumerate(sequence.frames):
        image = np.full_like(f.sample.image, 128) if i in flat else f.sample.image
        frame = vimu.prepare(image, f.stamp_ns * 1e-9, sequence.intrinsics,
                             depth=f.sample.depth if measured_depth else None)  # fmt: skip
        frame.estimate_without_network = i in skip
        if i not in drop and i not in skip and i not in late:
            model.queue.append((f.sample.flow_fw, f.sample.depth))
            vimu.estimate_motion(frame)
        out += vimu.push_frame(frame)
        if i in late:
            model.queue.append((f.sample.flow_fw, f.sample.depth))
            vimu.estimate_motion(frame)
    return out + vimu.finish(), vimu


def test_estimates_from_disagreeing_tracks_are_counted_once_each(sequence, monkeypatch):
    estimates, vimu = run(sequence)
    assert vimu.stats.disagreeing_tracks == 0  # a rendered rotation: the tracks agree (sigma at its 0.2 px floor)
    normal = {e.frame_index: e.covariance for e in estimates}
    strict = dataclasses.replace(PipelineConfig().fused, suspect_track_sigma=0.02)  # below every fit's sigma
    monkeypatch.setattr(PipelineConfig, "fused", property(lambda self: strict))
    estimates, vimu = run(sequence)
    assert vimu.stats.disagreeing_tracks == len(estimates) == 8  # the held first frame's second solve not again
    for e in estimates:
        assert np.all(np.diag(e.covariance)[3:] > 50 * np.diag(normal[e.frame_index])[3:])  # (>= 0.2 / 0.02)^2


def truth(sequence, index: int) -> np.ndarray:
    return sequence.frames[index].sample.angular_velocity


def test_fused_estimates_every_frame_and_says_which_neighbours_it_had(sequence):
    estimates, vimu = run(sequence)
    assert [e.frame_index for e in estimates] == list(range(8))
    assert [e.mode for e in estimates] == [MODE_ONE_NEIGHBOUR] + [MODE_TWO_NEIGHBOURS] * 6 + [MODE_ONE_NEIGHBOUR]
    assert vimu.stats.modes == {MODE_TWO_NEIGHBOURS: 6, MODE_ONE_NEIGHBOUR: 2, MODE_BLUR: 0, MODE_NOT_INFERRED: 0}
    errors = [np.linalg.norm(e.angular_velocity - truth(sequence, e.frame_index)) for e in estimates]
    speeds = [np.linalg.norm(truth(sequence, i)) for i in range(8)]
    assert np.sqrt(np.mean(np.square(errors))) < 0.1 * np.sqrt(np.mean(np.square(speeds)))
    assert all(not e.ambiguous and e.direction.margin == 1.0 for e in estimates)


def test_a_streams_first_estimate_comes_with_the_second_and_its_ends_match_its_middle(sequence):
    cfg = PipelineConfig(exposure_time=sequence.exposure_time)
    model = OracleModel(sequence.height, sequence.width)
    vimu = VisualImu(config=cfg, model=model)
    released = []
    for f in sequence.frames[:4]:
        model.queue.append((f.sample.flow_fw, f.sample.depth))
        released.append([e.frame_index for e in vimu.push(f.sample.image, f.stamp_ns * 1e-9, sequence.intrinsics)])
    assert released == [[], [], [0, 1], [2]]  # frame 0 waits for frame 1's rate, measured with frame 2
    for estimator in ("fused", "frames"):
        estimates, vimu = run(sequence, estimator=estimator)
        assert vimu.stats.modes[MODE_ONE_NEIGHBOUR] == 2 and vimu.stats.estimates_out == 8  # counted once
        errors = [np.linalg.norm(e.angular_velocity - truth(sequence, e.frame_index)) for e in estimates]
        # the ends, one neighbour each, carried to the frame by the adjacent frame's rate: 0.041-0.050 rad/s
        # against 0.042-0.051 inside (without the rate 0.059-0.093, 1.4-1.8 x)
        assert max(errors[0], errors[-1]) < 1.15 * np.median(errors[1:-1])


def test_a_held_first_estimate_whose_second_solve_fails_comes_out_as_first_solved_and_counts_no_failure(
    sequence, monkeypatch
):
    import blur_imu_ros.pipeline as pipeline

    calls = []

    def failing_second_solve_of_frame_0(terms, *args, **kwargs):
        calls.append(len(terms))
        if len(calls) == 3:  # frame 0 (next only), frame 1 (both), frame 0 again with frame 1's rate
            raise ValueError("too few correspondences")
        return solve_fused(terms, *args, **kwargs)

    reference, _ = run(sequence)
    monkeypatch.setattr(pipeline, "solve_fused", failing_second_solve_of_frame_0)
    estimates, vimu = run(sequence)
    assert calls[:3] == [1, 2, 1] and vimu.stats.registration_failures == 0 and vimu.stats.estimates_out == 8
    assert [e.frame_index for e in estimates] == list(range(8))
    assert not np.allclose(estimates[0].angular_velocity, reference[0].angular_velocity)  # the first solve's
    np.testing.assert_allclose(estimates[1].angular_velocity, reference[1].angular_velocity)


def test_covariance_grows_as_neighbours_drop_out(sequence):
    def angular_variance(estimates) -> dict[int, float]:
        return {e.frame_index: float(np.trace(e.covariance[3:, 3:])) for e in estimates}

    # frames alone: an exact (oracle) blur term would itself pin the velocity at the frame
    two = angular_variance(run(sequence, estimator="frames")[0])
    one = angular_variance(run(sequence, estimator="frames", disambiguation="previous_only")[0])  # previous only
    for k in range(1, 7):
        # one interval shows the average over it, not the velocity at the frame: the rate prior's spread
        assert 10 * two[k] < one[k]


def test_the_lk_prediction_carries_the_last_angular_velocity_with_the_acceleration_its_solve_measured(sequence):
    """Registering frames 1 and 2 after frame 0's estimate: LK starts where w + alpha * lead turns the camera
    over their interval, lead (s) from frame 0's mid-exposure to the interval's middle; an acceleration measured
    on another frame is not carried."""
    cfg = PipelineConfig(exposure_time=sequence.exposure_time)
    vimu = VisualImu(config=cfg, model=OracleModel(sequence.height, sequence.width))
    frames = [vimu.prepare(f.sample.image, f.stamp_ns * 1e-9, sequence.intrinsics) for f in sequence.frames[:3]]
    w, alpha = np.array([0.5, -2.0, 1.0]), np.array([30.0, 10.0, -20.0])  # rad/s, rad/s^2
    vimu._resolver.last_velocity = np.concatenate([[0.1, 0.0, 0.0], w])
    vimu._resolver.last_frame = (0, frames[0].mid_stamp)
    before, after = frames[1], frames[2]
    dt = after.mid_stamp - before.mid_stamp
    lead = 0.5 * (before.mid_stamp + after.mid_stamp) - frames[0].mid_stamp
    assert lead == pytest.approx(1.5 / 30.0, rel=1e-3)
    kmat = before.intrinsics.matrix()

    def turned_by(rotation_vector: np.ndarray) -> np.ndarray:
        rot = expm(np.cross(np.eye(3), rotation_vector))
        return kmat @ rot.T @ np.linalg.inv(kmat)

    for rate_frame, angular in ((0, w + alpha * lead), (5, w)):
        vimu._resolver.last_two_sided = _TwoSidedSolve(rate_frame, np.concatenate([np.zeros(3), alpha]), False)
        predicted = vimu._predicted_homography(before, after)
        np.testing.assert_allclose(predicted, turned_by(angular * dt), rtol=1e-6, atol=1e-9)
    # frame 0's acceleration moves the prediction of the image centre by 10.2 px
    centre = np.array([kmat[0, 2], kmat[1, 2], 1.0])
    moved = [h @ centre for h in (turned_by((w + alpha * lead) * dt), turned_by(w * dt))]
    assert np.linalg.norm(moved[0][:2] / moved[0][2] - moved[1][:2] / moved[1][2]) > 10.0


def test_a_frame_skipped_by_the_drop_policy_still_serves_as_a_neighbour(sequence):
    estimates, vimu = run(sequence, drop=(3,))
    assert 3 not in [e.frame_index for e in estimates] and vimu.stats.frames_without_motion == 1
    by_index = {e.frame_index: e for e in estimates}
    assert by_index[2].mode == by_index[4].mode == MODE_TWO_NEIGHBOURS  # frame 3's image registered


def _twist(estimate) -> np.ndarray:
    return np.concatenate([estimate.angular_velocity, estimate.linear_velocity])


def test_a_frame_the_network_skipped_is_solved_from_its_registrations_with_its_neighbours_depth(mixed_sequence):
    # frame 3 as the worker's drop policy leaves it (estimate_without_network): its points' depth from frame 2's
    # network depth where frame 2 sees them, no blur term; about what the frames estimator gives with the frame's
    # own depth. Frame 4's inference ends after its push, as the node's often does: frame 2 serves both sides.
    frames = {e.frame_index: e for e in run(mixed_sequence, estimator="frames")[0]}
    fused = {e.frame_index: e for e in run(mixed_sequence)[0]}
    for late in ((), (4,)):
        estimates, vimu = run(mixed_sequence, skip=(3,), late=late)
        by_index = {e.frame_index: e for e in estimates}
        skipped = by_index[3]
        assert skipped.mode == MODE_NOT_INFERRED and skipped.inference_s == 0.0
        assert vimu.stats.modes[MODE_NOT_INFERRED] == 1 and vimu.stats.frames_without_motion == 0
        np.testing.assert_allclose(_twist(skipped), _twist(frames[3]), atol=0.01)  # measured 0.005
        # two sides, as frames': variances within 1.6 % (off-diagonal terms within 14 %, with frame 4 late: the
        # network depth's shared errors, FusedConfig.depth_mode_sigma, follow the depth the frame borrows)
        np.testing.assert_allclose(np.diag(skipped.covariance), np.diag(frames[3].covariance), rtol=0.1)
        sample = mixed_sequence.frames[3].sample
        assert np.abs(skipped.angular_velocity - sample.angular_velocity).max() < 0.07  # measured 0.043 of 1.2 rad/s
        assert np.abs(skipped.linear_velocity - sample.linear_velocity).max() < 0.05  # measured 0.032 of 0.63 m/s
        np.testing.assert_allclose(_twist(by_index[2]), _twist(fused[2]), atol=1e-3)  # frame 2's as before


def test_a_skipped_frame_with_a_measured_depth_is_solved_with_its_own_depth(mixed_sequence):
    skipped = {e.frame_index: e for e in run(mixed_sequence, skip=(3,), measured_depth=True)[0]}[3]
    assert skipped.mode == MODE_NOT_INFERRED
    sample = mixed_sequence.frames[3].sample
    assert np.abs(skipped.angular_velocity - sample.angular_velocity).max() < 0.015  # measured 0.006
    assert np.abs(skipped.linear_velocity - sample.linear_velocity).max() < 0.012  # measured 0.004


def test_a_skipped_frame_between_two_skipped_ones_has_no_depth_and_no_estimate(mixed_sequence):
    estimates, vimu = run(mixed_sequence, skip=(3, 4, 5))
    by_index = {e.frame_index: e for e in estimates}
    assert 4 not in by_index and vimu.stats.frames_without_motion == 1
    assert by_index[3].mode == by_index[5].mode == MODE_NOT_INFERRED  # from frames 2 and 6


def test_the_blur_estimator_leaves_a_skipped_frame_without_an_estimate(mixed_sequence):
    estimates, vimu = run(mixed_sequence, skip=(3,), estimator="blur")
    assert 3 not in [e.frame_index for e in estimates] and vimu.stats.frames_without_motion == 1


def test_a_failed_registration_falls_back_to_one_neighbour_then_to_the_blur(sequence):
    estimates, vimu = run(sequence, flat=(4,))
    by_index = {e.frame_index: e for e in estimates}
    assert by_index[3].mode == by_index[5].mode == MODE_ONE_NEIGHBOUR
    assert by_index[4].mode == MODE_BLUR  # neither registration of the flat frame holds
    assert vimu.stats.registration_failures >= 2 and "good tracks" in vimu.stats.last_registration_failure
    frames_only, vimu = run(sequence, flat=(4,), estimator="frames")
    assert 4 not in [e.frame_index for e in frames_only] and vimu.stats.frames_without_motion == 1


def test_a_blur_fallback_reports_the_spread_about_what_the_tracks_last_measured(sequence):
    # frame 4 is flat: fused falls back to its blur, whose covariance must span the gap d to frame 3's
    # registered estimate and that estimate's own covariance P (the network reads long blur short)
    fused = {e.frame_index: e for e in run(sequence, flat=(4,))[0]}
    blur = {e.frame_index: e for e in run(sequence, flat=(4,), estimator="blur")[0]}
    assert fused[4].mode == MODE_BLUR and fused[3].mode == MODE_ONE_NEIGHBOUR
    d = np.concatenate([fused[4].linear_velocity - fused[3].linear_velocity,
                        fused[4].angular_velocity - fused[3].angular_velocity])  # fmt: skip
    np.testing.assert_allclose(fused[4].angular_velocity, blur[4].angular_velocity)
    np.testing.assert_allclose(fused[4].covariance, blur[4].covariance + np.outer(d, d) + fused[3].covariance)
    # before any registration held (a flat first frame): the velocity priors' variances are added
    first = run(sequence, flat=(0,))[0][0]
    first_blur = run(sequence, flat=(0,), estimator="blur")[0][0]
    cfg = PipelineConfig()
    prior = np.square([cfg.linear_velocity_prior] * 3 + [cfg.angular_velocity_prior] * 3)
    np.testing.assert_allclose(np.diag(first.covariance - first_blur.covariance), prior)


def test_a_gap_over_max_frame_gap_ends_the_stream_and_its_last_frame_has_one_neighbour(sequence):
    gapped = dataclasses.replace(sequence, frames=[
        dataclasses.replace(f, stamp_ns=f.stamp_ns + (10**9 if i >= 4 else 0)) for i, f in enumerate(sequence.frames)
    ])  # fmt: skip
    estimates, vimu = run(gapped)
    modes = {e.frame_index: e.mode for e in estimates}
    assert modes[3] == modes[4] == MODE_ONE_NEIGHBOUR and vimu.stats.resets == 1


def test_blur_estimator_is_unchanged_by_the_registrations(sequence):
    estimates, vimu = run(sequence, estimator="blur")
    assert {e.mode for e in estimates} == {MODE_BLUR} and vimu.stats.registration_failures == 0
