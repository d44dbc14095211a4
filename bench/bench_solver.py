"""Per-frame cost of the motion-field solve and the direction check (prints figures, asserts nothing).

What one frame costs the pipeline after the network, at a 224x320 model input whose outputs lie
on a 1/4 grid (56x80): solve_motion_field on that grid, then the direction check on small gray
copies (default 112x160, half the input): depth resized to that size, the fitted motion's flow
synthesised there (flow_from_motion), the frame's gray copy (gray_small) and resolve_direction
against the previous and the next frame, and MotionFit.negated() when the check says the flow
runs backwards (for the rigid model that re-solves the flipped flow: about every other frame
for a network whose flow sign is arbitrary; the synthetic frames here draw both signs).

    PYTHONPATH=. nice -n 10 .venv/bin/python bench/bench_solver.py [--frames 500] [--check 112x160]
"""

from __future__ import annotations

import argparse
import itertools
import os
import time

import cv2
import numpy as np

from blur_imu_ros.disambiguation import gray_small, resolve_direction
from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.solver import flow_from_motion, solve_motion_field

INPUT = (224, 320)  # model input (h, w)
STRIDE = 4  # model output stride: 56x80 grid
TAU = 0.01  # s
DT = 1 / 30  # s
# The pipeline's defaults (PipelineConfig): border_crop 0.05, sample_stride 1, Huber at 1 px, 3 IRLS steps.
SOLVER_OPTIONS = dict(border_crop=0.05, sample_stride=1, robust_loss="huber", robust_scale=1.0, irls_iterations=3)


def synthetic_frame(rng: np.random.Generator, intrinsics: Intrinsics):
    """A textured RGB input, a smooth depth map and the exact flow of a random motion on the grid."""
    h, w = INPUT
    rgb = np.clip(cv2.GaussianBlur(rng.uniform(0, 255, (h, w, 3)), (0, 0), 2.0) * 3 - 255, 0, 255).astype(np.uint8)
    gh, gw = h // STRIDE, w // STRIDE
    grid = intrinsics.scale(1 / STRIDE, 1 / STRIDE)
    depth = cv2.resize(np.exp(rng.uniform(0.0, 2.3, (6, 8))), (gw, gh), interpolation=cv2.INTER_LINEAR)
    omega, vel = rng.normal(size=3) * 1.5, rng.normal(size=3) * 0.5
    rot, _ = cv2.Rodrigues(omega * TAU)
    v, u = np.mgrid[0:gh, 0:gw].astype(np.float64)
    pts = np.stack([(u - grid.cx) / grid.fx * depth, (v - grid.cy) / grid.fy * depth, depth])
    p1 = np.tensordot(rot.T, pts - (vel * TAU)[:, None, None], axes=1)
    flow = np.stack([grid.fx * p1[0] / p1[2] + grid.cx - u, grid.fy * p1[1] / p1[2] + grid.cy - v])
    noisy = (flow + rng.normal(0, 0.2, flow.shape)) * rng.choice([-1.0, 1.0])
    return rgb, depth.astype(np.float32), noisy.astype(np.float32), grid


def percentiles(samples: list[float]) -> str:
    ms = np.array(samples) * 1e3
    return f"median {np.median(ms):6.3f} ms   p99 {np.percentile(ms, 99):6.3f} ms   min {ms.min():6.3f} ms"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=500)
    parser.add_argument("--check", default="112x160", help="gray copy size HxW for the direction check")
    parser.add_argument("--flow-sign", default="consistent", choices=("consistent", "per_pixel"))
    parser.add_argument("--motion-model", default="rigid", choices=("rigid", "linear"))
    parser.add_argument("--sample-stride", type=int, default=SOLVER_OPTIONS["sample_stride"])
    parser.add_argument("--robust-loss", default=SOLVER_OPTIONS["robust_loss"], choices=("none", "huber", "cauchy"))
    args = parser.parse_args()
    ch, cw = (int(s) for s in args.check.lower().split("x"))
    rng = np.random.default_rng(0)
    intrinsics = Intrinsics(260.0, 255.0, 159.5, 111.5)
    check_intr = intrinsics.scale(cw / INPUT[1], ch / INPUT[0])
    frames = [synthetic_frame(rng, intrinsics) for _ in range(8)]
    grays = [gray_small(f[0], (ch, cw)) for f in frames]
    options = dict(SOLVER_OPTIONS, flow_sign=args.flow_sign, motion_model=args.motion_model,
                   sample_stride=args.sample_stride, robust_loss=args.robust_loss)  # fmt: skip

    names = ("solve", "check flow", "gray copy", "direction", "total")
    wall: dict[str, list[float]] = {k: [] for k in names}
    cpu_start = 0.0
    for i in range(args.frames + 20):
        if i == 20:  # after warm-up
            cpu_start = time.process_time()
        rgb, depth, flow, grid = frames[i % len(frames)]
        j = i % len(frames)
        marks = [time.perf_counter()]
        fit = solve_motion_field(flow, depth, grid, **options)
        marks.append(time.perf_counter())
        check_depth = cv2.resize(depth, (cw, ch), interpolation=cv2.INTER_LINEAR)
        check_flow = flow_from_motion(check_depth, check_intr, fit.translation, fit.rotation)
        marks.append(time.perf_counter())
        gray = gray_small(rgb, (ch, cw))
        marks.append(time.perf_counter())
        check = resolve_direction(
            gray, check_flow, TAU,
            previous=grays[j - 1], dt_previous=DT, following=grays[(j + 1) % len(frames)], dt_following=DT,
        )  # fmt: skip
        if check.sign < 0:
            fit = fit.negated()  # the rigid model re-solves the flipped flow here
        marks.append(time.perf_counter())
        if i >= 20:
            for key, (a, b) in zip(names, [*itertools.pairwise(marks), (marks[0], marks[-1])], strict=True):
                wall[key].append(b - a)
    cpu_per_frame = (time.process_time() - cpu_start) / args.frames

    print(f"solver + direction check per frame, {args.frames} frames, input {INPUT[0]}x{INPUT[1]}, "
          f"grid {INPUT[0] // STRIDE}x{INPUT[1] // STRIDE}, check {ch}x{cw}, {options}")  # fmt: skip
    for key in names:
        print(f"  {key:<11} {percentiles(wall[key])}")
    print(f"  process CPU time per frame {cpu_per_frame * 1e3:.3f} ms; load average {os.getloadavg()[0]:.2f} "
          f"on {os.cpu_count()} cores (other work inflates the wall figures)")  # fmt: skip


if __name__ == "__main__":
    main()
