"""Property-based fuzzing of the node's ROS-free intake (Hypothesis).

Random raw images (encodings, sizes, steps, byte lengths), compressed payloads (valid, truncated, corrupted,
with rewritten headers), camera_info values (NaN, Inf, zero, negative, other sizes and lengths, distortion
models), stamp sequences (repeats, small and large steps either way, second wraps) and run-time parameter
sets, through :class:`~blur_imu_ros.intake.Intake` and the pipeline behind it. Properties: nothing but a
named InputError leaves the intake; every accepted frame ends as an estimate or a failure with a named
reason; every estimate is finite and no numeric warning is raised; a refused parameter set names a
parameter it changed.

`make test` runs a small deterministic profile; BLUR_IMU_FUZZ_EXAMPLES=N (e.g. 5000) runs N random examples
per property for soak runs.
"""

from __future__ import annotations

import math
import os
import warnings
import zlib
from types import SimpleNamespace

import cv2
import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from intake_harness import SyncRun, compressed_msg, header, info_msg
from node_harness import KnownMotionModel, texture

from blur_imu_ros.decoding import SUPPORTED_ENCODINGS, encode_image
from blur_imu_ros.parameters import PARAMETERS, READ_ONLY, SPECS

SOAK_EXAMPLES = int(os.environ.get("BLUR_IMU_FUZZ_EXAMPLES", "0"))
FUZZ = settings(
    max_examples=SOAK_EXAMPLES or 300,
    derandomize=not SOAK_EXAMPLES,  # make test: the same examples on every run; soak runs explore
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
T0_NS = 1_700_000_000 * 10**9

# ------------------------------------------------------------------ strategies
ENCODINGS = st.sampled_from([*SUPPORTED_ENCODINGS, "yuv420", "16UC1", "32FC1", "rgb16", "", "RGB8"])
FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, -0.0, -1.0, 1e-300, 1e300, 100.0, 63.5, 47.5]),
)


@st.composite
def raw_images(draw):
    """sensor_msgs/Image fields, from a real encoding of a texture or from arbitrary bytes and geometry."""
    encoding = draw(ENCODINGS)
    height, width = draw(st.integers(0, 40)), draw(st.integers(0, 56))
    fields = {"encoding": encoding, "height": height, "width": width, "is_bigendian": draw(st.integers(0, 1))}
    if encoding in SUPPORTED_ENCODINGS and height >= 1 and width >= 2 and draw(st.booleans()):
        width -= width % 2
        fields.update(
            encode_image(
                texture(draw(st.integers(0, 9)), (max(height, 8), max(width, 8))),
                encoding,
                step_padding=draw(st.integers(0, 7)),
            )
        )
        if draw(st.booleans()):  # the header lies about one field, or the buffer is cut or padded
            key = draw(st.sampled_from(["height", "width", "step"]))
            fields[key] = max(0, fields[key] + draw(st.integers(-3, 3)))
            cut = draw(st.integers(-5, 5))
            fields["data"] = fields["data"][:cut] if cut < 0 else fields["data"] + bytes(cut)
    else:
        fields["step"] = draw(st.integers(0, 300))
        fields["data"] = draw(st.binary(max_size=2000))
    if draw(st.integers(0, 9)) == 0:  # announces a huge image over a tiny buffer
        fields["height"], fields["width"] = draw(st.integers(5000, 70000)), draw(st.integers(5000, 70000))
    return fields


def _set_size(data: bytes, kind: str, width: int, height: int) -> bytes:
    if kind == "png":
        ihdr = b"IHDR" + width.to_bytes(4, "big") + height.to_bytes(4, "big") + data[24:29]
        return data[:12] + ihdr + zlib.crc32(ihdr).to_bytes(4, "big") + data[33:]
    sof = data.find(b"\xff\xc0")
    width, height = min(width, 65535), min(height, 65535)  # 16-bit fields in jpeg
    return data if sof < 0 else data[: sof + 5] + height.to_bytes(2, "big") + width.to_bytes(2, "big") + data[sof + 9 :]


