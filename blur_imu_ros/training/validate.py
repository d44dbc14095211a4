"""``blur-imu-validate``: the model card's figures on rendered validation sequences.

Sequences are rendered with seeds from ``VALIDATION_FIRST_SEED`` on, which no training set
uses (training shards draw their seeds from ``SeedSequence([dataset_seed, i])``). Choices made
while developing (which checkpoint, which solver settings) are made on the ``development``
split (seeds from ``DEVELOPMENT_FIRST_SEED``), so the validation figures stay untuned. Each
sequence runs through the same :class:`~blur_imu_ros.pipeline.VisualImu` as the node,
three-frame direction check included, once with the ONNX model and once with the oracle
(ground-truth flow and depth in place of the network: the limit of the method).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..evaluation import AxisMetrics, axis_metrics
from ..model import ModelMetadata, ModelRunner, default_model_path
from ..pipeline import Estimate, FlowDepthModel, PipelineConfig, VisualImu
from ..synth.render import SynthConfig
from ..synth.sensor import SensorConfig
from ..synth.sequence import PRESETS, Sequence, render_sequence
from ..synth.textures import TextureConfig

VALIDATION_FIRST_SEED = 700_000
DEVELOPMENT_FIRST_SEED = 900_000  # above the benchmark sequences (blur_imu_ros.bench.recordings)
SPLITS = {"validation": VALIDATION_FIRST_SEED, "development": DEVELOPMENT_FIRST_SEED}
PRESET_CYCLE = ("mixed", "rotation", "translation", "mixed")
SIGN_MIN_ANGULAR = 1.0  # rad/s: sign accuracy counts frames whose dominant |w| component exceeds this
EXPOSURE_GROUPS_MS = ((0.0, 5.0), (5.0, 12.0), (12.0, 1000.0))  # the per-exposure breakdown (ms)
LONG_BLUR_PX = 4.0  # cells whose true blur is longer than this show how the network reads long blur
MAGNITUDE_MIN_ANGULAR = 0.5  # rad/s: |w| of the frames whose |w_est| / |w_true| is reported


class RecordingModel:
    """A model wrapper that keeps the raw outputs of every run (flow px, depth m)."""

    def __init__(self, model: ModelRunner) -> None:
        self.model = model
        self.metadata = model.metadata
        self.outputs: list[tuple[np.ndarray, np.ndarray]] = []
        self.seconds: list[float] = []

    def run(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t0 = time.perf_counter()
        out = self.model.run(image)
        self.seconds.append(time.perf_counter() - t0)
        self.outputs.append(out)
        return out


class OracleModel:
    """Ground-truth flow (first -> last sub-frame) and depth of the queued frames, in order."""

    def __init__(self, height: int, width: int) -> None:
        self.metadata = ModelMetadata(height, width, (0.5, 0.5, 0.5), (0.25, 0.25, 0.25), 1, flow_sign="consistent")
        self.queue: list[tuple[np.ndarray, np.ndarray]] = []

    def run(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        flow, depth = self.queue.pop(0)
        return np.nan_to_num(flow).astype(np.float32), depth.astype(np.float32)


def validation_sequences(
    count: int,
    frames: int,
    height: int = 224,
    width: int = 320,
    first_seed: int = VALIDATION_FIRST_SEED,
    textures: TextureConfig | None = None,
    preset: str | None = None,
    exposure_time: float | None = None,
    fps: float = 30.0,
    sensor: SensorConfig | None = None,
) -> list[Sequence]:
    """``count`` sequences of ``frames`` frames at ``fps``, presets cycling through PRESET_CYCLE (or all
    ``preset``), exposures drawn per sequence (or all ``exposure_time`` s), surfaces textured as ``textures``
    says (default: the renderer's default textures), sensors drawn from ``sensor`` (default: the renderer's
    ranges)."""
    cfg = SynthConfig(height=height, width=width, textures=textures or TextureConfig(), sensor=sensor or SensorConfig())
    presets = [preset or PRESET_CYCLE[k % len(PRESET_CYCLE)] for k in range(count)]
    return [render_sequence(first_seed + k, cfg, frames, fps, presets[k], exposure_time) for k in range(count)]


def run_pipeline(
    sequence: Sequence, model: FlowDepthModel, config: PipelineConfig | None = None, true_depth: bool = False
) -> list[Estimate]:
    """All estimates of one sequence through VisualImu (push every frame, then finish).

    config: the estimator settings (default PipelineConfig()); the exposure and readout times are the
    sequence's own, set on a copy, so one config serves many sequences, and its lens is undone as the node
    does. true_depth: each frame's rendered depth goes in as a measured depth (the node's ``depth`` input),
    in place of the network's.
    """
    if sequence.distortion is not None and (true_depth or isinstance(model, OracleModel)):
        raise ValueError(
            "the rendered depth and flow of a sequence with a lens are the raw image's, and the pipeline takes "
            "them registered to the rectified image: run true_depth and the oracle on pinhole sequences"
        )
    cfg = dataclasses.replace(config or PipelineConfig(), exposure_time=sequence.exposure_time,
                              readout_time=sequence.readout_time)  # fmt: skip
    vimu = VisualImu(config=cfg, model=model)
    out: list[Estimate] = []
    for frame in sequence.frames:
        if isinstance(model, OracleModel):
            model.queue.append((frame.sample.flow_fw, frame.sample.depth))
        depth = frame.sample.depth if true_depth else None
        out += vimu.push(frame.sample.image, frame.stamp_ns * 1e-9, sequence.intrinsics, depth, sequence.distortion)
    return out + vimu.finish()


def pooled(array: np.ndarray, stride: int) -> np.ndarray:
    """Mean over stride x stride cells of (..., H, W)."""
    h, w = array.shape[-2] // stride, array.shape[-1] // stride
    a = array[..., : h * stride, : w * stride]
    return a.reshape(*a.shape[:-2], h, stride, w, stride).mean(axis=(-3, -1))


@dataclass
class FlowDepthErrors:
    epe: float  # px, sign-invariant end-point error on the output grid, valid cells
    epe_zero: float  # px, the same for a zero prediction (mean GT blur length)
    depth_absrel: float
    long_blur_true_px: float | None  # median true blur length of the cells with more than LONG_BLUR_PX
    long_blur_predicted_px: float | None  # median predicted length on those cells (None: no such cell)
    long_blur_length_ratio: float | None  # median over those cells of predicted / true length
    long_blur_orientation_deg: float | None  # median orientation error there (deg, 0-90: blur has no sign)


def flow_depth_errors(recorded: RecordingModel, sequences: list[Sequence]) -> FlowDepthErrors:
    """Network outputs against GT pooled to the output grid (sequences rendered at the model size)."""
    stride = recorded.metadata.output_stride
    epe, zero, absrel, long_true, long_pred, long_angle = [], [], [], [], [], []
    outputs = iter(recorded.outputs)
    for seq in sequences:
        for frame in seq.frames:
            flow, depth = next(outputs)
            s = frame.sample
            valid = pooled(s.valid.astype(float), stride) > 0.99
            gt = pooled(np.nan_to_num(s.flow_fw), stride)
            d_gt = pooled(s.depth, stride)
            err = np.minimum(np.linalg.norm(flow - gt, axis=0), np.linalg.norm(flow + gt, axis=0))
            epe.append(err[valid])
            true_len = np.linalg.norm(gt, axis=0)
            zero.append(true_len[valid])
            absrel.append((np.abs(depth - d_gt) / d_gt)[valid])
            long = valid & (true_len > LONG_BLUR_PX)
            long_true.append(true_len[long])
            long_pred.append(np.linalg.norm(flow, axis=0)[long])
            between = np.arctan2(flow[1], flow[0]) - np.arctan2(gt[1], gt[0])
            long_angle.append(np.degrees(np.abs(np.arctan(np.tan(between))))[long])  # folded to 0-90 deg
    epe_mean, zero_mean, absrel_mean = (float(np.mean(np.concatenate(x))) for x in (epe, zero, absrel))
    cells = np.concatenate(long_true)
    if not len(cells):
        return FlowDepthErrors(epe_mean, zero_mean, absrel_mean, None, None, None, None)
    predicted, angle = np.concatenate(long_pred), np.concatenate(long_angle)
    true_px, predicted_px, ratio, angle_deg = (
        float(np.median(x)) for x in (cells, predicted, predicted / cells, angle)
    )
    return FlowDepthErrors(epe_mean, zero_mean, absrel_mean, true_px, predicted_px, ratio, angle_deg)


@dataclass
class VelocityErrors:
    angular: AxisMetrics
    linear: AxisMetrics
    estimates: int
    frames: int
    # RMS over estimates of error / reported stddev, per axis: 1 when the covariance is honest.
    angular_normalised_rms: np.ndarray
    linear_normalised_rms: np.ndarray

    @property
    def covariance_factor(self) -> float:
        """Mean squared normalised error over all six axes: multiply covariance_scale by this to calibrate."""
        return float(np.mean(np.concatenate([self.angular_normalised_rms, self.linear_normalised_rms]) ** 2))


def velocity_errors(estimates: list[list[Estimate]], sequences: list[Sequence]) -> VelocityErrors:
    """Per-axis errors of the estimates against the GT velocities at mid-exposure, over every frame: a frame
    without an estimate counts as zero velocity, as in the benchmark (an estimator that leaves its hardest
    frames out is not ahead of one that answers them); the covariance check is over the estimates."""
    est_w, est_v, gt_w, gt_v, z_w, z_v = [], [], [], [], [], []
    for ests, seq in zip(estimates, sequences, strict=True):
        by_frame = {e.frame_index: e for e in ests}
        for index, frame in enumerate(seq.frames):
            s, e = frame.sample, by_frame.get(index)
            gt_w.append(s.angular_velocity)
            gt_v.append(s.linear_velocity)
            if e is None:
                est_w.append(np.zeros(3))
                est_v.append(np.zeros(3))
                continue
            est_w.append(e.angular_velocity)
            est_v.append(e.linear_velocity)
            sd = np.sqrt(np.diag(e.covariance))  # ROS order: linear, then angular
            z_w.append((e.angular_velocity - s.angular_velocity) / sd[3:])
            z_v.append((e.linear_velocity - s.linear_velocity) / sd[:3])
    return VelocityErrors(
        axis_metrics(np.array(est_w), np.array(gt_w), SIGN_MIN_ANGULAR),
        axis_metrics(np.array(est_v), np.array(gt_v), 0.2),
        sum(len(e) for e in estimates),
        len(gt_w),
        np.sqrt(np.mean(np.square(z_w), axis=0)),
        np.sqrt(np.mean(np.square(z_v), axis=0)),
    )


def magnitude_ratio(estimates: list[list[Estimate]], sequences: list[Sequence]) -> float:
    """Median |w_est| / |w_true| over frames with |w_true| > MAGNITUDE_MIN_ANGULAR (1: the right size)."""
    ratios = [
        np.linalg.norm(e.angular_velocity) / np.linalg.norm(w)
        for ests, seq in zip(estimates, sequences, strict=True)
        for e in ests
        if np.linalg.norm(w := seq.frames[e.frame_index].sample.angular_velocity) > MAGNITUDE_MIN_ANGULAR
    ]
    return float(np.median(ratios)) if ratios else float("nan")


def by_exposure(estimates: list[list[Estimate]], sequences: list[Sequence]) -> list[dict]:
    """The angular figures per exposure group of EXPOSURE_GROUPS_MS (groups without a sequence left out)."""
    groups = []
    for lo, hi in EXPOSURE_GROUPS_MS:
        idx = [i for i, s in enumerate(sequences) if lo <= 1000 * s.exposure_time < hi]
        if not idx:
            continue
        ests, seqs = [estimates[i] for i in idx], [sequences[i] for i in idx]
        w = velocity_errors(ests, seqs).angular
        groups.append(
            {
                "exposure_ms": [lo, hi],
                "sequences": len(idx),
                "angular_rmse_ratio": w.rmse_ratio.tolist(),
                "sign_accuracy": w.sign_accuracy,
                "sign_compared": w.sign_compared,
                "angular_magnitude_ratio": magnitude_ratio(ests, seqs),
            }
        )
    return groups


def by_sequence(estimates: list[list[Estimate]], sequences: list[Sequence]) -> list[dict]:
    """Each sequence's ω and v RMSE over zero velocity's (pooled figures can hide one room that fails)."""
    out = []
    for ests, seq in zip(estimates, sequences, strict=True):
        v = velocity_errors([ests], [seq])
        out.append(
            {
                "seed": seq.seed,
                "preset": seq.preset,
                "exposure_ms": round(1000 * seq.exposure_time, 1),
                "angular_rmse": v.angular.rmse.tolist(),
                "linear_rmse": v.linear.rmse.tolist(),
                "angular_rmse_ratio": v.angular.rmse_ratio.tolist(),
                "linear_rmse_ratio": v.linear.rmse_ratio.tolist(),
            }
        )
    return out


def _covariance_scale(config: PipelineConfig, measured_depth: bool) -> float:
    """The covariance factor of the solve that config and the depth choose (see _covariance_scale_name)."""
    if config.estimator == "blur":
        return config.covariance_scale
    return config.fused.for_depth(measured_depth).covariance_scale


def _unscaled_part(estimator: str, measured_depth: bool) -> str:
    """What the printed calibration leaves out: with the network's depth the registration-based solves add the
    depth's shared errors (FusedConfig.depth_mode_sigma), which covariance_scale does not scale."""
    if estimator == "blur" or measured_depth:
        return ""
    return " (as if it scaled the whole covariance: the part from FusedConfig.depth_mode_sigma does not scale)"


