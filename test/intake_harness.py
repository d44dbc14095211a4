"""Plain-object messages for the ROS-free intake, and the intake wired to a pipeline run frame by frame.

:class:`SyncRun` hands each accepted frame to the pipeline the way the worker does (new stream first,
then the network and solve, then the ring buffer, failed frames included as neighbours without motion)
but on one thread, so a test can account for every frame.
"""

from __future__ import annotations

import types
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from node_harness import INTRINSICS, TAU, KnownMotionModel

from blur_imu_ros.decoding import encode_image
from blur_imu_ros.inputs import REASONS, InputError, failure_reason
from blur_imu_ros.intake import Intake
from blur_imu_ros.parameters import defaults, settings_from
from blur_imu_ros.pipeline import Estimate, VisualImu
from blur_imu_ros.worker import Submission


def header(stamp_ns: int, frame_id: str = "cam") -> types.SimpleNamespace:
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return types.SimpleNamespace(stamp=types.SimpleNamespace(sec=sec, nanosec=nanosec), frame_id=frame_id)


def raw_msg(rgb: np.ndarray, stamp_ns: int, encoding: str = "rgb8", **fields: Any) -> types.SimpleNamespace:
    return types.SimpleNamespace(header=header(stamp_ns), **{**encode_image(rgb, encoding), **fields})


def compressed_msg(data: bytes, stamp_ns: int, fmt: str = "") -> types.SimpleNamespace:
    return types.SimpleNamespace(header=header(stamp_ns), format=fmt, data=data)


def info_msg(
    k: list[float] | None = None,
    width: int = 128,
    height: int = 96,
    distortion_model: str = "plumb_bob",
    d: list[float] | None = None,
    p: list[float] | None = None,
) -> types.SimpleNamespace:
    i = INTRINSICS
    k = k if k is not None else [i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0]
    p = p if p is not None else [*k[:3], 0.0, *k[3:6], 0.0, *k[6:], 0.0]
    return types.SimpleNamespace(
        header=header(0),
        k=k,
        width=width,
        height=height,
        distortion_model=distortion_model,
        d=[0.0] * 5 if d is None else d,
        p=p,
    )


@dataclass
class SyncRun:
    """An Intake and its pipeline; counts what became of every message and frame."""

    model: Any = field(default_factory=KnownMotionModel)
    params: dict[str, Any] = field(default_factory=dict)
    warnings: list[tuple[str, str]] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)
    failed: dict[str, int] = field(default_factory=dict)
    estimates: list[Estimate] = field(default_factory=list)
    accepted: int = 0

    def __post_init__(self) -> None:
        self.values = {**defaults(), "exposure_time": TAU, **self.params}
        settings = settings_from(self.values)
        self.vimu = VisualImu(config=settings.config, model=self.model)
        self.estimators = {settings.config.estimator}  # every estimator that was in use
        self.intake = Intake(self.vimu, settings, lambda key, text: self.warnings.append((key, text)))

    def set_parameters(self, changes: dict[str, Any]) -> str | None:
        """A run-time parameter change as the node's callback makes it; the reason when it is refused."""
        values = {**self.values, **changes}
        try:
            settings = self.intake.check_settings(values)
        except ValueError as exc:
            return str(exc)
        self.values = values
        self.intake.settings = settings
        old, new = self.vimu.config, settings.config
        if (new.disambiguation, new.estimator) != (old.disambiguation, old.estimator):  # as worker.apply_config
            self.estimates += self.vimu.finish()
        self.vimu.config = settings.config
        self.estimators.add(new.estimator)
        return None

    def send(self, step: Any, msg: Any) -> str | None:
        """One message through an intake step (Intake.image / .compressed / .camera_info); the rejection reason."""
        try:
            submission = step(msg)
        except InputError as exc:
            assert exc.reason in REASONS and str(exc), (exc.reason, str(exc))
            self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
            return exc.reason
        if submission is not None:
            self._run(submission)
        return None

    def _run(self, submission: Submission) -> None:
        self.accepted += 1
        if submission.new_stream:
            self.estimates += self.vimu.finish()
        try:
            self.vimu.estimate_motion(submission.frame)
        except Exception as exc:  # what the worker hands to the node's failed()
            reason = failure_reason(exc)
            assert reason in REASONS and str(exc)
            self.failed[reason] = self.failed.get(reason, 0) + 1
        self.estimates += self.vimu.push_frame(submission.frame)

    def finish(self) -> None:
        self.estimates += self.vimu.finish()
