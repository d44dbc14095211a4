"""Pairing of colour frames with a measured depth stream by stamp (an RGB-D camera's aligned depth). ROS-free."""

from __future__ import annotations

from collections import deque

import numpy as np

DEPTH_MATCH_S = 0.005  # s: an aligned depth image carries its colour image's stamp; this allows clock jitter


class DepthPairing:
    """The depth images seen last (bounded), looked up by a colour frame's stamp.

    tolerance: largest |stamp difference| (s) of a pair; keep: depth images remembered.
    """

    def __init__(self, tolerance: float = DEPTH_MATCH_S, keep: int = 8) -> None:
        self.tolerance = tolerance
        self._depths: deque[tuple[float, np.ndarray]] = deque(maxlen=keep)
        self.received = 0

    def add(self, stamp: float, depth: np.ndarray) -> None:
        """Remember a decoded depth image (H,W) m stamped ``stamp`` (s)."""
        self._depths.append((float(stamp), depth))
        self.received += 1

    def match(self, stamp: float) -> np.ndarray | None:
        """The depth image nearest to ``stamp`` within the tolerance, or None."""
        best = min(self._depths, key=lambda d: abs(d[0] - stamp), default=None)
        if best is None or abs(best[0] - stamp) > self.tolerance:
            return None
        return best[1]


__all__ = ["DEPTH_MATCH_S", "DepthPairing"]
