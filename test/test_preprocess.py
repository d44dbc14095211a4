"""Preprocessing: centre crop to the model's aspect, area resize with exact intrinsics, normalisation."""

from __future__ import annotations

import numpy as np
import pytest

from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.preprocess import crop_resize, crop_to_aspect, normalize

OUT_H, OUT_W = 224, 320


def render_blob(height: int, width: int, u: float, v: float, sigma: float) -> np.ndarray:
    """An (H, W, 3) uint8 image, black with a Gaussian blob of peak 250 centred at pixel (u, v)."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    blob = 250.0 * np.exp(-((x - u) ** 2 + (y - v) ** 2) / (2.0 * sigma**2))
    return np.repeat(blob.round().astype(np.uint8)[..., None], 3, axis=2)


def centroid(gray: np.ndarray, u: float, v: float, radius: int) -> tuple[float, float]:
    """Intensity centroid (u, v) of `gray` in a window of +-radius pixels around (u, v)."""
    u0, v0 = round(u), round(v)
    win = gray[v0 - radius : v0 + radius + 1, u0 - radius : u0 + radius + 1].astype(np.float64)
    y, x = np.mgrid[v0 - radius : v0 + radius + 1, u0 - radius : u0 + radius + 1]
    return float((win * x).sum() / win.sum()), float((win * y).sum() / win.sum())


@pytest.mark.parametrize(
    ("height", "width", "k"),
    [
        (480, 640, Intrinsics(fx=520.0, fy=505.0, cx=331.7, cy=229.2)),  # the node's usual case, crop rows
        (720, 1280, Intrinsics(fx=910.0, fy=880.0, cx=601.3, cy=377.9)),  # wide: crop columns, unequal scales
        (301, 499, Intrinsics(fx=300.0, fy=320.0, cx=240.4, cy=160.6)),  # odd sizes, non-integer scale
        (120, 160, Intrinsics(fx=140.0, fy=133.0, cx=83.1, cy=57.4)),  # upscale x2
    ],
)
def test_projected_point_lands_where_the_transformed_intrinsics_project_it(height, width, k):
    rng = np.random.default_rng(height * width)
    y0, x0, h, w = crop_to_aspect(height, width, OUT_H, OUT_W)
    scale = OUT_W / w
    sigma_out = 2.0  # output pixels
    errors = []
    for _ in range(3):
        # a 3-D point in the camera frame whose image lies well inside the crop
        u = rng.uniform(x0 + 12 / scale, x0 + w - 12 / scale)
        v = rng.uniform(y0 + 12 / scale, y0 + h - 12 / scale)
        z = rng.uniform(0.5, 8.0)
        point = np.array([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z])
        u_orig, v_orig = k.fx * point[0] / point[2] + k.cx, k.fy * point[1] / point[2] + k.cy
        image = render_blob(height, width, u_orig, v_orig, sigma_out / scale)
        small, k_small = crop_resize(image, k, OUT_H, OUT_W)
        assert small.shape == (OUT_H, OUT_W, 3) and small.dtype == np.uint8
        u_new = k_small.fx * point[0] / point[2] + k_small.cx
        v_new = k_small.fy * point[1] / point[2] + k_small.cy
        u_meas, v_meas = centroid(small[..., 1], u_new, v_new, radius=8)
        errors.append(max(abs(u_meas - u_new), abs(v_meas - v_new)))
    assert max(errors) < 0.05, errors


def test_640x480_to_224x320_intrinsics_in_closed_form():
    k = Intrinsics(fx=520.0, fy=505.0, cx=331.7, cy=229.2)
    small, k2 = crop_resize(np.zeros((480, 640, 3), np.uint8), k, OUT_H, OUT_W)
    assert crop_to_aspect(480, 640, OUT_H, OUT_W) == (16, 0, 448, 640)
    assert small.shape == (224, 320, 3)
    assert (k2.fx, k2.fy) == pytest.approx((260.0, 252.5))
    assert k2.cx == pytest.approx((331.7 + 0.5) * 0.5 - 0.5)
    assert k2.cy == pytest.approx((229.2 - 16 + 0.5) * 0.5 - 0.5)


@pytest.mark.parametrize(
    ("size", "expected"),
    [
        ((480, 640), (16, 0, 448, 640)),
        ((720, 1280), (0, 125, 720, 1029)),  # 720 * 320 / 224 = 1028.57
        ((224, 320), (0, 0, 224, 320)),
        ((1000, 100), (465, 0, 70, 100)),
    ],
)
def test_crop_to_aspect_is_centred(size, expected):
    assert crop_to_aspect(*size, OUT_H, OUT_W) == expected


def test_crop_to_aspect_rejects_empty_sizes():
    with pytest.raises(ValueError, match=r"image size must be positive integers, got height=0, width=640"):
        crop_to_aspect(0, 640, OUT_H, OUT_W)


def test_same_size_input_is_passed_through():
    rgb = np.random.default_rng(0).integers(0, 256, (224, 320, 3), dtype=np.uint8)
    k = Intrinsics(200.0, 210.0, 160.2, 111.9)
    out, k2 = crop_resize(rgb, k, OUT_H, OUT_W)
    np.testing.assert_array_equal(out, rgb)
    assert k2 == k


def test_normalize_matches_the_formula_and_layout():
    rgb = np.random.default_rng(1).integers(0, 256, (6, 10, 3), dtype=np.uint8)
    mean, std = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
    out = normalize(rgb, mean, std)
    assert out.shape == (1, 3, 6, 10) and out.dtype == np.float32 and out.flags.c_contiguous
    expected = ((rgb / 255.0 - np.array(mean)) / np.array(std)).transpose(2, 0, 1)[None]
    np.testing.assert_allclose(out, expected, atol=2e-6)
    assert out[0, 0, 2, 3] == pytest.approx((rgb[2, 3, 0] / 255.0 - 0.485) / 0.229, abs=2e-6)


def test_normalize_rejects_bad_arguments():
    rgb = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(ValueError, match=r"mean and std need 3 values each with std > 0"):
        normalize(rgb, (0.5, 0.5, 0.5), (0.2, 0.0, 0.2))
    with pytest.raises(ValueError, match=r"normalize needs an \(H, W, 3\) RGB image, got shape \(4, 4\)"):
        normalize(rgb[..., 0], (0.5,) * 3, (0.2,) * 3)
