"""ONNX model runner: loads a flow + depth network and checks it meets docs/design.md's "Model I/O contract"."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import onnxruntime as ort

LOGGER = logging.getLogger("blur_imu_ros")

PACKAGE = "blur_imu_ros"
DEFAULT_MODEL_NAME = "blur_imu_unet.onnx"
METADATA_KEYS = (
    "input_height",
    "input_width",
    "mean",
    "std",
    "output_stride",
    "flow_units",
    "depth_units",
    "flow_sign",
)
"""metadata_props keys every model must carry (docs/design.md); other keys are provenance."""
FLOW_SIGNS = ("consistent", "per_pixel")
FLOW_UNITS = ("pixels", "px")
DEPTH_UNITS = ("metres", "meters", "m")
INPUT_NAME = "image"
FLOW_NAME = "flow"
DEPTH_NAME = "depth"
_CONTRACT_HINT = "see docs/design.md, 'Model I/O contract'"
_FILE_HINT = "set model_path to an ONNX file meeting docs/design.md's contract or reinstall the package"
_PROVIDER_ALIASES = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
    "trt": "TensorrtExecutionProvider",
}


class ModelError(RuntimeError):
    """A model file that cannot be used; the message says what to fix."""


def _parse_int(key: str, value: str) -> int:
    try:
        return int(str(value).strip())
    except ValueError:
        raise ModelError(f"model metadata {key}={value!r} is not an integer; {_CONTRACT_HINT}") from None


def _parse_triple(key: str, value: str) -> tuple[float, float, float]:
    """Three floats from a JSON list '[0.485, 0.456, 0.406]' or a comma separated '0.485,0.456,0.406'."""
    text = str(value).strip()
    try:
        items = json.loads(text) if text.startswith("[") else [float(v) for v in text.split(",")]
        numbers = tuple(float(v) for v in items)
    except (ValueError, TypeError):
        raise ModelError(
            f"model metadata {key}={value!r} is not a list of numbers; write it as '[0.5, 0.5, 0.5]'"
        ) from None
    if len(numbers) != 3:
        raise ModelError(f"model metadata {key}={value!r} needs 3 values (R, G, B), got {len(numbers)}")
    return numbers


@dataclass(frozen=True)
class ModelMetadata:
    """The model's metadata_props: input size (pixels), RGB normalisation, output stride and conventions."""

    input_height: int
    input_width: int
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    output_stride: int
    flow_units: str = "pixels"
    depth_units: str = "metres"
    flow_sign: str = "consistent"
    provenance: dict[str, str] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean", tuple(float(v) for v in self.mean))
        object.__setattr__(self, "std", tuple(float(v) for v in self.std))
        object.__setattr__(self, "provenance", {str(k): str(v) for k, v in self.provenance.items()})
        self.validate()

    def validate(self) -> None:
        """Raise ModelError naming the first inconsistent field and what to set instead."""
        if self.input_height <= 0 or self.input_width <= 0:
            raise ModelError(
                f"model metadata input_height={self.input_height}, input_width={self.input_width} must be > 0"
            )
        for key, values in (("mean", self.mean), ("std", self.std)):
            if len(values) != 3 or not all(math.isfinite(v) for v in values):
                raise ModelError(f"model metadata {key}={list(values)} needs 3 finite values (R, G, B)")
        if not all(v > 0 for v in self.std):
            raise ModelError(f"model metadata std={list(self.std)} must be > 0 in every channel")
        stride = self.output_stride
        if stride <= 0 or self.input_height % stride or self.input_width % stride:
            raise ModelError(
                f"model metadata output_stride={stride} must be a positive divisor of input_height="
                f"{self.input_height} and input_width={self.input_width}"
            )
        if self.flow_sign not in FLOW_SIGNS:
            raise ModelError(f"model metadata flow_sign={self.flow_sign!r} must be one of {', '.join(FLOW_SIGNS)}")
        if self.flow_units not in FLOW_UNITS:
            raise ModelError(
                f"model metadata flow_units={self.flow_units!r}: the flow must be in pixels of the input "
                f"resolution; set flow_units to 'pixels' ({_CONTRACT_HINT})"
            )
        if self.depth_units not in DEPTH_UNITS:
            raise ModelError(
                f"model metadata depth_units={self.depth_units!r}: the depth must be metric; set depth_units "
                f"to 'metres' ({_CONTRACT_HINT})"
            )
        clash = sorted(set(self.provenance) & set(METADATA_KEYS))
        if clash:
            raise ModelError(f"provenance keys {clash} clash with the contract's metadata keys; rename them")

    @property
    def output_height(self) -> int:
        """Rows of the flow and depth outputs."""
        return self.input_height // self.output_stride

    @property
    def output_width(self) -> int:
        """Columns of the flow and depth outputs."""
        return self.input_width // self.output_stride

    @classmethod
    def from_props(cls, props: Mapping[str, str]) -> ModelMetadata:
        """Parse an ONNX model's metadata_props; every key beyond the contract's goes to provenance."""
        missing = [k for k in METADATA_KEYS if k not in props]
        if missing:
            raise ModelError(
                f"model metadata lacks {', '.join(missing)}; export the model with these metadata_props "
                f"({_CONTRACT_HINT})"
            )
        return cls(
            input_height=_parse_int("input_height", props["input_height"]),
            input_width=_parse_int("input_width", props["input_width"]),
            mean=_parse_triple("mean", props["mean"]),
            std=_parse_triple("std", props["std"]),
            output_stride=_parse_int("output_stride", props["output_stride"]),
            flow_units=str(props["flow_units"]).strip(),
            depth_units=str(props["depth_units"]).strip(),
            flow_sign=str(props["flow_sign"]).strip(),
            provenance={k: v for k, v in props.items() if k not in METADATA_KEYS},
        )

    def to_props(self) -> dict[str, str]:
        """metadata_props strings for an exporter (mean and std as JSON lists); inverse of from_props."""
        return {
            "input_height": str(self.input_height),
            "input_width": str(self.input_width),
            "mean": json.dumps(list(self.mean)),
            "std": json.dumps(list(self.std)),
            "output_stride": str(self.output_stride),
            "flow_units": self.flow_units,
            "depth_units": self.depth_units,
            "flow_sign": self.flow_sign,
            **self.provenance,
        }


