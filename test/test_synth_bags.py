"""The recorded test bags (test/data, made by make_bags.sh): contents, metadata, and the oracle
check that GT flow + GT depth through the core solver give back the recorded GT velocities."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from blur_imu_ros.decoding import decode_compressed, decode_image
from blur_imu_ros.synth.bags import EXPOSURE_TIME_KEY
from blur_imu_ros.synth.cli import main as synth_main
from blur_imu_ros.synth.oracle import oracle as run_oracle
from blur_imu_ros.synth.oracle import rerender, sequence_file

DATA = Path(__file__).parent / "data"
BAGS = ["rotation", "rotation_compressed", "rotation_mono8", "rotation_mono8_mcap", "rotation_mono8.bag",
        "translation", "static"]  # fmt: skip
BASE = ["rotation", "translation", "static"]  # rgb8 sqlite3 recordings of three scenes


def _info(name: str) -> dict:
    return yaml.safe_load(sequence_file(DATA / name).read_text())


def _read(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for conn, recorded, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            out.setdefault(conn.topic, []).append((conn.msgtype, recorded, msg))
    return out


def _ns(msg) -> int:
    return int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)


@pytest.mark.parametrize("name", BAGS)
def test_recorded_bag_reads_back_with_counts_types_stamps_and_exposure(name):
    info = _info(name)
    topics = _read(DATA / name)
    n = info["num_frames"]
    image_topic = info["topics"]["image"]
    expected_types = {
        image_topic: "sensor_msgs/msg/CompressedImage" if info["compressed"] else "sensor_msgs/msg/Image",
        "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
        "/ground_truth/imu": "sensor_msgs/msg/Imu",
        "/ground_truth/twist": "geometry_msgs/msg/TwistStamped",
    }
    assert {t: v[0][0] for t, v in topics.items()} == expected_types
    assert all(len(v) == n for v in topics.values())
    tau, fps = info["exposure_time"], info["fps"]
    opens = [info["start_ns"] + round(i * 1e9 / fps) for i in range(n)]
    assert [_ns(m) for _, _, m in topics[image_topic]] == opens
    assert [rec for _, rec, _ in topics[image_topic]] == opens
    mids = [t + round(tau * 5e8) for t in opens]
    assert [_ns(m) for _, _, m in topics["/ground_truth/imu"]] == mids
    assert [_ns(m) for _, _, m in topics["/ground_truth/twist"]] == mids
    imu = topics["/ground_truth/imu"][0][2]
    assert imu.orientation_covariance[0] == -1 and imu.header.frame_id == "camera_optical_frame"
    cam = topics["/camera/camera_info"][0][2]
    k = np.asarray(cam.K if hasattr(cam, "K") else cam.k)  # ROS 1 (Noetic) and ROS 2 field names
    i = info["intrinsics"]
    np.testing.assert_allclose(k, [i["fx"], 0, i["cx"], 0, i["fy"], i["cy"], 0, 0, 1])
    msg = topics[image_topic][0][2]
    rgb = decode_compressed(msg) if info["compressed"] else decode_image(msg)
    assert rgb.shape == (info["height"], info["width"], 3)
    if not info["compressed"]:
        assert msg.encoding == info["encoding"]
    if name.endswith(".bag"):
        assert (DATA / name).is_file()
    else:
        meta = yaml.safe_load((DATA / name / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert float(meta["custom_data"][EXPOSURE_TIME_KEY]) == tau


def test_variants_are_the_same_recording():
    base = _read(DATA / "rotation_mono8")
    for other in ("rotation_mono8_mcap", "rotation_mono8.bag"):
        got = _read(DATA / other)
        for a, b in zip(base["/camera/image_raw"], got["/camera/image_raw"], strict=True):
            assert np.array_equal(np.asarray(a[2].data), np.asarray(b[2].data))
    gt_rgb = _read(DATA / "rotation")["/ground_truth/imu"]
    gt_mono = base["/ground_truth/imu"]
    assert [m.angular_velocity.x for *_, m in gt_rgb] == [m.angular_velocity.x for *_, m in gt_mono]


@pytest.mark.parametrize("name", BASE)
def test_solver_oracle_on_gt_flow_and_depth_returns_recorded_velocities_within_3_percent(name):
    seq, _ = rerender(DATA / name)
    topics = _read(DATA / name)
    for frame, (_, _, img) in zip(seq.frames, topics["/camera/image_raw"], strict=True):
        # the re-rendered frame is the recorded one (allowing for floating-point differences between CPUs)
        assert np.abs(frame.sample.image.astype(float) - decode_image(img)).mean() < 0.5
    result = run_oracle(seq)
    twists = [m.twist for _, _, m in topics["/ground_truth/twist"]]
    w_gt = np.array([[t.angular.x, t.angular.y, t.angular.z] for t in twists])
    v_gt = np.array([[t.linear.x, t.linear.y, t.linear.z] for t in twists])
    np.testing.assert_allclose(result.angular_gt, w_gt, rtol=1e-9, atol=1e-12)
    err_w = np.linalg.norm(result.angular - w_gt, axis=1) / np.linalg.norm(w_gt, axis=1)
    err_v = np.linalg.norm(result.linear - v_gt, axis=1) / np.linalg.norm(v_gt, axis=1)
    assert err_w.max() <= 0.03 and err_v.max() <= 0.03, (err_w.max(), err_v.max())


def test_cli_sequence_with_camera_file_records_its_intrinsics(tmp_path):
    cam = tmp_path / "cam.yaml"
    cam.write_text("fx: 100\nfy: 101\ncx: 31.5\ncy: 23.5\nwidth: 64\nheight: 48\n")
    out = tmp_path / "seq_mcap"
    assert (
        synth_main(
            [
                "sequence",
                "--out",
                str(out),
                "--frames",
                "2",
                "--fps",
                "20",
                "--seed",
                "1",
                "--camera",
                str(cam),
                "--storage",
                "mcap",
                "--exposure",
                "0.005",
            ]
        )
        == 0
    )
    info = yaml.safe_load((out / "sequence.yaml").read_text())
    assert info["intrinsics"] == {"fx": 100.0, "fy": 101.0, "cx": 31.5, "cy": 23.5}
    assert (info["width"], info["height"], info["fps"], info["exposure_time"]) == (64, 48, 20.0, 0.005)
    assert "--camera" in info["command"]
    msgs = _read(out)
    assert len(msgs["/camera/image_raw"]) == 2 and msgs["/camera/image_raw"][0][2].width == 64


def test_cli_refuses_ros1_storage_without_bag_suffix_and_existing_output(tmp_path, capsys):
    assert (
        synth_main(["sequence", "--out", str(tmp_path / "x"), "--frames", "1", "--size", "32x24", "--storage", "ros1"])
        == 2
    )
    assert "must end in .bag" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="exists"):
        synth_main(["sequence", "--out", str(tmp_path), "--frames", "1"])
