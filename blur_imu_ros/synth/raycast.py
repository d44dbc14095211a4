"""Vectorised float32 ray casting and shading of a Scene for one camera pose (a sub-frame).

Rays are (x, y, 1) in normalised camera coordinates, so the ray parameter of a hit is its
z-depth in the camera optical frame. Objects are culled to the screen rectangle they cover
over the whole exposure (see object_pixels), so each costs only its image area.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from blur_imu_ros.intrinsics import Intrinsics

from .scene import Box, Scene
from .textures import LEVELS, TILE, TextureAtlas

NEAR = 1e-3  # m


@dataclass
class RayGrid:
    """Normalised ray coordinates of every pixel centre of an H x W image (flattened, float32)."""

    x: np.ndarray
    y: np.ndarray
    height: int
    width: int
    focal: float  # px, geometric mean of fx and fy (texture footprint)
    norm2: np.ndarray  # 1 + x^2 + y^2, squared length of the ray (x, y, 1)
    norm: np.ndarray

    @classmethod
    def create(cls, intrinsics: Intrinsics, height: int, width: int) -> RayGrid:
        v, u = np.mgrid[0:height, 0:width].astype(np.float32)
        x = ((u - intrinsics.cx) / intrinsics.fx).ravel().astype(np.float32)
        y = ((v - intrinsics.cy) / intrinsics.fy).ravel().astype(np.float32)
        norm2 = (1.0 + x * x + y * y).astype(np.float32)
        return cls(x, y, height, width, float(np.sqrt(intrinsics.fx * intrinsics.fy)), norm2, np.sqrt(norm2))


@dataclass
class Hits:
    depth: np.ndarray  # (P,) float32 z-depth, m
    obj: np.ndarray  # (P,) int32 object index


def object_pixels(
    scene: Scene, rotations: np.ndarray, positions: np.ndarray, intrinsics: Intrinsics, height: int, width: int
) -> list[np.ndarray | None]:
    """Per object (after the room): flat pixel indices it may cover at any of the given poses
    (camera-to-world R (N,3,3), p (N,3)); None where it is behind the camera throughout."""
    out: list[np.ndarray | None] = []
    for obj in scene.objects[1:]:
        corners = obj.corners()  # (8,3)
        cam = np.einsum("nji,nkj->nki", rotations, corners[None] - positions[:, None])  # (N,8,3)
        z = cam[..., 2]
        if np.all(z <= NEAR):
            out.append(None)
            continue
        if np.any(z <= NEAR):
            u0, u1, v0, v1 = 0, width - 1, 0, height - 1
        else:
            u = intrinsics.fx * cam[..., 0] / z + intrinsics.cx
            v = intrinsics.fy * cam[..., 1] / z + intrinsics.cy
            u0, u1 = int(max(np.floor(u.min()) - 1, 0)), int(min(np.ceil(u.max()) + 1, width - 1))
            v0, v1 = int(max(np.floor(v.min()) - 1, 0)), int(min(np.ceil(v.max()) + 1, height - 1))
            if u0 > u1 or v0 > v1:
                out.append(None)
                continue
        rows = np.arange(v0, v1 + 1, dtype=np.int64)
        cols = np.arange(u0, u1 + 1, dtype=np.int64)
        out.append((rows[:, None] * width + cols[None]).ravel())
    return out


def _local_rays(box: Box, r_wc: np.ndarray, p: np.ndarray, x: np.ndarray, y: np.ndarray):
    m = (box.rot.T @ r_wc).astype(np.float32)
    o = (box.rot.T @ (p - box.centre)).astype(np.float32)
    d = [m[i, 0] * x + m[i, 1] * y + m[i, 2] for i in range(3)]
    return o, d


def cast(scene: Scene, r_wc: np.ndarray, p: np.ndarray, rays: RayGrid, subsets: Sequence[np.ndarray | None]) -> Hits:
    """Nearest surface along every pixel's ray from camera pose (r_wc, p)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        room = scene.boxes[0]
        o, d = _local_rays(room, r_wc, p, rays.x, rays.y)
        ts = [(np.copysign(room.half[i], d[i]).astype(np.float32) - o[i]) / d[i] for i in range(3)]
        depth = np.minimum(np.minimum(ts[0], ts[1]), ts[2])
        obj = np.zeros(depth.shape, np.int32)
        for k, (body, idx) in enumerate(zip(scene.objects[1:], subsets, strict=True), start=1):
            if idx is None:
                continue
            xs, ys = rays.x[idx], rays.y[idx]
            if isinstance(body, Box):
                o, d = _local_rays(body, r_wc, p, xs, ys)
                h = [np.copysign(body.half[i], d[i]).astype(np.float32) for i in range(3)]
                t_in = [(-h[i] - o[i]) / d[i] for i in range(3)]
                t_out = [(h[i] - o[i]) / d[i] for i in range(3)]
                near = np.maximum(np.maximum(t_in[0], t_in[1]), t_in[2])
                far = np.minimum(np.minimum(t_out[0], t_out[1]), t_out[2])
                t = np.where(near <= far, near, np.inf)
            else:
                dw = [r_wc[i, 0] * xs + r_wc[i, 1] * ys + r_wc[i, 2] for i in range(3)]
                oc = (p - body.centre).astype(np.float32)
                b = dw[0] * oc[0] + dw[1] * oc[1] + dw[2] * oc[2]
                a = dw[0] * dw[0] + dw[1] * dw[1] + dw[2] * dw[2]
                c = np.float32(oc @ oc - body.radius**2)
                disc = b * b - a * c
                t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
            current = depth[idx]
            closer = (t > NEAR) & (t < current)
            depth[idx] = np.where(closer, t, current)
            obj[idx] = np.where(closer, np.int32(k), obj[idx])
    return Hits(depth.astype(np.float32), obj)


