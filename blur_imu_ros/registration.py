"""Registration of two neighbouring frames: corners tracked from one into the other (OpenCV).

Shi-Tomasi corners of frame a (``goodFeaturesToTrack``) are tracked into frame b with pyramidal
Lucas-Kanade (``calcOpticalFlowPyrLK``) and tracked back; a track whose round trip misses its corner by
more than ``max_fb_error`` px, or that leaves the image, is dropped. Both the fused estimator and the
classical VO baseline use this one tracker. Where too few corners track (a texture-poor room, a flat wall
with a few edges), :func:`register` falls back to dense DIS optical flow (``cv2.DISOpticalFlow``) sampled
where the image has gradient (``TrackerConfig.dense_points``).

A blurred frame is the time average of the scene over its exposure, so a registration of two blurred
frames relates their mid-exposure poses.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TypedDict

import cv2
import numpy as np


class _LucasKanade(TypedDict):
    """calcOpticalFlowPyrLK's keyword settings."""

    winSize: tuple[int, int]
    maxLevel: int
    criteria: tuple[int, int, float]


@dataclass(frozen=True)
class TrackerConfig:
    """Corner detection and LK tracking (pixels of the images registered).

    max_corners / corner_quality / corner_distance / corner_block: goodFeaturesToTrack. Few strong corners
        track blurred frames better than many weak ones, which smear along the blur (on rendered sequences
        with 30 ms exposures: w error 0.014-0.037 vs 0.04-0.07 rad/s for 300 corners at quality 0.005).
        300 corners against 150 (fused, w ratio to zero velocity): development photographic sequences
        0.037 / 0.037 / 0.021 against 0.048 / 0.034 / 0.021, dim 40 ms ones 0.68 / 0.49 / 0.55 against
        0.83 / 0.57 / 0.79, the rgbd bag's w ratio (norm) 0.065 against 0.087, but the translation bag's
        2.53 against 0.16 (the extra, weaker corners smear along its 20 ms blur): not kept. Where the depth is
        measured (:data:`MEASURED_DEPTH_TRACKER`) 300 at the same quality: the tracks' noise is what limits v
        there (the same solve on ground-truth correspondences errs by 0.006-0.017 of zero velocity), and the
        extra corners are as strong as the others. Fused v RMSE / zero velocity with the rendered depth as the
        measured depth (run_pipeline, one onnxruntime thread), 300 against 150: development split 0.144 /
        0.094 / 0.107 against 0.145 / 0.102 / 0.107, six development translation sequences (seeds
        900500-900505) 0.053 / 0.209 / 0.047 against 0.057 / 0.210 / 0.049, w unchanged on both; the
        benchmark's rgbd bag 0.134 / 0.042 / 0.027 against 0.144 / 0.063 / 0.054, its translation bag 0.025 /
        0.017 / 0.016 against 0.045 / 0.020 / 0.018, its rendered set 0.063 / 0.067 / 0.066 against 0.061 /
        0.078 / 0.068. 400: the development figures the same. A lower quality (0.01, 0.005) with them: mixed
        (the rendered sequence 800003 z 0.165 and 0.160 against 0.141).
    The defaults track at half resolution (the network input's 320x224 halved): blurred frames carry little
    detail at full size, and on the rendered validation, 30 ms rotation and violent sequences and the demo
    bag the frames estimator's w error went down (e.g. 0.145 / 0.072 / 0.065 -> 0.097 / 0.058 / 0.063 of
    the zero-velocity error on the validation sequences) at 2.9 instead of 5.3 ms per registration.
    retry_corner_quality: when fewer than min_tracks tracks survive, the registration is tried once more with
        corners down to this quality (0: no retry): one strong feature (a lamp, a window frame) otherwise
        hides the weaker texture that heavy blur leaves trackable, and the frame falls back to one neighbour
        or to the blur alone. 0.005 against none, fused: violent 20 ms development sequences w ratio 0.054 /
        0.050 / 0.072 against 0.176 / 0.191 / 0.143 (one frame that had fallen back to the blur, 7.3 rad/s
        off, now registered); rendered violent 30 and 45 ms sequences at 15 Hz (seeds 800100-1) frames left
        to the blur 13 and 12 of 40 against 19 and 19, w RMSE 4.5 and 4.6 against 4.6 and 4.9 rad/s
        (tracking still breaks there); the same estimates wherever the first try holds (the development
        split, the benchmark's rendered sequences and recorded bags), which is also the only place the
        second try costs anything. 0.002 against 0.005 (fused, with shift_start_px): violent development
        sequences at 30 Hz (validation_sequences(6, 20, first_seed=900010, preset="violent")) 30 ms 0.169 /
        0.179 / 0.208 against 0.265 / 0.214 / 0.247, 20 ms 0.141 / 0.156 / 0.207 against 0.265 / 0.226 /
        0.237 (the 5 and 6 frames that fell back to the blur now registered), dim 40 ms photographic
        sequences at 20 Hz (full well 300-1200 electrons, seeds 900300-900305) 0.208 / 0.270 / 0.106 against
        0.221 / 0.345 / 0.296 (8 fallbacks to none); the development split, photographic 20 / 30 ms violent
        and mixed sequences the same to 0.001. 0.003: 30 ms 0.257 / 0.204 / 0.228; 0.001 and 0.0005 within
        0.01 of 0.002.
    lk_window / lk_levels / lk_iterations: calcOpticalFlowPyrLK window side, pyramid levels (a motion of
        up to about lk_window * 2**lk_levels / 2 px is found) and iterations per level. A 9 px window at
        half resolution (18 px of the network input) against 15 px: fused w ratio to zero velocity on the
        development split (blur-imu-validate, 12 x 20 frames) 0.147 / 0.123 / 0.060 against 0.159 / 0.126 /
        0.059, v 0.95 / 0.75 / 0.73 against 0.99 / 0.81 / 0.76, 0.85 ms less per registration; 200 corners
        instead of 150 changed neither by more than 0.001.
    predicted_lk_levels: pyramid levels where LK starts from a predicted motion (the last estimate's
        rotation): the prediction brings the tracks within reach, and the coarse levels, where blur leaves
        little and a periodic texture aliases, can only pull them away (a dot lattice under 20-30 ms of
        blur: LK locked on one period off). 2 against the full pyramid, fused: violent development
        sequences (36 px median blur) w ratio 0.57 / 0.59 / 0.73 against 0.62 / 0.63 / 0.77 at 20 ms and
        0.45 / 0.65 / 0.67 against 0.66 / 0.77 / 0.84 at 30 ms, the development split 0.150 / 0.125 / 0.057
        against 0.150 / 0.124 / 0.057, more tracks through the forward-backward check (130 against 111 on
        the rotation bag).
    short_interval / short_interval_lk_levels: frames less than short_interval s apart (faster than 40 fps) are
        tracked from the prediction on short_interval_lk_levels pyramid levels: the prediction's error grows with
        the interval, and the coarse level that reaches it at 30 fps is not needed at 60 fps and more. 1 level
        against 2, fused w ratio to zero velocity on violent development sequences (seeds 900700-900705) at 60
        fps (12 ms, 30 frames) 0.024 / 0.035 / 0.045 against 0.025 / 0.036 / 0.047, at 120 fps (6 ms, 40 frames)
        0.015 / 0.031 / 0.030 against 0.016 / 0.032 / 0.032, photographic ones at 120 fps (900740-900745) 0.016 /
        0.011 / 0.015 against 0.016 / 0.011 / 0.016, mixed ones at 120 fps (900720-900727) 0.325 / 0.286 / 0.363
        against 0.326 / 0.285 / 0.360, the same with every other frame left to the neighbours (the node at 120 Hz
        in); 1.02 against 1.43 ms per registration (320x224, one OpenCV thread). No level at 60 fps: 0.115 /
        0.103 / 0.183; 1 level at 30 fps: violent 30 ms x 0.229 against 0.157.
    coverage_grid / coverage_min / coverage_floor: (columns, rows) of a grid whose cells the strongest corners
        leave with fewer than coverage_min corners, each then topped up with its own strongest corners down to
        coverage_floor x the image's strongest corner response (None: no top-up). The pipeline sets it where
        the depth is measured (:data:`MEASURED_DEPTH_TRACKER`): the strongest corners of a room often sit on
        one far, textured surface, whose parallax hardly shows translation, while the weak texture of near
        surfaces, with a sensor's exact depth, measures it. Fused, with the rendered depth as the measured
        depth (v RMSE / zero velocity, bench/results/2026-12-20_034231.md against 2026-12-20_010215.md): the
        rendered set 0.099 / 0.268 / 0.107 against 0.40 / 0.31 / 0.22, the rgbd bag 0.085 / 0.055 / 0.044
        against 0.52 / 0.39 / 0.34; the development split 0.178 / 0.109 / 0.110 against 0.188 / 0.098 / 0.094
        (w 0.038 / 0.022 / 0.030 against 0.037 / 0.023 / 0.031); a static camera's v RMSE 0.014 against 0.001
        m/s (the weak corners' noise, inside the reported stddev). Not with the network's depth, whose errors are
        largest on those surfaces: the rendered set's w ratio went from 0.084 / 0.070 / 0.029 to 0.147 / 0.091 /
        0.037 (its translation sequence's parallax turned into rotation), the development photographic
        sequences' from 0.046 / 0.033 / 0.020 to 0.057 / 0.036 / 0.019. A floor of 0.02 instead of 0.005 kept
        none of the gain (the useful corners are that weak).
    shift_start_px: where LK has no prediction (a stream's first frames) or the prediction moves the image
        centre by more than this (px of the images given to register()), LK also starts from the shift that
        phase correlation finds between the two full-size images (cv2.phaseCorrelate, Hanning window, 1.7 ms
        at 320x224), and the start whose tracks one homography (RANSAC within max_fb_error px) explains more
        of is kept (0: never). Under heavy blur a rotation prediction from the last estimate, or none at all,
        can leave LK a period of the texture off, while the whole-image shift lands near the right answer.
        Fused w ratio to zero velocity, 10 px against none, violent development sequences at 30 Hz
        (validation_sequences(6, 20, first_seed=900010, preset="violent")): 30 ms 0.265 / 0.214 / 0.247
        against 0.340 / 0.208 / 0.271, 20 ms 0.265 / 0.226 / 0.237 against 0.297 / 0.228 / 0.310; the split's
        first three violent 30 ms sequences 0.256 / 0.420 / 0.398 against 0.309 / 0.483 / 0.457 (blur-imu-validate,
        two inference threads: 0.236 / 0.323 / 0.402 against 0.309 / 0.482 / 0.458); with
        photographic surfaces (seeds 900400-900405, the bank's development photos) 30 ms 0.337 / 0.402 / 0.485
        against 0.443 / 0.413 / 0.433, 20 ms 0.374 / 0.419 / 0.456 against 0.292 / 0.382 / 0.428 (two of those
        sequences turn at 9-11 rad/s, where both err by 4-8 rad/s; the frames over 1 rad/s within a quarter of
        the truth: 0.72 against 0.71 and 0.71 against 0.71). The development split (12 x 20 frames, 89 of
        its 228 registrations run it), photographic and dim 40 ms sequences: the same to 0.001. Keeping the
        start with more tracks instead: 30 ms 0.267 / 0.212 / 0.256, but the split's first three 0.292 /
        0.458 / 0.423 and photographic 20 ms 0.356 / 0.427 / 0.465. A 20 px threshold (34 of the 228): 30 ms
        0.278 / 0.209 / 0.273. The shift measured on the half-size images (0.29 ms) was worse on every
        violent set (30 ms 0.370 / 0.321 / 0.212).
    refine_window: with half_resolution, each half-size track is refined at full size by LK on the finest level
        only (this window, px of the full-size images), started where the half-size track ended and
        forward-backward checked there; a refinement that fails the check or moves the track by 2 px or more
        leaves the half-size end (0: no refinement). The half-size pyramid keeps its reach and its robustness
        to blur, and the full-size pixels add the precision that parallax needs: on a texture under a known
        5 % zoom the tracks' error drops from 0.094 to 0.058 px median and from 0.199 to 0.109 px at the 90th
        percentile (test_fused). The pipeline refines where the depth is measured (:data:`MEASURED_DEPTH_TRACKER`).
        Fused with the rendered depth as the measured depth, v RMSE / zero velocity (run_pipeline, one
        onnxruntime thread; minEigThreshold at OpenCV's 1e-4), 13 px against none: development split 0.147 /
        0.104 / 0.111 against 0.157 / 0.125 / 0.119 (w 0.021 / 0.014 / 0.015 against 0.023 / 0.015 / 0.016), six
        development translation sequences at 320x240 (seeds 900500-900505) 0.055 / 0.209 / 0.048 against 0.073
        / 0.245 / 0.057; 9 px 0.152 / 0.154 / 0.105 and 0.065 / 0.182 / 0.052, 17 px 0.157 / 0.099 / 0.103 and
        0.063 / 0.231 / 0.052, 21 px 0.173 / 0.105 / 0.107 and 0.063 / 0.237 / 0.049; with JPEG at quality 90
        on every frame 0.126 / 0.105 / 0.105 against 0.141 / 0.111 / 0.112 and 0.052 / 0.205 / 0.047 against
        0.071 / 0.242 / 0.055; violent development sequences (seeds 900010-900015, 320x240, 5 and 20 ms at 30
        Hz, 30 ms at 15 Hz) within 0.02 rad/s of w either way. Not with the network's depth, whose errors the
        finer parallax only brings out: development split w 0.096 / 0.082 / 0.041 against 0.089 / 0.078 / 0.038.
    refine_min_eigenvalue: calcOpticalFlowPyrLK's minEigThreshold in the refinement: a track whose full-size
        window has less gradient than this keeps its half-size end (weak texture, where full-size pixels add
        noise rather than precision). 0.004 against OpenCV's 1e-4 (13 px window, figures as above):
        development split 0.145 / 0.101 / 0.108 against 0.147 / 0.104 / 0.111, the six translation sequences
        0.056 / 0.210 / 0.047 against 0.055 / 0.209 / 0.048; 0.001: 0.147 / 0.103 / 0.110 and 0.055 / 0.210 /
        0.048; 0.01: 0.145 / 0.101 / 0.105 and 0.062 / 0.213 / 0.051; 0.02: 0.147 / 0.103 / 0.108 and 0.064 /
        0.215 / 0.053. Refined ends outside the image kept at their half-size ends since: 0.145 / 0.102 / 0.107
        and 0.056 / 0.210 / 0.047.
    max_fb_error: forward-backward round-trip error above which a track is dropped (px).
    min_tracks: fewer good tracks than this make the registration a failure.
    dense_points / dense_min_eigenvalue / dense_fb_error: where fewer than min_tracks corners track, the two
        images' dense optical flow (DIS, OpenCV's medium preset, a -> b and b -> a) is sampled on a 3 px grid
        at the pixels whose structure tensor's smaller eigenvalue (cv2.cornerMinEigenVal, 5 px block) is at
        least dense_min_eigenvalue in a and where the flow ends in b (edges and corners: 3 grey levels of sensor
        noise reach 1.2e-4 at the 95th percentile) and whose round trip a -> b -> a misses by less than
        dense_fb_error px, the dense_points strongest of them (0: no dense fallback); all px of the images
        registered. DIS's variational refinement carries the motion along edges that the corner detector
        does not take, and where they run in more than one direction the pair registers. Measured with the
        shipped network (fused, w ratio to zero velocity, run_pipeline with one onnxruntime thread; 320x240;
        only the registrations that fell back can change): dim 40 ms photographic sequences at 20 Hz (full well
        300-1200 electrons, seeds 900300-900305, the bank's development photos) 0.186 / 0.226 / 0.087 against
        0.198 / 0.314 / 0.345 without the fallback (RMSE norm 0.227 against 0.406 rad/s: the ten frames of a
        room of flat, untextured polygons that had fallen back to the blur, 1.1-1.3 rad/s off, now
        registered); twelve more (900320-900331) and violent 30 ms sequences (900010-900011): no registration
        fell back, the same; violent photographic 30 ms (900400-900405) and the benchmark's violent 45 and 60
        ms cells at 15 Hz (seeds 800100-800101, 100 px of blur): the same, heavy blur leaves no pixel over
        the floor (2, 13 and 16 fallbacks tried). A fallback adds 4-6 ms to the registration (blur-imu-bench's
        stage costs, a texture-poor pair at 224x320: 7.5 against 3.5 ms p50 at aaf06e9's parent, 10.1 against
        4.4 at aaf06e9, bench/results/2026-12-25_100238.md); the fast preset (a third of the
        medium's time for the flow itself): dim set 0.216 / 0.238 / 0.136. The grid's 60 % strongest pixels instead of
        the floors (a's gradient alone): dim set 0.201 / 0.253 / 0.087; the violent photographic set's two
        fallback frames then registered (RMSE norm 3.08 against 3.13 rad/s), the 45 and 60 ms cells' 4.60 and
        4.71 against 4.55 and 4.81 rad/s.
    half_resolution: register() tracks in half-size images (window and distances in their pixels). Measured
        and not kept (7448b1b): full size where the depth is measured (MEASURED_DEPTH_TRACKER with
        predicted_lk_levels 3 and corner_block 15, the half-size reach and corner scale), fused v RMSE / zero
        velocity with the rendered depth as the measured depth: development split 0.106 / 0.104 / 0.076
        against 0.157 / 0.125 / 0.119 and six development translation sequences at 320x240 (seeds
        900500-900505) 0.057 / 0.118 / 0.032 against 0.073 / 0.245 / 0.057, but the benchmark's eight
        rendered sequences 0.118 / 0.083 / 0.083 against 0.098 / 0.108 / 0.076 (w 0.016 / 0.017 / 0.016 against
        0.014 / 0.014 / 0.014 rad/s; its translation sequence 800002 0.044 / 0.040 / 0.054 against 0.017 /
        0.023 / 0.046 m/s). With corner_block 7 a sharp 2 ms mixed sequence (800000) fitted the ambiguity's
        wrong side on its frames 8-15 (w 0.163 / 0.073 / 0.026 against 0.007 / 0.009 / 0.008 rad/s).
    """

    max_corners: int = 150
    corner_quality: float = 0.02
    corner_distance: float = 4.0
    corner_block: int = 7
    lk_window: int = 9
    lk_levels: int = 4
    lk_iterations: int = 30
    predicted_lk_levels: int = 2
    short_interval: float = 0.025
    short_interval_lk_levels: int = 1
    shift_start_px: float = 10.0
    max_fb_error: float = 1.0
    min_tracks: int = 12
    half_resolution: bool = True
    retry_corner_quality: float = 0.002
    refine_window: int = 0
    refine_min_eigenvalue: float = 0.004
    coverage_grid: tuple[int, int] | None = None
    coverage_min: int = 4
    coverage_floor: float = 0.005
    dense_points: int = 300
    dense_min_eigenvalue: float = 2e-4
    dense_fb_error: float = 0.5

    def validate(self) -> None:
        """Raise ValueError naming the bad setting."""
        checks = [
            (self.max_corners >= 8, "max_corners must be >= 8"),
            (0 < self.corner_quality < 1, "corner_quality must be in (0, 1)"),
            (self.corner_distance > 0 and self.corner_block >= 3, "corner_distance must be > 0, corner_block >= 3"),
            (
                self.lk_window >= 5
                and min(self.lk_levels, self.predicted_lk_levels, self.short_interval_lk_levels) >= 0,
                "lk_window must be >= 5 px, lk_levels, predicted_lk_levels and short_interval_lk_levels >= 0",
            ),
            (self.short_interval >= 0, "short_interval must be >= 0 s (0: never)"),
            (self.shift_start_px >= 0, "shift_start_px must be >= 0 px (0: no phase-correlation start)"),
            (self.max_fb_error > 0, "max_fb_error must be > 0 px"),
            (self.min_tracks >= 3, "min_tracks must be >= 3"),
            (self.refine_window == 0 or self.refine_window >= 5, "refine_window must be 0 (none) or >= 5 px"),
            (self.refine_min_eigenvalue > 0, "refine_min_eigenvalue must be > 0"),
            (
                self.retry_corner_quality == 0 or 0 < self.retry_corner_quality < self.corner_quality,
                "retry_corner_quality must be 0 (no retry) or in (0, corner_quality)",
            ),
            (
                self.coverage_grid is None or (len(self.coverage_grid) == 2 and min(self.coverage_grid) >= 1),
                "coverage_grid must be None or (columns, rows), each >= 1",
            ),
            (
                self.coverage_min >= 1 and 0 < self.coverage_floor < 1,
                "coverage_min must be >= 1 and coverage_floor in (0, 1)",
            ),
            (
                self.dense_points >= 0 and self.dense_min_eigenvalue > 0 and self.dense_fb_error > 0,
                "dense_points must be >= 0 (0: no dense fallback), dense_min_eigenvalue and dense_fb_error > 0",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"{message} (TrackerConfig: {self})")


@dataclass(frozen=True)
class Registration:
    """Corresponding pixels of frames a and b (float64 px, (N,2) each); ok False with the reason when too few.
    dense: the pixels are samples of the dense flow (TrackerConfig.dense_points), not tracked corners."""

    points_a: np.ndarray
    points_b: np.ndarray
    ok: bool
    reason: str = ""
    dense: bool = False

    @property
    def tracks(self) -> int:
        return len(self.points_a)

    def reversed(self) -> Registration:
        """The same correspondences seen from frame b."""
        return Registration(self.points_b, self.points_a, self.ok, self.reason, self.dense)


def _corners(gray: np.ndarray, config: TrackerConfig) -> np.ndarray | None:
    """Shi-Tomasi corners (N,1,2) float32 px of a gray image, topped up per cell of config.coverage_grid; None
    when there are none."""
    corners = cv2.goodFeaturesToTrack(gray, config.max_corners, config.corner_quality, config.corner_distance,
                                      blockSize=config.corner_block)  # fmt: skip
    if config.coverage_grid is None:
        return corners
    found = np.zeros((0, 2), np.float32) if corners is None else corners.reshape(-1, 2)
    columns, rows = config.coverage_grid
    h, w = gray.shape
    response = None
    parts = [found]
    for y0, y1 in zip(np.arange(rows) * h // rows, np.arange(1, rows + 1) * h // rows, strict=True):
        for x0, x1 in zip(np.arange(columns) * w // columns, np.arange(1, columns + 1) * w // columns, strict=True):
            inside = (found[:, 0] >= x0) & (found[:, 0] < x1) & (found[:, 1] >= y0) & (found[:, 1] < y1)
            missing = config.coverage_min - int(inside.sum())
            if missing <= 0:
                continue
            if response is None:  # goodFeaturesToTrack's own measure: the smaller eigenvalue of the structure tensor
                response = cv2.cornerMinEigenVal(gray, config.corner_block)
                floor = config.coverage_floor * float(response.max())
            mask = np.zeros_like(gray)
            mask[y0:y1, x0:x1] = 255
            extra = cv2.goodFeaturesToTrack(gray, missing, config.corner_quality, config.corner_distance, mask=mask,
                                            blockSize=config.corner_block)  # fmt: skip
            if extra is not None:
                extra = extra.reshape(-1, 2)
                strength = response[np.round(extra[:, 1]).astype(int), np.round(extra[:, 0]).astype(int)]
                parts.append(extra[strength >= floor])
    merged = np.concatenate(parts)
    return merged.reshape(-1, 1, 2) if len(merged) else None


def track_corners(
    gray_a: np.ndarray, gray_b: np.ndarray, config: TrackerConfig, predicted: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Corners of a and where they are in b, (N,2) float32 px each, forward-backward checked.

    gray_a, gray_b: uint8 gray images of one size. predicted: optional 3x3 homography that maps a's pixels to
    where b is expected to see them (e.g. the rotation of the last velocity estimate): LK starts there, which
    keeps large motions and rolls (patches rotated by tenths of a radian) within its reach.
    """
    if gray_a.shape != gray_b.shape or gray_a.dtype != np.uint8 or gray_b.dtype != np.uint8 or gray_a.ndim != 2:
        raise ValueError(
            f"registration needs two uint8 gray images of one size, got {gray_a.dtype} {gray_a.shape} and "
            f"{gray_b.dtype} {gray_b.shape}"
        )
    empty = np.zeros((0, 2), np.float32)
    corners = _corners(gray_a, config)
    if corners is None:
        return empty, empty
    levels = config.lk_levels if predicted is None else config.predicted_lk_levels
    lk = _LucasKanade(winSize=(config.lk_window, config.lk_window), maxLevel=levels,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, config.lk_iterations, 0.01))  # fmt: skip
    if predicted is None:
        p_b, status, _ = cv2.calcOpticalFlowPyrLK(gray_a, gray_b, corners, None, **lk)
    else:
        guess = cv2.perspectiveTransform(corners.astype(np.float32), predicted.astype(np.float64)).astype(np.float32)
        p_b, status, _ = cv2.calcOpticalFlowPyrLK(gray_a, gray_b, corners, guess, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                                  **lk)  # fmt: skip
    p_back, status_back, _ = cv2.calcOpticalFlowPyrLK(gray_b, gray_a, p_b, corners.copy(),
                                                      flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)  # fmt: skip
    h, w = gray_a.shape
    fb = np.linalg.norm((p_back - corners).reshape(-1, 2), axis=1)
    pb = p_b.reshape(-1, 2)
    inside = (pb[:, 0] >= 0) & (pb[:, 0] <= w - 1) & (pb[:, 1] >= 0) & (pb[:, 1] <= h - 1)
    good = (status.ravel() == 1) & (status_back.ravel() == 1) & (fb < config.max_fb_error) & inside
    return corners.reshape(-1, 2)[good], pb[good]


def phase_shift(gray_a: np.ndarray, gray_b: np.ndarray) -> tuple[float, float]:
    """The translation (dx, dy) px that moves gray image a onto b, by phase correlation (Hanning-windowed)."""
    window = cv2.createHanningWindow(gray_a.shape[::-1], cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(gray_a.astype(np.float32), gray_b.astype(np.float32), window)
    return float(dx), float(dy)


def dense_correspondences(
    gray_a: np.ndarray, gray_b: np.ndarray, config: TrackerConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of a and where b sees them, (N,2) float32 px each, from DIS dense optical flow both ways: the
    forward flow on a 3 px grid where both images' structure tensors have gradient in two directions (a's at
    the pixel, b's where the flow ends) and the backward flow brings the pixel back
    (TrackerConfig.dense_points)."""
    # no initial flow (None; OpenCV's stubs want an array, and a zero one is taken as a start: other flows)
    flows = [cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(x, y, None)  # type: ignore[call-overload]
             for x, y in ((gray_a, gray_b), (gray_b, gray_a))]  # fmt: skip
    forward, backward = flows
    h, w = gray_a.shape
    ys, xs = np.mgrid[4 : h - 4 : 3, 4 : w - 4 : 3].reshape(2, -1)
    strength = cv2.cornerMinEigenVal(gray_a, 5)[ys, xs]
    keep = np.flatnonzero(strength >= config.dense_min_eigenvalue)
    keep = keep[np.argsort(-strength[keep], kind="stable")]
    p_a = np.stack([xs[keep], ys[keep]], axis=1).astype(np.float32)
    p_b = p_a + forward[ys[keep], xs[keep]]
    if not len(keep):
        return p_a, p_b
    at_b = np.dstack([backward, cv2.cornerMinEigenVal(gray_b, 5)])
    back = cv2.remap(at_b, p_b[None, :, 0], p_b[None, :, 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=(float("nan"),) * 4)[0]  # fmt: skip
    with np.errstate(invalid="ignore"):
        round_trip = np.linalg.norm(p_b + back[:, :2] - p_a, axis=1)
        good = (round_trip < config.dense_fb_error) & (back[:, 2] >= config.dense_min_eigenvalue)
    return p_a[good][: config.dense_points], p_b[good][: config.dense_points]


def _centre_displacement(homography: np.ndarray, shape: tuple[int, ...]) -> float:
    """How far (px) a homography moves the centre of an image of this shape."""
    centre = np.array([[[(shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0]]])
    return float(np.linalg.norm(cv2.perspectiveTransform(centre, homography.astype(np.float64)) - centre))


def _consensus(p_a: np.ndarray, p_b: np.ndarray, threshold: float) -> int:
    """How many of the tracks one homography explains within threshold px (RANSAC; 0 with under 4 tracks)."""
    if len(p_a) < 4:
        return 0
    _, mask = cv2.findHomography(p_a, p_b, cv2.RANSAC, threshold)
    return 0 if mask is None else int(mask.sum())


def _tracked(
    gray_a: np.ndarray, gray_b: np.ndarray, cfg: TrackerConfig, guess: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """track_corners, tried once more with the weaker corners when too few tracks survive."""
    p_a, p_b = track_corners(gray_a, gray_b, cfg, guess)
    if len(p_a) < cfg.min_tracks and cfg.retry_corner_quality:
        p_a, p_b = track_corners(gray_a, gray_b, dataclasses.replace(cfg, corner_quality=cfg.retry_corner_quality),
                                 guess)  # fmt: skip
    return p_a, p_b


_REFINE_REACH = 2.0  # px of the full-size images: a refinement that moves a track this far is not taken


def _refined(
    gray_a: np.ndarray, gray_b: np.ndarray, p_a: np.ndarray, p_b: np.ndarray, cfg: TrackerConfig
) -> np.ndarray:
    """Where half-size tracks from p_a (full-size px) end in b, refined at full size
    (TrackerConfig.refine_window); a track whose refinement fails keeps its half-size end p_b."""
    lk = _LucasKanade(winSize=(cfg.refine_window, cfg.refine_window), maxLevel=0,
                      criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, cfg.lk_iterations, 0.01))  # fmt: skip
    start = p_a.reshape(-1, 1, 2).astype(np.float32)
    fine, status, _ = cv2.calcOpticalFlowPyrLK(gray_a, gray_b, start, p_b.reshape(-1, 1, 2).astype(np.float32).copy(),
                                               flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                               minEigThreshold=cfg.refine_min_eigenvalue, **lk)  # fmt: skip
    back, status_back, _ = cv2.calcOpticalFlowPyrLK(gray_b, gray_a, fine, start.copy(),
                                                    flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)  # fmt: skip
    fb = np.linalg.norm((back - start).reshape(-1, 2), axis=1)
    fine = fine.reshape(-1, 2)
    moved = np.linalg.norm(fine - p_b, axis=1)
    h, w = gray_b.shape
    inside = (fine[:, 0] >= 0) & (fine[:, 0] <= w - 1) & (fine[:, 1] >= 0) & (fine[:, 1] <= h - 1)
    good = (status.ravel() == 1) & (status_back.ravel() == 1) & (fb < cfg.max_fb_error) & (moved < _REFINE_REACH)
    good &= inside
    out: np.ndarray = p_b.copy()
    out[good] = fine[good]
    return out


def register(
    gray_a: np.ndarray,
    gray_b: np.ndarray,
    config: TrackerConfig | None = None,
    predicted: np.ndarray | None = None,
    interval: float | None = None,
) -> Registration:
    """Register frame a to frame b (uint8 gray, one size): their corresponding pixels, or a failure and why.

    interval: the time (s) from frame a to frame b, if known; under TrackerConfig.short_interval LK starts from
    the prediction on short_interval_lk_levels pyramid levels.
    predicted: optional 3x3 homography a -> b that LK starts from (track_corners); with none, or one that
    moves the image centre by more than TrackerConfig.shift_start_px, LK also starts from the two images'
    phase-correlation shift and the start whose tracks one homography explains more of is kept. No
    epipolar check drops tracks here: the fused solve's robust loss weighs down those that no rigid motion
    explains, and a MAGSAC++ fundamental-matrix check (0.9 ms of 2.2 per registration) measured no better
    than none (without vs with, fused: development split w ratio 0.149 / 0.124 / 0.057 either way; violent
    20 ms 4.67 vs 4.67 rad/s, 30 ms 5.21 vs 5.14; the benchmark's violent 30 ms cells 0.336 vs 0.382). Too
    few tracks are tried once more with weaker corners (TrackerConfig.retry_corner_quality), then replaced by
    samples of the dense flow (TrackerConfig.dense_points; Registration.dense).
    """
    cfg = config or TrackerConfig()
    if interval is not None and interval < cfg.short_interval:
        cfg = dataclasses.replace(cfg, predicted_lk_levels=cfg.short_interval_lk_levels)
    images, guess, scale = (gray_a, gray_b), predicted, 1.0
    if cfg.half_resolution:
        # corners tracked in half-size images (pyrDown: half-size pixel i is the Gaussian-weighted mean about
        # full-size pixel 2i), coordinates mapped back: 4x fewer pixels to warp
        to_half = np.diag([0.5, 0.5, 1.0])
        guess = None if predicted is None else to_half @ predicted @ np.linalg.inv(to_half)
        images, scale = (cv2.pyrDown(gray_a), cv2.pyrDown(gray_b)), 2.0
    p_a, p_b = _tracked(*images, cfg, guess)
    if cfg.shift_start_px and (predicted is None or _centre_displacement(predicted, gray_a.shape) > cfg.shift_start_px):
        dx, dy = phase_shift(gray_a, gray_b)  # at full size (TrackerConfig.shift_start_px)
        shift = np.array([[1.0, 0.0, dx / scale], [0.0, 1.0, dy / scale], [0.0, 0.0, 1.0]])
        shifted = _tracked(*images, cfg, shift)
        if _consensus(*shifted, cfg.max_fb_error) > _consensus(p_a, p_b, cfg.max_fb_error):
            p_a, p_b = shifted
    dense = len(p_a) < cfg.min_tracks and cfg.dense_points > 0
    if dense:
        corners = len(p_a)
        p_a, p_b = dense_correspondences(*images, cfg)
    p_a, p_b = p_a * scale, p_b * scale
    if cfg.refine_window and scale != 1.0 and len(p_a) and not dense:
        p_b = _refined(gray_a, gray_b, p_a, p_b, cfg)
    n = len(p_a)
    ok = n >= cfg.min_tracks
    reason = "" if ok else f"{n} good tracks < {cfg.min_tracks} (texture-poor or heavily blurred frames)"
    if dense and not ok:
        reason = f"{corners} good tracks and {n} dense-flow samples < {cfg.min_tracks} (texture-poor or blurred frames)"
    return Registration(p_a.astype(np.float64), p_b.astype(np.float64), ok, reason, dense)


# the pipeline's tracker where depth is measured (TrackerConfig.max_corners, coverage_grid, refine_window)
MEASURED_DEPTH_TRACKER = TrackerConfig(max_corners=300, coverage_grid=(4, 3), refine_window=13)
# the same for a frame registered to the one before its previous neighbour (pipeline, VisualImu._earlier_side):
# LK starts from the predicted rotation alone. Over two intervals the prediction moves the image centre by more
# than shift_start_px on most frames, and the phase-correlation start beside it doubled the cost (5.5 against
# 2.5 ms median at 320x224 on the development split with the rendered depth) for the same estimates.
EARLIER_FRAME_TRACKER = dataclasses.replace(MEASURED_DEPTH_TRACKER, shift_start_px=0.0)

__all__ = [
    "EARLIER_FRAME_TRACKER",
    "MEASURED_DEPTH_TRACKER",
    "Registration",
    "TrackerConfig",
    "dense_correspondences",
    "phase_shift",
    "register",
    "track_corners",
]
