"""What ``blur-imu-replay`` is asked to do: :class:`ReplayOptions`, its error and its exit codes."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

PROG = "blur-imu-replay"
DEFAULT_CAMERA_INFO_TOPIC = "/camera/camera_info"
EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130


class ReplayError(RuntimeError):
    """A replay that cannot start or go on; the message says what to do."""


@dataclass
class ReplayOptions:
    """What to replay and where to write (the command line, see ``blur-imu-replay --help``)."""

    input: Path
    image_topic: str
    camera_info_topic: str | None = None  # None: /camera/camera_info when the bag has it
    exposure_time: float | None = None  # s; None: the one recorded with the bag
    params: Path | None = None
    output: Path | None = None
    storage: str = "sqlite3"
    csv: Path | None = None
    report: Path | None = None
    gt_imu_topic: str | None = None
    gt_twist_topic: str | None = None
    gt_rotation: list[float] = field(default_factory=list)
    gt_time_offset: float = 0.0  # s, added to GT stamps
    gt_max_gap: float = 0.2  # s
    copy_input: bool = False
    start: float = 0.0  # s after the bag's first message (recording time)
    duration: float | None = None  # s
    overwrite: bool = False
    model: Path | None = None
    num_threads: int | None = None
    progress: bool = True
    estimator: str | None = None  # None: the params file's
    depth_topic: str | None = None  # measured depth (16UC1 mm or 32FC1 m) registered to the image


__all__ = [
    "DEFAULT_CAMERA_INFO_TOPIC",
    "EXIT_FAILED",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "PROG",
    "ReplayError",
    "ReplayOptions",
]
