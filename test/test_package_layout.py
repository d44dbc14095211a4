"""The package's layout (docs/design.md, "Module map"): ``blur_imu_ros/ros/`` holds only what needs ROS packages."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "blur_imu_ros"
ROS_PACKAGES = ("rclpy", "rcl_interfaces", "builtin_interfaces")


def _module_level_imports(path: Path) -> set[str]:
    """Top-level package names a module imports when it is loaded (not inside functions)."""
    names: set[str] = set()
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def _needs_ros(imports: set[str]) -> bool:
    return any(name in ROS_PACKAGES or name.endswith("_msgs") for name in imports)


def test_every_module_of_the_ros_layer_imports_ros_packages() -> None:
    modules = [p for p in sorted((PACKAGE / "ros").glob("*.py")) if p.name != "__init__.py"]
    assert modules
    ros_free = [p.name for p in modules if not _needs_ros(_module_level_imports(p))]
    assert not ros_free, f"ROS-free modules in blur_imu_ros/ros/ (move them to the core package): {ros_free}"


def test_the_core_modules_load_without_ros_packages() -> None:
    core = [p for p in sorted(PACKAGE.rglob("*.py")) if "ros" not in p.relative_to(PACKAGE).parts[:-1]]
    with_ros = [str(p.relative_to(PACKAGE)) for p in core if _needs_ros(_module_level_imports(p))]
    assert not with_ros, f"core modules that import ROS packages at load time: {with_ros}"


def test_importing_the_renderer_the_benchmark_and_the_training_curve_changes_no_process_setting() -> None:
    """OpenCV's threads and matplotlib's backend are set where a process starts (blur-imu-synth, its workers,
    a plot being drawn), never on import: the benchmark's stage timings must run OpenCV as the node does."""
    check = (
        "import cv2, matplotlib; threads, backend = cv2.getNumThreads(), matplotlib.get_backend(); "
        "import blur_imu_ros.synth.render, blur_imu_ros.synth.shards, blur_imu_ros.bench.recordings, "
        "blur_imu_ros.bench.stages, blur_imu_ros.training.curve, blur_imu_ros.replay; "
        "assert (cv2.getNumThreads(), matplotlib.get_backend()) == (threads, backend), "
        "(threads, cv2.getNumThreads(), backend, matplotlib.get_backend())"
    )
    env = {**os.environ, "MPLBACKEND": "svg"}  # a backend other than the Agg that the plots select
    done = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
