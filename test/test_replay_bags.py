"""Every recorded bag in test/data replayed end to end, with accuracy bounds against its ground truth.

Two models:
- an oracle network that returns, for the k-th frame, the motion field of the bag's ground-truth motion
  over a constant depth (flow_from_motion, the solver's own model). The solver then recovers the true
  motion up to sign, so these bounds check the replay plumbing (stamps, exposure, intrinsics, GT
  interpolation) and the direction-of-time check on the real rendered frames;
- the shipped model models/blur_imu_unet.onnx (skipped while it is absent), with per-bag bounds in
  SHIPPED_BOUNDS set from measured values with a stated margin; bags without an entry must at least
  beat the zero-velocity baseline in omega (a useless network does not).
The bag-format variants of one recording (same sequence.yaml apart from the storage) must give identical
estimates.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx_graphs
import pytest
import yaml

from blur_imu_ros.bagio import InputBag, stamp_seconds
from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.model import ModelMetadata, ModelRunner, default_model_path
from blur_imu_ros.preprocess import crop_resize
from blur_imu_ros.replay import ReplayOptions, replay
from blur_imu_ros.solver import flow_from_motion

DATA = Path(__file__).resolve().parent / "data"


def recorded_bags() -> list[Path]:
    """rosbag2 directories and ROS 1 .bag files of test/data."""
    if not DATA.is_dir():
        return []
    dirs = [p for p in DATA.iterdir() if p.is_dir() and (p / "metadata.yaml").is_file()]
    return sorted(dirs + list(DATA.glob("*.bag")))


def sequence_of(bag: Path) -> dict:
    path = bag / "sequence.yaml" if bag.is_dir() else bag.with_name(f"{bag.stem}.sequence.yaml")
    return yaml.safe_load(path.read_text())


BAGS = recorded_bags()
BAG_IDS = [b.name for b in BAGS]


@dataclass(frozen=True)
class Bounds:
    """Accuracy a model must reach on one bag (None: not checked): omega and v RMSE over their zero-velocity
    RMSE (norms over the three axes), and the sign accuracy of the dominant omega component."""

    omega_ratio_max: float | None
    sign_accuracy_min: float | None
    linear_ratio_max: float | None = None


# Oracle bounds. Measured on the bags of make_bags.sh (12 frames each): omega ratio <= 0.008 and sign
# accuracy 1.0 on every bag (static: no frame above the sign threshold). Margin: the ratio bound 0.05 is six
# times the measured value yet far below the ~0.5 that a single wrong sign among 12 frames gives; the sign
# bound allows one wrong frame in ten.
ORACLE_BOUNDS: dict[str, Bounds] = {}
ORACLE_DEFAULT = Bounds(omega_ratio_max=0.05, sign_accuracy_min=0.9)

# Shipped-model bounds per bag, from measured values with a margin (set with the shipped model: run
# `pytest -s test/test_replay_bags.py -k shipped` and enter measured ratio + 0.1, sign accuracy - 0.1).
# Measured 2026-12-13 with the 38 334-step model and the node defaults (velocity priors, covariance_scale
# 400; see models/MODEL_CARD.md: better than standing still on omega, far from its targets): rotation
# family omega ratio 0.897-0.900, sign accuracy 1.0; translation omega ratio 2.32 (spurious rotation of
# 0.08-0.16 rad/s RMS where the truth is near zero), v ratio 1.21, sign accuracy 1.0. Bounds = measured
# + 0.1 (ratios), - 0.1 (sign): they guard against regressions from the present level, they do not
# certify a useful model.
_ROTATION = Bounds(omega_ratio_max=1.0, sign_accuracy_min=0.9)
SHIPPED_BOUNDS: dict[str, Bounds] = {
    "rotation": _ROTATION,
    "rotation_compressed": _ROTATION,
    "rotation_mono8": _ROTATION,
    "rotation_mono8.bag": _ROTATION,
    "rotation_mono8_mcap": _ROTATION,
    "translation": Bounds(omega_ratio_max=2.43, sign_accuracy_min=0.9, linear_ratio_max=1.31),
    # the rotation recording through a plumb_bob lens (undone from camera_info) and a rolling shutter (its
    # readout_time set), measured 2026-12-18: omega ratio 0.881 and 0.926, sign accuracy 0.917 both
    "distorted": Bounds(omega_ratio_max=0.98, sign_accuracy_min=0.8),
    "rolling_shutter": Bounds(omega_ratio_max=1.03, sign_accuracy_min=0.8),
    # the RGB-D recording (mixed motion), measured 2026-12-18: omega ratio 0.895, v ratio 1.30, sign 0.917
    "rgbd": Bounds(omega_ratio_max=1.0, sign_accuracy_min=0.8, linear_ratio_max=1.4),
}
# The default estimator (fused: the registrations to the neighbouring frames with the network's depth, plus
# the blur) on the same bags with the shipped network, measured 2026-12-18 (commit e74ecc3): rotation family
# omega ratio 0.036-0.037 (through the lens 0.037, rolling shutter with its readout_time 0.064), rgbd
# (mixed motion) 0.100 with v ratio 0.64, translation omega ratio 1.98 (0.1-0.2 rad/s RMS where the truth
# is near zero: the network's depth mis-scales the translation's flow, the rotation absorbs it) with v
# ratio 0.68; sign accuracy 1.0 everywhere. Bounds were set at the first measurement (rotation 0.035,
# rolling shutter 0.058, rgbd 0.089 / v 0.50, translation 2.70 / v 0.87) x 1.5 + 0.02 (ratios), 0.9
# (sign). v is not bounded on the rotating bags (the truth is 0.01 m/s: a few cm/s of spurious
# translation, up to 0.29 m/s with the rolling shutter, make ratios of 2-22). The translation bag's bounds
# were set again when the solve began to solve for the network's depths where translation moves the tracks
# (measured 2026-12-18: omega ratio 0.160, v ratio 0.170, were 1.98 and 0.68), with the same rule.
_FUSED_ROTATION = Bounds(omega_ratio_max=0.075, sign_accuracy_min=0.9)
FUSED_BOUNDS: dict[str, Bounds] = {
    "rotation": _FUSED_ROTATION,
    "rotation_compressed": _FUSED_ROTATION,
    "rotation_mono8": _FUSED_ROTATION,
    "rotation_mono8.bag": _FUSED_ROTATION,
    "rotation_mono8_mcap": _FUSED_ROTATION,
    "distorted": _FUSED_ROTATION,
    "rolling_shutter": Bounds(omega_ratio_max=0.11, sign_accuracy_min=0.9),
    "rgbd": Bounds(omega_ratio_max=0.15, sign_accuracy_min=0.9, linear_ratio_max=0.76),
    "translation": Bounds(omega_ratio_max=0.26, sign_accuracy_min=0.9, linear_ratio_max=0.28),
    "static": Bounds(omega_ratio_max=None, sign_accuracy_min=None),
}
# Blur estimator bounds not measured on a bag yet, by motion preset: clearly better than standing still and
# than a coin in the motion that dominates (an untrained network measures ratios 0.98-1.02 and sign
# accuracies 0.5-0.6 on these bags).
SHIPPED_DEFAULTS: dict[str, Bounds] = {
    "rotation": Bounds(omega_ratio_max=0.8, sign_accuracy_min=0.6),
    "mixed": Bounds(omega_ratio_max=0.8, sign_accuracy_min=0.6),
    "translation": Bounds(omega_ratio_max=None, sign_accuracy_min=None, linear_ratio_max=0.9),
}

ORACLE_INPUT = (120, 160)  # network input (height, width)
ORACLE_STRIDE = 4
ORACLE_DEPTH = 2.0  # m


class GroundTruthOracle:
    """A FlowDepthModel returning the k-th frame's true motion field (px of the network input) and a flat depth."""

    def __init__(self, bag: Path) -> None:
        seq = sequence_of(bag)
        self.metadata = ModelMetadata(
            input_height=ORACLE_INPUT[0],
            input_width=ORACLE_INPUT[1],
            mean=(0.5, 0.5, 0.5),
            std=(0.25, 0.25, 0.25),
            output_stride=ORACLE_STRIDE,
        )
        k = seq["intrinsics"]
        full = Intrinsics(k["fx"], k["fy"], k["cx"], k["cy"])
        _, at_input = crop_resize(np.zeros((seq["height"], seq["width"], 3), np.uint8), full, *ORACLE_INPUT)
        self.grid = at_input.scale(1.0 / ORACLE_STRIDE, 1.0 / ORACLE_STRIDE)
        h, w = ORACLE_INPUT[0] // ORACLE_STRIDE, ORACLE_INPUT[1] // ORACLE_STRIDE
        self.depth = np.full((h, w), ORACLE_DEPTH, np.float32)
        self.tau = float(seq["exposure_time"])
        with InputBag(bag) as reader:
            conns = reader.connections(seq["topics"]["ground_truth_twist"], ("geometry_msgs/msg/TwistStamped",), "gt")
            motions = []
            for m in reader.messages(conns):
                msg = reader.deserialize(m)
                t = msg.twist
                motions.append(
                    (stamp_seconds(msg), [t.linear.x, t.linear.y, t.linear.z], [t.angular.x, t.angular.y, t.angular.z])
                )
        self.motions = [(np.array(v), np.array(w)) for _, v, w in sorted(motions, key=lambda m: m[0])]
        self.calls = 0

    def run(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v, w = self.motions[self.calls]
        sign = 1.0 if self.calls % 3 == 0 else -1.0  # blur has no direction of time: the sign is for the check to find
        self.calls += 1
        flow = sign * ORACLE_STRIDE * flow_from_motion(self.depth, self.grid, v * self.tau, w * self.tau)
        return flow.astype(np.float32), self.depth.copy()


def replay_bag(bag: Path, model, tmp: Path, name: str, estimator: str | None = None) -> tuple[dict, Path]:
    """Replay with the default parameters (estimator: None = the default), and the recording's rolling-shutter
    readout_time where it has one."""
    seq = sequence_of(bag)
    topics = seq["topics"]
    out = tmp / f"{name}.csv"
    params = None
    if seq.get("readout_time"):
        data = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "params.yaml").read_text())
        data["blur_imu_node"]["ros__parameters"]["readout_time"] = seq["readout_time"]
        params = tmp / f"{name}_params.yaml"
        params.write_text(yaml.safe_dump(data))
    result = replay(
        ReplayOptions(
            input=bag,
            image_topic=topics["image"],
            csv=out,
            progress=False,
            params=params,
            estimator=estimator,
            gt_imu_topic=topics["ground_truth_imu"],
            gt_twist_topic=topics["ground_truth_twist"],
        ),
        model=model,
    )
    assert result.status == "complete", result.error
    return result.metrics, out


