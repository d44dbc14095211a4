"""Texture bank: procedural textures and real photos, stored as a mip-mapped atlas in linear light.

Every texture is a square tile of TILE texels (RGB, linear light, [0, 1]). Each mip level of a
tile is stored with a one-texel wrapped border so that bilinear lookups with wrapped (tiled)
coordinates need no special case at the seam. All levels of all tiles live in one float32 image
so that a single cv2.remap call shades a whole sub-frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .photo_bank import bank_tiles

TILE = 256
LEVELS = 9  # 256, 128, ..., 1 texels

# Real photos that ship with scikit-image (no download needed); optional texture source.
SKIMAGE_PHOTOS = (
    "astronaut", "brick", "camera", "cat", "chelsea", "clock", "coffee", "coins", "grass", "gravel",
    "hubble_deep_field", "immunohistochemistry", "moon", "page", "retina", "rocket", "text", "cell",
    "colorwheel",
)  # fmt: skip


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0,1] to linear light."""
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Linear light in [0,1] to sRGB-encoded values in [0,1]."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055).astype(np.float32)


def _palette(rng: np.random.Generator, n: int) -> np.ndarray:
    """n random sRGB colours (n,3), with occasional greys and saturated colours."""
    base = rng.uniform(0.0, 1.0, size=(n, 3))
    if rng.random() < 0.3:
        base = np.repeat(base[:, :1], 3, axis=1) * rng.uniform(0.8, 1.2, size=(1, 3))
    return np.clip(base, 0, 1)


def _fractal_noise(rng: np.random.Generator, size: int) -> np.ndarray:
    """Multi-scale value noise in [0,1], periodic, with a random spectral slope."""
    out = np.zeros((size, size), np.float32)
    slope = rng.uniform(0.5, 1.5)
    cells = 2
    while cells <= size:
        grid = rng.normal(size=(cells, cells)).astype(np.float32)
        grid = np.tile(grid, (3, 3))
        up = cv2.resize(grid, (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC)[size : 2 * size, size : 2 * size]
        out += up * (cells ** (-slope))
        cells *= 2
    out -= out.min()
    return out / max(float(out.max()), 1e-6)


def _colourise(rng: np.random.Generator, field: np.ndarray) -> np.ndarray:
    """Map a scalar field in [0,1] through a random colour ramp -> (S,S,3) sRGB."""
    n = int(rng.integers(2, 5))
    stops = np.sort(rng.uniform(0, 1, n))
    stops[0], stops[-1] = 0.0, 1.0
    cols = _palette(rng, n)
    return np.stack([np.interp(field, stops, cols[:, c]) for c in range(3)], axis=-1).astype(np.float32)


def _coords(size: int) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:size, 0:size].astype(np.float32) / size
    return u, v


def _stripes(rng: np.random.Generator, size: int) -> np.ndarray:
    u, v = _coords(size)
    k = int(rng.integers(2, 24))
    direction = rng.choice([(1, 0), (0, 1), (1, 1), (1, -1), (2, 1)])
    phase = 2 * np.pi * k * (direction[0] * u + direction[1] * v)
    s = 0.5 + 0.5 * np.sin(phase)
    if rng.random() < 0.6:
        s = (s > rng.uniform(0.2, 0.8)).astype(np.float32)
    return _colourise(rng, s)


def _checkers(rng: np.random.Generator, size: int) -> np.ndarray:
    u, v = _coords(size)
    k = int(rng.choice([2, 4, 8, 16, 32]))
    c = ((np.floor(u * k) + np.floor(v * k)) % 2).astype(np.float32)
    cols = _palette(rng, 2)
    return (cols[0] * c[..., None] + cols[1] * (1 - c[..., None])).astype(np.float32)


def _dead_leaves(rng: np.random.Generator, size: int) -> np.ndarray:
    """Occluding disks with power-law radii (scale-invariant statistics of natural images)."""
    img = np.zeros((size, size, 3), np.float32)
    img[:] = _palette(rng, 1)[0]
    rmin, rmax = 2.0, size / 4
    n = int(rng.integers(300, 1200))
    radii = (rmin**-2 + rng.random(n) * (rmax**-2 - rmin**-2)) ** -0.5
    centres = rng.uniform(0, size, size=(n, 2))
    cols = _palette(rng, n)
    for (x, y), r, c in zip(centres, radii, cols, strict=True):
        cv2.circle(img, (int(x), int(y)), int(r), tuple(float(a) for a in c), -1, lineType=cv2.LINE_AA)
    return img


