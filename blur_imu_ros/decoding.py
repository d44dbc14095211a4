"""Decode sensor_msgs/Image and sensor_msgs/CompressedImage into RGB uint8 arrays (and encode back).

Works on rclpy messages (``data`` is an ``array.array('B')`` or ``bytes``) and on rosbags messages
(``data`` is a numpy uint8 array) alike: only the fields height, width, encoding, is_bigendian, step
and data (Image) or format and data (CompressedImage) are read.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from rosbags.image import image_to_cvimage


class ImageDecodeError(ValueError):
    """An image message that cannot be decoded; the message says what to fix."""


@dataclass(frozen=True)
class _Layout:
    """Memory layout of one encoding: bytes per pixel and channels of the unpacked array."""

    bytes_per_pixel: int
    channels: int
    even_width: bool = False  # 4:2:2 chroma subsampling packs two pixels into one macro-pixel


_LAYOUTS: dict[str, _Layout] = {
    "rgb8": _Layout(3, 3),
    "bgr8": _Layout(3, 3),
    "rgba8": _Layout(4, 4),
    "bgra8": _Layout(4, 4),
    "mono8": _Layout(1, 1),
    "mono16": _Layout(2, 1),
    "bayer_rggb8": _Layout(1, 1),
    "bayer_bggr8": _Layout(1, 1),
    "bayer_gbrg8": _Layout(1, 1),
    "bayer_grbg8": _Layout(1, 1),
    "yuv422": _Layout(2, 2, even_width=True),  # UYVY
    "yuv422_yuy2": _Layout(2, 2, even_width=True),  # YUYV
    "uyvy": _Layout(2, 2, even_width=True),  # alias of yuv422 in sensor_msgs/image_encodings.hpp
    "yuyv": _Layout(2, 2, even_width=True),  # alias of yuv422_yuy2
}

SUPPORTED_ENCODINGS: tuple[str, ...] = tuple(_LAYOUTS)
"""sensor_msgs/Image encodings that :func:`decode_image` accepts."""

# Depth images (REP 118): 16-bit unsigned millimetres, or 32-bit float metres.
_DEPTH_LAYOUTS: dict[str, _Layout] = {"16UC1": _Layout(2, 1), "mono16": _Layout(2, 1), "32FC1": _Layout(4, 1)}
SUPPORTED_DEPTH_ENCODINGS: tuple[str, ...] = tuple(_DEPTH_LAYOUTS)

SUPPORTED_COMPRESSED_FORMATS: tuple[str, ...] = ("jpeg", "png")

_FROM_RGB = {
    "bgr8": cv2.COLOR_RGB2BGR,
    "rgba8": cv2.COLOR_RGB2RGBA,
    "bgra8": cv2.COLOR_RGB2BGRA,
    "mono8": cv2.COLOR_RGB2GRAY,
}
_IMREAD_RGB = getattr(cv2, "IMREAD_COLOR_RGB", None)


def _as_uint8(data: Any) -> np.ndarray:
    """A flat uint8 view of a message's data (numpy array, array.array, bytes, memoryview), copied only if needed."""
    if isinstance(data, np.ndarray):
        flat = data.reshape(-1)
        return flat if flat.dtype == np.uint8 else flat.view(np.uint8)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError:  # e.g. a list of ints set by hand
        return np.asarray(data, dtype=np.uint8).reshape(-1)


def _rows(msg: Any, layouts: dict[str, _Layout] = _LAYOUTS) -> tuple[np.ndarray, str]:
    """Validate an Image message and return its pixel rows (height, width * bytes_per_pixel) with padding removed."""
    encoding = str(msg.encoding)
    layout = layouts.get(encoding)
    if layout is None:
        raise ImageDecodeError(
            f"unsupported image encoding {encoding!r}; supported: {', '.join(layouts)}. "
            "Convert the stream (e.g. with image_proc) or publish one of these encodings"
        )
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise ImageDecodeError(f"image is empty (height={height}, width={width}); the camera driver sent no pixels")
    if layout.even_width and width % 2:
        raise ImageDecodeError(f"{encoding} packs pixel pairs, so width must be even, got width={width}")
    row_bytes = width * layout.bytes_per_pixel
    if step < row_bytes:
        raise ImageDecodeError(
            f"step={step} is smaller than width*bytes_per_pixel={width}*{layout.bytes_per_pixel}={row_bytes} "
            f"for {encoding}; set step to the row length in bytes (>= {row_bytes})"
        )
    flat = _as_uint8(msg.data)
    if flat.size != height * step:
        raise ImageDecodeError(
            f"image data has {flat.size} bytes but height*step = {height}*{step} = {height * step} "
            f"({encoding}, width={width}); the buffer is truncated or step/height are wrong"
        )
    return flat.reshape(height, step)[:, :row_bytes], encoding


