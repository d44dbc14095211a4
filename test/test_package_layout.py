"""The package's layout (docs/design.md, "Module map"): ``blur_imu_ros/ros/`` holds only what needs ROS packages."""

from __future__ import annotations

import ast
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
