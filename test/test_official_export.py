"""blur-imu-export-official: conversion of the official Image-as-an-IMU network, and its error messages.

The end-to-end export needs the official package (``iaai``), which users install themselves; without it that
test is skipped and says why. The other tests need no official code.
"""

from __future__ import annotations

import hashlib
import sys
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from torch import nn

from blur_imu_ros.model import ModelRunner
from blur_imu_ros.training import official


def _official_class_or_skip() -> type[nn.Module]:
    try:
        return official.import_official_network_class()
    except official.OfficialPackageError as exc:
        pytest.skip(f"official package not importable here: {exc}")


def test_random_official_network_exports_deterministically_within_1e4(tmp_path, capsys):
    cls = _official_class_or_skip()
    torch.manual_seed(0)
    network = cls(supervise_pose=False, device="cpu").eval()
    checkpoint = tmp_path / "official_random.pth"
    torch.save(network.state_dict(), checkpoint)
    output = tmp_path / "official.onnx"
    rc = official.main(["--checkpoint", str(checkpoint), "--output", str(output), "--height", "64", "--width", "96"])
    assert rc == 0, capsys.readouterr().err

    runner = ModelRunner(output, num_threads=2)
    meta = runner.metadata
    assert (meta.input_height, meta.input_width, meta.output_stride) == (64, 96, 1)
    assert meta.flow_sign == "consistent"
    assert meta.mean == pytest.approx((0.485, 0.456, 0.406))
    assert "seed 0" in meta.provenance["nmf_bases"]
    assert meta.provenance["checkpoint_sha256"] == hashlib.sha256(checkpoint.read_bytes()).hexdigest()

    # the same weights with the same seeded bases in torch give the ONNX outputs
    reference = cls(supervise_pose=False, device="cpu")
    reference.load_state_dict(torch.load(checkpoint, weights_only=True))
    reference.eval()
    official.fix_nmf_bases(reference, seed=0)
    wrapped = official.OfficialFlowDepth(reference)
    image = np.random.default_rng(3).standard_normal((1, 3, 64, 96)).astype(np.float32)
    with torch.no_grad():
        flow_t, depth_t = (t.numpy() for t in wrapped(torch.from_numpy(image)))
    flow, depth = runner.run(image)
    assert flow.shape == (2, 64, 96) and depth.shape == (64, 96)
    assert np.abs(flow - flow_t[0]).max() <= 1e-4
    assert np.abs(depth - depth_t[0, 0]).max() <= 1e-4
    assert depth.min() > 0
    flow_again, _ = runner.run(image)
    np.testing.assert_array_equal(flow, flow_again)


class NMF2D(nn.Module):
    """Test double shaped like the official NMF module: fresh random bases on every call of _build_bases."""

    def __init__(self) -> None:
        super().__init__()
        self.S, self.D, self.R = 1, 8, 3

    def _build_bases(self, B: int, S: int, D: int, R: int, device: object = None) -> torch.Tensor:
        return torch.rand((B * S, D, R))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._build_bases(x.shape[0], self.S, self.D, self.R, device=x.device)


def test_fix_nmf_bases_makes_bases_seeded_normalised_and_repeatable():
    net = nn.Sequential(NMF2D(), nn.Sequential(NMF2D()))
    assert official.fix_nmf_bases(net, seed=7) == 2
    x = torch.zeros(2, 4)
    first, second = net[0](x), net[1][0](x)
    assert first.shape == (2, 8, 3)
    torch.testing.assert_close(first, net[0](x), rtol=0, atol=0)
    torch.testing.assert_close(first[0], first[1], rtol=0, atol=0)  # one draw shared by the batch
    torch.testing.assert_close(first.norm(dim=1), torch.ones(2, 3))  # unit columns, as the official draw
    assert not torch.allclose(first, second)  # the two decoders get independent draws

    again = nn.Sequential(NMF2D(), nn.Sequential(NMF2D()))
    official.fix_nmf_bases(again, seed=7)
    torch.testing.assert_close(again[0](x), first, rtol=0, atol=0)
    other = nn.Sequential(NMF2D())
    official.fix_nmf_bases(other, seed=8)
    assert not torch.allclose(other[0](x), first)


def test_fix_nmf_bases_refuses_a_network_without_nmf():
    with pytest.raises(official.OfficialPackageError, match="no NMF2D module"):
        official.fix_nmf_bases(nn.Linear(2, 2))


def test_missing_official_package_explains_how_to_install(tmp_path, monkeypatch, capsys):
    checkpoint = tmp_path / "model.pth"
    torch.save({"w": torch.zeros(1)}, checkpoint)
    monkeypatch.setitem(sys.modules, "iaai", None)  # makes `import iaai.model` raise ModuleNotFoundError
    monkeypatch.delitem(sys.modules, "iaai.model", raising=False)
    output = tmp_path / "out.onnx"
    assert official.main(["--checkpoint", str(checkpoint), "--output", str(output)]) == 2
    err = capsys.readouterr().err
    assert "not installed" in err
    assert "git clone https://github.com/jerredchen/image-as-an-imu && pip install ./image-as-an-imu" in err
    assert not output.exists()


def test_missing_official_dependency_is_named(monkeypatch):
    def fail(name):
        raise ModuleNotFoundError("No module named 'torchvision'", name="torchvision")

    monkeypatch.setattr(official.importlib, "import_module", fail)
    with pytest.raises(official.OfficialPackageError, match="needs 'torchvision'"):
        official.import_official_network_class()


def test_missing_checkpoint_file_is_reported(tmp_path, capsys):
    output = tmp_path / "out.onnx"
    rc = official.main(["--checkpoint", str(tmp_path / "absent.pth"), "--output", str(output)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "absent.pth not found" in err and "official model weights" in err
    assert not output.exists()


def test_input_size_must_be_a_multiple_of_32(tmp_path, capsys):
    checkpoint = tmp_path / "model.pth"
    torch.save({"w": torch.zeros(1)}, checkpoint)
    args = ["--checkpoint", str(checkpoint), "--output", str(tmp_path / "o.onnx"), "--height", "100"]
    assert official.main(args) == 2
    assert "multiples of 32" in capsys.readouterr().err


def test_state_dict_is_unwrapped_and_module_prefix_stripped(tmp_path):
    path = tmp_path / "wrapped.pth"
    torch.save({"state_dict": {"module.a.weight": torch.ones(2), "module.b": torch.zeros(1)}}, path)
    state = official.read_official_state(path)
    assert sorted(state) == ["a.weight", "b"]
    assert state["a.weight"].tolist() == [1.0, 1.0]


@dataclass
class _TrainingState:
    step: int


def test_checkpoint_with_python_objects_is_refused_by_weights_only(tmp_path):
    path = tmp_path / "pickle.pth"
    torch.save({"trainer": _TrainingState(3), "w": torch.zeros(1)}, path)
    with pytest.raises(official.OfficialCheckpointError, match=r"weights_only=True"):
        official.read_official_state(path)


def test_checkpoint_with_wrong_keys_names_them():
    net = nn.Linear(2, 2)
    with pytest.raises(official.OfficialCheckpointError, match=r"1 missing keys \['bias'\], 1 unexpected keys"):
        official.load_official_weights(net, {"weight": torch.zeros(2, 2), "extra": torch.zeros(1)}, "x.pth")
