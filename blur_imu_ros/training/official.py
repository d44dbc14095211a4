"""``blur-imu-export-official``: the paper's official checkpoint -> ONNX under docs/design.md's model contract.

The official implementation (github jerredchen/image-as-an-imu, MIT, Python package ``iaai``) is an
optional package the user installs; this module only imports it, builds its network and loads the weights.

What the official code fixes (release of the ICCV 2025 camera-ready code):
- network ``iaai.model.Blur2PoseSegNeXtBackbone``: SegNeXt MSCAN encoder plus a two-conv full-resolution
  encoder, and two LightHamHead decoders (flow, depth). Input sides must be multiples of 32; it was trained
  on 224x320 centre crops. The pose head (least squares, hard-coded ``.cuda()``) is switched off here: the
  project's own solver replaces it.
- input: RGB in [0, 1], ImageNet mean/std normalised -- the same tensor this project feeds. The encoder flips
  the channels to BGR and scales by 255 inside its forward pass, so the wrapper passes the image as it is.
- outputs at full input resolution (output_stride 1): ``flow_field`` (1,2,H,W), the displacement in pixels
  of the input image from the first to the last instant of the exposure (u right, v down); ``depth``
  (1,1,H,W) metric metres (exp of the head, clipped at 1e-8; trained on metric PromptDA depth).
- sign: the whole field shares one arbitrary sign (training compares with the forward or backward ground
  truth, whichever is closer, per sample), so ``flow_sign: consistent``.
- checkpoint: a plain state dict (``torch.load`` + ``load_state_dict``), ``.pth`` or accelerate's
  ``model.safetensors``.

Determinism: each Hamburger decoder's NMF starts from bases drawn with ``torch.rand`` on every forward pass,
so the official network never gives the same output twice. The converter draws them once, seeded
(``--seed``, one generator, flow decoder first), L2-normalised like the official draw, and stores them as
constants in the ONNX graph; the seed is recorded in the model's metadata (``nmf_bases``).
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import importlib
import sys
from collections.abc import Mapping
from importlib import metadata as importlib_metadata
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from ..model import ModelError, ModelMetadata
from .data import IMAGENET_MEAN, IMAGENET_STD
from .export import INPUT_SIZE, export_onnx, git_commit

OFFICIAL_REPO = "https://github.com/jerredchen/image-as-an-imu"
OFFICIAL_DISTRIBUTION = "image-as-an-imu"
OFFICIAL_MODULE = "iaai.model"
OFFICIAL_CLASS = "Blur2PoseSegNeXtBackbone"
INSTALL_HINT = f"git clone {OFFICIAL_REPO} && pip install ./image-as-an-imu"
SIDE_MULTIPLE = 32
DEFAULT_SEED = 0
DEFAULT_TRAINING_DATA = (
    "official checkpoint (paper: synthetic blur rendered from ScanNet++v2, then real-world finetuning)"
)
PROG = "blur-imu-export-official"


class OfficialPackageError(RuntimeError):
    """The official ``iaai`` package cannot be imported or is not the version this converter knows."""


class OfficialCheckpointError(RuntimeError):
    """The checkpoint file cannot be read as the official network's weights; the message says why."""


def import_official_network_class() -> type[nn.Module]:
    """``iaai.model.Blur2PoseSegNeXtBackbone`` from the user-installed official package."""
    try:
        module = importlib.import_module(OFFICIAL_MODULE)
    except ImportError as exc:
        missing = (exc.name or "iaai").split(".")[0]
        if missing == "iaai":
            raise OfficialPackageError(
                "the official Image-as-an-IMU package (module 'iaai') is not installed; install it into this "
                f"environment with:\n    {INSTALL_HINT}\n(it needs torch and torchvision; no GPU is needed)"
            ) from exc
        raise OfficialPackageError(
            f"the official package 'iaai' is installed but needs '{missing}', which is missing ({exc}); install "
            f"it (e.g. pip install {missing}, a build matching torch {torch.__version__})"
        ) from exc
    except Exception as exc:  # e.g. a torchvision built for another torch raises RuntimeError on import
        raise OfficialPackageError(
            f"importing {OFFICIAL_MODULE} failed ({type(exc).__name__}: {exc}); a common cause is a torchvision "
            f"built for another torch: install the torchvision that matches torch {torch.__version__}"
        ) from exc
    cls = getattr(module, OFFICIAL_CLASS, None)
    if not isinstance(cls, type) or not issubclass(cls, nn.Module):
        raise OfficialPackageError(
            f"{OFFICIAL_MODULE} has no network class {OFFICIAL_CLASS}; this converter follows the ICCV 2025 "
            f"release of {OFFICIAL_REPO}: install that version"
        )
    return cls


