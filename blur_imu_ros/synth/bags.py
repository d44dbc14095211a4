"""Record a rendered Sequence as a bag with ground truth (rosbags; no ROS install needed).

Topics (frame_id camera_optical_frame):
- /camera/image_raw (sensor_msgs/Image, rgb8 or mono8), or with compressed=True only
  /camera/image_raw/compressed (sensor_msgs/CompressedImage, jpeg); header.stamp = shutter opening
- /camera/camera_info (sensor_msgs/CameraInfo), same stamp: the sequence's lens model and coefficients
  (plumb_bob with zero D for a pinhole camera)
- /ground_truth/imu (sensor_msgs/Imu): angular velocity at mid-exposure, stamped there;
  orientation_covariance[0] = -1 and linear_acceleration_covariance[0] = -1 (neither is given)
- /ground_truth/twist (geometry_msgs/TwistStamped): linear and angular velocity, same stamp
Velocities are the camera's, in the optical frame (REP 103). Every message is recorded at its
header stamp.

ROS 2 bags (storage sqlite3 or mcap) use the Jazzy typestore and carry the exposure time in
metadata.yaml custom_data (EXPOSURE_TIME_KEY) and in sequence.yaml inside the bag directory.
ROS 1 bags (path ending in .bag) are written with the ROS 1 Noetic definitions (as a real ROS 1
recording: Header.seq, CameraInfo D/K/R/P) and get <stem>.sequence.yaml beside them.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from blur_imu_ros.decoding import encode_image

from .sequence import Sequence

EXPOSURE_TIME_KEY = "blur_imu_ros.exposure_time"
EXPOSURE_STAMP_KEY = "blur_imu_ros.exposure_stamp"
SEQUENCE_FILE = "sequence.yaml"
FRAME_ID = "camera_optical_frame"
IMAGE_TOPIC = "/camera/image_raw"
COMPRESSED_TOPIC = "/camera/image_raw/compressed"
CAMERA_INFO_TOPIC = "/camera/camera_info"
GT_IMU_TOPIC = "/ground_truth/imu"
GT_TWIST_TOPIC = "/ground_truth/twist"
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"  # 16UC1 millimetres, registered to the colour image
STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
ENCODINGS = ("rgb8", "mono8")


class _Messages:
    """Message builders for one typestore (ROS 2 Jazzy or ROS 1 Noetic field names)."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
        self.t = self.store.types
        self.seq = 0  # ROS 1 Header.seq: the frame index

    def header(self, stamp_ns: int) -> Any:
        stamp = self.t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        if self.ros1:
            return self.t["std_msgs/msg/Header"](seq=self.seq, stamp=stamp, frame_id=FRAME_ID)
        return self.t["std_msgs/msg/Header"](stamp=stamp, frame_id=FRAME_ID)

    def image(self, stamp_ns: int, rgb: np.ndarray, encoding: str) -> Any:
        fields = encode_image(rgb, encoding)
        fields["data"] = np.frombuffer(fields["data"], np.uint8)
        return self.t["sensor_msgs/msg/Image"](header=self.header(stamp_ns), **fields)

    def depth(self, stamp_ns: int, depth: np.ndarray) -> Any:
        """16UC1 depth in millimetres (0 = no measurement), as RGB-D cameras publish their aligned depth."""
        with np.errstate(invalid="ignore"):
            mm = np.where(np.isfinite(depth) & (depth > 0), np.round(depth * 1000.0), 0).clip(0, 65535)
        data = np.ascontiguousarray(mm.astype("<u2")).view(np.uint8).ravel()
        h, w = depth.shape
        return self.t["sensor_msgs/msg/Image"](header=self.header(stamp_ns), height=h, width=w, encoding="16UC1",
                                               is_bigendian=0, step=2 * w, data=data)  # fmt: skip

    def compressed(self, stamp_ns: int, rgb: np.ndarray, encoding: str, quality: int) -> Any:
        if encoding == "mono8":
            pixels, fmt = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), "mono8; jpeg compressed mono8"
        else:
            pixels, fmt = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), "rgb8; jpeg compressed bgr8"
        ok, buf = cv2.imencode(".jpg", pixels, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise RuntimeError("OpenCV could not JPEG-encode the frame")
        return self.t["sensor_msgs/msg/CompressedImage"](header=self.header(stamp_ns), format=fmt, data=buf.ravel())

    def camera_info(self, stamp_ns: int, seq: Sequence) -> Any:
        k = seq.intrinsics
        kmat = np.array([k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1], np.float64)
        pmat = np.array([k.fx, 0, k.cx, 0, 0, k.fy, k.cy, 0, 0, 0, 1, 0], np.float64)
        roi = self.t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        lens = seq.distortion
        d = np.zeros(5) if lens is None else np.array(lens.coefficients, np.float64)
        mats = dict(zip(names, (d, kmat, np.eye(3).ravel(), pmat), strict=True))
        return self.t["sensor_msgs/msg/CameraInfo"](
            header=self.header(stamp_ns), height=seq.height, width=seq.width,
            distortion_model="plumb_bob" if lens is None else lens.model,
            binning_x=0, binning_y=0, roi=roi, **mats,
        )  # fmt: skip

    def vector3(self, v: np.ndarray) -> Any:
        return self.t["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def imu(self, stamp_ns: int, omega: np.ndarray) -> Any:
        unknown = np.array([-1.0] + [0.0] * 8)
        return self.t["sensor_msgs/msg/Imu"](
            header=self.header(stamp_ns),
            orientation=self.t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=unknown.copy(),
            angular_velocity=self.vector3(omega), angular_velocity_covariance=np.zeros(9),
            linear_acceleration=self.vector3(np.zeros(3)), linear_acceleration_covariance=unknown.copy(),
        )  # fmt: skip

    def twist(self, stamp_ns: int, linear: np.ndarray, angular: np.ndarray) -> Any:
        twist = self.t["geometry_msgs/msg/Twist"](linear=self.vector3(linear), angular=self.vector3(angular))
        return self.t["geometry_msgs/msg/TwistStamped"](header=self.header(stamp_ns), twist=twist)

    def serialize(self, msg: Any) -> memoryview:
        if self.ros1:
            return self.store.serialize_ros1(msg, msg.__msgtype__)
        return self.store.serialize_cdr(msg, msg.__msgtype__)


def sequence_info(
    seq: Sequence, *, encoding: str, compressed: bool, storage: str, command: str | None, depth: bool = False
) -> dict:
    """What sequence.yaml records about a recording."""
    k = seq.intrinsics
    return {
        "exposure_time": float(seq.exposure_time),
        "exposure_stamp": "start",
        "fps": float(seq.fps),
        "num_frames": len(seq.frames),
        "seed": int(seq.seed),
        "preset": seq.preset,
        "width": int(seq.width),
        "height": int(seq.height),
        "intrinsics": {"fx": float(k.fx), "fy": float(k.fy), "cx": float(k.cx), "cy": float(k.cy)},
        "distortion": None
        if seq.distortion is None
        else {"model": seq.distortion.model, "coefficients": list(seq.distortion.coefficients)},
        "readout_time": float(seq.readout_time),
        "encoding": encoding,
        "compressed": bool(compressed),
        "storage": storage,
        "frame_id": FRAME_ID,
        "topics": {
            "image": COMPRESSED_TOPIC if compressed else IMAGE_TOPIC,
            "camera_info": CAMERA_INFO_TOPIC,
            "ground_truth_imu": GT_IMU_TOPIC,
            "ground_truth_twist": GT_TWIST_TOPIC,
            **({"depth": DEPTH_TOPIC} if depth else {}),
        },
        "start_ns": int(seq.frames[0].stamp_ns) if seq.frames else None,
        "textures": dataclasses.asdict(seq.textures),
        "generator": "blur_imu_ros.synth (physically rendered motion blur)",
        "command": command,
    }


def write_bag(
    seq: Sequence,
    path: str | Path,
    *,
    storage: str = "sqlite3",
    encoding: str = "rgb8",
    compressed: bool = False,
    jpeg_quality: int = 90,
    command: str | None = None,
    overwrite: bool = False,
    depth: bool = False,
) -> Path:
    """Write seq as a bag at path (rosbag2 directory, or a ROS 1 file when storage == 'ros1',
    which needs a path ending in .bag). Returns the path of the sequence.yaml written.

    depth: also write each frame's rendered depth (z at the exposure's start) as an RGB-D camera's aligned depth
    (DEPTH_TOPIC, 16UC1 mm), just before its image."""
    path = Path(path)
    if encoding not in ENCODINGS:
        raise ValueError(f"unknown encoding {encoding!r}; use one of {', '.join(ENCODINGS)}")
    ros1 = storage == "ros1"
    if not ros1 and storage not in STORAGES:
        raise ValueError(f"unknown storage {storage!r}; use sqlite3, mcap or ros1")
    if ros1 and path.suffix != ".bag":
        raise ValueError(f"a ROS 1 bag path must end in .bag, got {path}")
    if not ros1 and path.suffix == ".bag":
        raise ValueError(
            f"{path} ends in .bag, which readers take for a ROS 1 bag; name the ROS 2 bag directory "
            "differently or use --storage ros1"
        )
    yaml_path = path.with_name(f"{path.stem}.{SEQUENCE_FILE}") if ros1 else path / SEQUENCE_FILE
    if path.exists():
        if not overwrite:
            raise FileExistsError(f"{path} exists; delete it or pass --overwrite")
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    info = sequence_info(seq, encoding=encoding, compressed=compressed, storage=storage, command=command, depth=depth)
    m = _Messages(ros1)
    writer: Ros1Writer | Ros2Writer
    if ros1:
        writer = Ros1Writer(path)
    else:
        writer = Ros2Writer(path, version=9, storage_plugin=STORAGES[storage])
        writer.set_custom_data(EXPOSURE_TIME_KEY, repr(float(seq.exposure_time)))
        writer.set_custom_data(EXPOSURE_STAMP_KEY, "start")
    writer.open()
    try:
        image_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
        conns = {
            "image": writer.add_connection(info["topics"]["image"], image_type, typestore=m.store),
            "info": writer.add_connection(CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", typestore=m.store),
            "imu": writer.add_connection(GT_IMU_TOPIC, "sensor_msgs/msg/Imu", typestore=m.store),
            "twist": writer.add_connection(GT_TWIST_TOPIC, "geometry_msgs/msg/TwistStamped", typestore=m.store),
        }
        if depth:
            conns["depth"] = writer.add_connection(DEPTH_TOPIC, "sensor_msgs/msg/Image", typestore=m.store)
        for i, frame in enumerate(seq.frames):
            m.seq = i
            s, t_img, t_mid = frame.sample, frame.stamp_ns, frame.mid_exposure_ns
            if depth:
                writer.write(conns["depth"], t_img, m.serialize(m.depth(t_img, s.depth)))
            if compressed:
                img = m.compressed(t_img, s.image, encoding, jpeg_quality)
            else:
                img = m.image(t_img, s.image, encoding)
            writer.write(conns["image"], t_img, m.serialize(img))
            writer.write(conns["info"], t_img, m.serialize(m.camera_info(t_img, seq)))
            writer.write(conns["imu"], t_mid, m.serialize(m.imu(t_mid, s.angular_velocity)))
            writer.write(conns["twist"], t_mid, m.serialize(m.twist(t_mid, s.linear_velocity, s.angular_velocity)))
    finally:
        writer.close()
    yaml_path.write_text(yaml.safe_dump(info, sort_keys=False))
    return yaml_path