def default_model_path() -> Path:
    """The shipped model: share/blur_imu_ros/models/<DEFAULT_MODEL_NAME> of the installed package.

    Looks in the ament index (ROS installs, AMENT_PREFIX_PATH), then in sys.prefix (pip install), then in the
    source tree's models/; returns the first that exists, else the installed location (for the error message).
    """
    candidates: list[Path] = []
    try:
        from ament_index_python.packages import get_package_share_directory

        # PackageNotFoundError is a KeyError; OSError when AMENT_PREFIX_PATH is unset
        with contextlib.suppress(LookupError, OSError):
            candidates.append(Path(get_package_share_directory(PACKAGE)) / "models" / DEFAULT_MODEL_NAME)
    except ImportError:
        pass
    candidates.append(Path(sys.prefix) / "share" / PACKAGE / "models" / DEFAULT_MODEL_NAME)
    candidates.append(Path(__file__).resolve().parent.parent / "models" / DEFAULT_MODEL_NAME)
    return next((p for p in candidates if p.is_file()), candidates[0])


def _resolve_providers(requested: Iterable[str] | str) -> list[str]:
    """onnxruntime provider names to use: the requested ones that are available, CPU always last."""
    names = [requested] if isinstance(requested, str) else list(requested)
    known = set(ort.get_all_providers())
    available = set(ort.get_available_providers())
    chosen: list[str] = []
    for raw in names:
        name = _PROVIDER_ALIASES.get(str(raw).strip().lower(), str(raw).strip())
        if name not in known:
            raise ModelError(
                f"unknown onnxruntime provider {raw!r}; use CPUExecutionProvider, CUDAExecutionProvider or "
                "TensorrtExecutionProvider"
            )
        if name not in available:
            LOGGER.warning(
                "onnxruntime provider %s is not available here (available: %s); falling back to CPU. "
                "Install onnxruntime-gpu with matching CUDA/TensorRT libraries to use it",
                name,
                ", ".join(sorted(available)),
            )
            continue
        if name not in chosen:
            chosen.append(name)
    if "CPUExecutionProvider" in chosen:
        chosen.remove("CPUExecutionProvider")
    return [*chosen, "CPUExecutionProvider"]


def _shape_text(shape: Sequence[object]) -> str:
    return "[" + ",".join(str(d) for d in shape) + "]"


def _check_shape(what: str, actual: Sequence[object], expected: Sequence[int]) -> None:
    """Compare a declared tensor shape with the contract; the channel dim (1) must be fixed, others may be symbolic."""
    ok = len(actual) == len(expected) and all(
        a == e if isinstance(a, int) else k != 1 for k, (a, e) in enumerate(zip(actual, expected, strict=True))
    )
    if not ok:
        raise ModelError(f"{what} has shape {_shape_text(actual)}, the contract needs {_shape_text(expected)}")