def _gradient(rng: np.random.Generator, size: int) -> np.ndarray:
    u, v = _coords(size)
    if rng.random() < 0.5:
        a = rng.uniform(0, 2 * np.pi)
        s = 0.5 + 0.5 * np.sin(2 * np.pi * (np.cos(a) * u + np.sin(a) * v))
    else:
        s = 0.5 + 0.5 * np.cos(2 * np.pi * np.hypot(u - 0.5, v - 0.5) * rng.uniform(1, 4))
    s = s + 0.15 * (_fractal_noise(rng, size) - 0.5)
    return _colourise(rng, np.clip(s, 0, 1))


def _bricks(rng: np.random.Generator, size: int) -> np.ndarray:
    rows = int(rng.choice([4, 8, 16]))
    img = np.empty((size, size, 3), np.float32)
    img[:] = _palette(rng, 1)[0]
    h = size // rows
    w = 2 * h
    cols = _palette(rng, 3)
    gap = max(1, h // 8)
    for r in range(rows):
        off = (r % 2) * (w // 2)
        for x0 in range(-w, size + w, w):
            c = cols[rng.integers(0, 3)] * rng.uniform(0.8, 1.1)
            cv2.rectangle(img, (x0 + off + gap, r * h + gap), (x0 + off + w - gap, (r + 1) * h - gap), c.tolist(), -1)
    noise = _fractal_noise(rng, size)[..., None]
    return np.clip(img * (0.75 + 0.5 * noise), 0, 1).astype(np.float32)


def _rectangles(rng: np.random.Generator, size: int) -> np.ndarray:
    img = np.empty((size, size, 3), np.float32)
    img[:] = _palette(rng, 1)[0]
    for _ in range(int(rng.integers(20, 120))):
        x0, y0 = rng.integers(0, size, 2)
        w, h = rng.integers(4, size // 3, 2)
        cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + w), int(y0 + h)), _palette(rng, 1)[0].tolist(), -1)
    return img


def _noise(rng: np.random.Generator, size: int) -> np.ndarray:
    return _colourise(rng, _fractal_noise(rng, size))


PROCEDURAL = (_fractal_noise, _stripes, _checkers, _dead_leaves, _gradient, _bricks, _rectangles, _noise)


def _photo(rng: np.random.Generator, name: str, size: int) -> np.ndarray | None:
    try:
        import skimage.data
    except ImportError:
        return None
    try:
        img = np.asarray(getattr(skimage.data, name)())
    except Exception:  # a photo that needs a download (pooch) or is missing: skip it
        return None
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3].astype(np.float32) / 255.0
    h, w = img.shape[:2]
    side = int(min(h, w) * rng.uniform(0.4, 1.0))
    y0, x0 = int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1))
    return cv2.resize(img[y0 : y0 + side, x0 : x0 + side], (size, size), interpolation=cv2.INTER_AREA)


@dataclass
class TextureAtlas:
    """All tiles and mip levels in one linear-light float32 image.

    origin[k, l] is the top-left texel (x, y) of level l of tile k inside its wrapped border;
    level l has TILE >> l texels per side.
    """

    image: np.ndarray  # (H, W, 3) float32 linear light
    origin: np.ndarray  # (num_tiles, LEVELS, 2) float32
    num_tiles: int
    # physical[k]: which packed tile texture id k shows. Ids are what scenes draw uniformly; repeating
    # tiles among them sets the share of each kind (TextureConfig.procedural_share). Default: identity.
    physical: np.ndarray | None = None

    @property
    def origin_x(self) -> np.ndarray:
        """Flat (num_tiles * LEVELS,) x origins, index tile * LEVELS + level."""
        return self._flat[0]

    @property
    def origin_y(self) -> np.ndarray:
        return self._flat[1]

    def __post_init__(self) -> None:
        if self.physical is None:
            self.physical = np.arange(self.num_tiles)
        flat = self.origin.reshape(-1, 2)
        self._flat = (np.ascontiguousarray(flat[:, 0]), np.ascontiguousarray(flat[:, 1]))


MAX_ATLAS_SIDE = 32766  # cv2.remap takes source images under SHRT_MAX (32767) pixels a side


