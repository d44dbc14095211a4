"""Benchmark of the synthetic blur generator (issue 3): prints figures, asserts nothing.

- training-sample throughput at 224x320 (rendering + shard writing) with 1 and 2 worker processes,
  as wall-clock samples/s and CPU seconds per sample (the latter is robust to other load: on a
  machine where other jobs hold cores, the wall-clock figure shows only the share left over);
- the oracle (GT flow + GT depth through the core solver) per-axis RMSE on each recorded bag.

    PYTHONPATH=. nice -n 10 .venv/bin/python bench/bench_synth.py [--samples 48] [--skip-oracle]
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from blur_imu_ros.synth.oracle import oracle, rerender
from blur_imu_ros.synth.render import SynthConfig, render_training_sample, use_one_opencv_thread
from blur_imu_ros.synth.shards import sample_seed, write_dataset
from blur_imu_ros.synth.textures import texture_atlas

DATA = Path(__file__).resolve().parent.parent / "test" / "data"
BAGS = ["rotation", "rotation_compressed", "rotation_mono8", "rotation_mono8_mcap", "rotation_mono8.bag",
        "translation", "static"]  # fmt: skip


def _cpu_seconds() -> float:
    """CPU time of this process and its finished children (the pool's workers), s."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def throughput(samples: int, workers: int, seed: int) -> tuple[float, float, float]:
    """(samples/s wall clock, CPU s per sample over all processes, MB per 1000 samples) writing
    `samples` samples with `workers` processes."""
    with tempfile.TemporaryDirectory() as tmp:
        cpu0, start = _cpu_seconds(), time.perf_counter()
        write_dataset(tmp, samples, seed, SynthConfig(), workers=workers, shard_size=max(1, samples // (4 * workers)))
        wall, cpu = time.perf_counter() - start, _cpu_seconds() - cpu0
        size = sum(p.stat().st_size for p in Path(tmp).glob("shard_*.npz"))
    return samples / wall, cpu / samples, size / samples * 1000 / 1e6


def cpu_per_sample(samples: int, seed: int) -> tuple[float, float]:
    """(CPU s per sample, mean sub-frames) rendering in this process."""
    cfg = SynthConfig()
    cpu, subframes = 0.0, 0
    for i in range(samples):
        start = time.process_time()
        s = render_training_sample(sample_seed(seed, i), cfg)
        cpu += time.process_time() - start
        subframes += s.num_subframes
    return cpu / samples, subframes / samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=48, help="samples per throughput run (default 48)")
    parser.add_argument("--skip-oracle", action="store_true")
    args = parser.parse_args()
    use_one_opencv_thread()  # as blur-imu-synth renders: one OpenCV thread per worker process
    texture_atlas()  # built once before forking workers (~1-2 s, not counted)
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    cpu, sub = cpu_per_sample(args.samples // 2, seed=1)
    print(
        f"render 224x320: {cpu * 1e3:.0f} ms CPU per sample ({1 / cpu:.1f} samples/s per core), "
        f"{sub:.1f} sub-frames per sample on average"
    )
    for workers in (1, 2):
        rate, cpu, mb = throughput(args.samples, workers, seed=2)
        print(
            f"shards 224x320, {workers} worker(s): {rate:.1f} samples/s wall clock, {cpu * 1e3:.0f} ms CPU per "
            f"sample (= {workers / cpu:.1f} samples/s on {workers} free core(s)), {mb:.0f} MB per 1000 samples"
        )
    if args.skip_oracle:
        return
    print("oracle (GT flow + GT depth -> solve_motion_field), per-axis RMSE:")
    for name in BAGS:
        seq, info = rerender(DATA / name)
        rmse_w, rmse_v = oracle(seq).rmse()
        print(
            f"  {name:22s} angular [{', '.join(f'{x:.2e}' for x in rmse_w)}] rad/s   "
            f"linear [{', '.join(f'{x:.2e}' for x in rmse_v)}] m/s   ({info['num_frames']} frames, "
            f"|w| {np.mean(np.linalg.norm([f.sample.angular_velocity for f in seq.frames], axis=1)):.2f} rad/s, "
            f"|v| {np.mean(np.linalg.norm([f.sample.linear_velocity for f in seq.frames], axis=1)):.3f} m/s)"
        )


if __name__ == "__main__":
    main()
