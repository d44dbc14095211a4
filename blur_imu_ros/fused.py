"""One robust least squares over a frame's own blur and its displacements to the neighbouring frames.

Unknowns: the camera's twist xi = [v (m/s), w (rad/s)] in its optical frame at frame k's mid-exposure, and
its rate xi' = [a (m/s^2), alpha (rad/s^2)]: the body twist varies linearly in time over the window
[mid-exposure of frame k-1, mid-exposure of frame k+1], and the pose after a time s is taken as
exp((s xi + s^2/2 xi')^) in SE(3) (rotation exp([.]x), translation through SE(3)'s left Jacobian). With
both neighbours the rate is measured; with one, a zero-mean prior on it (``angular_acceleration_prior``,
``linear_acceleration_prior``) leaves what one interval cannot tell (the average over the interval vs the
value at frame k) in the covariance.

Two families of equations in xi:

- **inter-frame** (:class:`Correspondences`): a pixel p of frame k with depth d, tracked to q in a
  neighbour seen dt seconds later (dt < 0 for the previous frame; per pixel, so that a rolling shutter's
  row times enter), must satisfy q = proj(R^T (d K^-1 p - t)) with (R, t) = exp((dt xi + (dt^2/2 + dt s0)
  xi')^), s0 the instant frame k saw the pixel (a rolling shutter's row time): exact rotation and projection,
  no small-motion approximation. Residuals in px of the frame's image.
- **blur** (:class:`BlurSamples`): the frame's own blur flow f_i over the exposure tau is the motion
  field of the motion tau xi (paper Eq. 5-6; linear, as the motion inside one exposure is small), up to
  blur's sign, per pixel or for the whole field. The pixels are oriented to agree with the current
  prediction, so the inter-frame terms fix the direction of time. Residuals in px of the flow grid.

Each family's noise sigma is estimated from its own residuals at every step (median residual length,
floored), so the weights follow what the frame shows: a blur field that the network reads badly, or
tracks smeared by heavy blur, weigh less. IRLS with a Cauchy loss at ``robust_scale`` sigmas, Gauss-Newton
steps (the inter-frame Jacobian is the motion field at the predicted point), optional zero-mean Gaussian
priors on xi; tracks the solution leaves far off are dropped and the tracks' stages solved again
(``outlier_sigmas``). The covariance is the inverse of the final weighted normal matrix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from .intrinsics import Intrinsics
from .solver import motion_field_design

# Median length of a 2-D Gaussian residual in units of its per-component sigma is sqrt(2 ln 2); 1-D: 0.6745.
_MEDIAN_TO_SIGMA = 1.0 / math.sqrt(2.0 * math.log(2.0))
MIN_TRACKS = 6
TWIST_MODELS = ("constant", "linear")
_PINNED = 1e12  # prior precision that holds a component at 0 (the rotation-only model's translation)
# Where the Wald statistic of the translation exceeds this many times its BIC penalty, translation is taken
# as observed without the rotation-only solve that the exact test compares against (about 1.2 ms a frame
# where it applies: 30-100 % of the frames of translating sets, none of the benchmark's stage-cost frames).
# Over 940 frames (the development split with the network's and the rendered depth, its photographic and
# violent sequences, the benchmark's rendered set and its translation, rgbd and static bags, both depths)
# the test at translation_penalty 2.5 decides every frame as the exact test does, with equal twists.
_CLEAR_TRANSLATION = 10.0
_REMAP_ROWS = 32_000  # cv2.remap takes maps of fewer than 32767 rows and columns
_MAX_POSE_RUNS = 8  # runs of one neighbour time up to which each run's pose is applied as one matrix


@dataclass(frozen=True)
class FusedConfig:
    """Settings of the fused solve.

    robust_scale: Cauchy scale in units of each family's estimated sigma.
    min_track_sigma / min_blur_sigma: floors of the families' sigmas (px of their images). Measured with a
        measured depth (the rendered one, tracks refined at full size) and not kept, 0.1 / 0.05 against 0.2:
        fused v RMSE / zero velocity on the development split 0.137 / 0.099 / 0.103 and 0.137 / 0.101 / 0.102
        against 0.145 / 0.102 / 0.107, but a static camera's v 0.003 / 0.004 / 0.002 m/s against 0.001: a few
        per cent, for a floor of its own and a covariance calibrated again.
    max_iterations / tolerance: Gauss-Newton steps of the first solve and the step size (m/s, rad/s) that
        ends them; refine_iterations: steps of the rotation-only and the blur stages, which start close.
        0.01 against 0.001: 6.6 instead of 8.9 steps per solve, w and v ratios on the development split, the
        benchmark's recordings and violent sequences within 0.003 of each other (steps below the noise).
    linear_prior / angular_prior: standard deviations (m/s, rad/s) of a zero-mean prior on v and w; 0 = none.
    twist_model: "constant" (the twist's rate held at zero in the solve) or "linear" (solved with the rate
        priors). Measured with the shipped network (w RMSE / zero velocity, frames estimator): similar on
        the rendered validation sequences and the demo bag, better with "linear" on 20 ms violent sequences
        (0.04-0.08 vs 0.05-0.16), worse on 30 ms rotation sequences (0.03-0.04 vs 0.01-0.04); and with one
        neighbour "linear" hands the velocity at the frame to the blur alone (the tracks only see its
        average over the interval), which a network that misreads blur length gets wrong. Default "linear",
        with the rate solved only where neighbours on both sides measure it (one neighbour: constant); on
        violent 5 ms sequences it gave w 0.022 / 0.04 / 0.045 rad/s against 0.044 / 0.066 / 0.19 constant.
    linear_acceleration_prior / angular_acceleration_prior: standard deviations (m/s^2, rad/s^2) of a
        zero-mean prior on the twist's rate, which one neighbour alone cannot measure; the covariance always
        includes it (so a one-neighbour estimate, the average over its interval, reports the spread of the
        velocity at the frame); 0 holds the rate at zero.
    blur_length_weight / blur_orientation_weight: factors on the information of the blur's length (along
        each pixel's blur) and orientation (across it) families; a network's errors are correlated over the
        frame, so its N pixels carry less than N independent measurements would. 0 leaves a family out.
        The pipeline samples every fourth pixel of the grid in each direction; 0.04 per pixel there is the
        information of 0.01 per pixel at every other pixel, where the weights were measured.
    translation_penalty / min_test_sigma: translation is solved for only where it lowers the tracks' robust
        cost (chi-square units at their measured sigma, floored at min_test_sigma px) by more than
        translation_penalty times its BIC penalty; the tracks' errors are correlated (a smeared corner errs
        the same way in both intervals), so the plain penalty (1) lets their noise pass for translation.
        Measured with the shipped network (fused, ratio to zero velocity, c9d865f), 2.5 against the plain
        test at the solve's 0.2 px floor: benchmark rendered set with its rendered depth v 0.069 / 0.099 / 0.082
        against 0.099 / 0.267 / 0.108 (the rotation sequence's tracks no longer report 0.2-0.3 m/s), the
        static bag's v zero; rgbd bag, the network's depth, w 0.115 / 0.100 / 0.038 against 0.132 / 0.104 /
        0.038 and v 0.68 / 0.43 / 0.29 against 0.69 / 0.55 / 0.41 (its tracks' 0.06 px sigma lifts real
        translation over the test); development split w 0.107 / 0.087 / 0.050 against 0.113 / 0.091 /
        0.049, with the rendered depth v 0.158 / 0.129 / 0.120 against 0.178 / 0.109 / 0.110. 1.5: the
        rendered set's v 0.099 / 0.209 / 0.092; 3: its w 0.098 / 0.069 / 0.031 (0.084 / 0.070 / 0.029).
    free_depth_share: where the translation solved with the given depths moves the tracks at least this share
        of what the rotation moves them (median over the tracks), the solve is repeated with every point's
        log-depth an unknown within the prior of its Correspondences.depth_sigma, so that wrong depths do not
        turn translation into rotation. Below it the translation's part of the displacement is too small
        for the depths to matter, and freeing them only lets the rotation's large displacements trade into
        translation along the rotation-translation ambiguity (per-point depths absorb the residuals; with
        every solve freed, violent photographic sequences' w ratio went from 0.065 / 0.045 to 0.16 / 0.09).
        Measured with the shipped network and its depth at depth_sigma 1.0 (w and v ratio to zero velocity,
        fused): development split 0.150 / 0.125 / 0.057 and 0.96 / 0.76 / 0.73 with the depths held against
        0.114 / 0.090 / 0.046 and 0.92 / 0.59 / 0.34 (share 0.15; 0.125 / 0.086 / 0.048 and 0.88 / 0.63 / 0.34
        at 0.3), development photographic sequences 0.078 / 0.069 / 0.032 and 0.49 / 0.48 / 0.41 against
        0.075 / 0.067 / 0.022 and 0.42 / 0.39 / 0.34, the violent ones unchanged.
    outlier_sigmas: after the tracks' stages (the solve, the translation test, the free depths), the tracks that
        their solution leaves more than this many of their sigmas off are dropped and the stages run again from
        it (0: never); the covariance keeps the spread of all of them, scaled by (sigma of all / sigma of those
        kept)^2. The Cauchy loss weighs single wrong tracks down, but not a consistent group of them: LK locked
        one period off on a periodic texture moves a share of one side's tracks by the same wrong vector, and
        the fit settles between the two motions with a sigma that makes both look plausible (a violent
        photographic frame: 20 of 90 tracks over 3 px off, w [0.53, 2.54, 4.52] for [1.07, 3.35, 6.30] rad/s).
        Measured with the shipped network (fused, w ratio to zero velocity, run_pipeline with one onnxruntime
        thread; the sets of docs/node.md), 4 (with outlier_share 0.1) against none: development split 0.088 /
        0.078 / 0.039 against 0.103 / 0.085 / 0.044 and v 0.85 / 0.50 / 0.32 against 0.91 / 0.56 / 0.33;
        violent 30 ms 0.157 / 0.190 / 0.164 against 0.138 / 0.179 / 0.155, 20 ms 0.094 / 0.137 / 0.152 against
        0.096 / 0.139 / 0.160, twelve more of each 0.323 / 0.435 / 0.396 against 0.322 / 0.433 / 0.403 and
        0.348 / 0.459 / 0.380 against 0.347 / 0.458 / 0.379; photographic violent 30 ms 0.353 / 0.390 / 0.446
        against 0.353 / 0.388 / 0.446, 20 ms 0.384 / 0.418 / 0.502 against 0.367 / 0.434 / 0.510, twelve more
        at 30 ms 0.172 / 0.343 / 0.276 against 0.175 / 0.317 / 0.270; dim 40 ms 0.214 / 0.272 / 0.102 against
        0.213 / 0.273 / 0.103. The violent and photographic sets' RMSE follows their few sequences that turn
        at 8-11 rad/s; their frames over 1 rad/s within a quarter of the truth went up on every one (0.917
        against 0.900 at 30 ms, 0.877 against 0.872 on the twelve photographic, dim 0.818 against 0.805). Error
        over reported stddev: the development split 0.71 / 0.85 / 0.51 against 0.91 / 1.00 / 0.58, violent 30
        ms 0.66 / 1.03 / 0.95 against 0.69 / 0.94 / 1.00.
        Dropped in the first solve instead (the depths held): the development split 0.093 / 0.077 / 0.037, but
        translation with depths off by exp(N(0, 0.5)) lost 9 % of its size (test_fused); 5: 0.096 / 0.084 / 0.040
        (dropped in the first solve).
    outlier_share: the stages run again only where at least this share of the tracks is dropped (in 20 % of the
        development split's solves, 25 % of the violent 30 ms set's; with any share, 93-98 %, at 1.9 x the
        solve's cost): 0.1 against 0, development split 0.088 / 0.078 / 0.039 against 0.087 / 0.079 / 0.039,
        violent 30 ms 0.157 / 0.190 / 0.164 against 0.156 / 0.185 / 0.163, 20 ms 0.094 / 0.137 / 0.152 against
        0.094 / 0.135 / 0.159; 0.2 kept none of the development split's gain (0.101 / 0.084 / 0.044).
    free_depth_iterations: Gauss-Newton steps of that solve, which starts from the solution with the depths
        held. It does not converge within them: with the depths free the twist creeps along the
        rotation-translation ambiguity by 0.01-0.03 m/s or rad/s per step after 8 steps, so the number of
        steps is a regulariser as much as a cost. 3 against 8 (fused, w ratio to zero velocity, the
        shipped network's depth): development split 0.113 / 0.091 / 0.049 against 0.113 / 0.089 / 0.048
        (2: 0.120 / 0.095 / 0.054; 5: 0.111 / 0.088 / 0.049; 12: 0.113 / 0.089 / 0.047), development
        photographic sequences 0.046 / 0.033 / 0.020 against 0.048 / 0.034 / 0.021, violent 20 ms ones 0.051
        / 0.051 / 0.072 against 0.054 / 0.050 / 0.072; a third of the solve's steps (it ran 7.8 of 8 on
        average over the benchmark's stage-cost frames, 9.1 of the fused solve's 16.1 ms p50 on the 2-core
        2.0 GHz Xeon).
    network_depth_sigma: the log-depth standard deviation the pipeline gives a network's depths (measured
        depth is held exact): the shipped network's depth is off by a factor of 0.46-2.5 in scale and 0.2-1.0
        in the standard deviation of log(predicted / true) on the development sequences. 1.0 against 0.5 and
        2.0 (share 0.15): development split w 0.114 / 0.090 / 0.046 against 0.107 / 0.119 / 0.046 and
        0.121 / 0.086 / 0.048.
    suspect_track_sigma: tracks whose estimated sigma (px of the image they are in) exceeds this disagree beyond
        what tracking noise does: LK locked a period off on a periodic texture, or slid along the streaks of
        40-60 px of blur, and the fit is a compromise between motions; the covariance is then multiplied by
        (sigma / suspect_track_sigma)^2 on top of the sigma^2 it already carries (0: never), so that such an
        estimate is not a confident wrong answer (FusedFit.disagreeing). Calibrated on development sets (fused,
        run_pipeline, one onnxruntime thread; RMS of w error / reported stddev x / y / z): the frames whose
        tracks' sigma is 4-8 px 1.63 / 3.44 / 1.81 without it (mean |w error| 3.3 rad/s), 0.87 / 1.94 / 0.89
        with 3; over 8 px 1.90 / 2.89 / 2.34 (5.6 rad/s) and 0.54 / 0.88 / 0.69; photographic violent 30 ms
        (seeds 900400-900405; 36 of its 120 frames over 3 px) 1.05 / 1.72 / 1.46 and 0.51 / 0.87 / 0.94; violent
        30 ms (900010-900011; 3 of 40) the same to 0.01; the development split, violent 20 ms and dim 40 ms
        sequences (900300-900305) unchanged (no frame over 3 px). On the 4-8 and the over-8 px frames a threshold
        of 2 gives 0.58 / 1.29 / 0.59 and 0.36 / 0.59 / 0.46 (wider than the errors), 4 gives 1.16 / 2.58 / 1.19
        and 0.72 / 1.17 / 0.92.
    covariance_scale: factor on the fit's covariance: the tracks' errors are not independent (a smeared
        corner errs along the blur on both sides of the window). Calibrated with blur-imu-validate on the
        development split (12 x 20 frames, shipped network): with 17.8 the RMS of error / reported stddev is
        0.53-1.06 per axis (1 = honest; 13.9 would centre its mean).
    measured_depth_covariance_scale: the covariance_scale the pipeline gives the solve where the depth is
        measured: without the network's depth errors the same fit errs far less than its covariance says.
        Calibrated with the rendered depth as the measured depth (run_pipeline, one onnxruntime thread) on
        the development split (blur-imu-validate --split development --sequences 12 --measured-depth) and
        six development translation sequences at 320x240 (seeds 900500-900505): with 17.8 their pooled mean
        squared error / reported stddev (the node's stddev floors of then, 0.02, included) was 0.140, RMS per
        axis v 0.25 / 0.46 / 0.28, w 0.60 / 0.25 / 0.25: its variance 7 times too large. With 2.5: pooled 0.675 (RMS v
        0.53 / 1.09 / 0.59, w 1.34 / 0.44 / 0.49; without the floors 1.199), the development split alone 0.209
        (v 0.52 / 0.47 / 0.62, w 0.37 / 0.38 / 0.33: the floors outweigh the fit's w stddev there, so
        blur-imu-validate calls for 0.52), the benchmark's eight rendered sequences 0.148. The pooled factor is
        kept under 1 (on the safe side) where a failing translation sequence (900503) is overconfident. With
        the floors of 0.005 since, the development split reads v 0.71 / 0.63 / 0.79, w 0.68 / 0.73 / 0.61
        (PipelineConfig.min_angular_stddev).
    depth_mode_sigma: standard deviation (log-depth) of the errors that a network's depth map shares over the
        frame: a scale common to every point and a gradient along each image axis (per unit of normalised image
        coordinate). network_depth_sigma treats each point's error as its own, which many tracks average away;
        these do not average, and with translation they trade it against rotation (a camera sliding sideways
        past a depth map that slants the wrong way reads as a turn). Their effect on the twist, to first order
        through the tracks' equations with the depths held (the solve's first stage, which picks its basin),
        is added to the covariance of every solve with translation on the network's depth (0: none).
        Calibrated on the development split (run_pipeline, one onnxruntime thread; the estimates do not
        change): 0.3 against none, the mean of the squared error's Mahalanobis norm over 6 (1 = honest, the full
        6x6 covariance) 1.03 against 1.59, frames outside its 99 % ellipsoid 10.0 against 17.9 %, RMS of error /
        reported stddev per axis w 0.72 / 0.82 / 0.52 and v 0.79 / 0.78 / 0.64 against 0.76 / 0.89 / 0.61 and
        0.87 / 0.84 / 0.95 (0.35: w z 0.51, 0.5: 0.47, too wide). Elsewhere, the same norm: dim 40 ms
        photographic sequences at 20 Hz (full well 300-1200 electrons, seeds 900300-900305) 4.89 against 8.39,
        34 against 43 % outside, though not on its 900302: it slides sideways past a depth map that does not
        correlate with the truth and reads a 0.3-0.7 rad/s turn at a w y stddev of 0.06-0.11 rad/s against
        0.06-0.10 without (a minimum of its own, which a first-order spread does not reach); violent 20 ms
        (900100-900105) 4.35 against 5.84;
        photographic mixed 0.68 against 0.91, six translation sequences at 320x240 (900500-900505) 0.62 against
        0.73, mixed at 120 fps 0.35 against 0.44; violent and photographic violent 30 ms the same to 0.07.
        0.22 ms per solve with translation (median; 59 of the 126 solves of six development sequences).
    """

    robust_scale: float = 2.4
    min_track_sigma: float = 0.2
    min_blur_sigma: float = 0.2
    max_iterations: int = 8
    refine_iterations: int = 2
    tolerance: float = 1e-2
    linear_prior: float = 0.0
    angular_prior: float = 0.0
    twist_model: str = "linear"
    linear_acceleration_prior: float = 5.0
    angular_acceleration_prior: float = 20.0
    blur_length_weight: float = 0.04
    blur_orientation_weight: float = 0.04
    translation_penalty: float = 2.5
    min_test_sigma: float = 0.05
    free_depth_share: float = 0.15
    outlier_sigmas: float = 4.0
    outlier_share: float = 0.1
    free_depth_iterations: int = 3
    network_depth_sigma: float = 1.0
    suspect_track_sigma: float = 3.0
    covariance_scale: float = 17.8
    measured_depth_covariance_scale: float = 2.5
    depth_mode_sigma: float = 0.3

    def for_depth(self, measured: bool) -> FusedConfig:
        """These settings for a solve whose depth is measured (measured_depth_covariance_scale as its
        covariance_scale) or the network's (as they are)."""
        return replace(self, covariance_scale=self.measured_depth_covariance_scale) if measured else self

    def validate(self) -> None:
        """Raise ValueError naming the bad setting."""
        checks = [
            (self.robust_scale > 0, "robust_scale must be > 0 sigmas"),
            (self.min_track_sigma > 0 and self.min_blur_sigma > 0, "sigma floors must be > 0 px"),
            (self.max_iterations >= 1 and self.tolerance > 0, "max_iterations must be >= 1, tolerance > 0"),
            (self.linear_prior >= 0 and self.angular_prior >= 0, "priors must be >= 0 (0 = no prior)"),
            (
                self.covariance_scale > 0 and self.measured_depth_covariance_scale > 0,
                "covariance_scale and measured_depth_covariance_scale must be > 0",
            ),
            (
                self.free_depth_share >= 0 and self.network_depth_sigma >= 0,
                "free_depth_share and network_depth_sigma must be >= 0",
            ),
            (self.refine_iterations >= 1, "refine_iterations must be >= 1"),
            (
                self.translation_penalty > 0 and self.min_test_sigma > 0,
                "translation_penalty, min_test_sigma must be > 0",
            ),
            (self.free_depth_iterations >= 1, "free_depth_iterations must be >= 1"),
            (self.depth_mode_sigma >= 0, "depth_mode_sigma must be >= 0 (0: none)"),
            (
                self.outlier_sigmas >= 0 and 0 <= self.outlier_share < 1,
                "outlier_sigmas must be >= 0 (0: no tracks dropped) and outlier_share in [0, 1)",
            ),
            (self.twist_model in TWIST_MODELS, f"twist_model must be one of {TWIST_MODELS}"),
            (self.suspect_track_sigma >= 0, "suspect_track_sigma must be >= 0 px (0: never inflate)"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"{message} (FusedConfig: {self})")


@dataclass(frozen=True)
class Correspondences:
    """Pixels of frame k and where a neighbour sees them.

    points (N,2) px in frame k's image (intrinsics of that image); targets (N,2) px in the neighbour's image
    (same camera); depth (N,) m of the points in frame k; dt (N,) s from the instant frame k saw each point
    to the instant the neighbour saw it (negative for the previous frame). depth_sigma: standard deviation
    of the depths' natural logarithm (0: exact): each point's log-depth is then solved with it as a
    zero-mean prior about log(depth). seen_at (N,) s: the instant frame k saw each point, from frame k's
    mid-exposure stamp (a rolling shutter's row times; None: 0, a global shutter), where the twist changing
    over the window (twist_model "linear") is taken from.
    """

    points: np.ndarray
    targets: np.ndarray
    depth: np.ndarray
    dt: np.ndarray
    depth_sigma: float = 0.0
    seen_at: np.ndarray | None = None

    def offsets(self) -> np.ndarray:
        """seen_at (N,) s, zeros for a global shutter."""
        return np.zeros(len(self.dt)) if self.seen_at is None else self.seen_at

    def usable(self) -> Correspondences:
        """The correspondences with finite, positive depth and finite coordinates and times."""
        offsets = self.offsets()
        with np.errstate(invalid="ignore"):
            keep = (np.isfinite(self.depth) & (self.depth > 0) & np.isfinite(self.points).all(axis=1)
                    & np.isfinite(self.targets).all(axis=1) & np.isfinite(self.dt) & (self.dt != 0)
                    & np.isfinite(offsets))  # fmt: skip
        return Correspondences(self.points[keep], self.targets[keep], self.depth[keep], self.dt[keep],
                               self.depth_sigma, offsets[keep])  # fmt: skip


@dataclass(frozen=True)
class BlurSamples:
    """The frame's blur flow on its grid: pixel coordinates u, v (N,) px of the grid, flow (2,N) px of the
    grid over the exposure, depth (N,) m, the grid's intrinsics, the exposure time tau (s), and whether each
    pixel's sign is its own (``per_pixel``) or the field's (``consistent``). seen_at (N,) s: the middle of each
    pixel's exposure from frame k's mid-exposure stamp (a rolling shutter's row times; None: 0), where the
    changing twist (twist_model "linear") is taken for its blur."""

    u: np.ndarray
    v: np.ndarray
    flow: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    exposure_time: float
    per_pixel: bool
    seen_at: np.ndarray | None = None


@dataclass(frozen=True)
class FusedFit:
    """The twist of the camera at frame k's mid-exposure, optical frame: linear (3,) m/s, angular (3,) rad/s;
    linear_acceleration (3,) m/s^2, angular_acceleration (3,) rad/s^2: the twist's rate over the window;
    rate_measured: whether the correspondences on both sides of the frame measured it (otherwise it is the
    rate held, or 0).

    covariance (6,6): linear then angular, (m/s)^2 and (rad/s)^2. track_sigma / blur_sigma: the families'
    estimated noise (px; NaN when absent); tracks / blur_pixels: how many of each entered the final solve
    (the tracks the outlier drop kept); iterations: Gauss-Newton steps taken. translation_observed: False when
    the tracks showed no parallax beyond their noise: the motion was solved as a rotation (linear 0, its
    covariance the full model's). disagreeing: the tracks' sigma exceeded FusedConfig.suspect_track_sigma and
    the covariance was widened for it.
    """

    linear: np.ndarray
    angular: np.ndarray
    linear_acceleration: np.ndarray
    angular_acceleration: np.ndarray
    covariance: np.ndarray
    track_sigma: float
    blur_sigma: float
    tracks: int
    blur_pixels: int
    iterations: int
    translation_observed: bool
    rate_measured: bool
    disagreeing: bool = False

    @property
    def vector(self) -> np.ndarray:
        return np.concatenate([self.linear, self.angular])

    @property
    def rate(self) -> np.ndarray:
        """The twist's rate (6,) [a (m/s^2), alpha (rad/s^2)], as solve_fused's ``rate`` takes it."""
        return np.concatenate([self.linear_acceleration, self.angular_acceleration])


def bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Values (N,) of a float image (H,W) at pixel coordinates u, v (N,), NaN outside the image."""
    n = len(u)
    if not n:
        return np.zeros(0)
    width = -(-n // _REMAP_ROWS)  # the points as a map of at most _REMAP_ROWS rows (remap's limit)
    maps = np.zeros((-(-n // width) * width, 2), np.float32)
    maps[:n, 0], maps[:n, 1] = u, v
    out = cv2.remap(image.astype(np.float32, copy=False), maps.reshape(-1, width, 2), None, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))  # fmt: skip
    return out.reshape(-1)[:n].astype(np.float64)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Column-wise cross products a x b of (3,N) vectors."""
    out = np.empty_like(b)
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        np.multiply(a[j], b[k], out=out[i])
        out[i] -= a[k] * b[j]
    return out


def se3_inverse_apply(rho: np.ndarray, phi: np.ndarray, points: np.ndarray) -> np.ndarray:
    """R^T (X - t) for the poses (R, t) = exp([rho, phi]^) of per-point motions rho (3,N) m, phi (3,N) rad and
    points X (3,N) m: where each point is seen from the moved camera (3,N) m.

    Rodrigues' formula applied with cross products: R = I + a [phi]x + b [phi]x^2, t = J rho with SE(3)'s left
    Jacobian J = I + b [phi]x + c [phi]x^2 (a = sin t / t, b = (1 - cos t) / t^2, c = (t - sin t) / t^3).
    """
    theta2 = (phi * phi).sum(axis=0)
    small = theta2 < 1e-12
    theta = np.sqrt(np.where(small, 1.0, theta2))
    sin, cos = np.sin(theta), np.cos(theta)
    a = np.where(small, 1.0 - theta2 / 6.0, sin / theta)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - cos) / theta**2)
    c = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (theta - sin) / theta**3)
    phi_rho = _cross(phi, rho)
    y = points - (rho + b * phi_rho + c * _cross(phi, phi_rho))
    phi_y = _cross(phi, y)
    moved: np.ndarray = y - a * phi_y + b * _cross(phi, phi_y)
    return moved


