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
import json
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .machine import this_machine
from .scripts import SOURCE_ROOT

PROG = "blur-imu-bench"
SECTIONS = ("accuracy", "sweep", "stages", "scaling", "dds", "scripts")
RESOLUTIONS = ((240, 320), (480, 640), (720, 1280), (1080, 1920))
STRIDES = (1, 2, 4, 8)
QUICK_BAGS = ("static", "rotation_mono8.bag")


@dataclass
class Settings:
    """Sizes of every section (the full run's defaults; ``quick()`` the --quick ones)."""

    sequences: int = 4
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
    dds_memory_frames: int = 10_000
    dds_memory_rate: float = 120.0
    script_args: dict[str, list[str]] = field(
        default_factory=lambda: {"bench_solver.py": [], "bench_replay.py": [], "bench_synth.py": []}
    )


def quick() -> Settings:
    return Settings(sequences=2, frames=4, size=(96, 128), bags=QUICK_BAGS, exposures=(0.005, 0.020), sweep_seeds=1,
                    sweep_presets=("rotation",),
                    stage_frames=10, resolutions=((120, 160), (240, 320)), strides=(1, 4), dds_rates=(120.0,),
                    dds_seconds=1.5, dds_memory_frames=0,
                    script_args={"bench_solver.py": ["--frames", "20"], "bench_replay.py": ["--frames", "5"],
                                 "bench_synth.py": ["--samples", "2", "--skip-oracle"]})  # fmt: skip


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
    p.add_argument(
        "--dds-memory-frames",
        type=int,
        help="frames of the DDS memory run at 120 Hz (default 10000; quick and 0: none)",
    )
    return p


def settings_from(args: argparse.Namespace) -> Settings:
    s = quick() if args.quick else Settings()
    for name in ("sequences", "frames", "size", "sweep_seeds", "stage_frames", "dds_seconds", "dds_memory_frames"):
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


class Report:
    """The markdown document and its JSON twin, built section by section."""

    def __init__(self, quick_run: bool) -> None:
        self.lines: list[str] = []
        self.data: dict = {"quick": quick_run}
        self.started = time.monotonic()

    def add(self, *blocks: str) -> None:
        for block in blocks:
            self.lines += [block, ""]

    def markdown(self) -> str:
        return "\n".join(self.lines).rstrip() + "\n"