def ratio(metrics: dict, key: str) -> float:
    m = metrics[key]
    return m["rmse_norm"] / m["rmse_norm_zero_velocity"]


def check_bounds(metrics: dict, bounds: Bounds, bag: Path) -> None:
    frames, name = sequence_of(bag)["num_frames"], bag.name
    assert metrics["frames_in"] == metrics["estimates_out"] == metrics["compared_angular"] == frames
    omega, linear, sign = ratio(metrics, "angular"), ratio(metrics, "linear"), metrics["sign_accuracy_angular"]
    print(
        f"{name}: omega ratio {omega:.3f}, v ratio {linear:.3f}, sign accuracy {sign}, ambiguous "
        f"{metrics['ambiguous']}, omega RMSE {metrics['rmse_angular']}, v RMSE {metrics['rmse_linear']}"
    )
    if bounds.omega_ratio_max is not None:
        assert omega <= bounds.omega_ratio_max, f"{name}: omega RMSE ratio {omega:.3f} > {bounds.omega_ratio_max}"
    if bounds.linear_ratio_max is not None:
        assert linear <= bounds.linear_ratio_max, f"{name}: v RMSE ratio {linear:.3f} > {bounds.linear_ratio_max}"
    if bounds.sign_accuracy_min is not None and sign is not None:
        assert sign >= bounds.sign_accuracy_min, f"{name}: sign accuracy {sign:.3f} < {bounds.sign_accuracy_min}"


