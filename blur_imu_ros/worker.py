"""Real-time scheduling of the pipeline: inference on the newest frame, the ring buffer in arrival order.

The node's image callback prepares every frame (:meth:`VisualImu.prepare`, cheap) and hands it to
:meth:`InferenceWorker.submit`, which never blocks. ``workers`` threads (one by default) run
:meth:`VisualImu.estimate_motion` on the newest submitted frame whenever one of them is free; a frame
superseded while it waited is skipped for inference (counted as dropped) but still goes into the ring
buffer as a neighbour with no motion, marked to be estimated from its registrations (``fused`` and
``frames``: Frame.estimate_without_network) unless the pushing has fallen behind by then
(:meth:`_pushable`). Two threads with one onnxruntime thread each keep both cores of a small machine busy
where one thread with two onnxruntime threads leaves one idle during the solve (numpy, mostly
single-threaded): more frames per second, each a little slower.

One thread at a time pushes frames into the ring buffer (:meth:`VisualImu.push_frame`), strictly in
arrival order, each once every earlier frame is settled (inferred, failed or skipped). Pushing resolves
the estimates, which for ``fused`` costs about as much as an inference; a thread starts no new inference
while as many inferred frames as there are threads wait to be pushed (those of the batch being pushed no
longer count), so that on a machine too slow for the input the skipped frames grow instead of a backlog
of unresolved ones (on two slow cores at 60 Hz in, the backlog grew to seconds of latency and +38 % RSS
in 20 s). In ``three_frame`` mode a frame is pushed as soon as its predecessors are settled, before its own
inference ends: pushing it resolves the previous frame, whose direction check needs only this frame's
gray copy, so that estimate leaves one frame interval after its image instead of one interval plus an
inference. After ``max_frame_gap`` without a new frame the stream ends (:meth:`VisualImu.finish`), so
the last frame of a stream is published too.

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

from .pipeline import Estimate, Frame, PipelineConfig, VisualImu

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
    inference_s: float = 0.0  # network + solve time of this frame (0 until inferred)


class WorkerSink(Protocol):
    """Where the worker's results go: on a worker thread, except ``dropped`` (on the submitting thread).

    ``estimates`` and ``stream_ended`` come from one thread at a time, in stream order; ``inferred`` and
    ``failed`` from the thread that ran the frame, possibly at the same time as the others.
    """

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
    dropped: int = 0  # skipped for inference (the newer frame taken instead)
    skipped_unestimated: int = 0  # of those, left without an estimate: the pushing was behind the input
    pushed: int = 0
    peak_backlog: int = 0  # most frames received but not yet in the ring buffer at once
    max_pick_lag: int = 0  # most frames newer than the one picked for inference (0: always the newest)


class InferenceWorker:
    """Threads that run the network on the newest frames and feed the ring buffer in arrival order."""

    def __init__(
        self, vimu: VisualImu, sink: WorkerSink, *, workers: int = 1, clock: Callable[[], float] = time.monotonic
    ) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers={workers!r}: give the number of inference threads, >= 1")
        self.vimu = vimu
        self.sink = sink
        self.stats = WorkerStats()
        self._clock = clock
        self._cond = threading.Condition()
        self._arrivals: deque[Submission] = deque()  # received, not yet pushed; arrival order
        self._pending: Submission | None = None  # the newest frame, waiting for inference
        self._busy = 0  # threads holding work (pushing or inferring)
        self._pushing = False  # a thread is moving frames into the ring buffer (one at a time)
        self._last_pushed: Submission | None = None  # the frame that entered the ring buffer last
        self._newest_index = -1
        self._stop = False
        self._in_sink = 0  # sink calls in progress
        self._last_arrival = clock()
        self._pipeline = threading.Lock()  # guards the VisualImu ring buffer and config
        self._stream_open = False  # frames pushed since the last finish/reset
        self._by_index: dict[int, Submission] = {}  # pushed frames that can still be resolved
        self.threads = [
            threading.Thread(target=self._run, name=f"blur_imu_inference_{k}", daemon=True) for k in range(workers)
        ]

    # --------------------------------------------------------------- any thread
    def start(self) -> None:
        for thread in self.threads:
            thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the threads (inferences in progress finish first); pending frames are discarded.

        From this call on no result reaches the sink: once it returns (or ``timeout`` s have passed) the
        sink's publishers may go. A result handed over when it was called is waited for.
        """
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        deadline = time.monotonic() + timeout
        for thread in self.threads:
            if thread.is_alive():
                thread.join(max(deadline - time.monotonic(), 0.0))
        with self._cond:
            while self._in_sink and self._cond.wait(max(deadline - time.monotonic(), 0.0)):
                pass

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
                superseded.frame.estimate_without_network = True  # unless the pushing falls behind (_pushable)
                self.stats.dropped += 1
            self._pending = submission
            self._cond.notify_all()
        if superseded is not None:
            self._call(self.sink.dropped, superseded)

    def apply_config(self, config: PipelineConfig) -> None:
        """Swap the estimator's settings between two ring-buffer steps.

        A change of ``disambiguation`` or ``estimator`` ends the stream first (the buffer was filled under
        the old mode's rules): a frame still waiting for its next neighbour is resolved against its previous
        one, as at any stream end, and published before the change.
        """
        with self._pipeline:
            old = self.vimu.config
            changed = (config.disambiguation, config.estimator) != (old.disambiguation, old.estimator)
            if changed and self._stream_open:
                paired = self._pair(self._finish_locked())
                self._by_index.clear()
                if paired:
                    self._call(self.sink.estimates, paired)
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

    def _head_pushable(self, three_frame: bool) -> bool:
        """Whether the oldest arrival may enter the ring buffer now (called with the condition held).

        In three_frame mode once the frame pushed before it is settled, whatever its own state (waiting,
        being inferred or settled): pushing it resolves that earlier frame, which needs its motion, and
        only its gray copy. Otherwise once it is settled itself: pushing it resolves it.
        """
        if not self._arrivals:
            return False
        return self._last_pushed_settled() if three_frame else self._arrivals[0].settled

    def _last_pushed_settled(self) -> bool:
        """Whether the frame that entered the ring buffer last has its motion or will have none (condition held)."""
        return self._last_pushed is None or self._last_pushed.settled

    def _pushable(self, three_frame: bool) -> list[Submission]:
        """Pop the arrivals that may enter the ring buffer now, in order (condition held, pushing role held).

        A skipped frame is estimated from its registrations only while at most one frame per thread waits
        behind it: otherwise the pushing falls behind the input, and it serves as a neighbour alone.
        """
        out: list[Submission] = []
        while self._head_pushable(three_frame):
            self._last_pushed = self._arrivals.popleft()
            out.append(self._last_pushed)
        for behind, submission in enumerate(reversed(out), start=len(self._arrivals)):
            if submission.frame.estimate_without_network and behind > len(self.threads):
                submission.frame.estimate_without_network = False
                self.stats.skipped_unestimated += 1
        return out

    def _stream_idle(self) -> bool:
        """Nothing left to push or to infer, so the stream can end (condition held)."""
        return not self._arrivals and not self._pushing and self._last_pushed_settled()

    def _next_work(self) -> tuple[bool, Submission | None, bool] | None:
        """Wait for work (condition held): whether to push (the pushing role is then this thread's), the
        frame to infer, whether to end an idle stream first (then with the pushing role); None when stopping."""
        while not self._stop:
            three_frame = self.vimu.config.disambiguation == "three_frame"
            push = not self._pushing and self._head_pushable(three_frame)
            job = self._take_pending() if self._unresolved() < len(self.threads) else None
            if push or job is not None:
                self._pushing = self._pushing or push
                return push, job, False
            if not self._stream_open or not self._stream_idle():
                self._cond.wait()
                continue
            idle_for = self._clock() - self._last_arrival
            gap = self.vimu.config.max_frame_gap
            if idle_for >= gap:
                self._last_arrival = self._clock()
                self._pushing = True
                return True, None, True
            self._cond.wait(gap - idle_for)
        return None

    def _unresolved(self) -> int:
        """Inferred frames still waiting to enter the ring buffer, whose estimates the pushing thread owes
        (condition held)."""
        return sum(1 for s in self._arrivals if s.settled and s.frame.motion is not None)

    def _take_pending(self) -> Submission | None:
        """The frame waiting for inference, now this thread's job (condition held); None if there is none."""
        job, self._pending = self._pending, None
        if job is not None:
            self.stats.max_pick_lag = max(self.stats.max_pick_lag, self._newest_index - job.frame.index)
        return job

    def _run(self) -> None:
        while True:
            with self._cond:
                work = self._next_work()
                if work is None:
                    return
                self._busy += 1
            push, job, end_stream = work
            if end_stream:
                self._finish_idle()
            if push:
                job = self._drain(job)
            if job is not None:
                self._infer(job)
            with self._cond:
                if job is not None:
                    self._settle(job)
                self._busy -= 1
                self._cond.notify_all()

    def _drain(self, job: Submission | None) -> Submission | None:
        """Push every frame that may enter the ring buffer, then give up the pushing role; returns the job.

        A frame pushed while it still waits for inference becomes this thread's job if it has none: its
        push publishes the previous frame's estimate, on which a paced camera (or a bag player) may send
        the next frame at once, which would otherwise supersede it before another thread took it.
        """
        while True:
            with self._cond:
                batch = self._pushable(self.vimu.config.disambiguation == "three_frame")
                if not batch:
                    self._pushing = False
                    self._cond.notify_all()
                    return job
                if job is None and any(submission is self._pending for submission in batch):
                    job = self._take_pending()
                self._cond.notify_all()  # the batch's inferred frames no longer hold back the other threads
            for submission in batch:
                self._push(submission)

    def _infer(self, job: Submission) -> None:
        t0 = time.perf_counter()
        try:
            self.vimu.estimate_motion(job.frame)
        except Exception as exc:  # a model output the solver cannot use must never stop the node
            with self._cond:
                self.stats.failed += 1
            self._call(self.sink.failed, job, exc)
            return
        job.inference_s = time.perf_counter() - t0
        with self._cond:
            self.stats.inferred += 1
        self._call(self.sink.inferred, job)

    def _push(self, submission: Submission) -> None:
        with self._pipeline:
            results: list[Estimate] = []
            if submission.new_stream and self._stream_open:
                results += self._finish_locked()
            index = submission.frame.index
            self._by_index[index] = submission
            try:
                results += self.vimu.push_frame(submission.frame)
            except Exception as exc:  # an estimator error must not stop the worker, which holds the pushing role
                self.vimu.reset()
                self._stream_open = False
                self._by_index.clear()
                self._call(self.sink.failed, submission, exc)
                return
            self._stream_open = True
            self.stats.pushed += 1
            paired = self._pair(results)
            for old in [i for i in self._by_index if i < index - 2]:
                del self._by_index[old]
            if paired:  # under the lock, so estimates of a stream ended by apply_config keep their order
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
        try:
            results = self.vimu.finish()
        except Exception:  # as in _push; the frame it would have resolved has no estimate
            LOG.exception("blur_imu_ros: the estimator failed on the last frame of a stream")
            self.vimu.reset()
            results = []
        self._stream_open = False
        return results

    def _pair(self, results: list[Estimate]) -> list[tuple[Estimate, Submission]]:
        return [(est, self._by_index[est.frame_index]) for est in results]

    def _call(self, method: Callable[..., None], *args: object) -> None:
        """Hand a result to the sink, unless the worker is stopping (then it is dropped)."""
        with self._cond:
            if self._stop:
                return
            self._in_sink += 1
        try:
            method(*args)
        except Exception:  # a failing sink must not stop the worker
            LOG.exception("blur_imu_ros: error while handing a result to the node")
        finally:
            with self._cond:
                self._in_sink -= 1
                self._cond.notify_all()


__all__ = ["InferenceWorker", "Submission", "WorkerSink", "WorkerStats"]