@st.composite
def compressed_payloads(draw):
    """(format, data): jpeg/png of a texture, then maybe truncated, corrupted, resized in the header or replaced."""
    fmt = draw(
        st.sampled_from(
            [
                "",
                "jpeg",
                "png",
                "rgb8; jpeg compressed bgr8",
                "bgr8; png compressed bgr8",
                "tiff",
                "16UC1; compressedDepth png",
                "JPEG",
                "; ;",
            ]
        )
    )
    kind = draw(st.sampled_from(["jpeg", "png"]))
    size = draw(
        st.one_of(st.tuples(st.integers(8, 48), st.integers(8, 64)), st.tuples(st.integers(1, 8), st.integers(1, 8)))
    )
    rgb = cv2.resize(texture(draw(st.integers(0, 9))), (size[1], size[0]), interpolation=cv2.INTER_AREA)
    ok, encoded = cv2.imencode(".jpg" if kind == "jpeg" else ".png", rgb)
    assert ok
    data = encoded.tobytes()
    damage = draw(st.sampled_from(["none", "truncate", "flip", "resize", "garbage", "empty"]))
    if damage == "truncate":
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif damage == "flip":
        buf = bytearray(data)
        for _ in range(draw(st.integers(1, 4))):
            buf[draw(st.integers(0, len(buf) - 1))] ^= draw(st.integers(1, 255))
        data = bytes(buf)
    elif damage == "resize":
        data = _set_size(data, kind, draw(st.integers(0, 70000)), draw(st.integers(0, 70000)))
    elif damage == "garbage":
        data = draw(st.sampled_from([b"", b"\xff\xd8", b"\x89PNG\r\n\x1a\n"])) + draw(st.binary(max_size=300))
    elif damage == "empty":
        data = b""
    return fmt, data


GOOD_K = [100.0, 0.0, 63.5, 0.0, 100.0, 47.5, 0.0, 0.0, 1.0]


@st.composite
def camera_infos(draw):
    """A camera_info: K of any values and length, or a good one of the test images' size with any distortion."""
    if draw(st.booleans()):
        k = draw(st.one_of(st.lists(FLOATS, min_size=9, max_size=9), st.lists(FLOATS, max_size=12)))
        width, height = draw(st.sampled_from([(0, 0), (128, 96), (64, 48), (640, 480)]))
    else:
        k, (width, height) = GOOD_K, (128, 96)
    d = draw(st.one_of(st.lists(FLOATS, max_size=14), st.lists(st.floats(-0.5, 0.5), min_size=4, max_size=8)))
    model = draw(st.sampled_from(["plumb_bob", "rational_polynomial", "equidistant", "", "fisheye", "unknown"]))
    return info_msg(k=k, width=width, height=height, distortion_model=model, d=d)


STAMP_STEPS_NS = st.one_of(
    st.sampled_from([0, 1, -1, 5_000_000, 33_000_000, -10_000_000, 10**9, -5 * 10**9, 3600 * 10**9]),
    st.integers(-2 * 10**9, 2 * 10**9),
)


def _value_for(spec, draw):
    """A value for a parameter: its default, one in range, out of range, of the wrong kind, or empty."""
    default = spec.default
    choices = [default]
    if spec.choices:
        choices += [*spec.choices, "sometimes"]
    if spec.limits is not None:
        lo, hi = spec.limits
        numbers = [lo, hi, (lo + hi) / 2, lo - 1, hi * 2, math.nan, math.inf]
        choices += [int(v) if isinstance(default, int) and math.isfinite(v) else v for v in numbers]
    if isinstance(default, list):
        choices += [[], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [1.0] * 9, [0.5] * 3, ["CUDAExecutionProvider"]]
    if isinstance(default, str) and not spec.choices:
        choices += ["", "x" * 300]
    return draw(st.sampled_from(choices))


@st.composite
def parameter_changes(draw):
    mutable = [s for s in PARAMETERS if s.name not in READ_ONLY]
    picked = draw(st.lists(st.sampled_from(mutable), min_size=1, max_size=4, unique_by=lambda s: s.name))
    return {spec.name: _value_for(spec, draw) for spec in picked}


EVENTS = st.one_of(
    st.tuples(st.just("raw"), raw_images(), STAMP_STEPS_NS),
    st.tuples(st.just("raw_ok"), st.integers(0, 9), st.integers(1, 60_000_000)),
    st.tuples(st.just("raw_ok"), st.integers(0, 9), STAMP_STEPS_NS),
    st.tuples(st.just("compressed"), compressed_payloads(), STAMP_STEPS_NS),
    st.tuples(st.just("camera_info"), camera_infos(), st.just(0)),
    st.tuples(st.just("parameters"), parameter_changes(), st.just(0)),
)


class _FuzzModel(KnownMotionModel):
    """The known-motion model, whose next outputs may be NaN, partly NaN, non-positive depth or a failure."""

    def __init__(self, outputs: list[str]) -> None:
        super().__init__()
        self.outputs = list(outputs)

    def run(self, image):
        flow, depth = super().run(image)
        kind = self.outputs.pop(0) if self.outputs else "exact"
        if kind == "nan":
            flow[:] = np.nan
        elif kind == "few":
            depth[:] = np.nan
            depth[0, :3] = 2.0
        elif kind == "zero_depth":
            depth[:] = 0.0
        elif kind == "raise":
            raise RuntimeError("onnxruntime: simulated failure")
        return flow, depth