class ModelRunner:
    """Runs a flow + depth ONNX model with onnxruntime after validating the I/O contract and metadata."""

    def __init__(
        self,
        path: str | Path,
        providers: Iterable[str] | str = ("CPUExecutionProvider",),
        num_threads: int = 2,
    ) -> None:
        self.path = Path(path).expanduser()
        if self.path.is_dir():
            onnx = sorted(p.name for p in self.path.glob("*.onnx"))
            inside = f" (it holds {', '.join(onnx)})" if onnx else ""
            raise ModelError(f"model file {self.path} is a directory{inside}; set model_path to the .onnx file itself")
        if not self.path.is_file():
            raise ModelError(f"model file {self.path} not found; {_FILE_HINT}")
        if int(num_threads) != num_threads or num_threads < 0:
            raise ModelError(f"num_threads={num_threads} must be an integer >= 0 (0: onnxruntime's default)")
        wanted = _resolve_providers(providers)
        options = ort.SessionOptions()
        options.intra_op_num_threads = int(num_threads)
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        try:
            self._session = ort.InferenceSession(str(self.path), sess_options=options, providers=wanted)
        except Exception as exc:  # onnxruntime raises its own exception types (InvalidProtobuf, Fail, ...)
            raise ModelError(f"could not load {self.path} as an ONNX model ({exc}); {_FILE_HINT}") from exc
        self.providers_in_use: list[str] = list(self._session.get_providers())
        lost = [p for p in wanted if p not in self.providers_in_use]
        if lost:
            LOGGER.warning(
                "onnxruntime could not start %s for %s; running on %s", lost, self.path, self.providers_in_use
            )
        try:
            self.metadata = ModelMetadata.from_props(self._session.get_modelmeta().custom_metadata_map)
        except ModelError as exc:
            raise ModelError(f"{self.path}: {exc}") from None
        self._check_io()

    def _check_io(self) -> None:
        """Check input `image` [1,3,H,W] and outputs `flow` [1,2,H/s,W/s], `depth` [1,1,H/s,W/s] (float32)."""
        meta = self.metadata
        inputs = self._session.get_inputs()
        if [i.name for i in inputs] != [INPUT_NAME]:
            raise ModelError(
                f"{self.path}: inputs are {[i.name for i in inputs]}, the contract needs one input named "
                f"{INPUT_NAME!r} ({_CONTRACT_HINT})"
            )
        image = inputs[0]
        if image.type != "tensor(float)":
            raise ModelError(f"{self.path}: input {INPUT_NAME!r} is {image.type}, the contract needs float32")
        _check_shape(f"{self.path}: input {INPUT_NAME!r}", image.shape, (1, 3, meta.input_height, meta.input_width))
        outputs = {o.name: o for o in self._session.get_outputs()}
        missing = [n for n in (FLOW_NAME, DEPTH_NAME) if n not in outputs]
        if missing:
            raise ModelError(
                f"{self.path}: outputs are {list(outputs)}, the contract needs {FLOW_NAME!r} and {DEPTH_NAME!r} "
                f"(missing {missing}; {_CONTRACT_HINT})"
            )
        h, w = meta.output_height, meta.output_width
        for name, channels in ((FLOW_NAME, 2), (DEPTH_NAME, 1)):
            out = outputs[name]
            if out.type != "tensor(float)":
                raise ModelError(f"{self.path}: output {name!r} is {out.type}, the contract needs float32")
            _check_shape(
                f"{self.path}: output {name!r} (output_stride={meta.output_stride})", out.shape, (1, channels, h, w)
            )

    def run(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Run the network on a normalised (1, 3, H, W) float32 image.

        Returns flow (2, h, w) in pixels of the input resolution (u, v) and depth (h, w) in metres, with
        h = H / output_stride, w = W / output_stride.
        """
        meta = self.metadata
        expected = (1, 3, meta.input_height, meta.input_width)
        if image.shape != expected or image.dtype != np.float32:
            raise ModelError(
                f"model input must be float32 {_shape_text(expected)}, got {image.dtype} {_shape_text(image.shape)}; "
                "preprocess with crop_resize and normalize to the model's input size"
            )
        flow, depth = self._session.run([FLOW_NAME, DEPTH_NAME], {INPUT_NAME: np.ascontiguousarray(image)})
        h, w = meta.output_height, meta.output_width
        if flow.shape != (1, 2, h, w) or depth.shape != (1, 1, h, w):
            raise ModelError(
                f"{self.path} returned flow {_shape_text(flow.shape)} and depth {_shape_text(depth.shape)}, the "
                f"contract needs [1,2,{h},{w}] and [1,1,{h},{w}] (output_stride={meta.output_stride})"
            )
        return flow[0], depth[0, 0]
