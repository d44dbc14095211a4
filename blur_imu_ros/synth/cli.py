"""`blur-imu-synth`: render training shards or record synthetic sequences as bags.

  blur-imu-synth samples --out DIR --count N [--seed S] [--workers 2] [--size 320x224]
  blur-imu-synth sequence --out BAG --frames N [--fps 30] [--seed S] [--preset mixed]
      [--exposure 0.01] [--size 320x240] [--storage sqlite3|mcap|ros1] [--encoding rgb8|mono8]
      [--compressed] [--depth] [--camera camera.yaml] [--lens MODEL=K1,K2,...] [--readout-time S]
  blur-imu-synth textures --texture-dir DIR [--texture-dir DIR2 ...] [--manifest FILE]

samples and sequence take the texture options too: --texture-dir DIR (repeatable; photos under it,
recursively, become texture tiles), --texture-split, --procedural-share, --tiles-per-photo
(docs/textures.md).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

import yaml

from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.undistort import Distortion, parse_distortion

from .bags import ENCODINGS, write_bag
from .photo_bank import SPLITS, find_photos, manifest
from .render import SynthConfig, use_one_opencv_thread
from .sequence import PRESETS, render_sequence
from .shards import CODECS, write_dataset
from .textures import TextureConfig


def parse_size(text: str) -> tuple[int, int]:
    """'WIDTHxHEIGHT' -> (width, height)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size {text!r} must be WIDTHxHEIGHT, e.g. 320x240") from None
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"size {text!r} too small; use at least 8x8")
    return w, h


def parse_lens(text: str) -> Distortion:
    """'MODEL=K1,K2,...' (camera_info's distortion_model and D) -> Distortion."""
    model, _, coeffs = text.partition("=")
    try:
        lens = parse_distortion(model.strip(), [float(v) for v in coeffs.split(",")] if coeffs else [])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--lens {text!r}: {exc}") from None
    if lens is None:
        raise argparse.ArgumentTypeError(f"--lens {text!r} has no non-zero coefficient; leave it out for a pinhole")
    return lens


def load_camera(path: str | Path) -> tuple[Intrinsics, int, int]:
    """Intrinsics and (width, height) from a YAML file with keys fx fy cx cy width height, or a ROS
    calibration file (image_width, image_height, camera_matrix.data)."""
    p = Path(path)
    if not p.is_file():
        raise SystemExit(f"camera file {p} not found; write a YAML with fx, fy, cx, cy, width, height")
    data = yaml.safe_load(p.read_text()) or {}
    try:
        if "camera_matrix" in data:
            k = data["camera_matrix"]["data"]
            intr = Intrinsics.from_k([float(v) for v in k])
            size = int(data["image_width"]), int(data["image_height"])
        else:
            intr = Intrinsics(float(data["fx"]), float(data["fy"]), float(data["cx"]), float(data["cy"]))
            size = int(data["width"]), int(data["height"])
    except (KeyError, TypeError, ValueError) as exc:
        raise SystemExit(
            f"camera file {p}: {exc!r}; it needs fx, fy, cx, cy, width, height (pixels) or a ROS "
            "calibration file with image_width, image_height and camera_matrix"
        ) from None
    intr.validate()
    return intr, size[0], size[1]


def texture_config(args: argparse.Namespace) -> TextureConfig:
    """The texture options as a TextureConfig (folders made absolute, so that sequence.yaml stays valid)."""
    dirs = tuple(str(Path(d).resolve()) for d in args.texture_dir or ())
    return TextureConfig(
        photo_dirs=dirs,
        split=args.texture_split,
        procedural_share=args.procedural_share,
        tiles_per_photo=args.tiles_per_photo,
    )


def _samples(args: argparse.Namespace) -> int:
    w, h = args.size
    cfg = SynthConfig(height=h, width=w, textures=texture_config(args))
    start = time.perf_counter()
    done = 0

    def progress(name: str, count: int, seconds: float) -> None:
        nonlocal done
        done += count
        rate = done / (time.perf_counter() - start)
        print(
            f"{name}: {count} samples in {seconds:.1f} s ({done}/{args.count}, {rate:.1f} samples/s overall)",
            flush=True,
        )

    index = write_dataset(
        args.out,
        args.count,
        args.seed,
        cfg,
        workers=args.workers,
        shard_size=args.shard_size,
        codec=args.codec,
        progress=progress,
    )
    size = sum(p.stat().st_size for p in Path(args.out).glob("shard_*.npz"))
    print(f"wrote {index} ({size / 1e6:.1f} MB, {size / max(args.count, 1) / 1e3:.0f} KB per sample)")
    return 0


def _sequence(args: argparse.Namespace) -> int:
    intr = None
    w, h = args.size or (320, 240)
    if args.camera:
        intr, cw, ch = load_camera(args.camera)
        if args.size and (w, h) != (cw, ch):
            intr = intr.scale(w / cw, h / ch)  # render at --size with the camera's field of view
        else:
            w, h = cw, ch
    cfg = SynthConfig(height=h, width=w, textures=texture_config(args))
    if Path(args.out).exists() and not args.overwrite:
        raise SystemExit(f"blur-imu-synth: error: {args.out} exists; delete it or pass --overwrite")
    if args.exposure is not None and args.exposure < 0:
        raise SystemExit("--exposure must be >= 0 seconds (0: sharp frames)")
    start = time.perf_counter()
    seq = render_sequence(
        args.seed,
        cfg,
        args.frames,
        args.fps,
        args.preset,
        args.exposure,
        intr,
        distortion=args.lens,
        readout_time=args.readout_time,
    )
    rendered = time.perf_counter() - start
    command = "blur-imu-synth " + " ".join(shlex.quote(a) for a in args.argv)
    info = write_bag(
        seq,
        args.out,
        storage=args.storage,
        encoding=args.encoding,
        compressed=args.compressed,
        jpeg_quality=args.jpeg_quality,
        command=command,
        overwrite=args.overwrite,
        depth=args.depth,
    )
    print(
        f"wrote {args.out} ({len(seq.frames)} frames, {w}x{h}, exposure {seq.exposure_time * 1e3:.1f} ms, "
        f"{args.fps:g} Hz, rendered in {rendered:.1f} s) and {info}"
    )
    return 0


