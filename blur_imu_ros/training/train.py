"""``blur-imu-train``: train BlurNet on rendered blur; resumable, logs to CSV.

Stage 1: blur-class cross-entropy (orientation, length), L1 log-depth and a sign-invariant
end-point error on the read-out flow. Stage 2 (from ``pose_start_step``): adds a loss on
the motion solved through the differentiable least squares (torch_solver), each pixel's
flow oriented by the ground-truth motion as the paper's h_p reorientation does.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import yaml

from ..synth.textures import TextureConfig
from .csv_log import append_row
from .data import SamplePool, linear_blur_batch
from .linear_blur import LinearBlurSource
from .losses import blur_losses, log_depth_spread, pool_to_grid, sign_invariant_epe
from .network import BlurNet, NetConfig
from .torch_solver import solve_motion

# Trainer.validate's figures, lower is better
VALIDATION_FIGURES = ("val_epe", "val_absrel", "val_depth_shape", "val_rot_ratio_gt_sign")


@dataclass
class TrainConfig:
    """Training settings (YAML keys of the same names)."""

    train_dir: str = "runs/data/train"
    val_dir: str = "runs/data/val"
    out_dir: str = "runs/train"
    steps: int = 16000
    batch_size: int = 12
    crop: tuple[int, int] = (128, 160)
    # Range of the rendered samples' zoom factor (log-uniform; > 1 magnifies, as a longer focal length): the
    # same surfaces under blur of other lengths in px (data.resample_view); (1, 1) leaves them as rendered.
    zoom: tuple[float, float] = (1.0, 1.0)
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 300
    threads: int = 2
    # Learned layers in bfloat16 autocast (CPU, AVX512-BF16/AMX): 1.45x the steps/s on one thread here,
    # ~1.15x on two (batch preparation is then a larger share); structure-tensor features, losses and
    # the pose solve stay float32.
    bf16: bool = False
    # torch device of the network and batches ("cpu", "cuda", "cuda:1"); data preparation stays on the CPU,
    # checkpoints are written so that either device resumes them.
    device: str = "cpu"
    seed: int = 0
    weight_orientation: float = 1.0
    weight_length: float = 1.0
    weight_depth: float = 1.0
    weight_depth_shape: float = 0.0  # the scale-free log-depth variance (losses.blur_losses: depth_shape)
    weight_epe: float = 0.05
    pose_start_step: int = 5000
    weight_pose: float = 0.05
    log_every: int = 50
    val_every: int = 1000
    val_samples: int = 48  # full frames of val_dir per validation
    # A validation figure (a val_log.csv column, lower is better, e.g. val_rot_ratio_gt_sign) whose best
    # value's weights are kept in best.pt beside last.pt; "" keeps none.
    keep_best: str = ""
    checkpoint_minutes: float = 3.0
    refresh_every: int = 500
    max_pool: int = 8000
    blur_sampling: float = 6.0
    bootstrap_fraction: float = 0.5  # share of each batch drawn from linear_blur bootstrap samples
    texture_dirs: tuple[str, ...] = ()  # photo folders of the training shards: bootstrap tiles from their train split
    # Checkpoint whose weights start a new run (out_dir without last.pt): tensors of equal shape are
    # copied, convolutions that gained input channels keep the old ones and start the new ones at 0,
    # so the widened network begins with the old one's outputs. Optimiser and step start afresh.
    # An ONNX model written by blur-imu-export (e.g. models/blur_imu_unet.onnx) works too: its
    # BatchNorm statistics are folded into the convolutions, so they stay frozen for the whole run
    # (the network starts exactly as the model), and for runs started from its checkpoints; `net` must
    # match the model's architecture.
    init_from: str = ""
    net: NetConfig = field(default_factory=NetConfig)

    @classmethod
    def from_yaml(cls, path: str | Path) -> TrainConfig:
        raw = yaml.safe_load(Path(path).read_text()) or {}
        net = NetConfig.from_dict(raw.pop("net", {}))
        unknown = set(raw) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown training settings {sorted(unknown)} in {path}")
        for key in ("crop", "zoom"):
            if key in raw:
                raw[key] = tuple(raw[key])
        return cls(net=net, **raw)


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """Linear warm-up, then cosine decay to 5 % at ``steps``."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = min(1.0, (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps))
    return cfg.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))


def bf16_warning(bf16: bool, capability: str) -> str | None:
    """A warning for ``bf16`` autocast on a CPU whose kernels are AVX2 or older (``capability`` from
    torch.backends.cpu.get_cpu_capability()): without AVX-512 the bfloat16 convolutions are emulated, and a
    training step of the shipped network ran ~10x slower than in float32 on a 2-core AMD EPYC (AVX2)."""
    if bf16 and capability in ("AVX2", "NO AVX"):
        return (
            f"bf16: true on a CPU with {capability} kernels only: bfloat16 autocast is emulated there and runs"
            " several times slower than float32; set bf16: false in the config"
        )
    return None


