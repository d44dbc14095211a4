"""Small ONNX graphs for tests, built with the onnx helper API (meeting or deliberately breaking the model contract
of docs/design.md).

`pooling_model`: flow = FLOW_GAIN * AveragePool_s(image[:, 0:2]), depth = exp(AveragePool_s(image[:, 2:3])),
so tests can predict the outputs with `expected_outputs`. `constant_model`: returns a given flow and depth
whatever the input, for pipeline tests that need known network outputs.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
IR_VERSION = 8  # onnxruntime >= 1.15 reads it
FLOW_GAIN = 3.0
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def contract_props(height: int, width: int, stride: int, **overrides: str) -> dict[str, str]:
    """metadata_props that meet the contract; overrides replace (or, with value None, remove) keys."""
    props = {
        "input_height": str(height),
        "input_width": str(width),
        "mean": "[0.485, 0.456, 0.406]",
        "std": "0.229,0.224,0.225",
        "output_stride": str(stride),
        "flow_units": "pixels",
        "depth_units": "metres",
        "flow_sign": "consistent",
        "training_data": "none (test graph)",
        "commit": "test",
    }
    for key, value in overrides.items():
        if value is None:
            props.pop(key, None)
        else:
            props[key] = value
    return props


def _finish(graph: onnx.GraphProto, props: Mapping[str, str]) -> onnx.ModelProto:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="blur_imu_ros tests")
    model.ir_version = IR_VERSION
    helper.set_model_props(model, dict(props))
    onnx.checker.check_model(model)
    return model


def pooling_model(
    height: int = 32,
    width: int = 48,
    stride: int = 4,
    *,
    input_name: str = "image",
    flow_name: str = "flow",
    depth_name: str = "depth",
    input_shape: tuple | None = None,
    flow_shape: tuple | None = None,
    flow_channels: int = 2,
    props: Mapping[str, str] | None = None,
) -> onnx.ModelProto:
    """A contract model of input [1,3,height,width] and stride `stride`; keyword arguments break parts of it.

    `flow_channels` changes the flow tensor itself (e.g. 3 gives a [1,3,h,w] flow); `input_shape` and
    `flow_shape` change only the declared shapes (symbolic dims as strings).
    """
    h, w = height // stride, width // stride
    nodes = [
        helper.make_node("Identity", [input_name], ["img"]),
        helper.make_node("AveragePool", ["img"], ["pooled"], kernel_shape=[stride, stride], strides=[stride, stride]),
        helper.make_node("Slice", ["pooled", "f_start", "f_end", "axis1"], ["flow_pooled"]),
        helper.make_node("Mul", ["flow_pooled", "gain"], [flow_name]),
        helper.make_node("Slice", ["pooled", "d_start", "d_end", "axis1"], ["log_depth"]),
        helper.make_node("Exp", ["log_depth"], [depth_name]),
    ]
    initializers = [
        numpy_helper.from_array(np.array([0], np.int64), "f_start"),
        numpy_helper.from_array(np.array([flow_channels], np.int64), "f_end"),
        numpy_helper.from_array(np.array([2], np.int64), "d_start"),
        numpy_helper.from_array(np.array([3], np.int64), "d_end"),
        numpy_helper.from_array(np.array([1], np.int64), "axis1"),
        numpy_helper.from_array(np.array(FLOW_GAIN, np.float32), "gain"),
    ]
    graph = helper.make_graph(
        nodes,
        "pooling_flow_depth",
        [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, list(input_shape or (1, 3, height, width)))],
        [
            helper.make_tensor_value_info(flow_name, TensorProto.FLOAT, list(flow_shape or (1, flow_channels, h, w))),
            helper.make_tensor_value_info(depth_name, TensorProto.FLOAT, [1, 1, h, w]),
        ],
        initializer=initializers,
    )
    return _finish(graph, contract_props(height, width, stride) if props is None else props)


def expected_outputs(image: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """What `pooling_model` returns for a (1, 3, H, W) input: flow (2, h, w) and depth (h, w)."""
    _, c, height, width = image.shape
    pooled = image[0].reshape(c, height // stride, stride, width // stride, stride).mean(axis=(2, 4))
    return FLOW_GAIN * pooled[:2], np.exp(pooled[2])


def constant_model(
    flow: np.ndarray,
    depth: np.ndarray,
    height: int,
    width: int,
    *,
    flow_sign: str = "consistent",
    props: Mapping[str, str] | None = None,
) -> onnx.ModelProto:
    """A contract model that returns `flow` (2, h, w) px and `depth` (h, w) m for any input [1,3,height,width]."""
    flow = np.asarray(flow, np.float32)
    depth = np.asarray(depth, np.float32)
    h, w = depth.shape
    if flow.shape != (2, h, w) or height % h or width % w or height // h != width // w:
        raise ValueError(f"flow {flow.shape} / depth {depth.shape} do not fit a {height}x{width} input at one stride")
    stride = height // h
    # the input feeds the graph through a zero-weighted mean, so the graph depends on it as a real network does
    nodes = [
        helper.make_node("ReduceMean", ["image"], ["image_mean"], keepdims=1),
        helper.make_node("Mul", ["image_mean", "zero"], ["nothing"]),
        helper.make_node("Add", ["flow_const", "nothing"], ["flow"]),
        helper.make_node("Add", ["depth_const", "nothing"], ["depth"]),
    ]
    initializers = [
        numpy_helper.from_array(np.array(0.0, np.float32), "zero"),
        numpy_helper.from_array(flow[None], "flow_const"),
        numpy_helper.from_array(depth[None, None], "depth_const"),
    ]
    graph = helper.make_graph(
        nodes,
        "constant_flow_depth",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, height, width])],
        [
            helper.make_tensor_value_info("flow", TensorProto.FLOAT, [1, 2, h, w]),
            helper.make_tensor_value_info("depth", TensorProto.FLOAT, [1, 1, h, w]),
        ],
        initializer=initializers,
    )
    meta = contract_props(height, width, stride, flow_sign=flow_sign) if props is None else props
    return _finish(graph, meta)


def save(model: onnx.ModelProto, path: str | Path) -> Path:
    """Write `model` to `path` and return the path."""
    path = Path(path)
    onnx.save(model, str(path))
    return path
