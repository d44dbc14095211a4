"""One pass over a bag: its messages through the node's intake and pipeline into the writers, with counters.

Frames go through :class:`~blur_imu_ros.intake.Intake` (the node's checks and reason names) and then as the
node's worker runs them, on this one thread: a new stream ends the old one first, a frame whose network run
or solve fails is counted under its reason and stays in the ring buffer as a neighbour without motion.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from ..bagio import BagReadError, InputBag, stamp_seconds
from ..diagnostics import LOG_THROTTLE_S, Throttle
from ..evaluation import GroundTruthCollector
from ..inputs import InputError, failure_reason
from ..intake import Intake
from ..messages import output_vectors
from ..parameters import NodeSettings
from ..pipeline import Estimate, Frame, VisualImu
from ..worker import Submission
from .interrupt import Interrupt
from .metrics import StageTiming
from .options import PROG, ReplayOptions
from .outputs import EstimateRow, EstimateWriter

LOG = logging.getLogger("blur_imu_ros")


class ReplayObserver(Protocol):
    """Sees what the pipeline makes of the bag (blur-imu-adapt collects its training frames this way)."""

    def frame(self, frame: Frame) -> None:
        """Every frame the pipeline accepted, with its network output (``frame.motion``), before its estimate."""

    def estimate(self, estimate: Estimate) -> None:
        """Every estimate, in the camera's optical frame (before output_frame_rotation)."""


@dataclass
class Topics:
    image: str
    camera_info: str | None
    gt_imu: str | None
    gt_twist: str | None
    depth: str | None = None