MODEL_OUTPUTS = st.lists(st.sampled_from(["exact", "exact", "exact", "nan", "few", "zero_depth", "raise"]), max_size=12)


def _apply(run: SyncRun, changes: dict) -> None:
    """A run-time parameter change: accepted whole, or refused naming a parameter it changed."""
    refusal = run.set_parameters(changes)
    assert refusal is None or any(name in refusal for name in changes), (changes, refusal)


def _check_estimates(run: SyncRun) -> None:
    """Each accepted frame resolved once: an estimate, a failure with a reason, or (``frames`` estimator only)
    no registered neighbour to estimate from."""
    without = run.vimu.stats.frames_without_motion
    assert len(run.estimates) + without == run.accepted, (run.accepted, without, run.failed)
    unresolved = without - sum(run.failed.values())
    assert unresolved >= 0 and (unresolved == 0 or "frames" in run.estimators), (unresolved, run.estimators)
    for est in run.estimates:
        assert np.isfinite(est.angular_velocity).all() and np.isfinite(est.linear_velocity).all()
        assert np.isfinite(est.covariance).all() and np.isfinite(est.stamp)


# ------------------------------------------------------------------ properties
@FUZZ
@given(
    events=st.lists(EVENTS, min_size=1, max_size=14),
    outputs=MODEL_OUTPUTS,
    fallback=st.sampled_from([True, True, False]),
    pixels=st.sampled_from([4096 * 4096, 4096 * 4096, 20000, 64]),
)
def test_any_input_sequence_is_estimated_or_rejected_for_a_named_reason(events, outputs, fallback, pixels) -> None:
    params = {"max_image_pixels": pixels, **({"fx": 90.0, "fy": 90.0} if fallback else {})}
    run = SyncRun(model=_FuzzModel(outputs), params=params)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _play(run, events)
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)]  # no overflow, no NaN arithmetic
    _check_estimates(run)
    event(f"estimates: {'some' if run.estimates else 'none'}")
    for reason in {**run.rejected, **run.failed}:
        event(f"reason: {reason}")


def _play(run: SyncRun, events: list) -> None:
    stamp = T0_NS
    for kind, payload, step in events:
        stamp = max(0, stamp + step)
        if kind == "raw":
            run.send(run.intake.image, SimpleNamespace(header=header(stamp), **payload))
        elif kind == "raw_ok":
            fields = encode_image(texture(payload), "rgb8")
            run.send(run.intake.image, SimpleNamespace(header=header(stamp), **fields))
        elif kind == "compressed":
            fmt, data = payload
            run.send(run.intake.compressed, compressed_msg(data, stamp, fmt))
        elif kind == "camera_info":
            run.send(run.intake.camera_info, payload)
        else:
            _apply(run, payload)
    run.finish()


@FUZZ
@given(
    start_s=st.sampled_from([0, 1, 2**31 - 2, 2**32 - 3, 1_700_000_000]),
    steps=st.lists(STAMP_STEPS_NS, min_size=1, max_size=20),
)
def test_any_stamp_sequence_gives_one_estimate_per_accepted_frame(start_s, steps) -> None:
    run = SyncRun(params={"fx": 100.0, "fy": 100.0})
    stamp = start_s * 10**9
    for i, step in enumerate([0, *steps]):
        stamp = max(0, stamp + step)
        msg = SimpleNamespace(header=header(stamp), **encode_image(texture(i % 10), "rgb8"))
        reason = run.send(run.intake.image, msg)
        assert reason in (None, "stamp_repeated", "stamp_backwards")
    run.finish()
    _check_estimates(run)
    assert run.failed == {} and len(run.estimates) == run.accepted >= 1


@FUZZ
@given(changes=st.lists(parameter_changes(), min_size=1, max_size=5))
def test_run_time_parameter_sets_are_validated_whole_and_frames_keep_flowing(changes) -> None:
    run = SyncRun(params={"fx": 100.0, "fy": 100.0})
    for i, change in enumerate(changes):
        _apply(run, change)
        assert set(run.values) == set(SPECS)
        run.send(
            run.intake.image,
            SimpleNamespace(header=header(T0_NS + i * 40_000_000), **encode_image(texture(i % 10), "rgb8")),
        )
    run.finish()
    _check_estimates(run)
