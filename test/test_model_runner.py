"""ModelRunner on small ONNX graphs that meet or break docs/design.md's "Model I/O contract"."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from onnx_graphs import constant_model, contract_props, expected_outputs, pooling_model, save

from blur_imu_ros.model import DEFAULT_MODEL_NAME, ModelError, ModelMetadata, ModelRunner, default_model_path

H, W, S = 32, 48, 4


@pytest.fixture
def image() -> np.ndarray:
    return np.random.default_rng(0).normal(0.0, 1.0, (1, 3, H, W)).astype(np.float32)


def test_contract_model_returns_flow_and_depth_at_output_stride(tmp_path, image):
    runner = ModelRunner(save(pooling_model(H, W, S), tmp_path / "m.onnx"), num_threads=1)
    flow, depth = runner.run(image)
    want_flow, want_depth = expected_outputs(image, S)
    assert flow.shape == (2, H // S, W // S) and depth.shape == (H // S, W // S)
    assert flow.dtype == np.float32 and depth.dtype == np.float32
    np.testing.assert_allclose(flow, want_flow, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(depth, want_depth, rtol=1e-5)
    assert runner.providers_in_use == ["CPUExecutionProvider"]


def test_metadata_is_parsed_from_the_model(tmp_path):
    runner = ModelRunner(save(pooling_model(H, W, S), tmp_path / "m.onnx"))
    meta = runner.metadata
    assert (meta.input_height, meta.input_width, meta.output_stride) == (H, W, S)
    assert (meta.output_height, meta.output_width) == (8, 12)
    assert meta.mean == pytest.approx((0.485, 0.456, 0.406))  # written as a JSON list
    assert meta.std == pytest.approx((0.229, 0.224, 0.225))  # written comma separated
    assert meta.flow_sign == "consistent"
    assert meta.provenance == {"training_data": "none (test graph)", "commit": "test"}


def test_metadata_props_round_trip():
    meta = ModelMetadata(224, 320, (0.5, 0.4, 0.3), (0.2, 0.25, 0.3), 8, flow_sign="per_pixel", provenance={"a": "b"})
    props = meta.to_props()
    assert props["mean"] == "[0.5, 0.4, 0.3]" and props["output_stride"] == "8" and props["a"] == "b"
    assert ModelMetadata.from_props(props) == meta


def test_constant_model_returns_the_given_fields(tmp_path, image):
    rng = np.random.default_rng(1)
    flow = rng.normal(0, 2, (2, 8, 12)).astype(np.float32)
    depth = rng.uniform(1, 5, (8, 12)).astype(np.float32)
    runner = ModelRunner(save(constant_model(flow, depth, H, W, flow_sign="per_pixel"), tmp_path / "c.onnx"))
    got_flow, got_depth = runner.run(image)
    np.testing.assert_array_equal(got_flow, flow)
    np.testing.assert_array_equal(got_depth, depth)
    assert runner.metadata.flow_sign == "per_pixel" and runner.metadata.output_stride == 4


def test_missing_file(tmp_path):
    with pytest.raises(ModelError, match=r"model file .*nope\.onnx not found; set model_path to an ONNX file"):
        ModelRunner(tmp_path / "nope.onnx")


def test_file_that_is_not_onnx(tmp_path):
    path = tmp_path / "junk.onnx"
    path.write_bytes(b"this is not a protobuf")
    with pytest.raises(ModelError, match=r"could not load .*junk\.onnx as an ONNX model .*set model_path"):
        ModelRunner(path)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"input_name": "input"}, r"inputs are \['input'\], the contract needs one input named 'image'"),
        ({"flow_name": "motion"}, r"the contract needs 'flow' and 'depth' \(missing \['flow'\]"),
        (
            {"flow_channels": 3},
            r"output 'flow' \(output_stride=4\) has shape \[1,3,8,12\], the contract needs \[1,2,8,12\]",
        ),
        ({"input_shape": (1, 3, 64, 48)}, r"input 'image' has shape \[1,3,64,48\], the contract needs \[1,3,32,48\]"),
    ],
)
def test_contract_violations_in_the_graph(tmp_path, kwargs, message):
    path = save(pooling_model(H, W, S, **kwargs), tmp_path / "bad.onnx")
    with pytest.raises(ModelError, match=message):
        ModelRunner(path)


def test_stride_in_metadata_disagreeing_with_outputs(tmp_path):
    props = contract_props(H, W, 2)  # graph pools by 4
    with pytest.raises(ModelError, match=r"output 'flow' \(output_stride=2\) has shape \[1,2,8,12\].*\[1,2,16,24\]"):
        ModelRunner(save(pooling_model(H, W, S, props=props), tmp_path / "m.onnx"))


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"flow_sign": None, "std": None}, r"model metadata lacks std, flow_sign; export the model"),
        ({"flow_sign": "unsigned"}, r"flow_sign='unsigned' must be one of consistent, per_pixel"),
        ({"output_stride": "5"}, r"output_stride=5 must be a positive divisor of input_height=32 and input_width=48"),
        ({"mean": "[0.5, 0.5]"}, r"mean='\[0.5, 0.5\]' needs 3 values \(R, G, B\), got 2"),
        ({"std": "0.2,0,0.2"}, r"std=\[0.2, 0.0, 0.2\] must be > 0"),
        ({"mean": "grey"}, r"mean='grey' is not a list of numbers"),
        ({"input_width": "48px"}, r"input_width='48px' is not an integer"),
        ({"depth_units": "inverse_metres"}, r"depth_units='inverse_metres': the depth must be metric"),
        ({"input_height": "64"}, r"input 'image' has shape \[1,3,32,48\], the contract needs \[1,3,64,48\]"),
    ],
)
def test_bad_metadata(tmp_path, overrides, message):
    path = save(pooling_model(H, W, S, props=contract_props(H, W, S, **overrides)), tmp_path / "m.onnx")
    with pytest.raises(ModelError, match=message):
        ModelRunner(path)


def test_symbolic_batch_and_spatial_dims_are_accepted(tmp_path, image):
    model = pooling_model(H, W, S, input_shape=("batch", 3, "height", "width"), flow_shape=("batch", 2, "h", "w"))
    flow, _ = ModelRunner(save(model, tmp_path / "dyn.onnx")).run(image)
    np.testing.assert_allclose(flow, expected_outputs(image, S)[0], rtol=1e-5, atol=1e-5)


def test_symbolic_channel_dim_is_rejected(tmp_path):
    model = pooling_model(H, W, S, input_shape=(1, "channels", H, W))
    with pytest.raises(
        ModelError, match=r"input 'image' has shape \[1,channels,32,48\], the contract needs \[1,3,32,48\]"
    ):
        ModelRunner(save(model, tmp_path / "dyn.onnx"))


def test_run_rejects_wrong_input(tmp_path, image):
    runner = ModelRunner(save(pooling_model(H, W, S), tmp_path / "m.onnx"))
    with pytest.raises(ModelError, match=r"model input must be float32 \[1,3,32,48\], got float64 \[1,3,32,48\]"):
        runner.run(image.astype(np.float64))
    with pytest.raises(ModelError, match=r"got float32 \[1,3,48,32\]"):
        runner.run(np.zeros((1, 3, 48, 32), np.float32))


def test_unavailable_gpu_provider_warns_and_falls_back_to_cpu(tmp_path, caplog, monkeypatch):
    import onnxruntime as ort

    monkeypatch.setattr(ort, "get_available_providers", lambda: ["CPUExecutionProvider"])
    path = save(pooling_model(H, W, S), tmp_path / "m.onnx")
    with caplog.at_level(logging.WARNING, logger="blur_imu_ros"):
        runner = ModelRunner(path, providers=("CUDAExecutionProvider", "tensorrt"))
    assert runner.providers_in_use == ["CPUExecutionProvider"]
    warned = [r.getMessage() for r in caplog.records if r.name == "blur_imu_ros"]
    assert len(warned) == 2
    assert "CUDAExecutionProvider is not available" in warned[0] and "falling back to CPU" in warned[0]
    assert "TensorrtExecutionProvider is not available" in warned[1]


def test_unknown_provider_name(tmp_path):
    with pytest.raises(ModelError, match=r"unknown onnxruntime provider 'GPU'"):
        ModelRunner(save(pooling_model(H, W, S), tmp_path / "m.onnx"), providers=["GPU"])


def test_negative_thread_count(tmp_path):
    with pytest.raises(ModelError, match=r"num_threads=-1 must be an integer >= 0"):
        ModelRunner(save(pooling_model(H, W, S), tmp_path / "m.onnx"), num_threads=-1)


def test_default_model_path_names_the_shipped_model():
    path = default_model_path()
    assert path.name == DEFAULT_MODEL_NAME
    share_or_source = path.parent.parent
    assert path.parent.name == "models"
    assert share_or_source.name == "blur_imu_ros" or share_or_source == Path(__file__).resolve().parents[1]