def _covariance_scale_name(estimator: str, measured_depth: bool) -> str:
    """The setting _covariance_scale reads, as the printed table names it."""
    if estimator == "blur":
        return "covariance_scale"
    return "FusedConfig." + ("measured_depth_covariance_scale" if measured_depth else "covariance_scale")


def validate(
    model_path: str | Path,
    count: int,
    frames: int,
    threads: int = 2,
    split: str = "validation",
    config: PipelineConfig | None = None,
    texture_dirs: tuple[str, ...] = (),
    preset: str | None = None,
    exposure_time: float | None = None,
    fps: float = 30.0,
    measured_depth: bool = False,
    full_well: tuple[float, float] | None = None,
) -> dict:
    """Model and oracle figures on ``count`` sequences of a split; a JSON-ready dict.

    config: the estimator settings (default: PipelineConfig(), the node's defaults); the
    exposure time is each sequence's own. texture_dirs: photo folders whose photos of this split
    (never seen by training renders) texture the surfaces; none: the renderer's default textures.
    preset / exposure_time (s) / fps: one motion preset, exposure and frame rate for every sequence
    (default: presets cycling, exposures drawn, 30 Hz), e.g. to measure heavy blur. measured_depth: the
    model's estimates take each frame's rendered depth as a measured depth (an RGB-D camera's), in place of
    the network's. full_well: the range (electrons at linear 1.0, drawn log-uniformly per sequence) of the
    sensors' full well, e.g. (300, 1200) for dim light's strong shot noise (default: the renderer's
    SensorConfig.full_well).
    """
    t0 = time.perf_counter()
    textures = TextureConfig(photo_dirs=texture_dirs, split=split) if texture_dirs else TextureConfig()
    sensor = SensorConfig() if full_well is None else SensorConfig(full_well=full_well)
    sequences = validation_sequences(count, frames, first_seed=SPLITS[split], textures=textures, preset=preset,
                                     exposure_time=exposure_time, fps=fps, sensor=sensor)  # fmt: skip
    render_s = time.perf_counter() - t0
    recorded = RecordingModel(ModelRunner(model_path, num_threads=threads))
    base = config or PipelineConfig()
    model_est = [run_pipeline(seq, recorded, base, true_depth=measured_depth) for seq in sequences]
    oracle = dataclasses.replace(base, estimator="blur")  # GT flow + depth: the limit of the blur method
    oracle_est = [run_pipeline(seq, OracleModel(seq.height, seq.width), oracle) for seq in sequences]
    fd = flow_depth_errors(recorded, sequences)
    result = {
        "model": str(model_path),
        "split": split,
        "sequences": count,
        "frames_per_sequence": frames,
        "first_seed": SPLITS[split],
        "config": dataclasses.asdict(base),
        "measured_depth": measured_depth,
        "presets": [s.preset for s in sequences],
        "fps": fps,
        "texture_dirs": list(texture_dirs),
        "full_well": list(sensor.full_well),
        "exposures_s": [round(s.exposure_time, 4) for s in sequences],
        "render_seconds": round(render_s, 1),
        "inference_ms_median": 1000 * float(np.median(recorded.seconds)),
        "flow_epe_px": fd.epe,
        "flow_epe_zero_px": fd.epe_zero,
        "depth_absrel": fd.depth_absrel,
        "long_blur_true_px": fd.long_blur_true_px,
        "long_blur_predicted_px": fd.long_blur_predicted_px,
        "long_blur_length_ratio": fd.long_blur_length_ratio,
        "long_blur_orientation_deg": fd.long_blur_orientation_deg,
    }
    for name, ests in (("model", model_est), ("oracle", oracle_est)):
        v = velocity_errors(ests, sequences)
        result[name + "_velocity"] = {
            "estimates": v.estimates,
            "frames": v.frames,
            "angular": v.angular.to_dict(),
            "linear": v.linear.to_dict(),
            "angular_normalised_error_rms": v.angular_normalised_rms.tolist(),
            "linear_normalised_error_rms": v.linear_normalised_rms.tolist(),
            # the blur estimator's covariance_scale, or the registration-based solve's (fused, frames), with a
            # measured depth its measured_depth_covariance_scale
            "calibrated_covariance_scale": _covariance_scale(base, measured_depth) * v.covariance_factor,
            "angular_magnitude_ratio": magnitude_ratio(ests, sequences),
            "by_exposure": by_exposure(ests, sequences),
            "by_sequence": by_sequence(ests, sequences),
        }
    return result


