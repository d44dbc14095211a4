"""Physically rendered motion blur (paper Eq. 1-2) and the training-sample generator.

An exposure of length tau is rendered as N sharp sub-frames at evenly spaced instants from
shutter open to shutter close (both included), N chosen so that no pixel moves more than
`max_step_px` between consecutive sub-frames (capped at `max_subframes`), averaged in linear
light, then passed through a random camera (sensor.py). Ground truth comes from the first and
last sub-frames' geometry. Training samples ray cast key sub-frames ~2 px apart and interpolate
texture coordinates in between (key_step_px; sequences for bags ray cast every sub-frame).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import cv2
import numpy as np

from blur_imu_ros.intrinsics import Intrinsics

from .groundtruth import flow_and_validity
from .raycast import Lookup, RayGrid, Surface, cast, lookup, object_pixels, subset, surface, texture
from .scene import Scene, SceneConfig, random_camera_orientation, random_scene
from .sensor import Sensor, SensorConfig
from .textures import TextureAtlas, TextureConfig, texture_atlas
from .trajectory import Trajectory, polynomial, relative_motion


@dataclass(frozen=True)
class SynthConfig:
    """What training samples are drawn from. Speeds are per axis, in the camera optical frame."""

    height: int = 224
    width: int = 320
    exposure_range: tuple[float, float] = (0.002, 0.030)  # s, log-uniform
    max_angular_speed: float = 6.0  # rad/s per axis
    max_linear_speed: float = 2.0  # m/s per axis
    angular_acceleration: float = 60.0  # rad/s^2, largest per-axis std
    linear_acceleration: float = 8.0  # m/s^2, largest per-axis std
    hfov_range: tuple[float, float] = (50.0, 90.0)  # deg
    principal_point_jitter: float = 0.03  # std of (c - centre) as a fraction of the image size
    static_fraction: float = 0.1  # near-static samples (|w| < 0.02 rad/s, |v| < 0.01 m/s)
    rotation_only_fraction: float = 0.15  # pure-rotation-dominated samples
    translation_only_fraction: float = 0.1
    max_step_px: float = 0.5  # largest image motion between sub-frames
    max_subframes: int = 96  # cap (exposures needing more get coarser sub-frame steps)
    key_step_px: float = 2.0  # ray cast sub-frames ~2 px apart, interpolate between (0: ray cast all)
    rolling_shutter_probability: float = 0.0  # not implemented yet: must stay 0
    textures: TextureConfig = field(default_factory=TextureConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)

    def validate(self) -> None:
        if self.height < 8 or self.width < 8:
            raise ValueError(f"image size {self.width}x{self.height} too small; use at least 8x8 pixels")
        lo, hi = self.exposure_range
        if not 0 <= lo <= hi:
            raise ValueError(f"exposure_range {self.exposure_range} must satisfy 0 <= min <= max (seconds)")
        if self.max_subframes < 2:
            raise ValueError("max_subframes must be >= 2 (shutter open and close)")
        if self.rolling_shutter_probability != 0:
            raise ValueError("rolling shutter is not implemented yet; set rolling_shutter_probability=0")


@dataclass
class Sample:
    """One blurred frame with ground truth. Motion is the camera's own, shutter open -> close,
    in the optical frame at shutter open: a static point X is seen at X1 = R^T (X - t)."""

    image: np.ndarray  # (H,W,3) uint8 sRGB-like blurred frame
    depth: np.ndarray  # (H,W) float32 m, z-depth at the first sub-frame
    flow_fw: np.ndarray  # (2,H,W) float32 px, first -> last sub-frame, on the first sub-frame's grid
    flow_bw: np.ndarray  # (2,H,W) float32 px, last -> first, on the last sub-frame's grid
    valid: np.ndarray  # (H,W) bool, flow_fw target visible and inside the image
    intrinsics: Intrinsics
    exposure_time: float  # s
    translation: np.ndarray  # (3,) m
    rotation: np.ndarray  # (3,) rad, rotation vector of R
    angular_velocity: np.ndarray  # (3,) rad/s at mid-exposure, optical frame
    linear_velocity: np.ndarray  # (3,) m/s at mid-exposure, optical frame
    num_subframes: int = 1
    depth_last: np.ndarray | None = None  # (H,W) float32 m, z-depth at the last sub-frame (flow_bw's grid)


@dataclass
class Exposure:
    """Linear-light rendering of one exposure and its first/last sharp sub-frames."""

    linear: np.ndarray  # (H,W,3) float32, average over sub-frames
    first: np.ndarray  # (H,W,3) float32 sharp sub-frame at shutter open
    last: np.ndarray  # (H,W,3) float32 sharp sub-frame at shutter close
    depth_first: np.ndarray  # (H,W) float32 m
    depth_last: np.ndarray  # (H,W) float32 m
    rotations: np.ndarray  # (N,3,3) camera-to-world at the sub-frames
    positions: np.ndarray  # (N,3)

    @property
    def num_subframes(self) -> int:
        return len(self.rotations)


def subframe_count(
    scene: Scene,
    traj: Trajectory,
    t0: float,
    tau: float,
    intr: Intrinsics,
    height: int,
    width: int,
    max_step: float,
    max_n: int,
) -> int:
    """Sub-frames needed so that image points of a coarse grid move <= max_step px between them."""
    if tau <= 0:
        return 1
    gh, gw = 12, 16
    coarse_intr = intr.scale(gw / width, gh / height)
    coarse = RayGrid.create(coarse_intr, gh, gw)
    times = t0 + tau * np.linspace(0.0, 1.0, 9)
    rot, pos = traj.poses(times)
    subsets = object_pixels(scene, rot, pos, coarse_intr, gh, gw)
    depth = cast(scene, rot[0], pos[0], coarse, subsets).depth.astype(np.float64)
    pts_c = np.stack([coarse.x * depth, coarse.y * depth, depth], axis=1)
    world = pts_c @ rot[0].T + pos[0]
    cam = np.einsum("nji,pnj->npi", rot, world[:, None] - pos[None])  # (9,P,3)
    z = np.maximum(cam[..., 2], 1e-3)
    u = intr.fx * cam[..., 0] / z
    v = intr.fy * cam[..., 1] / z
    path = np.sum(np.hypot(np.diff(u, axis=0), np.diff(v, axis=0)), axis=0)
    return int(np.clip(np.ceil(path.max() / max_step) + 1, 2, max_n))


def render_exposure(
    scene: Scene,
    traj: Trajectory,
    t0: float,
    tau: float,
    intr: Intrinsics,
    height: int,
    width: int,
    atlas: TextureAtlas,
    max_step: float = 0.5,
    max_subframes: int = 96,
    key_step: float = 0.0,
) -> Exposure:
    """Render the exposure [t0, t0 + tau] (s) of a camera following traj through scene.

    key_step (px) > max_step: only key sub-frames about key_step apart (and the first and last) are
    ray cast in full; in between, pixels that see the same face at the same mip level in both
    neighbouring keys get their texture coordinates and irradiance interpolated linearly (exact to
    second order in the motion), the others are ray cast. 0: every sub-frame is ray cast.
    """
    n = subframe_count(scene, traj, t0, tau, intr, height, width, max_step, max_subframes)
    times = t0 + tau * np.linspace(0.0, 1.0, n) if n > 1 else np.array([t0])
    rot, pos = traj.poses(times)
    rays = RayGrid.create(intr, height, width)
    subsets = object_pixels(scene, rot, pos, intr, height, width)
    shape = (height, width)
    spacing = max(1, int(key_step / max_step)) if key_step > 0 else 1
    keys = sorted(set(range(0, n, spacing)) | {n - 1})
    total = np.zeros((height * width, 3), np.float32)
    first = last = None
    depth_first = depth_last = None
    previous: tuple[int, Surface] | None = None
    for i in keys:
        hits = cast(scene, rot[i], pos[i], rays, subsets)
        surf = surface(scene, hits, rot[i], pos[i], rays)
        radiance = texture(surf.tu, surf.tv, surf.light, lookup(scene, surf.kf, surf.level, atlas), atlas, shape)
        total += radiance
        if i == 0:
            first, depth_first = radiance, hits.depth
        if i == n - 1:
            last, depth_last = radiance, hits.depth
        if previous is not None and i - previous[0] > 1:
            total += _between_keys(scene, previous, (i, surf), rot, pos, rays, atlas, shape)
        previous = (i, surf)
    if first is None or last is None or depth_first is None or depth_last is None:
        raise RuntimeError("the key sub-frames must include the first and the last")  # keys hold 0 and n - 1
    return Exposure(
        (total / n).reshape(*shape, 3),
        first.reshape(*shape, 3),
        last.reshape(*shape, 3),
        depth_first.reshape(shape),
        depth_last.reshape(shape),
        rot,
        pos,
    )


def _between_keys(
    scene: Scene,
    key_a: tuple[int, Surface],
    key_b: tuple[int, Surface],
    rot: np.ndarray,
    pos: np.ndarray,
    rays: RayGrid,
    atlas: TextureAtlas,
    shape: tuple[int, int],
) -> np.ndarray:
    """Summed radiance (P,3) of the sub-frames strictly between two key sub-frames."""
    (a, sa), (b, sb) = key_a, key_b
    d_tu, d_tv, d_light = sb.tu - sa.tu, sb.tv - sa.tv, sb.light - sa.light
    # keys are ~2 px apart, so texture coordinates move a few texels of the level: larger jumps are
    # seams (a sphere's longitude) and are ray cast like changes of face or level
    jump = np.abs(d_tu) + np.abs(d_tv) > np.ldexp(np.float32(8.0), sa.level)
    unstable = np.flatnonzero((sa.kf != sb.kf) | (sa.level != sb.level) | jump)
    sub_rays = subset(rays, unstable)
    every = [np.arange(unstable.size)] * (len(scene.objects) - 1)
    lk = lookup(scene, sa.kf, sa.level, atlas)  # right for the stable pixels; unstable ones are patched
    total = np.zeros((sa.tu.size, 3), np.float32)
    for j in range(a + 1, b):
        w = np.float32((j - a) / (b - a))
        tu, tv, light = sa.tu + w * d_tu, sa.tv + w * d_tv, sa.light + w * d_light
        if unstable.size:
            exact = surface(scene, cast(scene, rot[j], pos[j], sub_rays, every), rot[j], pos[j], sub_rays)
            tu[unstable], tv[unstable], light[unstable] = exact.tu, exact.tv, exact.light
            patch = lookup(scene, exact.kf, exact.level, atlas)
            for f in dataclasses.fields(Lookup):
                getattr(lk, f.name)[unstable] = getattr(patch, f.name)
        total += texture(tu, tv, light, lk, atlas, shape)
    return total


def random_intrinsics(rng: np.random.Generator, cfg: SynthConfig) -> Intrinsics:
    """Pinhole intrinsics with a random horizontal field of view and an off-centre principal point."""
    hfov = np.deg2rad(rng.uniform(*cfg.hfov_range))
    fx = (cfg.width / 2) / np.tan(hfov / 2)
    fy = fx * rng.uniform(0.99, 1.01)
    cx = (cfg.width - 1) / 2 + rng.normal() * cfg.principal_point_jitter * cfg.width
    cy = (cfg.height - 1) / 2 + rng.normal() * cfg.principal_point_jitter * cfg.height
    return Intrinsics(float(fx), float(fy), float(cx), float(cy))


def random_body_motion(rng: np.random.Generator, cfg: SynthConfig) -> tuple[np.ndarray, np.ndarray]:
    """Angular and linear velocity polynomial coefficients [value, rate] (2,3) at mid-exposure."""
    kind = rng.random()
    static = kind < cfg.static_fraction
    rot_only = not static and kind < cfg.static_fraction + cfg.rotation_only_fraction
    trans_only = (
        not static
        and not rot_only
        and kind < cfg.static_fraction + cfg.rotation_only_fraction + cfg.translation_only_fraction
    )

    def speeds(vmax: float, tiny: float, weak: bool) -> np.ndarray:
        if static or weak:
            return rng.uniform(-tiny, tiny, 3)
        scale = np.exp(rng.uniform(np.log(0.05), 0.0))  # spread of motion strengths
        return rng.uniform(-1, 1, 3) * vmax * scale

    omega = speeds(cfg.max_angular_speed, 0.02, trans_only)
    vel = speeds(cfg.max_linear_speed, 0.01, rot_only)
    alpha = rng.normal(size=3) * rng.uniform(0, cfg.angular_acceleration) * (0.05 if static else 1.0)
    accel = rng.normal(size=3) * rng.uniform(0, cfg.linear_acceleration) * (0.05 if static else 1.0)
    return np.stack([omega, alpha]), np.stack([vel, accel])


def exposure_trajectory(
    r0: np.ndarray, p0: np.ndarray, omega_coeffs: np.ndarray, vel_coeffs: np.ndarray, tau: float
) -> Trajectory:
    """Trajectory over one exposure [0, tau] with polynomial body velocities around mid-exposure."""
    duration = max(tau, 1e-6)
    return Trajectory(
        r0, p0, polynomial(omega_coeffs, tau / 2), duration, duration / 64,
        body_velocity=polynomial(vel_coeffs, tau / 2),
    )  # fmt: skip


def render_training_sample(seed: int, config: SynthConfig | None = None) -> Sample:
    """One random blurred training frame with ground truth; deterministic per seed."""
    return render_training_exposure(seed, config)[0]


def render_training_exposure(seed: int, config: SynthConfig | None = None) -> tuple[Sample, Exposure]:
    """render_training_sample, also returning the linear-light Exposure (sharp first/last sub-frames)."""
    cfg = config or SynthConfig()
    cfg.validate()
    rng = np.random.default_rng(seed)
    atlas = texture_atlas(cfg.textures)
    lo, hi = cfg.exposure_range
    tau = float(np.exp(rng.uniform(np.log(lo), np.log(hi)))) if lo > 0 else float(rng.uniform(lo, hi))
    intr = random_intrinsics(rng, cfg)
    r0 = random_camera_orientation(rng)
    omega_c, vel_c = random_body_motion(rng, cfg)
    motion_radius = float(np.abs(vel_c[0]).max() * tau + np.abs(vel_c[1]).max() * tau**2) + 0.01
    scene, p0 = random_scene(rng, cfg.scene, atlas.num_tiles, r0, motion_radius)
    traj = exposure_trajectory(r0, p0, omega_c, vel_c, tau)
    exp = render_exposure(
        scene, traj, 0.0, tau, intr, cfg.height, cfg.width, atlas, cfg.max_step_px, cfg.max_subframes, cfg.key_step_px
    )
    return sample_from_exposure(exp, traj, tau, intr, Sensor.random(rng, cfg.sensor), rng), exp


def sample_from_exposure(
    exp: Exposure,
    traj: Trajectory,
    tau: float,
    intr: Intrinsics,
    sensor: Sensor,
    rng: np.random.Generator,
    gain: float | None = None,
    t0: float = 0.0,
) -> Sample:
    """Capture an exposure with a sensor and attach the ground truth."""
    motion = relative_motion(exp.rotations[0], exp.positions[0], exp.rotations[-1], exp.positions[-1])
    flow_fw, valid = flow_and_validity(
        exp.depth_first, exp.depth_last, intr, motion.rotation_matrix, motion.translation
    )
    back = relative_motion(exp.rotations[-1], exp.positions[-1], exp.rotations[0], exp.positions[0])
    flow_bw, _ = flow_and_validity(exp.depth_last, exp.depth_first, intr, back.rotation_matrix, back.translation)
    omega, vel = traj.velocities(np.array([t0 + tau / 2]))
    image = sensor.capture(exp.linear, sensor.exposure_gain(exp.linear) if gain is None else gain, rng)
    return Sample(
        image=image,
        depth=exp.depth_first,
        flow_fw=flow_fw,
        flow_bw=flow_bw,
        valid=valid,
        intrinsics=intr,
        exposure_time=tau,
        translation=motion.translation,
        rotation=motion.rotation,
        angular_velocity=omega[0],
        linear_velocity=vel[0],
        num_subframes=exp.num_subframes,
        depth_last=exp.depth_last,
    )


def use_one_opencv_thread() -> None:
    """Set up a rendering process (blur-imu-synth, a shard worker): OpenCV on one thread, since the workers
    take one core each and OpenCV's own threads would oversubscribe them. Call it where the process starts."""
    cv2.setNumThreads(1)