def build_atlas(tiles: list[np.ndarray], physical: np.ndarray | None = None) -> TextureAtlas:
    """Pack sRGB tiles (TILE, TILE, 3) into a mip-mapped linear-light atlas; physical: the tile of each
    texture id (default: one id per tile)."""
    cols = 8
    slot_w = sum((TILE >> lev) + 2 for lev in range(LEVELS))
    slot_h = TILE + 2
    rows = (len(tiles) + cols - 1) // cols
    if rows * slot_h > MAX_ATLAS_SIDE:
        raise ValueError(
            f"{len(tiles)} texture tiles exceed the atlas' limit of {cols * (MAX_ATLAS_SIDE // slot_h)}; "
            "use fewer photos or a smaller --tiles-per-photo"
        )
    atlas = np.zeros((rows * slot_h, cols * slot_w, 3), np.float32)
    origin = np.zeros((len(tiles), LEVELS, 2), np.float32)
    for k, tile in enumerate(tiles):
        level = srgb_to_linear(np.clip(tile, 0, 1))
        x = (k % cols) * slot_w
        y = (k // cols) * slot_h
        for lev in range(LEVELS):
            s = TILE >> lev
            if lev > 0:
                level = cv2.resize(level, (s, s), interpolation=cv2.INTER_AREA)
            atlas[y : y + s + 2, x : x + s + 2] = cv2.copyMakeBorder(level, 1, 1, 1, 1, cv2.BORDER_WRAP)
            origin[k, lev] = (x + 1, y + 1)
            x += s + 2
    if physical is None:
        return TextureAtlas(atlas, origin, len(tiles))
    return TextureAtlas(atlas, origin[physical], len(physical), physical)


def make_tiles(seed: int, num_procedural: int = 48, photos: bool = True) -> list[np.ndarray]:
    """The texture bank's tiles (sRGB, [0,1]): procedural ones, then photo crops when scikit-image is present."""
    rng = np.random.default_rng(seed)
    tiles: list[np.ndarray] = []
    for i in range(num_procedural):
        maker = PROCEDURAL[i % len(PROCEDURAL)]
        tile = maker(rng, TILE)
        if tile.ndim == 2:
            tile = _colourise(rng, tile)
        tiles.append(np.ascontiguousarray(tile, dtype=np.float32))
    if photos:
        for name in SKIMAGE_PHOTOS:
            photo = _photo(rng, name, TILE)
            if photo is not None:
                tiles.append(photo)
    return tiles


@dataclass(frozen=True)
class TextureConfig:
    """Where the renderer's surface textures come from.

    Without photo_dirs: `procedural` procedural tiles and scikit-image's sample photos (skimage_photos),
    each tile equally likely. With photo_dirs (folders of photos, searched recursively): the procedural
    tiles and tiles_per_photo tiles from every photo of `split` (photo_bank: train, validation,
    development or all); a surface then shows a procedural tile with probability procedural_share.
    """

    seed: int = 0  # of the procedural tiles
    procedural: int = 48
    skimage_photos: bool = True
    photo_dirs: tuple[str, ...] = ()
    split: str = "train"
    procedural_share: float = 0.2
    tiles_per_photo: int = 4

    def validate(self) -> None:
        if not 0.0 <= self.procedural_share <= 1.0:
            raise ValueError(f"procedural_share {self.procedural_share} must lie in [0, 1]")
        if self.photo_dirs and self.procedural_share > 0 and self.procedural < 1:
            raise ValueError("procedural_share > 0 needs procedural tiles (procedural >= 1)")


IDS_PER_TILE = 100  # texture ids per packed tile: draws follow procedural_share within 1 %


def texture_ids(num_procedural: int, num_photo: int, procedural_share: float) -> np.ndarray:
    """physical tile of each texture id: procedural tiles (0..num_procedural-1) take procedural_share of
    the ids, photo tiles (after them) the rest, each kind's tiles equally often."""
    total = IDS_PER_TILE * (num_procedural + num_photo)
    n_proc = round(procedural_share * total)
    return np.concatenate([np.arange(n_proc) % max(num_procedural, 1),
                           num_procedural + np.arange(total - n_proc) % num_photo])  # fmt: skip


def texture_tiles(cfg: TextureConfig) -> tuple[list[np.ndarray], np.ndarray | None]:
    """The packed tiles (sRGB, [0, 1]) and the texture ids' tiles (None: one id per tile)."""
    cfg.validate()
    if not cfg.photo_dirs:
        return make_tiles(cfg.seed, cfg.procedural, cfg.skimage_photos), None
    photos = bank_tiles(cfg.photo_dirs, cfg.split, cfg.tiles_per_photo, TILE).tiles
    tiles = make_tiles(cfg.seed, cfg.procedural, photos=False) + photos
    return tiles, texture_ids(cfg.procedural, len(photos), cfg.procedural_share)


_ATLAS_CACHE: dict[TextureConfig, TextureAtlas] = {}


def texture_atlas(cfg: TextureConfig | None = None) -> TextureAtlas:
    """The process-wide texture atlas of a texture configuration (built once: ~1 s, more with photos)."""
    key = cfg or TextureConfig()
    if key not in _ATLAS_CACHE:
        _ATLAS_CACHE[key] = build_atlas(*texture_tiles(key))
    return _ATLAS_CACHE[key]