class ReplayLoop:
    """The bag's messages in recording order: images, depth, camera_info and ground truth."""

    def __init__(
        self,
        opt: ReplayOptions,
        bag: InputBag,
        vimu: VisualImu,
        settings: NodeSettings,
        topics: Topics,
        *,
        compressed: bool,
        observer: ReplayObserver | None = None,
    ) -> None:
        self.opt, self.bag, self.vimu, self.topics = opt, bag, vimu, topics
        self.observer = observer
        self._throttle = Throttle(LOG_THROTTLE_S)
        self.intake = Intake(vimu, settings, self._warn, topics.camera_info or "camera_info")
        self.decode = self.intake.compressed_rgb if compressed else self.intake.raw_rgb
        self.waiting: tuple[Any, float, Any] | None = None  # an image waiting for its depth image
        self.gt = GroundTruthCollector()
        self.rows: list[EstimateRow] = []
        self.frame_ids: dict[int, str] = {}
        self.rejected: Counter[str] = Counter()
        self.first_rejection = ""
        self.stream_resets = 0  # streams ended by the stamp check (the pipeline counts its own)
        self.error: str | None = None
        self.timing = StageTiming()
        self.wall_s = 0.0
        self.first_stamp = self.last_stamp = math.nan
        self.writer: EstimateWriter | None = None

    # ------------------------------------------------------------ outputs
    def open_outputs(self, tau: float, selected: Sequence[Any]) -> None:
        self.writer = EstimateWriter(self.opt, self.bag, tau, selected)

    def close_outputs(self) -> None:
        """Resolve the stream's last frame, close CSV and bag: also after errors and Ctrl-C."""
        if self.writer is None:
            return
        try:
            self._emit(self.vimu.finish())
        finally:
            self.writer.close()

    # ------------------------------------------------------------ input
    def loop(
        self, connections: Sequence[Any], start_ns: int, stop_ns: int | None, total: int, interrupt: Interrupt
    ) -> None:
        from tqdm import tqdm

        bar = tqdm(
            total=total or None,
            unit="frame",
            desc=PROG,
            disable=None if self.opt.progress else True,
            dynamic_ncols=True,
            leave=False,
        )
        t0 = time.perf_counter()
        try:
            for message in self.bag.messages(connections, start_ns, stop_ns):
                if interrupt.requested:
                    break
                if self.opt.copy_input and self.writer is not None:
                    self.writer.copy(message)
                topic = message.topic
                if topic == self.topics.image:
                    self.image(message)
                    bar.update(1)
                elif topic == self.topics.depth:
                    self.depth(message)
                elif topic == self.topics.camera_info:
                    self.camera_info(self.bag.deserialize(message))
                elif topic == self.topics.gt_imu:
                    msg = self.bag.deserialize(message)
                    self.gt.add_imu(stamp_seconds(msg), msg)
                elif topic == self.topics.gt_twist:
                    msg = self.bag.deserialize(message)
                    self.gt.add_twist(stamp_seconds(msg), msg)
        except BagReadError as exc:
            self.error = str(exc)
        finally:
            if self.waiting is not None:  # the last image, whose depth never came
                self._process(self.waiting)
            self.wall_s = time.perf_counter() - t0
            bar.close()

    def camera_info(self, msg: Any) -> None:
        """A deserialized CameraInfo; an image held for the first camera_info goes on with it."""
        try:
            submission = self.intake.camera_info(msg)
        except InputError as exc:
            self._reject("the image held for the first camera_info", exc)
            return
        if submission is not None:
            self._run(submission, "the image held for the first camera_info")

    def depth(self, message: Any) -> None:
        """Remember a depth image; the image waiting for it is processed once it is there."""
        try:
            self.intake.depth(self.bag.deserialize(message))
        except InputError as exc:
            self._reject(message.describe(), exc)
            return
        self._release_paired()

    def image(self, message: Any) -> None:
        """One image message; with a depth topic it waits for its depth image until the next image comes."""
        msg = self.bag.deserialize(message)
        item = (message, stamp_seconds(msg), msg)
        if self.topics.depth is None:
            self._process(item)
            return
        waiting, self.waiting = self.waiting, item
        if waiting is not None:
            self._process(waiting)
        self._release_paired()

    def _release_paired(self) -> None:
        if self.waiting is not None and self.intake.depths.match(self.waiting[1]) is not None:
            waiting, self.waiting = self.waiting, None
            self._process(waiting)

    def _process(self, item: tuple[Any, float, Any]) -> None:
        """One image message through the intake, then the pipeline."""
        message, _, msg = item
        t0 = time.perf_counter()
        try:
            rgb = self.decode(msg)
            t1 = time.perf_counter()
            submission = self.intake.accept(rgb, msg)
        except InputError as exc:
            self._reject(message.describe(), exc)
            return
        if submission is None:  # held until the first camera_info
            return
        self._run(submission, message.describe())
        self.timing.decode += t1 - t0
        self.timing.pipeline += time.perf_counter() - t1
        self.timing.frames += 1

    def _run(self, submission: Submission, where: str) -> None:
        """A prepared frame as the node's worker runs it: network and solve, then the ring buffer."""
        frame = submission.frame
        if submission.new_stream:
            self.stream_resets += 1
            self._emit(self.vimu.finish())
        try:
            self.vimu.estimate_motion(frame)
        except Exception as exc:  # as in the node: counted, and the frame stays a neighbour without motion
            self._reject(where, InputError(failure_reason(exc), str(exc)))
        else:
            if self.observer is not None:
                self.observer.frame(frame)
        self.frame_ids[frame.index] = submission.frame_id
        self.first_stamp = frame.stamp if math.isnan(self.first_stamp) else self.first_stamp
        self.last_stamp = frame.stamp
        self._emit(self.vimu.push_frame(frame))

    def _reject(self, where: str, exc: InputError) -> None:
        self.rejected[exc.reason] += 1
        self.vimu.stats.rejected += 1
        if not self.first_rejection:
            self.first_rejection = f"{where}: {exc}"
            LOG.warning("%s: skipping %s", PROG, self.first_rejection)

    def _warn(self, key: str, text: str) -> None:
        message = self._throttle.message(key, text)
        if message is not None:
            LOG.warning("%s: %s", PROG, message)

    def _emit(self, estimates: list[Estimate]) -> None:
        settings = self.intake.settings
        for est in estimates:
            if self.observer is not None:
                self.observer.estimate(est)
            frame_id = self.frame_ids.pop(est.frame_index, settings.frame_id)
            vec = output_vectors(est, settings.rotation)
            row = EstimateRow(
                est.stamp,
                est.image_stamp,
                est.frame_index,
                vec.angular,
                vec.linear,
                vec.covariance,
                est.ambiguous,
                float(est.direction.margin),
                float(est.residual_rms),
                est.inference_s,
                est.solve_s,
                est.mode,
            )
            self.rows.append(row)
            self.timing.inference += est.inference_s
            self.timing.solve += est.solve_s
            if self.writer is not None:
                self.writer.write(row, est, frame_id, settings.rotation)


__all__ = ["ReplayLoop", "ReplayObserver", "Topics"]