def _textures(args: argparse.Namespace) -> int:
    photos = find_photos(args.texture_dir)
    record = manifest(photos)
    print(f"{len(photos)} photos; per source " + " / ".join(SPLITS) + ":")
    for source, counts in record["counts"].items():
        print(f"  {source}: " + " / ".join(str(counts[s]) for s in SPLITS))
    totals = [sum(c[s] for c in record["counts"].values()) for s in SPLITS]
    print("  all: " + " / ".join(map(str, totals)))
    if args.manifest:
        Path(args.manifest).parent.mkdir(parents=True, exist_ok=True)
        Path(args.manifest).write_text(yaml.safe_dump(record, sort_keys=False))
        print(f"wrote {args.manifest}")
    return 0


def add_texture_options(p: argparse.ArgumentParser, split: str) -> None:
    """--texture-dir and the options that shape the bank (defaults: TextureConfig)."""
    t = TextureConfig()
    p.add_argument(
        "--texture-dir",
        action="append",
        metavar="DIR",
        help="folder of photos (searched recursively) to texture the surfaces with; repeatable "
        "(default: procedural textures and scikit-image's sample photos)",
    )
    p.add_argument(
        "--texture-split",
        choices=[*SPLITS, "all"],
        default=split,
        help=f"which photos of the folders to use, split by each file's hash (default {split})",
    )
    p.add_argument(
        "--procedural-share",
        type=float,
        default=t.procedural_share,
        help=f"share of surfaces textured procedurally when photos are used (default {t.procedural_share})",
    )
    p.add_argument(
        "--tiles-per-photo",
        type=int,
        default=t.tiles_per_photo,
        help=f"texture tiles cut from each photo (default {t.tiles_per_photo})",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="blur-imu-synth", description=__doc__.split("\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("samples", help="render training samples into shards (DIR/shard_*.npz + dataset.yaml)")
    s.add_argument("--out", required=True, help="output folder (existing complete shards are kept: resume)")
    s.add_argument("--count", type=int, required=True, help="number of samples")
    s.add_argument("--seed", type=int, default=0, help="dataset seed (sample i uses a seed derived from it)")
    s.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    s.add_argument("--shard-size", type=int, default=256, help="samples per shard file (default 256)")
    s.add_argument("--size", type=parse_size, default=(320, 224), help="WIDTHxHEIGHT (default 320x224)")
    s.add_argument(
        "--codec",
        choices=sorted(CODECS),
        default="jpeg",
        help="image storage: jpeg (quality 95, 4:4:4, default), png or webp (lossless)",
    )
    add_texture_options(s, "train")
    s.set_defaults(func=_samples)
    q = sub.add_parser("sequence", help="record a rendered sequence with ground truth as a bag")
    q.add_argument("--out", required=True, help="bag path: a rosbag2 directory, or FILE.bag with --storage ros1")
    q.add_argument("--frames", type=int, default=15, help="number of frames (default 15)")
    q.add_argument("--fps", type=float, default=30.0, help="frame rate in Hz (default 30)")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--preset", choices=sorted(PRESETS), default="mixed", help="motion (default mixed)")
    q.add_argument("--exposure", type=float, default=None, help="exposure time in s (default: random 2-30 ms)")
    q.add_argument("--size", type=parse_size, default=None, help="WIDTHxHEIGHT (default 320x240 or the camera's)")
    q.add_argument("--camera", help="YAML with fx fy cx cy width height (or a ROS calibration file)")
    q.add_argument(
        "--lens",
        type=parse_lens,
        default=None,
        help="distorted lens, camera_info's model and D: plumb_bob=k1,k2,p1,p2,k3, "
        "rational_polynomial=k1,k2,p1,p2,k3,k4,k5,k6 or equidistant=k1,k2,k3,k4 (default: pinhole)",
    )
    q.add_argument(
        "--readout-time",
        type=float,
        default=0.0,
        help="rolling shutter: row r opens readout_time*r/height s after row 0 (default 0: global)",
    )
    q.add_argument("--storage", choices=["sqlite3", "mcap", "ros1"], default="sqlite3")
    q.add_argument("--encoding", choices=ENCODINGS, default="rgb8")
    q.add_argument("--compressed", action="store_true", help="write /camera/image_raw/compressed (jpeg) instead")
    q.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality with --compressed (default 90)")
    q.add_argument(
        "--depth",
        action="store_true",
        help="also write the rendered depth as an RGB-D camera's aligned depth (16UC1 mm)",
    )
    q.add_argument("--overwrite", action="store_true", help="replace an existing output")
    add_texture_options(q, "validation")
    q.set_defaults(func=_sequence)
    t = sub.add_parser("textures", help="list the photos of texture folders by source and split; write the manifest")
    t.add_argument("--texture-dir", action="append", required=True, metavar="DIR", help="folder of photos; repeatable")
    t.add_argument("--manifest", help="write the split record (YAML: every photo's path, sha256 and split) here")
    t.set_defaults(func=_textures)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    use_one_opencv_thread()
    try:
        return args.func(args)
    except (ValueError, FileExistsError, FileNotFoundError) as exc:
        print(f"blur-imu-synth: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
