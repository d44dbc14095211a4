"""Classical two-frame visual odometry, the benchmark's baseline (OpenCV only, no learning).

Between neighbouring frames a and b: Shi-Tomasi corners of a (``goodFeaturesToTrack``) tracked into b with
pyramidal Lucas-Kanade (``calcOpticalFlowPyrLK``) and checked by tracking back (forward-backward error).
Two motion models are fitted to the tracks:

- general motion: the essential matrix by robust sampling (``findEssentialMat``; MAGSAC++ by default, classic
  RANSAC on request) and ``recoverPose`` (rotation and the direction of translation, cheirality-checked);
- rotation only: the homography K R K^-1 of a camera that only rotates. ``findHomography`` (same sampler) picks
  the candidate inliers, R is the least-squares rotation (Kabsch) between their bearing vectors, and every
  track is then scored against K R K^-1 with the same pixel threshold.

Model selection by Torr's GRIC (geometric robust information criterion): each model's robust sum of
squared residuals in units of the tracking noise ``track_noise_px`` (the rotation model's transfer error,
the essential matrix's Sampson distance), plus a penalty for the dimension of the model's manifold and its
number of parameters. When the rotation-only model wins the pair is rotation-dominated: the direction of
translation is unobservable and is reported as zero. Otherwise the essential matrix's motion is used.
Monocular two-view geometry has no scale: the caller supplies the distance the camera travelled
between the two frames (from ground truth, as the paper does for its multi-frame baselines).

Velocities at frame i come from centred finite differences of the relative poses of frames i-1 and i+1
seen from frame i, over their stamps; a one-sided difference where a neighbour or its pair is missing.
A frame whose pairs both failed gets no estimate (NaN): failures are counted, not hidden.

Conventions (docs/design.md): camera motion from a to b in a's optical frame (REP 103), a static point X in a's
coordinates is seen at X_b = R^T (X - t); rotations are rotation vectors (rad), translations in metres.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypedDict

import cv2
import numpy as np

from ..intrinsics import Intrinsics
from ..registration import TrackerConfig, track_corners

if TYPE_CHECKING:
    from typing_extensions import Unpack

ESSENTIAL = "essential"
ROTATION = "rotation"
FAILED = "failed"
ESTIMATORS = {"magsac": cv2.USAC_MAGSAC, "ransac": cv2.RANSAC}


@dataclass(frozen=True)
class VoConfig:
    """Settings of the two-frame VO baseline (pixels of the input images).

    max_corners / corner_quality / corner_distance / corner_block: goodFeaturesToTrack.
    lk_window / lk_levels: calcOpticalFlowPyrLK window side and pyramid levels (enough for tens of px).
    max_fb_error: tracks whose forward-backward error exceeds this are dropped (px).
    estimator: robust estimator of both models, "magsac" (OpenCV's USAC MAGSAC++, the default: markedly more
        accurate essential matrices on few tracks) or "ransac" (classic RANSAC).
    ransac_threshold: inlier distance of both models (px); ransac_confidence: RANSAC confidence.
    min_tracks: fewer good tracks (or inliers of the chosen model) than this make the pair a failure.
    track_noise_px: standard deviation of the tracks' noise assumed by the model selection (GRIC).
    """

    max_corners: int = 600
    corner_quality: float = 0.001
    corner_distance: float = 7.0
    corner_block: int = 7
    lk_window: int = 21
    lk_levels: int = 4
    max_fb_error: float = 1.0
    estimator: str = "magsac"
    ransac_threshold: float = 1.0
    ransac_confidence: float = 0.999
    min_tracks: int = 20
    track_noise_px: float = 0.3

    def validate(self) -> None:
        """Raise ValueError naming the bad setting."""
        checks = [
            (self.max_corners >= 8, "max_corners must be >= 8"),
            (0 < self.corner_quality < 1, "corner_quality must be in (0, 1)"),
            (self.lk_window >= 5 and self.lk_levels >= 0, "lk_window must be >= 5 px and lk_levels >= 0"),
            (self.max_fb_error > 0 and self.ransac_threshold > 0, "max_fb_error and ransac_threshold must be > 0 px"),
            (self.estimator in ESTIMATORS, f"estimator must be one of {tuple(ESTIMATORS)}"),
            (0 < self.ransac_confidence < 1, "ransac_confidence must be in (0, 1)"),
            (self.min_tracks >= 8, "min_tracks must be >= 8 (the essential matrix needs 5 points, RANSAC more)"),
            (self.track_noise_px > 0, "track_noise_px must be > 0 px"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"{message} (VoConfig: {self})")

    @property
    def tracker(self) -> TrackerConfig:
        """The shared corner tracker's settings (min_tracks is checked per model here, not by the tracker)."""
        return TrackerConfig(
            max_corners=self.max_corners,
            corner_quality=self.corner_quality,
            corner_distance=self.corner_distance,
            corner_block=self.corner_block,
            lk_window=self.lk_window,
            lk_levels=self.lk_levels,
            max_fb_error=self.max_fb_error,
        )


