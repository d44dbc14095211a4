"""The sizes of every ``blur-imu-bench`` section: the full run's, ``--quick``'s and the command line's."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

SECTIONS = ("accuracy", "sweep", "stages", "scaling", "dds", "scripts")
RESOLUTIONS = ((240, 320), (480, 640), (720, 1280), (1080, 1920))
STRIDES = (1, 2, 4, 8)
QUICK_BAGS = ("static", "rotation_mono8.bag")


@dataclass
class Settings:
    """Sizes of every section (the full run's defaults; ``quick()`` the --quick ones)."""

    sequences: int = 8  # two of each PRESET_CYCLE entry: the translation preset's targets on more than one room
    frames: int = 20
    size: tuple[int, int] = (240, 320)  # rendered validation / sweep frames (h, w)
    bags: tuple[str, ...] | None = None  # None: every bag in the folder
    exposures: tuple[float, ...] = (0.002, 0.005, 0.010, 0.020, 0.030, 0.045, 0.060)
    sweep_seeds: int = 2
    sweep_presets: tuple[str, ...] = ("rotation", "mixed", "violent")
    stage_frames: int = 200
    resolutions: tuple[tuple[int, int], ...] = RESOLUTIONS
    strides: tuple[int, ...] = STRIDES
    dds_rates: tuple[float, ...] = (30.0, 60.0, 120.0)
    dds_seconds: float = 20.0
    dds_repeats: int = 2  # runs per estimator and rate, the two estimators alternating
    dds_memory_frames: int = 10_000
    dds_memory_rate: float = 120.0
    script_args: dict[str, list[str]] = field(
        default_factory=lambda: {"bench_solver.py": [], "bench_replay.py": [], "bench_synth.py": []}
    )


def quick() -> Settings:
    """The --quick sizes: everything runs end to end in a few minutes; the figures are not results."""
    return Settings(sequences=2, frames=4, size=(96, 128), bags=QUICK_BAGS, exposures=(0.005, 0.020), sweep_seeds=1,
                    sweep_presets=("rotation",),
                    stage_frames=10, resolutions=((120, 160), (240, 320)), strides=(1, 4), dds_rates=(120.0,),
                    dds_seconds=1.5, dds_repeats=1, dds_memory_frames=0,
                    script_args={"bench_solver.py": ["--frames", "20"], "bench_replay.py": ["--frames", "5"],
                                 "bench_synth.py": ["--samples", "2", "--skip-oracle"]})  # fmt: skip


def settings_from(args: argparse.Namespace) -> Settings:
    """The settings of parsed arguments; ValueError names an option out of range."""
    s = quick() if args.quick else Settings()
    for name in (
        "sequences",
        "frames",
        "size",
        "sweep_seeds",
        "stage_frames",
        "dds_seconds",
        "dds_repeats",
        "dds_memory_frames",
    ):
        value = getattr(args, name)
        if value is None:
            continue
        lowest = {"dds_memory_frames": 0, "frames": 3}.get(name, 1)  # VO and the direction check need neighbours
        if not isinstance(value, tuple) and value < lowest:
            raise ValueError(f"--{name.replace('_', '-')} must be >= {lowest}")
        setattr(s, name, value)
    if args.exposures is not None:
        if max(args.exposures) >= 1e3 / 30:
            raise ValueError("--exposures must stay below the frame interval of the rendered 30 Hz video (33.3 ms)")
        s.exposures = tuple(v * 1e-3 for v in args.exposures)
    return s


__all__ = ["QUICK_BAGS", "RESOLUTIONS", "SECTIONS", "STRIDES", "Settings", "quick", "settings_from"]
