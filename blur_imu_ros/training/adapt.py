"""``blur-imu-adapt``: fine-tune the network on a user's own recording, without ground truth.

1. Replay the bag through the node's pipeline (:func:`~blur_imu_ros.replay.replay`, the same intake and
   estimator code) with the ``frames`` (or ``fused``) estimator and label each confidently registered
   frame with the blur flow of its estimated motion (:mod:`.pseudo_labels`).
2. Fine-tune the BlurNet of the base ONNX model (:mod:`.onnx_weights`) on the user's images: the training
   losses of blur-imu-train (:func:`~.losses.blur_losses`: orientation and length classes, sign-invariant
   end-point error, and the L1 log-depth, here against the base network's own depth so that the depth
   does not drift) plus the pose loss through the differentiable solver against the estimated motion.
   BatchNorm statistics stay frozen (the exported graph has them folded in).
3. Export under the model contract (:func:`~.export.export_onnx`) with the provenance of the adaptation.

Resumable: the labels and a checkpoint live in a work folder (default: OUTPUT with the suffix
``.adapt``); rerunning the same command continues where Ctrl-C or a kill (SIGTERM) stopped it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..bagio import BagError
from ..model import ModelError, ModelMetadata, default_model_path
from ..replay import ReplayError, ReplayOptions, default_params_path, node_settings, replay
from .csv_log import append_row
from .data import photometric_jitter
from .export import export_onnx, git_commit
from .losses import blur_losses
from .network import BlurNet
from .onnx_weights import blurnet_from_onnx
from .pseudo_labels import LabelSettings, PseudoLabeller, stack_labels
from .torch_solver import solve_motion
from .train import grid_intrinsics, pose_loss

PROG = "blur-imu-adapt"
LABELS_FILE = "labels.npz"
CHECKPOINT_FILE = "last.pt"
LOG_FILE = "adapt_log.csv"
LABEL_ESTIMATORS = ("frames", "fused")
TRAINABLE = ("all", "heads")


class AdaptError(RuntimeError):
    """An adaptation that cannot start or go on; the message says what to do."""


@dataclass
class AdaptConfig:
    """Fine-tuning settings. Crops and the stride: px of the network input."""

    steps: int = 300
    batch_size: int = 4
    crop: tuple[int, int] = (128, 160)  # rows, columns of the random crops (multiples of the output stride)
    lr: float = 1e-3  # AdamW, after a linear warm-up
    warmup_steps: int = 20
    weight_decay: float = 1e-4
    weight_orientation: float = 1.0
    weight_length: float = 1.0
    weight_depth: float = 1.0  # L1 log-depth against the base network's depth
    weight_epe: float = 0.05
    weight_pose: float = 10.0  # L1 on the solved motion against the estimated one, px equivalent
    # "heads": only the flow and depth heads learn (what generalised to another recording, docs/adaptation.md);
    # "all": every layer
    trainable: str = "heads"
    threads: int = 1
    seed: int = 0
    checkpoint_minutes: float = 2.0
    log_every: int = 10

    def learning_rate(self, step: int) -> float:
        return self.lr * min(1.0, (step + 1) / max(1, self.warmup_steps))


@dataclass
class AdaptOptions:
    """What to adapt on and where to write (the command line, see ``blur-imu-adapt --help``)."""

    bag: Path
    image_topic: str
    output: Path
    camera_info_topic: str | None = None
    exposure_time: float | None = None  # s; None: the bag's
    params: Path | None = None
    model: Path | None = None  # base ONNX model; None: params model_path, else the shipped one
    estimator: str = "frames"
    labels: LabelSettings = dataclasses.field(default_factory=LabelSettings)
    work_dir: Path | None = None  # None: OUTPUT.adapt
    start: float = 0.0  # s after the bag's first message
    duration: float | None = None  # s
    progress: bool = True

    @property
    def folder(self) -> Path:
        return self.work_dir if self.work_dir is not None else self.output.with_suffix(".adapt")

    def base_model(self) -> Path:
        """--model, else the parameter file's model_path, else the shipped model (as the replay chooses)."""
        if self.model is not None:
            return self.model
        settings = node_settings(self.params if self.params is not None else default_params_path())
        return Path(settings.model_path) if settings.model_path else default_model_path()

    def key(self, base: Path) -> dict[str, str]:
        """What the labels depend on: a work folder holding other labels is not reused."""
        return {
            "bag": str(self.bag.expanduser().resolve()),
            "image_topic": self.image_topic,
            "camera_info_topic": str(self.camera_info_topic),
            "exposure_time": str(self.exposure_time),
            "params": str(self.params),
            "base_model": str(base.expanduser().resolve()),
            "estimator": self.estimator,
            "max_angular_stddev": repr(self.labels.max_angular_stddev),
            "start": repr(self.start),
            "duration": repr(self.duration),
        }


