"""What the node reports on /diagnostics, and throttling of repeated log lines. ROS-free.

:class:`NodeMonitor` counts events from the image callback and the worker thread (thread-safe) and turns
them into one status per period: level, message and key/values (rates in Hz over the period, latency
from image stamp to publication, inference time, counters since start).
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels
LOG_THROTTLE_S = 5.0  # s: a warning of each key is logged at most once per this time


class Throttle:
    """Lets a message of each key through at most once per ``period`` s; counts the ones held back."""

    def __init__(self, period: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.period = period
        self._clock = clock
        self._last: dict[str, float] = {}
        self._held: Counter[str] = Counter()
        self._lock = threading.Lock()

    def allow(self, key: str) -> int | None:
        """None to hold the message back, else how many of this key were held back since the last one."""
        now = self._clock()
        with self._lock:
            last = self._last.get(key)
            if last is not None and now - last < self.period:
                self._held[key] += 1
                return None
            self._last[key] = now
            return self._held.pop(key, 0)

    def message(self, key: str, text: str) -> str | None:
        """``text`` to log now, saying how many of ``key`` were held back; None to hold it back."""
        held = self.allow(key)
        if held is None:
            return None
        return f"{text} [{held} more like this in the last {self.period:g} s]" if held else text


@dataclass
class Report:
    """One diagnostics status: level (OK/WARN/ERROR), a one-line message and key/value pairs."""

    level: int
    message: str
    values: list[tuple[str, str]] = field(default_factory=list)


@dataclass
class _Period:
    images: int = 0
    estimates: int = 0
    dropped: int = 0
    ambiguous: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    latencies: list[float] = field(default_factory=list)  # s
    inference: list[float] = field(default_factory=list)  # s
    residuals: list[float] = field(default_factory=list)  # px


class NodeMonitor:
    """Counters and rates of the node (thread-safe)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._started = clock()
        self._period_start = self._started
        self._period = _Period()
        self.last_image: float | None = None  # monotonic s
        self.images = 0
        self.estimates = 0
        self.dropped = 0
        self.ambiguous = 0
        self.stream_resets = 0
        self.last_reset = ""
        self.rejected: Counter[str] = Counter()
        self.last_error = ""

    def image_received(self) -> None:
        with self._lock:
            self.images += 1
            self._period.images += 1
            self.last_image = self._clock()

    def rejected_frame(self, reason: str, message: str) -> None:
        with self._lock:
            self.rejected[reason] += 1
            self._period.rejected[reason] += 1
            self.last_error = f"{reason}: {message}"

    def dropped_frame(self) -> None:
        with self._lock:
            self.dropped += 1
            self._period.dropped += 1

    def stream_reset(self, reason: str) -> None:
        with self._lock:
            self.stream_resets += 1
            self.last_reset = reason

    def inference(self, seconds: float) -> None:
        with self._lock:
            self._period.inference.append(seconds)

    def estimate(self, latency: float, ambiguous: bool, residual_rms: float) -> None:
        """An estimate was published ``latency`` s after its image's stamp."""
        with self._lock:
            self.estimates += 1
            self._period.estimates += 1
            self._period.latencies.append(latency)
            self._period.residuals.append(residual_rms)
            if ambiguous:
                self.ambiguous += 1
                self._period.ambiguous += 1

    def report(self, image_timeout: float, extra: list[tuple[str, str]] | None = None) -> Report:
        """The status for the period since the last report (and start a new period)."""
        with self._lock:
            now = self._clock()
            span = max(now - self._period_start, 1e-9)
            period, self._period, self._period_start = self._period, _Period(), now
            last_image = self.last_image
            never = last_image is None
            since_image = now - (self._started if last_image is None else last_image)
            totals = (
                self.images,
                self.estimates,
                self.dropped,
                sum(self.rejected.values()),
                self.ambiguous,
                self.stream_resets,
                self.last_reset,
                dict(self.rejected),
                self.last_error,
            )
        images, estimates, dropped, rejected, ambiguous, resets, last_reset, by_reason, last_error = totals
        level, problems = OK, []
        if since_image > image_timeout:
            level = ERROR
            problems.append("no image received yet" if never else f"no image for {since_image:.1f} s")
        elif never:
            problems.append("waiting for the first image")
        if period.dropped:
            problems.append(f"{period.dropped} frames dropped (inference slower than the camera)")
        if period.ambiguous:
            problems.append(f"{period.ambiguous} estimates with an ambiguous direction")
        if period.rejected:
            problems.append("rejected " + ", ".join(f"{n} {r}" for r, n in sorted(period.rejected.items())))
        if period.images and not period.estimates and not problems:
            problems.append("images arrive but no estimate was published")
        if problems and level == OK:
            level = WARN
        message = "; ".join(problems) if problems else f"estimating at {period.estimates / span:.1f} Hz"

        def ms(values: list[float], q: float) -> str:
            return f"{1e3 * float(np.percentile(values, q)):.1f}" if values else "nan"

        values = [
            ("input rate (Hz)", f"{period.images / span:.2f}"),
            ("output rate (Hz)", f"{period.estimates / span:.2f}"),
            ("latency p50 (ms)", ms(period.latencies, 50)),
            ("latency p99 (ms)", ms(period.latencies, 99)),
            ("inference time (ms)", ms(period.inference, 50)),
            ("solver residual (px)", f"{float(np.median(period.residuals)):.3f}" if period.residuals else "nan"),
            ("frames received", str(images)),
            ("estimates published", str(estimates)),
            ("dropped frames", str(dropped)),
            ("rejected frames", str(rejected)),
            *((f"rejected: {reason}", str(n)) for reason, n in sorted(by_reason.items())),
            ("ambiguous directions", str(ambiguous)),
            ("stream resets", str(resets)),
            ("last stream reset", last_reset),
            ("last error", last_error),
            *(extra or []),
        ]
        return Report(level, message, values)


__all__ = ["ERROR", "LOG_THROTTLE_S", "OK", "WARN", "NodeMonitor", "Report", "Throttle"]
