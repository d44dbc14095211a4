"""The benchmark's results document: markdown and its JSON twin, and the progress log."""

from __future__ import annotations

import sys
import time

PROG = "blur-imu-bench"


class Report:
    """The markdown document and its JSON twin, built section by section."""

    def __init__(self, quick_run: bool) -> None:
        self.lines: list[str] = []
        self.data: dict = {"quick": quick_run}
        self.started = time.monotonic()

    def add(self, *blocks: str) -> None:
        for block in blocks:
            self.lines += [block, ""]

    def markdown(self) -> str:
        return "\n".join(self.lines).rstrip() + "\n"


def log(text: str) -> None:
    """A progress line on stderr, with the time."""
    print(f"[{time.strftime('%H:%M:%S')}] {PROG}: {text}", file=sys.stderr, flush=True)


__all__ = ["PROG", "Report", "log"]