def pipeline_config(settings: list[str]) -> PipelineConfig:
    """PipelineConfig() with KEY=VALUE overrides, each value parsed as the field's type."""
    types = {f.name: type(getattr(PipelineConfig(), f.name)) for f in dataclasses.fields(PipelineConfig)}
    values = {}
    for item in settings:
        key, sep, value = item.partition("=")
        if not sep or key not in types:
            raise ValueError(f"--set {item!r}: give KEY=VALUE with KEY one of {sorted(types)}")
        values[key] = types[key](value)
    config = PipelineConfig(**values)
    config.validate()
    return config


def _axes(values, digits: int = 3) -> str:
    """x / y / z figures of a table cell."""
    return " / ".join(f"{x:.{digits}f}" for x in values)


def _sign(figures: dict) -> str:
    """The sign-accuracy cell of a dict with sign_accuracy (None: no frame compared) and sign_compared."""
    if figures["sign_accuracy"] is None:
        return "n/a"
    return f"{100 * figures['sign_accuracy']:.1f} % (n={figures['sign_compared']})"


def _full_well_note(result: dict) -> str:
    """', full well LOW-HIGH electrons' where the sensors were not the renderer's default ones."""
    full_well = result.get("full_well")
    if not full_well or tuple(full_well) == SensorConfig().full_well:
        return ""
    return f", full well {full_well[0]:g}-{full_well[1]:g} electrons"