@dataclass
class MaterialTables:
    """Per (object k, face f) lookup tables, flattened with index 6 k + f, float32."""

    au: np.ndarray  # texture u per metre of surface u (rotation and scale)
    bu: np.ndarray  # texture u per metre of surface v
    av: np.ndarray
    bv: np.ndarray
    off_u: np.ndarray  # texels
    off_v: np.ndarray
    texels_per_m: np.ndarray
    tile: np.ndarray  # int64
    gain: np.ndarray  # (6K,3)
    normal: tuple[np.ndarray, np.ndarray, np.ndarray]  # world normal components of box faces (6K,)


def material_tables(scene: Scene) -> MaterialTables:
    """Flattened material tables of a scene (cached on the scene)."""
    if scene._tables is not None:
        return scene._tables
    m = scene.materials
    tpm, ang = m.texels_per_m.ravel(), m.angle.ravel()
    normal = np.zeros((len(scene.objects), 6, 3))
    for k, body in enumerate(scene.boxes):
        for axis in range(3):
            for positive in (0, 1):
                n = body.rot[:, axis] * (1.0 if positive else -1.0)
                normal[k, 2 * axis + positive] = -n if body.inside else n
    f32 = np.float32
    normals = normal.reshape(-1, 3)
    tables = MaterialTables(
        (tpm * np.cos(ang)).astype(f32), (-tpm * np.sin(ang)).astype(f32),
        (tpm * np.sin(ang)).astype(f32), (tpm * np.cos(ang)).astype(f32),
        m.offset[..., 0].ravel().astype(f32), m.offset[..., 1].ravel().astype(f32),
        tpm.astype(f32), m.tile.ravel().astype(np.int64),
        m.gain.reshape(-1, 3).astype(f32),
        (np.ascontiguousarray(normals[:, 0], f32), np.ascontiguousarray(normals[:, 1], f32),
         np.ascontiguousarray(normals[:, 2], f32)),
    )  # fmt: skip
    scene._tables = tables
    return tables


@dataclass
class Surface:
    """What a pixel sees, before the texture lookup: surface/face index 6 k + f, mip level,
    level-0 texel coordinates (unwrapped) and Lambertian irradiance."""

    kf: np.ndarray  # (P,) int64
    level: np.ndarray  # (P,) int
    tu: np.ndarray  # (P,) float32
    tv: np.ndarray
    light: np.ndarray


def shade(scene: Scene, hits: Hits, r_wc: np.ndarray, p: np.ndarray, rays: RayGrid, atlas: TextureAtlas) -> np.ndarray:
    """Linear-light RGB radiance (P,3) float32 of the surfaces hit."""
    surf = surface(scene, hits, r_wc, p, rays)
    return texture(
        surf.tu, surf.tv, surf.light, lookup(scene, surf.kf, surf.level, atlas), atlas, (rays.height, rays.width)
    )


