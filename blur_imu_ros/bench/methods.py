"""The methods the accuracy benchmark compares, run on one :class:`~.recordings.Recording` each.

- a flow + depth ONNX model (the shipped one, or the paper's architecture converted by
  ``blur-imu-export-official``) through :class:`~blur_imu_ros.pipeline.VisualImu`, direction check included
  (:func:`blur_imu_ros.training.validate.run_pipeline`);
- the oracle: ground-truth flow and depth through the same pipeline
  (:class:`blur_imu_ros.training.validate.OracleModel`);
- classical two-frame VO (:mod:`blur_imu_ros.baselines`), metric scale from ground truth;
- the zero-velocity baseline (predicts 0).

Every method yields one row per frame (NaN where it gave no estimate) and the wall time it spent.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from ..baselines import VoConfig, visual_odometry
from ..pipeline import Estimate, FlowDepthModel, PipelineConfig
from ..training.validate import OracleModel, run_pipeline
from ..undistort import Undistorter
from .recordings import Recording

GT_MAX_GAP = 0.2  # s, as blur-imu-replay's --gt-max-gap default
VO_METHOD = "classical VO (2-frame, GT scale)"  # the baselines' row names
ZERO_METHOD = "zero velocity"
OWN_MODEL = "this project's model"  # the model row the targets are checked on
ROTATING = 0.1  # rad/s: a source rotates (the ω targets apply) where zero velocity's ω RMSE norm reaches this
TRANSLATING = 0.1  # m/s: a source translates (the v targets apply) where zero velocity's v RMSE norm reaches this


@dataclass
class MethodRun:
    """One method's per-frame velocities on one recording (camera optical frame).

    angular (N,3) rad/s, linear (N,3) m/s, NaN where the method gave no estimate for a frame; seconds:
    wall time spent on the N frames (NaN: nothing computed); accuracy False: the figures mean nothing
    (random weights), only the speed counts; pair_models: the VO's pairs per motion model.
    """

    method: str
    angular: np.ndarray
    linear: np.ndarray
    seconds: float
    accuracy: bool = True
    pair_models: dict[str, int] | None = None

    @property
    def frames(self) -> int:
        return int(self.angular.shape[0])

    @property
    def failures(self) -> int:
        """Frames without an estimate."""
        return int(np.isnan(self.angular).any(axis=1).sum())

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("nan")


def per_frame(estimates: list[Estimate], frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(frames,3) angular and linear velocity by frame index, NaN for frames without an estimate."""
    angular = np.full((frames, 3), np.nan)
    linear = np.full((frames, 3), np.nan)
    for e in estimates:
        angular[e.frame_index] = e.angular_velocity
        linear[e.frame_index] = e.linear_velocity
    return angular, linear


def pipeline_run(
    method: str,
    recording: Recording,
    model: FlowDepthModel,
    config: PipelineConfig | None = None,
    accuracy: bool = True,
    true_depth: bool = False,
) -> MethodRun:
    """A flow + depth model through VisualImu over the recording's frames (timed: prepare to estimate);
    true_depth: the rendered depth as the frames' measured depth (recordings that re-render only)."""
    start = time.perf_counter()
    estimates = run_pipeline(recording.sequence, model, config, true_depth)
    seconds = time.perf_counter() - start
    return MethodRun(method, *per_frame(estimates, recording.num_frames), seconds, accuracy)


def oracle_run(recording: Recording, config: PipelineConfig | None = None) -> MethodRun:
    """Ground-truth flow and depth in place of the network (the limit of the method)."""
    if not recording.oracle:
        raise ValueError(f"{recording.name} carries no ground-truth flow/depth: the oracle cannot run on it")
    seq = recording.sequence
    cfg = dataclasses.replace(config or PipelineConfig(), estimator="blur")  # the limit of the blur method
    return pipeline_run("oracle (GT flow + depth)", recording, OracleModel(seq.height, seq.width), cfg)


def travelled(recording: Recording):
    """distance(t_a, t_b): metres travelled between two stamps, |v_gt| at their midpoint times (t_b - t_a)."""
    linear = recording.truth.linear

    def distance(t_a: float, t_b: float) -> float:
        if linear is None:
            return float("nan")
        v, covered = linear.interpolate(np.array([0.5 * (t_a + t_b)]), GT_MAX_GAP)
        return float(np.linalg.norm(v[0]) * (t_b - t_a)) if covered[0] else float("nan")

    return distance


def vo_run(recording: Recording, config: VoConfig | None = None) -> MethodRun:
    """Classical two-frame VO between neighbouring frames, scale from ground truth (counts its failures); a
    lens is undone as the node undoes it, a rolling shutter's frames are taken at their middle row's time."""
    images, intrinsics = recording.images, recording.sequence.intrinsics
    if recording.sequence.distortion is not None:
        undistort = Undistorter()
        pinhole = [undistort(image, intrinsics, recording.sequence.distortion)[:2] for image in images]
        images, intrinsics = [image for image, _ in pinhole], pinhole[0][1]
    result = visual_odometry(images, recording.mid_stamps, intrinsics, travelled(recording), config)
    return MethodRun(
        VO_METHOD,
        result.angular,
        result.linear,
        result.seconds,
        pair_models=result.model_counts(),
    )


def zero_run(recording: Recording) -> MethodRun:
    """The zero-velocity baseline: predicts a camera at rest."""
    zeros = np.zeros((recording.num_frames, 3))
    return MethodRun(ZERO_METHOD, zeros, zeros.copy(), float("nan"))
