"""A few training steps on rendered samples lower the loss, and the export meets the model contract."""

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch is the [train] extra")

from blur_imu_ros.model import ModelMetadata, ModelRunner  # noqa: E402
from blur_imu_ros.synth.render import SynthConfig  # noqa: E402
from blur_imu_ros.synth.shards import write_dataset  # noqa: E402
from blur_imu_ros.training.data import IMAGENET_MEAN, IMAGENET_STD  # noqa: E402
from blur_imu_ros.training.export import export_onnx  # noqa: E402
from blur_imu_ros.training.export import main as export_main_cli  # noqa: E402
from blur_imu_ros.training.linear_blur import line_kernel  # noqa: E402
from blur_imu_ros.training.network import NetConfig, WideStructureTensor  # noqa: E402
from blur_imu_ros.training.train import TrainConfig, Trainer  # noqa: E402

H, W = 64, 96


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    write_dataset(root / "data", count=12, seed=7, config=SynthConfig(height=H, width=W), workers=1, shard_size=12)
    cfg = TrainConfig(
        train_dir=str(root / "data"),
        val_dir=str(root / "data"),
        out_dir=str(root / "out"),
        steps=80,
        batch_size=4,
        crop=(H, W),
        lr=3e-3,
        warmup_steps=5,
        threads=1,
        pose_start_step=40,
        log_every=10,
        val_every=1000,
        net=NetConfig(widths=(8, 12, 16, 24, 32, 32)),
        bootstrap_fraction=0.0,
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


def test_bootstrap_samples_mix_into_batches_and_skip_the_pose_loss(trained) -> None:
    trainer, _, _, root = trained
    cfg = dataclasses.replace(trainer.cfg, out_dir=str(root / "boot"), bootstrap_fraction=0.5, pose_start_step=0)
    mixed = Trainer(cfg)
    parts = [mixed.train_step() for _ in range(3)]
    assert all(np.isfinite(p["pose"]) and np.isfinite(p["orientation"]) for p in parts)


def test_bf16_training_runs_the_learned_layers_in_bfloat16_and_lowers_the_loss(trained) -> None:
    trainer, _, _, root = trained
    cfg = dataclasses.replace(trainer.cfg, out_dir=str(root / "bf16"), bf16=True, pose_start_step=40)
    bf16 = Trainer(cfg)
    dtypes = {}

    def record(name):
        def hook(module, inputs, output) -> None:
            dtypes[name] = output.dtype

        return hook

    bf16.net.stem.register_forward_hook(record("stem"))
    bf16.net.structure.register_forward_hook(record("structure"))
    parts = [bf16.train_step() for _ in range(45)]
    assert dtypes == {"stem": torch.bfloat16, "structure": torch.float32}
    losses = [p["loss"] for p in parts[:40]]
    assert np.mean(losses[-8:]) < 0.85 * np.mean(losses[:8]), losses  # as the float32 run above
    assert all(np.isfinite(p["pose"]) for p in parts[40:])


def test_training_log_keeps_its_columns_across_the_pose_stage(trained) -> None:
    """Rows before the pose stage log pose as NaN, so every row matches the header."""
    import csv

    trainer, _, _, root = trained
    cfg = dataclasses.replace(trainer.cfg, out_dir=str(root / "log"), steps=6, pose_start_step=3, log_every=2)
    Trainer(cfg).run()
    rows = list(csv.reader((root / "log" / "train_log.csv").open()))
    assert "pose" in rows[0] and len(rows) == 4
    assert all(len(r) == len(rows[0]) for r in rows)
    pose = [float(r[rows[0].index("pose")]) for r in rows[1:]]
    assert np.isnan(pose[0]) and np.isfinite(pose[-1])


def test_line_kernel_has_the_requested_length_and_orientation() -> None:
    for length, angle in ((10.0, 0.3), (25.0, 2.0), (14.0, 1.2)):
        k = line_kernel(length, angle).astype(np.float64)
        assert abs(k.sum() - 1) < 1e-5
        ys, xs = np.mgrid[: k.shape[0], : k.shape[1]]
        cx, cy = (k * xs).sum(), (k * ys).sum()
        cov = np.cov(np.stack([xs.ravel() - cx, ys.ravel() - cy]), aweights=k.ravel())
        evals, evecs = np.linalg.eigh(cov)
        major = evecs[:, 1]
        assert abs(abs(major @ [np.cos(angle), np.sin(angle)]) - 1) < 1e-3
        assert abs(np.sqrt(12 * evals[1]) - length) < 1.0  # a uniform segment has variance L^2/12 (+ splat width)


def test_training_resumes_from_its_checkpoint(trained) -> None:
    trainer, _, _, _ = trained
    again = Trainer(trainer.cfg)
    assert again.step == trainer.step
    for a, b in zip(again.net.state_dict().values(), trainer.net.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_export_of_the_trained_model_passes_the_runner_contract(trained) -> None:
    trainer, _, _, root = trained
    meta = ModelMetadata(
        H,
        W,
        IMAGENET_MEAN,
        IMAGENET_STD,
        trainer.net.output_stride,
        flow_sign="per_pixel",
        provenance={"training_steps": str(trainer.step)},
    )
    diff = export_onnx(trainer.net, root / "m.onnx", meta)
    assert diff <= 1e-4
    runner = ModelRunner(root / "m.onnx", num_threads=1)
    flow, depth = runner.run(np.zeros((1, 3, H, W), np.float32))
    assert flow.shape == (2, H // 4, W // 4) and depth.shape == (H // 4, W // 4)
    assert runner.metadata.flow_sign == "per_pixel" and runner.metadata.provenance["training_steps"] == "80"
    assert np.all(depth > 0)


def test_warm_start_into_wide_structure_inputs_keeps_the_outputs_and_exports(trained) -> None:
    """A network with wide structure-tensor inputs started from a checkpoint gives the old outputs."""
    trainer, _, _, root = trained
    wide_cfg = dataclasses.replace(
        trainer.cfg,
        out_dir=str(root / "wide"),
        init_from=str(trainer.checkpoint_path),
        net=dataclasses.replace(trainer.cfg.net, context_windows=(3, 5)),
    )
    wide = Trainer(wide_cfg)
    assert wide.step == 0
    x = torch.randn(2, 3, H, W, generator=torch.Generator().manual_seed(0))
    trainer.net.eval()
    wide.net.eval()
    with torch.no_grad():
        for old, new in zip(trainer.net(x), wide.net(x), strict=True):
            assert torch.equal(old, new)
    meta = ModelMetadata(H, W, IMAGENET_MEAN, IMAGENET_STD, 4, flow_sign="per_pixel")
    assert export_onnx(wide.net, root / "wide.onnx", meta) <= 1e-4


def test_warm_start_refuses_a_network_of_another_shape(trained) -> None:
    trainer, _, _, root = trained
    other = dataclasses.replace(
        trainer.cfg,
        out_dir=str(root / "other"),
        init_from=str(trainer.checkpoint_path),
        net=dataclasses.replace(trainer.cfg.net, widths=(8, 12, 16, 24, 32, 48)),
    )
    with pytest.raises(ValueError, match="only added input channels"):
        Trainer(other)


@pytest.mark.parametrize(("angle", "sign"), [(0.0, -1.0), (np.pi / 2, 1.0)])
def test_wide_structure_tensor_reads_the_orientation_of_a_long_blur(angle, sign) -> None:
    """Blur along x suppresses x-gradients: (Jxx - Jyy) / trace < 0 (along y: > 0), coherently over the grid."""
    rng = np.random.default_rng(3)
    texture = rng.random((160, 192)).astype(np.float32)
    blurred = cv2.filter2D(texture, -1, line_kernel(15.0, angle), borderType=cv2.BORDER_REFLECT)
    image = torch.from_numpy(np.repeat(blurred[None, None], 3, axis=1))
    features = WideStructureTensor((7,))(image)[0]  # channels: log trace, cos, sin per gradient scale
    assert features.shape == (6, 40, 48)
    for c in (1, 4):
        assert float((features[c] * sign).median()) > 0.5


def test_export_counts_the_steps_of_the_run_a_model_was_started_from(trained, capsys) -> None:
    trainer, _, _, root = trained
    cfg = dataclasses.replace(trainer.cfg, out_dir=str(root / "chain"), init_from=str(trainer.checkpoint_path))
    follow = Trainer(cfg)
    for _ in range(3):
        follow.train_step()
    follow.save()
    assert export_main_cli(["--checkpoint", str(follow.checkpoint_path), "--output", str(root / "chain.onnx")]) == 0
    assert "83 training steps (this run 3" in capsys.readouterr().out
    runner = ModelRunner(root / "chain.onnx", num_threads=1)
    assert runner.metadata.provenance["training_steps"] == "83"


def test_a_missing_start_checkpoint_is_a_clear_error(tmp_path, capsys) -> None:
    from blur_imu_ros.training.train import main as train_main

    (tmp_path / "cfg.yaml").write_text(f"out_dir: {tmp_path / 'out'}\ninit_from: {tmp_path / 'gone.pt'}\n")
    assert train_main(["--config", str(tmp_path / "cfg.yaml")]) == 2
    assert "no such checkpoint" in capsys.readouterr().err


def test_warm_start_from_an_exported_model_keeps_its_outputs_and_counts_its_steps(trained, capsys) -> None:
    """A run started from an ONNX model begins as that model (BatchNorm frozen, as folded into it)."""
    trainer, _, _, root = trained
    assert export_main_cli(["--checkpoint", str(trainer.checkpoint_path), "--output", str(root / "base.onnx")]) == 0
    follow = Trainer(
        dataclasses.replace(trainer.cfg, out_dir=str(root / "from_onnx"), init_from=str(root / "base.onnx"))
    )
    x = np.random.default_rng(1).standard_normal((1, 3, 224, 320)).astype(np.float32)  # the export size
    flow, _ = ModelRunner(root / "base.onnx", num_threads=1).run(x)
    follow.net.eval()
    with torch.no_grad():
        assert float(np.abs(follow.net(torch.from_numpy(x))[0][0].numpy() - flow).max()) < 1e-3
    norm = next(m for m in follow.net.modules() if isinstance(m, torch.nn.BatchNorm2d))
    before = norm.running_var.clone()
    for _ in range(2):
        assert np.isfinite(follow.train_step()["loss"])
    assert torch.equal(norm.running_var, before), "folded BatchNorm statistics must stay frozen"
    follow.save()
    assert export_main_cli(["--checkpoint", str(follow.checkpoint_path), "--output", str(root / "next.onnx")]) == 0
    assert ModelRunner(root / "next.onnx", num_threads=1).metadata.provenance["training_steps"] == "82"
    # a run started from that run's checkpoint holds the statistics too
    again = Trainer(dataclasses.replace(follow.cfg, out_dir=str(root / "again"), init_from=str(follow.checkpoint_path)))
    held = next(m for m in again.net.modules() if isinstance(m, torch.nn.BatchNorm2d)).running_var.clone()
    again.train_step()
    assert again.frozen_batchnorm
    assert torch.equal(next(m for m in again.net.modules() if isinstance(m, torch.nn.BatchNorm2d)).running_var, held)


def test_keep_best_writes_the_weights_of_the_best_validation_figure(trained) -> None:
    trainer, _, _, root = trained
    cfg = dataclasses.replace(trainer.cfg, out_dir=str(root / "best"), init_from=str(trainer.checkpoint_path), steps=4,
                              val_every=1, keep_best="val_epe", val_samples=4)  # fmt: skip
    best_run = Trainer(cfg)
    best_run.run()
    rows = (root / "best" / "val_log.csv").read_text().splitlines()
    header = rows[0].split(",")
    figures = [float(r.split(",")[header.index("val_epe")]) for r in rows[1:]]
    state = torch.load(root / "best" / "best.pt", map_location="cpu", weights_only=False)
    assert len(figures) == 4 and state["step"] == 1 + int(np.argmin(figures))
    assert state["best"] == pytest.approx(min(figures))
    with pytest.raises(ValueError, match="not a validation figure"):
        Trainer(dataclasses.replace(cfg, keep_best="loss"))


def test_depth_shape_loss_is_blind_to_the_scale_and_measures_the_log_depth_spread() -> None:
    from blur_imu_ros.training.losses import blur_losses

    config = NetConfig(widths=(8, 12, 16, 24, 32, 32))
    rng = np.random.default_rng(3)
    depth_gt = torch.tensor(rng.uniform(1.0, 5.0, (2, 6, 8)), dtype=torch.float32)
    flow = torch.zeros(2, 2, 6, 8)
    orientation = torch.zeros(2, config.orientation_bins, 6, 8)
    length = torch.zeros(2, config.length_bins, 6, 8)
    valid = torch.ones(2, 6, 8)

    def parts(log_depth: torch.Tensor) -> dict:
        return blur_losses(orientation, length, log_depth[:, None], flow, flow, depth_gt, valid, config)

    scaled = parts(torch.log(depth_gt * 2.0))
    assert float(scaled["depth"]) == pytest.approx(np.log(2.0), abs=1e-5)
    assert float(scaled["depth_shape"]) == pytest.approx(0.0, abs=1e-10)
    # half the cells 1.5x too far, the other half right: log-ratio variance (ln 1.5 / 2)^2
    shaped = torch.log(depth_gt) + torch.where(torch.arange(8) < 4, float(np.log(1.5)), 0.0)
    assert float(parts(shaped)["depth_shape"]) == pytest.approx((np.log(1.5) / 2) ** 2, rel=1e-4)
    assert float(parts(shaped)["depth"]) == pytest.approx(np.log(1.5) / 2, rel=1e-4)


def test_a_log_with_other_columns_is_refused_not_misaligned(tmp_path) -> None:
    from blur_imu_ros.training.csv_log import append_row

    log = tmp_path / "train_log.csv"
    append_row(log, {"step": 50, "depth": 0.5})
    append_row(log, {"step": 100, "depth": 0.4})
    with pytest.raises(ValueError, match="new output folder"):
        append_row(log, {"step": 150, "depth": 0.4, "depth_shape": 0.1})
    assert log.read_text().splitlines() == ["step,depth", "50,0.5", "100,0.4"]


def test_bf16_is_warned_against_on_a_cpu_without_avx512_only() -> None:
    from blur_imu_ros.training.train import bf16_warning

    assert "set bf16: false" in bf16_warning(True, "AVX2")
    assert bf16_warning(True, "AVX512") is None
    assert bf16_warning(False, "AVX2") is None


def test_a_device_this_torch_cannot_use_is_refused_with_what_to_do() -> None:
    from blur_imu_ros.training.train import training_device

    assert training_device("cpu") == torch.device("cpu")
    with pytest.raises(ValueError, match="not a torch device"):
        training_device("gpu0")
    with pytest.raises(ValueError, match="cpu or cuda"):
        training_device("meta")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="install a CUDA build of torch"):
            training_device("cuda")


def test_the_train_command_takes_the_device_from_the_command_line(tmp_path, capsys) -> None:
    from blur_imu_ros.training.train import main

    config = tmp_path / "train.yaml"
    config.write_text(f"train_dir: {tmp_path / 'none'}\nout_dir: {tmp_path / 'out'}\n")
    assert main(["--config", str(config), "--device", "cuda:0" if not torch.cuda.is_available() else "meta"]) == 2
    assert "blur-imu-train: device" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("zoom", [0.7, 1.5])
def test_a_zoomed_view_is_the_motion_field_of_its_motion_at_its_intrinsics(trained, zoom) -> None:
    from blur_imu_ros.intrinsics import Intrinsics
    from blur_imu_ros.solver import flow_from_motion
    from blur_imu_ros.training.data import SamplePool

    _, _, _, root = trained
    pool = SamplePool(root / "data")

    def field_error(batch) -> tuple[float, float]:
        """Median |rendered flow - motion field| (px) over valid pixels, and the median rendered flow length."""
        errors, lengths = [], []
        for k in range(len(batch.flow)):
            fx, fy, cx, cy = batch.intrinsics[k].tolist()
            field = flow_from_motion(batch.depth[k].numpy().astype(np.float64), Intrinsics(fx, fy, cx, cy),
                                     batch.motion[k, :3].numpy(), batch.motion[k, 3:].numpy())  # fmt: skip
            flow, valid = batch.flow[k].numpy(), batch.valid[k].numpy() & np.isfinite(field).all(axis=0)
            errors.append(np.linalg.norm(flow - field, axis=0)[valid])
            lengths.append(np.linalg.norm(flow, axis=0)[valid])
        return float(np.median(np.concatenate(errors))), float(np.median(np.concatenate(lengths)))

    crop = (40, 56)
    plain = pool.batch(np.random.default_rng(3), 8, crop, augment=True)
    zoomed = pool.batch(np.random.default_rng(3), 8, crop, augment=True, zoom=(zoom, zoom))
    plain_error, plain_length = field_error(plain)
    zoomed_error, zoomed_length = field_error(zoomed)
    assert zoomed.image.shape[-2:] == crop and zoomed.flow.shape[-2:] == crop
    assert zoomed_length == pytest.approx(zoom * plain_length, rel=0.25)
    # as rendered the flow is its motion field to within 0.1 % of its length (linearisation, float16
    # storage); intrinsics left unscaled would put the zoomed view 30-40 % off
    assert plain_error < 0.01 * plain_length and zoomed_error < 0.02 * zoomed_length, (plain_error, zoomed_error)


def test_a_zoom_range_that_is_not_low_to_high_is_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="zoom"):
        Trainer(TrainConfig(out_dir=str(tmp_path / "out"), zoom=(1.5, 1.0)))


CONFIGS = sorted((Path(__file__).resolve().parents[1] / "config").glob("train*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_training_config_loads_with_its_crop_and_zoom_as_pairs(path) -> None:
    cfg = TrainConfig.from_yaml(path)
    assert isinstance(cfg.crop, tuple) and len(cfg.crop) == 2
    assert isinstance(cfg.zoom, tuple) and 0 < cfg.zoom[0] <= cfg.zoom[1]
    if path.name == "train_zoom.yaml":
        assert cfg.zoom == (1.0, 1.6)
