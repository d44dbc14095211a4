"""Checks on the node's inputs before a frame enters the pipeline: intrinsics, image size and stamps.

Each problem is an :class:`InputError` with a short ``reason`` key (the diagnostics counter) and a message
that says what to do. ROS-free: the node passes plain values out of its messages.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from .intrinsics import Intrinsics
from .parameters import FallbackIntrinsics
from .solver import TooFewPointsError
from .undistort import Distortion, parse_distortion

# reason keys of rejected frames (diagnostics counters)
TOO_LARGE = "too_large"
ENCODING = "unsupported_encoding"
EMPTY = "empty_image"
DATA_SIZE = "data_size"
DECODE = "decode_failed"
CAMERA_INFO_SIZE = "camera_info_size"
BAD_INTRINSICS = "bad_intrinsics"
NO_INTRINSICS = "no_intrinsics"
STAMP_REPEAT = "stamp_repeated"
STAMP_BACK = "stamp_backwards"
BAD_IMAGE = "bad_image"
MODEL_OUTPUT = "model_output"  # NaN / Inf (or otherwise unusable) flow or depth
FEW_POINTS = "too_few_points"  # fewer than MIN_POINTS usable flow/depth grid points left for the solve
INFERENCE = "inference_error"  # onnxruntime failed on the frame
DISTORTION = "unsupported_distortion"  # camera_info's distortion model or D cannot be used
DEPTH = "bad_depth"  # a depth image that cannot be decoded (the colour frames go on without it)
FOCAL_RANGE = (0.01, 1000.0)  # plausible focal lengths, in units of the image's larger side

REASONS = (
    DEPTH,
    TOO_LARGE,
    ENCODING,
    EMPTY,
    DATA_SIZE,
    DECODE,
    CAMERA_INFO_SIZE,
    BAD_INTRINSICS,
    NO_INTRINSICS,
    STAMP_REPEAT,
    STAMP_BACK,
    BAD_IMAGE,
    MODEL_OUTPUT,
    FEW_POINTS,
    INFERENCE,
    DISTORTION,
)


class InputError(ValueError):
    """A frame the node skips; ``reason`` is one of REASONS."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def failure_reason(error: Exception) -> str:
    """The reason key of a frame whose network run or solve raised ``error``."""
    if isinstance(error, TooFewPointsError):
        return FEW_POINTS
    return MODEL_OUTPUT if isinstance(error, ValueError) else INFERENCE


def check_pixel_count(width: int, height: int, limit: int) -> None:
    """InputError(TOO_LARGE) when width*height exceeds ``max_image_pixels``."""
    if width * height > limit:
        raise InputError(
            TOO_LARGE,
            f"image of {width}x{height} = {width * height} pixels exceeds max_image_pixels={limit}; "
            "lower the camera resolution (or binning) or raise max_image_pixels",
        )


@dataclass(frozen=True)
class CameraInfo:
    """What the node keeps of the latest sensor_msgs/CameraInfo."""

    k: tuple[float, ...]
    width: int
    height: int
    distortion_model: str = ""
    d: tuple[float, ...] = ()
    p: tuple[float, ...] = ()  # 3x4 projection matrix: the intrinsics of the rectified image

    @property
    def calibrated(self) -> bool:
        return len(self.k) == 9 and self.k[0] != 0

    def rectified_intrinsics(self) -> Intrinsics:
        """Intrinsics of the rectified image (image_proc's image_rect): P's, or K's when P is unset."""
        if len(self.p) == 12 and self.p[0] != 0:
            return Intrinsics(self.p[0], self.p[5], self.p[2], self.p[6])
        return Intrinsics(self.k[0], self.k[4], self.k[2], self.k[5])


