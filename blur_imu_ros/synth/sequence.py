"""Continuous camera sequences (video at a fixed frame rate) with per-frame ground truth.

The trajectory is smooth and continues across frames: the position is a bounded sum of
sinusoids around a start point (so the camera stays in the room and clear of objects), the
orientation integrates a body angular velocity that is itself a sum of sinusoids. Frame i's
shutter opens at t_i = i / fps (stamp_ns = start_ns + round(i * 1e9 / fps)) and closes
exposure_time later. Exposure, sensor and auto-exposure gain stay fixed over the sequence.
Every sub-frame is ray cast (no key-frame interpolation), so recordings are exact.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.undistort import Distortion

from .cameras import LensCanvas, render_rolling_exposure
from .render import Sample, SynthConfig, random_intrinsics, render_exposure, sample_from_exposure
from .scene import random_camera_orientation, random_scene
from .sensor import Sensor
from .textures import TextureConfig, texture_atlas
from .trajectory import SinusoidSum, Trajectory

DEFAULT_START_NS = 1_700_000_000_000_000_000  # 2023-11-14T22:13:20Z


@dataclass(frozen=True)
class MotionPreset:
    """Peak per-axis speeds of a sequence's motion: angular (rad/s) and linear (m/s)."""

    angular: float
    linear: float
    frequency: tuple[float, float] = (0.2, 1.5)  # Hz of the sinusoids


PRESETS = {
    "rotation": MotionPreset(angular=3.0, linear=0.03),
    "translation": MotionPreset(angular=0.1, linear=1.2, frequency=(0.4, 1.5)),
    "static": MotionPreset(angular=0.01, linear=0.003, frequency=(0.5, 3.0)),
    "mixed": MotionPreset(angular=1.5, linear=0.5),
    # peaks of 5-10 rad/s per axis: where two-frame tracking of blurred frames breaks
    "violent": MotionPreset(angular=10.0, linear=0.3, frequency=(0.5, 2.0)),
}


@dataclass
class Frame:
    stamp_ns: int  # shutter opening (of the first row), ns since the epoch
    sample: Sample  # image + ground truth of this exposure (of the middle row with a rolling shutter)
    readout_time: float = 0.0  # s, rolling shutter: row r opens readout_time * r / height after row 0

    @property
    def mid_exposure_ns(self) -> int:
        """Middle of the exposure of the middle row (ns): where the ground truth is sampled."""
        return self.stamp_ns + round((self.sample.exposure_time + self.readout_time) * 5e8)


@dataclass
class Sequence:
    frames: list[Frame]
    intrinsics: Intrinsics
    width: int
    height: int
    exposure_time: float  # s
    fps: float
    seed: int
    preset: str
    distortion: Distortion | None = None  # lens of the raw images (None: pinhole)
    readout_time: float = 0.0  # s, rolling shutter (0: global shutter)
    textures: TextureConfig = field(default_factory=TextureConfig)  # what the surfaces were textured with


def _sinusoids(rng: np.random.Generator, peak_speed: float, freq: tuple[float, float], position: bool) -> SinusoidSum:
    """3-axis sum of 3 sinusoids whose derivative (position) or value (velocity) peaks near peak_speed."""
    k = 3
    f = np.exp(rng.uniform(np.log(freq[0]), np.log(freq[1]), k))
    share = rng.dirichlet(np.ones(k), size=3).T  # (k,3): split of each axis' peak between components
    speed = peak_speed * rng.uniform(0.5, 1.0, 3) * share
    amp = speed / (2 * np.pi * f[:, None]) if position else speed
    phase = rng.uniform(0, 2 * np.pi, (k, 3))
    return SinusoidSum(np.zeros(3), amp * rng.choice([-1.0, 1.0], (k, 3)), f, phase)


def sequence_motion(
    rng: np.random.Generator, preset: MotionPreset, duration: float
) -> tuple[SinusoidSum, SinusoidSum, float]:
    """Body angular velocity (rad/s) and world position offsets (m) for `preset`, and the largest
    distance (m) the camera gets from its start point within `duration` (s)."""
    omega = _sinusoids(rng, preset.angular, preset.frequency, position=False)
    pos = _sinusoids(rng, preset.linear, preset.frequency, position=True)
    t = np.linspace(0.0, duration, max(2, int(duration * 200)))
    radius = float(np.max(np.linalg.norm(pos.value(t) - pos.value(t[:1]), axis=1)))
    return omega, pos, radius


