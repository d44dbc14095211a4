"""`blur-imu-flow`: what the network makes of one photograph.

  blur-imu-flow IMAGE --fx FX --exposure-time S [--fy FY] [--cx CX] [--cy CY] [--model M.onnx] [--out PNG]

Runs the pipeline's single-frame steps on the photo (VisualImu.prepare and estimate_motion: centre crop to
the network's aspect, resize, network, motion-field solve), writes IMAGE_STEM.flow.png beside the image (the
network's input and its flow, coloured as the node's debug/flow topic: hue = orientation, brightness =
length, full at the largest vector), and prints the single-frame estimate. One frame cannot tell the
direction of time, so the velocities are printed as +-: the node resolves the sign from the neighbouring
frames. Intrinsics are those of the photo as given (pixels of IMAGE).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from .flow_image import OutputTap, flow_to_rgb
from .intrinsics import Intrinsics
from .model import ModelRunner, default_model_path
from .pipeline import VisualImu
from .preprocess import crop_resize, crop_to_aspect

ARROW_SPACING = 24  # px of the network input between drawn flow vectors


def flow_picture(small: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """(H, 2W, 3) uint8 RGB: the network input with the flow drawn as arrows, beside the flow's colouring.

    small: (H,W,3) network input; flow: (2,h,w) px of the input at the output grid (stride H/h).
    """
    height, width = small.shape[:2]
    colour = cv2.resize(flow_to_rgb(flow), (width, height), interpolation=cv2.INTER_NEAREST)
    arrows = small.copy()
    stride = height / flow.shape[1]
    for y in range(ARROW_SPACING // 2, height, ARROW_SPACING):
        for x in range(ARROW_SPACING // 2, width, ARROW_SPACING):
            u, v = flow[:, min(int(y / stride), flow.shape[1] - 1), min(int(x / stride), flow.shape[2] - 1)]
            if np.isfinite(u) and np.isfinite(v):  # the blur streak: half the vector each way
                p0 = (round(x - u / 2), round(y - v / 2))
                p1 = (round(x + u / 2), round(y + v / 2))
                cv2.line(arrows, p0, p1, (255, 255, 255), 1, cv2.LINE_AA)
                cv2.circle(arrows, (x, y), 1, (255, 64, 64), -1)
    return np.hstack([arrows, colour])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="blur-imu-flow",
        description=__doc__.split("\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__,
    )
    p.add_argument("image", type=Path, help="a photo (any format OpenCV reads)")
    p.add_argument("--fx", type=float, required=True, help="focal length x in pixels of IMAGE")
    p.add_argument("--fy", type=float, default=None, help="focal length y (px; default fx)")
    p.add_argument("--cx", type=float, default=None, help="principal point x (px; default (width-1)/2)")
    p.add_argument("--cy", type=float, default=None, help="principal point y (px; default (height-1)/2)")
    p.add_argument("--exposure-time", type=float, required=True, help="shutter time in s (EXIF ExposureTime)")
    p.add_argument("--model", type=Path, default=None, help="ONNX model (default: the shipped one)")
    p.add_argument("--out", type=Path, default=None, help="picture to write (default: IMAGE_STEM.flow.png beside it)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    bgr = cv2.imread(str(args.image), cv2.IMREAD_COLOR)
    if bgr is None:
        print(f"blur-imu-flow: error: cannot read {args.image} as an image", file=sys.stderr)
        return 2
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    height, width = rgb.shape[:2]
    intrinsics = Intrinsics(
        args.fx,
        args.fy or args.fx,
        (width - 1) / 2 if args.cx is None else args.cx,
        (height - 1) / 2 if args.cy is None else args.cy,
    )
    try:
        intrinsics.validate()
        tap = OutputTap(ModelRunner(args.model or default_model_path(), ("CPUExecutionProvider",), 0))
        vimu = VisualImu(args.exposure_time, model=tap)
        frame = vimu.prepare(rgb, 0.0, intrinsics)
        vimu.estimate_motion(frame)
        fit = vimu.blur_fit(frame)
    except (ValueError, FileNotFoundError) as exc:
        print(f"blur-imu-flow: error: {exc}", file=sys.stderr)
        return 2
    outputs = tap.last()
    if outputs is None:  # estimate_motion ran the network through the tap
        raise RuntimeError("the network's outputs were not recorded")
    flow, _ = outputs  # (2,h,w) px of the network input
    small, _ = crop_resize(rgb, intrinsics, *vimu.input_shape)
    out = args.out or args.image.with_name(f"{args.image.stem}.flow.png")
    cv2.imwrite(str(out), cv2.cvtColor(flow_picture(small, flow), cv2.COLOR_RGB2BGR))
    _, _, crop_h, crop_w = crop_to_aspect(height, width, *vimu.input_shape)
    to_photo = crop_w / vimu.input_shape[1]
    length = np.hypot(flow[0], flow[1])
    tau = args.exposure_time
    w, v = fit.rotation / tau, fit.translation / tau
    print(
        f"{args.image}: {width}x{height}, network input {vimu.input_shape[1]}x{vimu.input_shape[0]} "
        f"(centre crop {crop_w}x{crop_h}), fx {intrinsics.fx:g} px, exposure {tau * 1e3:g} ms"
    )
    print(
        f"flow across the exposure: median {np.nanmedian(length):.2f} px, max {np.nanmax(length):.2f} px of the "
        f"network input ({np.nanmedian(length) * to_photo:.1f} / {np.nanmax(length) * to_photo:.1f} px of the photo)"
    )
    print(
        f"angular velocity (rad/s, camera optical frame x right y down z forward; sign unknown from one frame): "
        f"+-[{w[0]:+.3f}, {w[1]:+.3f}, {w[2]:+.3f}], |w| = {np.linalg.norm(w):.3f}"
    )
    print(f"linear velocity (m/s, scale from the network's depth): +-[{v[0]:+.3f}, {v[1]:+.3f}, {v[2]:+.3f}]")
    print(f"solver residual {fit.residual_rms:.3f} px of the output grid; wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
