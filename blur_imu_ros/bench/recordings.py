"""What the accuracy benchmark runs on: recorded bags and freshly rendered validation sequences.

A :class:`Recording` holds the frames as a :class:`~blur_imu_ros.synth.sequence.Sequence` (what
:func:`blur_imu_ros.training.validate.run_pipeline` consumes), the ground truth as
:class:`~blur_imu_ros.evaluation.GroundTruth` series, and whether the frames carry ground-truth flow and
depth for the oracle. A bag's images are the decoded messages; when the bag was made by
``blur-imu-synth`` (a sequence.yaml beside it) the recording is rendered again for the oracle's flow and
depth, and the bag's images replace the rendered ones (same frames, as recorded: JPEG, mono8 ...).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bagio import CAMERA_INFO_TYPES, IMAGE_TYPES, IMU_TYPES, TWIST_TYPES, BagError, InputBag, stamp_seconds
from ..decoding import decode_compressed, decode_image
from ..evaluation import GroundTruth, GroundTruthCollector, Series
from ..intrinsics import Intrinsics
from ..pipeline import PipelineConfig
from ..synth.render import SynthConfig
from ..synth.sequence import Frame, Sequence, render_sequence
from ..training.validate import PRESET_CYCLE
from ..undistort import parse_distortion

BENCH_FIRST_SEED = 800_000
"""Rendered benchmark sequences use seeds from here on: above the training sets' and blur-imu-validate's."""


@dataclass
class BagImage:
    """A frame read from a bag that cannot be re-rendered: the image only (no GT flow/depth)."""

    image: np.ndarray  # (H,W,3) uint8 RGB


@dataclass
class Recording:
    """Frames, ground truth and provenance of one benchmark source.

    sequence.frames[i].stamp_ns is frame i's header stamp (shutter opening); truth holds the camera's
    angular (rad/s) and linear (m/s) velocity in its optical frame; oracle: the samples carry GT flow_fw
    (2,H,W) px and depth (H,W) m of each exposure.
    """

    name: str
    sequence: Sequence
    truth: GroundTruth
    oracle: bool
    description: str

    @property
    def num_frames(self) -> int:
        return len(self.sequence.frames)

    @property
    def exposure_time(self) -> float:
        return self.sequence.exposure_time

    @property
    def mid_stamps(self) -> np.ndarray:
        """(N,) s, the middle of each frame's exposure, of its middle row with a rolling shutter (where every
        method's estimate is stamped)."""
        stamps = np.array([f.stamp_ns * 1e-9 for f in self.sequence.frames])  # shutter opening (load_bag checks it)
        middle = PipelineConfig(exposure_time=self.exposure_time, readout_time=self.sequence.readout_time)
        return stamps + middle.stamp_to_middle

    @property
    def images(self) -> list[np.ndarray]:
        return [f.sample.image for f in self.sequence.frames]


def rendered_truth(seq: Sequence) -> GroundTruth:
    """Ground truth series of a rendered sequence: velocities at mid-exposure."""
    stamps = np.array([f.mid_exposure_ns * 1e-9 for f in seq.frames])
    return GroundTruth(
        Series.from_samples(stamps, [f.sample.angular_velocity for f in seq.frames]),
        Series.from_samples(stamps, [f.sample.linear_velocity for f in seq.frames]),
    )


def rendered_recording(
    seed: int, preset: str, frames: int, height: int, width: int, exposure_time: float | None = None, fps: float = 30.0
) -> Recording:
    """A freshly rendered sequence (seed >= BENCH_FIRST_SEED keeps it out of every training set)."""
    if seed < BENCH_FIRST_SEED:
        raise ValueError(f"benchmark seeds start at {BENCH_FIRST_SEED} (lower ones may overlap training data)")
    seq = render_sequence(seed, SynthConfig(height=height, width=width), frames, fps, preset, exposure_time)
    return Recording(
        f"seed {seed} ({preset})",
        seq,
        rendered_truth(seq),
        True,
        f"rendered {width}x{height}, {frames} frames at {fps:g} Hz, preset {preset}, exposure "
        f"{seq.exposure_time * 1e3:.1f} ms, seed {seed}",
    )


def validation_recordings(count: int, frames: int, height: int, width: int) -> list[Recording]:
    """``count`` rendered validation sequences, presets cycling through PRESET_CYCLE, random exposures."""
    return [
        rendered_recording(BENCH_FIRST_SEED + k, PRESET_CYCLE[k % len(PRESET_CYCLE)], frames, height, width)
        for k in range(count)
    ]


def stamp_ns(msg) -> int:
    """header.stamp in integer ns (exact, unlike float seconds at epoch magnitudes)."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def bag_sources(folder: Path) -> list[Path]:
    """Recorded bags in a folder: rosbag2 directories (metadata.yaml) and ROS 1 ``.bag`` files, sorted."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if (p.is_dir() and (p / "metadata.yaml").is_file()) or
                  (p.is_file() and p.suffix == ".bag"))  # fmt: skip


def _topic(bag: InputBag, named: str | None, types: tuple[str, ...]) -> str | None:
    """The topic sequence.yaml names, else the first of the given types."""
    topics = bag.topics()
    if named in topics:
        return named
    return next((t for t, ty in topics.items() if ty in types), None)


