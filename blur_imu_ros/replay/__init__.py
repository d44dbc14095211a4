"""``blur-imu-replay``: run the node's pipeline over a recorded bag, offline (docs/design.md, "Offline replay").

Reads the images (header.stamp, not the recording time), camera_info and optional ground truth of a
ROS 2 (sqlite3, mcap, bare .db3/.mcap) or ROS 1 bag; takes every frame through the node's intake
(:class:`~blur_imu_ros.intake.Intake`: the same checks and rejection reasons) and the same
:class:`~blur_imu_ros.pipeline.VisualImu` as the node with the node's parameter file; writes the node's
output topics (built by :func:`~blur_imu_ros.messages.build_messages`, as the node does) to a new ROS 2 bag,
one CSV row per estimate, and a report folder (metrics.json, timeseries.png, error_cdf.png, summary.md).

The input is opened read-only. Ctrl-C stops after the current frame and still closes the output bag and
writes the CSV and metrics of the part processed (exit code 130); a bag damaged part-way gives one error
line naming the message where reading failed, after the same clean-up (exit code 1).

Modules: :mod:`.options` (what to do), :mod:`.params` (the parameter file), :mod:`.run` (``replay()``),
:mod:`.loop` (the pass over the bag), :mod:`.outputs` (CSV and output bag), :mod:`.metrics` (metrics.json),
:mod:`.interrupt` (Ctrl-C), :mod:`.cli` (the command line).
"""

from .cli import build_parser, main
from .loop import ReplayObserver
from .options import ReplayError, ReplayOptions
from .outputs import CSV_COLUMNS, OUTPUT_TOPICS
from .params import default_params_path, load_node_parameters, node_settings
from .run import ReplayResult, replay

__all__ = [
    "CSV_COLUMNS",
    "OUTPUT_TOPICS",
    "ReplayError",
    "ReplayObserver",
    "ReplayOptions",
    "ReplayResult",
    "build_parser",
    "default_params_path",
    "load_node_parameters",
    "main",
    "node_settings",
    "replay",
]