# ---------------------------------------------------------------- labels
def collect_labels(options: AdaptOptions, base: Path, metadata: ModelMetadata) -> tuple[dict[str, np.ndarray], dict]:
    """Replay the bag with a PseudoLabeller; returns the stacked labels and what the replay counted."""
    labeller = PseudoLabeller(metadata, options.labels)
    result = replay(
        ReplayOptions(
            input=options.bag,
            image_topic=options.image_topic,
            camera_info_topic=options.camera_info_topic,
            exposure_time=options.exposure_time,
            params=options.params,
            model=base,
            estimator=options.estimator,
            start=options.start,
            duration=options.duration,
            progress=options.progress,
        ),
        observer=labeller,
    )
    if result.status != "complete":
        why = result.error if result.status == "failed" else "interrupted"
        raise AdaptError(f"the replay of {options.bag} stopped ({why}); no labels were kept: rerun the command")
    summary = {
        "frames": result.metrics["frames_in"],
        "estimates": labeller.estimates,
        "labelled": len(labeller.labels),
        "rejected": labeller.rejected,
    }
    if not labeller.labels:
        raise AdaptError(
            f"no frame of {options.bag} was registered confidently to both neighbours ({summary['frames']} frames, "
            f"{labeller.estimates} estimates, rejected: {labeller.rejected}); adaptation needs a recording with "
            "textured views and frames close enough in time to track; or raise --max-angular-stddev"
        )
    return stack_labels(labeller.labels), summary


def load_or_collect_labels(
    options: AdaptOptions, base: Path, metadata: ModelMetadata
) -> tuple[dict[str, np.ndarray], dict]:
    """The work folder's labels when they were made from the same inputs, else a fresh replay's (saved there)."""
    path = options.folder / LABELS_FILE
    key = options.key(base)
    if path.exists():
        with np.load(path, allow_pickle=False) as data:
            stored = json.loads(str(data["key"]))
            if stored == key:
                return {k: data[k] for k in data.files if k not in ("key", "summary")}, json.loads(str(data["summary"]))
        raise AdaptError(
            f"work folder {options.folder} holds an adaptation of other inputs ({stored['bag']}); "
            "pass another --work-dir or delete that folder"
        )
    labels, summary = collect_labels(options, base, metadata)
    options.folder.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    arrays: dict[str, Any] = {"key": json.dumps(key), "summary": json.dumps(summary), **labels}
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
    return labels, summary


# ---------------------------------------------------------------- fine-tuning
def augment(
    image: np.ndarray,
    flow: np.ndarray,
    depth: np.ndarray,
    motion: np.ndarray,
    intrinsics: np.ndarray,
    *,
    mirror: bool,
    turn: bool,
) -> dict[str, np.ndarray]:
    """A sample mirrored left-right and/or turned by 180 deg, with its labels transformed exactly.

    image (H,W,3), flow (2,h,w) px, depth (h,w), motion (6,) = (t, theta) over the exposure in the optical
    frame, intrinsics (4,) fx fy cx cy at the image. Mirroring x -> -x maps t to (-tx, ty, tz) and the
    rotation (an axial vector) to (theta_x, -theta_y, -theta_z); a turn about the optical axis maps both
    to (-x, -y, z).
    """
    height, width = image.shape[:2]
    fx, fy, cx, cy = intrinsics
    t, theta = motion[:3].copy(), motion[3:].copy()
    if mirror:
        image, flow, depth = (
            image[:, ::-1],
            flow[:, :, ::-1] * np.array([-1, 1], np.float32)[:, None, None],
            depth[:, ::-1],
        )
        cx = width - 1 - cx
        t, theta = t * [-1, 1, 1], theta * [1, -1, -1]
    if turn:
        image, flow, depth = image[::-1, ::-1], -flow[:, ::-1, ::-1], depth[::-1, ::-1]
        cx, cy = width - 1 - cx, height - 1 - cy
        t, theta = t * [-1, -1, 1], theta * [-1, -1, 1]
    return {
        "image": np.ascontiguousarray(image),
        "flow": np.ascontiguousarray(flow),
        "depth": np.ascontiguousarray(depth),
        "motion": np.concatenate([t, theta]).astype(np.float32),
        "intrinsics": np.array([fx, fy, cx, cy], np.float32),
    }