class IntrinsicsSource:
    """Intrinsics for each image: the latest calibrated camera_info of the image's size, else fx fy cx cy.

    The camera_info's lens distortion comes with it (:meth:`lens`); with ``rectified`` (image_rect input)
    the intrinsics are the projection matrix P's and there is no distortion to undo.
    """

    def __init__(self, camera_info_topic: str = "camera_info") -> None:
        self.topic = camera_info_topic
        self.latest: CameraInfo | None = None
        self._told_uncalibrated = False
        self._lens: Distortion | None = None
        self._lens_error = ""

    def update(
        self,
        k: Sequence[float],
        width: int,
        height: int,
        fallback: FallbackIntrinsics,
        distortion_model: str = "",
        d: Sequence[float] = (),
        p: Sequence[float] = (),
    ) -> str | None:
        """Store a camera_info; returns a message to log once when it is uncalibrated (K[0] == 0)."""
        info = CameraInfo(
            tuple(float(v) for v in k),
            int(width),
            int(height),
            str(distortion_model),
            tuple(float(v) for v in d),
            tuple(float(v) for v in p),
        )
        if self.latest is None or (info.distortion_model, info.d) != (self.latest.distortion_model, self.latest.d):
            try:
                self._lens, self._lens_error = parse_distortion(info.distortion_model, info.d), ""
            except ValueError as exc:
                self._lens, self._lens_error = None, f"{exc} (camera_info on {self.topic})"
        self.latest = info
        if self.latest.calibrated or self._told_uncalibrated:
            return None
        self._told_uncalibrated = True
        if fallback.is_set:
            return (
                f"camera_info on {self.topic} has K[0] == 0: the camera is uncalibrated; using the fx, fy, cx, "
                "cy parameters instead (calibrate the camera for better estimates)"
            )
        return (
            f"camera_info on {self.topic} has K[0] == 0: the camera is uncalibrated, and the fx, fy parameters "
            "are not set: no output until a calibrated camera_info arrives or fx, fy, cx, cy are set"
        )

    def lens(self, rectified: bool = False) -> Distortion | None:
        """The distortion to undo on images with the latest calibrated camera_info (None: pinhole input).

        InputError(DISTORTION) when camera_info's model or D cannot be used (unless ``rectified``).
        """
        if rectified or self.latest is None or not self.latest.calibrated:
            return None
        if self._lens_error:
            raise InputError(DISTORTION, self._lens_error)
        return self._lens

    def describe_lens(self, rectified: bool = False) -> str:
        """What the node does about lens distortion, for diagnostics."""
        if rectified:
            return "none: input_rectified is set (image_rect; intrinsics from camera_info P)"
        if self.latest is None or not self.latest.calibrated:
            return "none: no calibrated camera_info (pinhole fx/fy/cx/cy parameters)"
        if self._lens_error:
            return f"error: {self._lens_error}"
        if self._lens is None:
            model = self.latest.distortion_model or "unset"
            return f"none: camera_info distortion_model {model} with zero D"
        return f"undistorting: {self._lens.describe()}"

    def for_image(self, width: int, height: int, fallback: FallbackIntrinsics, rectified: bool = False) -> Intrinsics:
        """Validated intrinsics (px) for a width x height image; InputError when there are none usable.

        They are those of the raw image (camera_info K), or of the rectified image (P) with ``rectified``.
        """
        info = self.latest
        if info is not None and info.calibrated:
            if info.width and info.height and (info.width, info.height) != (width, height):
                raise InputError(
                    CAMERA_INFO_SIZE,
                    f"image is {width}x{height} but camera_info on {self.topic} is {info.width}x{info.height}; "
                    "remap camera_info to the one of this image stream (or publish camera_info for this resolution)",
                )
            intrinsics = (
                info.rectified_intrinsics() if rectified else Intrinsics(info.k[0], info.k[4], info.k[2], info.k[5])
            )
            matrix = "P" if rectified else "K = [fx 0 cx; 0 fy cy; 0 0 1]"
            remedy = (
                f"fix the calibration that camera_info on {self.topic} carries ({matrix}, px); the fx, fy, "
                "cx, cy parameters apply only while camera_info is absent or has K[0] == 0"
            )
        elif fallback.is_set:
            intrinsics = fallback.at(width, height)
            remedy = "set the fx, fy, cx, cy parameters to the camera's calibration (px)"
        else:
            cause = "is uncalibrated (K[0] == 0)" if info is not None else "has not arrived"
            raise InputError(
                NO_INTRINSICS,
                f"no intrinsics for the {width}x{height} image: camera_info on {self.topic} {cause} and the fx, fy "
                "parameters are not set; publish a calibrated camera_info or set fx, fy, cx, cy (no output until then)",
            )
        try:
            intrinsics.validate(remedy)
        except ValueError as exc:
            raise InputError(BAD_INTRINSICS, str(exc)) from None
        lo, hi = (ratio * max(width, height) for ratio in FOCAL_RANGE)
        if not (lo <= min(intrinsics.fx, intrinsics.fy) and max(intrinsics.fx, intrinsics.fy) <= hi):
            raise InputError(
                BAD_INTRINSICS,
                f"focal length fx={intrinsics.fx}, fy={intrinsics.fy} px is implausible for a {width}x{height} "
                f"image (a lens gives {lo:g} to {hi:g} px); {remedy}",
            )
        if not (-width <= intrinsics.cx <= 2 * width and -height <= intrinsics.cy <= 2 * height):
            raise InputError(
                BAD_INTRINSICS,
                f"principal point cx={intrinsics.cx}, cy={intrinsics.cy} is far outside the {width}x{height} image; "
                f"{remedy}",
            )
        return intrinsics


