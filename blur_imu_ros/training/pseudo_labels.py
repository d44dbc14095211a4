"""Blur-flow labels for a user's own recording, from the node's own registration-based estimates.

A :class:`PseudoLabeller` watches a replay (:class:`~blur_imu_ros.replay.ReplayObserver`): the ``frames``
or ``fused`` estimator solves each frame's velocity from its registrations to both neighbours, which
needs no ground truth. Where that fit is confident, the motion over the exposure (v tau, w tau) and the
network's own depth give the frame's blur flow on the network's output grid, the linearised motion
field (:func:`~blur_imu_ros.solver.flow_from_motion`): exact for the rotation, through the network's
depth for the translation. The frame's network input, that flow and the network's depth (the target
that keeps the depth from drifting) are one training sample. numpy only: no torch here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..model import ModelMetadata
from ..pipeline import MODE_TWO_NEIGHBOURS, Estimate, Frame
from ..solver import flow_from_motion


@dataclass(frozen=True)
class LabelSettings:
    """Which estimates are confident enough to label their frame: those solved from registrations to both
    neighbours (Estimate.mode two_neighbours) whose covariance is small enough.

    max_angular_stddev: largest standard deviation (rad/s) of any axis of the estimate's angular velocity,
        from its covariance. It drops the frames the estimator itself calls unknown; the fast frames, whose
        stddev is wider and whose blur teaches the most, stay. 0.5 against 0.1 (blur-imu-adapt's defaults
        otherwise, two pairs of rendered rotation recordings, docs/adaptation.md): labelled 106-118 of 120
        frames against 5-116, the other recording's w ratio to zero velocity 22 % lower on the mean of the
        twelve axes and directions against 14 %, the 20 % target met on 8 of them against 6; on a third pair,
        rendered after the choice, better on 5 of its 6.
    """

    max_angular_stddev: float = 0.5

    def validate(self) -> None:
        if not (math.isfinite(self.max_angular_stddev) and self.max_angular_stddev > 0):
            raise ValueError(f"max_angular_stddev must be > 0 rad/s, got {self.max_angular_stddev}")


@dataclass
class PseudoLabel:
    """One frame's training sample; grids are the network's output grid (stride s of the input)."""

    frame_index: int
    image: np.ndarray  # (H,W,3) uint8 RGB, the network input before normalisation
    flow: np.ndarray  # (2,h,w) float32, blur flow over the exposure in px of the network input
    depth: np.ndarray  # (h,w) float32 m, the network's depth
    motion: np.ndarray  # (6,) float32, motion over the exposure (t m, theta rad), optical frame
    intrinsics: np.ndarray  # (4,) float32 fx fy cx cy (px) at the network input


@dataclass
class PseudoLabeller:
    """ReplayObserver collecting a PseudoLabel per confident estimate (see the module docstring)."""

    metadata: ModelMetadata  # the model's: output stride, normalisation
    settings: LabelSettings = field(default_factory=LabelSettings)
    labels: list[PseudoLabel] = field(default_factory=list)
    estimates: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    _pending: dict[int, Frame] = field(default_factory=dict)

    def frame(self, frame: Frame) -> None:
        """Hold the frame until its estimate comes (the ring buffer resolves it one or two frames later)."""
        self._pending[frame.index] = frame
        for index in [i for i in self._pending if i < frame.index - 3]:
            self._pending.pop(index)

    def estimate(self, estimate: Estimate) -> None:
        """Label the estimate's frame when the estimate is confident."""
        self.estimates += 1
        frame = self._pending.pop(estimate.frame_index, None)
        reason = self._rejection(estimate, frame)
        if reason:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1
            return
        assert frame is not None and frame.motion is not None
        motion = frame.motion
        tau = motion.exposure_time
        translation, rotation = estimate.linear_velocity * tau, estimate.angular_velocity * tau
        flow = flow_from_motion(motion.depth.astype(np.float64), motion.grid_intrinsics, translation, rotation)
        if not np.isfinite(flow).all():
            self.rejected["no_depth"] = self.rejected.get("no_depth", 0) + 1
            return
        k = frame.intrinsics
        self.labels.append(
            PseudoLabel(
                frame_index=frame.index,
                image=self._rgb(frame.tensor),
                flow=(flow * self.metadata.output_stride).astype(np.float32),
                depth=motion.depth.astype(np.float32),
                motion=np.concatenate([translation, rotation]).astype(np.float32),
                intrinsics=np.array([k.fx, k.fy, k.cx, k.cy], dtype=np.float32),
            )
        )

    def _rgb(self, tensor: np.ndarray) -> np.ndarray:
        """The (H,W,3) uint8 RGB image a (1,3,H,W) network input was normalised from."""
        mean = np.asarray(self.metadata.mean, np.float32).reshape(3, 1, 1)
        std = np.asarray(self.metadata.std, np.float32).reshape(3, 1, 1)
        rgb = (tensor[0] * std + mean) * 255.0
        return np.clip(np.rint(rgb), 0, 255).astype(np.uint8).transpose(1, 2, 0)

    def _rejection(self, estimate: Estimate, frame: Frame | None) -> str:
        """Why an estimate does not label its frame ('' when it does)."""
        if frame is None or frame.motion is None:
            return "no_network_output"
        if estimate.mode != MODE_TWO_NEIGHBOURS:
            return estimate.mode
        stddev = np.sqrt(np.diag(estimate.covariance)[3:])
        if not (np.isfinite(stddev).all() and stddev.max() <= self.settings.max_angular_stddev):
            return "uncertain"
        return ""


def stack_labels(labels: list[PseudoLabel]) -> dict[str, np.ndarray]:
    """The labels as arrays with a leading sample axis (an .npz's contents)."""
    names = ("frame_index", "image", "flow", "depth", "motion", "intrinsics")
    return {name: np.stack([np.asarray(getattr(label, name)) for label in labels]) for name in names}