def training_device(name: str) -> torch.device:
    """The torch device ``name`` names, refused with what to do where this torch build cannot use it."""
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise ValueError(f"device {name!r} is not a torch device ({exc}); use cpu or cuda") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(
            f"device {name!r}: this torch ({torch.__version__}) sees no CUDA GPU; install a CUDA build of torch "
            "on a machine with an NVIDIA driver, or train with device: cpu"
        )
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"device {name!r}: blur-imu-train runs on cpu or cuda")
    return device


def grid_intrinsics(intrinsics: torch.Tensor, stride: int) -> torch.Tensor:
    """(B,4) intrinsics at the input -> at the stride-s output grid (pixel centres kept)."""
    fx, fy, cx, cy = intrinsics.unbind(1)
    return torch.stack([fx / stride, fy / stride, (cx + 0.5) / stride - 0.5, (cy + 0.5) / stride - 0.5], 1)


def pose_loss(motion_pred: torch.Tensor, motion_gt: torch.Tensor, focal: torch.Tensor) -> torch.Tensor:
    """L1 on the motion in equivalent pixels: rotation * f, translation * f / 1 m."""
    err = (motion_pred - motion_gt).abs() * focal.view(-1, 1)
    return err.mean()


def _start_weights(checkpoint: str | Path) -> tuple[dict[str, torch.Tensor], bool]:
    """The weights in ``checkpoint`` and whether they need frozen BatchNorm statistics: an ONNX model (its
    statistics are folded into the convolutions) or a checkpoint of a run that had them frozen."""
    if Path(checkpoint).suffix.lower() == ".onnx":
        from .onnx_weights import blurnet_from_onnx

        return blurnet_from_onnx(checkpoint)[0].state_dict(), True
    state = torch.load(checkpoint, map_location="cpu", weights_only=False)
    return state["model"], bool(state.get("frozen_batchnorm", False))


def warm_start(net: torch.nn.Module, checkpoint: str | Path) -> tuple[list[str], bool]:
    """Load a checkpoint's or ONNX model's weights into ``net`` (see TrainConfig.init_from); returns the
    widened tensors and whether the BatchNorm statistics must stay frozen (_start_weights)."""
    if not Path(checkpoint).is_file():
        raise FileNotFoundError(
            f"init_from {checkpoint}: no such checkpoint; point init_from at a blur-imu-train "
            "last.pt or a blur-imu-export ONNX model, or remove it to train from scratch"
        )
    state, frozen = _start_weights(checkpoint)
    own = net.state_dict()
    widened = []
    for name, old in state.items():
        new = own.get(name)
        if new is None:
            raise ValueError(f"init_from {checkpoint}: tensor {name} is not in this network; check the net config")
        if new.shape == old.shape:
            own[name] = old
        elif (
            new.ndim == 4
            and new.shape[0] == old.shape[0]
            and new.shape[2:] == old.shape[2:]
            and new.shape[1] > old.shape[1]
        ):
            grown = torch.zeros_like(new)
            grown[:, : old.shape[1]] = old
            own[name] = grown
            widened.append(name)
        else:
            raise ValueError(
                f"init_from {checkpoint}: {name} is {tuple(old.shape)}, the network needs "
                f"{tuple(new.shape)}; only added input channels can be started from another network"
            )
    net.load_state_dict(own)
    return widened, frozen


