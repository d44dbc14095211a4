"""Decoding sensor_msgs/Image and CompressedImage (rclpy-style and rosbags-style messages)."""

from __future__ import annotations

import array
import types

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from blur_imu_ros import decoding
from blur_imu_ros.decoding import (
    SUPPORTED_ENCODINGS,
    CompressedHeader,
    ImageDecodeError,
    ImageTooLargeError,
    decode_compressed,
    decode_image,
    encode_image,
    read_compressed_header,
)

LOSSLESS = ("rgb8", "bgr8", "rgba8", "bgra8")
GRAY = ("mono8", "mono16")
BAYER = ("bayer_rggb8", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8")
YUV = ("yuv422", "yuv422_yuy2", "uyvy", "yuyv")


def smooth_image(height: int = 48, width: int = 64) -> np.ndarray:
    """A smooth colour image (no edges), so demosaicing and chroma subsampling lose little."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    channels = [128 + 100 * np.sin(x / 9.0), 128 + 100 * np.cos(y / 7.0), 128 + 80 * np.sin((x + y) / 11.0)]
    return np.stack(channels, axis=-1).round().astype(np.uint8)


def rclpy_style(fields: dict) -> types.SimpleNamespace:
    """An rclpy-like message: data as array.array('B')."""
    return types.SimpleNamespace(**{**fields, "data": array.array("B", fields["data"])})


def luma(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def test_every_listed_encoding_is_tested():
    assert set(SUPPORTED_ENCODINGS) == set(LOSSLESS + GRAY + BAYER + YUV)


@pytest.mark.parametrize("padding", [0, 13])
@pytest.mark.parametrize("encoding", LOSSLESS)
def test_colour_encodings_round_trip_exactly(encoding, padding):
    rgb = smooth_image()
    fields = encode_image(rgb, encoding, step_padding=padding)
    assert fields["step"] == 64 * len(encoding[:-1]) + padding
    out = decode_image(rclpy_style(fields))
    assert out.shape == (48, 64, 3) and out.dtype == np.uint8
    assert out.flags.c_contiguous and out.flags.writeable
    np.testing.assert_array_equal(out, rgb)


@pytest.mark.parametrize("bigendian", [False, True])
@pytest.mark.parametrize("padding", [0, 6])
@pytest.mark.parametrize("encoding", GRAY)
def test_gray_encodings_decode_to_equal_channels_of_the_luma(encoding, padding, bigendian):
    rgb = smooth_image()
    out = decode_image(rclpy_style(encode_image(rgb, encoding, step_padding=padding, bigendian=bigendian)))
    for c in range(3):
        np.testing.assert_array_equal(out[..., c], luma(rgb))


@pytest.mark.parametrize("bigendian", [0, 1])
def test_mono16_byte_order_and_scaling_to_8_bit(bigendian):
    values = np.array([[0x0000, 0x00FF, 0x0100, 0x12AB], [0x8000, 0xFEFF, 0xFF00, 0xFFFF]], dtype=np.uint16)
    data = values.astype(">u2" if bigendian else "<u2").tobytes()
    padded = b"".join(data[r * 8 : (r + 1) * 8] + b"\xee\xee" for r in range(2))  # 2 padding bytes per row
    msg = types.SimpleNamespace(height=2, width=4, encoding="mono16", is_bigendian=bigendian, step=10, data=padded)
    out = decode_image(msg)
    np.testing.assert_array_equal(out[..., 0], [[0, 0, 1, 0x12], [0x80, 0xFE, 0xFF, 0xFF]])
    np.testing.assert_array_equal(out[..., 2], out[..., 0])


@pytest.mark.parametrize("padding", [0, 5])
@pytest.mark.parametrize("encoding", BAYER)
def test_bayer_patterns_demosaic_within_2_levels_away_from_the_border(encoding, padding):
    rgb = smooth_image()
    out = decode_image(rclpy_style(encode_image(rgb, encoding, step_padding=padding))).astype(int)
    err = np.abs(out - rgb)
    assert err[2:-2, 2:-2].max() <= 2  # the demosaic interpolates; a wrong pattern gives errors of ~100
    assert err.mean() < 1.0


def test_bayer_pattern_names_match_the_colour_filter_layout():
    """A pure red scene: only the 'r' sites of the 2x2 tile are bright."""
    red = np.zeros((8, 8, 3), np.uint8)
    red[..., 0] = 200
    for encoding, red_site in (
        ("bayer_rggb8", (0, 0)),
        ("bayer_bggr8", (1, 1)),
        ("bayer_gbrg8", (1, 0)),
        ("bayer_grbg8", (0, 1)),
    ):
        raw = np.frombuffer(encode_image(red, encoding)["data"], np.uint8).reshape(8, 8)
        assert raw[red_site] == 200 and raw.sum() == 200 * 16
        out = decode_image(
            types.SimpleNamespace(height=8, width=8, encoding=encoding, is_bigendian=0, step=8, data=raw.tobytes())
        )
        assert out[2:-2, 2:-2, 0].min() == 200 and out[2:-2, 2:-2, 1:].max() == 0


@pytest.mark.parametrize("padding", [0, 4])
@pytest.mark.parametrize("encoding", YUV)
def test_yuv422_round_trips_within_8_levels(encoding, padding):
    rgb = smooth_image()
    out = decode_image(rclpy_style(encode_image(rgb, encoding, step_padding=padding))).astype(int)
    err = np.abs(out - rgb)
    assert err.max() <= 8  # 4:2:2 chroma subsampling + BT.601 limited-range quantisation
    assert err.mean() < 2.5


@pytest.mark.parametrize(
    ("encoding", "macro_pixel"),
    [("yuv422", [128, 16, 128, 235]), ("yuv422_yuy2", [16, 128, 235, 128])],  # U Y0 V Y1 / Y0 U Y1 V
)
def test_yuv422_byte_order(encoding, macro_pixel):
    """Black then white pixel (BT.601 limited range: Y 16 = black, 235 = white)."""
    msg = types.SimpleNamespace(height=1, width=2, encoding=encoding, is_bigendian=0, step=4, data=bytes(macro_pixel))
    np.testing.assert_array_equal(decode_image(msg), [[[0, 0, 0], [255, 255, 255]]])


def test_rosbags_message_with_numpy_data_and_padding():
    typestore = get_typestore(Stores.ROS2_JAZZY)
    image_t = typestore.types["sensor_msgs/msg/Image"]
    header_t = typestore.types["std_msgs/msg/Header"]
    time_t = typestore.types["builtin_interfaces/msg/Time"]
    rgb = smooth_image(30, 40)
    for encoding in ("bgr8", "rgb8", "mono16", "bayer_grbg8", "yuv422"):
        fields = encode_image(rgb, encoding, step_padding=8, bigendian=True)
        data = np.frombuffer(fields.pop("data"), np.uint8)  # read-only, as rosbags' deserialised views are
        msg = image_t(header=header_t(stamp=time_t(sec=1, nanosec=2), frame_id="cam"), data=data, **fields)
        out = decode_image(msg)
        assert out.shape == (30, 40, 3) and out.flags.writeable and out.flags.c_contiguous
        assert not np.shares_memory(out, data)
        reference = decode_image(rclpy_style({**fields, "data": data.tobytes()}))
        np.testing.assert_array_equal(out, reference)


def test_bytes_data_gives_a_writable_copy():
    fields = encode_image(smooth_image(), "rgb8")
    out = decode_image(types.SimpleNamespace(**fields))  # data is immutable bytes
    out[0, 0] = 0
    assert out.flags.writeable


def test_unsupported_encoding_lists_the_supported_ones():
    msg = types.SimpleNamespace(height=2, width=2, encoding="32FC1", is_bigendian=0, step=8, data=bytes(16))
    with pytest.raises(ImageDecodeError, match=r"unsupported image encoding '32FC1'; supported: rgb8, bgr8, .*yuv422"):
        decode_image(msg)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        (
            {"height": 4, "width": 6, "step": 18, "data": bytes(71)},
            r"image data has 71 bytes but height\*step = 4\*18 = 72 \(rgb8, width=6\); the buffer is truncated",
        ),
        (
            {"height": 4, "width": 6, "step": 18, "data": bytes(90)},
            r"image data has 90 bytes but height\*step = 4\*18 = 72",
        ),
        (
            {"height": 4, "width": 6, "step": 12, "data": bytes(48)},
            r"step=12 is smaller than width\*bytes_per_pixel=6\*3=18 for rgb8; set step to the row length",
        ),
        ({"height": 0, "width": 6, "step": 18, "data": b""}, r"image is empty \(height=0, width=6\)"),
    ],
)
def test_inconsistent_buffers_raise_a_clear_error(fields, message):
    msg = types.SimpleNamespace(encoding="rgb8", is_bigendian=0, **fields)
    with pytest.raises(ImageDecodeError, match=message):
        decode_image(msg)


def test_odd_width_yuv422_is_rejected():
    msg = types.SimpleNamespace(height=2, width=3, encoding="yuv422", is_bigendian=0, step=6, data=bytes(12))
    with pytest.raises(ImageDecodeError, match=r"yuv422 packs pixel pairs, so width must be even, got width=3"):
        decode_image(msg)


@pytest.mark.parametrize("fmt", ["jpeg", "rgb8; jpeg compressed bgr8", "png", "bgr8; png compressed bgr8", ""])
def test_compressed_jpeg_and_png(fmt):
    rgb = smooth_image()
    ext = ".png" if "png" in fmt else ".jpg"
    ok, encoded = cv2.imencode(ext, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    msg = types.SimpleNamespace(format=fmt, data=array.array("B", encoded.tobytes()))
    out = decode_compressed(msg)
    assert out.shape == (48, 64, 3) and out.flags.writeable and out.flags.c_contiguous
    err = np.abs(out.astype(int) - rgb)
    if ext == ".png":
        assert err.max() == 0
    else:
        assert err.mean() < 2.0  # lossy, but channels in the right order (swapped R/B would give ~50)


def test_compressed_errors():
    with pytest.raises(ImageDecodeError, match=r"unsupported CompressedImage format 'tiff'; supported: jpeg, png"):
        decode_compressed(types.SimpleNamespace(format="tiff", data=b"II*\x00"))
    with pytest.raises(ImageDecodeError, match=r"could not decode 9 bytes of CompressedImage format 'jpeg' as jpeg"):
        decode_compressed(types.SimpleNamespace(format="jpeg", data=b"not jpeg!"))
    with pytest.raises(ImageDecodeError, match=r"has no data"):
        decode_compressed(types.SimpleNamespace(format="png", data=np.zeros(0, np.uint8)))
    with pytest.raises(ImageDecodeError, match=r"compressedDepth stream"):
        decode_compressed(types.SimpleNamespace(format="16UC1; compressedDepth png", data=b"x"))


# ------------------------------------------------ compressed headers, read before any pixel is decoded
def _encoded(ext: str, height: int = 48, width: int = 64) -> bytes:
    ok, data = cv2.imencode(ext, cv2.cvtColor(smooth_image(height, width), cv2.COLOR_RGB2BGR))
    assert ok
    return data.tobytes()


def _with_jpeg_size(jpeg: bytes, width: int, height: int) -> bytes:
    """The jpeg with its start-of-frame segment rewritten to announce width x height."""
    sof = jpeg.index(b"\xff\xc0")
    return jpeg[: sof + 5] + height.to_bytes(2, "big") + width.to_bytes(2, "big") + jpeg[sof + 9 :]


def _with_png_size(png: bytes, width: int, height: int) -> bytes:
    """The png with its IHDR rewritten to announce width x height (and a valid CRC)."""
    import zlib

    ihdr = b"IHDR" + width.to_bytes(4, "big") + height.to_bytes(4, "big") + png[24:29]
    return png[:12] + ihdr + zlib.crc32(ihdr).to_bytes(4, "big") + png[33:]


@pytest.mark.parametrize(("ext", "kind"), [(".jpg", "jpeg"), (".png", "png")])
@pytest.mark.parametrize("size", [(48, 64), (7, 3), (480, 640)])
def test_compressed_header_gives_the_size_without_decoding(ext, kind, size):
    header = read_compressed_header(_encoded(ext, *size))
    assert (header.kind, header.height, header.width) == (kind, *size)


def test_progressive_jpeg_header():
    rgb = smooth_image()
    ok, data = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert ok and read_compressed_header(data.tobytes()) == CompressedHeader("jpeg", 64, 48)


@pytest.mark.parametrize("ext", [".jpg", ".png"])
def test_an_oversized_header_is_rejected_before_decoding(ext, monkeypatch):
    """A 20000x20000 image announced by its header: rejected from the header, the decoder never runs."""
    data = _encoded(ext)
    data = _with_jpeg_size(data, 20000, 20000) if ext == ".jpg" else _with_png_size(data, 20000, 20000)
    monkeypatch.setattr(decoding.cv2, "imdecode", lambda *a: pytest.fail("decoded before the size check"))
    with pytest.raises(
        ImageTooLargeError,
        match=r"20000x20000 = 400000000 pixels \(from its header\) exceeds "
        r"max_image_pixels=16777216",
    ) as err:
        decode_compressed(types.SimpleNamespace(format="", data=data), max_pixels=4096 * 4096)
    assert err.value.header.width == 20000


@pytest.mark.parametrize("ext", [".jpg", ".png"])
@pytest.mark.parametrize("damage", ["truncated", "cut_end", "flipped"])
def test_truncated_or_damaged_streams_fail_before_the_decoder_prints_anything(ext, damage, capfd):
    data = bytearray(_encoded(ext))
    if damage == "truncated":
        data = data[: len(data) // 2]
    elif damage == "cut_end":
        data = data[:-3]
    else:
        data[len(data) // 2] ^= 0x55
    msg = types.SimpleNamespace(format="", data=bytes(data))
    if ext == ".jpg" and damage == "flipped":  # jpeg has no checksum: a flipped bit decodes (to wrong pixels)
        assert decode_compressed(msg).shape == (48, 64, 3)
        return
    with pytest.raises(ImageDecodeError, match=r"truncated|corrupt") as err:
        decode_compressed(msg)
    assert str(err.value).startswith(f"could not decode {len(data)} bytes")
    printed = capfd.readouterr()
    assert "libpng" not in printed.err + printed.out and "grfmt" not in printed.err + printed.out


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\x0dIHDR", "ends before its IHDR"),
        (b"\xff\xd8\xff\xda\x00\x08" + bytes(6) + b"\xff\xd9", "scan starts before any start-of-frame"),
        (b"\xff\xd8\xff\xe0\xff\xff", "runs past the end"),
        (b"\xff\xd8\x00\x00\x00\x00", "no marker at byte 2"),
        (b"GIF89a\x01\x00", "neither a jpeg nor a png signature"),
    ],
)
def test_malformed_headers_name_the_problem(data, message):
    with pytest.raises(ImageDecodeError, match=message):
        read_compressed_header(data)


def test_zero_size_headers_are_rejected():
    with pytest.raises(ImageDecodeError, match="header gives a 0x48 image"):
        read_compressed_header(_with_png_size(_encoded(".png"), 0, 48))
    with pytest.raises(ImageDecodeError, match="header gives a 64x0 image"):
        read_compressed_header(_with_jpeg_size(_encoded(".jpg"), 64, 0))