def _log(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {PROG}: {text}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------- sections
def accuracy_section(report: Report, s: Settings, args: argparse.Namespace, models) -> None:
    from ..bagio import BagError
    from .accuracy import accuracy_table, compare_methods, rows_to_dict
    from .recordings import BENCH_FIRST_SEED, bag_sources, load_bag, validation_recordings

    report.add(
        "## Accuracy side by side",
        "Estimates at mid-exposure against ground truth (blur-imu-replay's scoring). A frame without an "
        "estimate counts as zero velocity and is counted under 'no estimate'. frames/s: this machine, "
        "decoded frames in, estimates out (the oracle runs no network). Classical VO takes its metric "
        "scale from ground truth; the sign accuracy counts frames whose dominant ground-truth component "
        "exceeds 0.05 rad/s (0.02 m/s).",
    )
    data = report.data.setdefault("accuracy", {})
    for entry in models:
        if entry.model is None or not entry.accuracy:
            report.add(f"{entry.name}: {entry.status}")
    bags = bag_sources(args.bags)
    if s.bags is not None:
        bags = [b for b in bags if b.name in s.bags]
    if not bags:
        report.add(f"No recorded bags in {args.bags}.")
    for path in bags:
        _log(f"accuracy: {path.name}")
        try:
            rec = load_bag(path)
        except BagError as exc:
            report.add(f"### {path.name}", f"Skipped: {' '.join(str(exc).split())}")
            data[path.name] = {"skipped": str(exc)}
            continue
        rows = compare_methods([rec], models, progress=lambda m: _log(f"  {m}"))
        report.add(f"### {rec.name}", rec.description, accuracy_table(rows))
        data[rec.name] = rows_to_dict(rows)
    h, w = s.size
    _log(f"accuracy: rendering {s.sequences} validation sequences")
    recs = validation_recordings(s.sequences, s.frames, h, w)
    rows = compare_methods(recs, models, progress=lambda m: _log(f"  {m}"))
    listing = "; ".join(f"{r.name} {r.exposure_time * 1e3:.1f} ms" for r in recs)
    report.add(
        f"### Rendered validation sequences ({s.sequences} x {s.frames} frames, {w}x{h}, seeds {BENCH_FIRST_SEED}..)",
        f"Pooled over: {listing}.",
        accuracy_table(rows),
    )
    data["rendered"] = rows_to_dict(rows)


def sweep_section(report: Report, s: Settings, model) -> None:
    from .accuracy import crossover, exposure_sweep, sweep_table
    from .recordings import BENCH_FIRST_SEED

    seeds = [BENCH_FIRST_SEED + 100 + k for k in range(s.sweep_seeds)]
    h, w = s.size
    report.add(
        "## Exposure sweep: where classical VO breaks down",
        f"Seeds {', '.join(map(str, seeds))}, {s.frames} frames each at 30 Hz (15 Hz from 30 ms), {w}x{h}: "
        "per preset the same "
        "motion, camera and room at every exposure. ω RMSE is the RMS of the error vector's norm (rad/s); "
        "VO frames without an estimate count as zero velocity.",
    )
    report.data["sweep"] = {}
    for preset in s.sweep_presets:
        _log(f"exposure sweep: {preset}")
        points = exposure_sweep(list(s.exposures), seeds, s.frames, h, w, preset, model,
                                progress=lambda m: _log(f"  {m}"))  # fmt: skip
        report.add(
            f"### Preset {preset}",
            sweep_table(points),
            "Crossovers: "
            + "; ".join(crossover(points, a, b) for a, b in (("fused", "frames"), ("fused", "vo"), ("frames", "vo")))
            + ".",
        )
        report.data["sweep"][preset] = [p.__dict__ for p in points]


def stage_frames(s: Settings) -> tuple[list[np.ndarray], object]:
    """Rendered frames (mixed motion) to resize to each benchmark size, and their intrinsics."""
    from .recordings import BENCH_FIRST_SEED, rendered_recording

    rec = rendered_recording(BENCH_FIRST_SEED + 200, "mixed", 8 if s.stage_frames >= 50 else 4, 240, 320, 0.01)
    return rec.images, rec.sequence.intrinsics


def stages_section(report: Report, s: Settings, runner, frames, intrinsics) -> None:
    from ..pipeline import ESTIMATORS, PipelineConfig
    from .stages import BENCH_LENS, resized, stage_costs, stage_table

    vga, k = resized(frames, intrinsics, 480, 640)
    report.add(
        "## Stage costs per frame (640x480 rgb8)",
        f"Per estimator, {s.stage_frames} frames after 5 warm-up frames; network input "
        f"{runner.metadata.input_height}x{runner.metadata.input_width}; sequential (the node overlaps "
        "nothing but decoding with inference). undistort: camera_info's lens "
        f"({BENCH_LENS.describe()}) remapped to a pinhole image (0 with input_rectified or zero D). "
        "registration + resolve is what the fused and frames estimators add to the blur estimator's "
        "direction check.",
    )
    report.data["stages"] = {}
    for estimator in ESTIMATORS:
        _log(f"stage costs at 640x480, estimator {estimator}")
        times = stage_costs(runner, vga, k, s.stage_frames, PipelineConfig(estimator=estimator),
                            distortion=BENCH_LENS)  # fmt: skip
        report.add(f"### estimator {estimator}: {times.fps:.1f} frames/s", stage_table(times))
        report.data["stages"][estimator] = times.to_dict()


def scaling_section(report: Report, s: Settings, runner, frames, intrinsics) -> None:
    from ..pipeline import PipelineConfig
    from .stages import BENCH_LENS, resized, resolution_table, stage_costs, stride_table

    results = []
    for h, w in s.resolutions:
        _log(f"scaling: {w}x{h}")
        frames_hw, k = resized(frames, intrinsics, h, w)
        results.append(stage_costs(runner, frames_hw, k, s.stage_frames, distortion=BENCH_LENS))
    vga, k = resized(frames, intrinsics, 480, 640)
    strides = []
    for stride in s.strides:
        _log(f"scaling: sample_stride {stride}")
        strides.append(
            (
                stride,
                stage_costs(
                    runner, vga, k, s.stage_frames, PipelineConfig(sample_stride=stride), distortion=BENCH_LENS
                ),
            )
        )
    report.add(
        "## Scaling",
        "Cost per frame against input resolution (rgb8; the network input stays "
        f"{runner.metadata.input_height}x{runner.metadata.input_width}):",
        resolution_table(results),
        "Against sample_stride (640x480; the solve uses every k-th point of the flow grid):",
        stride_table(strides),
    )
    report.data["scaling"] = {
        "resolution": [t.to_dict() for t in results],
        "sample_stride": [{"stride": k, **t.to_dict()} for k, t in strides],
    }


def dds_section(report: Report, s: Settings, args: argparse.Namespace, model_path: Path) -> None:
    from ..parameters import defaults
    from .scripts import node_over_dds, node_table

    node = defaults()  # the node runs with its own defaults: num_threads onnxruntime threads per worker
    threads, workers = node["num_threads"], node["inference_workers"]
    frames = {r: max(2, round(r * s.dds_seconds)) for r in s.dds_rates}
    _log(f"DDS: {', '.join(f'{frames[r]} frames at {r:g} Hz' for r in s.dds_rates)}, estimator {node['estimator']}")
    results = node_over_dds(model_path, s.dds_rates, frames, threads, workers, estimator=node["estimator"])
    _log("DDS: the same rates with estimator blur")
    blur = node_over_dds(model_path, s.dds_rates, frames, threads, workers, estimator="blur")
    ratios = ", ".join(
        f"{a['rate']:g} Hz in: {a['output_hz']:.1f} vs {b['output_hz']:.1f} Hz "
        f"({a['output_hz'] / b['output_hz'] - 1:+.1%})"
        for a, b in zip(results, blur, strict=True)
    )
    if s.dds_memory_frames > 0:
        _log(f"DDS memory run: {s.dds_memory_frames} frames at {s.dds_memory_rate:g} Hz")
        memory = node_over_dds(
            model_path,
            (s.dds_memory_rate,),
            {s.dds_memory_rate: s.dds_memory_frames},
            threads,
            workers,
            estimator=node["estimator"],
        )
        memory_text = (
            f"Memory over a long run ({s.dds_memory_frames} frames at {s.dds_memory_rate:g} Hz; RSS "
            "growth = at end vs after 100 frames):"
        )
    else:
        memory = results[-1:]
        memory_text = "No separate memory run (--dds-memory-frames 0): RSS growth above is over the last run."
    report.add(
        "## Through DDS (node process, 640x480 rgb8)",
        "bench/bench_node.py's measurement: per run a fresh node (python -m blur_imu_ros.ros.node, reliable "
        f"QoS, three_frame, the node's defaults: {workers} inference threads with {threads} onnxruntime "
        "thread(s) each) fed image + camera_info by a publisher "
        "process; this process listens to twist_with_covariance. Latency: image stamp (publication time) "
        "to estimate received (three_frame estimates wait for the next frame). Frames without estimate: "
        "skipped while inference was busy, or lost in transport. CPU: node process, in cores.",
        f"Estimator {node['estimator']} (the default):",
        node_table(results),
        "Estimator blur, measured in the same run:",
        node_table(blur),
        f"Output rate, {node['estimator']} vs blur: {ratios}.",
        memory_text,
        *([node_table(memory)] if s.dds_memory_frames > 0 else []),
    )
    report.data["dds"] = {"rates": results, "blur_rates": blur, "memory": memory[0]}


def scripts_section(report: Report, s: Settings, model_path: Path | None) -> None:
    from .scripts import ScriptMissing, run_script

    report.add("## Other benchmarks (bench/ scripts)")
    outputs = {}
    for name, extra in s.script_args.items():
        extra = list(extra) + (["--model", str(model_path)] if name == "bench_replay.py" and model_path else [])
        _log(f"script {name} {' '.join(extra)}")
        try:
            _, text = run_script(name, extra)
        except ScriptMissing as exc:
            text = str(exc)
        outputs[name] = text
        report.add(f"`python bench/{name} {' '.join(extra)}`", "```\n" + text + "\n```")
    report.data["scripts"] = outputs


def _row(rows: list[dict], prefix: str) -> dict | None:
    return next((r for r in rows if r["method"].startswith(prefix) and r.get("angular") and r.get("accuracy", True)),
                None)  # fmt: skip


def _axes(values: list[float]) -> str:
    return " / ".join(f"{v:.3f}" for v in values)


def targets_section(report: Report) -> None:
    """The estimator targets, checked against this run's figures (only where the run measured them).

    Per source: the fused estimator's ω RMSE per axis <= 0.10 x zero velocity where the camera rotates
    (zero-velocity ω RMSE norm >= 0.1 rad/s) and <= 1.1 x classical VO; v RMSE <= 0.5 x zero velocity where
    it translates (zero-velocity v RMSE norm >= 0.1 m/s), with the network's depth.
    """
    lines = []
    data = report.data
    for name, rows in data.get("accuracy", {}).items():
        if not isinstance(rows, list):
            continue
        fused = _row(rows, "this project's model, estimator fused")
        vo, zero = _row(rows, "classical VO"), _row(rows, "zero velocity")
        if fused is None or zero is None:
            continue
        parts = []
        if zero["angular"]["rmse_norm"] >= 0.1:
            ratio = np.array(fused["angular"]["rmse"]) / np.array(zero["angular"]["rmse"])
            parts.append(f"ω/zero {_axes(ratio)} (<= 0.10: **{'yes' if (ratio <= 0.10).all() else 'no'}**)")
            if vo is not None:
                to_vo = np.array(fused["angular"]["rmse"]) / np.array(vo["angular"]["rmse"])
                parts.append(f"ω/VO {_axes(to_vo)} (<= 1.1: **{'yes' if (to_vo <= 1.1).all() else 'no'}**)")
        if fused.get("linear") and zero.get("linear") and zero["linear"]["rmse_norm"] >= 0.1:
            ratio = np.array(fused["linear"]["rmse"]) / np.array(zero["linear"]["rmse"])
            parts.append(f"v/zero {_axes(ratio)} (<= 0.5: **{'yes' if (ratio <= 0.5).all() else 'no'}**)")
        if parts:
            lines.append(f"- {name}, estimator fused: " + "; ".join(parts))
    dds = data.get("dds")
    if dds:
        best = max(
            (r for r in dds["rates"] if r["output_hz"] == r["output_hz"]), key=lambda r: r["output_hz"], default=None
        )
        if best is not None:
            growing = best["last_quarter_p50_ms"] > 1.5 * best["first_quarter_p50_ms"]
            lines.append(
                f"- DDS: best sustained output {best['output_hz']:.1f} Hz (input {best['rate']:g} Hz), "
                f">= 60 Hz: **{'yes' if best['output_hz'] >= 60 else 'no'}**; latency p50 first -> last "
                f"quarter {best['first_quarter_p50_ms']:.0f} -> {best['last_quarter_p50_ms']:.0f} ms "
                f"(growing backlog: **{'yes' if growing else 'no'}**)"
            )
        m = dds["memory"]
        if m["rss_100_mib"] == m["rss_100_mib"]:
            growth = m["rss_end_mib"] / m["rss_100_mib"] - 1
            lines.append(
                f"- memory: RSS after {m['sent']} frames {m['rss_end_mib']:.1f} MiB vs {m['rss_100_mib']:.1f} "
                f"MiB after 100 ({growth:+.1%}): within 5 %: **{'yes' if abs(growth) <= 0.05 else 'no'}**"
            )
    if lines:
        report.add("## Targets", "\n".join(lines))


# ---------------------------------------------------------------- main
def run(args: argparse.Namespace, argv: list[str] | None = None, progress: Callable[[str], None] = _log) -> Path:
    from ..model import ModelError, ModelRunner, default_model_path
    from .accuracy import ModelEntry
    from .paper import paper_model
    from .scripts import ScriptMissing

    s = settings_from(args)
    sections = [x.strip() for x in args.sections.split(",") if x.strip()]
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        raise ValueError(f"unknown --sections {', '.join(unknown)}; choose from {', '.join(SECTIONS)}")
    machine = this_machine()
    report = Report(args.quick)
    report.data["machine"] = machine.to_dict()
    title = "blur_imu_ros benchmark" + (" (--quick: a smoke run, not results)" if args.quick else "")
    command = " ".join([PROG, *(sys.argv[1:] if argv is None else argv)])
    report.add(f"# {title}", machine.markdown() + f"\n- command: `{command}`")

    model_path = args.model or default_model_path()
    runner = None
    model_status = ""
    try:
        runner = ModelRunner(model_path, num_threads=args.threads)
        model_status = f"{Path(model_path).name}"
    except ModelError as exc:
        model_status = f"unavailable: {' '.join(str(exc).split())}"
    report.data["model"] = {
        "path": str(model_path),
        "status": model_status,
        "provenance": dict(runner.metadata.provenance) if runner else None,
    }
    report.add(f"Model: `{model_path}` ({model_status})")

    with tempfile.TemporaryDirectory(prefix="blur_imu_bench_") as tmp:
        if "accuracy" in sections:
            progress("paper architecture: converting the official network")
            paper = paper_model(Path(tmp), args.threads)
            progress(f"paper architecture: {paper.status}")
            models = [
                ModelEntry("this project's model", runner, True, model_status),
                ModelEntry("paper architecture (official)", paper.runner, paper.accuracy, paper.status),
            ]
            accuracy_section(report, s, args, models)
        if "sweep" in sections:
            sweep_section(report, s, runner)
        needs_model = [x for x in ("stages", "scaling", "dds") if x in sections]
        if needs_model and runner is None:
            report.add(f"Sections {', '.join(needs_model)} need a model: {model_status}; pass --model.")
        elif needs_model:
            if "stages" in sections or "scaling" in sections:
                frames, intrinsics = stage_frames(s)
                if "stages" in sections:
                    stages_section(report, s, runner, frames, intrinsics)
                if "scaling" in sections:
                    scaling_section(report, s, runner, frames, intrinsics)
            if "dds" in sections:
                try:
                    dds_section(report, s, args, Path(model_path))
                except ScriptMissing as exc:
                    report.add("## Through DDS", f"Skipped: {exc}")
        if "scripts" in sections:
            scripts_section(report, s, Path(model_path) if runner is not None else None)

    targets_section(report)
    elapsed = time.monotonic() - report.started
    report.add(f"_Benchmark wall time: {elapsed / 60:.1f} min._")
    report.data["wall_seconds"] = elapsed
    args.output_dir.mkdir(parents=True, exist_ok=True)
    stem = time.strftime("%Y-%m-%d_%H%M%S") + ("_quick" if args.quick else "")
    out = args.output_dir / f"{stem}.md"
    out.write_text(report.markdown())
    out.with_suffix(".json").write_text(json.dumps(report.data, indent=2, default=_json_default))
    return out


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def main(argv: list[str] | None = None) -> int:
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
