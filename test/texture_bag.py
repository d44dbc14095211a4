"""A small synthetic rosbag2 for the replay tests: a moving random texture, camera_info, gyro and twist ground truth."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

from blur_imu_ros.bagio import EXPOSURE_TIME_KEY, jazzy_typestore
from blur_imu_ros.decoding import encode_image

FRAMES = 40
RATE = 30.0
H, W = 120, 160
T0 = 100.0
IMAGE = "/camera/image_raw"


def _header(types, t: float, frame_id: str = "camera_optical"):
    sec = int(np.floor(t))
    return types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9)), frame_id=frame_id
    )


def write_bag(path: Path, *, exposure: str | None = "0.01", storage: str = "sqlite3") -> Path:
    """A rosbag2 with FRAMES moving-texture images (rgb8), camera_info, /ground_truth/imu and /ground_truth/twist."""
    store = jazzy_typestore()
    t = store.types
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Writer(path, version=9, storage_plugin=plugin)
    if exposure is not None:
        writer.set_custom_data(EXPOSURE_TIME_KEY, exposure)
    writer.open()
    conns = {
        topic: writer.add_connection(topic, msgtype, typestore=store)
        for topic, msgtype in (
            ("/camera/camera_info", "sensor_msgs/msg/CameraInfo"),
            (IMAGE, "sensor_msgs/msg/Image"),
            ("/ground_truth/imu", "sensor_msgs/msg/Imu"),
            ("/ground_truth/twist", "geometry_msgs/msg/TwistStamped"),
        )
    }
    rng = np.random.default_rng(7)
    texture = (rng.random((H + 2 * FRAMES, W + 4 * FRAMES, 3)) * 255).astype(np.uint8)
    vec = t["geometry_msgs/msg/Vector3"]
    messages = []
    for k in range(FRAMES):
        stamp = T0 + k / RATE
        rgb = np.ascontiguousarray(texture[2 * k : 2 * k + H, 4 * k : 4 * k + W])
        fields = encode_image(rgb, "rgb8")
        image = t["sensor_msgs/msg/Image"](
            header=_header(t, stamp),
            height=H,
            width=W,
            encoding="rgb8",
            is_bigendian=0,
            step=fields["step"],
            data=np.frombuffer(fields["data"], np.uint8),
        )
        info = t["sensor_msgs/msg/CameraInfo"](
            header=_header(t, stamp),
            height=H,
            width=W,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=np.array([120.0, 0, 79.5, 0, 120.0, 59.5, 0, 0, 1]),
            r=np.eye(3).reshape(9),
            p=np.zeros(12),
            binning_x=0,
            binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )
        messages += [(stamp, "/camera/camera_info", info), (stamp, IMAGE, image)]
    for k in range(int(FRAMES / RATE * 200) + 10):  # 200 Hz gyro, 100 Hz twist
        stamp = T0 - 0.02 + k / 200
        w = [np.sin(3 * stamp), 0.5 * np.cos(2 * stamp), 0.2]
        imu = t["sensor_msgs/msg/Imu"](
            header=_header(t, stamp, "imu"),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9),
            angular_velocity=vec(x=w[0], y=w[1], z=w[2]),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=vec(x=0.0, y=0.0, z=0.0),
            linear_acceleration_covariance=np.zeros(9),
        )
        messages.append((stamp, "/ground_truth/imu", imu))
        if k % 2 == 0:
            twist = t["geometry_msgs/msg/TwistStamped"](
                header=_header(t, stamp, "imu"),
                twist=t["geometry_msgs/msg/Twist"](
                    linear=vec(x=0.3, y=-0.1 * stamp, z=0.05), angular=vec(x=w[0], y=w[1], z=w[2])
                ),
            )
            messages.append((stamp, "/ground_truth/twist", twist))
    for stamp, topic, msg in sorted(messages, key=lambda m: m[0]):
        conn = conns[topic]
        writer.write(conn, round(stamp * 1e9), store.serialize_cdr(msg, conn.msgtype))
    writer.close()
    return path


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def read_bag(path: Path) -> dict[str, list[tuple[int, object, bytes]]]:
    """topic -> [(recording time ns, message, raw bytes)] of a bag."""
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=jazzy_typestore()) as reader:
        for conn, ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((ns, reader.deserialize(raw, conn.msgtype), bytes(raw)))
    return out
