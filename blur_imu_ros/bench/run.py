"""One ``blur-imu-bench`` run: the model, the sections asked for, the targets, the results files."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .document import PROG, Report, log
from .machine import this_machine
from .sections import (
    accuracy_section,
    dds_section,
    scaling_section,
    scripts_section,
    stage_frames,
    stages_section,
    sweep_section,
)
from .settings import SECTIONS, settings_from
from .targets import targets_section


def run(args: argparse.Namespace, argv: list[str] | None = None, progress: Callable[[str], None] = log) -> Path:
    """The sections ``args`` ask for, written to <output-dir>/<date>_<time>.md and .json; returns the .md."""
    from ..model import ModelError, ModelRunner, default_model_path
    from .accuracy import ModelEntry
    from .methods import OWN_MODEL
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
                ModelEntry(OWN_MODEL, runner, True, model_status),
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
                frames, intrinsics, depths = stage_frames(s)
                if "stages" in sections:
                    stages_section(report, s, runner, frames, intrinsics, depths)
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


__all__ = ["run"]