def _pose_inverse(rho: list[float], phi: list[float]) -> np.ndarray:
    """[R^T | -R^T t] (3,4) of one pose (R, t) = exp([rho, phi]^), rho m, phi rad: X -> R^T (X - t).

    Rodrigues' formula with K = [phi]x: R^T = I - a K + b K^2, and R^T t = R^T J rho = J^T rho = rho - b K rho +
    c K^2 rho (SE(3)'s left Jacobian J = I + b K + c K^2, R^T J its transpose); a, b, c as in
    :func:`se3_inverse_apply`. Python floats: one pose costs less than numpy's per-call overhead.
    """
    p0, p1, p2 = phi
    theta2 = p0 * p0 + p1 * p1 + p2 * p2
    if theta2 < 1e-12:
        a, b, c = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0
    else:
        theta = math.sqrt(theta2)
        a, b, c = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2, (theta - math.sin(theta)) / theta**3
    r0, r1, r2 = rho
    k0, k1, k2 = p1 * r2 - p2 * r1, p2 * r0 - p0 * r2, p0 * r1 - p1 * r0  # K rho
    dot = p0 * r0 + p1 * r1 + p2 * r2  # K^2 rho = phi (phi . rho) - theta^2 rho
    o0 = -(r0 - b * k0 + c * (p0 * dot - theta2 * r0))
    o1 = -(r1 - b * k1 + c * (p1 * dot - theta2 * r1))
    o2 = -(r2 - b * k2 + c * (p2 * dot - theta2 * r2))
    diag = 1.0 - b * theta2
    return np.array([
        [diag + b * p0 * p0, a * p2 + b * p0 * p1, -a * p1 + b * p0 * p2, o0],
        [-a * p2 + b * p1 * p0, diag + b * p1 * p1, a * p0 + b * p1 * p2, o1],
        [a * p1 + b * p2 * p0, -a * p0 + b * p2 * p1, diag + b * p2 * p2, o2],
    ])  # fmt: skip


