"""Procedural 3-D scenes: a room (an inside-out box) with boxes, slabs and spheres in it.

World frame: z up, metres. Every surface has a material per face (6 faces for boxes, one
for spheres): texture tile, texels per metre, in-plane rotation and offset, RGB albedo gain.
Lighting is Lambertian and specular-free: ambient + a directional light + an optional point light.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .rotations import exp_so3, random_rotation

if TYPE_CHECKING:
    from .raycast import MaterialTables


@dataclass
class Box:
    """Oriented box: X_w = rot @ X_local + centre, |X_local| <= half. inside=True for the room."""

    centre: np.ndarray
    rot: np.ndarray
    half: np.ndarray
    inside: bool = False

    def distance(self, point: np.ndarray) -> float:
        """Distance (m) from a world point to the box surface (for the room: to its walls, from inside)."""
        local = np.abs(self.rot.T @ (point - self.centre))
        if self.inside:
            return float(np.min(self.half - local))
        return float(np.linalg.norm(np.maximum(local - self.half, 0.0)))

    def corners(self) -> np.ndarray:
        """(8,3) world corners."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        return (signs * self.half) @ self.rot.T + self.centre


@dataclass
class Sphere:
    centre: np.ndarray
    radius: float

    def distance(self, point: np.ndarray) -> float:
        return float(np.linalg.norm(point - self.centre) - self.radius)

    def corners(self) -> np.ndarray:
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        return signs * self.radius + self.centre


@dataclass
class Materials:
    """Per surface object k (boxes first, then spheres) and face f (6; spheres use face 0)."""

    tile: np.ndarray  # (K,6) int texture tile index
    texels_per_m: np.ndarray  # (K,6) float
    angle: np.ndarray  # (K,6) rad, in-plane texture rotation
    offset: np.ndarray  # (K,6,2) texels
    gain: np.ndarray  # (K,6,3) RGB albedo multiplier


@dataclass
class Lighting:
    ambient: float
    sun_direction: np.ndarray  # (3,) unit, towards the light
    sun: float
    point_position: np.ndarray  # (3,)
    point: float  # intensity * m^2 (falls off as 1/r^2)


@dataclass
class Scene:
    boxes: list[Box]  # boxes[0] is the room
    spheres: list[Sphere]
    materials: Materials
    lighting: Lighting
    objects: list = field(init=False)
    # raycast.material_tables' cache
    _tables: MaterialTables | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.objects = [*self.boxes, *self.spheres]

    def clearance(self, point: np.ndarray) -> float:
        """Smallest distance (m) from a world point to any surface; negative inside an object."""
        return min(o.distance(point) for o in self.objects)


@dataclass(frozen=True)
class SceneConfig:
    room_size: tuple[float, float] = (2.5, 9.0)  # m, horizontal extent range
    room_height: tuple[float, float] = (2.2, 4.0)  # m
    num_objects: tuple[int, int] = (2, 9)
    min_clearance: float = 0.3  # m, camera to any surface
    near_object_probability: float = 0.35  # put an object 0.35-1.5 m in front of the camera
    view_into_room_probability: float = 0.7  # place the camera so that it looks across the room


def _upright_camera(rng: np.random.Generator, tilt_deg: float) -> np.ndarray:
    """Camera-to-world rotation of a roughly upright camera (optical y ~ world -z), random yaw."""
    yaw = rng.uniform(0, 2 * np.pi)
    forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    right = np.cross(down, forward)
    r = np.stack([right, down, forward], axis=1)
    tilt = np.deg2rad(tilt_deg) * rng.normal(size=3) * np.array([1.0, 0.3, 0.5])
    return r @ exp_so3(tilt)


def random_camera_orientation(rng: np.random.Generator) -> np.ndarray:
    """Mostly upright cameras with some pitch/roll; 15 % arbitrary orientations."""
    if rng.random() < 0.15:
        return random_rotation(rng)
    return _upright_camera(rng, tilt_deg=rng.uniform(5, 30))


def _materials(rng: np.random.Generator, num_objects: int, num_tiles: int) -> Materials:
    k = num_objects
    per_object_tile = rng.integers(0, num_tiles, size=(k, 1))
    tile = np.where(rng.random((k, 6)) < 0.25, rng.integers(0, num_tiles, size=(k, 6)), per_object_tile)
    tile[0] = rng.integers(0, num_tiles, size=6)  # room: floor, ceiling and walls differ
    # texture period 0.1-4 m (tiles are 256 texels): log-uniform texels per metre
    tpm = np.exp(rng.uniform(np.log(48.0), np.log(1200.0), size=(k, 1))) * rng.uniform(0.7, 1.4, size=(k, 6))
    angle = np.where(rng.random((k, 6)) < 0.5, 0.0, rng.uniform(0, 2 * np.pi, size=(k, 6)))
    offset = rng.uniform(0, 256, size=(k, 6, 2))
    base = rng.uniform(0.15, 1.0, size=(k, 1, 1)) * rng.uniform(0.6, 1.0, size=(k, 1, 3))
    gain = base * rng.uniform(0.75, 1.0, size=(k, 6, 1))
    return Materials(tile.astype(np.int32), tpm, angle, offset, gain)


