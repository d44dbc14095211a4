"""A few training steps on rendered samples lower the loss, and the export meets the model contract."""

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch is the [train] extra")

from blur_imu_ros.model import ModelMetadata, ModelRunner  # noqa: E402
from blur_imu_ros.synth.render import SynthConfig  # noqa: E402
from blur_imu_ros.synth.shards import write_dataset  # noqa: E402
from blur_imu_ros.training.data import IMAGENET_MEAN, IMAGENET_STD  # noqa: E402
from blur_imu_ros.training.export import export_onnx  # noqa: E402
from blur_imu_ros.training.network import NetConfig  # noqa: E402
from blur_imu_ros.training.train import Trainer, TrainConfig  # noqa: E402

H, W = 64, 96


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    write_dataset(root / "data", count=12, seed=7, config=SynthConfig(height=H, width=W), workers=1, shard_size=12)
    cfg = TrainConfig(
        train_dir=str(root / "data"), val_dir=str(root / "data"), out_dir=str(root / "out"), steps=80,
        batch_size=4, crop=(H, W), lr=3e-3, warmup_steps=5, threads=1, pose_start_step=40, log_every=10,
        val_every=1000, net=NetConfig(widths=(8, 12, 16, 24, 32, 32)),
    )
    trainer = Trainer(cfg)
    losses = [trainer.train_step()["loss"] for _ in range(cfg.pose_start_step)]
    pose = [trainer.train_step() for _ in range(cfg.steps - cfg.pose_start_step)]
    trainer.save()
    return trainer, losses, pose, root


def test_training_steps_lower_the_loss(trained) -> None:
    _, losses, _, _ = trained
    first, last = np.mean(losses[:8]), np.mean(losses[-8:])
    assert last < 0.85 * first, f"loss {first:.3f} -> {last:.3f}"


def test_pose_stage_adds_a_finite_pose_loss(trained) -> None:
    _, _, pose, _ = trained
    assert all(np.isfinite(p["pose"]) and p["pose"] > 0 for p in pose)


def test_training_resumes_from_its_checkpoint(trained) -> None:
    trainer, _, _, _ = trained
    again = Trainer(trainer.cfg)
    assert again.step == trainer.step
    for a, b in zip(again.net.state_dict().values(), trainer.net.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_export_of_the_trained_model_passes_the_runner_contract(trained) -> None:
    trainer, _, _, root = trained
    meta = ModelMetadata(H, W, IMAGENET_MEAN, IMAGENET_STD, trainer.net.output_stride, flow_sign="per_pixel",
                         provenance={"training_steps": str(trainer.step)})
    diff = export_onnx(trainer.net, root / "m.onnx", meta)
    assert diff <= 1e-4
    runner = ModelRunner(root / "m.onnx", num_threads=1)
    flow, depth = runner.run(np.zeros((1, 3, H, W), np.float32))
    assert flow.shape == (2, H // 4, W // 4) and depth.shape == (H // 4, W // 4)
    assert runner.metadata.flow_sign == "per_pixel" and runner.metadata.provenance["training_steps"] == "80"
    assert np.all(depth > 0)