@pytest.mark.skipif(not BAGS, reason="no recorded bags in test/data (run test/data/make_bags.sh)")
@pytest.mark.parametrize("bag", BAGS, ids=BAG_IDS)
def test_oracle_network_recovers_the_ground_truth_through_the_replay(bag: Path, tmp_path: Path) -> None:
    # the blur estimator: the oracle's flow is the motion field of the true motion, so the blur solve returns it
    metrics, _ = replay_bag(bag, GroundTruthOracle(bag), tmp_path, "oracle", estimator="blur")
    check_bounds(metrics, ORACLE_BOUNDS.get(bag.name, ORACLE_DEFAULT), bag)


@pytest.mark.skipif(not BAGS, reason="no recorded bags in test/data (run test/data/make_bags.sh)")
@pytest.mark.skipif(not default_model_path().is_file(), reason="the shipped model models/blur_imu_unet.onnx is absent")
@pytest.mark.parametrize("bag", BAGS, ids=BAG_IDS)
def test_shipped_model_accuracy_on_recorded_bags(bag: Path, tmp_path: Path) -> None:
    """The single-frame network through the blur estimator (the paper's method)."""
    preset = sequence_of(bag).get("preset")
    bounds = SHIPPED_BOUNDS.get(bag.name) or SHIPPED_DEFAULTS.get(preset)
    if bounds is None:
        pytest.skip(f"{bag.name}: no measured bounds yet, and a {preset} camera has no zero-velocity margin to beat")
    metrics, _ = replay_bag(bag, None, tmp_path, "shipped", estimator="blur")
    check_bounds(metrics, bounds, bag)