def official_version() -> str:
    """Installed version of the official distribution ('unknown' when installed without metadata)."""
    try:
        return importlib_metadata.version(OFFICIAL_DISTRIBUTION)
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def build_official_network() -> nn.Module:
    """The official network with its pose head off (no CUDA needed), on the CPU, randomly initialised."""
    cls = import_official_network_class()
    return cls(supervise_pose=False, device="cpu")


def _fixed_bases(module: nn.Module, batch: int, s: int, d: int, r: int, device: object = None) -> torch.Tensor:
    """Stand-in for NMF2D._build_bases: the stored seeded (S, D, R) bases as (batch*S, D, R), batch-major."""
    return module.get_buffer("fixed_bases").repeat(batch, 1, 1)


def fix_nmf_bases(network: nn.Module, seed: int = DEFAULT_SEED) -> int:
    """Replace every NMF2D's per-forward random bases by one seeded draw; returns how many modules were fixed.

    The draw follows the official one (uniform in [0, 1), L2-normalised over D), from a single
    ``torch.Generator`` seeded with ``seed``, in module order (flow decoder before depth decoder).
    """
    generator = torch.Generator().manual_seed(int(seed))
    count = 0
    for name, module in network.named_modules():
        if type(module).__name__ != "NMF2D":
            continue
        if not callable(getattr(module, "_build_bases", None)) or not all(hasattr(module, a) for a in "SDR"):
            raise OfficialPackageError(
                f"{name} ({type(module).__name__}) lacks _build_bases/S/D/R: this iaai version differs from the "
                f"ICCV 2025 release the converter follows ({OFFICIAL_REPO})"
            )
        bases = F.normalize(torch.rand((module.S, module.D, module.R), generator=generator), dim=1)
        module.register_buffer("fixed_bases", bases, persistent=False)
        module._build_bases = functools.partial(_fixed_bases, module)
        count += 1
    if count == 0:
        raise OfficialPackageError(
            f"no NMF2D module found in the official network: this iaai version differs from the ICCV 2025 "
            f"release the converter follows ({OFFICIAL_REPO})"
        )
    return count


