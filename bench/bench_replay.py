"""Replay throughput (frames/s): the recorded bags of test/data, and a 640x480 rgb8 bag.

    PYTHONPATH=. nice -n 10 .venv/bin/python bench/bench_replay.py [--model M.onnx] [--frames 150]

The whole replay is timed (bag reading, decoding, preprocessing, network, solve, direction check, CSV
and output-bag writing), as ``blur-imu-replay`` reports it in metrics.json. Prints a table; asserts nothing.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import yaml

from blur_imu_ros.bagio import EXPOSURE_TIME_KEY, OutputBag
from blur_imu_ros.decoding import encode_image
from blur_imu_ros.model import default_model_path
from blur_imu_ros.replay import ReplayOptions, replay

DATA = Path(__file__).resolve().parent.parent / "test" / "data"


def write_vga_bag(path: Path, frames: int, fps: float = 30.0) -> None:
    """A 640x480 rgb8 bag of a texture sliding 3 px per frame, with camera_info."""
    h, w = 480, 640
    bag = OutputBag(path, "sqlite3", custom_data={EXPOSURE_TIME_KEY: "0.01"})
    bag.add_topic("/camera/image_raw", "sensor_msgs/msg/Image")
    bag.add_topic("/camera/camera_info", "sensor_msgs/msg/CameraInfo")
    t = bag.typestore.types
    rng = np.random.default_rng(0)
    texture = (rng.random((h // 8 + 2, (w + 3 * frames) // 8 + 2, 3)) * 255).astype(np.uint8)
    texture = np.kron(texture, np.ones((8, 8, 1), np.uint8))  # 8 px blobs, so the frames are not pure noise
    for k in range(frames):
        ns = 1_700_000_000_000_000_000 + round(k / fps * 1e9)
        header = t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="camera_optical_frame"
        )
        fields = encode_image(np.ascontiguousarray(texture[:h, 3 * k : 3 * k + w]), "rgb8")
        fields["data"] = np.frombuffer(fields["data"], np.uint8)
        bag.write("/camera/image_raw", t["sensor_msgs/msg/Image"](header=header, **fields), ns)
        info = t["sensor_msgs/msg/CameraInfo"](
            header=header,
            height=h,
            width=w,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=np.array([500.0, 0, 319.5, 0, 500.0, 239.5, 0, 0, 1]),
            r=np.eye(3).reshape(9),
            p=np.zeros(12),
            binning_x=0,
            binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )
        bag.write("/camera/camera_info", info, ns)
    bag.close()


def bench(bag: Path, image_topic: str, model: Path, tmp: Path, threads: int) -> dict:
    out = tmp / f"out_{bag.name}"
    result = replay(
        ReplayOptions(
            input=bag,
            image_topic=image_topic,
            output=out,
            csv=tmp / f"{bag.name}.csv",
            model=model,
            num_threads=threads,
            progress=False,
            overwrite=True,
        )
    )
    return result.metrics


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=None, help="ONNX model (default: the shipped one)")
    parser.add_argument("--frames", type=int, default=150, help="frames of the 640x480 bag")
    parser.add_argument("--threads", type=int, default=2, help="onnxruntime threads")
    args = parser.parse_args()
    model = args.model or default_model_path()
    if not model.is_file():
        parser.error(f"model {model} not found; pass --model")
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_replay_") as tmp_name:
        tmp = Path(tmp_name)
        bags = sorted(p for p in DATA.iterdir() if (p / "metadata.yaml").is_file()) if DATA.is_dir() else []
        for bag in bags:
            seq = yaml.safe_load((bag / "sequence.yaml").read_text())
            m = bench(bag, seq["topics"]["image"], model, tmp, args.threads)
            rows.append((bag.name, f"{seq['width']}x{seq['height']}", m))
        vga = tmp / "vga"
        write_vga_bag(vga, args.frames)
        rows.append(("synthetic 640x480", "640x480", bench(vga, "/camera/image_raw", model, tmp, args.threads)))
    print(f"model: {model}  (onnxruntime threads: {args.threads})")
    print(
        f"{'bag':<22} {'size':>8} {'frames':>6} {'frames/s':>9} {'decode ms':>9} {'pipeline ms':>11} "
        f"{'network ms':>10} {'solve ms':>8}"
    )
    for name, size, m in rows:
        t = m["timing"]
        print(
            f"{name:<22} {size:>8} {m['frames_in']:>6} {m['fps']:>9.1f} {t['decode_ms_mean']:>9.2f} "
            f"{t['pipeline_ms_mean']:>11.2f} {t['inference_ms_mean']:>10.2f} {t['solve_ms_mean']:>8.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
