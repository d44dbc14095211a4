"""A BlurNet with the weights of an exported ONNX model (the shipped one has no training checkpoint).

``blur-imu-export`` writes BlurNet in eval mode, where torch folds every BatchNorm into the
convolution before it: the ONNX graph holds each learned convolution as one weight and bias, in the
order the network runs them. Loading them back gives each convolution the folded weight and its
BatchNorm the identity (mean 0, variance 1 - eps, scale 1) with the folded bias as its shift, which is
the same function; the loaded network is checked against onnxruntime on a random image.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from torch import nn

from ..model import ModelError, ModelMetadata, ModelRunner
from .network import BlurNet, NetConfig

ARCHITECTURE_KEY = "architecture"  # provenance key blur-imu-export writes: "BlurNet {NetConfig as a dict}"


def net_config_from_metadata(metadata: ModelMetadata, path: str | Path) -> NetConfig:
    """The NetConfig in a model's ``architecture`` provenance; ModelError when it is not a BlurNet."""
    text = metadata.provenance.get(ARCHITECTURE_KEY, "")
    if not text.startswith("BlurNet "):
        raise ModelError(
            f"{path}: metadata architecture={text!r} is not a BlurNet; only models written by "
            "blur-imu-export (BlurNet) can be adapted"
        )
    try:
        fields = ast.literal_eval(text[len("BlurNet ") :])
        return NetConfig(**fields)
    except (ValueError, SyntaxError, TypeError) as exc:
        raise ModelError(f"{path}: cannot read the BlurNet settings in metadata architecture={text!r}: {exc}") from None


def _learned_convolutions(net: BlurNet) -> list[tuple[nn.Conv2d, nn.BatchNorm2d | None]]:
    """The network's nn.Conv2d in the order a forward pass runs them, each with the BatchNorm after it."""
    following = {}
    for module in net.modules():
        if isinstance(module, nn.Sequential):
            layers = list(module)
            for conv, after in zip(layers, [*layers[1:], None], strict=True):
                if isinstance(conv, nn.Conv2d):
                    following[conv] = after if isinstance(after, nn.BatchNorm2d) else None
    order: list[nn.Conv2d] = []
    hooks = [m.register_forward_hook(lambda m, *_: order.append(m)) for m in net.modules() if isinstance(m, nn.Conv2d)]
    try:
        with torch.no_grad():
            net.eval()(torch.zeros(1, 3, 64, 64))
    finally:
        for hook in hooks:
            hook.remove()
    return [(conv, following.get(conv)) for conv in order]


def _onnx_convolutions(model: onnx.ModelProto) -> list[tuple[np.ndarray, np.ndarray]]:
    """(weight, bias) of the graph's Conv nodes whose weights are initialisers (the learned ones), in order."""
    inits = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}
    out = []
    for node in model.graph.node:
        if node.op_type == "Conv" and node.input[1] in inits:
            bias = inits[node.input[2]] if len(node.input) > 2 and node.input[2] in inits else None
            weight = inits[node.input[1]]
            out.append((weight, bias if bias is not None else np.zeros(weight.shape[0], weight.dtype)))
    return out


def blurnet_from_onnx(path: str | Path, tolerance: float = 1e-3) -> tuple[BlurNet, ModelMetadata]:
    """The BlurNet of an ONNX model written by blur-imu-export, in eval mode, and the model's metadata.

    Raises ModelError when the file is not such a model or the loaded network's output differs from
    onnxruntime's by more than ``tolerance`` (px of flow, m of depth).
    """
    runner = ModelRunner(path, num_threads=1)
    meta = runner.metadata
    net = BlurNet(net_config_from_metadata(meta, path))
    convs = _learned_convolutions(net)
    weights = _onnx_convolutions(onnx.load(str(path)))
    if [tuple(c.weight.shape) for c, _ in convs] != [w.shape for w, _ in weights]:
        raise ModelError(
            f"{path}: its convolutions do not match the BlurNet of its metadata architecture; "
            "adapt a model written by blur-imu-export of this version"
        )
    with torch.no_grad():
        for (conv, norm), (weight, bias) in zip(convs, weights, strict=True):
            conv.weight.copy_(torch.tensor(weight))
            if norm is None:
                if conv.bias is None:
                    raise ModelError(f"{path}: a convolution without BatchNorm has no bias in this BlurNet")
                conv.bias.copy_(torch.tensor(bias))
                continue
            if norm.running_mean is None or norm.running_var is None:
                raise ModelError(f"{path}: this BlurNet's BatchNorm keeps no running statistics")
            norm.weight.fill_(1.0)
            norm.bias.copy_(torch.tensor(bias))
            norm.running_mean.zero_()
            norm.running_var.fill_(1.0 - norm.eps)
    net.eval()
    image = np.random.default_rng(0).standard_normal((1, 3, meta.input_height, meta.input_width)).astype(np.float32)
    flow, depth = runner.run(image)
    with torch.no_grad():
        flow_t, depth_t = net(torch.from_numpy(image))
    diff = max(float(np.abs(flow - flow_t[0].numpy()).max()), float(np.abs(depth - depth_t[0, 0].numpy()).max()))
    if not diff <= tolerance:
        raise ModelError(
            f"{path}: the BlurNet loaded from it differs from onnxruntime by {diff:.2e}; adapt a model "
            "written by blur-imu-export of this version"
        )
    return net, meta
