"""Direction disambiguation: rendered blurred sequences of a textured plane under constant motion."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from blur_imu_ros.disambiguation import DirectionCheck, gray_small, resolve_direction
from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.solver import flow_from_motion

H, W = 112, 160  # the direction check's gray-copy size
K = Intrinsics(125.0, 121.0, 79.5, 55.5)
SUBFRAMES = 6  # virtual sharp images averaged into one blurred frame (paper Eq. 2)
THRESHOLD = 0.02
_V, _U = np.mgrid[0:H, 0:W].astype(np.float64)
_RAYS = np.stack([(_U - K.cx) / K.fx, (_V - K.cy) / K.fy, np.ones_like(_U)])  # (3,H,W), z = 1


def texture(rng: np.random.Generator, shape=(256, 384)) -> np.ndarray:
    """Gray texture (0..255) with detail at three scales."""
    out = np.zeros(shape, np.float32)
    for sigma in (0.7, 2.0, 6.0):
        out += cv2.GaussianBlur(rng.normal(size=shape).astype(np.float32), (0, 0), sigma) * sigma
    return (out - out.min()) / (out.max() - out.min()) * 255.0


class PlaneScene:
    """A textured plane n.X = dist (world = camera frame at s = 0), camera R(s) = exp([omega s]),
    t(s) = vel s: constant angular velocity and constant world-frame linear velocity."""

    def __init__(self, tex, normal, dist, omega, vel):
        self.tex, self.normal, self.dist, self.omega, self.vel = tex, normal, dist, omega, vel

    def sharp(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Gray image and depth (m) seen at time s (s): ray-plane intersection, texture lookup."""
        rot, _ = cv2.Rodrigues(self.omega * s)
        t = self.vel * s
        rays = np.tensordot(rot, _RAYS, axes=1)
        depth = (self.dist - self.normal @ t) / np.tensordot(self.normal, rays, axes=1)
        pts = t[:, None, None] + depth * rays
        th, tw = self.tex.shape
        map_x = (K.fx * pts[0] / pts[2] + (tw - 1) / 2).astype(np.float32)
        map_y = (K.fy * pts[1] / pts[2] + (th - 1) / 2).astype(np.float32)
        return cv2.remap(self.tex, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT101), depth

    def blurred(self, s0: float, tau: float) -> np.ndarray:
        """The exposure [s0, s0 + tau] as the mean of sharp sub-frames."""
        return np.mean([self.sharp(s0 + tau * k / (SUBFRAMES - 1))[0] for k in range(SUBFRAMES)], axis=0)

    def exposure_flow(self, s0: float, tau: float) -> np.ndarray:
        """Linearised flow (2,H,W) px over the exposure starting at s0, forward in time."""
        rot, _ = cv2.Rodrigues(self.omega * s0)
        _, depth = self.sharp(s0)
        return flow_from_motion(depth, K, rot.T @ self.vel * tau, self.omega * tau).astype(np.float32)


def _random_trial(rng: np.random.Generator, tex: np.ndarray) -> dict:
    normal = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 1.0])
    omega, vel = rng.normal(size=3), rng.normal(size=3)
    scene = PlaneScene(
        tex,
        normal / np.linalg.norm(normal),
        rng.uniform(1.5, 4.0),
        omega * rng.uniform(0.3, 3.0) / np.linalg.norm(omega),
        vel * rng.uniform(0.0, 1.0) / np.linalg.norm(vel),
    )
    tau = rng.uniform(0.005, 0.02)
    dt_prev, dt_next = (1 / 30) * rng.uniform(0.9, 1.1, 2)  # jittered stamps
    frames = [scene.blurred(s, tau) + rng.normal(0, 1.0, (H, W)).astype(np.float32)
              for s in (0.0, dt_prev, dt_prev + dt_next)]  # fmt: skip
    return dict(frames=frames, flow=scene.exposure_flow(dt_prev, tau), tau=tau, dt_prev=dt_prev, dt_next=dt_next)


@pytest.fixture(scope="module")
def trials() -> list[dict]:
    """100 random constant-motion triples: |omega| 0.3-3 rad/s, |v| <= 1 m/s, tau 5-20 ms, ~30 fps."""
    rng = np.random.default_rng(3)
    tex = texture(rng)
    return [_random_trial(rng, tex) for _ in range(100)]


def _check(trial, *, previous=True, following=True, reverse=False, flow_sign=1.0, threshold=THRESHOLD,
           prior_sign=None) -> DirectionCheck:  # fmt: skip
    prev, cur, nxt = trial["frames"]
    dt_prev, dt_next = trial["dt_prev"], trial["dt_next"]
    if reverse:  # the sequence played backwards: neighbours and intervals swap
        prev, nxt, dt_prev, dt_next = nxt, prev, dt_next, dt_prev
    return resolve_direction(
        cur,
        flow_sign * trial["flow"],
        trial["tau"],
        previous=prev if previous else None,
        dt_previous=dt_prev if previous else None,
        following=nxt if following else None,
        dt_following=dt_next if following else None,
        threshold=threshold,
        prior_sign=prior_sign,
    )


