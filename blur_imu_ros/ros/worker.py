"""Real-time scheduling of the pipeline: inference on the newest frame, the ring buffer in arrival order.

The node's image callback prepares every frame (:meth:`VisualImu.prepare`, cheap) and hands it to
:meth:`InferenceWorker.submit`, which never blocks. One worker thread runs
:meth:`VisualImu.estimate_motion` on the newest submitted frame whenever it is free; a frame superseded
while it waited is skipped for inference (counted as dropped) but still goes into the ring buffer as a
neighbour with no motion. The worker thread is the only caller of :meth:`VisualImu.push_frame`; frames
enter it strictly in arrival order, each once every earlier frame is settled (inferred, failed or
skipped). In ``three_frame`` mode a frame is pushed as soon as its predecessors are settled, before its
own inference: pushing it resolves the previous frame, whose direction check needs only this frame's
gray copy, so that estimate leaves one frame interval after its image instead of one interval plus an
inference. After ``max_frame_gap`` without a new frame the worker ends the stream
(:meth:`VisualImu.finish`), so the last frame of a stream is published too.

ROS-free; the node passes a :class:`WorkerSink` that publishes.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..pipeline import Estimate, Frame, PipelineConfig, VisualImu

LOG = logging.getLogger("blur_imu_ros")
_RELEASED = np.zeros((0,), np.float32)  # stands in for a settled frame's network input, which is no longer needed


@dataclass
class Submission:
    """A prepared frame and what the node needs to publish its estimate."""

    frame: Frame
    frame_id: str
    new_stream: str = ""  # reason to end the current stream before this frame, or ''
    received: float = field(default_factory=time.monotonic)  # s, monotonic clock
    settled: bool = False


class WorkerSink(Protocol):
    """Where the worker's results go: on the worker thread, except ``dropped`` (on the submitting thread)."""

    def estimates(self, results: list[tuple[Estimate, Submission]]) -> None: ...

    def inferred(self, submission: Submission) -> None: ...

    def failed(self, submission: Submission, error: Exception) -> None: ...

    def dropped(self, submission: Submission) -> None: ...

    def stream_ended(self, reason: str) -> None:
        """The worker ended a stream that saw no new frame for max_frame_gap."""


@dataclass
class WorkerStats:
    """Counters of the worker (frames)."""

    submitted: int = 0
    inferred: int = 0
    failed: int = 0
    dropped: int = 0
    pushed: int = 0
    peak_backlog: int = 0  # most frames received but not yet in the ring buffer at once
    max_pick_lag: int = 0  # most frames newer than the one picked for inference (0: always the newest)
    last_inference_s: float = 0.0  # network + solve time of the last inferred frame
    inference_s_total: float = 0.0


