"""The measuring sections of ``blur-imu-bench``: accuracy, exposure sweep, stage costs, scaling, DDS, scripts.

Each adds its markdown to the :class:`~.document.Report` and its figures to ``report.data``; heavy imports
happen inside, so a run that skips a section never loads what it needs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .document import Report, log
from .settings import Settings


def accuracy_section(report: Report, s: Settings, args: argparse.Namespace, models) -> None:
    from ..bagio import BagError
    from .accuracy import accuracy_table, compare_methods, rows_to_dict, run_methods, score_methods, sequence_table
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
        log(f"accuracy: {path.name}")
        try:
            rec = load_bag(path)
        except BagError as exc:
            report.add(f"### {path.name}", f"Skipped: {' '.join(str(exc).split())}")
            data[path.name] = {"skipped": str(exc)}
            continue
        rows = compare_methods([rec], models, progress=lambda m: log(f"  {m}"))
        report.add(f"### {rec.name}", rec.description, accuracy_table(rows))
        data[rec.name] = rows_to_dict(rows)
    h, w = s.size
    log(f"accuracy: rendering {s.sequences} validation sequences")
    recs = validation_recordings(s.sequences, s.frames, h, w)
    table = run_methods(recs, models, progress=lambda m: log(f"  {m}"))
    rows = score_methods(recs, table)
    listing = "; ".join(f"{r.name} {r.exposure_time * 1e3:.1f} ms" for r in recs)
    report.add(
        f"### Rendered validation sequences ({s.sequences} x {s.frames} frames, {w}x{h}, seeds {BENCH_FIRST_SEED}..)",
        f"Pooled over: {listing}.",
        accuracy_table(rows),
    )
    data["rendered"] = rows_to_dict(rows)
    per_sequence = {f"rendered {r.name}": score_methods(recs, table, [i]) for i, r in enumerate(recs)}
    report.add(
        "#### Per sequence",
        "The same runs, each sequence on its own: RMSE over zero velocity's, x / y / z (ω where the sequence "
        "rotates, v where it translates: zero velocity's RMSE norm at least 0.1 rad/s or 0.1 m/s). The "
        "targets below are checked per sequence as well as pooled.",
        sequence_table(per_sequence),
    )
    data.update({name: rows_to_dict(r) for name, r in per_sequence.items()})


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
        log(f"exposure sweep: {preset}")
        points = exposure_sweep(list(s.exposures), seeds, s.frames, h, w, preset, model,
                                progress=lambda m: log(f"  {m}"))  # fmt: skip
        report.add(
            f"### Preset {preset}",
            sweep_table(points),
            "Crossovers: "
            + "; ".join(crossover(points, a, b) for a, b in (("fused", "frames"), ("fused", "vo"), ("frames", "vo")))
            + ".",
        )
        report.data["sweep"][preset] = [p.__dict__ for p in points]


def stage_frames(s: Settings) -> tuple[list[np.ndarray], object, list[np.ndarray]]:
    """Rendered frames (mixed motion) to resize to each benchmark size, their intrinsics and rendered depths (m)."""
    from .recordings import BENCH_FIRST_SEED, rendered_recording

    rec = rendered_recording(BENCH_FIRST_SEED + 200, "mixed", 8 if s.stage_frames >= 50 else 4, 240, 320, 0.01)
    return rec.images, rec.sequence.intrinsics, [f.sample.depth for f in rec.sequence.frames]


def stages_section(report: Report, s: Settings, runner, frames, intrinsics, depths) -> None:
    from ..pipeline import ESTIMATORS, PipelineConfig
    from .stages import (
        BENCH_LENS,
        dense_fallback_costs,
        dense_fallback_table,
        resized,
        resized_depths,
        stage_costs,
        stage_table,
    )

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
        log(f"stage costs at 640x480, estimator {estimator}")
        times = stage_costs(runner, vga, k, s.stage_frames, PipelineConfig(estimator=estimator),
                            distortion=BENCH_LENS)  # fmt: skip
        report.add(f"### estimator {estimator}: {times.fps:.1f} frames/s", stage_table(times))
        report.data["stages"][estimator] = times.to_dict()
    log("stage costs at 640x480, estimator fused with a measured depth")
    times = stage_costs(runner, vga, k, s.stage_frames, PipelineConfig(), depths=resized_depths(depths, 480, 640))
    report.add(
        f"### estimator fused with a measured depth: {times.fps:.1f} frames/s",
        "The rendered depth as the `depth` input, registered to rectified colour (so no undistortion): the "
        "registrations keep up to 300 corners refined at full size (`MEASURED_DEPTH_TRACKER`), and each frame "
        "is also registered to the frame before its previous neighbour.",
        stage_table(times),
    )
    report.data["stages"]["fused_measured_depth"] = times.to_dict()
    log("registration of a texture-poor pair, with and without the dense-flow fallback")
    costs = dense_fallback_costs(s.stage_frames)
    report.add(
        "### Registration of a texture-poor pair",
        "Four flat, untextured polygons under a known turn (224x320, the size the pipeline registers; "
        "`blur_imu_ros.synth.flat_room`): too few corners track, and the dense-flow fallback "
        "(`TrackerConfig.dense_points`) registers the pair. Both timed alternately, "
        f"{s.stage_frames} times each.",
        dense_fallback_table(costs),
    )
    report.data["stages"]["dense_fallback"] = costs


def scaling_section(report: Report, s: Settings, runner, frames, intrinsics) -> None:
    from ..pipeline import PipelineConfig
    from .stages import BENCH_LENS, resized, resolution_table, stage_costs, stride_table

    results = []
    for h, w in s.resolutions:
        log(f"scaling: {w}x{h}")
        frames_hw, k = resized(frames, intrinsics, h, w)
        results.append(stage_costs(runner, frames_hw, k, s.stage_frames, distortion=BENCH_LENS))
    vga, k = resized(frames, intrinsics, 480, 640)
    strides = []
    for stride in s.strides:
        log(f"scaling: sample_stride {stride}")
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
    default = node["estimator"]
    log(f"DDS: {', '.join(f'{frames[r]} frames at {r:g} Hz' for r in s.dds_rates)}, estimators {default} and blur "
        f"alternating, {s.dds_repeats} run(s) each")  # fmt: skip
    runs: dict[str, list[dict]] = {default: [], "blur": []}
    for rate in s.dds_rates:
        for _ in range(s.dds_repeats):  # alternating, so that the machine's drift hits both alike
            for estimator in runs:
                runs[estimator] += node_over_dds(model_path, (rate,), frames, threads, workers, estimator=estimator)
    results, blur = runs[default], runs["blur"]
    ratios = "; ".join(_rate_ratio(rate, results, blur) for rate in s.dds_rates)
    if s.dds_memory_frames > 0:
        log(f"DDS memory run: {s.dds_memory_frames} frames at {s.dds_memory_rate:g} Hz")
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
            "growth = at end vs after 100 frames; the target below takes it from 1000 frames, once the node "
            "has settled):"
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
        "skipped while inference was busy and left without an estimate from the registrations (the `blur` "
        "estimator never makes one; `fused` where the pushing was behind or no neighbour was inferred), or lost "
        "in transport. CPU: node process, in cores.",
        f"Estimator {default} (the default), {s.dds_repeats} run(s) per rate:",
        node_table(results),
        f"Estimator blur, measured in the same run, each run right after the {default} run before it:",
        node_table(blur),
        f"Output rate, {default} vs blur (run by run, and the means): {ratios}.",
        memory_text,
        *([node_table(memory)] if s.dds_memory_frames > 0 else []),
    )
    report.data["dds"] = {"rates": results, "blur_rates": blur, "memory": memory[0]}


def _rate_ratio(rate: float, results: list[dict], blur: list[dict]) -> str:
    """'R Hz in: a1 / a2 vs b1 / b2 Hz (mean +x%)' for the runs (of equal length) at one input rate."""
    mine = [r["output_hz"] for r in results if r["rate"] == rate]
    theirs = [r["output_hz"] for r in blur if r["rate"] == rate]
    listed = " / ".join(f"{x:.1f}" for x in mine), " / ".join(f"{x:.1f}" for x in theirs)
    return f"{rate:g} Hz in: {listed[0]} vs {listed[1]} Hz (mean {np.mean(mine) / np.mean(theirs) - 1:+.1%})"


def scripts_section(report: Report, s: Settings, model_path: Path | None) -> None:
    from .scripts import ScriptMissing, run_script

    report.add("## Other benchmarks (bench/ scripts)")
    outputs = {}
    for name, extra in s.script_args.items():
        extra = list(extra) + (["--model", str(model_path)] if name == "bench_replay.py" and model_path else [])
        log(f"script {name} {' '.join(extra)}")
        try:
            _, text = run_script(name, extra)
        except ScriptMissing as exc:
            text = str(exc)
        outputs[name] = text
        report.add(f"`python bench/{name} {' '.join(extra)}`", "```\n" + text + "\n```")
    report.data["scripts"] = outputs


__all__ = [
    "accuracy_section",
    "dds_section",
    "scaling_section",
    "scripts_section",
    "stage_frames",
    "stages_section",
    "sweep_section",
]