def _confident_with_sign(checks: list[DirectionCheck], sign: int) -> int:
    return sum(c.sign == sign and not c.ambiguous and c.margin * sign > THRESHOLD for c in checks)


@pytest.mark.parametrize(
    ("previous", "following"), [(True, True), (True, False), (False, True)], ids=["three_frame", "previous", "next"]
)
def test_right_sign_with_margin_in_99_percent_of_trials(trials, previous, following):
    checks = [_check(t, previous=previous, following=following) for t in trials]
    assert _confident_with_sign(checks, +1) >= 99
    assert all(c.error_forward < c.error_backward for c in checks if c.sign == 1 and not c.ambiguous)


def test_frames_in_reverse_order_flip_the_sign(trials):
    checks = [_check(t, reverse=True) for t in trials]
    assert _confident_with_sign(checks, -1) >= 99


def test_negated_flow_flips_the_sign_and_the_margin(trials):
    for trial in trials[:20]:
        forward = _check(trial)
        backward = _check(trial, flow_sign=-1.0)
        assert backward.sign == -forward.sign
        assert backward.margin == pytest.approx(-forward.margin, abs=1e-6)
        assert backward.error_forward == pytest.approx(forward.error_backward, rel=1e-6)


def test_no_neighbour_is_ambiguous_and_honours_the_prior(trials):
    trial = trials[0]
    for prior, expected in ((None, 1), (1, 1), (-1, -1)):
        check = _check(trial, previous=False, following=False, prior_sign=prior)
        assert check.ambiguous
        assert check.sign == expected
        assert check.margin == 0.0
        assert math.isnan(check.error_forward) and math.isnan(check.error_backward)


def test_margin_below_threshold_is_ambiguous_and_takes_the_prior(trials):
    trial = trials[0]
    zero_flow = 0.0 * trial["flow"]  # both warps identical: no evidence either way
    check = resolve_direction(trial["frames"][1], zero_flow, trial["tau"], previous=trial["frames"][0],
                              dt_previous=trial["dt_prev"], prior_sign=-1)  # fmt: skip
    assert check.ambiguous and check.sign == -1 and check.margin == 0.0
    confident = _check(trial, prior_sign=-1)
    assert not confident.ambiguous and confident.sign == 1  # a clear margin overrides the prior
    strict = _check(trial, prior_sign=-1, threshold=0.999)
    assert strict.ambiguous and strict.sign == -1


def test_flow_leaving_the_image_entirely_is_ambiguous():
    frame = np.random.default_rng(0).uniform(0, 255, (H, W)).astype(np.float32)
    flow = np.zeros((2, H, W), np.float32)
    flow[0] = 100.0  # x (dt/tau) = 1000 px: no pixel stays inside
    check = resolve_direction(frame, flow, 0.01, following=frame, dt_following=0.1, prior_sign=-1)
    assert check.ambiguous and check.sign == -1 and check.margin == 0.0


def test_gray_small_converts_and_area_resizes():
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 200, 100, 50
    rgb[:2, :3] = 0
    small = gray_small(rgb, (2, 3))
    assert small.dtype == np.float32 and small.shape == (2, 3)
    gray = round(0.299 * 200 + 0.587 * 100 + 0.114 * 50)  # cv2 RGB2GRAY weights
    # each output pixel averages a 2x2 block; the black block covers output (0,0) and half of (0,1)
    np.testing.assert_allclose(small, [[0, gray / 2, gray], [gray, gray, gray]], atol=0.01)
    gray_in = np.arange(24, dtype=np.float32).reshape(4, 6)
    np.testing.assert_allclose(gray_small(gray_in, (2, 3)), gray_in.reshape(2, 2, 3, 2).mean(axis=(1, 3)))
    assert gray_small(gray_in[..., None], (2, 3)).shape == (2, 3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(flow=np.zeros((2, 5, 5))), "flow has shape"),
        (dict(exposure_time=0.0), "exposure_time"),
        (dict(following=np.zeros((H, W)), dt_following=None), "dt_following"),
        (dict(previous=np.zeros((H, W)), dt_previous=-0.03), "dt_previous"),
        (dict(previous=np.zeros((5, 5)), dt_previous=0.03), "previous has shape"),
        (dict(threshold=1.0), "threshold"),
        (dict(prior_sign=0), "prior_sign"),
    ],
)
def test_bad_input_raises_clear_errors(kwargs, message):
    args = dict(frame=np.zeros((H, W), np.float32), flow=np.zeros((2, H, W), np.float32), exposure_time=0.01)
    args.update(kwargs)
    frame, flow, tau = args.pop("frame"), args.pop("flow"), args.pop("exposure_time")
    with pytest.raises(ValueError, match=message):
        resolve_direction(frame, flow, tau, **args)


def test_gray_small_rejects_other_layouts():
    with pytest.raises(ValueError, match="RGB"):
        gray_small(np.zeros((4, 6, 4), np.uint8), (2, 3))
    with pytest.raises(ValueError, match="at least"):
        gray_small(np.zeros((4, 6), np.uint8), (1, 3))
