"""The per-frame pipeline: image -> network -> motion-field solve -> registration and direction of time.

One implementation serves the node, the replay tool, the benchmarks and the tests.
Offline users call :meth:`VisualImu.push` and :meth:`VisualImu.finish`; the real-time
node splits the work into :meth:`VisualImu.prepare` (every frame, cheap),
:meth:`VisualImu.estimate_motion` (the network and solver, on the newest frame when the
worker is free) and :meth:`VisualImu.push_frame` (the three-frame ring buffer).

Three estimators (``PipelineConfig.estimator``):

- ``blur``: the paper's method, the frame's own blur flow and depth, the sign from the photometric check
  against the neighbours (:mod:`.disambiguation`);
- ``frames``: the frame's registrations to its neighbours alone (:mod:`.registration`), with the network's
  (or the measured) depth for translation, solved by :func:`.fused.solve_fused` without the blur term;
- ``fused``: one robust solve over both. A registration between two blurred frames relates their
  mid-exposure poses; with a rolling shutter each tracked pixel gets its own row's time.

When a neighbour or its registration is missing the solve uses what remains (one neighbour; for ``fused``
then the blur alone with the photometric check), and ``Estimate.mode`` says which it was.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from .disambiguation import DirectionCheck, gray_small, resolve_direction
from .fused import BlurSamples, Correspondences, FusedConfig, FusedFit, bilinear, solve_fused
from .intrinsics import Intrinsics
from .model import ModelMetadata, ModelRunner, default_model_path
from .preprocess import crop_resize, crop_to_aspect, normalize
from .registration import EARLIER_FRAME_TRACKER, MEASURED_DEPTH_TRACKER, Registration, TrackerConfig, register
from .rolling_shutter import network_row_offsets
from .solver import MotionFit, check_sampling, check_usable, flow_from_motion, solve_motion_field
from .undistort import Distortion, Undistorter, output_scale

LOG = logging.getLogger("blur_imu_ros")

EXPOSURE_STAMPS = ("start", "middle", "end")
DISAMBIGUATION_MODES = ("three_frame", "previous_only", "none")
ROBUST_LOSSES = ("none", "huber", "cauchy")
ESTIMATORS = ("fused", "blur", "frames")
# Estimate.mode: what an estimate was solved from.
MODE_TWO_NEIGHBOURS = "two_neighbours"  # registrations to both neighbours (+ the blur for fused)
MODE_ONE_NEIGHBOUR = "one_neighbour"  # one registration (+ the blur for fused)
MODE_BLUR = "blur"  # the frame's blur alone, sign from the photometric check
# a frame the drop policy kept from the network: its registrations alone, with its measured depth or the network's
# depth of its neighbours (_BorrowedDepth)
MODE_NOT_INFERRED = "not_inferred"
MODES = (MODE_TWO_NEIGHBOURS, MODE_ONE_NEIGHBOUR, MODE_BLUR, MODE_NOT_INFERRED)
_HOMOGRAPHY_INLIER_PX = 3.0  # px of the network input: _BorrowedDepth's homography
# The direction check reported for estimates whose direction of time comes from the registrations.
_REGISTERED = DirectionCheck(sign=1, margin=1.0, error_forward=math.nan, error_backward=math.nan, ambiguous=False)


@dataclass
class PipelineConfig:
    """Settings of the estimator (the node's run-time parameters map onto these).

    estimator: "fused" (blur + registrations to the neighbours), "blur" (the frame's blur alone, the
        paper's method) or "frames" (the registrations alone).
    exposure_time: shutter open time tau (s).
    exposure_stamp: what an image's stamp marks: shutter "start", "middle" or "end" (of the first row).
    disambiguation: "three_frame" (previous and next frame), "previous_only", "none".
    max_frame_gap: a longer interval between stamps (s) starts a new stream.
    border_crop: fraction of the flow grid dropped at each border before the solve.
    sample_stride: use every k-th grid point in the solve.
    robust_loss / robust_scale: IRLS loss and its scale (px of the flow grid).
    linear_velocity_prior / angular_velocity_prior: standard deviations (m/s, rad/s) of a
        zero-mean Gaussian prior on the camera's velocity in the solve (0 = no prior): the fit
        becomes the MAP estimate, which keeps poorly observed components (translation from a
        noisy depth map) near zero instead of trading them against rotation.
    ambiguity_threshold: |margin| below which a direction is ambiguous.
    covariance_scale: variance factor on the least-squares covariance (model error is larger than
        the fit's residual suggests).
    min_angular_stddev / min_linear_stddev: floors of the reported standard deviations (rad/s, m/s), added in
        quadrature, so covariances are never zero. 0.005 against 0.02, error over reported stddev RMS per axis
        (run_pipeline on the development split, 12 x 20 frames; the estimates themselves do not change):
        fused with the network's depth w 0.76 / 0.89 / 0.61 and v 0.87 / 0.84 / 0.95 against 0.71 / 0.85 /
        0.51 and 0.87 / 0.83 / 0.88; with the rendered depth as the measured depth w 0.68 / 0.73 / 0.61 and
        v 0.71 / 0.63 / 0.79 against 0.37 / 0.38 / 0.33 and 0.52 / 0.47 / 0.62 (0.02 outweighed the fit's own
        w stddev); the recorded bags (fused, both depths) 0.02-1.28 against 0.01-0.50, none overconfident;
        the blur estimator, overconfident with either, w 6.9 / 11.5 / 20.0 against 6.4 / 9.7 / 13.1.
    readout_time: rolling shutter (s): row r's exposure starts readout_time * r / height after row 0's;
        estimates are stamped at the middle row's mid-exposure. 0: global shutter.
    """

    estimator: str = "fused"
    exposure_time: float = 0.01
    exposure_stamp: str = "start"
    disambiguation: str = "three_frame"
    max_frame_gap: float = 0.5
    border_crop: float = 0.05
    sample_stride: int = 1
    robust_loss: str = "cauchy"
    robust_scale: float = 1.0
    linear_velocity_prior: float = 0.3
    angular_velocity_prior: float = 1.5
    ambiguity_threshold: float = 0.02
    covariance_scale: float = 400.0
    min_angular_stddev: float = 0.005
    min_linear_stddev: float = 0.005
    readout_time: float = 0.0

    def validate(self) -> None:
        """Raise ValueError naming the bad setting and its allowed range."""
        checks = [
            (math.isfinite(self.exposure_time) and 0 < self.exposure_time <= 1.0, "exposure_time must be in (0, 1] s"),
            (self.estimator in ESTIMATORS, f"estimator must be one of {ESTIMATORS}"),
            (self.exposure_stamp in EXPOSURE_STAMPS, f"exposure_stamp must be one of {EXPOSURE_STAMPS}"),
            (self.disambiguation in DISAMBIGUATION_MODES, f"disambiguation must be one of {DISAMBIGUATION_MODES}"),
            (self.max_frame_gap > 0, "max_frame_gap must be > 0 s"),
            (0 <= self.border_crop < 0.5, "border_crop must be in [0, 0.5)"),
            (isinstance(self.sample_stride, int) and 1 <= self.sample_stride <= 64, "sample_stride must be 1..64"),
            (self.robust_loss in ROBUST_LOSSES, f"robust_loss must be one of {ROBUST_LOSSES}"),
            (self.robust_scale > 0, "robust_scale must be > 0 px"),
            (self.linear_velocity_prior >= 0, "linear_velocity_prior must be >= 0 m/s (0 = no prior)"),
            (self.angular_velocity_prior >= 0, "angular_velocity_prior must be >= 0 rad/s (0 = no prior)"),
            (0 <= self.ambiguity_threshold < 1, "ambiguity_threshold must be in [0, 1)"),
            (self.covariance_scale > 0, "covariance_scale must be > 0"),
            (self.min_angular_stddev > 0 and self.min_linear_stddev > 0, "minimum standard deviations must be > 0"),
            (
                math.isfinite(self.readout_time) and 0 <= self.readout_time < 1.0,
                "readout_time must be in [0, 1) s (0 = global shutter)",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"{message} (config: {self})")

    @property
    def prior_stddev(self) -> np.ndarray | None:
        """The solver's prior: (6,) standard deviations of the motion over one exposure (m, rad), or None.

        Divided by sqrt(covariance_scale): the solver weighs the prior against the fit's own noise
        estimate, and covariance_scale says the flow's real error variance is that many times larger,
        so the data deserve that much less weight against the prior.
        """
        if not (self.linear_velocity_prior or self.angular_velocity_prior):
            return None
        sd = [self.linear_velocity_prior or math.inf] * 3 + [self.angular_velocity_prior or math.inf] * 3
        stddev: np.ndarray = np.array(sd) * (self.exposure_time / math.sqrt(self.covariance_scale))
        return stddev

    @property
    def stamp_to_middle(self) -> float:
        """Offset (s) from an image stamp to the middle of its exposure (of its middle row, rolling shutter).

        The stamp marks the first row's exposure; a rolling shutter exposes the middle row readout_time / 2 later.
        """
        offset = {"start": 0.5, "middle": 0.0, "end": -0.5}[self.exposure_stamp] * self.exposure_time
        return offset + 0.5 * self.readout_time

    @property
    def fused(self) -> FusedConfig:
        """The fused solve's settings: the velocity priors as they are (the solve weighs real noise)."""
        return FusedConfig(linear_prior=self.linear_velocity_prior, angular_prior=self.angular_velocity_prior)


class FlowDepthModel(Protocol):
    """What the pipeline needs of a network (ModelRunner, or a test's oracle)."""

    metadata: ModelMetadata

    def run(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class FrameMotion:
    """Network result for one frame and, once solved, its blur fit; its sign is still arbitrary.

    flow (2,h,w) px of the output grid and depth (h,w) m on it (measured depth where the frame has one),
    network_depth (h,w) m the network's own; grid_intrinsics: the output grid's. fit and check_flow come from
    :meth:`VisualImu.blur_fit`: at once for the ``blur`` estimator, only when they fall back to the blur for
    ``fused`` and ``frames``.
    """

    exposure_time: float  # s, the tau the fit is divided by
    inference_s: float
    flow: np.ndarray
    depth: np.ndarray
    network_depth: np.ndarray
    grid_intrinsics: Intrinsics
    fit: MotionFit | None = None
    check_flow: np.ndarray | None = None  # (2,h,w) flow of the fit at the check resolution (px there)
    solve_s: float = 0.0  # s spent in the blur solve (0 while it has not run)


@dataclass
class Frame:
    """One received image, prepared for the network and the direction check."""

    index: int
    stamp: float  # s, the image's header stamp
    mid_stamp: float  # s, middle of the exposure
    shape: tuple[int, int]  # original (height, width)
    tensor: np.ndarray  # (1,3,H,W) network input
    intrinsics: Intrinsics  # at network input resolution
    check_gray: np.ndarray  # (h,w) float32 gray copy for the direction check
    track_gray: np.ndarray  # (H,W) uint8 gray copy at network input resolution, for the registration
    depth: np.ndarray | None = None  # (H,W) measured depth at network input resolution (m, NaN = none)
    motion: FrameMotion | None = None
    # estimate the frame from its registrations though the network did not run on it (InferenceWorker sets it on
    # the frames its drop policy skips, while the pushing keeps up): MODE_NOT_INFERRED
    estimate_without_network: bool = False
    registration: Registration | None = None  # from the previous frame of the stream into this one (on demand)
    readout_time: float = 0.0  # s, rolling-shutter readout of the raw image (0: global shutter)
    row_offsets: np.ndarray | None = None  # (H,) s, mid-exposure of each network-input row minus mid_stamp


@dataclass(frozen=True)
class Estimate:
    """A resolved velocity estimate of the camera, optical frame (REP 103), SI units."""

    stamp: float  # s, middle of the exposure
    image_stamp: float  # s, the image's header stamp
    frame_index: int
    angular_velocity: np.ndarray  # (3,) rad/s
    linear_velocity: np.ndarray  # (3,) m/s
    covariance: np.ndarray  # (6,6) ROS order: linear x y z, angular x y z; (m/s)^2, (rad/s)^2
    direction: DirectionCheck
    residual_rms: float  # px: the blur fit's residual (output grid), or the tracks' sigma (input; fused, frames)
    inference_s: float
    solve_s: float
    mode: str = MODE_BLUR  # what it was solved from (MODES)

    @property
    def ambiguous(self) -> bool:
        return self.direction.ambiguous


@dataclass
class PipelineStats:
    """Counters the node reports in its diagnostics."""

    frames_in: int = 0
    estimates_out: int = 0
    frames_without_motion: int = 0
    ambiguous: int = 0
    resets: int = 0
    rejected: int = 0
    last_reset_reason: str = ""
    modes: dict[str, int] = field(default_factory=lambda: dict.fromkeys(MODES, 0))
    registration_failures: int = 0  # registrations with too few tracks (or a solve they could not support)
    last_registration_failure: str = ""
    dense_registrations: int = 0  # registrations that held on the dense flow's samples (too few corners tracked)
    disagreeing_tracks: int = 0  # fused / frames estimates whose tracks disagreed (FusedConfig.suspect_track_sigma)
    registration_seconds: float = 0.0  # s spent registering frames to each other (the stage-cost benchmark's share)


@dataclass(frozen=True)
class _TwoSidedSolve:
    """What a solve over both neighbours of frame ``frame_index`` measured for its one-neighbour neighbours: the
    twist's rate (6,) [a (m/s^2), alpha (rad/s^2)] and whether it observed translation."""

    frame_index: int
    rate: np.ndarray
    translation: bool


@dataclass(frozen=True)
class _BorrowedDepth:
    """The depth of a frame the network did not run on, from the neighbours it ran on: a neighbour's network
    depth where it sees the frame's points, one frame interval away (at 120 Hz and 1 m/s along the optical
    axis, 8 mm of a depth the network errs on by tens of per cent). The points tracked into a neighbour without
    it take ``source``'s, mapped by ``homography`` (3,3) from the frame's pixels to the source's (network input
    px), fitted to their correspondences (RANSAC, inliers within _HOMOGRAPHY_INLIER_PX); the network's depth is
    smooth, so the parallax it leaves out moves the samples little."""

    source: Frame
    homography: np.ndarray

    @staticmethod
    def of(sides: list[tuple[Registration, Frame]]) -> _BorrowedDepth | None:
        """From the first of the registered neighbours [(registration from the frame's pixels, neighbour)] that
        has the network's output; None without one."""
        for reg, other in sides:
            if other.motion is not None:
                # RANSAC: a few wrong tracks moved a least-squares fit by px (0.3 ms for 180 tracks, either way)
                homography, _ = cv2.findHomography(reg.points_a, reg.points_b, cv2.RANSAC, _HOMOGRAPHY_INLIER_PX)
                if homography is not None:
                    return _BorrowedDepth(other, homography)
        return None

    def seen(self, points: np.ndarray, targets: np.ndarray, other: Frame) -> tuple[FrameMotion, np.ndarray]:
        """The network output that gives the depth of the frame's points (N,2) px which ``other`` sees at targets
        (N,2) px, and where (N,2) px: other's at targets, or the source's where the homography maps them."""
        if other.motion is not None:
            return other.motion, targets
        assert self.source.motion is not None  # of() picks a source with it
        mapped = cv2.perspectiveTransform(points.reshape(-1, 1, 2), self.homography).reshape(-1, 2)
        return self.source.motion, mapped


@dataclass
class _Resolver:
    """Sign history across a stream: the last estimate's velocity (6,) [v (m/s), w (rad/s)], optical frame, with
    its frame's index and mid-exposure stamp (s), the last estimate the registrations measured (its velocity and
    (6,6) covariance), and the last solve with both neighbours."""

    last_velocity: np.ndarray | None = None
    last_frame: tuple[int, float] | None = None
    last_registered: tuple[np.ndarray, np.ndarray] | None = None
    last_two_sided: _TwoSidedSolve | None = None


def _row_offset(frame: Frame, rows: np.ndarray) -> np.ndarray:
    """Mid-exposure time (s) of network-input rows (px, fractional) minus the frame's mid_stamp (rolling shutter)."""
    if frame.row_offsets is None or frame.readout_time == 0:
        return np.zeros(len(rows))  # an array also for a global shutter: Correspondences.dt is indexed per point
    offsets: np.ndarray = np.interp(rows, np.arange(len(frame.row_offsets)), frame.row_offsets)
    return offsets


class VisualImu:
    """Camera-as-IMU estimator over a stream of frames (three-frame ring buffer)."""

    def __init__(
        self,
        exposure_time: float | None = None,
        *,
        config: PipelineConfig | None = None,
        model_path: str | Path | None = None,
        providers: tuple[str, ...] = ("CPUExecutionProvider",),
        num_threads: int = 2,
        model: FlowDepthModel | None = None,
    ) -> None:
        config = replace(config or PipelineConfig())
        if exposure_time is not None:
            config.exposure_time = float(exposure_time)
        config.validate()
        self.config = config
        self.model = model or ModelRunner(model_path or default_model_path(), providers, num_threads)
        meta = self.model.metadata
        self.input_shape = (meta.input_height, meta.input_width)
        self.check_shape = (meta.input_height // 2, meta.input_width // 2)
        self.check_config(config)
        self.stats = PipelineStats()
        self._buffer: deque[Frame] = deque(maxlen=4)  # a frame, its neighbours and the one before (_earlier_side)
        self._resolver = _Resolver()
        self._held: Estimate | None = None  # a stream's first estimate, until its next frame's rate is measured
        self._next_index = 0
        self._undistort = Undistorter()

    def check_config(self, config: PipelineConfig) -> None:
        """ValueError when ``config`` cannot work with this model: border_crop and sample_stride must leave
        the solve enough points of the model's flow grid."""
        meta = self.model.metadata
        check_sampling(meta.output_height, meta.output_width, config.border_crop, config.sample_stride)

    # ------------------------------------------------------------------ stages
    def prepare(
        self,
        rgb: np.ndarray,
        stamp: float,
        intrinsics: Intrinsics,
        distortion: Distortion | None = None,
        depth: np.ndarray | None = None,
    ) -> Frame:
        """Validate and preprocess one image (cheap; every frame). Raises ValueError on bad input.

        intrinsics and distortion are the raw image's (camera_info K and D); a distorted image is first
        remapped to its pinhole image (cached map), whose intrinsics the frame carries.
        depth: optional measured depth (H,W) in metres registered to the image (0 or NaN: no measurement);
        it replaces the network's depth in every solve. With a lens distortion, give depth registered to
        the rectified image and rectified colour (input_rectified).
        """
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or rgb.shape[0] < 8 or rgb.shape[1] < 8:
            raise ValueError(f"expected an HxWx3 uint8 RGB image of at least 8x8, got {rgb.dtype} {rgb.shape}")
        if not math.isfinite(stamp):
            raise ValueError(f"image stamp {stamp} is not finite")
        if depth is not None and (depth.ndim != 2 or depth.shape != rgb.shape[:2]):
            raise ValueError(
                f"depth image {depth.shape} does not match the colour image {rgb.shape[:2]}: give depth registered "
                "to the colour camera (an RGB-D camera's aligned depth topic)"
            )
        intrinsics.validate()
        meta = self.model.metadata
        scale = output_scale(rgb.shape[:2], self.input_shape)
        pinhole, pinhole_intr, lens = self._undistort(rgb, intrinsics, distortion, scale)
        small, model_intr = crop_resize(pinhole, pinhole_intr, *self.input_shape)
        frame = Frame(
            index=self._next_index,
            stamp=float(stamp),
            mid_stamp=float(stamp) + self.config.stamp_to_middle,
            shape=(rgb.shape[0], rgb.shape[1]),
            tensor=normalize(small, meta.mean, meta.std),
            intrinsics=model_intr,
            check_gray=gray_small(small, self.check_shape),
            track_gray=cv2.cvtColor(small, cv2.COLOR_RGB2GRAY),
            depth=None if depth is None else self._input_depth(depth),
            readout_time=self.config.readout_time,
            row_offsets=network_row_offsets(
                self.config.readout_time, rgb.shape[0], pinhole.shape[:2], self.input_shape, lens
            ),
        )
        self._next_index += 1
        return frame

    def _input_depth(self, depth: np.ndarray) -> np.ndarray:
        """Measured depth (m) cropped and resized to the network input; 0, negative and NaN become NaN."""
        d = np.asarray(depth, dtype=np.float32)
        with np.errstate(invalid="ignore"):
            d = np.where(np.isfinite(d) & (d > 0), d, np.nan).astype(np.float32)
        y0, x0, h, w = crop_to_aspect(d.shape[0], d.shape[1], *self.input_shape)
        # nearest neighbour: no depth is invented across a depth edge or a hole
        return cv2.resize(d[y0 : y0 + h, x0 : x0 + w], self.input_shape[::-1], interpolation=cv2.INTER_NEAREST)

    def estimate_motion(self, frame: Frame) -> FrameMotion:
        """Run the network on a prepared frame (sets frame.motion) and, for the ``blur`` estimator, its blur
        solve (the others solve the blur only when they fall back to it)."""
        t0 = time.perf_counter()
        flow, depth = self.model.run(frame.tensor)
        t1 = time.perf_counter()
        if not (np.isfinite(flow).any() and np.isfinite(depth).any()):
            raise ValueError("the model returned no finite flow/depth (NaN or Inf): check the model file")
        stride = self.model.metadata.output_stride
        grid_intr = frame.intrinsics.scale(1.0 / stride, 1.0 / stride)
        used_depth = depth if frame.depth is None else self._grid_depth(frame.depth, depth.shape, stride)
        frame.motion = motion = FrameMotion(self.config.exposure_time, t1 - t0, flow / stride, used_depth, depth,
                                            grid_intr)  # fmt: skip
        try:
            if self.config.estimator == "blur":
                self.blur_fit(frame)
            else:  # the blur it may fall back to must be solvable: the same rejection as for the blur estimator
                check_usable(motion.flow, motion.depth, self.config.border_crop, self.config.sample_stride)
        except ValueError:
            frame.motion = None  # a frame without motion: kept as a neighbour, never resolved
            raise
        return motion

    def blur_fit(self, frame: Frame) -> MotionFit:
        """The least-squares solve of the frame's blur flow (computed once, kept on frame.motion) and the
        fit's flow at the direction check's resolution."""
        motion = frame.motion
        if motion is None:
            raise ValueError("blur_fit needs the frame's network output: call estimate_motion first")
        if motion.fit is not None:
            return motion.fit
        cfg = self.config
        t0 = time.perf_counter()
        fit = solve_motion_field(
            motion.flow,
            motion.depth,
            motion.grid_intrinsics,
            border_crop=cfg.border_crop,
            sample_stride=cfg.sample_stride,
            robust_loss=cfg.robust_loss,
            robust_scale=cfg.robust_scale,
            flow_sign=self.model.metadata.flow_sign,
            prior_stddev=cfg.prior_stddev,
        )
        h, w = self.check_shape
        # the check's flow field needs every pixel: the network's depth fills holes of a measured one
        dense = motion.depth if frame.depth is None else np.where(np.isfinite(motion.depth), motion.depth,
                                                                    motion.network_depth)  # fmt: skip
        check_depth = cv2.resize(dense, (w, h), interpolation=cv2.INTER_LINEAR)
        check_intr = frame.intrinsics.scale(w / self.input_shape[1], h / self.input_shape[0])
        motion.check_flow = flow_from_motion(check_depth, check_intr, fit.translation, fit.rotation).astype(np.float32)
        motion.fit = fit
        motion.solve_s = time.perf_counter() - t0
        return fit

    @staticmethod
    def _grid_depth(depth: np.ndarray, shape: tuple[int, ...], stride: int) -> np.ndarray:
        """Measured depth (network input resolution, NaN = none) at the output grid's pixel centres."""
        h, w = shape[-2:]
        v, u = np.mgrid[0:h, 0:w]
        return bilinear(depth, (u.ravel() + 0.5) * stride - 0.5, (v.ravel() + 0.5) * stride - 0.5).reshape(h, w)

    # ------------------------------------------------------------- ring buffer
    def push(
        self,
        rgb: np.ndarray,
        stamp: float,
        intrinsics: Intrinsics,
        depth: np.ndarray | None = None,
        distortion: Distortion | None = None,
    ) -> list[Estimate]:
        """Offline use: prepare, estimate and buffer one frame (depth: optional measured depth (H,W) m
        registered to it; distortion: the raw image's lens, as prepare takes it); returns the estimates now
        resolved."""
        frame = self.prepare(rgb, stamp, intrinsics, distortion, depth)
        self.estimate_motion(frame)
        return self.push_frame(frame)

    def push_frame(self, frame: Frame) -> list[Estimate]:
        """Add a prepared frame (with or without motion) to the ring buffer.

        Returns the estimates that became resolvable: in ``three_frame`` mode the previous
        frame's, otherwise this frame's. A gap over ``max_frame_gap``, a stamp that does not
        increase or an image size change flush the buffer (the pending frame is resolved
        against its previous neighbour alone) and start a new stream with this frame.

        A stream's first frame, registered to its next frame only, comes out with the second frame's
        estimate (one frame later): it is solved again with the twist's rate that the second frame's solve
        over both of its neighbours measured, which one interval cannot tell from the velocity.
        """
        self.stats.frames_in += 1
        out: list[Estimate] = []
        if self._buffer:
            reason = self._reset_reason(self._buffer[-1], frame)
            if reason:
                LOG.warning("blur_imu_ros: %s; starting a new stream", reason)
                self.stats.resets += 1
                self.stats.last_reset_reason = reason
                out += self.finish()
        self._buffer.append(frame)
        if self.config.disambiguation == "three_frame":
            if len(self._buffer) >= 2:
                previous = self._buffer[-3] if len(self._buffer) >= 3 else None
                resolved = self._resolve(self._buffer[-2], previous, frame)
                if previous is None and resolved and resolved[0].mode != MODE_BLUR:  # one registration
                    self._held = resolved[0]  # solved now: the next registration's prediction starts from it
                    resolved = []
                elif self._held is not None and previous is not None:
                    resolved = self._release_held(previous) + resolved
                out += resolved
        else:
            previous = self._buffer[-2] if len(self._buffer) >= 2 else None
            out += self._resolve(frame, previous, None)
        return out

    def _predicted_homography(self, before: Frame, after: Frame) -> np.ndarray | None:
        """Where ``after`` should see ``before``'s pixels if the camera kept turning as last estimated:
        K R^T K^-1 with R = exp(w dt) (pixels of the network input), or None without an estimate yet.

        w is the last estimate's angular velocity, carried to the middle of the interval [before, after] with the
        angular acceleration that the same frame's solve measured (with both neighbours; otherwise w as it
        is): the interval starts one frame interval after that frame, and a camera shaken at 1-2 Hz changes its
        rate by several rad/s in that time. On twelve violent development sequences (30 ms at 30 Hz) the
        prediction's median error over the registrations went from 14.4 to 3.8 px (docs/node.md).
        """
        resolver = self._resolver
        if resolver.last_velocity is None:
            return None
        angular = resolver.last_velocity[3:]
        two_sided, last = resolver.last_two_sided, resolver.last_frame
        if two_sided is not None and last is not None and two_sided.frame_index == last[0]:
            angular = angular + two_sided.rate[3:] * (0.5 * (before.mid_stamp + after.mid_stamp) - last[1])
        kmat = before.intrinsics.matrix()
        rot = cv2.Rodrigues(angular * (after.mid_stamp - before.mid_stamp))[0]
        homography: np.ndarray = kmat @ rot.T @ np.linalg.inv(kmat)
        return homography

    def _release_held(self, first: Frame) -> list[Estimate]:
        """The held first estimate of the stream, solved again with its next frame's rate where that was
        measured (counted once, in the statistics of its first solve)."""
        held, self._held = self._held, None
        assert held is not None and first.index == held.frame_index
        following = self._buffer[-2]
        two_sided = self._resolver.last_two_sided
        if two_sided is not None and two_sided.frame_index == following.index:
            again = self._registered_estimate(first, first.motion, None, following, counted=False)
            held = again if again is not None else held
        return [held]

    def finish(self) -> list[Estimate]:
        """End of a stream: resolve the last frame against its previous one; clear the buffer."""
        out: list[Estimate] = []
        if self._held is not None:
            out, self._held = [self._held], None
        if self.config.disambiguation == "three_frame" and self._buffer:
            previous = self._buffer[-2] if len(self._buffer) >= 2 else None
            out += self._resolve(self._buffer[-1], previous, None)
        self.reset()
        return out

    def reset(self) -> None:
        """Forget the buffered frames, a held estimate and the sign history."""
        self._buffer.clear()
        self._held = None
        self._resolver = _Resolver()

    def _reset_reason(self, last: Frame, frame: Frame) -> str:
        dt = frame.stamp - last.stamp
        if dt <= 0:
            return f"image stamp {frame.stamp:.6f} s does not increase (previous {last.stamp:.6f} s)"
        if dt > self.config.max_frame_gap:
            return f"gap of {dt:.3f} s between frames exceeds max_frame_gap {self.config.max_frame_gap} s"
        if frame.shape != last.shape:
            return f"image size changed from {last.shape} to {frame.shape}"
        return ""

    def _resolve(self, frame: Frame, previous: Frame | None, following: Frame | None) -> list[Estimate]:
        motion = frame.motion
        registered = self.config.estimator != "blur"
        if motion is None and not (registered and frame.estimate_without_network):
            self.stats.frames_without_motion += 1
            return []
        if self.config.disambiguation == "none":
            previous = following = None
        estimate = None
        if registered:
            estimate = self._registered_estimate(frame, motion, previous, following)
        if estimate is None and motion is not None and self.config.estimator != "frames":
            try:
                estimate = self._blur_estimate(frame, motion, previous, following)
            except ValueError as err:  # the fallback's blur solve, run only now (estimate_motion checked its input)
                LOG.warning("blur_imu_ros: frame %d: the blur solve failed: %s", frame.index, err)
            if estimate is not None and self.config.estimator == "fused":  # a fallback: the tracks failed
                estimate = self._spanning_the_tracks(estimate)
        if estimate is None:
            self.stats.frames_without_motion += 1
            return []
        velocity = np.concatenate([estimate.linear_velocity, estimate.angular_velocity])
        self._resolver.last_velocity = velocity
        self._resolver.last_frame = (estimate.frame_index, estimate.stamp)
        if estimate.mode != MODE_BLUR:
            self._resolver.last_registered = (velocity, estimate.covariance)
        self.stats.estimates_out += 1
        self.stats.modes[estimate.mode] += 1
        return [estimate]

    def _spanning_the_tracks(self, estimate: Estimate) -> Estimate:
        """A blur fallback's covariance widened to span its disagreement d with the last velocity the
        registrations measured in this stream, and that measurement's own covariance P: + d d^T + P; before
        any registration held, by the velocity priors' variances (what is known of the motion without tracks).

        The fallback runs where tracking fails, which is where blur is longest, and the network reads long
        blur short (models/MODEL_CARD.md): on violent development sequences (20-45 ms, 36 px median blur) its
        estimates there were 38-112 of their reported standard deviations off (RMS per axis), an EKF's worst
        input; with the widening 0.9-1.7. Where blur and tracks agree (slow motion over a flat wall) the
        covariance grows by P alone.
        """
        cfg = self.config
        if self._resolver.last_registered is None:
            prior = [cfg.linear_velocity_prior] * 3 + [cfg.angular_velocity_prior] * 3
            return replace(estimate, covariance=estimate.covariance + np.diag(np.square(prior)))
        velocity, covariance = self._resolver.last_registered
        d = np.concatenate([estimate.linear_velocity, estimate.angular_velocity]) - velocity
        return replace(estimate, covariance=estimate.covariance + np.outer(d, d) + covariance)

    def _floored(self, covariance: np.ndarray) -> np.ndarray:
        cfg = self.config
        floor = np.array([cfg.min_linear_stddev] * 3 + [cfg.min_angular_stddev] * 3) ** 2
        covariance = covariance + np.diag(floor)
        symmetric: np.ndarray = 0.5 * (covariance + covariance.T)
        return symmetric

    def _blur_estimate(
        self, frame: Frame, motion: FrameMotion, previous: Frame | None, following: Frame | None
    ) -> Estimate:
        """The frame's blur alone, its direction of time from the photometric check against the neighbours."""
        cfg = self.config
        tau = motion.exposure_time
        fit = self.blur_fit(frame)
        check_flow = motion.check_flow
        assert check_flow is not None  # blur_fit sets it with the fit
        velocity = fit.vector / tau
        prior = None
        if self._resolver.last_velocity is not None:
            prior = 1 if float(velocity @ self._resolver.last_velocity) >= 0 else -1
        check = resolve_direction(
            frame.check_gray,
            check_flow,
            tau,
            previous=None if previous is None else previous.check_gray,
            dt_previous=None if previous is None else frame.stamp - previous.stamp,
            following=None if following is None else following.check_gray,
            dt_following=None if following is None else following.stamp - frame.stamp,
            threshold=cfg.ambiguity_threshold,
            prior_sign=prior,
        )
        velocity = check.sign * velocity
        covariance = fit.covariance * (cfg.covariance_scale / tau**2)
        if check.ambiguous:
            # With the sign unknown the estimate is +-v: its spread about the reported v is v v^T.
            covariance = covariance + np.outer(velocity, velocity)
            self.stats.ambiguous += 1
        return Estimate(
            stamp=frame.mid_stamp,
            image_stamp=frame.stamp,
            frame_index=frame.index,
            angular_velocity=velocity[3:].copy(),
            linear_velocity=velocity[:3].copy(),
            covariance=self._floored(covariance),
            direction=check,
            residual_rms=fit.residual_rms,
            inference_s=motion.inference_s,
            solve_s=motion.solve_s,
        )

    def _registered_estimate(
        self,
        frame: Frame,
        motion: FrameMotion | None,
        previous: Frame | None,
        following: Frame | None,
        counted: bool = True,
    ) -> Estimate | None:
        """The solve over the registrations to the neighbours (and the blur for ``fused``); None without any. With a
        measured depth the frame before the previous one joins them (_earlier_side).

        motion None: a frame the network did not run on, solved without a blur term, the depth of its points from
        a neighbour's network depth (_BorrowedDepth) unless it has a measured one; None where neither neighbour
        has one. counted: whether a solve that fails counts as a registration failure (False where the frame's
        estimate is solved again and its first solve was counted)."""
        sides: list[tuple[Registration, Frame]] = []
        if previous is not None and (into_frame := self._registration(previous, frame)).ok:
            sides.append((into_frame.reversed(), previous))
        if following is not None and (into_following := self._registration(frame, following)).ok:
            sides.append((into_following, following))
        if not sides:
            return None
        borrowed = None
        if motion is None and frame.depth is None and (borrowed := _BorrowedDepth.of(sides)) is None:
            return None
        neighbours = len(sides)
        if previous is not None and sides[0][1] is previous and (earlier := self._earlier_side(frame, previous)):
            sides.append(earlier)
        terms = [self._correspondences(frame, motion, reg, other, borrowed) for reg, other in sides]
        blur = self._blur_samples(frame, motion) if self.config.estimator == "fused" and motion is not None else None
        # one neighbour cannot tell the velocity at the frame from its interval's average: an adjacent frame's
        # rate, where both of that frame's neighbours measured it, carries the average to the frame (and that
        # frame's translation, where it saw one, is solved for without the test)
        two_sided = self._resolver.last_two_sided
        adjacent = [other.index for other in (previous, following) if other is not None]
        if two_sided is not None and two_sided.frame_index not in adjacent:
            two_sided = None
        try:
            fit = solve_fused(terms, frame.intrinsics, blur, self.config.fused.for_depth(frame.depth is not None),
                              None if two_sided is None else two_sided.rate,
                              two_sided is not None and two_sided.translation)  # fmt: skip
        except ValueError as err:
            if counted:
                self.stats.registration_failures += 1
                self.stats.last_registration_failure = str(err)
            return None
        if fit.rate_measured:
            self._resolver.last_two_sided = _TwoSidedSolve(frame.index, fit.rate, fit.translation_observed)
        if fit.disagreeing and counted:
            self.stats.disagreeing_tracks += 1
        return self._fused_estimate(frame, motion, fit, neighbours)

    def _earlier_side(self, frame: Frame, previous: Frame) -> tuple[Registration, Frame] | None:
        """With a measured depth, the frame before ``previous`` in the stream registered into ``frame`` (reversed:
        from frame's pixels) and that frame; None without a measured depth, without such a frame, or where the
        registration fails.

        Twice the baseline of one interval for the translation, whose parallax against the tracks' noise is what
        limits v once the depth is exact (docs/node.md, "Measured depth"). With the network's depth, which
        limits v there, the same term made the development split worse (w 0.101 / 0.084 / 0.040 of zero
        velocity against 0.089 / 0.078 / 0.038), so it is not used.
        """
        if frame.depth is None:
            return None
        buffered = list(self._buffer)
        at = next((k for k, f in enumerate(buffered) if f is previous), 0)
        if at == 0:
            return None
        earlier = buffered[at - 1]
        reg = self._timed_register(earlier, frame, EARLIER_FRAME_TRACKER)
        return (reg.reversed(), earlier) if reg.ok else None

    def _timed_register(self, before: Frame, after: Frame, tracker: TrackerConfig | None) -> Registration:
        """register() of ``before`` into ``after``, LK started from the predicted rotation over their interval;
        its time counted in stats.registration_seconds."""
        t0 = time.perf_counter()
        reg = register(before.track_gray, after.track_gray, tracker, self._predicted_homography(before, after),
                       after.mid_stamp - before.mid_stamp)  # fmt: skip
        self.stats.registration_seconds += time.perf_counter() - t0
        return reg

    def _registration(self, before: Frame, after: Frame) -> Registration:
        """The registration of ``before`` into ``after`` (its next frame), computed once when a frame next to it
        is resolved (frames the drop policy skipped cost nothing until then) and kept on ``after``."""
        if after.registration is None:
            tracker = MEASURED_DEPTH_TRACKER if before.depth is not None else None  # TrackerConfig.coverage_grid
            after.registration = self._timed_register(before, after, tracker)
            if after.registration.ok and after.registration.dense:
                self.stats.dense_registrations += 1
            if not after.registration.ok:
                self.stats.registration_failures += 1
                self.stats.last_registration_failure = after.registration.reason
        return after.registration

    def _correspondences(
        self,
        frame: Frame,
        motion: FrameMotion | None,
        reg: Registration,
        other: Frame,
        borrowed: _BorrowedDepth | None = None,
    ) -> Correspondences:
        """Frame's tracked pixels (network input px), their depth (the network's with its log-depth sigma, or
        the measured, held exact) and the time to the other frame's view of them; borrowed: where the depth of
        a frame without motion comes from."""
        points, targets = reg.points_a, reg.points_b
        if frame.depth is not None:  # measured: held exact
            depth, depth_sigma = bilinear(frame.depth, points[:, 0], points[:, 1]), 0.0
        else:
            if motion is not None:
                seen, at = motion, points
            else:
                assert borrowed is not None  # _registered_estimate returns None without it
                seen, at = borrowed.seen(points, targets, other)
            stride = self.model.metadata.output_stride
            depth = bilinear(seen.depth, (at[:, 0] + 0.5) / stride - 0.5, (at[:, 1] + 0.5) / stride - 0.5)
            depth_sigma = self.config.fused.network_depth_sigma
        seen_at = _row_offset(frame, points[:, 1])
        dt = (other.mid_stamp - frame.mid_stamp) + _row_offset(other, targets[:, 1]) - seen_at
        return Correspondences(points, targets, depth, np.broadcast_to(dt, depth.shape).astype(np.float64), depth_sigma,
                               seen_at)  # fmt: skip

    def _blur_samples(self, frame: Frame, motion: FrameMotion) -> BlurSamples:
        """The blur flow's grid pixels for the fused solve: border crop as for the blur solve, every fourth pixel
        of its stride in each direction (the blur family weighs little against the tracks; its weights are per
        pixel at this density: a sixteenth of the pixels cost 0.35 ms less per frame than a quarter, with the
        same estimates on the demo, test and violent recordings), with the time of each pixel's row."""
        cfg = self.config
        h, w = motion.depth.shape
        r0, c0 = round(cfg.border_crop * h), round(cfg.border_crop * w)
        stride = 4 * cfg.sample_stride
        v, u = np.mgrid[r0 : h - r0 : stride, c0 : w - c0 : stride]
        flow = motion.flow[:, v, u].reshape(2, -1).astype(np.float64)
        depth = motion.depth[v, u].ravel().astype(np.float64)
        with np.errstate(invalid="ignore"):
            keep = np.isfinite(flow).all(axis=0) & np.isfinite(depth) & (depth > 0)
        per_pixel = self.model.metadata.flow_sign == "per_pixel"
        rows = v.ravel()[keep].astype(np.float64)
        grid_stride = self.model.metadata.output_stride
        seen_at = _row_offset(frame, (rows + 0.5) * grid_stride - 0.5)  # the grid row's centre in input rows
        return BlurSamples(u.ravel()[keep].astype(np.float64), rows, flow[:, keep], depth[keep], motion.grid_intrinsics,
                           motion.exposure_time, per_pixel, seen_at)  # fmt: skip

    def _fused_estimate(self, frame: Frame, motion: FrameMotion | None, fit: FusedFit, neighbours: int) -> Estimate:
        mode = MODE_TWO_NEIGHBOURS if neighbours == 2 else MODE_ONE_NEIGHBOUR
        if motion is None:
            mode = MODE_NOT_INFERRED
        return Estimate(
            stamp=frame.mid_stamp,
            image_stamp=frame.stamp,
            frame_index=frame.index,
            angular_velocity=fit.angular,
            linear_velocity=fit.linear,
            covariance=self._floored(fit.covariance),
            direction=_REGISTERED,
            residual_rms=fit.track_sigma,
            inference_s=0.0 if motion is None else motion.inference_s,
            solve_s=0.0 if motion is None else motion.solve_s,
            mode=mode,
        )


__all__ = ["ESTIMATORS", "MODES", "Estimate", "Frame", "FrameMotion", "PipelineConfig", "PipelineStats", "VisualImu"]