class _InterFrame:
    """All neighbours' correspondences: predicted pixels under a twist, its rate and the points' log-depth
    offsets delta (N,) (depth = depth * exp(delta)), and their linearisation."""

    def __init__(self, c: Correspondences, intrinsics: Intrinsics, depth_sigma: np.ndarray) -> None:
        k = intrinsics
        self.k = k
        self.dt = c.dt
        # (2,N): the twist's and its rate's factors in the motion from the instant s0 = seen_at that frame k saw the
        # point to s0 + dt: the integral of xi + s xi' over it, dt xi + (dt^2 / 2 + dt s0) xi'
        offsets = c.offsets()
        self.times = np.stack([c.dt, c.dt * (0.5 * c.dt + offsets)])
        self.targets = c.targets.T  # (2,N)
        self.focal = np.array([[k.fx], [k.fy]])
        self.centre = np.array([[k.cx], [k.cy]])
        self.points = np.stack([(c.points[:, 0] - k.cx) / k.fx, (c.points[:, 1] - k.cy) / k.fy,
                                np.ones(len(c.dt))]) * c.depth  # fmt: skip  # (3,N) m in frame k
        # precision of each point's log-depth prior; 0 where the depth is exact (delta then stays 0)
        self.depth_precision = np.divide(1.0, depth_sigma**2, out=np.zeros(len(c.dt)), where=depth_sigma > 0)
        self.free_depth = bool((self.depth_precision > 0).any())
        # a global shutter sees each neighbour's points at one dt, in one run of the merged arrays: one pose per
        # run, applied as a matrix (a rolling shutter's row times keep a pose per point)
        starts = np.concatenate([[0], np.flatnonzero(np.diff(self.times, axis=1).any(axis=0)) + 1])
        self.runs: list[slice] = []
        if len(starts) <= _MAX_POSE_RUNS:
            self.runs = [slice(a, b) for a, b in zip(starts, [*starts[1:], len(c.dt)], strict=True)]
            self.run_times = self.times[:, starts]  # (2,G)

    def _transform(self, xi: np.ndarray, points: np.ndarray, rays: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Points X (3,N) m of frame k seen from the neighbours' poses (R, t) under twist xi: R^T (X - t), and
        R^T X when rays (else None)."""
        rate = xi.reshape(2, 6).T
        if not self.runs:
            motion = rate @ self.times  # (6,N): s xi + s^2/2 xi' per point
            moved = se3_inverse_apply(motion[:3], motion[3:], points)
            return moved, se3_inverse_apply(np.zeros_like(motion[:3]), motion[3:], points) if rays else None
        moved = np.empty_like(points)
        rotated = np.empty_like(points)
        for run, motion in zip(self.runs, (rate @ self.run_times).T.tolist(), strict=True):
            pose = _pose_inverse(motion[:3], motion[3:])
            np.matmul(pose[:, :3], points[:, run], out=rotated[:, run])
            np.add(rotated[:, run], pose[:, 3:], out=moved[:, run])
        return moved, rotated if rays else None

    def linearise(
        self, xi: np.ndarray, delta: np.ndarray, depth_jacobian: bool | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Residual targets - prediction (2,N) px (NaN behind the camera), d prediction / d [xi, xi'] (12,2,N)
        and d prediction / d delta (2,N), None while the depths are held (free_depth False) unless
        depth_jacobian says otherwise (True: always, False: never; None: as free_depth).

        d / d xi is the motion field at the predicted point times dt (a small extra motion at the
        neighbour's pose): exact to first order in the rotation over dt, enough for the steps to converge to
        the exact residual's solution. d / d delta is exact: the point moves along its ray, which only the
        translation turns into a displacement.
        """
        with_depth = self.free_depth if depth_jacobian is None else depth_jacobian
        moved, ray = self._transform(xi, self.points * np.exp(delta), with_depth)  # ray: d moved / d delta
        projected, inv_z = self._normalised(moved)
        field = motion_field_design(projected[0], projected[1], inv_z, self.k.fx, self.k.fy)
        jac = (field[None] * self.times[:, None, None, :]).reshape(12, 2, -1)
        along = None
        if ray is not None:  # R^T X
            along = (ray[:2] - projected * ray[2]) * inv_z * self.focal
        return self.targets - (projected * self.focal + self.centre), jac, along

    def residual(self, xi: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """Residual targets - prediction (2,N) px (NaN behind the camera)."""
        projected, _ = self._normalised(self._transform(xi, self.points * np.exp(delta), False)[0])
        residual: np.ndarray = self.targets - (projected * self.focal + self.centre)
        return residual

    @staticmethod
    def _normalised(moved: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised coordinates (2,N) of points (3,N) m seen from the neighbours' poses, and their 1/z (N,)."""
        z = moved[2]
        inv_z = np.divide(1.0, z, out=np.full_like(z, np.nan), where=z > 1e-6)
        return moved[:2] * inv_z, inv_z


def _blur_jacobian(b: BlurSamples) -> np.ndarray:
    """d flow / d xi (6,2,N) of the blur samples (px of the grid per m/s, rad/s; xi' integrates to 0)."""
    k = b.intrinsics
    design = motion_field_design((b.u - k.cx) / k.fx, (b.v - k.cy) / k.fy, 1.0 / b.depth, k.fx, k.fy)
    jac: np.ndarray = design * b.exposure_time
    return jac


class _Blur:
    """One component of the blur flow's equations, flow_i = +-A_i (tau (xi + s_i xi')), A the grid's motion-field
    matrix, s_i the middle of pixel i's exposure from frame k's (BlurSamples.seen_at; 0 for a global shutter).

    Each pixel's residual is split along its observed blur (``along``: the length, which a network can
    misread as a whole) and across it (``across``: the orientation, blind to length), each a family of
    its own with its own noise.
    """

    def __init__(self, b: BlurSamples, component: str, jac: np.ndarray) -> None:
        """jac: :func:`_blur_jacobian` of b (the components share it)."""
        length = np.hypot(b.flow[0], b.flow[1])
        unit = b.flow / np.maximum(length, 1e-12)
        if component == "across":
            unit = np.stack([-unit[1], unit[0]])
        self.along = jac[:, 0] * b.flow[0] + jac[:, 1] * b.flow[1]  # (6,N): d (flow . predicted flow) / d xi
        self.component = jac[:, 0] * unit[0] + jac[:, 1] * unit[1]  # (6,N): d (unit . predicted flow) / d xi
        self.length = length if component == "along" else np.zeros_like(length)
        self.per_pixel = b.per_pixel
        self.seen_at = b.seen_at if b.seen_at is not None and b.seen_at.any() else None

    def linearise(self, xi: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray, None]:
        """Residual (1,N) px of the flow oriented to agree with the prediction and its Jacobian (12,1,N); the
        tracked points' log-depths (delta) do not enter."""
        dot = xi[:6] @ self.along
        predicted = xi[:6] @ self.component
        if self.seen_at is not None:  # each row's blur at the twist of its own time
            dot = dot + self.seen_at * (xi[6:] @ self.along)
            predicted = predicted + self.seen_at * (xi[6:] @ self.component)
        sign = np.where(dot < 0, -1.0, 1.0) if self.per_pixel else (-1.0 if dot.sum() < 0 else 1.0)
        jac = np.zeros((12, 1, len(dot)))
        jac[:6, 0] = self.component * sign
        if self.seen_at is not None:
            jac[6:, 0] = jac[:6, 0] * self.seen_at
        return (self.length - sign * predicted)[None], jac, None


def _median(values: np.ndarray) -> float:
    """Median of the finite values (N,); NaN when there are none (numpy's median costs 15 x a sort here)."""
    ordered = np.sort(values[np.isfinite(values)])
    n = len(ordered)
    if not n:
        return math.nan
    return float(ordered[n // 2] if n % 2 else 0.5 * (ordered[n // 2 - 1] + ordered[n // 2]))


def _sigma(r: np.ndarray, floor: float) -> float:
    """Robust per-component noise (px) from the residual lengths of (c,N) residuals, c = 1 or 2."""
    median = _median(np.sqrt((r * r).sum(axis=0)))
    if math.isnan(median):
        return floor
    return max(floor, median * (_MEDIAN_TO_SIGMA if r.shape[0] == 2 else 1.0 / 0.6745))


def _kabsch_rotation(term: _InterFrame) -> np.ndarray:
    """Angular velocity (3,) rad/s of the rotation-only fit of each side's bearings (previous, next frame)."""
    num = np.zeros(3)
    den = 0.0
    src_all = term.points / np.sqrt((term.points * term.points).sum(axis=0))
    dst_all = np.ones((3, term.targets.shape[1]))
    dst_all[:2] = (term.targets - term.centre) / term.focal
    dst_all /= np.sqrt((dst_all * dst_all).sum(axis=0))
    for side in (term.dt < 0, term.dt > 0):
        if side.sum() < 3:
            continue
        _, u, vt = cv2.SVDecomp(dst_all[:, side] @ src_all[:, side].T)
        if np.linalg.det(u @ vt) < 0:
            u[:, 2] = -u[:, 2]
        m = u @ vt  # dst = M src, M = R^T
        dt = float(term.dt[side].mean())
        num -= cv2.Rodrigues(m)[0].ravel() * dt
        den += dt * dt
    return num / den


def _irls_weights(r: np.ndarray, finite: np.ndarray, sigma: float, weight: float, cfg: FusedConfig) -> np.ndarray:
    """Per-residual weights (N,) of residuals r (2,N) px with noise sigma px: the Cauchy loss's at
    cfg.robust_scale sigmas times the family's information factor weight, over sigma^2; 0 where not finite."""
    w: np.ndarray = finite * weight / (1.0 + (r * r).sum(axis=0) / (cfg.robust_scale * sigma) ** 2) / sigma**2
    return w


def _gauss_newton(
    families: list[tuple[_InterFrame | _Blur, float, float]],
    xi: np.ndarray,
    delta: np.ndarray,
    prior: tuple[np.ndarray, np.ndarray],
    cfg: FusedConfig,
    sigma_floor: float | None,
    max_steps: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[float], int]:
    """Robust Gauss-Newton over the families [(term, sigma, weight)] from xi and the tracked points' log-depth
    offsets delta (weight: information factor); prior: the twist's prior precisions (12,) and their centre.

    The log-depths, one unknown per point with its prior, are eliminated point by point (Schur complement),
    so the normal matrix returned is that of the twist with the depths solved for. sigma_floor None: every
    family's sigma stays as given; otherwise each family's sigma is re-estimated from its residuals at every
    step, floored there. Returns xi, delta, the normal matrix (the inverse covariance), the sigmas and the
    steps taken.
    """
    sigmas = [sigma for _, sigma, _ in families]
    prior_precision, centre = prior
    prior_normal = np.diag(prior_precision)
    normal = prior_normal
    steps = 0
    while steps < max_steps:
        steps += 1
        normal = prior_normal
        rhs = -prior_precision * (xi - centre)
        depth_terms = None
        for k, (term, _, weight) in enumerate(families):
            r, jac, along = term.linearise(xi, delta)
            if sigma_floor is not None:
                sigmas[k] = _sigma(r, sigma_floor)
            finite = np.isfinite(r).all(axis=0)  # the Jacobian is NaN exactly where the residual is
            if not finite.all():  # zero weight there, so that the points keep their places in delta
                r, jac = np.where(finite, r, 0.0), np.where(finite, jac, 0.0)
                along = None if along is None else np.where(finite, along, 0.0)
            w = _irls_weights(r, finite, sigmas[k], weight, cfg)
            jw = (jac * w).reshape(12, -1)
            normal = normal + jw @ jac.reshape(12, -1).T
            rhs = rhs + jw @ r.reshape(-1)
            if along is not None and isinstance(term, _InterFrame):
                precision = term.depth_precision
                free = precision > 0
                h = np.where(free, w * (along * along).sum(axis=0) + precision, 1.0)
                cross = np.where(free, (jac * (w * along)).sum(axis=1), 0.0)  # (12,N): J^T W d pred / d delta
                e = np.where(free, w * (along * r).sum(axis=0) - precision * delta, 0.0)
                normal = normal - (cross / h) @ cross.T
                rhs = rhs - cross @ (e / h)
                depth_terms = (cross, h, e)
        solved, step = cv2.solve(normal, rhs[:, None])  # LU; numpy's solve costs 5 x as much on a 12 x 12 system
        if not solved:
            raise ValueError("the inter-frame correspondences do not determine the motion (degenerate)")
        step = step.ravel()
        xi = xi + step
        if depth_terms is not None:
            cross, h, e = depth_terms
            delta = delta + (e - step @ cross) / h
        if max(map(abs, step[:6].tolist())) < cfg.tolerance:
            break
    return xi, delta, normal, sigmas, steps


def _robust_cost(term: _InterFrame, xi: np.ndarray, delta: np.ndarray, sigma: float, cfg: FusedConfig) -> float:
    """The Cauchy cost of the term's residuals at xi and log-depths delta, with the log-depths' prior, in
    chi-square units (about sum |r/sigma|^2 when small)."""
    r = term.residual(xi, delta)
    u2 = (r * r).sum(axis=0) / sigma**2
    c2 = cfg.robust_scale**2
    return float(np.sum(c2 * np.log1p(np.where(np.isfinite(u2), u2, 1e6) / c2)) + term.depth_precision @ delta**2)


def _translation_statistic(xi: np.ndarray, normal: np.ndarray, prior: np.ndarray) -> float:
    """Wald statistic (chi-square units) of the translation and its rate in a Gauss-Newton solution xi with
    normal matrix ``normal``: what setting them to 0 would add to the cost to first order, the other
    unknowns re-solved (the Schur complement). Components the prior pins count as absent."""
    tested = [i for i in (0, 1, 2, 6, 7, 8) if prior[i] < _PINNED]
    rest = [i for i in range(12) if i not in tested]
    block = normal[np.ix_(tested, tested)] - normal[np.ix_(tested, rest)] @ np.linalg.solve(
        normal[np.ix_(rest, rest)], normal[np.ix_(rest, tested)]
    )
    return float(xi[tested] @ block @ xi[tested])


def _within(residual: np.ndarray, distance: float) -> np.ndarray:
    """Which tracks (N,) bool a solution's residual (2,N) px (_InterFrame.residual) puts within distance px
    (behind the camera, NaN: not)."""
    lengths = np.sqrt(np.square(residual).sum(axis=0))
    with np.errstate(invalid="ignore"):
        within: np.ndarray = lengths <= distance
    return within


def _translation_share(term: _InterFrame, xi: np.ndarray) -> float:
    """Median over the tracks of |translation's displacement| / |rotation's| under twist xi (first order)."""
    x, y = term.points[0] / term.points[2], term.points[1] / term.points[2]
    field = motion_field_design(x, y, 1.0 / term.points[2], term.k.fx, term.k.fy)  # (6,2,N)
    trans = xi[:3] @ field[:3].reshape(3, -1)
    rot = xi[3:6] @ field[3:].reshape(3, -1)
    trans2, rot2 = (np.square(f).reshape(2, -1).sum(axis=0) for f in (trans, rot))  # squared lengths (N,)
    return _median(np.sqrt(trans2 / np.maximum(rot2, 1e-18)))


def _depth_mode_covariance(
    term: _InterFrame, xi: np.ndarray, delta: np.ndarray, prior: np.ndarray, sigma: float, cfg: FusedConfig
) -> np.ndarray:
    """(6,6) spread of the twist from the errors a network's depth map shares over the frame
    (FusedConfig.depth_mode_sigma): for each of a log-depth scale and gradients along x and y, the Gauss-Newton
    step of the tracks' equations with the depths held (prior precisions ``prior`` (12,)) when the points'
    log-depths move by that mode, their residuals weighed as at xi (tracks' sigma ``sigma``, px). Zero where no
    depth is the network's."""
    network = term.depth_precision > 0
    if not network.any():
        return np.zeros((6, 6))
    r, jac, along = term.linearise(xi, delta, depth_jacobian=True)
    assert along is not None  # depth_jacobian=True
    finite = np.isfinite(r).all(axis=0) & network
    r, jac, along = np.where(finite, r, 0.0), np.where(finite, jac, 0.0), np.where(finite, along, 0.0)
    w = _irls_weights(r, finite, sigma, 1.0, cfg)
    cross = (jac * (w * along)).sum(axis=1)  # (12,N): J^T W d prediction / d log-depth, per point
    normal = np.diag(prior) + (jac * w).reshape(12, -1) @ jac.reshape(12, -1).T  # the depths held
    x, y = term.points[0] / term.points[2], term.points[1] / term.points[2]
    modes = np.stack([np.ones_like(x), x, y])  # (3,N): scale, gradient along x, along y
    solved, steps = cv2.solve(normal, cross @ modes.T)
    if not solved:
        raise ValueError("the inter-frame correspondences do not determine the motion (degenerate)")
    spread = steps[:6] * cfg.depth_mode_sigma
    mode_covariance: np.ndarray = spread @ spread.T
    return mode_covariance


def _covariance(normal: np.ndarray, prior: np.ndarray, spread: np.ndarray) -> np.ndarray:
    """(6,6) covariance of the twist from a normal matrix solved with ``prior``, the rate's prior replaced by
    ``spread`` (a constant-twist solve still reports what a twist changing over the window leaves open)."""
    full = normal - np.diag(prior) + np.diag(spread)
    scale = 1.0 / np.sqrt(np.diag(full))
    vals, vecs = np.linalg.eigh(full * np.outer(scale, scale))
    if not vals[0] > 1e-12 * vals[-1]:
        raise ValueError("the inter-frame correspondences do not determine the motion (degenerate)")
    covariance: np.ndarray = ((vecs / vals) @ vecs.T * np.outer(scale, scale))[:6, :6]
    return covariance


@dataclass
class _Tracks:
    """The stages of the tracks alone: twist and rate xi (12,), log-depth offsets delta (N,), the prior precisions
    (12,) and centre the later stages keep (the rotation-only model's where translation was not observed), the
    tracks' sigma (px), whether translation was observed, the normal matrix the covariance comes from with its
    prior, and the Gauss-Newton steps taken."""

    xi: np.ndarray
    delta: np.ndarray
    prior: np.ndarray
    centre: np.ndarray
    sigma: float
    translation: bool
    final: tuple[np.ndarray, np.ndarray]
    steps: int


def _solve_tracks(
    term: _InterFrame,
    free_depth: bool,
    start: np.ndarray,
    prior: np.ndarray,
    centre: np.ndarray,
    cfg: FusedConfig,
    translation_known: bool,
) -> _Tracks:
    """The correspondences alone from start (their sigma re-estimated at every step); the same with the translation
    held at 0, kept unless translation lowers the robust cost by more than translation_penalty times its BIC
    penalty (or translation_known: no test); where translation stays and moves the tracks enough
    (free_depth_share), the solve with every point's log-depth free within its prior (free_depth: the term has
    such priors)."""
    n_tracks = len(term.dt)
    at_prior = np.zeros(n_tracks)  # the log-depth offsets: the given depths
    tracks_alone: list[tuple[_InterFrame | _Blur, float, float]] = [(term, cfg.min_track_sigma, 1.0)]
    xi, delta, normal, (track_sigma,), steps = _gauss_newton(tracks_alone, start, at_prior, (prior, centre), cfg,
                                                             cfg.min_track_sigma, cfg.max_iterations)  # fmt: skip
    final = (normal, prior)  # the normal matrix the covariance comes from, and its prior (computed once, at the end)
    pinned = prior + np.repeat([_PINNED, 0.0, _PINNED, 0.0], 3)
    rotating = np.repeat([0.0, 1.0, 0.0, 1.0], 3)  # keeps the rotation-only model's unknowns
    penalty = cfg.translation_penalty * 3.0 * math.log(2.0 * n_tracks)  # BIC: 3 parameters, 2 residuals per track
    # the test weighs the tracks by their measured noise, not by the solve's floored sigma
    test_sigma = _sigma(term.residual(xi, delta), cfg.min_test_sigma)
    statistic = _translation_statistic(xi, normal, prior) * (track_sigma / test_sigma) ** 2
    translation = translation_known or statistic > _CLEAR_TRANSLATION * penalty
    if not translation:  # not clearly there: the rotation-only solve, and the robust costs of both
        # a rotation leaves the log-depths at their prior (they do not move a pixel without translation)
        xi_rot, _, _, _, more = _gauss_newton([(term, track_sigma, 1.0)], xi * rotating, at_prior,
                                              (pinned, centre * rotating), cfg, None,
                                              cfg.refine_iterations)  # fmt: skip
        steps += more
        gain = _robust_cost(term, xi_rot, at_prior, test_sigma, cfg) - _robust_cost(term, xi, delta, test_sigma, cfg)
        translation = gain > penalty
    if not translation:
        xi, delta, prior, centre = xi_rot * rotating, at_prior, pinned, centre * rotating
    elif free_depth and _translation_share(term, xi) >= cfg.free_depth_share:
        term.free_depth = True  # the same solve with each tracked point's log-depth an unknown within its prior
        xi, delta, normal, (track_sigma,), more = _gauss_newton(
            tracks_alone, xi, at_prior, (prior, centre), cfg, cfg.min_track_sigma, cfg.free_depth_iterations
        )
        steps += more
        final = (normal, prior)
    return _Tracks(xi, delta, prior, centre, track_sigma, translation, final, steps)


def solve_fused(
    correspondences: list[Correspondences],
    intrinsics: Intrinsics,
    blur: BlurSamples | None = None,
    config: FusedConfig | None = None,
    rate: np.ndarray | None = None,
    adjacent_translation: bool = False,
) -> FusedFit:
    """The camera's twist from inter-frame correspondences (one set per neighbour) and, optionally, its blur.

    intrinsics: of the image the correspondences' pixels are in. rate: the twist's rate (6,) [a (m/s^2),
    alpha (rad/s^2)] to hold where the correspondences lie on one side of the frame and cannot measure it
    (the adjacent frame's, measured with both neighbours; None: 0), so that the velocity at the frame is
    the interval's average carried over half the interval by the rate (twist_model "linear").
    adjacent_translation: that adjacent frame's solve observed translation; where the correspondences lie on one
    side, translation is then solved for without the test (one interval's parallax often stays under the test's
    threshold, and a camera does not stop translating within a frame interval: on the benchmark's rgbd bag
    the first frame's w error went from -0.059 / -0.067 / 0.022 to -0.030 / -0.051 / 0.017 rad/s, its v
    error from 0.17 / -0.20 / -0.19 to 0.12 / -0.13 / -0.12 m/s; w over zero velocity on the development split
    0.089 / 0.078 / 0.038 against 0.088 / 0.078 / 0.039, v 0.85 / 0.51 / 0.31 against 0.85 / 0.50 / 0.32, on its
    violent, photographic, dim and 120 fps sequences within 0.002 of before).

    Stages: the correspondences alone (their sigma re-estimated at every step); the same with the translation
    held at 0, kept unless translation lowers the robust cost by more than translation_penalty times its BIC
    penalty (a rotating camera's tracks otherwise trade t_x and w_y noise); where translation stays, the
    log-depths freed (free_depth_share). These run again without the tracks their solution leaves more than
    outlier_sigmas of their sigmas off, where those are outlier_share of them or more. Then, with a blur, both
    families from that solution with each family's sigma measured there and held, so that a family cannot
    shed its weight by drifting away from its own data. Raises ValueError when fewer than MIN_TRACKS
    usable correspondences remain or the equations do not determine the twist.
    """
    cfg = config or FusedConfig()
    cfg.validate()
    usable = [c.usable() for c in correspondences]
    n_tracks = sum(len(c.dt) for c in usable)
    if n_tracks < MIN_TRACKS:
        raise ValueError(f"only {n_tracks} inter-frame correspondences with a valid depth (need >= {MIN_TRACKS})")
    fields = ("points", "targets", "depth", "dt")
    points, targets, depth, dt = (np.concatenate([getattr(c, f) for c in usable]) for f in fields)
    seen_at = np.concatenate([c.offsets() for c in usable])
    merged = Correspondences(points, targets, depth, dt, seen_at=seen_at)
    depth_sigma = np.concatenate([np.full(len(c.dt), c.depth_sigma) for c in usable])
    term = _InterFrame(merged, intrinsics, depth_sigma)
    velocity = [1.0 / sd**2 if sd else 0.0 for sd in (cfg.linear_prior, cfg.angular_prior)]
    rates = [1.0 / sd**2 if sd else _PINNED for sd in (cfg.linear_acceleration_prior, cfg.angular_acceleration_prior)]
    spread = np.repeat(velocity + rates, 3)  # the covariance's prior: the rate free within its prior
    # the rate is solved for only where neighbours on both sides of the frame measure it
    both_sides = bool((term.dt < 0).any() and (term.dt > 0).any())
    rate_measured = cfg.twist_model == "linear" and both_sides
    prior = spread if rate_measured else np.repeat([*velocity, _PINNED, _PINNED], 3)
    centre = np.zeros(12)  # the prior's centre: 0, or the rate held
    if rate is not None and cfg.twist_model == "linear" and not both_sides:
        centre[6:] = rate
    free_depth, term.free_depth = term.free_depth, False
    start = np.concatenate([np.zeros(3), _kabsch_rotation(term), centre[6:]])
    translation_known = adjacent_translation and not both_sides
    tracks = _solve_tracks(term, free_depth, start, prior, centre, cfg, translation_known)
    inflation = 1.0  # the covariance's factor: (sigma of all the tracks / sigma of those kept)^2
    residual: np.ndarray | None = None  # the tracks' residual at their solution, once computed
    keep = None
    if cfg.outlier_sigmas:
        residual = term.residual(tracks.xi, tracks.delta)
        keep = _within(residual, cfg.outlier_sigmas * tracks.sigma)
    dropped = 0 if keep is None else n_tracks - int(keep.sum())
    if dropped and dropped >= cfg.outlier_share * n_tracks and n_tracks - dropped >= MIN_TRACKS:
        n_tracks -= dropped  # the stages again without the tracks their solution leaves off
        term = _InterFrame(Correspondences(points[keep], targets[keep], depth[keep], dt[keep], seen_at=seen_at[keep]),
                           intrinsics, depth_sigma[keep])  # fmt: skip
        term.free_depth = False
        kept = _solve_tracks(term, free_depth, tracks.xi, prior, centre, cfg, translation_known)
        inflation = max(1.0, (tracks.sigma / kept.sigma) ** 2)
        tracks = replace(kept, steps=tracks.steps + kept.steps)
        residual = None
    xi, delta, prior, centre, track_sigma, translation = (tracks.xi, tracks.delta, tracks.prior, tracks.centre,
                                                          tracks.sigma, tracks.translation)  # fmt: skip
    final, steps = tracks.final, tracks.steps
    blur_sigma = math.nan
    weights = (("along", cfg.blur_length_weight), ("across", cfg.blur_orientation_weight))
    if blur is not None and not (blur.flow.shape[1] >= MIN_TRACKS and any(w for _, w in weights)):
        blur = None  # too few blur pixels, or no blur weight: the tracks alone
    if blur is not None:
        track_sigma = _sigma(term.residual(xi, delta) if residual is None else residual, cfg.min_track_sigma)
        families: list[tuple[_InterFrame | _Blur, float, float]] = [(term, track_sigma, 1.0)]
        jac = _blur_jacobian(blur)
        for component, weight in weights:
            if weight:
                part = _Blur(blur, component, jac)
                families.append((part, _sigma(part.linearise(xi, delta)[0], cfg.min_blur_sigma), weight))
        blur_sigma = families[1][1]
        xi, delta, normal, _, more = _gauss_newton(families, xi, delta, (prior, centre), cfg, None,
                                                   cfg.refine_iterations)  # fmt: skip
        steps += more
        if translation:
            final = (normal, prior)
    disagreeing = 0 < cfg.suspect_track_sigma < track_sigma
    if disagreeing:  # FusedConfig.suspect_track_sigma
        inflation *= (track_sigma / cfg.suspect_track_sigma) ** 2
    covariance = _covariance(*final, spread) * cfg.covariance_scale * inflation
    if translation and cfg.depth_mode_sigma:  # FusedConfig.depth_mode_sigma: the network depth's shared errors
        covariance = covariance + _depth_mode_covariance(term, xi, delta, prior, track_sigma, cfg)
    return FusedFit(
        linear=xi[0:3].copy(),
        angular=xi[3:6].copy(),
        linear_acceleration=xi[6:9].copy(),
        angular_acceleration=xi[9:12].copy(),
        covariance=0.5 * (covariance + covariance.T),
        track_sigma=track_sigma,
        blur_sigma=blur_sigma,
        tracks=n_tracks,
        blur_pixels=blur.flow.shape[1] if blur is not None else 0,
        iterations=steps,
        translation_observed=translation,
        rate_measured=rate_measured,
        disagreeing=disagreeing,
    )


__all__ = ["BlurSamples", "Correspondences", "FusedConfig", "FusedFit", "bilinear", "se3_inverse_apply", "solve_fused"]