def render_sequence(
    seed: int,
    config: SynthConfig | None = None,
    num_frames: int = 15,
    fps: float = 30.0,
    preset: str = "mixed",
    exposure_time: float | None = None,
    intrinsics: Intrinsics | None = None,
    start_ns: int = DEFAULT_START_NS,
    distortion: Distortion | None = None,
    readout_time: float = 0.0,
) -> Sequence:
    """Render num_frames blurred frames of one camera moving through one scene; deterministic per seed.

    config gives the image size (height, width), the sub-frame rule and the sensor ranges;
    intrinsics default to random ones as for training samples, exposure_time (s) to a random
    value in config.exposure_range. distortion: the images are those of this lens with camera
    matrix `intrinsics` (synth.cameras.LensCanvas); readout_time (s): a rolling shutter whose row r
    opens readout_time * r / height after row 0. The scene, motion and sensor stay those of the
    same seed without them.
    """
    cfg = config or SynthConfig()
    cfg.validate()
    if preset not in PRESETS:
        raise ValueError(f"unknown motion preset {preset!r}; use one of {', '.join(PRESETS)}")
    if not 1.0 <= fps <= 1000.0:
        raise ValueError(f"fps {fps} out of range; use a frame rate between 1 and 1000 Hz (e.g. 30)")
    if num_frames < 1:
        raise ValueError("num_frames must be >= 1")
    if not 0 <= readout_time < 1.0 / fps:
        raise ValueError(f"readout_time {readout_time} s must be >= 0 and shorter than the frame interval {1 / fps} s")
    if distortion is not None and readout_time > 0:
        raise ValueError("rendering a rolling shutter through a distorted lens is not supported; choose one")
    rng = np.random.default_rng(seed)
    atlas = texture_atlas(cfg.textures)
    lo, hi = cfg.exposure_range
    tau = float(np.exp(rng.uniform(np.log(lo), np.log(hi)))) if exposure_time is None else float(exposure_time)
    if not 0 <= tau < 1.0 / fps:
        raise ValueError(f"exposure_time {tau} s must be >= 0 and shorter than the frame interval 1/fps = {1 / fps} s")
    drawn = random_intrinsics(rng, cfg)  # always drawn, so that a given camera leaves the rest unchanged
    intr = intrinsics or drawn
    intr.validate()
    r0 = random_camera_orientation(rng)
    motion = PRESETS[preset]
    duration = num_frames / fps + tau
    omega, offsets, radius = sequence_motion(rng, motion, duration)
    scene, p_start = random_scene(rng, cfg.scene, atlas.num_tiles, r0, radius)
    offset0 = offsets.value(np.zeros(1))[0]
    position = replace(offsets, offset=p_start - offset0)
    traj = Trajectory(
        r0,
        p_start,
        omega.value,
        duration + readout_time,
        1e-3,
        world_position=position.value,
        world_velocity=position.derivative,
    )
    # a raw video camera: colour, no JPEG (bag writers compress on request)
    sensor = replace(Sensor.random(rng, cfg.sensor), jpeg_quality=0, gray=False)
    lens = None if distortion is None else LensCanvas.create(intr, distortion, cfg.width, cfg.height)
    frames: list[Frame] = []
    gain = None
    for i in range(num_frames):
        t0 = i / fps
        if readout_time > 0:
            exp = render_rolling_exposure(
                scene,
                traj,
                t0,
                tau,
                readout_time,
                intr,
                cfg.height,
                cfg.width,
                atlas,
                cfg.max_step_px,
                cfg.max_subframes,
            )
        elif lens is not None:
            exp = lens.exposure(
                render_exposure(
                    scene,
                    traj,
                    t0,
                    tau,
                    lens.intrinsics,
                    lens.height,
                    lens.width,
                    atlas,
                    cfg.max_step_px,
                    cfg.max_subframes,
                ),
                cfg.height,
                cfg.width,
            )
        else:
            exp = render_exposure(
                scene, traj, t0, tau, intr, cfg.height, cfg.width, atlas, cfg.max_step_px, cfg.max_subframes
            )
        if gain is None:
            gain = sensor.exposure_gain(exp.linear)  # auto exposure locked after the first frame
        sample = sample_from_exposure(exp, traj, tau, intr, sensor, rng, gain=gain, t0=t0 + 0.5 * readout_time)
        frames.append(Frame(start_ns + round(i * 1e9 / fps), sample, readout_time))
    return Sequence(
        frames, intr, cfg.width, cfg.height, tau, float(fps), seed, preset, distortion, readout_time, cfg.textures
    )
