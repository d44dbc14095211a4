"""``blur-imu-export``: a BlurNet checkpoint -> ONNX under docs/design.md's model contract.

The export is checked against torch (max abs difference) and loaded by the project's own
ModelRunner, so a file this writes is one the node accepts.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import torch

from ..model import ModelMetadata, ModelRunner
from .data import IMAGENET_MEAN, IMAGENET_STD
from .network import BlurNet, NetConfig

INPUT_SIZE = (224, 320)


def git_commit() -> str:
    """The source tree's commit (or 'unknown' outside a git checkout)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).resolve().parent,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def export_onnx(
    module: torch.nn.Module, output: str | Path, metadata: ModelMetadata, tolerance: float = 1e-4, seed: int = 0
) -> float:
    """Export ``module`` (image -> flow, depth) to ONNX with metadata; returns the max abs diff vs torch.

    Raises RuntimeError when the ONNX outputs differ from torch by more than ``tolerance``.
    """
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    module.eval()
    example = torch.from_numpy(
        np.random.default_rng(seed)
        .standard_normal((1, 3, metadata.input_height, metadata.input_width))
        .astype(np.float32)
    )
    tmp = output.with_suffix(".tmp.onnx")
    with torch.no_grad():
        torch.onnx.export(
            module,
            (example,),
            str(tmp),
            input_names=["image"],
            output_names=["flow", "depth"],
            opset_version=17,
            dynamo=False,
        )
        expected = [t.numpy() for t in module(example)]
    model = onnx.load(str(tmp))
    del model.metadata_props[:]
    for key, value in metadata.to_props().items():
        model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model)
    onnx.save(model, str(output))
    tmp.unlink()
    runner = ModelRunner(output, num_threads=2)
    flow, depth = runner.run(example.numpy())
    diff = max(float(np.abs(flow - expected[0][0]).max()), float(np.abs(depth - expected[1][0, 0]).max()))
    if diff > tolerance:
        raise RuntimeError(f"ONNX export differs from torch by {diff:.2e} > {tolerance:.0e}")
    return diff


def load_checkpoint(path: str | Path) -> tuple[BlurNet, dict]:
    """BlurNet with the weights of a training checkpoint, and the checkpoint's state dict."""
    state = torch.load(path, map_location="cpu", weights_only=False)
    net = BlurNet(NetConfig.from_dict(state["net_config"]))
    net.load_state_dict(state["model"])
    return net.eval(), state


def training_history(state: dict) -> tuple[int, float, list[str]]:
    """Steps and seconds of a checkpoint's training including the runs it was warm-started from
    (``init_from``, followed back through their checkpoints to an exported model's own count), and the
    chain of those files.

    A start file that no longer exists ends the chain with a warning: its steps are then not counted.
    """
    steps, seconds, chain = int(state["step"]), float(state.get("train_seconds", 0.0)), []
    source = state.get("train_config", {}).get("init_from", "")
    while source:
        if not Path(source).exists() or source in chain:
            print(
                f"blur-imu-export: warning: start checkpoint {source} is gone; its training is not counted",
                file=sys.stderr,
            )
            break
        chain.append(source)
        if Path(source).suffix.lower() == ".onnx":  # an exported model: its provenance counts its training
            provenance = ModelRunner(source, num_threads=1).metadata.provenance
            steps += int(provenance.get("training_steps", 0))
            seconds += float(provenance.get("training_seconds", 0.0))
            break
        earlier = torch.load(source, map_location="cpu", weights_only=False)
        steps += int(earlier["step"])
        seconds += float(earlier.get("train_seconds", 0.0))
        source = earlier.get("train_config", {}).get("init_from", "")
    return steps, seconds, chain


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Export a BlurNet training checkpoint to ONNX (the model contract of docs/design.md)."
    )
    parser.add_argument("--checkpoint", required=True, help="training checkpoint (runs/train/last.pt)")
    parser.add_argument("--output", required=True, help="ONNX file to write")
    parser.add_argument("--training-data", default="blur_imu_ros.synth procedural rooms", help="provenance note")
    args = parser.parse_args(argv)
    if not Path(args.checkpoint).exists():
        print(f"blur-imu-export: checkpoint {args.checkpoint} not found", file=sys.stderr)
        return 2
    net, state = load_checkpoint(args.checkpoint)
    train_cfg = state.get("train_config", {})
    steps, seconds, chain = training_history(state)
    metadata = ModelMetadata(
        input_height=INPUT_SIZE[0],
        input_width=INPUT_SIZE[1],
        mean=IMAGENET_MEAN,
        std=IMAGENET_STD,
        output_stride=net.output_stride,
        flow_sign="per_pixel",
        provenance={
            "architecture": f"BlurNet {net.config.to_dict()}",
            "parameters": str(sum(p.numel() for p in net.parameters())),
            "training_data": args.training_data,
            "training_steps": str(steps),
            "training_seconds": f"{seconds:.0f}",
            "training_crop": str(train_cfg.get("crop", "")),
            "commit": git_commit(),
        },
    )
    diff = export_onnx(net, args.output, metadata)
    history = f" (this run {state['step']}, started from {' <- '.join(chain)})" if chain else ""
    print(f"wrote {args.output}: {steps} training steps{history}, max |onnx - torch| = {diff:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
