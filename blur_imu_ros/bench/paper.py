"""The paper's architecture for the benchmark: the official network converted by ``blur-imu-export-official``.

Where it comes from, in order:
- ``BENCH_OFFICIAL_ONNX``: an ONNX file converted earlier (accuracy counts when its metadata names a
  checkpoint, otherwise speed only);
- ``BENCH_OFFICIAL_CHECKPOINT``: the official weights, converted here (needs the official ``iaai`` package
  and torch, see blur_imu_ros/training/official.py);
- neither: the official network with random weights, converted here, for its speed only.
When the official package cannot be imported the row says why instead.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ..model import ModelError, ModelRunner

ONNX_ENV = "BENCH_OFFICIAL_ONNX"
CHECKPOINT_ENV = "BENCH_OFFICIAL_CHECKPOINT"
RANDOM_CHECKPOINT = "none (random initialisation)"  # what official_metadata records without weights


@dataclass
class PaperModel:
    """runner: None when unavailable; accuracy: real weights (else speed only); status: one line for the table."""

    runner: ModelRunner | None
    accuracy: bool
    status: str


def _first_line(exc: BaseException) -> str:
    """The message on one line (the converter's messages carry the install command on a second line)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def paper_model(workdir: Path, threads: int = 2) -> PaperModel:
    """The official network as an ONNX model runner, or why there is none."""
    onnx = os.environ.get(ONNX_ENV)
    if onnx:
        try:
            runner = ModelRunner(onnx, num_threads=threads)
        except ModelError as exc:
            return PaperModel(None, False, f"unavailable: {ONNX_ENV}={onnx}: {_first_line(exc)}")
        real = runner.metadata.provenance.get("checkpoint", RANDOM_CHECKPOINT) != RANDOM_CHECKPOINT
        return PaperModel(runner, real, f"{ONNX_ENV}={onnx}" + ("" if real else " (random weights: speed only)"))
    checkpoint = os.environ.get(CHECKPOINT_ENV) or None
    try:
        from ..training.official import OfficialCheckpointError, OfficialPackageError, convert_official
    except ImportError as exc:
        return PaperModel(
            None, False, f"unavailable: the converter needs torch ({_first_line(exc)}); pip install '.[train]'"
        )
    output = workdir / "official.onnx"
    try:
        convert_official(checkpoint, output)
        runner = ModelRunner(output, num_threads=threads)
    except (OfficialPackageError, OfficialCheckpointError, ModelError, ValueError, RuntimeError, OSError) as exc:
        return PaperModel(None, False, f"unavailable: {_first_line(exc)}")
    if checkpoint:
        return PaperModel(runner, True, f"official checkpoint {checkpoint}")
    return PaperModel(runner, False, f"random weights (speed only; set {CHECKPOINT_ENV} for accuracy)")
