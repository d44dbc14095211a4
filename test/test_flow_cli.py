"""blur-imu-flow: one photo through the network and the solve, the flow picture written beside it."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import onnx_graphs
import pytest

from blur_imu_ros.flow_cli import main
from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.preprocess import crop_resize
from blur_imu_ros.solver import flow_from_motion

PHOTO = (120, 160)  # (height, width) px
INPUT = (48, 64)  # network input
STRIDE = 4
FX = 150.0
OMEGA = np.array([0.0, 1.2, 0.0])  # rad/s: a pan, horizontal blur
TAU = 0.02  # s


def _model(tmp: Path) -> Path:
    k = Intrinsics(FX, FX, (PHOTO[1] - 1) / 2, (PHOTO[0] - 1) / 2)
    _, at_input = crop_resize(np.zeros((*PHOTO, 3), np.uint8), k, *INPUT)
    depth = np.full((INPUT[0] // STRIDE, INPUT[1] // STRIDE), 3.0, np.float32)
    grid = at_input.scale(1 / STRIDE, 1 / STRIDE)
    flow = STRIDE * flow_from_motion(depth, grid, np.zeros(3), OMEGA * TAU)
    return onnx_graphs.save(onnx_graphs.constant_model(flow, depth, *INPUT), tmp / "pan.onnx")


def test_flow_tool_prints_the_single_frame_estimate_and_writes_the_picture(tmp_path: Path, capsys) -> None:
    photo = tmp_path / "photo.jpg"
    cv2.imwrite(str(photo), np.random.default_rng(0).integers(0, 255, (*PHOTO, 3), np.uint8))
    assert main([str(photo), "--fx", str(FX), "--exposure-time", str(TAU), "--model", str(_model(tmp_path))]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("angular velocity"))
    w = np.array([float(v) for v in line.split("+-[")[1].split("]")[0].split(",")])
    np.testing.assert_allclose(np.abs(w), np.abs(OMEGA), atol=0.02)
    picture = cv2.imread(str(tmp_path / "photo.flow.png"))
    assert picture.shape == (INPUT[0], 2 * INPUT[1], 3)
    hsv = cv2.cvtColor(picture[:, INPUT[1] :], cv2.COLOR_BGR2HSV)
    # bright = long vectors; OpenCV's 8-bit hue is half the angle: a horizontal vector has hue 0 (right) or 90 (left)
    hue = hsv[..., 0][hsv[..., 2] > 128].astype(float)
    off_horizontal = np.minimum(np.abs(hue - 90), np.minimum(hue, 180 - hue))
    assert hue.size > 0.5 * INPUT[0] * INPUT[1] and off_horizontal.mean() < 8


def test_flow_tool_says_what_is_wrong_with_its_inputs(tmp_path: Path, capsys) -> None:
    assert main([str(tmp_path / "missing.jpg"), "--fx", "100", "--exposure-time", "0.01"]) == 2
    assert "cannot read" in capsys.readouterr().err
    photo = tmp_path / "photo.png"
    cv2.imwrite(str(photo), np.zeros((*PHOTO, 3), np.uint8))
    assert main([str(photo), "--fx", "-5", "--exposure-time", "0.01", "--model", str(_model(tmp_path))]) == 2
    assert "focal length" in capsys.readouterr().err


@pytest.mark.parametrize("tau", ["0", "2"])
def test_flow_tool_rejects_an_exposure_time_out_of_range(tmp_path: Path, tau: str, capsys) -> None:
    photo = tmp_path / "photo.png"
    cv2.imwrite(str(photo), np.zeros((*PHOTO, 3), np.uint8))
    assert main([str(photo), "--fx", "100", "--exposure-time", tau, "--model", str(_model(tmp_path))]) == 2
    assert "exposure_time must be in" in capsys.readouterr().err