class OfficialFlowDepth(nn.Module):
    """The official network under this project's contract.

    Input: ImageNet-normalised RGB (1,3,H,W). Outputs: flow (1,2,H,W), pixels of the input across the
    exposure; depth (1,1,H,W), metres.
    """

    def __init__(self, network: nn.Module) -> None:
        super().__init__()
        self.network = network

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.network({"image": image})
        return out["flow_field"], out["depth"]


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(functools.partial(handle.read, 1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_official_state(path: str | Path) -> dict[str, torch.Tensor]:
    """The checkpoint's state dict: ``torch.load(weights_only=True)``, or safetensors for ``.safetensors``.

    Accepts a plain state dict or one wrapped under 'state_dict' / 'model'; strips a 'module.' prefix.
    """
    path = Path(path)
    if path.suffix == ".safetensors":
        try:
            from safetensors.torch import load_file
        except ImportError:
            raise OfficialCheckpointError(
                f"{path} is a safetensors file: pip install safetensors, or pass the .pth checkpoint"
            ) from None
        try:
            state: object = load_file(str(path))
        except Exception as exc:  # safetensors raises its own error types
            raise OfficialCheckpointError(f"{path} could not be read as safetensors ({exc})") from exc
    else:
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # UnpicklingError for non-tensor objects, RuntimeError for non-torch files
            raise OfficialCheckpointError(
                f"{path} could not be loaded with torch.load(weights_only=True) ({type(exc).__name__}: "
                f"{str(exc).splitlines()[0] if str(exc) else ''}); pass the official model weights (.pth state "
                "dict), not a training-state pickle"
            ) from exc
    for key in ("state_dict", "model"):
        if isinstance(state, Mapping) and isinstance(state.get(key), Mapping):
            state = state[key]
    if not isinstance(state, Mapping) or not state or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise OfficialCheckpointError(f"{path} holds no state dict of tensors; pass the official model weights")
    prefix = "module."
    if all(str(k).startswith(prefix) for k in state):
        state = {str(k)[len(prefix) :]: v for k, v in state.items()}
    return {str(k): v for k, v in state.items()}


def load_official_weights(network: nn.Module, state: Mapping[str, torch.Tensor], path: str | Path) -> None:
    """Load ``state`` into ``network`` (every key must match), with an error naming what does not."""
    try:
        missing, unexpected = network.load_state_dict(dict(state), strict=False)
    except RuntimeError as exc:  # shape mismatches
        raise OfficialCheckpointError(
            f"{path} does not fit the official {OFFICIAL_CLASS}: {str(exc).splitlines()[-1].strip()}"
        ) from exc
    if missing or unexpected:
        raise OfficialCheckpointError(
            f"{path} does not fit the official {OFFICIAL_CLASS}: {len(missing)} missing keys {missing[:3]}, "
            f"{len(unexpected)} unexpected keys {unexpected[:3]}; pass the official SegNeXt checkpoint"
        )


def official_metadata(
    network: nn.Module,
    height: int,
    width: int,
    seed: int,
    checkpoint: str | Path | None,
    checkpoint_sha256: str,
    training_data: str,
) -> ModelMetadata:
    """docs/design.md metadata for the converted official network, with provenance (checkpoint, bases seed)."""
    return ModelMetadata(
        input_height=height,
        input_width=width,
        mean=IMAGENET_MEAN,
        std=IMAGENET_STD,
        output_stride=1,
        flow_sign="consistent",
        provenance={
            "architecture": f"official Image-as-an-IMU {OFFICIAL_CLASS} (SegNeXt MSCAN encoder, LightHamHead flow "
            "and depth decoders), pose head off",
            "parameters": str(sum(p.numel() for p in network.parameters())),
            "source": f"{OFFICIAL_REPO} (MIT), {OFFICIAL_DISTRIBUTION} {official_version()}",
            "checkpoint": str(Path(checkpoint).resolve()) if checkpoint else "none (random initialisation)",
            "checkpoint_sha256": checkpoint_sha256,
            "nmf_bases": f"Hamburger NMF bases fixed with seed {seed} (torch.rand, L2-normalised, drawn once at "
            "export; the official network draws new ones every forward pass)",
            "training_data": training_data,
            "converter": PROG,
            "commit": git_commit(),
        },
    )


def convert_official(
    checkpoint: str | Path | None,
    output: str | Path,
    height: int = INPUT_SIZE[0],
    width: int = INPUT_SIZE[1],
    seed: int = DEFAULT_SEED,
    training_data: str = DEFAULT_TRAINING_DATA,
    tolerance: float = 1e-4,
) -> float:
    """Export the official network (weights from ``checkpoint``; None: random init) to ONNX; returns max |onnx - torch|.

    Raises OfficialPackageError / OfficialCheckpointError with what to do, RuntimeError when the export
    differs from torch by more than ``tolerance``.
    """
    if height <= 0 or width <= 0 or height % SIDE_MULTIPLE or width % SIDE_MULTIPLE:
        raise ValueError(
            f"input size {height}x{width}: the official network needs sides that are positive multiples of "
            f"{SIDE_MULTIPLE}; use its training size {INPUT_SIZE[0]}x{INPUT_SIZE[1]}"
        )
    network = build_official_network()
    sha = "none"
    if checkpoint is not None:
        load_official_weights(network, read_official_state(checkpoint), checkpoint)
        sha = file_sha256(checkpoint)
    network.eval()
    fix_nmf_bases(network, seed)
    meta = official_metadata(network, height, width, seed, checkpoint, sha, training_data)
    return export_onnx(OfficialFlowDepth(network), output, meta, tolerance=tolerance)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Convert the official Image-as-an-IMU checkpoint to ONNX under this project's model contract "
        f"(needs the official package: {INSTALL_HINT}).",
    )
    parser.add_argument("--checkpoint", required=True, help="official weights (.pth state dict or .safetensors)")
    parser.add_argument("--output", required=True, help="ONNX file to write")
    parser.add_argument("--height", type=int, default=INPUT_SIZE[0], help="input rows (multiple of 32; trained: 224)")
    parser.add_argument("--width", type=int, default=INPUT_SIZE[1], help="input columns (multiple of 32; trained: 320)")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help="seed of the fixed Hamburger NMF bases")
    parser.add_argument("--training-data", default=DEFAULT_TRAINING_DATA, help="provenance note")
    args = parser.parse_args(argv)
    if not Path(args.checkpoint).is_file():
        print(
            f"{PROG}: checkpoint {args.checkpoint} not found; pass the official model weights (.pth), linked from "
            f"the README of {OFFICIAL_REPO}",
            file=sys.stderr,
        )
        return 2
    try:
        diff = convert_official(args.checkpoint, args.output, args.height, args.width, args.seed, args.training_data)
    except (OfficialPackageError, OfficialCheckpointError, ValueError, ModelError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 1
    print(
        f"wrote {args.output}: {args.height}x{args.width}, NMF bases seed {args.seed}, max |onnx - torch| = {diff:.2e}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