def decode_image(msg: Any) -> np.ndarray:
    """Decode a sensor_msgs/Image into a contiguous, writable (H, W, 3) uint8 RGB array.

    mono16 is scaled to 8 bit by dropping the low byte (value // 256); bayer patterns are demosaiced
    bilinearly by OpenCV; yuv422 is UYVY and yuv422_yuy2 is YUYV (BT.601, as OpenCV).
    """
    rows, encoding = _rows(msg)
    height, width = rows.shape[0], int(msg.width)
    if encoding == "mono16":
        dtype = np.dtype(">u2" if msg.is_bigendian else "<u2")
        gray = rows.view(dtype) >> 8  # allocates native-order uint16; no copy of the input before
        return cv2.cvtColor(gray.astype(np.uint8), cv2.COLOR_GRAY2RGB)
    if encoding == "rgb8":
        return np.array(rows.reshape(height, width, 3), dtype=np.uint8, order="C", copy=True)
    # rosbags-image picks the OpenCV conversion (bayer pattern, YUV order) but ignores step padding:
    # hand it unpadded rows (a view when there is no padding, one copy otherwise). Byte order is moot for 8-bit data.
    unpadded = _Unpadded(height, width, encoding, 0, np.ascontiguousarray(rows).reshape(-1))
    # rosbags-image reads only the Image fields that _Unpadded has; its annotation names the message class
    return np.ascontiguousarray(image_to_cvimage(unpadded, "rgb8"))  # type: ignore[arg-type]


def decode_depth(msg: Any) -> np.ndarray:
    """Decode a depth sensor_msgs/Image (16UC1 / mono16 in millimetres, 32FC1 in metres) into (H, W) float32
    metres; pixels without a measurement (0, NaN, Inf, negative) become NaN."""
    rows, encoding = _rows(msg, _DEPTH_LAYOUTS)
    height, width = rows.shape[0], int(msg.width)
    big = bool(msg.is_bigendian)
    if encoding == "32FC1":
        depth = np.ascontiguousarray(rows).view(">f4" if big else "<f4").reshape(height, width).astype(np.float32)
    else:
        mm = np.ascontiguousarray(rows).view(">u2" if big else "<u2").reshape(height, width)
        depth = mm.astype(np.float32) * np.float32(1e-3)
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(depth) & (depth > 0), depth, np.float32(np.nan)).astype(np.float32)


@dataclass(frozen=True)
class _Unpadded:
    """The Image fields rosbags-image reads, for a buffer without row padding."""

    height: int
    width: int
    encoding: str
    is_bigendian: int
    data: np.ndarray


def _compression(fmt: str) -> str | None:
    """The compression named in a CompressedImage format string, e.g. 'rgb8; jpeg compressed bgr8' -> 'jpeg'."""
    lowered = fmt.lower()
    if "compresseddepth" in lowered:
        raise ImageDecodeError(
            f"CompressedImage format {fmt!r} is a compressedDepth stream (a depth image), not a camera image; "
            "subscribe to the colour image topic"
        )
    tokens = lowered.replace(";", " ").split()
    if not tokens:
        return None  # unspecified: let the decoder recognise the data by its magic bytes
    for token in tokens:
        if token in ("jpeg", "jpg"):
            return "jpeg"
        if token == "png":
            return "png"
    raise ImageDecodeError(
        f"unsupported CompressedImage format {fmt!r}; supported: {', '.join(SUPPORTED_COMPRESSED_FORMATS)} "
        "(e.g. 'jpeg', 'rgb8; jpeg compressed bgr8')"
    )


@dataclass(frozen=True)
class CompressedHeader:
    """What the header of a jpeg or png stream says, read without decoding any pixel."""

    kind: str  # "jpeg" or "png"
    width: int  # px
    height: int  # px


