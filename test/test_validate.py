"""blur-imu-validate: splits never share seeds, settings parse as PipelineConfig fields, the oracle is exact."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from blur_imu_ros.bench.recordings import BENCH_FIRST_SEED
from blur_imu_ros.model import default_model_path
from blur_imu_ros.pipeline import Estimate, PipelineConfig
from blur_imu_ros.training.validate import (
    SPLITS,
    flow_depth_errors,
    main,
    pipeline_config,
    validation_sequences,
    velocity_errors,
)


def test_development_and_validation_splits_render_different_scenes() -> None:
    dev = validation_sequences(1, 1, 48, 64, first_seed=SPLITS["development"])[0]
    val = validation_sequences(1, 1, 48, 64, first_seed=SPLITS["validation"])[0]
    assert not np.array_equal(dev.frames[0].sample.image, val.frames[0].sample.image)
    assert SPLITS["development"] - SPLITS["validation"] >= 10_000  # room for validation sets that large
    assert SPLITS["development"] - BENCH_FIRST_SEED >= 10_000  # nor the benchmark's rendered sequences


def test_a_dim_sensor_renders_the_same_scene_with_stronger_noise_and_is_refused_when_reversed() -> None:
    import cv2

    from blur_imu_ros.synth.sensor import SensorConfig

    def noise(sensor: SensorConfig | None) -> float:
        """Median |Laplacian| of the frame's gray image (grey levels): its pixel noise, the scene's edges aside."""
        image = validation_sequences(1, 1, 96, 128, first_seed=SPLITS["development"], sensor=sensor)[0]
        gray = cv2.cvtColor(image.frames[0].sample.image, cv2.COLOR_RGB2GRAY).astype(np.float32)
        return float(np.median(np.abs(cv2.Laplacian(gray, cv2.CV_32F))))

    dim, default = noise(SensorConfig(full_well=(300.0, 1200.0))), noise(None)
    assert dim > 1.5 * default, (dim, default)
    with pytest.raises(SystemExit):
        main(["--full-well", "1200", "300", "--sequences", "1", "--frames", "1"])


def test_one_preset_exposure_and_frame_rate_for_every_sequence() -> None:
    seqs = validation_sequences(2, 2, 48, 64, first_seed=SPLITS["development"], preset="violent",
                                exposure_time=0.03, fps=15.0)  # fmt: skip
    assert [s.preset for s in seqs] == ["violent", "violent"]
    assert [s.exposure_time for s in seqs] == [0.03, 0.03]
    interval = np.diff([f.stamp_ns for f in seqs[0].frames]) * 1e-9
    np.testing.assert_allclose(interval, 1 / 15.0)
    with pytest.raises(SystemExit):  # 40 ms does not fit a 30 Hz frame interval
        main(["--exposure-ms", "40", "--sequences", "1", "--frames", "1"])


def test_settings_override_pipeline_defaults_with_the_field_types() -> None:
    cfg = pipeline_config(["linear_velocity_prior=0.5", "sample_stride=2", "robust_loss=huber"])
    assert cfg == PipelineConfig(linear_velocity_prior=0.5, sample_stride=2, robust_loss="huber")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        pipeline_config(["no_such_setting=1"])
    with pytest.raises(ValueError, match="sample_stride"):
        pipeline_config(["sample_stride=0"])


def test_validate_writes_model_and_oracle_figures(tmp_path, capsys) -> None:
    out = tmp_path / "v.json"
    assert (
        main(
            [
                "--model",
                str(default_model_path()),
                "--sequences",
                "2",
                "--frames",
                "3",
                "--threads",
                "1",
                "--split",
                "development",
                "--set",
                "linear_velocity_prior=0.5",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    result = json.loads(out.read_text())
    assert result["split"] == "development" and result["first_seed"] == SPLITS["development"]
    assert result["config"]["linear_velocity_prior"] == 0.5
    assert result["model_velocity"]["estimates"] == 6
    oracle = result["oracle_velocity"]["angular"]
    assert max(oracle["rmse"]) < 0.02 * max(oracle["rmse_zero_velocity"])  # GT flow + depth: the method's limit
    model = result["model_velocity"]
    assert len(model["angular_normalised_error_rms"]) == 3 and model["calibrated_covariance_scale"] > 0
    # development sequences 0 and 1 (2 and 16 ms) fall into two exposure groups; the oracle's rotation
    # has the true size in each
    groups = result["oracle_velocity"]["by_exposure"]
    assert [g["sequences"] for g in groups] == [1, 1]
    for group, exposure in zip(groups, result["exposures_s"], strict=True):
        low, high = group["exposure_ms"]
        assert low <= 1000 * exposure < high
        assert abs(group["angular_magnitude_ratio"] - 1.0) < 0.01
    assert result["long_blur_true_px"] > 4.0 and result["long_blur_predicted_px"] > 0
    assert result["long_blur_length_ratio"] > 0 and 0 <= result["long_blur_orientation_deg"] <= 90
    out = capsys.readouterr().out
    assert "development split" in out and "covariance_scale that calibrates it" in out
    assert "| exposure (ms) | sequences |" in out


def test_validate_with_the_rendered_depth_as_measured_depth_calibrates_its_own_factor(capsys) -> None:
    from blur_imu_ros.training.validate import validate

    result = validate(default_model_path(), 1, 3, 1, "development", measured_depth=True)
    model = result["model_velocity"]
    factor = np.mean(np.square(model["angular_normalised_error_rms"] + model["linear_normalised_error_rms"]))
    measured = PipelineConfig().fused.measured_depth_covariance_scale
    assert result["measured_depth"] and model["calibrated_covariance_scale"] == pytest.approx(measured * factor)
    plain = validate(default_model_path(), 1, 3, 1, "development")
    assert max(model["linear"]["rmse"]) < 0.5 * max(plain["model_velocity"]["linear"]["rmse"])  # the depth is right


def test_validate_scores_each_sequence_as_well_as_the_split(tmp_path, capsys) -> None:
    out = tmp_path / "v.json"
    args = ["--sequences", "2", "--frames", "3", "--threads", "1", "--split", "development", "--json", str(out)]
    assert main(args) == 0
    result = json.loads(out.read_text())
    per = result["model_velocity"]["by_sequence"]
    assert [p["seed"] for p in per] == [SPLITS["development"], SPLITS["development"] + 1]
    assert [p["preset"] for p in per] == result["presets"]
    # two sequences of three frames each: the pooled mean square error is the mean of theirs
    for key in ("angular", "linear"):
        pooled = np.square(result["model_velocity"][key]["rmse"])
        np.testing.assert_allclose(pooled, np.mean([np.square(p[key + "_rmse"]) for p in per], axis=0), rtol=1e-9)
    printed = capsys.readouterr().out
    assert "| seed | preset | exposure (ms) | w ratio x/y/z | v ratio x/y/z |" in printed


def _long_blur_figures(flow: np.ndarray) -> tuple[float, float]:
    """flow_depth_errors' per-cell length ratio and orientation error for one frame of uniform 6.3 px GT blur."""
    flow_gt = np.stack([np.full((32, 32), 6.0), np.full((32, 32), 2.0)])
    sample = SimpleNamespace(valid=np.ones((32, 32), bool), flow_fw=flow_gt, depth=np.full((32, 32), 2.0))
    recorded = SimpleNamespace(metadata=SimpleNamespace(output_stride=4), outputs=[(flow, np.full((8, 8), 2.0))])
    errors = flow_depth_errors(recorded, [SimpleNamespace(frames=[SimpleNamespace(sample=sample)])])
    return errors.long_blur_length_ratio, errors.long_blur_orientation_deg