class Adapter:
    """The network, optimiser and labels; :meth:`run` fine-tunes to ``config.steps`` (resuming a checkpoint)."""

    def __init__(
        self,
        net: BlurNet,
        metadata: ModelMetadata,
        labels: dict[str, np.ndarray],
        config: AdaptConfig,
        folder: Path,
        key: dict[str, str],
    ) -> None:
        self.net, self.labels, self.cfg, self.folder, self.key = net, labels, config, folder, key
        self.mean = torch.tensor(metadata.mean).view(1, 3, 1, 1)
        self.std = torch.tensor(metadata.std).view(1, 3, 1, 1)
        torch.set_num_threads(config.threads)
        torch.manual_seed(config.seed)
        if config.trainable not in TRAINABLE:
            raise AdaptError(f"trainable {config.trainable!r}: use one of {', '.join(TRAINABLE)}")
        for p in net.parameters():
            p.requires_grad_(config.trainable == "all")
        for p in (*net.flow_head.parameters(), *net.depth_head.parameters()):
            p.requires_grad_(True)
        self.params = [p for p in net.parameters() if p.requires_grad]
        self.opt = torch.optim.AdamW(self.params, lr=config.lr, weight_decay=config.weight_decay)
        self.step = 0
        self.seconds_before = 0.0
        self.started = time.time()
        self._stop = False
        self.stride = net.output_stride
        _, height, width, _ = labels["image"].shape
        crop = tuple(min(c, s) // self.stride * self.stride for c, s in zip(config.crop, (height, width), strict=True))
        if min(crop) < 4 * self.stride:
            raise AdaptError(f"crop {config.crop} is too small for the network's output stride {self.stride}")
        self.crop = crop
        self.resume()

    @property
    def checkpoint_path(self) -> Path:
        return self.folder / CHECKPOINT_FILE

    @property
    def train_seconds(self) -> float:
        return self.seconds_before + time.time() - self.started

    def resume(self) -> None:
        if not self.checkpoint_path.exists():
            return
        state = torch.load(self.checkpoint_path, map_location="cpu", weights_only=False)
        if state["key"] != self.key:
            raise AdaptError(
                f"checkpoint {self.checkpoint_path} is of an adaptation of other inputs; pass another "
                "--work-dir or delete that folder"
            )
        self.net.load_state_dict(state["model"])
        self.opt.load_state_dict(state["optimizer"])
        self.step, self.seconds_before = int(state["step"]), float(state["train_seconds"])

    def save(self) -> None:
        state = {
            "model": self.net.state_dict(),
            "optimizer": self.opt.state_dict(),
            "step": self.step,
            "train_seconds": self.train_seconds,
            "key": self.key,
            "config": dataclasses.asdict(self.cfg),
        }
        tmp = self.checkpoint_path.with_suffix(".tmp")
        torch.save(state, tmp)
        os.replace(tmp, self.checkpoint_path)

    def batch(self, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """Random crops (aligned to the output grid) of randomly drawn labelled frames, each mirrored and/or
        turned by 180 deg at random (labels transformed with it) and photometrically jittered."""
        n, height, width, _ = self.labels["image"].shape
        (ch, cw), s = self.crop, self.stride
        out: dict[str, list[np.ndarray]] = {"image": [], "flow": [], "depth": [], "intrinsics": [], "motion": []}
        for i in rng.integers(0, n, self.cfg.batch_size):
            y0 = int(rng.integers(0, (height - ch) // s + 1)) * s
            x0 = int(rng.integers(0, (width - cw) // s + 1)) * s
            grid = np.s_[y0 // s : (y0 + ch) // s, x0 // s : (x0 + cw) // s]
            sample = augment(
                self.labels["image"][i, y0 : y0 + ch, x0 : x0 + cw],
                self.labels["flow"][i][:, grid[0], grid[1]],
                self.labels["depth"][i][grid],
                self.labels["motion"][i],
                self.labels["intrinsics"][i] - np.array([0, 0, x0, y0], np.float32),
                mirror=bool(rng.integers(2)),
                turn=bool(rng.integers(2)),
            )
            for key, value in sample.items():
                out[key].append(value)
        batch = {k: torch.from_numpy(np.stack(v).astype(np.float32)) for k, v in out.items() if k != "image"}
        image = torch.from_numpy(np.stack(out["image"])).permute(0, 3, 1, 2).float() / 255.0
        batch["image"] = (photometric_jitter(image, rng) - self.mean) / self.std
        return batch

    def losses(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The loss terms of one batch and their weighted sum ``loss``."""
        cfg, net = self.cfg, self.net
        orientation, length, log_depth = net.forward_logits(batch["image"])
        flow_pred = net.readout(orientation, length)
        valid = torch.ones_like(batch["depth"])
        parts = blur_losses(orientation, length, log_depth, flow_pred, batch["flow"], batch["depth"], valid, net.config)
        depth_pred = net.depth_from_log(log_depth)[:, 0]
        motion = solve_motion(
            flow_pred / self.stride,
            depth_pred,
            grid_intrinsics(batch["intrinsics"], self.stride),
            valid,
            batch["motion"],
        )
        parts["pose"] = pose_loss(motion, batch["motion"], batch["intrinsics"][:, 0])
        parts["loss"] = (
            cfg.weight_orientation * parts["orientation"]
            + cfg.weight_length * parts["length"]
            + cfg.weight_depth * parts["depth"]
            + cfg.weight_epe * parts["epe"]
            + cfg.weight_pose * parts["pose"]
        )
        return parts

    def request_stop(self, *_: object) -> None:
        self._stop = True

    def run(self, progress: bool = True) -> bool:
        """Fine-tune to ``config.steps``; True when it got there, False when stopped (checkpoint saved)."""
        from tqdm import tqdm

        cfg = self.cfg
        rng = np.random.default_rng([cfg.seed, self.step])
        self.net.eval()  # frozen BatchNorm statistics: the base model's are folded into its convolutions
        previous = [signal.signal(s, self.request_stop) for s in (signal.SIGINT, signal.SIGTERM)]
        bar = tqdm(
            total=cfg.steps,
            initial=self.step,
            unit="step",
            desc=PROG,
            dynamic_ncols=True,
            leave=False,
            disable=None if progress else True,
        )
        last_save = time.time()
        try:
            while self.step < cfg.steps and not self._stop:
                for group in self.opt.param_groups:
                    group["lr"] = cfg.learning_rate(self.step)
                parts = self.losses(self.batch(rng))
                self.opt.zero_grad(set_to_none=True)
                parts["loss"].backward()
                torch.nn.utils.clip_grad_norm_(self.params, 5.0)
                self.opt.step()
                self.step += 1
                row = {k: float(v.detach()) for k, v in parts.items()}
                bar.update(1)
                bar.set_postfix(loss=f"{row['loss']:.3f}", epe=f"{row['epe']:.2f}")
                if self.step % cfg.log_every == 0 or self.step == cfg.steps:
                    self._log(
                        {"step": self.step, "seconds": round(self.train_seconds, 1)}
                        | {k: round(v, 5) for k, v in row.items()}
                    )
                if time.time() - last_save > 60 * cfg.checkpoint_minutes:
                    self.save()
                    last_save = time.time()
        finally:
            bar.close()
            for s, handler in zip((signal.SIGINT, signal.SIGTERM), previous, strict=True):
                signal.signal(s, handler)
            self.save()
        return self.step >= cfg.steps

    def _log(self, row: dict) -> None:
        append_row(self.folder / LOG_FILE, row)


def adapted_metadata(
    base: ModelMetadata, base_path: Path, options: AdaptOptions, adapter: Adapter, summary: dict
) -> ModelMetadata:
    """The base model's metadata with the adaptation's provenance added."""
    provenance = dict(base.provenance) | {
        "adapted_from": str(base_path),
        "adaptation_bag": str(options.bag),
        "adaptation_image_topic": options.image_topic,
        "adaptation_estimator": options.estimator,
        "adaptation_frames": f"{summary['labelled']} of {summary['frames']}",
        "adaptation_steps": str(adapter.step),
        "adaptation_seconds": f"{adapter.train_seconds:.0f}",
        "commit": git_commit(),
    }
    return dataclasses.replace(base, provenance=provenance)


def adapt(options: AdaptOptions, config: AdaptConfig | None = None) -> dict:
    """Label, fine-tune and export (see the module docstring); returns a summary.

    The summary's ``complete`` is False when the run was stopped before ``config.steps`` (checkpoint kept,
    nothing exported). Raises AdaptError (and the replay's ReplayError, BagError, ModelError) when the
    inputs cannot be used.
    """
    config = config or AdaptConfig()
    if options.estimator not in LABEL_ESTIMATORS:
        raise AdaptError(
            f"--estimator {options.estimator!r}: labels come from the registrations; use one of "
            f"{', '.join(LABEL_ESTIMATORS)}"
        )
    options.labels.validate()
    if options.output.suffix != ".onnx":
        raise AdaptError(f"--output {options.output} must end in .onnx")
    base = options.base_model()
    net, metadata = blurnet_from_onnx(base)
    labels, summary = load_or_collect_labels(options, base, metadata)
    adapter = Adapter(net, metadata, labels, config, options.folder, options.key(base))
    complete = adapter.run(options.progress)
    summary |= {
        "steps": adapter.step,
        "seconds": adapter.train_seconds,
        "complete": complete,
        "work_dir": str(options.folder),
    }
    if complete:
        export_onnx(adapter.net, options.output, adapted_metadata(metadata, base, options, adapter, summary))
        summary["output"] = str(options.output)
    return summary


# ---------------------------------------------------------------- command line
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Adapt the blur network to your own recording: label its frames with the node's "
        "registration-based velocity (no ground truth), fine-tune, export an ONNX model for model_path.",
    )
    p.add_argument("bag", type=Path, metavar="BAG", help="rosbag2 directory, bare .db3/.mcap or ROS 1 .bag")
    p.add_argument("--image-topic", required=True, help="sensor_msgs/Image or CompressedImage topic")
    p.add_argument(
        "--camera-info-topic",
        default=None,
        help="sensor_msgs/CameraInfo topic (default /camera/camera_info if present, else --params' fx fy)",
    )
    p.add_argument("--exposure-time", type=float, default=None, help="shutter time in s (default: the bag's)")
    p.add_argument("--params", type=Path, default=None, help="the node's ROS 2 parameter file (default: installed)")
    p.add_argument(
        "--model",
        type=Path,
        default=None,
        help="base ONNX model written by blur-imu-export (default: params model_path, else the shipped)",
    )
    p.add_argument("--output", type=Path, required=True, help="adapted ONNX model to write (.onnx)")
    p.add_argument(
        "--work-dir",
        type=Path,
        default=None,
        help="labels, checkpoint and log (default: OUTPUT with suffix .adapt); rerun to resume",
    )
    p.add_argument(
        "--estimator",
        choices=LABEL_ESTIMATORS,
        default="frames",
        help="estimator whose velocities label the frames (default frames)",
    )
    p.add_argument(
        "--max-angular-stddev",
        type=float,
        default=LabelSettings.max_angular_stddev,
        help="label only estimates from both neighbours whose angular standard deviation is at most "
        "this on every axis (rad/s, default %(default)s)",
    )
    p.add_argument("--steps", type=int, default=AdaptConfig.steps, help="fine-tuning steps (default %(default)s)")
    p.add_argument("--batch-size", type=int, default=AdaptConfig.batch_size)
    p.add_argument("--lr", type=float, default=AdaptConfig.lr, help="learning rate (default %(default)s)")
    p.add_argument(
        "--trainable",
        choices=TRAINABLE,
        default=AdaptConfig.trainable,
        help="layers that learn: the flow and depth heads, or all (default %(default)s)",
    )
    p.add_argument("--threads", type=int, default=AdaptConfig.threads, help="torch threads (default %(default)s)")
    p.add_argument("--start", type=float, default=0.0, help="skip this many seconds from the bag's start")
    p.add_argument("--duration", type=float, default=None, help="use only this many seconds")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    options = AdaptOptions(
        bag=args.bag,
        image_topic=args.image_topic,
        output=args.output,
        camera_info_topic=args.camera_info_topic,
        exposure_time=args.exposure_time,
        params=args.params,
        model=args.model,
        estimator=args.estimator,
        labels=LabelSettings(args.max_angular_stddev),
        work_dir=args.work_dir,
        start=args.start,
        duration=args.duration,
        progress=not args.no_progress,
    )
    config = AdaptConfig(
        steps=args.steps, batch_size=args.batch_size, lr=args.lr, trainable=args.trainable, threads=args.threads
    )
    try:
        summary = adapt(options, config)
    except (AdaptError, ReplayError, BagError, ModelError, ValueError, OSError) as exc:
        if args.debug:
            raise
        print(f"{PROG}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    print(
        f"labelled {summary['labelled']} of {summary['frames']} frames (rejected: {summary['rejected']}); "
        f"{summary['steps']} steps in {summary['seconds']:.0f} s; work folder {summary['work_dir']}"
    )
    if not summary["complete"]:
        print(f"{PROG}: stopped at step {summary['steps']}; rerun the same command to resume", file=sys.stderr)
        return 130
    print(f"wrote {summary['output']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
