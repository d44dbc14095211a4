"""What the replay writes per estimate: a CSV row and the node's output topics in a new ROS 2 bag."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..bagio import EXPOSURE_TIME_KEY, InputBag, OutputBag, check_output_path, jazzy_typestore
from ..messages import build_messages, rosbags_types
from ..pipeline import Estimate
from ..report import CDF_FILE, METRICS_FILE, SUMMARY_FILE, TIMESERIES_FILE
from .options import ReplayError, ReplayOptions

OUTPUT_TOPICS = {
    "imu": ("/imu/data_raw", "sensor_msgs/msg/Imu"),
    "twist": ("/twist", "geometry_msgs/msg/TwistStamped"),
    "twist_with_covariance": ("/twist_with_covariance", "geometry_msgs/msg/TwistWithCovarianceStamped"),
}
CSV_COLUMNS = (
    "stamp",
    "image_stamp",
    "frame_index",
    "angular_x",
    "angular_y",
    "angular_z",
    "linear_x",
    "linear_y",
    "linear_z",
    "var_linear_x",
    "var_linear_y",
    "var_linear_z",
    "var_angular_x",
    "var_angular_y",
    "var_angular_z",
    "ambiguous",
    "direction_margin",
    "residual_rms",
    "mode",
)
"""CSV header: stamps in s (mid-exposure, and the image's), velocities in rad/s and m/s in the output frame,
covariance diagonal in (m/s)^2 and (rad/s)^2, direction margin (> 0 favours the reported sign), solver
residual in px, what the estimate was solved from (two_neighbours, one_neighbour, blur). Deterministic:
replaying a bag twice gives the same file (timings are in metrics.json)."""


@dataclass
class EstimateRow:
    """One estimate as written: velocities in the output frame, stamps in s."""

    stamp: float
    image_stamp: float
    frame_index: int
    angular: np.ndarray
    linear: np.ndarray
    covariance: np.ndarray  # (6,6) ROS order
    ambiguous: bool
    margin: float
    residual_rms: float
    inference_s: float
    solve_s: float
    mode: str

    def csv_values(self) -> list[str]:
        var = np.diag(self.covariance)
        values = [self.stamp, self.image_stamp, self.frame_index, *self.angular, *self.linear, *var]
        return [repr(float(v)) if not isinstance(v, int) else str(v) for v in values] + [
            str(int(self.ambiguous)),
            repr(float(self.margin)),
            repr(float(self.residual_rms)),
            self.mode,
        ]


def check_outputs(opt: ReplayOptions) -> None:
    """Refuse unusable output paths before anything is read or written."""
    for path, what, is_bag in ((opt.output, "output bag", True), (opt.csv, "CSV", False)):
        if path is not None:
            check_output_path(path, [opt.input], overwrite=opt.overwrite, what=what, is_bag=is_bag)
    if opt.report is None:
        return
    folder = opt.report
    resolved, src = folder.expanduser().resolve(), opt.input.expanduser().resolve()
    if resolved == src or src in resolved.parents:
        raise ReplayError(f"--report {folder} is inside the input bag {opt.input}; choose another folder")
    if folder.exists() and not folder.is_dir():
        raise ReplayError(f"--report {folder} exists and is not a folder; choose another path")
    existing = [n for n in (METRICS_FILE, TIMESERIES_FILE, CDF_FILE, SUMMARY_FILE) if (folder / n).exists()]
    if existing and not opt.overwrite:
        raise ReplayError(f"--report {folder} already holds {', '.join(existing)}; pass --overwrite to replace them")


class EstimateWriter:
    """The CSV (``--csv``) and the output bag (``--output``) of a replay; either may be absent."""

    def __init__(self, opt: ReplayOptions, bag: InputBag, tau: float, selected: Sequence[Any]) -> None:
        self.bag: OutputBag | None = None
        self._csv_file: Any = None
        self._csv: Any = None
        if opt.output is not None:
            self.bag = OutputBag(
                opt.output,
                opt.storage,
                custom_data={EXPOSURE_TIME_KEY: repr(tau), "blur_imu_ros.replay_input": str(opt.input)},
            )
            for topic, msgtype in OUTPUT_TOPICS.values():
                self.bag.add_topic(topic, msgtype)
            if opt.copy_input:
                self.bag.add_copies(bag, selected)
        self.types = rosbags_types(self.bag.typestore if self.bag else jazzy_typestore())
        if opt.csv is not None:
            opt.csv.parent.mkdir(parents=True, exist_ok=True)
            self._csv_file = opt.csv.open("w", newline="")
            self._csv = csv.writer(self._csv_file)
            self._csv.writerow(CSV_COLUMNS)

    def copy(self, message: Any) -> None:
        """An input message, copied unchanged into the output bag (``--copy-input``)."""
        if self.bag is not None:
            self.bag.copy(message)

    def write(self, row: EstimateRow, estimate: Estimate, frame_id: str, rotation: np.ndarray) -> None:
        if self._csv is not None:
            self._csv.writerow(row.csv_values())
            self._csv_file.flush()
        if self.bag is not None:
            msgs = build_messages(self.types, estimate, frame_id, rotation)
            ns = round(estimate.stamp * 1e9)
            self.bag.write(OUTPUT_TOPICS["imu"][0], msgs.imu, ns)
            self.bag.write(OUTPUT_TOPICS["twist"][0], msgs.twist, ns)
            self.bag.write(OUTPUT_TOPICS["twist_with_covariance"][0], msgs.twist_with_covariance, ns)

    def close(self) -> None:
        try:
            if self._csv_file is not None:
                self._csv_file.close()
        finally:
            if self.bag is not None:
                self.bag.close()


__all__ = ["CSV_COLUMNS", "OUTPUT_TOPICS", "EstimateRow", "EstimateWriter", "check_outputs"]