def _lighting(rng: np.random.Generator, room: Box) -> Lighting:
    sun_dir = rng.normal(size=3)
    sun_dir[2] = abs(sun_dir[2]) + 0.3
    sun_dir /= np.linalg.norm(sun_dir)
    ambient = rng.uniform(0.15, 0.8)
    sun = rng.uniform(0.0, 1.0)
    local = rng.uniform(-0.8, 0.8, size=3) * room.half
    local[2] = room.half[2] * rng.uniform(0.3, 0.9)
    point = rng.uniform(0.0, 3.0) if rng.random() < 0.6 else 0.0
    return Lighting(ambient, sun_dir, sun, room.centre + local, point)


def random_scene(
    rng: np.random.Generator,
    cfg: SceneConfig,
    num_tiles: int,
    camera_rotation: np.ndarray,
    motion_radius: float = 0.05,
) -> tuple[Scene, np.ndarray]:
    """A random scene and a camera position that stays >= min_clearance from every surface
    while the camera moves within motion_radius (m) of it. Returns (scene, camera position)."""
    keep_out = cfg.min_clearance + motion_radius
    fit = 2 * keep_out + 0.6  # rooms grow to hold the camera's whole path
    sx, sy = np.maximum(rng.uniform(*cfg.room_size, size=2), fit)
    sz = max(rng.uniform(*cfg.room_height), fit)
    room = Box(np.array([0.0, 0.0, sz / 2]), np.eye(3), np.array([sx / 2, sy / 2, sz / 2]), inside=True)
    margin = room.half - keep_out - 0.05
    forward = camera_rotation[:, 2]
    cam = room.centre + rng.uniform(-1, 1, size=3) * margin
    horizontal = np.array([forward[0], forward[1], 0.0])
    if rng.random() < cfg.view_into_room_probability and np.linalg.norm(horizontal) > 0.1:
        # stand in the back part of the room as seen along the view direction, so it looks into the room
        horizontal /= np.linalg.norm(horizontal)
        cam = room.centre + rng.uniform(-0.4, 0.4, size=3) * margin - horizontal * rng.uniform(0.2, 0.9) * margin
        cam = np.clip(cam, room.centre - margin, room.centre + margin)
    low = max(keep_out, 0.3)
    cam[2] = rng.uniform(low, max(min(2.0, sz - keep_out), low + 0.05))
    boxes = [room]
    spheres: list[Sphere] = []
    n_obj = int(rng.integers(cfg.num_objects[0], cfg.num_objects[1] + 1))
    attempts = 0
    while len(boxes) + len(spheres) - 1 < n_obj and attempts < 60:
        attempts += 1
        kind = rng.choice(["floor_box", "floating_box", "slab", "sphere", "wall_panel"], p=[0.3, 0.2, 0.2, 0.15, 0.15])
        near = attempts <= 2 and rng.random() < cfg.near_object_probability
        if near:
            direction = forward + 0.35 * rng.normal(size=3)
            centre = cam + direction / np.linalg.norm(direction) * rng.uniform(0.5, 1.8)
        elif rng.random() < 0.6:
            direction = forward + 0.6 * rng.normal(size=3)
            centre = cam + direction / np.linalg.norm(direction) * rng.uniform(0.8, 6.0)
        else:
            centre = room.centre + rng.uniform(-1, 1, size=3) * room.half
        size = np.exp(rng.uniform(np.log(0.08), np.log(1.2), size=3))
        obj: Box | Sphere
        if kind == "sphere":
            obj = Sphere(centre, float(np.exp(rng.uniform(np.log(0.05), np.log(0.6)))))
        elif kind == "wall_panel":
            axis = int(rng.integers(0, 2))
            side = rng.choice([-1.0, 1.0])
            half = np.array([rng.uniform(0.2, 1.2), rng.uniform(0.2, 1.2), rng.uniform(0.2, 0.9)])
            half[axis] = rng.uniform(0.005, 0.03)
            centre = centre.copy()
            centre[axis] = side * (room.half[axis] - half[axis])
            obj = Box(centre, np.eye(3), half)
        else:
            if kind == "slab":
                size[int(rng.integers(0, 3))] = rng.uniform(0.01, 0.06)
            yaw = exp_so3(np.array([0.0, 0.0, rng.uniform(0, 2 * np.pi)]))
            rot = random_rotation(rng) if kind == "floating_box" else yaw
            if kind == "floor_box":
                centre = centre.copy()
                centre[2] = size[2]
            obj = Box(centre, rot, size)
        if obj.distance(cam) < keep_out:
            continue
        corners = obj.corners()
        local = np.abs(corners - room.centre)
        if kind != "wall_panel" and np.any(local > room.half + 0.5):
            continue
        if isinstance(obj, Sphere):
            spheres.append(obj)
        else:
            boxes.append(obj)
    scene = Scene(boxes, spheres, _materials(rng, len(boxes) + len(spheres), num_tiles), _lighting(rng, room))
    return scene, cam