class Trainer:
    """Holds the network, optimiser and data; one call of :meth:`run` trains to ``steps``."""

    def __init__(self, cfg: TrainConfig) -> None:
        if cfg.keep_best not in ("", *VALIDATION_FIGURES):
            raise ValueError(f"keep_best {cfg.keep_best!r} is not a validation figure; use one of {VALIDATION_FIGURES}")
        if not (len(cfg.zoom) == 2 and 0 < cfg.zoom[0] <= cfg.zoom[1]):
            raise ValueError(f"zoom {list(cfg.zoom)} must be [lowest, highest] factors > 0, e.g. [1.0, 1.5]")
        self.cfg = cfg
        torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.device = training_device(cfg.device)
        self.out = Path(cfg.out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.net = BlurNet(cfg.net).to(self.device)
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.step = 0
        self.rng = np.random.default_rng(cfg.seed)
        self.started = time.time()
        self.elapsed_before = 0.0
        self.best = math.inf  # the keep_best figure of best.pt
        self.frozen_batchnorm = False  # BatchNorm statistics held (a run started from an exported model)
        self._stop = False
        self.resume()
        self.pool = SamplePool(cfg.train_dir, cfg.max_pool, cfg.blur_sampling)
        self.val = SamplePool(cfg.val_dir, 256) if Path(cfg.val_dir).exists() else None
        textures = TextureConfig(seed=cfg.seed, photo_dirs=tuple(cfg.texture_dirs), split="train")
        self.bootstrap = LinearBlurSource(cfg.seed, textures=textures) if cfg.bootstrap_fraction > 0 else None

    @property
    def checkpoint_path(self) -> Path:
        return self.out / "last.pt"

    def resume(self) -> None:
        if not self.checkpoint_path.exists():
            if self.cfg.init_from:
                widened, self.frozen_batchnorm = warm_start(self.net, self.cfg.init_from)
                print(
                    f"started from the weights of {self.cfg.init_from}; widened inputs: {widened or 'none'}", flush=True
                )
            return
        state = torch.load(self.checkpoint_path, map_location="cpu", weights_only=False)
        self.net.load_state_dict(state["model"])
        self.opt.load_state_dict(state["optimizer"])
        self.step = int(state["step"])
        self.elapsed_before = float(state.get("train_seconds", 0.0))
        self.best = float(state.get("best", math.inf))
        self.frozen_batchnorm = bool(state.get("frozen_batchnorm", False))
        self.rng = np.random.default_rng([self.cfg.seed, self.step])
        print(f"resumed from {self.checkpoint_path} at step {self.step}", flush=True)

    def save(self, path: Path | None = None) -> None:
        """Write the run's state to ``path`` (default last.pt) through a temporary file."""
        path = path or self.checkpoint_path
        state = {
            "model": self.net.state_dict(),
            "optimizer": self.opt.state_dict(),
            "step": self.step,
            "net_config": self.cfg.net.to_dict(),
            "train_config": dataclasses.asdict(self.cfg),
            "train_seconds": self.train_seconds,
            "best": self.best,
            "frozen_batchnorm": self.frozen_batchnorm,
        }
        tmp = path.with_suffix(".tmp")
        torch.save(state, tmp)
        os.replace(tmp, path)

    @property
    def train_seconds(self) -> float:
        return self.elapsed_before + time.time() - self.started

    def _log(self, name: str, row: dict) -> None:
        append_row(self.out / name, row)

    def train_step(self) -> dict[str, float]:
        cfg = self.cfg
        self.net.train()
        if self.frozen_batchnorm:
            for module in self.net.modules():
                if isinstance(module, torch.nn.BatchNorm2d):
                    module.eval()
        for group in self.opt.param_groups:
            group["lr"] = learning_rate(cfg, self.step)
        n_boot = round(cfg.batch_size * cfg.bootstrap_fraction) if self.bootstrap else 0
        batch = self.pool.batch(self.rng, cfg.batch_size - n_boot, cfg.crop, augment=True, zoom=cfg.zoom)
        if n_boot and self.bootstrap is not None:
            batch = batch.cat(linear_blur_batch(self.bootstrap, self.rng, n_boot, cfg.crop))
        batch = batch.to(self.device)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=cfg.bf16):
            orientation, length, log_depth = self.net.forward_logits(batch.image)
        flow_pred = self.net.readout(orientation, length)
        stride = self.net.output_stride
        flow_gt, depth_gt, valid_fraction = pool_to_grid(batch.flow, batch.depth, batch.valid, stride)
        parts = blur_losses(orientation, length, log_depth, flow_pred, flow_gt, depth_gt, valid_fraction, cfg.net)
        loss = (
            cfg.weight_orientation * parts["orientation"]
            + cfg.weight_length * parts["length"]
            + cfg.weight_depth * parts["depth"]
            + cfg.weight_depth_shape * parts["depth_shape"]
            + cfg.weight_epe * parts["epe"]
        )
        if self.step >= cfg.pose_start_step and bool(batch.has_motion.any()):
            real = batch.has_motion
            weights = (valid_fraction[real] > 0.75).float()
            depth_pred = self.net.depth_from_log(log_depth[real])[:, 0]
            intr = batch.intrinsics[real]
            motion = solve_motion(
                flow_pred[real] / stride, depth_pred, grid_intrinsics(intr, stride), weights, batch.motion[real]
            )
            parts["pose"] = pose_loss(motion, batch.motion[real], intr[:, 0])
            loss = loss + cfg.weight_pose * parts["pose"]
        else:
            parts["pose"] = torch.tensor(float("nan"))  # logged as NaN: every log row has the same columns
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), 5.0)
        self.opt.step()
        self.step += 1
        return {k: float(v.detach()) for k, v in parts.items()} | {"loss": float(loss.detach())}

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Full-frame validation: sign-invariant EPE (px), depth AbsRel, rotation error ratio."""
        assert self.val is not None
        self.net.eval()
        rng = np.random.default_rng(12345)
        batch = self.val.batch(rng, min(len(self.val), self.cfg.val_samples), None, augment=False).to(self.device)
        flows, depths = [], []
        for i in range(0, len(batch.image), 8):
            f, d = self.net(batch.image[i : i + 8])
            flows.append(f)
            depths.append(d[:, 0])
        flow_pred, depth_pred = torch.cat(flows), torch.cat(depths)
        stride = self.net.output_stride
        flow_gt, depth_gt, valid_fraction = pool_to_grid(batch.flow, batch.depth, batch.valid, stride)
        mask = valid_fraction > 0.75
        epe = float(sign_invariant_epe(flow_pred, flow_gt)[mask].mean())
        zero_epe = float(flow_gt.norm(dim=1)[mask].mean())
        absrel = float(((depth_pred - depth_gt).abs() / depth_gt.clamp_min(1e-3))[mask].mean())
        log_ratio = torch.log(depth_pred.clamp_min(1e-3) / depth_gt.clamp_min(1e-3))
        variance, cells = log_depth_spread(log_ratio, mask.float())
        shape = float(variance[cells > 1].sqrt().mean())
        motion = solve_motion(
            flow_pred / stride, depth_pred, grid_intrinsics(batch.intrinsics, stride), mask.float(), batch.motion
        )
        rot_err = (motion[:, 3:] - batch.motion[:, 3:]).pow(2).mean().sqrt()
        rot_zero = batch.motion[:, 3:].pow(2).mean().sqrt()
        ratio = float(rot_err / rot_zero)
        return {"val_epe": epe, "val_epe_zero": zero_epe, "val_absrel": absrel, "val_depth_shape": shape,
                "val_rot_ratio_gt_sign": ratio}  # fmt: skip

    def request_stop(self, *_: object) -> None:
        self._stop = True

    def run(self) -> None:
        cfg = self.cfg
        if len(self.pool) == 0:
            raise SystemExit(f"no training shards in {cfg.train_dir}: render some with `blur-imu-synth samples`")
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        last_save = time.time()
        sums: dict[str, float] = {}
        counts: dict[str, int] = {}
        window_start = time.time()
        window_steps = 0
        while self.step < cfg.steps and not self._stop:
            parts = self.train_step()
            window_steps += 1
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
                counts[k] = counts.get(k, 0) + 1
            if self.step % cfg.log_every == 0:
                row = {"step": self.step, "seconds": round(self.train_seconds, 1), "lr": learning_rate(cfg, self.step)}
                row |= {k: round(v / counts[k], 5) for k, v in sums.items()}
                row["it_per_s"] = round(window_steps / (time.time() - window_start), 3)
                row["pool"] = len(self.pool)
                self._log("train_log.csv", row)
                print(" ".join(f"{k}={v}" for k, v in row.items()), flush=True)
                sums, counts, window_start, window_steps = {}, {}, time.time(), 0
            if self.val is not None and self.step % cfg.val_every == 0:
                row = {"step": self.step, "seconds": round(self.train_seconds, 1)} | {
                    k: round(v, 5) for k, v in self.validate().items()
                }
                self._log("val_log.csv", row)
                print("VAL", row, flush=True)
                if cfg.keep_best and row[cfg.keep_best] < self.best:
                    self.best = row[cfg.keep_best]
                    self.save(self.out / "best.pt")
            if self.step % cfg.refresh_every == 0:
                self.pool.refresh()
            if time.time() - last_save > 60 * cfg.checkpoint_minutes:
                self.save()
                last_save = time.time()
        self.save()
        print(f"stopped at step {self.step}; checkpoint {self.checkpoint_path}", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Train the blur flow/depth network (resumes from OUT/last.pt).")
    parser.add_argument("--config", default=None, help="YAML with TrainConfig keys (e.g. config/train.yaml)")
    parser.add_argument("--steps", type=int, default=None, help="train up to this step (overrides the config)")
    parser.add_argument("--out", default=None, help="output folder (overrides out_dir)")
    parser.add_argument("--device", default=None, help="torch device, cpu or cuda (overrides device)")
    args = parser.parse_args(argv)
    cfg = TrainConfig.from_yaml(args.config) if args.config else TrainConfig()
    if args.steps is not None:
        cfg.steps = args.steps
    if args.out is not None:
        cfg.out_dir = args.out
    if args.device is not None:
        cfg.device = args.device
    warning = bf16_warning(cfg.bf16 and cfg.device == "cpu", torch.backends.cpu.get_cpu_capability())
    if warning:
        print(f"blur-imu-train: {warning}", file=sys.stderr)
    try:
        trainer = Trainer(cfg)
    except (FileNotFoundError, ValueError) as exc:
        print(f"blur-imu-train: {exc}", file=sys.stderr)
        return 2
    trainer.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