class ImageTooLargeError(ImageDecodeError):
    """A compressed image whose header announces more pixels than allowed; nothing was decoded."""

    def __init__(self, header: CompressedHeader, max_pixels: int) -> None:
        pixels = header.width * header.height
        super().__init__(
            f"{header.kind} image of {header.width}x{header.height} = {pixels} pixels (from its header) exceeds "
            f"max_image_pixels={max_pixels}; lower the camera resolution (or binning) or raise max_image_pixels"
        )
        self.header = header


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOI = b"\xff\xd8"
# start-of-frame markers (baseline, extended, progressive, lossless; Huffman and arithmetic), not DHT/JPG/DAC
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_JPEG_STANDALONE = frozenset(range(0xD0, 0xD8)) | {0x01}  # RSTn and TEM carry no length


def _png_header(data: bytes) -> CompressedHeader:
    """Size from IHDR after walking every chunk to IEND with its CRC: a truncated or damaged png fails here,
    before libpng would print an error line for it."""
    if len(data) < 33 or data[12:16] != b"IHDR":
        raise ImageDecodeError("png stream ends before its IHDR header (truncated)")
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if width == 0 or height == 0:
        raise ImageDecodeError(f"png header gives a {width}x{height} image")
    view = memoryview(data)
    pos = 8
    while True:
        if pos + 12 > len(data):
            raise ImageDecodeError(f"png stream ends at byte {len(data)} in a chunk header, before IEND (truncated)")
        length = int.from_bytes(data[pos : pos + 4], "big")
        end = pos + 12 + length
        if end > len(data):
            raise ImageDecodeError(
                f"png chunk {data[pos + 4 : pos + 8]!r} at byte {pos} runs past the end of the "
                f"{len(data)} bytes (truncated)"
            )
        if zlib.crc32(view[pos + 4 : end - 4]) != int.from_bytes(data[end - 4 : end], "big"):
            raise ImageDecodeError(f"png chunk {data[pos + 4 : pos + 8]!r} at byte {pos} fails its CRC (corrupt data)")
        if data[pos + 4 : pos + 8] == b"IEND":
            return CompressedHeader("png", width, height)
        pos = end


def _jpeg_header(data: bytes) -> CompressedHeader:
    """Size from the first start-of-frame segment; the stream must end its scan with an EOI marker."""
    pos = 2
    size: tuple[int, int] | None = None
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            raise ImageDecodeError(f"jpeg stream has no marker at byte {pos} (corrupt data)")
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _JPEG_STANDALONE:
            pos += 2
            continue
        length = int.from_bytes(data[pos + 2 : pos + 4], "big")
        if length < 2 or pos + 2 + length > len(data):
            raise ImageDecodeError(
                f"jpeg segment 0xFF{marker:02X} at byte {pos} runs past the end of the {len(data)} bytes (truncated)"
            )
        if marker in _JPEG_SOF and size is None:
            if length < 8:
                raise ImageDecodeError(f"jpeg start-of-frame segment at byte {pos} is too short (corrupt data)")
            size = (int.from_bytes(data[pos + 7 : pos + 9], "big"), int.from_bytes(data[pos + 5 : pos + 7], "big"))
        if marker == 0xDA:  # start of scan: entropy-coded data follows, in which 0xFF is always stuffed
            if size is None:
                raise ImageDecodeError("jpeg scan starts before any start-of-frame header (corrupt data)")
            if data.rfind(b"\xff\xd9", pos) < 0:
                raise ImageDecodeError(f"jpeg stream of {len(data)} bytes has no end-of-image marker (truncated)")
            width, height = size
            if width == 0 or height == 0:
                raise ImageDecodeError(
                    f"jpeg header gives a {width}x{height} image (a height set later by a DNL marker is not supported)"
                )
            return CompressedHeader("jpeg", width, height)
        pos += 2 + length
    raise ImageDecodeError(f"jpeg stream of {len(data)} bytes ends before its first scan (truncated)")


def read_compressed_header(data: Any) -> CompressedHeader:
    """Kind and size (px) of a jpeg or png stream from its headers alone; ImageDecodeError when it is not one,
    or is visibly truncated or damaged (png: chunk lengths and CRCs; jpeg: segment lengths and the EOI marker)."""
    raw = bytes(_as_uint8(data))
    if raw.startswith(_PNG_SIGNATURE):
        return _png_header(raw)
    if raw.startswith(_JPEG_SOI):
        return _jpeg_header(raw)
    raise ImageDecodeError(f"the data starts with {raw[:8]!r}, neither a jpeg nor a png signature")