def _with_rendered_truth(path: Path, frames: list[Frame], h: int, w: int) -> tuple[list[Frame], bool, str]:
    """The bag's frames with the ground-truth flow and depth of a re-rendering (blur-imu-synth's sequence.yaml)
    where it matches them, whether it did, and a note saying so."""
    from ..synth.oracle import rerender

    try:
        rendered, _ = rerender(path)
    except (FileNotFoundError, KeyError, ValueError) as exc:
        return frames, False, f"cannot re-render ({exc}): no oracle"
    same = len(rendered.frames) == len(frames) and all(
        r.stamp_ns == f.stamp_ns and r.sample.image.shape[:2] == (h, w)
        for r, f in zip(rendered.frames, frames, strict=True)
    )
    if not same:
        return frames, False, "re-rendering does not match the bag's frames: no oracle"
    merged = [
        Frame(f.stamp_ns, dataclasses.replace(r.sample, image=f.sample.image))
        for r, f in zip(rendered.frames, frames, strict=True)
    ]
    return merged, True, "re-rendered for the oracle"


def load_bag(path: Path) -> Recording:
    """A recorded bag: decoded images, camera_info intrinsics and lens, the rolling shutter's readout time
    (sequence.yaml's readout_time), ground truth from its Imu/Twist topics.

    The sequence carries the lens and the readout time, which the pipeline undoes and uses as the node does;
    such a recording has no oracle (its re-rendered flow and depth are not those of its images). Raises BagError
    when the bag lacks an image topic, camera_info, an exposure time or ground truth.
    """
    with InputBag(path) as bag:
        info = bag.sequence_info()
        named = info.get("topics") or {}
        image_topic = _topic(bag, named.get("image"), IMAGE_TYPES)
        info_topic = _topic(bag, named.get("camera_info"), CAMERA_INFO_TYPES)
        if image_topic is None or info_topic is None:
            raise BagError(f"{path}: the benchmark needs an image and a camera_info topic; {bag.topic_listing()}")
        tau = bag.exposure_time()
        if tau is None:
            raise BagError(f"{path} records no exposure time (metadata custom_data blur_imu_ros.exposure_time)")
        if (bag.exposure_stamp() or "start") != "start":
            raise BagError(
                f"{path}: image stamps mark the exposure's {bag.exposure_stamp()}; the benchmark "
                "expects shutter-opening stamps (exposure_stamp: start)"
            )
        image_conns = bag.connections(image_topic, IMAGE_TYPES, "image")
        compressed = image_conns[0].msgtype.endswith("CompressedImage")
        decode = decode_compressed if compressed else decode_image
        camera = bag.first_message(bag.connections(info_topic, CAMERA_INFO_TYPES, "camera_info"))
        if camera is None:
            raise BagError(f"{path}: the camera_info topic {info_topic} holds no message")
        k = camera.k if hasattr(camera, "k") else camera.K
        intrinsics = Intrinsics.from_k([float(v) for v in np.asarray(k).reshape(-1)])
        d = camera.d if hasattr(camera, "d") else camera.D
        try:
            lens = parse_distortion(camera.distortion_model, np.asarray(d).reshape(-1))
        except ValueError as exc:
            raise BagError(f"{path}: {exc}") from None
        readout = float(info.get("readout_time") or 0.0)
        images: list[tuple[int, np.ndarray]] = []
        for message in bag.messages(image_conns):
            msg = bag.deserialize(message)
            images.append((stamp_ns(msg), decode(msg)))
        truth = GroundTruthCollector()
        gt_topics = {t: ty for t, ty in bag.topics().items() if ty in IMU_TYPES + TWIST_TYPES}
        for message in bag.messages([c for c in bag.reader.connections if c.topic in gt_topics]):
            msg = bag.deserialize(message)
            (truth.add_imu if message.msgtype in IMU_TYPES else truth.add_twist)(stamp_seconds(msg), msg)
    if truth.empty:
        raise BagError(f"{path} has no ground truth (sensor_msgs/Imu or geometry_msgs/Twist*Stamped topics)")
    images.sort(key=lambda item: item[0])
    h, w = images[0][1].shape[:2]
    # a bag frame carries its image only (no ground truth to render); nothing reads more of it
    frames = [Frame(ns, BagImage(rgb)) for ns, rgb in images]  # type: ignore[arg-type]
    oracle = False
    camera_note = f"{lens.describe()} lens, undone as the node does; " if lens else ""
    camera_note += f"rolling shutter read out in {readout * 1e3:g} ms; " if readout else ""
    if camera_note:
        note = "no oracle (its rendered flow and depth are not those of these images)"
    else:
        frames, oracle, note = _with_rendered_truth(path, frames, h, w)
    seq = Sequence(
        frames,
        intrinsics,
        w,
        h,
        float(tau),
        float(info.get("fps", 0.0) or 0.0),
        int(info.get("seed", -1)),
        str(info.get("preset", "recorded")),
        distortion=lens,
        readout_time=readout,
    )
    kind = "compressed" if compressed else "raw"
    return Recording(
        path.name,
        seq,
        truth.build(),
        oracle,
        f"bag {path.name}: {len(frames)} frames {w}x{h} ({kind}), exposure {tau * 1e3:.1f} ms; {camera_note}{note}",
    )
