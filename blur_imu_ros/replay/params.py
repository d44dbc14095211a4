"""The node's settings from a ROS 2 parameter file, for the replay (and the demo and blur-imu-adapt)."""

from __future__ import annotations

import logging
import sys
from contextlib import suppress
from pathlib import Path
from typing import Any

import yaml

from ..parameters import NODE_NAME, SPECS, NodeSettings, defaults, settings_from
from .options import PROG, ReplayError

LOG = logging.getLogger("blur_imu_ros")


def load_node_parameters(path: str | Path, node_name: str = NODE_NAME) -> dict[str, Any]:
    """The ``ros__parameters`` of ``node_name`` in a ROS 2 parameter file (``/**`` entries first, then the
    node's own, nested mappings flattened to dotted names)."""
    path = Path(path).expanduser()
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ReplayError(f"cannot read parameter file {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ReplayError(f"parameter file {path} is not a ROS 2 parameter file (a mapping of node names)")
    found: dict[str, Any] = {}
    matched = False
    for key in sorted(data, key=lambda k: 0 if str(k) == "/**" else 1):
        name = str(key).rstrip("/")
        if name == "/**" or name.split("/")[-1] == node_name:
            entry = data[key] or {}
            params = entry.get("ros__parameters") if isinstance(entry, dict) else None
            if not isinstance(params, dict):
                raise ReplayError(f"parameter file {path}: entry {key!r} has no ros__parameters mapping")
            found.update(_flatten(params))
            matched = True
    if not matched:
        names = ", ".join(map(str, data))
        raise ReplayError(f"parameter file {path} has no entry for node {node_name} (found: {names})")
    return found


def _flatten(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def node_settings(path: Path | None) -> NodeSettings:
    """The node's validated settings from a parameter file (the node's defaults for what it leaves out)."""
    values = defaults()
    if path is not None:
        given = load_node_parameters(path)
        unknown = sorted(set(given) - set(SPECS))
        if unknown:
            LOG.warning("%s: %s in %s are not %s parameters; ignored", PROG, ", ".join(unknown), path, NODE_NAME)
        values.update({k: v for k, v in given.items() if k in SPECS})
    try:
        return settings_from(values)
    except ValueError as exc:
        raise ReplayError(f"parameter file {path}: {exc}") from None


def default_params_path() -> Path | None:
    """config/params.yaml of the installed package (ament index, sys.prefix) or the source tree, if present."""
    candidates = []
    with suppress(ImportError, LookupError, OSError):
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("blur_imu_ros")) / "config" / "params.yaml")
    candidates.append(Path(sys.prefix) / "share" / "blur_imu_ros" / "config" / "params.yaml")
    candidates.append(Path(__file__).resolve().parents[2] / "config" / "params.yaml")
    return next((p for p in candidates if p.is_file()), None)


__all__ = ["default_params_path", "load_node_parameters", "node_settings"]