def markdown_table(result: dict) -> str:
    """The validation table of the model card."""

    def row(name: str, key: str) -> str:
        w, lin = result[key]["angular"], result[key]["linear"]
        return (
            f"| {name} | {_axes(w['rmse'])} | {_axes(w['rmse_ratio'])} | {_axes(lin['rmse'])} | "
            f"{_axes(lin['rmse_ratio'])} | {_sign(w)} |"
        )

    long_blur = (
        "none"
        if result["long_blur_true_px"] is None
        else (
            f"median true length {result['long_blur_true_px']:.1f} px, "
            f"predicted {result['long_blur_predicted_px']:.1f} px; median predicted / true per cell "
            f"{result['long_blur_length_ratio']:.2f}, orientation error {result['long_blur_orientation_deg']:.0f} deg"
        )
    )
    zero_w = _axes(result["model_velocity"]["angular"]["rmse_zero_velocity"])
    zero_v = _axes(result["model_velocity"]["linear"]["rmse_zero_velocity"])
    lines = [
        f"Validation: {result['sequences']} sequences x {result['frames_per_sequence']} frames at "
        f"{result.get('fps', 30.0):g} Hz, "
        f"{result.get('split', 'validation')} split, seeds {result['first_seed']}.., "
        f"presets {', '.join(result['presets'])}"
        f"{_full_well_note(result)}."
        + (
            " The model's estimates take the rendered depth as a measured depth."
            if result.get("measured_depth")
            else ""
        ),
        "",
        f"- flow end-point error (sign-invariant, output grid): **{result['flow_epe_px']:.2f} px** "
        f"(zero prediction: {result['flow_epe_zero_px']:.2f} px)",
        f"- depth AbsRel: **{result['depth_absrel']:.3f}**",
        f"- cells with a true blur over {LONG_BLUR_PX:g} px: {long_blur}",
        f"- zero-velocity RMSE: w x/y/z {zero_w} rad/s, v x/y/z {zero_v} m/s",
        f"- inference: {result['inference_ms_median']:.1f} ms median (onnxruntime, CPU)",
        "",
        "| | w RMSE x/y/z (rad/s) | w ratio to zero-velocity | v RMSE x/y/z (m/s) | v ratio "
        "| sign accuracy, dominant w > 1 rad/s |",
        "|---|---|---|---|---|---|",
        row("this model", "model_velocity"),
        row("oracle (GT flow + depth)", "oracle_velocity"),
        "",
        "Covariance check (RMS of error / reported stddev, 1 = honest): w x/y/z "
        + _axes(result["model_velocity"]["angular_normalised_error_rms"], 2)
        + ", v x/y/z "
        + _axes(result["model_velocity"]["linear_normalised_error_rms"], 2)
        + f"; {_covariance_scale_name(result['config']['estimator'], result.get('measured_depth', False))} "
        f"that calibrates it: {result['model_velocity']['calibrated_covariance_scale']:.3g}"
        + _unscaled_part(result["config"]["estimator"], result.get("measured_depth", False)),
        "",
        f"By exposure time (median |w_est| / |w_true| over frames with |w_true| > {MAGNITUDE_MIN_ANGULAR:g} rad/s; "
        "1 = the right size):",
        "",
        "| exposure (ms) | sequences | model w ratio x/y/z | model sign accuracy | model magnitude ratio "
        "| oracle magnitude ratio |",
        "|---|---|---|---|---|---|",
    ]
    for model, oracle in zip(
        result["model_velocity"]["by_exposure"], result["oracle_velocity"]["by_exposure"], strict=True
    ):
        lo, hi = model["exposure_ms"]
        lines.append(
            f"| {lo:g}-{hi:g} | {model['sequences']} | {_axes(model['angular_rmse_ratio'])} | "
            f"{_sign(model)} | {model['angular_magnitude_ratio']:.2f} | "
            f"{oracle['angular_magnitude_ratio']:.2f} |"
        )
    lines += ["", "Per sequence (the model; RMSE over zero velocity's):", "",
              "| seed | preset | exposure (ms) | w ratio x/y/z | v ratio x/y/z |", "|---|---|---|---|---|"]  # fmt: skip
    for seq in result["model_velocity"]["by_sequence"]:
        w, v = _axes(seq["angular_rmse_ratio"]), _axes(seq["linear_rmse_ratio"])
        lines.append(f"| {seq['seed']} | {seq['preset']} | {seq['exposure_ms']:g} | {w} | {v} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Validate a flow/depth ONNX model on rendered sequences.")
    parser.add_argument("--model", default=str(default_model_path()))
    parser.add_argument("--sequences", type=int, default=8)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", default=None, help="write the figures to this JSON file")
    parser.add_argument(
        "--split",
        choices=sorted(SPLITS),
        default="validation",
        help="validation (the model card's figures) or development (for choosing settings)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="estimator setting (a PipelineConfig field, e.g. linear_velocity_prior=0.5); repeatable",
    )
    parser.add_argument(
        "--texture-dir",
        action="append",
        default=[],
        metavar="DIR",
        help="photo folder whose photos of the split texture the surfaces (docs/textures.md)",
    )
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default=None,
        help="one motion preset for every sequence (default: mixed, rotation, translation cycling)",
    )
    parser.add_argument(
        "--exposure-ms",
        type=float,
        default=None,
        help="one exposure time (ms) for every sequence (default: drawn per sequence)",
    )
    parser.add_argument("--fps", type=float, default=30.0, help="frame rate (Hz, default 30)")  # fmt: skip
    parser.add_argument(
        "--full-well",
        type=float,
        nargs=2,
        default=None,
        metavar=("LOW", "HIGH"),
        help="the sensors' full well range (electrons at linear 1.0, log-uniform per sequence; default "
        f"{SensorConfig().full_well[0]:g} {SensorConfig().full_well[1]:g}); e.g. 300 1200 for dim light",
    )
    parser.add_argument(
        "--measured-depth",
        action="store_true",
        help="the rendered depth as a measured depth (an RGB-D camera's) in place of the network's",
    )
    args = parser.parse_args(argv)
    try:
        config = pipeline_config(args.set)
    except ValueError as exc:
        parser.error(str(exc))
    exposure = None if args.exposure_ms is None else args.exposure_ms * 1e-3
    if not 1.0 <= args.fps <= 1000.0 or (exposure is not None and not 0 < exposure < 1.0 / args.fps):
        parser.error(f"--fps must be in [1, 1000] Hz and --exposure-ms in (0, {1e3 / args.fps:.1f}) ms (the frame "
                     "interval)")  # fmt: skip
    if args.full_well is not None and not 0 < args.full_well[0] <= args.full_well[1]:
        parser.error(f"--full-well {args.full_well[0]:g} {args.full_well[1]:g}: give 0 < LOW <= HIGH electrons")
    dirs = tuple(str(Path(d).resolve()) for d in args.texture_dir)
    full_well = None if args.full_well is None else (args.full_well[0], args.full_well[1])
    result = validate(args.model, args.sequences, args.frames, args.threads, args.split, config, dirs, args.preset,
                      exposure, args.fps, args.measured_depth, full_well)  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    print(markdown_table(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
