"""``blur-imu-bench``: every benchmark in one run, written as dated markdown tables (and JSON).

Sections (``--sections``, all by default):
- accuracy: per-axis RMSE, sign accuracy and frames/s of the shipped model, the paper's architecture,
  classical two-frame VO, zero velocity and the oracle on every recorded bag and on rendered validation
  sequences (seeds from 800000 on: never used for training);
- sweep: the same motion rendered at several exposure times: VO vs model vs oracle on ω RMSE;
- stages: decode / undistort / preprocess / inference / solve / registration / resolve / message building, p50
  and p99, at 640x480 rgb8, per estimator;
- scaling: cost per frame against input resolution and against sample_stride;
- dds: the node fed 640x480 rgb8 over DDS at 30, 60 and 120 Hz, and RSS over a long run
  (bench/bench_node.py's measurement);
- scripts: the other scripts in bench/ (bench_solver, bench_replay, bench_synth), their output.
dds and scripts need a source checkout (bench/ is not installed).

``--quick`` shrinks everything (tiny renders, a few frames, two bags, seconds of DDS) to check that it all
runs end to end; its figures are not results. Timings depend on what else the machine is doing: the
results file records the CPU, the core count and the load average at start.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .document import PROG
from .run import run
from .scripts import SOURCE_ROOT
from .settings import SECTIONS


def default_output_dir() -> Path:
    bench = SOURCE_ROOT / "bench"
    return bench / "results" if bench.is_dir() else Path("bench") / "results"


def _size(text: str) -> tuple[int, int]:
    """'HxW' -> (h, w)."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: write a size as HEIGHTxWIDTH, e.g. 240x320") from None
    if h < 32 or w < 32:
        raise argparse.ArgumentTypeError(f"{text!r}: use at least 32x32 pixels")
    return h, w


def _floats(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: write comma-separated numbers, e.g. 2,5,10") from None
    if not values or min(values) <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: give positive numbers")
    return values


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description=__doc__.split("\n\n")[0],
        epilog="Writes bench/results/<date>_<time>.md and .json (see --output-dir).",
    )
    p.add_argument("--quick", action="store_true", help="tiny sizes and few frames: checks that everything runs")
    p.add_argument("--model", type=Path, default=None, help="ONNX model to benchmark (default: the shipped one)")
    p.add_argument(
        "--output-dir",
        type=Path,
        default=default_output_dir(),
        help="where the results go (default: bench/results of the source checkout, else ./bench/results)",
    )
    p.add_argument(
        "--bags",
        type=Path,
        default=SOURCE_ROOT / "test" / "data",
        help="folder of recorded bags (default: test/data of the source checkout)",
    )
    p.add_argument(
        "--sections", default=",".join(SECTIONS), help=f"comma-separated subset of {','.join(SECTIONS)} (default: all)"
    )
    p.add_argument(
        "--threads",
        type=int,
        default=2,
        help="onnxruntime threads of the one-frame-at-a-time measurements (stage costs, scaling, "
        "accuracy); the DDS runs use the node's defaults",
    )
    p.add_argument("--sequences", type=int, help="rendered validation sequences (default 4; quick 2)")
    p.add_argument("--frames", type=int, help="frames per rendered sequence (default 20; quick 4)")
    p.add_argument("--size", type=_size, help="rendered frame size HxW (default 240x320; quick 96x128)")
    p.add_argument("--exposures", type=_floats, help="sweep exposures in ms (default 2,5,10,20,30,45,60)")
    p.add_argument("--sweep-seeds", type=int, help="sequences per sweep exposure (default 2; quick 1)")
    p.add_argument("--stage-frames", type=int, help="frames timed per stage measurement (default 200; quick 10)")
    p.add_argument("--dds-seconds", type=float, help="seconds per DDS rate (default 20; quick 1.5)")
    p.add_argument("--dds-repeats", type=int,
                   help="DDS runs per estimator and rate, the default estimator and blur alternating (default 2; "
                        "quick 1)")  # fmt: skip
    p.add_argument(
        "--dds-memory-frames",
        type=int,
        help="frames of the DDS memory run at 120 Hz (default 10000; quick and 0: none)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``blur-imu-bench`` and ``python -m blur_imu_ros.bench``; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.threads < 0:
        parser.error("--threads must be >= 0")
    try:
        out = run(args, argv)
    except ValueError as exc:
        parser.error(str(exc))
    except (RuntimeError, OSError) as exc:
        print(f"{PROG}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    print(out.read_text())
    print(f"{PROG}: wrote {out} and {out.with_suffix('.json')}", file=sys.stderr)
    return 0


__all__ = ["build_parser", "main"]
