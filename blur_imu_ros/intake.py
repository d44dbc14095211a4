"""The one frame intake of the node and the replay: image, depth and camera_info messages in, prepared frames out.

Decode, size limit, header stamp guard, intrinsics and lens distortion, depth pairing, then
:meth:`VisualImu.prepare`. ROS-free: it reads only message fields (``header.stamp.sec/nanosec``,
``header.frame_id``, the Image / CompressedImage / CameraInfo fields, ROS 1 CameraInfo's ``K D P`` too), so
rclpy messages, rosbags messages and plain objects all work. Every frame it does not hand on raises
:class:`~.inputs.InputError` with one of :data:`~.inputs.REASONS`; warnings that do not stop a frame go to
``warn(key, text)``, which the caller throttles per key.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from . import inputs
from .bagio import stamp_seconds
from .decoding import (
    SUPPORTED_ENCODINGS,
    ImageDecodeError,
    ImageTooLargeError,
    decode_compressed,
    decode_depth,
    decode_image,
)
from .depth_pairing import DepthPairing
from .inputs import InputError, IntrinsicsSource, StampGuard, check_pixel_count
from .parameters import NodeSettings, settings_from
from .pipeline import VisualImu
from .worker import Submission

COMPRESSION_RATIO_LIMIT = 3  # bytes per pixel: no jpeg/png of max_image_pixels is larger than the raw RGB image


class Intake:
    """Decode, check and prepare each image; hold the first image until the first camera_info comes.

    ``settings`` is replaced whole on a parameter change (:meth:`check_settings` validates new values).
    """

    def __init__(
        self,
        vimu: VisualImu,
        settings: NodeSettings,
        warn: Callable[[str, str], None],
        camera_info_topic: str = "camera_info",
    ) -> None:
        self.vimu = vimu
        self.settings = settings
        self.warn = warn
        self.intrinsics = IntrinsicsSource(camera_info_topic)
        self.stamps = StampGuard()
        self._early: tuple[np.ndarray, Any] | None = None  # (rgb, message) of an image before the first camera_info
        self.depths = DepthPairing()
        self.frames_with_depth = 0
        self._told: set[str] = set()

    def check_settings(self, values: Mapping[str, Any]) -> NodeSettings:
        """The settings of a complete set of parameter values, validated for this model too; nothing changes.

        ValueError names the parameter. The caller makes them current by assigning :attr:`settings`.
        """
        settings = settings_from(values)
        self.vimu.check_config(settings.config)
        return settings

    def image(self, msg: Any) -> Submission | None:
        """A sensor_msgs/Image; the Submission to hand on, or None while it waits for camera_info."""
        return self.accept(self.raw_rgb(msg), msg)

    def compressed(self, msg: Any) -> Submission | None:
        """A sensor_msgs/CompressedImage (jpeg/png); as :meth:`image`."""
        return self.accept(self.compressed_rgb(msg), msg)

    def raw_rgb(self, msg: Any) -> np.ndarray:
        """The (H,W,3) RGB image of a sensor_msgs/Image, its size checked against max_image_pixels first."""
        check_pixel_count(int(msg.width), int(msg.height), self.settings.max_image_pixels)
        try:
            return decode_image(msg)
        except ImageDecodeError as exc:
            reason = (
                inputs.ENCODING
                if str(msg.encoding) not in SUPPORTED_ENCODINGS
                else inputs.EMPTY
                if int(msg.width) <= 0 or int(msg.height) <= 0
                else inputs.DATA_SIZE
            )
            raise InputError(reason, str(exc)) from None

    def compressed_rgb(self, msg: Any) -> np.ndarray:
        """The (H,W,3) RGB image of a sensor_msgs/CompressedImage, its size checked from its header first."""
        limit = self.settings.max_image_pixels
        size = len(msg.data)
        if size > COMPRESSION_RATIO_LIMIT * limit:
            raise InputError(
                inputs.TOO_LARGE,
                f"compressed image of {size} bytes is larger than an uncompressed "
                f"image of max_image_pixels={limit}; raise max_image_pixels",
            )
        try:
            return decode_compressed(msg, max_pixels=limit)
        except ImageTooLargeError as exc:
            raise InputError(inputs.TOO_LARGE, str(exc)) from None
        except ImageDecodeError as exc:
            raise InputError(inputs.EMPTY if size == 0 else inputs.DECODE, str(exc)) from None

    def depth(self, msg: Any) -> None:
        """A measured depth sensor_msgs/Image (16UC1 mm or 32FC1 m) registered to the colour image: kept for the
        colour frame of the same stamp (an aligned depth topic arrives with, or just before, its image)."""
        try:
            self.depths.add(stamp_seconds(msg), decode_depth(msg))
        except ImageDecodeError as exc:
            raise InputError(inputs.DEPTH, f"depth image: {exc}") from None

    def camera_info(self, msg: Any) -> Submission | None:
        """A sensor_msgs/CameraInfo (K, size, distortion, P); returns the held first image once it can go on."""
        notice = self.intrinsics.update(
            _values(msg, "k"),
            int(msg.width),
            int(msg.height),
            self.settings.fallback,
            str(msg.distortion_model),
            _values(msg, "d"),
            _values(msg, "p"),
        )
        if notice:
            self.warn("camera_info_uncalibrated", notice)
        early, self._early = self._early, None
        return None if early is None else self.accept(*early)

    def accept(self, rgb: np.ndarray, msg: Any) -> Submission | None:
        """Check and prepare the decoded (H,W,3) RGB image of ``msg``; InputError when it is skipped, None while
        the first image waits for the first camera_info."""
        s = self.settings
        stamp = stamp_seconds(msg)
        verdict = self.stamps.check(stamp, s.config.max_frame_gap)
        height, width = rgb.shape[:2]
        try:
            intrinsics = self.intrinsics.for_image(width, height, s.fallback, s.input_rectified)
            lens = self.intrinsics.lens(s.input_rectified)
        except InputError as exc:
            if exc.reason != inputs.NO_INTRINSICS or self.intrinsics.latest is not None:
                raise
            # Drivers publish an image before its camera_info: the first image waits for the first camera_info.
            early, self._early = self._early, (rgb, msg)
            if early is not None:
                raise
            return None
        depth = self.depths.match(stamp) if self.depths.received else None
        if depth is not None and depth.shape != rgb.shape[:2]:
            self.warn(
                "depth_size",
                f"depth image {depth.shape[1]}x{depth.shape[0]} does not match the colour image "
                f"{width}x{height}: not used; remap depth to the depth image registered to the colour camera",
            )
            depth = None
        try:
            frame = self.vimu.prepare(rgb, stamp, intrinsics, lens, depth)
        except ValueError as exc:
            raise InputError(inputs.BAD_IMAGE, str(exc)) from None
        self.frames_with_depth += depth is not None
        self.stamps.accept(stamp)
        if verdict.new_stream:
            self.warn("new_stream", f"{verdict.new_stream}; starting a new stream")
        overlap = verdict.overlap_warning(s.config.exposure_time)
        if overlap:
            self.warn("exposure_overlap", overlap)
        frame_id = s.frame_id or str(msg.header.frame_id)
        if not frame_id and "frame_id" not in self._told:
            self._told.add("frame_id")
            self.warn(
                "frame_id",
                "images carry no frame_id and the frame_id parameter is empty: the outputs have no "
                "frame; set frame_id to the camera's optical frame",
            )
        return Submission(frame, frame_id, verdict.new_stream)


def _values(msg: Any, name: str) -> list[float]:
    """A CameraInfo array field (``k``, ``d``, ``p``; ROS 1 bags spell them ``K``, ``D``, ``P``) as floats."""
    values = getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())
    return [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]


__all__ = ["COMPRESSION_RATIO_LIMIT", "Intake"]