class InferenceWorker:
    """One thread that runs the network on the newest frame and feeds the ring buffer in arrival order."""

    def __init__(self, vimu: VisualImu, sink: WorkerSink, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.vimu = vimu
        self.sink = sink
        self.stats = WorkerStats()
        self._clock = clock
        self._cond = threading.Condition()
        self._arrivals: deque[Submission] = deque()  # received, not yet pushed; arrival order
        self._pending: Submission | None = None  # the newest frame, waiting for inference
        self._busy = False  # the worker holds frames (pushing or inferring)
        self._newest_index = -1
        self._stop = False
        self._last_arrival = clock()
        self._pipeline = threading.Lock()  # guards the VisualImu ring buffer and config
        self._stream_open = False  # frames pushed since the last finish/reset
        self._by_index: dict[int, Submission] = {}  # pushed frames that can still be resolved
        self._thread = threading.Thread(target=self._run, name="blur_imu_inference", daemon=True)

    # --------------------------------------------------------------- any thread
    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread (an inference in progress finishes first); pending frames are discarded."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def submit(self, submission: Submission) -> None:
        """Queue a prepared frame (O(1), never blocks on inference); supersedes a frame still waiting."""
        superseded = None
        with self._cond:
            self.stats.submitted += 1
            self._newest_index = submission.frame.index
            self._last_arrival = self._clock()
            self._arrivals.append(submission)
            self.stats.peak_backlog = max(self.stats.peak_backlog, len(self._arrivals))
            if self._pending is not None:
                superseded = self._pending
                self._settle(superseded)
                self.stats.dropped += 1
            self._pending = submission
            self._cond.notify_all()
        if superseded is not None:
            self._call(self.sink.dropped, superseded)

    def apply_config(self, config: PipelineConfig) -> None:
        """Swap the estimator's settings between two ring-buffer steps.

        A change of ``disambiguation`` starts a new stream (the buffer was filled under the old mode's
        rules), which loses the estimate of a frame still waiting for its next neighbour.
        """
        with self._pipeline:
            if config.disambiguation != self.vimu.config.disambiguation and self._stream_open:
                self.vimu.reset()
                self._stream_open = False
                self._by_index.clear()
            self.vimu.config = config

    @property
    def backlog(self) -> int:
        """Frames received but not yet in the ring buffer."""
        with self._cond:
            return len(self._arrivals)

    def wait_idle(self, timeout: float) -> bool:
        """Wait until every submitted frame is in the ring buffer and no inference runs (tests, shutdown)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._arrivals or self._busy or self._pending is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    # ------------------------------------------------------------ worker thread
    def _settle(self, submission: Submission) -> None:
        submission.settled = True
        submission.frame.tensor = _RELEASED

    def _pushable(self, three_frame: bool) -> list[Submission]:
        """Pop the arrivals that may enter the ring buffer now (called with the condition held)."""
        out: list[Submission] = []
        while self._arrivals:
            head = self._arrivals[0]
            if not (head.settled or (three_frame and head is self._pending)):
                break
            out.append(self._arrivals.popleft())
        return out

    def _next_work(self) -> tuple[list[Submission], Submission | None, bool] | None:
        """Wait for work (condition held): frames to push, the frame to infer, whether to end an idle stream."""
        while not self._stop:
            batch = self._pushable(self.vimu.config.disambiguation == "three_frame")
            job = self._pending
            if job is not None:
                self.stats.max_pick_lag = max(self.stats.max_pick_lag, self._newest_index - job.frame.index)
                self._pending = None
            if batch or job is not None:
                return batch, job, False
            if not self._stream_open:
                self._cond.wait()
                continue
            idle_for = self._clock() - self._last_arrival
            gap = self.vimu.config.max_frame_gap
            if idle_for >= gap:
                self._last_arrival = self._clock()
                return [], None, True
            self._cond.wait(gap - idle_for)
        return None

    def _run(self) -> None:
        while True:
            with self._cond:
                work = self._next_work()
                if work is None:
                    return
                self._busy = True
            batch, job, end_stream = work
            if end_stream:
                self._finish_idle()
            for submission in batch:
                self._push(submission)
            if job is not None:
                self._infer(job)
            with self._cond:
                if job is not None:
                    self._settle(job)
                self._busy = False
                self._cond.notify_all()

    def _infer(self, job: Submission) -> None:
        t0 = time.perf_counter()
        try:
            self.vimu.estimate_motion(job.frame)
        except Exception as exc:  # a model output the solver cannot use must never stop the node
            self.stats.failed += 1
            self._call(self.sink.failed, job, exc)
            return
        self.stats.inferred += 1
        self.stats.last_inference_s = time.perf_counter() - t0
        self.stats.inference_s_total += self.stats.last_inference_s
        self._call(self.sink.inferred, job)

    def _push(self, submission: Submission) -> None:
        with self._pipeline:
            results: list[Estimate] = []
            if submission.new_stream and self._stream_open:
                results += self._finish_locked()
            index = submission.frame.index
            self._by_index[index] = submission
            results += self.vimu.push_frame(submission.frame)
            self._stream_open = True
            self.stats.pushed += 1
            paired = self._pair(results)
            for old in [i for i in self._by_index if i < index - 2]:
                del self._by_index[old]
        if paired:
            self._call(self.sink.estimates, paired)

    def _finish_idle(self) -> None:
        """No frame for max_frame_gap: resolve the stream's last frame and start afresh."""
        with self._pipeline:
            if not self._stream_open:
                return
            paired = self._pair(self._finish_locked())
            self._by_index.clear()
        self._call(self.sink.stream_ended, f"no image for max_frame_gap={self.vimu.config.max_frame_gap} s")
        if paired:
            self._call(self.sink.estimates, paired)

    def _finish_locked(self) -> list[Estimate]:
        results = self.vimu.finish()
        self._stream_open = False
        return results

    def _pair(self, results: list[Estimate]) -> list[tuple[Estimate, Submission]]:
        return [(est, self._by_index[est.frame_index]) for est in results]

    def _call(self, method: Callable[..., None], *args: object) -> None:
        try:
            method(*args)
        except Exception:  # a failing sink (e.g. publishing during shutdown) must not stop the worker
            LOG.exception("blur_imu_ros: error while handing a result to the node")


__all__ = ["InferenceWorker", "Submission", "WorkerSink", "WorkerStats"]