@dataclass(frozen=True)
class PairMotion:
    """Camera motion from frame a to frame b, in a's optical frame, before scaling.

    rotation: (3,) rad, rotation vector. direction: (3,) unit translation direction (zeros for the
    rotation-only model or a failure). model: "essential", "rotation" or "failed" (reason says why).
    tracks: good LK tracks; inliers: tracks the chosen model explains; rotation_inliers / essential_inliers:
    each model's RANSAC inliers; gric_rotation / gric_essential: the selection criterion (lower wins);
    parallax_px: median distance of the tracks from where the rotation-only model puts them (translation
    parallax plus tracking noise).
    """

    rotation: np.ndarray
    direction: np.ndarray
    model: str
    tracks: int
    inliers: int = 0
    rotation_inliers: int = 0
    essential_inliers: int = 0
    gric_rotation: float = float("nan")
    gric_essential: float = float("nan")
    parallax_px: float = float("nan")
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.model != FAILED


class _Evidence(TypedDict, total=False):
    """PairMotion's model-selection fields."""

    rotation_inliers: int
    essential_inliers: int
    gric_rotation: float
    gric_essential: float
    parallax_px: float


def _failed(tracks: int, reason: str, **info: Unpack[_Evidence]) -> PairMotion:
    return PairMotion(np.zeros(3), np.zeros(3), FAILED, tracks, reason=reason, **info)


def to_gray(image: np.ndarray) -> np.ndarray:
    """uint8 gray copy of an HxW or HxWx3 RGB uint8 image."""
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"VO baseline needs an HxW or HxWx3 uint8 RGB image, got {image.dtype} {image.shape}")
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def track(gray_a: np.ndarray, gray_b: np.ndarray, config: VoConfig) -> tuple[np.ndarray, np.ndarray]:
    """Corners of a and where they are in b, (N,2) float32 px each, forward-backward checked."""
    return track_corners(gray_a, gray_b, config.tracker)


