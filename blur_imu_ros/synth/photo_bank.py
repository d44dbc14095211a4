"""Photographs as texture tiles: found in folders, split by source image, cut into seamless tiles.

Every photo belongs to one split, decided by the SHA-256 of its file's bytes (split_of): the same
file lands in the same split wherever it lies, identical copies count once, and renders for the
validation and development splits use photos that no training render sees. Tiles are square crops
at random scales (a quarter of the photo's short side to all of it), resized with area averaging
and made periodic by cross-fading a band at the right and bottom edges with the pixels beyond
them, so that wrapped texture lookups show no seam. They stay sRGB-encoded in [0, 1]; the atlas
linearises them (textures.build_atlas).
"""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".webp", ".tif", ".tiff", ".bmp")
SPLITS = ("train", "validation", "development")
SPLIT_FRACTIONS = (0.7, 0.15, 0.15)  # of the photos, by hash
SEAM_BAND = 1 / 8  # share of a tile's side cross-faded to make it periodic
MIN_SCALE = 0.25  # smallest crop side, as a share of the photo's short side


@dataclass(frozen=True)
class Photo:
    """One source image of the bank. source: the sub-folder of the texture folder it lies in
    (for `make textures`, the package it came from), or the folder's own name."""

    path: Path
    source: str
    sha256: str
    split: str


def split_of(sha256: str) -> str:
    """The split of a photo from the hex SHA-256 of its bytes (uniform in [0, 1) -> SPLIT_FRACTIONS)."""
    u = int(sha256[:16], 16) / 2**64
    edges = np.cumsum(SPLIT_FRACTIONS)
    return SPLITS[min(int(np.searchsorted(edges, u, side="right")), len(SPLITS) - 1)]


def find_photos(folders: Iterable[str | Path]) -> list[Photo]:
    """All photos under the folders (recursively, sorted by path), identical files once."""
    photos: list[Photo] = []
    seen: set[str] = set()
    for folder in map(Path, folders):
        if not folder.is_dir():
            raise FileNotFoundError(
                f"texture folder {folder} not found; pass a folder of photos "
                "(or run `make textures` for data/textures/photos)"
            )
        found = sorted(p for p in folder.rglob("*") if p.suffix.lower() in PHOTO_SUFFIXES and p.is_file())
        if not found:
            raise ValueError(f"texture folder {folder} holds no photos ({', '.join(PHOTO_SUFFIXES)})")
        for path in found:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
            if digest in seen:
                continue
            seen.add(digest)
            rel = path.relative_to(folder).parts
            photos.append(Photo(path, rel[0] if len(rel) > 1 else folder.name, digest, split_of(digest)))
    return photos


def select(photos: list[Photo], split: str) -> list[Photo]:
    """The photos of one split ("all": every photo)."""
    if split not in (*SPLITS, "all"):
        raise ValueError(f"unknown texture split {split!r}; use one of {', '.join(SPLITS)} or all")
    chosen = photos if split == "all" else [p for p in photos if p.split == split]
    if not chosen:
        raise ValueError(f"no photo of the {split} split among {len(photos)}; add photos or use --texture-split all")
    return chosen


def load_photo(path: Path) -> np.ndarray:
    """(H, W, 3) float32 RGB, sRGB-encoded in [0, 1] (grey photos repeated, alpha dropped)."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"OpenCV cannot read {path}; convert it to PNG or JPEG or remove it from the folder")
    return bgr[..., ::-1].astype(np.float32) / np.float32(255.0)


def seamless(block: np.ndarray, band: int) -> np.ndarray:
    """(S + band, S + band, C) -> periodic (S, S, C): the first `band` rows and columns fade from the
    pixels just beyond the far edge (continuous across the wrap) to their own."""
    size = block.shape[0] - band
    ramp = (np.arange(band, dtype=np.float32) / band)[:, None]  # 0 at the wrap: exactly continuous there
    out = block.copy()
    out[:band] = out[:band] * ramp[..., None] + out[size:] * (1 - ramp[..., None])
    out = out[:size]
    out[:, :band] = out[:, :band] * ramp.T[..., None] + out[:, size:] * (1 - ramp.T[..., None])
    return np.ascontiguousarray(out[:, :size])


def photo_tiles(image: np.ndarray, rng: np.random.Generator, count: int, size: int) -> list[np.ndarray]:
    """`count` periodic (size, size, 3) tiles from square crops of random scale and place."""
    h, w = image.shape[:2]
    band = max(1, round(size * SEAM_BAND))
    short = min(h, w)
    tiles = []
    for _ in range(count):
        side = int(short * np.exp(rng.uniform(np.log(MIN_SCALE), 0.0)))
        side = max(min(side, short), 8)
        y0, x0 = int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1))
        crop = image[y0 : y0 + side, x0 : x0 + side]
        interpolation = cv2.INTER_AREA if side >= size + band else cv2.INTER_CUBIC
        block = np.clip(cv2.resize(crop, (size + band, size + band), interpolation=interpolation), 0, 1)
        tiles.append(seamless(block, band))
    return tiles


@dataclass
class PhotoTiles:
    """The tiles of a set of photos: tiles[i] was cut from photos[owner[i]]."""

    photos: list[Photo]
    tiles: list[np.ndarray]  # (S, S, 3) float32 sRGB in [0, 1]
    owner: np.ndarray  # (len(tiles),) int


def bank_tiles(folders: Iterable[str | Path], split: str, tiles_per_photo: int, size: int) -> PhotoTiles:
    """Tiles of the photos of one split under the folders; deterministic per photo (seeded by its hash)."""
    if tiles_per_photo < 1:
        raise ValueError("tiles_per_photo must be >= 1")
    photos = select(find_photos(folders), split)
    tiles: list[np.ndarray] = []
    owner: list[int] = []
    for k, photo in enumerate(photos):
        rng = np.random.default_rng(int(photo.sha256[:16], 16))
        cut = photo_tiles(load_photo(photo.path), rng, tiles_per_photo, size)
        tiles += cut
        owner += [k] * len(cut)
    return PhotoTiles(photos, tiles, np.array(owner, np.int64))


def manifest(photos: list[Photo], root: Path | None = None) -> dict:
    """The split record: counts by source and split, and every photo's path, hash and split."""
    counts: dict[str, Counter] = {}
    for p in photos:
        counts.setdefault(p.source, Counter())[p.split] += 1
    fractions = dict(zip(SPLITS, SPLIT_FRACTIONS, strict=True))
    return {
        "split_rule": f"sha256 of the file's bytes, first 64 bits / 2^64 -> {fractions}",
        "counts": {s: {k: c.get(k, 0) for k in SPLITS} for s, c in sorted(counts.items())},
        "photos": [{"path": str(p.path.relative_to(root) if root else p.path), "source": p.source,
                    "sha256": p.sha256, "split": p.split} for p in photos],
    }  # fmt: skip
