"""Compact on-disk training sets: shards of rendered samples, written by parallel workers.

A shard `shard_NNNNN.npz` holds `shard_size` samples:
- the blurred image, encoded with CODECS[codec]: by default JPEG quality 95 without chroma
  subsampling (near-lossless; noisy frames do not compress losslessly below ~150 KB), or
  lossless PNG / WebP;
- the z-depth at the first and the last sub-frame as 16-bit PNGs of inverse depth
  (q = round(DEPTH_Q / depth), depth >= 0.1 m; 0.15 % resolution at 10 m);
- intrinsics, exposure time, relative pose, mid-exposure velocities, per-sample seeds.
Flow (both ways) and validity are not stored: they follow exactly from the two depth maps and
the relative pose (groundtruth.flow_and_validity), and are recomputed when a sample is read,
so a sample costs ~40-70 KB (jpeg) instead of ~1 MB. `dataset.yaml` beside the shards records the
configuration, the seed and the shard list. Sample i of a set made with seed S is rendered with
seed sample_seed(S, i), independent of the number of workers.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import yaml

from blur_imu_ros.intrinsics import Intrinsics

from .groundtruth import flow_and_validity
from .render import Sample, SynthConfig, render_training_sample, use_one_opencv_thread
from .rotations import exp_so3
from .textures import texture_atlas

DEPTH_Q = 6553.5  # inverse-depth quantisation: q = DEPTH_Q / depth (m)
CODECS = {
    # lossless, ~100-200 KB per noisy 224x320 frame (OpenCV 5 defaults to the RLE strategy: set zlib's default)
    "png": (".png", [cv2.IMWRITE_PNG_COMPRESSION, 6, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_DEFAULT]),
    "webp": (".webp", [cv2.IMWRITE_WEBP_QUALITY, 101]),  # 101: lossless, ~15 % smaller, slow to encode
    # near-lossless (PSNR ~45 dB, below the simulated sensor noise), ~30-60 KB: the default
    "jpeg": (
        ".jpg",
        [cv2.IMWRITE_JPEG_QUALITY, 95, cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444],
    ),
}


def sample_seed(dataset_seed: int, index: int) -> int:
    """Seed of sample `index` in the set made with `dataset_seed` (well mixed, non-overlapping)."""
    return int(np.random.SeedSequence([dataset_seed, index]).generate_state(1, np.uint64)[0])


def _encode(img: np.ndarray, codec: str) -> np.ndarray:
    ext, params = CODECS[codec]
    ok, buf = cv2.imencode(ext, img, params)
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {codec} image; try --codec png")
    return buf.ravel()


def _pack(blobs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.concatenate([[0], np.cumsum([len(b) for b in blobs])]).astype(np.int64)
    return np.concatenate(blobs).astype(np.uint8), offsets


def encode_depth(depth: np.ndarray) -> np.ndarray:
    q = np.clip(np.round(DEPTH_Q / np.maximum(depth, 1e-6)), 1, 65535).astype(np.uint16)
    return _encode(q, "png")


def _imdecode(buf: np.ndarray, flags: int) -> np.ndarray:
    """cv2.imdecode, raising ValueError for bytes that do not decode (a corrupt shard)."""
    image = cv2.imdecode(buf, flags)
    if image is None:
        raise ValueError("a shard's image bytes do not decode: the shard is corrupt, render it again")
    return image


def decode_depth(buf: np.ndarray) -> np.ndarray:
    q = _imdecode(buf, cv2.IMREAD_UNCHANGED)
    return (DEPTH_Q / q.astype(np.float32)).astype(np.float32)


def samples_to_arrays(samples: list[Sample], seeds: list[int], codec: str) -> dict:
    """Arrays of one shard (see module docstring)."""
    images = [_encode(np.ascontiguousarray(s.image[..., ::-1]), codec) for s in samples]
    d0 = [encode_depth(s.depth) for s in samples]
    d1 = []
    for s in samples:
        if s.depth_last is None:
            raise ValueError("a shard sample needs depth_last, the depth at the exposure's last sub-frame")
        d1.append(encode_depth(s.depth_last))
    out: dict[str, np.ndarray] = {}
    out["image_bytes"], out["image_offsets"] = _pack(images)
    out["depth_first_bytes"], out["depth_first_offsets"] = _pack(d0)
    out["depth_last_bytes"], out["depth_last_offsets"] = _pack(d1)
    out["intrinsics"] = np.array(
        [[s.intrinsics.fx, s.intrinsics.fy, s.intrinsics.cx, s.intrinsics.cy] for s in samples]
    )
    for name in ("translation", "rotation", "angular_velocity", "linear_velocity"):
        out[name] = np.stack([getattr(s, name) for s in samples]).astype(np.float64)
    out["exposure_time"] = np.array([s.exposure_time for s in samples], np.float64)
    out["num_subframes"] = np.array([s.num_subframes for s in samples], np.int32)
    out["seed"] = np.array(seeds, np.uint64)
    out["codec"] = np.array(codec)
    return out


class Shard:
    """Random access to the samples of one shard file (arrays held in memory, decoded per item)."""

    def __init__(self, path: str | os.PathLike) -> None:
        with np.load(path, allow_pickle=False) as data:
            self._data = {k: data[k] for k in data.files}
        self.path = Path(path)

    def __len__(self) -> int:
        return len(self._data["exposure_time"])

    def _blob(self, name: str, i: int) -> np.ndarray:
        off = self._data[f"{name}_offsets"]
        return self._data[f"{name}_bytes"][off[i] : off[i + 1]]

    def __getitem__(self, i: int) -> Sample:
        if not 0 <= i < len(self):
            raise IndexError(f"sample {i} out of range: {self.path} holds {len(self)}")
        d = self._data
        image = _imdecode(self._blob("image", i), cv2.IMREAD_COLOR)[..., ::-1].copy()
        depth0 = decode_depth(self._blob("depth_first", i))
        depth1 = decode_depth(self._blob("depth_last", i))
        intr = Intrinsics(*(float(v) for v in d["intrinsics"][i]))
        rot_m = exp_so3(d["rotation"][i])
        t = d["translation"][i]
        flow_fw, valid = flow_and_validity(depth0, depth1, intr, rot_m, t)
        flow_bw, _ = flow_and_validity(depth1, depth0, intr, rot_m.T, -rot_m.T @ t)
        return Sample(
            image=image, depth=depth0, flow_fw=flow_fw, flow_bw=flow_bw, valid=valid, intrinsics=intr,
            exposure_time=float(d["exposure_time"][i]), translation=t.copy(), rotation=d["rotation"][i].copy(),
            angular_velocity=d["angular_velocity"][i].copy(), linear_velocity=d["linear_velocity"][i].copy(),
            num_subframes=int(d["num_subframes"][i]), depth_last=depth1,
        )  # fmt: skip


def render_shard(task: tuple[Path, int, int, int, SynthConfig, str]) -> tuple[str, int, float]:
    """Render and write one shard (worker entry point); returns (file name, samples, seconds)."""
    path, dataset_seed, first, count, config, codec = task
    start = time.perf_counter()
    seeds = [sample_seed(dataset_seed, first + i) for i in range(count)]
    samples = [render_training_sample(s, config) for s in seeds]
    arrays = samples_to_arrays(samples, seeds, codec)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
    return path.name, count, time.perf_counter() - start


def write_dataset(
    out_dir: str | os.PathLike,
    count: int,
    seed: int,
    config: SynthConfig | None = None,
    workers: int = 2,
    shard_size: int = 256,
    codec: str = "jpeg",
    progress: Callable[[str, int, float], None] | None = None,
) -> Path:
    """Render `count` samples into shards under out_dir with `workers` processes; existing
    complete shards are kept (resume). Returns the path of dataset.yaml."""
    cfg = config or SynthConfig()
    cfg.validate()
    if count <= 0 or shard_size <= 0 or workers <= 0:
        raise ValueError("count, shard_size and workers must be positive")
    if codec not in CODECS:
        raise ValueError(f"unknown image codec {codec!r}; use one of {sorted(CODECS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tasks = []
    for k, first in enumerate(range(0, count, shard_size)):
        path = out / f"shard_{k:05d}.npz"
        if not path.exists():
            tasks.append((path, seed, first, min(shard_size, count - first), cfg, codec))
    texture_atlas(cfg.textures)  # the photos' errors show here, before any worker starts
    if tasks:
        if workers == 1:
            results = map(render_shard, tasks)
            for r in results:
                if progress:
                    progress(*r)
        else:
            # forkserver, not fork: a child forked from a process whose OpenCV thread pool is running (any
            # caller that used OpenCV before) deadlocks in OpenCV; each worker builds its own texture atlas
            ctx = multiprocessing.get_context("forkserver")
            with ctx.Pool(workers, initializer=use_one_opencv_thread) as pool:
                for r in pool.imap_unordered(render_shard, tasks):
                    if progress:
                        progress(*r)
    shards = sorted(p.name for p in out.glob("shard_*.npz") if not p.name.endswith(".tmp.npz"))
    index = {
        "format": "blur_imu_ros.synth shards v1",
        "count": count,
        "seed": seed,
        "shard_size": shard_size,
        "codec": codec,
        "height": cfg.height,
        "width": cfg.width,
        "shards": shards,
        "config": dataclasses.asdict(cfg),
    }
    path = out / "dataset.yaml"
    path.write_text(yaml.safe_dump(index, sort_keys=False))
    return path


def read_dataset(path: str | os.PathLike) -> tuple[dict, list[Path]]:
    """dataset.yaml (or its folder) -> (index, shard paths)."""
    p = Path(path)
    if p.is_dir():
        p = p / "dataset.yaml"
    if not p.exists():
        raise FileNotFoundError(f"{p} not found: write the set with `blur-imu-synth samples --out DIR` first")
    index = yaml.safe_load(p.read_text())
    return index, [p.parent / s for s in index["shards"]]
