"""The oracle: ground-truth flow and depth of a recorded synthetic sequence through the core solver.

It bounds what any flow/depth model can reach on a recording: the remaining error comes from the
solver's assumptions alone (rigid scene, motion over the exposure vs velocity at mid-exposure).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.undistort import Distortion

from .bags import SEQUENCE_FILE
from .render import SynthConfig
from .sequence import Sequence, render_sequence
from .textures import TextureConfig


def sequence_file(bag: str | Path) -> Path:
    """sequence.yaml of a recording: inside a rosbag2 directory, <stem>.sequence.yaml beside a .bag file."""
    p = Path(bag)
    return p.with_name(f"{p.stem}.{SEQUENCE_FILE}") if p.suffix == ".bag" else p / SEQUENCE_FILE


def rerender(bag: str | Path) -> tuple[Sequence, dict]:
    """Render a recording again from its sequence.yaml (same seed, preset, camera, exposure)."""
    path = sequence_file(bag)
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: only recordings made by blur-imu-synth can be re-rendered")
    info = yaml.safe_load(path.read_text())
    k = info["intrinsics"]
    lens = info.get("distortion")  # recordings made before lenses and rolling shutters have neither key
    recorded = info.get("textures") or {}  # recordings made before texture folders: the default textures
    textures = TextureConfig(**{**recorded, "photo_dirs": tuple(recorded.get("photo_dirs", ()))})
    seq = render_sequence(
        info["seed"], SynthConfig(height=info["height"], width=info["width"], textures=textures),
        info["num_frames"], info["fps"], info["preset"], info["exposure_time"],
        Intrinsics(k["fx"], k["fy"], k["cx"], k["cy"]), info["start_ns"],
        None if lens is None else Distortion(lens["model"], tuple(lens["coefficients"])),
        info.get("readout_time", 0.0),
    )  # fmt: skip
    return seq, info


@dataclass
class OracleResult:
    """Per-frame oracle estimates and ground truth (N,3), rad/s and m/s, camera optical frame."""

    angular: np.ndarray
    linear: np.ndarray
    angular_gt: np.ndarray
    linear_gt: np.ndarray

    def rmse(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-axis RMSE (angular rad/s, linear m/s)."""
        return (np.sqrt(np.mean((self.angular - self.angular_gt) ** 2, axis=0)),
                np.sqrt(np.mean((self.linear - self.linear_gt) ** 2, axis=0)))  # fmt: skip


def oracle(seq: Sequence) -> OracleResult:
    """Solve every frame's GT flow + GT depth with blur_imu_ros.solver.solve_motion_field."""
    from blur_imu_ros.solver import solve_motion_field

    w, v, wg, vg = [], [], [], []
    for frame in seq.frames:
        s = frame.sample
        if s.exposure_time <= 0:
            raise ValueError("sharp frames (exposure 0) carry no motion: the oracle needs exposure_time > 0")
        fit = solve_motion_field(s.flow_fw, s.depth, s.intrinsics, valid=s.valid)
        w.append(fit.rotation / s.exposure_time)
        v.append(fit.translation / s.exposure_time)
        wg.append(s.angular_velocity)
        vg.append(s.linear_velocity)
    return OracleResult(np.array(w), np.array(v), np.array(wg), np.array(vg))