def surface(scene: Scene, hits: Hits, r_wc: np.ndarray, p: np.ndarray, rays: RayGrid) -> Surface:
    """Surface, texture coordinates, mip level and irradiance of the hits."""
    f32 = np.float32
    tab = material_tables(scene)
    lit = scene.lighting
    x, y, t = rays.x, rays.y, hits.depth
    r = r_wc.astype(f32)
    d = [r[i, 0] * x + r[i, 1] * y + r[i, 2] for i in range(3)]  # world ray directions
    hit = [f32(p[i]) + t * d[i] for i in range(3)]
    n_px = t.shape[0]
    su, sv = np.empty(n_px, f32), np.empty(n_px, f32)  # surface coordinates, m
    nrm = [np.empty(n_px, f32) for _ in range(3)]
    kf = np.empty(n_px, np.int64)
    order = np.argsort(hits.obj, kind="stable")
    bounds = np.searchsorted(hits.obj[order], np.arange(len(scene.objects) + 1))
    for k, body in enumerate(scene.objects):
        sel = order[bounds[k] : bounds[k + 1]]
        if sel.size == 0:
            continue
        rel = [hit[i][sel] - f32(body.centre[i]) for i in range(3)]
        if isinstance(body, Box):
            rot = body.rot.astype(f32)
            half = body.half.astype(f32)
            lx, ly, lz = (rel[0] * rot[0, i] + rel[1] * rot[1, i] + rel[2] * rot[2, i] for i in range(3))
            ax, ay, az = np.abs(lx) / half[0], np.abs(ly) / half[1], np.abs(lz) / half[2]
            axis = np.where(ax >= ay, np.where(ax >= az, 0, 2), np.where(ay >= az, 1, 2))
            is_x, is_y = axis == 0, axis == 1
            positive = np.where(is_x, lx > 0, np.where(is_y, ly > 0, lz > 0))
            ux, uy, uz = lx + half[0], ly + half[1], lz + half[2]
            su[sel] = np.where(is_x, uy, np.where(is_y, uz, ux))
            sv[sel] = np.where(is_x, uz, np.where(is_y, ux, uy))
            idx = 6 * k + 2 * axis + positive
            kf[sel] = idx
            for i in range(3):
                nrm[i][sel] = tab.normal[i][idx]
        else:
            inv_r = f32(1.0 / body.radius)
            nx, ny, nz = rel[0] * inv_r, rel[1] * inv_r, rel[2] * inv_r
            su[sel] = np.arctan2(ny, nx) * f32(body.radius)
            sv[sel] = np.arccos(np.clip(nz, -1, 1)) * f32(body.radius)
            kf[sel] = 6 * k
            nrm[0][sel], nrm[1][sel], nrm[2][sel] = nx, ny, nz
    tu = su * tab.au[kf] + sv * tab.bu[kf] + tab.off_u[kf]
    tv = su * tab.av[kf] + sv * tab.bv[kf] + tab.off_v[kf]
    # mip level from the pixel footprint's long axis on the surface, in texels: ~ceil(log2(footprint)),
    # so that a pixel never spans more than ~1 texel of its level (no aliasing, also at grazing angles)
    d2 = rays.norm2
    cos_inc = np.abs(nrm[0] * d[0] + nrm[1] * d[1] + nrm[2] * d[2]) / rays.norm
    footprint = t * d2 * tab.texels_per_m[kf] / (f32(rays.focal) * np.maximum(cos_inc, f32(0.02)))
    _, expo = np.frexp(footprint)
    level = np.clip(expo, 0, LEVELS - 1)
    light = f32(lit.ambient) + f32(lit.sun) * np.maximum(
        nrm[0] * f32(lit.sun_direction[0]) + nrm[1] * f32(lit.sun_direction[1]) + nrm[2] * f32(lit.sun_direction[2]),
        f32(0.0),
    )
    if lit.point > 0:
        to = [f32(lit.point_position[i]) - hit[i] for i in range(3)]
        r2 = to[0] * to[0] + to[1] * to[1] + to[2] * to[2] + f32(0.05)
        cos_l = np.maximum(nrm[0] * to[0] + nrm[1] * to[1] + nrm[2] * to[2], f32(0.0))
        light += f32(lit.point) * cos_l / (r2 * np.sqrt(r2))
    return Surface(kf, level, tu, tv, light)


@dataclass
class Lookup:
    """Per-pixel texture addressing that depends only on face and mip level (reused between keys)."""

    size: np.ndarray  # (P,) float32 texels per side of the level
    inv_size: np.ndarray
    inv_scale: np.ndarray  # 2^-level
    origin_x: np.ndarray  # (P,) float32 atlas position of the level's first texel
    origin_y: np.ndarray
    gain: np.ndarray  # (P,3) float32 albedo


def lookup(scene: Scene, kf: np.ndarray, level: np.ndarray, atlas: TextureAtlas) -> Lookup:
    """Texture addressing of pixels seeing faces kf at mip levels `level`."""
    f32 = np.float32
    tab = material_tables(scene)
    size = (TILE >> level).astype(f32)
    flat = tab.tile[kf] * LEVELS + level
    return Lookup(
        size,
        f32(1.0) / size,
        size * f32(1.0 / TILE),
        atlas.origin_x[flat],
        atlas.origin_y[flat],
        np.take(tab.gain, kf, axis=0),
    )


def texture(
    tu: np.ndarray, tv: np.ndarray, light: np.ndarray, lk: Lookup, atlas: TextureAtlas, shape: tuple[int, int]
) -> np.ndarray:
    """Linear-light RGB radiance (P,3) float32: wrapped, mip-mapped texture lookup x albedo x irradiance."""
    half = np.float32(0.5)
    ou = (tu + half) * lk.inv_scale - half
    ov = (tv + half) * lk.inv_scale - half
    ou -= np.floor(ou * lk.inv_size) * lk.size
    ov -= np.floor(ov * lk.inv_size) * lk.size
    ou += lk.origin_x
    ov += lk.origin_y
    tex = cv2.remap(
        atlas.image, ou.reshape(shape), ov.reshape(shape), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    ).reshape(-1, 3)
    tex *= lk.gain
    tex *= light[:, None]
    return tex


def subset(rays: RayGrid, idx: np.ndarray) -> RayGrid:
    """The rays of the pixels idx (flat indices) as a 1 x len(idx) grid."""
    return RayGrid(rays.x[idx], rays.y[idx], 1, len(idx), rays.focal, rays.norm2[idx], rays.norm[idx])