def test_long_blur_length_ratio_and_orientation_error_ignore_each_cells_sign() -> None:
    """GT flow halved, each cell's sign at random: ratio 0.5 and 0 deg; the GT turned by 30 deg: 1.0, 30 deg."""
    signs = np.where(np.random.default_rng(2).random((8, 8)) < 0.5, -1.0, 1.0)
    truth = np.array([6.0, 2.0])[:, None, None] * np.ones((2, 8, 8))
    ratio, angle = _long_blur_figures(0.5 * signs * truth)
    assert ratio == pytest.approx(0.5) and angle == pytest.approx(0.0, abs=1e-6)
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    ratio, angle = _long_blur_figures(np.stack([c * truth[0] - s * truth[1], s * truth[0] + c * truth[1]]))
    assert ratio == pytest.approx(1.0) and angle == pytest.approx(30.0)


def test_a_frame_without_an_estimate_counts_as_zero_velocity() -> None:
    """As in the benchmark: an estimator that leaves a frame out is scored as standing still there, so it
    cannot look ahead of one that answers it. The covariance check is over the estimates."""
    seq = validation_sequences(1, 3, 48, 64, first_seed=SPLITS["development"], preset="rotation")[0]
    truth = [f.sample.angular_velocity for f in seq.frames]

    def estimate(index: int, error: float) -> Estimate:
        sample = seq.frames[index].sample
        return Estimate(0.0, 0.0, index, sample.angular_velocity + error, sample.linear_velocity.copy(),
                        np.eye(6) * 0.01, None, 0.0, 0.0, 0.0)  # fmt: skip

    errors = velocity_errors([[estimate(0, 0.1), estimate(2, 0.1)]], [seq])
    assert (errors.estimates, errors.frames) == (2, 3)
    expected = np.sqrt((2 * 0.1**2 + np.square(truth[1])) / 3)  # frame 1 answered as 0
    np.testing.assert_allclose(errors.angular.rmse, expected)
    np.testing.assert_allclose(errors.angular_normalised_rms, 1.0)  # 0.1 rad/s off at 0.1 stddev