def decode_compressed(msg: Any, max_pixels: int | None = None) -> np.ndarray:
    """Decode a sensor_msgs/CompressedImage (jpeg or png) into a contiguous, writable (H, W, 3) uint8 RGB array.

    The size is read from the stream's header first: with ``max_pixels`` a larger image raises
    ImageTooLargeError before any memory is spent on its pixels.
    """
    fmt = str(getattr(msg, "format", ""))
    kind = _compression(fmt)
    flat = _as_uint8(msg.data)
    if flat.size == 0:
        raise ImageDecodeError(f"CompressedImage ({fmt!r}) has no data; the publisher sent an empty image")
    try:
        header = read_compressed_header(flat)
    except ImageDecodeError as exc:
        raise ImageDecodeError(
            f"could not decode {flat.size} bytes of CompressedImage format {fmt!r} as {kind or 'jpeg/png'}: {exc}; "
            "the data is corrupt or not jpeg/png"
        ) from None
    if max_pixels is not None and header.width * header.height > max_pixels:
        raise ImageTooLargeError(header, max_pixels)
    try:
        if _IMREAD_RGB is not None:
            rgb = cv2.imdecode(flat, _IMREAD_RGB)
        else:
            bgr = cv2.imdecode(flat, cv2.IMREAD_COLOR)
            rgb = None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    except cv2.error as exc:
        rgb, cause = None, str(exc).strip().splitlines()[-1]
    else:
        cause = "the decoder gave no image"
    if rgb is None:
        raise ImageDecodeError(
            f"could not decode {flat.size} bytes of CompressedImage format {fmt!r} as {header.kind}: {cause}; "
            "the data is corrupt"
        )
    return np.ascontiguousarray(rgb)


def _mosaic(rgb: np.ndarray, pattern: str) -> np.ndarray:
    """Sample an RGB image on a Bayer colour-filter array; pattern like 'rggb' lists the 2x2 tile row by row."""
    channel = {"r": 0, "g": 1, "b": 2}
    out = np.empty(rgb.shape[:2], dtype=np.uint8)
    for k, colour in enumerate(pattern):
        dy, dx = divmod(k, 2)
        out[dy::2, dx::2] = rgb[dy::2, dx::2, channel[colour]]
    return out


def _to_encoding(rgb: np.ndarray, encoding: str, bigendian: bool) -> np.ndarray:
    """RGB pixels as the (H, W * bytes_per_pixel) uint8 rows of `encoding`."""
    height = rgb.shape[0]
    if encoding == "rgb8":
        pixels = rgb
    elif encoding == "mono16":
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.uint16) * np.uint16(257)
        pixels = gray.astype(">u2" if bigendian else "<u2").view(np.uint8)
    elif encoding.startswith("bayer_"):
        pixels = _mosaic(rgb, encoding[len("bayer_") : -1])
    elif encoding in ("yuv422", "uyvy"):
        pixels = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_UYVY)
    elif encoding in ("yuv422_yuy2", "yuyv"):
        pixels = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_YUYV)
    else:
        pixels = cv2.cvtColor(rgb, _FROM_RGB[encoding])
    return np.ascontiguousarray(pixels, dtype=np.uint8).reshape(height, -1)


def encode_image(rgb: np.ndarray, encoding: str, *, step_padding: int = 0, bigendian: bool = False) -> dict[str, Any]:
    """Encode an (H, W, 3) uint8 RGB image as the fields of a sensor_msgs/Image (the inverse of decode_image).

    Returns a dict with height, width, encoding, is_bigendian, step and data (bytes); each row is followed by
    `step_padding` zero bytes. `bigendian` sets the byte order of mono16 (and the is_bigendian flag).
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or rgb.size == 0:
        raise ImageDecodeError(f"encode_image needs a non-empty (H, W, 3) uint8 RGB array, got {rgb.shape} {rgb.dtype}")
    layout = _LAYOUTS.get(encoding)
    if layout is None:
        raise ImageDecodeError(f"unsupported image encoding {encoding!r}; supported: {', '.join(SUPPORTED_ENCODINGS)}")
    if step_padding < 0:
        raise ImageDecodeError(f"step_padding must be >= 0, got {step_padding}")
    height, width = rgb.shape[:2]
    if layout.even_width and width % 2:
        raise ImageDecodeError(f"{encoding} packs pixel pairs, so the width must be even, got {width}")
    rows = _to_encoding(np.ascontiguousarray(rgb), encoding, bigendian)
    if step_padding:
        rows = np.concatenate([rows, np.zeros((height, step_padding), dtype=np.uint8)], axis=1)
    return {
        "height": height,
        "width": width,
        "encoding": encoding,
        "is_bigendian": int(bool(bigendian)),
        "step": rows.shape[1],
        "data": rows.tobytes(),
    }
