"""The per-frame pipeline: image -> network -> motion-field solve -> direction check.

One implementation serves the node, the replay tool, the benchmarks and the tests.
Offline users call :meth:`VisualImu.push` and :meth:`VisualImu.finish`; the real-time
node splits the work into :meth:`VisualImu.prepare` (every frame, cheap),
:meth:`VisualImu.estimate_motion` (the network and solver, on the newest frame when the
worker is free) and :meth:`VisualImu.push_frame` (the three-frame ring buffer).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from .disambiguation import DirectionCheck, gray_small, resolve_direction
from .intrinsics import Intrinsics
from .model import ModelMetadata, ModelRunner, default_model_path
from .preprocess import crop_resize, normalize
from .solver import MotionFit, check_sampling, flow_from_motion, solve_motion_field

LOG = logging.getLogger("blur_imu_ros")

EXPOSURE_STAMPS = ("start", "middle", "end")
DISAMBIGUATION_MODES = ("three_frame", "previous_only", "none")
ROBUST_LOSSES = ("none", "huber", "cauchy")


@dataclass
class PipelineConfig:
    """Settings of the estimator (the node's run-time parameters map onto these).

    exposure_time: shutter open time tau (s).
    exposure_stamp: what an image's stamp marks: shutter "start", "middle" or "end".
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
    min_angular_stddev / min_linear_stddev: floors of the reported standard deviations
        (rad/s, m/s), so covariances are never zero.
    """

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
    min_angular_stddev: float = 0.02
    min_linear_stddev: float = 0.02

    def validate(self) -> None:
        """Raise ValueError naming the bad setting and its allowed range."""
        checks = [
            (math.isfinite(self.exposure_time) and 0 < self.exposure_time <= 1.0, "exposure_time must be in (0, 1] s"),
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
        return np.array(sd) * (self.exposure_time / math.sqrt(self.covariance_scale))

    @property
    def stamp_to_middle(self) -> float:
        """Offset (s) from an image stamp to the middle of its exposure."""
        return {"start": 0.5, "middle": 0.0, "end": -0.5}[self.exposure_stamp] * self.exposure_time


class FlowDepthModel(Protocol):
    """What the pipeline needs of a network (ModelRunner, or a test's oracle)."""

    metadata: ModelMetadata

    def run(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class FrameMotion:
    """Network + solver result for one frame; its sign is still arbitrary."""

    fit: MotionFit
    check_flow: np.ndarray  # (2,h,w) flow of the fit at the check resolution (px there)
    exposure_time: float  # s, the tau the fit was divided by
    inference_s: float
    solve_s: float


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
    motion: FrameMotion | None = None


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
    residual_rms: float  # px of the network's output grid
    inference_s: float
    solve_s: float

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


@dataclass
class _Resolver:
    """Sign history across a stream."""

    last_velocity: np.ndarray | None = None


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
        self._buffer: deque[Frame] = deque(maxlen=3)
        self._resolver = _Resolver()
        self._next_index = 0

    def check_config(self, config: PipelineConfig) -> None:
        """ValueError when ``config`` cannot work with this model: border_crop and sample_stride must leave
        the solve enough points of the model's flow grid."""
        meta = self.model.metadata
        check_sampling(meta.output_height, meta.output_width, config.border_crop, config.sample_stride)

    # ------------------------------------------------------------------ stages
    def prepare(self, rgb: np.ndarray, stamp: float, intrinsics: Intrinsics) -> Frame:
        """Validate and preprocess one image (cheap; every frame). Raises ValueError on bad input."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or rgb.shape[0] < 8 or rgb.shape[1] < 8:
            raise ValueError(f"expected an HxWx3 uint8 RGB image of at least 8x8, got {rgb.dtype} {rgb.shape}")
        if not math.isfinite(stamp):
            raise ValueError(f"image stamp {stamp} is not finite")
        intrinsics.validate()
        meta = self.model.metadata
        small, model_intr = crop_resize(rgb, intrinsics, *self.input_shape)
        frame = Frame(
            index=self._next_index,
            stamp=float(stamp),
            mid_stamp=float(stamp) + self.config.stamp_to_middle,
            shape=(rgb.shape[0], rgb.shape[1]),
            tensor=normalize(small, meta.mean, meta.std),
            intrinsics=model_intr,
            check_gray=gray_small(small, self.check_shape),
        )
        self._next_index += 1
        return frame

    def estimate_motion(self, frame: Frame) -> FrameMotion:
        """Run the network and the least-squares solve on a prepared frame (sets frame.motion)."""
        cfg = self.config
        meta = self.model.metadata
        t0 = time.perf_counter()
        flow, depth = self.model.run(frame.tensor)
        t1 = time.perf_counter()
        if not (np.isfinite(flow).any() and np.isfinite(depth).any()):
            raise ValueError("the model returned no finite flow/depth (NaN or Inf): check the model file")
        stride = meta.output_stride
        grid_intr = frame.intrinsics.scale(1.0 / stride, 1.0 / stride)
        fit = solve_motion_field(
            flow / stride,
            depth,
            grid_intr,
            border_crop=cfg.border_crop,
            sample_stride=cfg.sample_stride,
            robust_loss=cfg.robust_loss,
            robust_scale=cfg.robust_scale,
            flow_sign=meta.flow_sign,
            prior_stddev=cfg.prior_stddev,
        )
        h, w = self.check_shape
        check_depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_LINEAR)
        check_intr = frame.intrinsics.scale(w / self.input_shape[1], h / self.input_shape[0])
        check_flow = flow_from_motion(check_depth, check_intr, fit.translation, fit.rotation)
        t2 = time.perf_counter()
        frame.motion = FrameMotion(fit, check_flow.astype(np.float32), cfg.exposure_time, t1 - t0, t2 - t1)
        return frame.motion

    # ------------------------------------------------------------- ring buffer
    def push(self, rgb: np.ndarray, stamp: float, intrinsics: Intrinsics) -> list[Estimate]:
        """Offline use: prepare, estimate and buffer one frame; returns the estimates now resolved."""
        frame = self.prepare(rgb, stamp, intrinsics)
        self.estimate_motion(frame)
        return self.push_frame(frame)

    def push_frame(self, frame: Frame) -> list[Estimate]:
        """Add a prepared frame (with or without motion) to the ring buffer.

        Returns the estimates that became resolvable: in ``three_frame`` mode the previous
        frame's, otherwise this frame's. A gap over ``max_frame_gap``, a stamp that does not
        increase or an image size change flush the buffer (the pending frame is resolved
        against its previous neighbour alone) and start a new stream with this frame.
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
                previous = self._buffer[-3] if len(self._buffer) == 3 else None
                out += self._resolve(self._buffer[-2], previous, frame)
        else:
            previous = self._buffer[-2] if len(self._buffer) >= 2 else None
            out += self._resolve(frame, previous, None)
        return out

    def finish(self) -> list[Estimate]:
        """End of a stream: resolve the last frame against its previous one; clear the buffer."""
        out: list[Estimate] = []
        if self.config.disambiguation == "three_frame" and self._buffer:
            previous = self._buffer[-2] if len(self._buffer) >= 2 else None
            out = self._resolve(self._buffer[-1], previous, None)
        self.reset()
        return out

    def reset(self) -> None:
        """Forget the buffered frames and the sign history."""
        self._buffer.clear()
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
        if motion is None:
            self.stats.frames_without_motion += 1
            return []
        cfg = self.config
        tau = motion.exposure_time
        fit = motion.fit
        velocity = fit.vector / tau
        prior = None
        if self._resolver.last_velocity is not None:
            prior = 1 if float(velocity @ self._resolver.last_velocity) >= 0 else -1
        if cfg.disambiguation == "none":
            previous = following = None
        check = resolve_direction(
            frame.check_gray,
            motion.check_flow,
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
        floor = np.array([cfg.min_linear_stddev] * 3 + [cfg.min_angular_stddev] * 3) ** 2
        covariance = covariance + np.diag(floor)
        if check.ambiguous:
            # With the sign unknown the estimate is +-v: its spread about the reported v is v v^T.
            covariance = covariance + np.outer(velocity, velocity)
            self.stats.ambiguous += 1
        self._resolver.last_velocity = velocity
        self.stats.estimates_out += 1
        return [
            Estimate(
                stamp=frame.mid_stamp,
                image_stamp=frame.stamp,
                frame_index=frame.index,
                angular_velocity=velocity[3:].copy(),
                linear_velocity=velocity[:3].copy(),
                covariance=0.5 * (covariance + covariance.T),
                direction=check,
                residual_rms=fit.residual_rms,
                inference_s=motion.inference_s,
                solve_s=motion.solve_s,
            )
        ]


__all__ = ["Estimate", "Frame", "FrameMotion", "PipelineConfig", "PipelineStats", "VisualImu"]