@pytest.mark.skipif(not BAGS, reason="no recorded bags in test/data (run test/data/make_bags.sh)")
@pytest.mark.skipif(not default_model_path().is_file(), reason="the shipped model models/blur_imu_unet.onnx is absent")
@pytest.mark.parametrize("bag", BAGS, ids=BAG_IDS)
def test_default_estimator_accuracy_on_recorded_bags(bag: Path, tmp_path: Path) -> None:
    """The default estimator (fused) with the shipped network: every bag has measured bounds."""
    metrics, _ = replay_bag(bag, None, tmp_path, "default")
    assert metrics["estimator"] == "fused"
    check_bounds(metrics, FUSED_BOUNDS[bag.name], bag)


def test_measured_depth_of_an_rgbd_bag_is_paired_with_every_frame(tmp_path: Path) -> None:
    bag = DATA / "rgbd"
    seq = sequence_of(bag)
    topics = seq["topics"]
    runs = {}
    for depth in (None, topics["depth"]):
        result = replay(ReplayOptions(input=bag, image_topic=topics["image"], depth_topic=depth, progress=False,
                                      gt_imu_topic=topics["ground_truth_imu"],
                                      gt_twist_topic=topics["ground_truth_twist"]))  # fmt: skip
        runs[depth] = result
    with_depth = runs[topics["depth"]].metrics
    assert with_depth["frames_with_depth"] == with_depth["estimates_out"] == seq["num_frames"]
    assert runs[None].metrics["frames_with_depth"] == 0
    # the rendered depth replaces the network's: other estimates, translation still within its bound
    linear = [np.array([r.linear for r in runs[k].rows]) for k in runs]
    assert np.abs(linear[0] - linear[1]).max() > 1e-3
    # measured 2026-12-25 at c519c00 (each frame also registered to the frame before its previous neighbour):
    # omega ratio 0.020, v ratio 0.058 (0.015 and 0.066 before it); bounds x 1.5 + 0.02 as above
    assert ratio(with_depth, "angular") < 0.05
    assert ratio(with_depth, "linear") < 0.11


def variant_groups() -> list[list[Path]]:
    """Recordings present in several storages: same sequence.yaml apart from storage and command line."""
    groups: dict[str, list[Path]] = {}
    for bag in BAGS:
        seq = {k: v for k, v in sequence_of(bag).items() if k not in ("storage", "command")}
        groups.setdefault(yaml.safe_dump(seq, sort_keys=True), []).append(bag)
    return [
        sorted(g, key=lambda b: (sequence_of(b)["storage"] != "sqlite3", b.name)) for g in groups.values() if len(g) > 1
    ]


@pytest.mark.skipif(not variant_groups(), reason="no recording in test/data is stored in several formats")
@pytest.mark.parametrize("group", variant_groups(), ids=lambda g: "+".join(b.name for b in g))
def test_storage_variants_of_one_recording_give_identical_estimates(group: list[Path], tmp_path: Path) -> None:
    model = onnx_graphs.save(onnx_graphs.pooling_model(*ORACLE_INPUT, ORACLE_STRIDE), tmp_path / "pooling.onnx")
    tables = []
    for k, bag in enumerate(group):  # a network whose output follows the pixels: the decoded images must agree
        _, out = replay_bag(bag, ModelRunner(model), tmp_path, f"variant_{k}")
        with out.open(newline="") as f:
            tables.append(list(csv.reader(f)))
    assert len(tables[0]) == sequence_of(group[0])["num_frames"] + 1
    for bag, table in zip(group[1:], tables[1:], strict=True):
        assert table == tables[0], f"{bag.name} differs from {group[0].name}"