@dataclass(frozen=True)
class StampVerdict:
    """Outcome of the stamp check of an acceptable frame.

    ``new_stream`` is the reason a stream starts, or ''; ``interval`` the time since the last accepted
    frame (s), None for the first frame of a stream.
    """

    new_stream: str
    interval: float | None = None

    def overlap_warning(self, exposure_time: float) -> str:
        """A warning when frames come closer together than one exposure (s) lasts, else ''."""
        if self.interval is None or self.interval >= exposure_time:
            return ""
        return (
            f"image stamps {self.interval * 1e3:.3f} ms apart are closer than exposure_time "
            f"{exposure_time * 1e3:.3f} ms, which a camera cannot do: set exposure_time to the camera's shutter "
            "time (or check the driver's stamps)"
        )


class StampGuard:
    """Orders frames by header stamp against the last accepted one.

    A repeated stamp, or one that goes back by up to ``max_frame_gap`` (out of order), is rejected; a jump
    back further than that (a clock reset, a bag played again) or a gap longer than ``max_frame_gap`` starts
    a new stream.
    """

    def __init__(self) -> None:
        self.last: float | None = None

    def check(self, stamp: float, max_frame_gap: float) -> StampVerdict:
        """Classify ``stamp`` (s); raises InputError for a repeated or backwards stamp. Does not store it."""
        if self.last is None:
            return StampVerdict("")
        dt = stamp - self.last
        if dt == 0:
            raise InputError(
                STAMP_REPEAT,
                f"image stamp {stamp:.9f} s repeats the previous image's; dropped as a "
                "duplicate (does the camera driver stamp each frame?)",
            )
        if dt > max_frame_gap:
            return StampVerdict(f"gap of {dt:.3f} s between image stamps exceeds max_frame_gap {max_frame_gap} s")
        if dt < -max_frame_gap:
            return StampVerdict(f"image stamp jumped back by {-dt:.3f} s (clock reset or bag restarted)")
        if dt < 0:
            raise InputError(
                STAMP_BACK,
                f"image stamp {stamp:.9f} s is {-dt * 1e3:.3f} ms older than the previous "
                "image's; dropped as out of order",
            )
        return StampVerdict("", dt)

    def accept(self, stamp: float) -> None:
        self.last = stamp


__all__ = [
    "REASONS",
    "CameraInfo",
    "InputError",
    "IntrinsicsSource",
    "StampGuard",
    "StampVerdict",
    "check_pixel_count",
    "failure_reason",
]