def _bearings(points: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Unit bearing vectors (N,3) of pixels (N,2)."""
    b = np.column_stack([(points[:, 0] - k.cx) / k.fx, (points[:, 1] - k.cy) / k.fy, np.ones(len(points))])
    return b / np.linalg.norm(b, axis=1, keepdims=True)


def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rotation R (3,3) minimising sum |dst - R src|^2 over rows of unit vectors."""
    u, _, vt = np.linalg.svd(dst.T @ src)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _rotation_residuals(p_a: np.ndarray, p_b: np.ndarray, r_points: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Pixel distance of each p_b from K R K^-1 p_a (R maps a's coordinates to b's)."""
    x = _bearings(p_a, k) @ r_points.T
    z = np.where(np.abs(x[:, 2]) > 1e-9, x[:, 2], 1e-9)
    u = k.fx * x[:, 0] / z + k.cx
    v = k.fy * x[:, 1] / z + k.cy
    err = np.hypot(u - p_b[:, 0], v - p_b[:, 1])
    return np.where(x[:, 2] > 0, err, np.inf)


def fit_rotation(p_a: np.ndarray, p_b: np.ndarray, k: Intrinsics, config: VoConfig) -> tuple[np.ndarray, np.ndarray]:
    """Rotation-only model: R (3,3) mapping a's coordinates to b's, and its inlier mask over the tracks."""
    _, mask = cv2.findHomography(
        p_a, p_b, ESTIMATORS[config.estimator], config.ransac_threshold, confidence=config.ransac_confidence
    )
    seed = np.ones(len(p_a), bool) if mask is None else mask.ravel().astype(bool)
    if seed.sum() < 3:
        seed = np.ones(len(p_a), bool)
    r = np.eye(3)
    inliers = seed
    for _ in range(2):  # fit on the candidate inliers, re-score all tracks, refit once on the final inliers
        r = _kabsch(_bearings(p_a[inliers], k), _bearings(p_b[inliers], k))
        scored = _rotation_residuals(p_a, p_b, r, k) < config.ransac_threshold
        if scored.sum() < 3:
            break
        inliers = scored
    return r, inliers


def fit_essential(p_a: np.ndarray, p_b: np.ndarray, k: Intrinsics, config: VoConfig):
    """General motion: (E (3,3), R (3,3), t (3,) unit, inlier mask) with X_b = R X_a + t, or None on failure."""
    kmat = k.matrix()
    e, mask = cv2.findEssentialMat(
        p_a, p_b, kmat, ESTIMATORS[config.estimator], config.ransac_confidence, config.ransac_threshold
    )
    if e is None or mask is None or e.shape[0] < 3 or not mask.any():
        return None
    e = e[:3]
    # distanceThresh in baselines: a short baseline puts most points beyond recoverPose's default of 50,
    # which would leave too few to decide between the four decompositions
    _, r, t, _, _ = cv2.recoverPose(e, p_a, p_b, kmat, distanceThresh=1e6, mask=mask.copy())
    return e, r, t.ravel() / max(float(np.linalg.norm(t)), 1e-12), mask.ravel() > 0


def sampson_distance(e: np.ndarray, p_a: np.ndarray, p_b: np.ndarray, k: Intrinsics) -> np.ndarray:
    """First-order geometric distance (px) of each correspondence from the epipolar constraint of E."""
    kinv = np.linalg.inv(k.matrix())
    f = kinv.T @ e @ kinv
    x_a = np.column_stack([p_a, np.ones(len(p_a))])
    x_b = np.column_stack([p_b, np.ones(len(p_b))])
    fx_a = x_a @ f.T
    ftx_b = x_b @ f
    num = np.sum(x_b * fx_a, axis=1) ** 2
    den = fx_a[:, 0] ** 2 + fx_a[:, 1] ** 2 + ftx_b[:, 0] ** 2 + ftx_b[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-30))


def gric(residuals: np.ndarray, sigma: float, manifold_dim: int, parameters: int) -> float:
    """Torr's GRIC of a two-view model: residuals (px, geometric), correspondences live in R^4."""
    n = len(residuals)
    rho = np.minimum((residuals / sigma) ** 2, 2.0 * (4 - manifold_dim))
    return float(rho.sum() + np.log(4.0) * manifold_dim * n + np.log(4.0 * n) * parameters)


def pair_motion(
    image_a: np.ndarray, image_b: np.ndarray, intrinsics: Intrinsics, config: VoConfig | None = None
) -> PairMotion:
    """Camera motion from frame a to frame b (same camera, images HxW(x3) uint8) by two-view geometry."""
    cfg = config or VoConfig()
    cfg.validate()
    intrinsics.validate()
    p_a, p_b = track(to_gray(image_a), to_gray(image_b), cfg)
    n = len(p_a)
    if n < cfg.min_tracks:
        return _failed(n, f"{n} good tracks < min_tracks {cfg.min_tracks} (texture-poor or heavily blurred frames)")
    r_rot, rot_mask = fit_rotation(p_a, p_b, intrinsics, cfg)
    transfer = _rotation_residuals(p_a, p_b, r_rot, intrinsics)
    essential = fit_essential(p_a, p_b, intrinsics, cfg)
    n_rot = int(rot_mask.sum())
    n_ess = 0 if essential is None else int(essential[3].sum())
    # a homography's geometric error in R^4 is the one-image transfer error / sqrt(2)
    g_rot = gric(np.minimum(transfer, 1e6) / np.sqrt(2.0), cfg.track_noise_px, 2, 3)
    g_ess = (
        math.inf
        if essential is None
        else gric(sampson_distance(essential[0], p_a, p_b, intrinsics), cfg.track_noise_px, 3, 5)
    )
    info = _Evidence(
        rotation_inliers=n_rot,
        essential_inliers=n_ess,
        gric_rotation=g_rot,
        gric_essential=g_ess,
        parallax_px=float(np.median(transfer)),
    )
    if g_rot <= g_ess:
        if n_rot < cfg.min_tracks:
            return _failed(n, f"rotation model explains {n_rot} tracks < min_tracks {cfg.min_tracks}", **info)
        # R maps a's coordinates to b's: the camera rotated by R^T (docs/design.md convention X_b = R_c^T X_a)
        rotation = cv2.Rodrigues(r_rot.T)[0].ravel()
        return PairMotion(rotation, np.zeros(3), ROTATION, n, n_rot, **info)
    _, r_pts, t_pts, _ = essential
    if n_ess < cfg.min_tracks:
        return _failed(n, f"essential matrix explains {n_ess} tracks < min_tracks {cfg.min_tracks}", **info)
    rotation = cv2.Rodrigues(r_pts.T)[0].ravel()
    direction = -r_pts.T @ t_pts  # camera centre of b in a's frame: X_b = R X_a + t  =>  c_b = -R^T t
    return PairMotion(rotation, direction / np.linalg.norm(direction), ESSENTIAL, n, n_ess, **info)


@dataclass
class VoResult:
    """Per-frame velocities of the camera (optical frame of each frame), NaN where the frame failed.

    stamps: (N,) s, the frames' mid-exposure stamps; angular (N,3) rad/s; linear (N,3) m/s (NaN when no
    distance was available); pairs: the N-1 pair motions between neighbours; seconds: wall time of the VO.
    """

    stamps: np.ndarray
    angular: np.ndarray
    linear: np.ndarray
    pairs: list[PairMotion] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def failed_frames(self) -> int:
        return int(np.isnan(self.angular).any(axis=1).sum())

    @property
    def failed_pairs(self) -> int:
        return sum(not p.ok for p in self.pairs)

    def model_counts(self) -> dict[str, int]:
        """How many pairs each model (essential, rotation, failed) handled."""
        return {m: sum(p.model == m for p in self.pairs) for m in (ESSENTIAL, ROTATION, FAILED)}


def _pose(pair: PairMotion, distance: float) -> tuple[np.ndarray, np.ndarray]:
    """(R (3,3), t (3,) m) of a pair, camera motion a -> b in a's frame."""
    return cv2.Rodrigues(pair.rotation)[0], pair.direction * distance


def finite_difference_velocities(
    stamps: np.ndarray, pairs: Sequence[PairMotion], distances: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Angular (N,3) rad/s and linear (N,3) m/s at each frame from its neighbours' relative poses.

    stamps (N,) s; pairs[i] the motion from frame i to i+1 (in i's frame); distances (N-1,) m travelled
    between them (NaN: linear velocity unknown). Frame i's velocity is the centred difference of the poses
    of frames i+1 and i-1 seen from frame i (one-sided where one pair failed; NaN when both did).
    """
    n = len(stamps)
    angular = np.full((n, 3), np.nan)
    linear = np.full((n, 3), np.nan)
    for i in range(n):
        ahead = pairs[i] if i < n - 1 and pairs[i].ok else None
        behind = pairs[i - 1] if i > 0 and pairs[i - 1].ok else None
        if ahead is None and behind is None:
            continue
        t_ahead = stamps[i + 1] if ahead is not None else stamps[i]
        t_behind = stamps[i - 1] if behind is not None else stamps[i]
        rot_sum = np.zeros(3)
        trans_sum = np.zeros(3)
        if ahead is not None:  # pose of frame i+1 in frame i
            _, t = _pose(ahead, distances[i])
            rot_sum += ahead.rotation
            trans_sum += t
        if behind is not None:  # minus the pose of frame i-1 in frame i: (R^T, -R^T t) of the pair (i-1 -> i)
            r, t = _pose(behind, distances[i - 1])
            rot_sum += behind.rotation  # log(R^T) = -rotation, and the rotation vector is the same in both frames
            trans_sum += r.T @ t
        span = t_ahead - t_behind
        angular[i] = rot_sum / span
        linear[i] = trans_sum / span
    return angular, linear


def visual_odometry(
    images: Sequence[np.ndarray],
    stamps: Sequence[float] | np.ndarray,
    intrinsics: Intrinsics,
    distance: Callable[[float, float], float],
    config: VoConfig | None = None,
) -> VoResult:
    """Two-frame VO over a stream: velocities of the camera at each frame.

    images: HxW(x3) uint8 frames of one camera in order; stamps: their mid-exposure stamps (s, increasing);
    distance(t_a, t_b): metres the camera travelled between two stamps (the metric scale monocular VO lacks,
    from ground truth; NaN when unknown).
    """
    if len(images) != len(stamps) or len(images) < 2:
        raise ValueError(f"visual_odometry needs >= 2 frames with one stamp each, got {len(images)} and {len(stamps)}")
    t = np.asarray(stamps, dtype=float)
    if not np.all(np.diff(t) > 0):
        raise ValueError("visual_odometry needs increasing stamps (s); sort the frames or split the stream at resets")
    start = time.perf_counter()
    pairs = [pair_motion(a, b, intrinsics, config) for a, b in itertools.pairwise(images)]
    seconds = time.perf_counter() - start
    distances = np.array([float(distance(a, b)) for a, b in itertools.pairwise(t)])
    angular, linear = finite_difference_velocities(t, pairs, distances)
    return VoResult(t, angular, linear, pairs, seconds)


__all__ = [
    "ESSENTIAL", "FAILED", "ROTATION", "PairMotion", "VoConfig", "VoResult", "finite_difference_velocities",
    "fit_essential", "fit_rotation", "gric", "pair_motion", "sampson_distance", "track", "visual_odometry",
]  # fmt: skip
