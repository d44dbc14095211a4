"""The node's ROS-free intake on the inputs a broad probe found mishandled (issue: hardening)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from intake_harness import SyncRun, compressed_msg, info_msg, raw_msg
from node_harness import TAU, KnownMotionModel, texture

from blur_imu_ros import decoding, inputs
from blur_imu_ros.pipeline import MODE_BLUR, PipelineConfig, VisualImu
from blur_imu_ros.solver import TooFewPointsError

T0 = 1_000_000_000_000  # ns
DT = 33_000_000  # ns


def _black_jpeg_announcing(width: int, height: int) -> bytes:
    """A small black jpeg whose start-of-frame header says width x height (what a decoder would allocate)."""
    ok, jpeg = cv2.imencode(".jpg", np.zeros((16, 16, 3), np.uint8))
    assert ok
    data = jpeg.tobytes()
    sof = data.index(b"\xff\xc0")
    return data[: sof + 5] + height.to_bytes(2, "big") + width.to_bytes(2, "big") + data[sof + 9 :]


def test_a_huge_compressed_image_is_rejected_from_its_header_without_decoding(monkeypatch) -> None:
    run = SyncRun(params={"image_transport": "compressed", "fx": 100.0, "fy": 100.0})
    monkeypatch.setattr(decoding.cv2, "imdecode", lambda *a: pytest.fail("decoded before the size check"))
    reason = run.send(run.intake.compressed, compressed_msg(_black_jpeg_announcing(20000, 20000), T0, "jpeg"))
    assert reason == inputs.TOO_LARGE and run.accepted == 0


def test_truncated_pngs_are_counted_as_decode_failed_without_libpng_lines(capfd) -> None:
    run = SyncRun(params={"fx": 100.0, "fy": 100.0})
    ok, png = cv2.imencode(".png", texture(3))
    assert ok
    for n in range(5):
        assert (
            run.send(run.intake.compressed, compressed_msg(png.tobytes()[: 200 + 100 * n], T0 + n * DT))
            == inputs.DECODE
        )
    printed = capfd.readouterr()
    assert "libpng" not in printed.out + printed.err and "grfmt_png" not in printed.out + printed.err


def test_frames_closer_than_the_exposure_are_processed_with_a_warning() -> None:
    run = SyncRun(params={"fx": 100.0, "fy": 100.0, "disambiguation": "previous_only"})
    for i in range(3):
        assert run.send(run.intake.image, raw_msg(texture(i), T0 + i * round(TAU * 0.5e9))) is None
    overlaps = [text for key, text in run.warnings if key == "exposure_overlap"]
    assert len(overlaps) == 2 and "5.000 ms apart are closer than exposure_time 10.000 ms" in overlaps[0]
    assert run.accepted == 3 and len(run.estimates) == 3


def test_uncalibrated_camera_info_without_fx_fy_does_not_claim_to_use_them() -> None:
    run = SyncRun()
    run.send(run.intake.camera_info, info_msg(k=[0.0] * 9))
    ((key, text),) = run.warnings
    assert key == "camera_info_uncalibrated" and "no output until" in text and "using the fx" not in text
    with pytest.raises(inputs.InputError, match=r"is uncalibrated .* and the fx, fy parameters are not set") as err:
        run.intake.image(raw_msg(texture(0), T0))
    assert err.value.reason == inputs.NO_INTRINSICS


def test_nan_camera_info_with_fx_fy_set_points_at_the_calibration_not_the_parameters() -> None:
    run = SyncRun(params={"fx": 100.0, "fy": 100.0})
    run.send(run.intake.camera_info, info_msg(k=[math.nan, 0, 63.5, 0, 100, 47.5, 0, 0, 1]))
    with pytest.raises(inputs.InputError, match="fix the calibration that camera_info on camera_info carries"):
        run.intake.image(raw_msg(texture(0), T0))


def test_border_crop_the_model_grid_cannot_take_is_refused_and_too_few_points_have_their_own_reason() -> None:
    model = KnownMotionModel()  # a 12x16 flow grid
    with pytest.raises(ValueError, match=r"border_crop=0.499 .* leaves 0 of the 12x16 flow grid points"):
        VisualImu(config=PipelineConfig(border_crop=0.499), model=model)
    vimu = VisualImu(model=model)
    with pytest.raises(ValueError, match="lower border_crop to at most"):
        vimu.check_config(PipelineConfig(border_crop=0.45))
    vimu.check_config(PipelineConfig(border_crop=0.4))
    assert inputs.failure_reason(TooFewPointsError("only 3 usable")) == inputs.FEW_POINTS
    assert inputs.failure_reason(ValueError("NaN")) == inputs.MODEL_OUTPUT
    assert inputs.failure_reason(RuntimeError("onnxruntime")) == inputs.INFERENCE


class _FewDepthPoints(KnownMotionModel):
    """Depth finite at only five grid points: the solve has too few usable points."""

    def run(self, image):
        flow, depth = super().run(image)
        depth[:] = np.nan
        depth[5, 3:8] = 2.0
        return flow, depth


def test_a_network_output_with_too_few_usable_points_is_counted_as_too_few_points() -> None:
    run = SyncRun(model=_FewDepthPoints(), params={"fx": 100.0, "fy": 100.0})
    for i in range(2):
        run.send(run.intake.image, raw_msg(texture(i), T0 + i * DT))
    assert run.failed == {inputs.FEW_POINTS: 2} and run.estimates == []


def test_frames_that_register_go_through_the_fused_estimator_of_a_global_shutter_camera() -> None:
    """Found by the fuzz suite: identical frames register, and the fused solve's per-point times must be an
    array also when readout_time is 0."""
    run = SyncRun(params={"fx": 100.0, "fy": 100.0, "estimator": "fused"})
    for i in range(3):
        assert run.send(run.intake.image, raw_msg(texture(0), T0 + i * DT)) is None
    run.finish()
    assert run.failed == {} and len(run.estimates) == 3
    assert run.vimu.stats.registration_failures == 0 and run.vimu.stats.modes[MODE_BLUR] < 3
