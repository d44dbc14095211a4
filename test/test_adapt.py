"""blur-imu-adapt: the ONNX weights back in BlurNet, the labels' augmentation, and an adaptation end to end
on a recorded bag (labels from the frames estimator, loss lowered, contract-checked export, resume)."""

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch is the [train] extra")

from blur_imu_ros.intrinsics import Intrinsics  # noqa: E402
from blur_imu_ros.model import ModelRunner, default_model_path  # noqa: E402
from blur_imu_ros.solver import flow_from_motion  # noqa: E402
from blur_imu_ros.training import adapt as adapt_module  # noqa: E402
from blur_imu_ros.training.adapt import (  # noqa: E402
    LABELS_FILE,
    AdaptConfig,
    Adapter,
    AdaptError,
    AdaptOptions,
    adapt,
    augment,
    load_or_collect_labels,
    main,
)
from blur_imu_ros.training.onnx_weights import blurnet_from_onnx  # noqa: E402
from blur_imu_ros.training.pseudo_labels import LabelSettings  # noqa: E402

BAG = Path(__file__).resolve().parent / "data" / "rotation"
TOPIC = "/camera/image_raw"
SHIPPED = default_model_path()


def test_blurnet_from_the_shipped_onnx_computes_what_onnxruntime_does():
    net, meta = blurnet_from_onnx(SHIPPED)
    image = np.random.default_rng(7).uniform(-2, 2, (1, 3, meta.input_height, meta.input_width)).astype(np.float32)
    flow, depth = ModelRunner(SHIPPED, num_threads=1).run(image)
    with torch.no_grad():
        flow_t, depth_t = net(torch.from_numpy(image))
    np.testing.assert_allclose(flow_t[0].numpy(), flow, atol=1e-4)
    np.testing.assert_allclose(depth_t[0, 0].numpy(), depth, atol=1e-4)


@pytest.mark.parametrize(("mirror", "turn"), [(False, True), (True, False), (True, True)])
def test_augmented_labels_are_the_motion_field_of_the_augmented_view(mirror, turn):
    rng = np.random.default_rng(3)
    depth = rng.uniform(1, 4, (24, 40)).astype(np.float32)
    k = np.array([45.0, 47.0, 21.3, 10.2], np.float32)
    motion = rng.normal(0, 0.03, 6).astype(np.float32)
    flow = flow_from_motion(depth.astype(float), Intrinsics(*map(float, k)), motion[:3], motion[3:]).astype(np.float32)
    image = rng.integers(0, 255, (24, 40, 3), dtype=np.uint8)
    out = augment(image, flow, depth, motion, k, mirror=mirror, turn=turn)
    expected = flow_from_motion(
        out["depth"].astype(float), Intrinsics(*map(float, out["intrinsics"])), out["motion"][:3], out["motion"][3:]
    )
    np.testing.assert_allclose(out["flow"], expected, atol=1e-5)
    assert not np.array_equal(out["image"], image)
    assert not np.allclose(out["flow"], flow)


def _options(tmp_path: Path, **kw) -> AdaptOptions:
    return AdaptOptions(bag=BAG, image_topic=TOPIC, output=tmp_path / "adapted.onnx", progress=False, **kw)


def test_adaptation_lowers_its_loss_and_exports_a_contract_model(tmp_path):
    assert (
        main(
            [
                str(BAG),
                "--image-topic",
                TOPIC,
                "--output",
                str(tmp_path / "adapted.onnx"),
                "--steps",
                "40",
                "--no-progress",
            ]
        )
        == 0
    )
    runner = ModelRunner(tmp_path / "adapted.onnx", num_threads=1)  # the contract check
    prov = runner.metadata.provenance
    assert prov["adaptation_steps"] == "40"
    assert prov["adapted_from"] == str(SHIPPED)
    assert prov["adaptation_bag"] == str(BAG)
    assert prov["architecture"] == ModelRunner(SHIPPED, num_threads=1).metadata.provenance["architecture"]
    frames = prov["adaptation_frames"].split(" of ")
    assert 8 <= int(frames[0]) <= int(frames[1]) == 12  # both neighbours: all frames but the first and last

    base_net, meta = blurnet_from_onnx(SHIPPED)
    adapted_net, _ = blurnet_from_onnx(tmp_path / "adapted.onnx")
    options = _options(tmp_path)
    labels, _ = load_or_collect_labels(options, SHIPPED, meta)
    config = AdaptConfig(batch_size=8)
    losses = []
    for net in (base_net, adapted_net):
        adapter = Adapter(net, meta, labels, config, tmp_path / "scratch", options.key(SHIPPED))
        with torch.no_grad():
            losses.append(float(adapter.losses(adapter.batch(np.random.default_rng(11)))["loss"]))
    assert losses[1] < 0.9 * losses[0]


def test_a_longer_run_resumes_from_the_checkpoint_and_reuses_the_labels(tmp_path, monkeypatch):
    first = adapt(_options(tmp_path), AdaptConfig(steps=4))
    assert first["complete"] and first["steps"] == 4

    def no_replay(*_args, **_kwargs):
        raise AssertionError("the labels in the work folder should have been reused")

    monkeypatch.setattr(adapt_module, "collect_labels", no_replay)
    log = Path(first["work_dir"]) / "adapt_log.csv"
    rows_before = len(log.read_text().splitlines())
    second = adapt(_options(tmp_path), AdaptConfig(steps=7, log_every=1))
    assert second["steps"] == 7
    steps_logged = [line.split(",")[0] for line in log.read_text().splitlines()[rows_before:]]
    assert steps_logged == ["5", "6", "7"]


def test_a_work_folder_of_other_inputs_is_refused(tmp_path):
    adapt(_options(tmp_path), AdaptConfig(steps=1))
    other = _options(tmp_path, labels=LabelSettings(max_angular_stddev=0.05))
    with pytest.raises(AdaptError, match="holds an adaptation of other inputs"):
        adapt(other, AdaptConfig(steps=1))
    assert (tmp_path / "adapted.adapt" / LABELS_FILE).is_file()


def test_no_confident_frame_says_what_to_do(tmp_path):
    with pytest.raises(AdaptError, match="raise --max-angular-stddev"):
        adapt(_options(tmp_path, labels=LabelSettings(max_angular_stddev=1e-6)), AdaptConfig(steps=1))
    assert not (tmp_path / "adapted.onnx").exists()


def test_the_blur_estimator_cannot_label(tmp_path):
    with pytest.raises(AdaptError, match="use one of frames, fused"):
        adapt(_options(tmp_path, estimator="blur"), AdaptConfig(steps=1))
