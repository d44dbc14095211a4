"""Direction of time of a blurred frame's flow from its neighbours (paper Sec. 4.3).

Blur fixes the flow only up to sign. With the frame interval dt (shutter start to shutter start)
and the exposure time tau, the scene moves by about F' = (dt / tau) F from one frame to the next.
Warping the frame by +F' should reproduce the next frame and by -F' the previous one when F runs
forward in time (shutter open -> close); the photometric L1 error of both hypotheses decides.
The caller picks the mode (three_frame / previous_only / none) by the neighbours it passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np


@dataclass(frozen=True)
class DirectionCheck:
    """Outcome of the direction test for one frame."""

    sign: int  # +1: the flow as given runs forward in time (shutter open -> close); -1: reversed
    margin: float  # (e_bw - e_fw) / (e_bw + e_fw); > 0 favours +1; 0.0 when no neighbour
    error_forward: float  # e_fw, mean absolute gray error (gray levels); NaN when no neighbour
    error_backward: float  # e_bw, same units; NaN when no neighbour
    ambiguous: bool  # |margin| < threshold or no neighbour: sign is then prior_sign (or +1)


def gray_small(rgb_or_gray: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Float32 gray copy (h,w) = shape of an RGB (H,W,3) or gray (H,W) image, area-resized.

    Gray levels keep the input's scale (0..255 for uint8). This is the small copy kept per frame
    for the direction check.
    """
    img = np.asarray(rgb_or_gray)
    h, w = (int(s) for s in shape)
    if h < 2 or w < 2:
        raise ValueError(f"gray_small shape {shape} must be at least (2, 2) (height, width)")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3 and img.shape[2] == 3:
        if img.dtype not in (np.uint8, np.uint16, np.float32):
            img = img.astype(np.float32)
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    elif img.ndim != 2:
        raise ValueError(f"expected an RGB (H,W,3) or gray (H,W) image, got shape {img.shape}")
    if img.size == 0:
        raise ValueError("gray_small got an empty image")
    return cv2.resize(img.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)


@lru_cache(maxsize=8)
def _pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates (u, v), float32 (h,w), read-only."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    u.setflags(write=False)
    v.setflags(write=False)
    return u, v


def _warp(frame: np.ndarray, flow: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The frame moved along scale * flow (backward map I'(p) = I(p - scale F(p))) and the uint8
    mask (255) of the pixels whose source lies inside the frame."""
    h, w = frame.shape
    u, v = _pixel_grid(h, w)
    map_x = cv2.scaleAdd(flow[0], -scale, u)
    map_y = cv2.scaleAdd(flow[1], -scale, v)
    inside = cv2.bitwise_and(cv2.inRange(map_x, 0.0, w - 1.0), cv2.inRange(map_y, 0.0, h - 1.0))
    warped = cv2.remap(frame, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return warped, inside


def _check_image(name: str, image: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    image = np.asarray(image)
    if image.shape != shape:
        raise ValueError(f"{name} has shape {image.shape}, expected {shape}: give gray images at one resolution")
    return np.ascontiguousarray(image, dtype=np.float32)


def _check_interval(name: str, dt: float | None) -> float:
    if dt is None or not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"{name}={dt!r}: give the shutter-start interval to that neighbour in seconds (> 0)")
    return float(dt)


def resolve_direction(
    frame: np.ndarray,
    flow: np.ndarray,
    exposure_time: float,
    *,
    previous: np.ndarray | None = None,
    dt_previous: float | None = None,
    following: np.ndarray | None = None,
    dt_following: float | None = None,
    threshold: float = 0.02,
    prior_sign: int | None = None,
) -> DirectionCheck:
    """Decide whether `flow` (2,h,w, px, one sign for the field) runs forward in time.

    frame, previous, following: float32 gray images (h,w) at the flow's resolution; dt_*: shutter
    start intervals to the neighbours (s); exposure_time: tau (s). e_fw = P(next, warp(+F')) +
    P(prev, warp(-F')), e_bw = P(next, warp(-F')) + P(prev, warp(+F')), each P the mean absolute
    difference over the pixels valid in both warps; a neighbour that is not given drops its term.
    """
    frame = np.asarray(frame)
    if frame.ndim != 2:
        raise ValueError(f"frame must be a gray (h,w) image, got shape {frame.shape}")
    frame = _check_image("frame", frame, frame.shape)
    flow = np.asarray(flow)
    if flow.shape != (2, *frame.shape):
        raise ValueError(f"flow has shape {flow.shape}, expected (2, {frame.shape[0]}, {frame.shape[1]}) like frame")
    flow = np.ascontiguousarray(flow, dtype=np.float32)
    if not (math.isfinite(exposure_time) and exposure_time > 0):
        raise ValueError(f"exposure_time={exposure_time!r}: give the shutter open time in seconds (> 0)")
    if not (math.isfinite(threshold) and 0 <= threshold < 1):
        raise ValueError(f"threshold={threshold!r} must be in [0, 1)")
    if prior_sign not in (None, 1, -1):
        raise ValueError(f"prior_sign={prior_sign!r} must be +1, -1 or None")

    # (neighbour, extrapolation factor dt/tau, +1 when the forward hypothesis warps it by +F').
    terms = []
    if following is not None:
        dt = _check_interval("dt_following", dt_following)
        terms.append((_check_image("following", following, frame.shape), dt / exposure_time, 1))
    if previous is not None:
        dt = _check_interval("dt_previous", dt_previous)
        terms.append((_check_image("previous", previous, frame.shape), dt / exposure_time, -1))

    e_fw = e_bw = 0.0
    measured = False
    warps: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    for neighbour, factor, forward_side in terms:
        for s in (factor, -factor):
            if s not in warps:
                warps[s] = _warp(frame, flow, s)
        (w_plus, in_plus), (w_minus, in_minus) = warps[factor], warps[-factor]
        both = cv2.bitwise_and(in_plus, in_minus)
        if cv2.countNonZero(both) == 0:
            continue
        err_plus = cv2.mean(cv2.absdiff(neighbour, w_plus), mask=both)[0]
        err_minus = cv2.mean(cv2.absdiff(neighbour, w_minus), mask=both)[0]
        if forward_side > 0:
            e_fw, e_bw = e_fw + err_plus, e_bw + err_minus
        else:
            e_fw, e_bw = e_fw + err_minus, e_bw + err_plus
        measured = True

    if not measured:
        margin, e_fw, e_bw = 0.0, math.nan, math.nan
    else:
        total = e_fw + e_bw
        margin = (e_bw - e_fw) / total if total > 0 else 0.0
    ambiguous = not measured or abs(margin) < threshold
    decided = 1 if margin > 0 else -1
    sign = (1 if prior_sign is None else prior_sign) if ambiguous else decided
    return DirectionCheck(sign=sign, margin=float(margin), error_forward=e_fw, error_backward=e_bw, ambiguous=ambiguous)


__all__ = ["DirectionCheck", "gray_small", "resolve_direction"]
