"""Ctrl-C during a replay: stop after the current frame, so the outputs are closed and the report written."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


class Interrupt:
    """SIGINT -> stop after the current frame; a second SIGINT raises KeyboardInterrupt as usual."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True


@contextmanager
def sigint_stops(flag: Interrupt) -> Iterator[None]:
    """``flag`` handles SIGINT inside the block (on the main thread only); the previous handler afterwards."""
    try:
        previous = signal.signal(signal.SIGINT, flag)
    except ValueError:  # not the main thread: no handler, Ctrl-C behaves as usual
        previous = None
    try:
        yield
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


__all__ = ["Interrupt", "sigint_stops"]
