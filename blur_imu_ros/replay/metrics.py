"""The replay's metrics.json: counts, rejections by reason, stage timings, settings (accuracy comes from
:mod:`~blur_imu_ros.evaluation`)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..pipeline import PipelineConfig

if TYPE_CHECKING:
    from .loop import ReplayLoop


@dataclass
class StageTiming:
    """Accumulated seconds of the replay's stages."""

    decode: float = 0.0
    pipeline: float = 0.0  # checks, prepare, network, solve, ring buffer
    inference: float = 0.0
    solve: float = 0.0
    frames: int = 0


def replay_metrics(run: ReplayLoop, status: str, model_name: str, config: PipelineConfig) -> dict[str, Any]:
    """metrics.json of a replay, without the accuracy keys. ``rejected_by_reason`` uses the node's reason names
    (:data:`~blur_imu_ros.inputs.REASONS`, docs/failure_behaviour.md)."""
    t = run.timing
    wall = max(run.wall_s, 1e-9)
    frames = run.vimu.stats.frames_in
    span = run.last_stamp - run.first_stamp if frames > 1 else 0.0
    n_est = max(len(run.rows), 1)
    rejected: Counter[str] = run.rejected
    return {
        "input": str(run.opt.input),
        "image_topic": run.opt.image_topic,
        "status": status,
        "error": run.error,
        "frames_in": frames,
        "estimates_out": len(run.rows),
        "frames_rejected": sum(rejected.values()),
        "rejected_by_reason": dict(sorted(rejected.items())),
        "first_rejection": run.first_rejection or None,
        "ambiguous": int(sum(r.ambiguous for r in run.rows)),
        "stream_resets": run.stream_resets + run.vimu.stats.resets,
        "fps": frames / wall,
        "exposure_time": config.exposure_time,
        "exposure_stamp": config.exposure_stamp,
        "disambiguation": config.disambiguation,
        "estimator": config.estimator,
        "estimates_by_mode": dict(run.vimu.stats.modes),
        "registration_failures": run.vimu.stats.registration_failures,
        "dense_registrations": run.vimu.stats.dense_registrations,
        "disagreeing_tracks": run.vimu.stats.disagreeing_tracks,
        "depth_topic": run.opt.depth_topic,
        "frames_with_depth": run.intake.frames_with_depth,
        "readout_time": config.readout_time,
        "lens_distortion": run.intake.intrinsics.describe_lens(run.intake.settings.input_rectified),
        "model": model_name,
        "timing": {
            "wall_s": wall,
            "sequence_s": span,
            "realtime_factor": span / wall if span > 0 else None,
            "decode_ms_mean": 1e3 * t.decode / max(t.frames, 1),
            "pipeline_ms_mean": 1e3 * t.pipeline / max(t.frames, 1),
            "inference_ms_mean": 1e3 * t.inference / n_est,
            "solve_ms_mean": 1e3 * t.solve / n_est,
        },
    }


__all__ = ["StageTiming", "replay_metrics"]
