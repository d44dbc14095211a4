"""Rolling shutter: when each row of a frame was exposed.

A rolling-shutter sensor starts row r's exposure ``readout_time * r / height`` after row 0's (r = 0 at the
top, height = the raw image's row count); every row is exposed for the same exposure time. The pipeline
stamps a frame's estimate at the middle of the middle row's exposure (row height / 2), so row r's
mid-exposure lies ``readout_time * (r / height - 1/2)`` from that stamp. readout_time = 0 is a global
shutter. ROS-free.

The value for a sensor is its line time (the row period, from the datasheet or the driver's timing
registers) times the number of rows read out (the active rows of the mode in use, not the full array
when the driver crops or bins).
"""

from __future__ import annotations

import numpy as np

from .preprocess import crop_to_aspect
from .undistort import UndistortMap


def raw_row_offsets(readout_time: float, raw_rows: np.ndarray, raw_height: int) -> np.ndarray:
    """Mid-exposure time (s) of raw-image rows `raw_rows` (px, fractional allowed) minus the middle row's."""
    return readout_time * (np.asarray(raw_rows, np.float64) / raw_height - 0.5)


def network_row_offsets(
    readout_time: float,
    raw_height: int,
    pinhole_shape: tuple[int, int],
    input_shape: tuple[int, int],
    undistort: UndistortMap | None = None,
    column: float | None = None,
) -> np.ndarray:
    """(H,) mid-exposure time (s) of each row of the network input minus the frame's (the middle row's).

    raw_height: rows of the camera image; pinhole_shape: (height, width) of the image that is cropped and
    resized to the network input (the camera image itself, or its undistorted pinhole image made by
    `undistort`); input_shape: (H, W) of the network input (preprocess.crop_resize: centre crop to its
    aspect, resize). A pinhole row of a distorted camera samples several raw rows: they are taken at pinhole
    column `column` (px; default the principal point's), exact there and to first order nearby. Zeros when
    readout_time = 0.
    """
    out_h, out_w = input_shape
    if readout_time == 0:
        return np.zeros(out_h)
    y0, _, h, _ = crop_to_aspect(*pinhole_shape, out_h, out_w)
    rows = y0 + (np.arange(out_h) + 0.5) * (h / out_h) - 0.5  # pinhole-image rows of the input's rows
    if undistort is not None:
        rows = undistort.source_rows(rows, undistort.intrinsics.cx if column is None else column)
    return raw_row_offsets(readout_time, rows, raw_height)


__all__ = ["network_row_offsets", "raw_row_offsets"]
