"""blur-imu-replay on small synthetic bags: outputs, bag formats, determinism, refusals, rejections, Ctrl-C.

The bags here are built by the test (test/texture_bag.py: a moving random texture, camera_info, gyro and twist
ground truth) and replayed with a small ONNX graph (test/onnx_graphs.pooling_model) whose flow and depth follow the
image, so every frame gives a different estimate. Accuracy on recorded bags with the shipped model is
in test_replay_bags.py.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import signal
from pathlib import Path

import numpy as np
import onnx_graphs
import pytest
from intake_harness import SyncRun
from rosbags.convert.converter import convert
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Writer
from texture_bag import FRAMES, IMAGE, RATE, T0, read_bag, read_csv, write_bag

from blur_imu_ros.bagio import EXPOSURE_TIME_KEY, jazzy_typestore
from blur_imu_ros.model import ModelRunner
from blur_imu_ros.replay import CSV_COLUMNS, OUTPUT_TOPICS, ReplayOptions, main, replay


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("replay")


@pytest.fixture(scope="module")
def model_path(work: Path) -> Path:
    return onnx_graphs.save(onnx_graphs.pooling_model(48, 64, 4), work / "pooling.onnx")


@pytest.fixture(scope="module")
def bag(work: Path) -> Path:
    return write_bag(work / "seq")


@pytest.fixture(scope="module")
def reference(work: Path, bag: Path, model_path: Path) -> Path:
    """CSV of the sqlite3 bag, the reference the variants are compared with."""
    out = work / "reference.csv"
    assert main([str(bag), "--image-topic", IMAGE, "--model", str(model_path), "--csv", str(out), "--no-progress"]) == 0
    return out


def run(bag: Path, model: Path, *extra: str) -> int:
    return main([str(bag), "--image-topic", IMAGE, "--model", str(model), "--no-progress", *extra])


def tree_digest(path: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")) if path.is_dir() else [path]:
        if p.is_file():
            h.update(p.name.encode())
            h.update(p.read_bytes())
            h.update(str(p.stat().st_mtime_ns).encode())
    return h.hexdigest()


# ------------------------------------------------------------------ outputs
@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_output_bag_holds_exactly_the_csv_estimates(work: Path, bag: Path, model_path: Path, storage: str) -> None:
    out, table = work / f"out_{storage}", work / f"out_{storage}.csv"
    assert run(bag, model_path, "--output", str(out), "--storage", storage, "--csv", str(table)) == 0
    rows = read_csv(table)
    assert list(rows[0]) == list(CSV_COLUMNS)
    assert len(rows) == FRAMES  # three_frame mode resolves every frame, the last one at the end
    topics = read_bag(out)
    assert sorted(topics) == sorted(t for t, _ in OUTPUT_TOPICS.values())
    for topic, _ in OUTPUT_TOPICS.values():
        assert len(topics[topic]) == len(rows)
    for row, (ns, imu, _), (_, twist, _), (_, twc, _) in zip(
        rows, topics["/imu/data_raw"], topics["/twist"], topics["/twist_with_covariance"], strict=True
    ):
        stamp_ns = round(float(row["stamp"]) * 1e9)
        angular = [float(row[f"angular_{a}"]) for a in "xyz"]
        linear = [float(row[f"linear_{a}"]) for a in "xyz"]
        for msg in (imu, twist, twc):
            assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == stamp_ns == ns
            assert msg.header.frame_id == "camera_optical"
        assert [imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z] == angular
        for t in (twist.twist, twc.twist.twist):
            assert [t.angular.x, t.angular.y, t.angular.z] == angular
            assert [t.linear.x, t.linear.y, t.linear.z] == linear
        variances = [float(row[f"var_linear_{a}"]) for a in "xyz"] + [float(row[f"var_angular_{a}"]) for a in "xyz"]
        assert np.diag(twc.twist.covariance.reshape(6, 6)).tolist() == variances
        assert imu.angular_velocity_covariance.reshape(3, 3).diagonal().tolist() == variances[3:]
        assert imu.orientation_covariance[0] == -1 and imu.linear_acceleration_covariance[0] == -1
    assert len({r["angular_x"] for r in rows}) == FRAMES  # every frame its own estimate


def test_replaying_twice_gives_identical_output(work: Path, bag: Path, model_path: Path) -> None:
    outputs = []
    for k in range(2):
        out, table, rep = work / f"twice_{k}", work / f"twice_{k}.csv", work / f"twice_{k}_report"
        assert (
            run(
                bag,
                model_path,
                "--output",
                str(out),
                "--csv",
                str(table),
                "--report",
                str(rep),
                "--gt-imu-topic",
                "/ground_truth/imu",
            )
            == 0
        )
        metrics = json.loads((rep / "metrics.json").read_text())
        for volatile in ("timing", "fps"):
            metrics.pop(volatile)
        bag_content = {t: [(ns, raw) for ns, _, raw in m] for t, m in read_bag(out).items()}
        outputs.append((table.read_bytes(), bag_content, metrics))
    assert outputs[0][0] == outputs[1][0]
    assert outputs[0][1] == outputs[1][1]
    assert outputs[0][2] == outputs[1][2]


@pytest.mark.parametrize("variant", ["mcap", "ros1", "bare_db3", "bare_mcap"])
def test_bag_formats_give_the_same_estimates_as_sqlite3(
    work: Path, bag: Path, model_path: Path, reference: Path, variant: str
) -> None:
    args = ["--exposure-time", "0.01"]  # rosbags' convert does not carry custom_data over
    if variant in ("mcap", "bare_mcap"):
        source = work / "seq_mcap"
        if not source.exists():
            convert([bag], source, "mcap", 9, None, "file", None, None, [], [], [], [])
        source = next(source.glob("*.mcap")) if variant == "bare_mcap" else source
    elif variant == "ros1":
        source = work / "seq.bag"
        if not source.exists():
            convert([bag], source, "sqlite3", 9, None, "file", None, None, [], [], [], [])
    else:
        source, args = next(bag.glob("*.db3")), []  # custom_data from the metadata.yaml beside it
    out = work / f"variant_{variant}.csv"
    assert run(source, model_path, "--csv", str(out), *args) == 0
    assert out.read_bytes() == reference.read_bytes()


def test_copy_input_adds_every_input_topic_unchanged(work: Path, bag: Path, model_path: Path) -> None:
    out = work / "copied"
    assert run(bag, model_path, "--output", str(out), "--copy-input", "--storage", "mcap") == 0
    original, copied = read_bag(bag), read_bag(out)
    assert set(copied) == set(original) | {t for t, _ in OUTPUT_TOPICS.values()}
    for topic, msgs in original.items():
        assert [(ns, raw) for ns, _, raw in copied[topic]] == [(ns, raw) for ns, _, raw in msgs]


def test_params_file_rotates_outputs_and_overrides_frame_id(
    work: Path, bag: Path, model_path: Path, reference: Path
) -> None:
    params = work / "params.yaml"
    params.write_text(
        "blur_imu_node:\n  ros__parameters:\n    output_frame_rotation: [0.0, 0.0, 1.0, 0.0]\n    frame_id: base_link\n"
    )
    out, table = work / "rotated", work / "rotated.csv"
    assert run(bag, model_path, "--params", str(params), "--output", str(out), "--csv", str(table)) == 0
    base, rotated = read_csv(reference), read_csv(table)
    sign = {"x": -1.0, "y": -1.0, "z": 1.0}  # 180 degrees about z
    for b, r in zip(base, rotated, strict=True):
        for a in "xyz":
            assert float(r[f"angular_{a}"]) == pytest.approx(sign[a] * float(b[f"angular_{a}"]), abs=1e-12)
            assert float(r[f"linear_{a}"]) == pytest.approx(sign[a] * float(b[f"linear_{a}"]), abs=1e-12)
    assert {m.header.frame_id for _, m, _ in read_bag(out)["/twist"]} == {"base_link"}


def test_start_and_duration_cut_the_bag(work: Path, bag: Path, model_path: Path) -> None:
    rep = work / "cut_report"
    assert run(bag, model_path, "--start", "0.5", "--duration", "0.5", "--report", str(rep)) == 0
    metrics = json.loads((rep / "metrics.json").read_text())
    assert metrics["frames_in"] == 15  # frames 15..29 of a 30 Hz bag starting at its first message
    assert metrics["estimates_out"] == 15


def test_report_has_the_design_keys_plots_and_accuracy(work: Path, bag: Path, model_path: Path) -> None:
    rep = work / "report"
    assert (
        run(
            bag,
            model_path,
            "--report",
            str(rep),
            "--gt-imu-topic",
            "/ground_truth/imu",
            "--gt-twist-topic",
            "/ground_truth/twist",
        )
        == 0
    )
    metrics = json.loads((rep / "metrics.json").read_text())
    for key in (
        "frames_in",
        "estimates_out",
        "fps",
        "rmse_angular",
        "rmse_linear",
        "rmse_angular_zero_velocity",
        "rmse_linear_zero_velocity",
        "sign_accuracy",
    ):
        assert key in metrics
    assert metrics["frames_in"] == FRAMES and metrics["status"] == "complete"
    assert metrics["compared_angular"] == FRAMES and metrics["compared_linear"] == FRAMES
    # the gyro's zero-velocity RMSE is the RMS of the sampled signal at the estimate stamps
    t = T0 + np.arange(FRAMES) / RATE + 0.005
    expected = np.sqrt(np.mean(np.stack([np.sin(3 * t), 0.5 * np.cos(2 * t), np.full(FRAMES, 0.2)], 1) ** 2, 0))
    np.testing.assert_allclose(metrics["rmse_angular_zero_velocity"], expected, rtol=2e-3)
    assert metrics["rmse_linear_zero_velocity"][0] == pytest.approx(0.3)
    for name in ("timeseries.png", "error_cdf.png"):
        assert (rep / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| \u03c9 (rad/s) |" in (rep / "summary.md").read_text()


# ------------------------------------------------------------------ refusals and errors
def test_existing_output_is_refused_without_overwrite(work: Path, bag: Path, model_path: Path, capsys) -> None:
    out, table = work / "exists", work / "exists.csv"
    assert run(bag, model_path, "--output", str(out), "--csv", str(table)) == 0
    before = tree_digest(out), tree_digest(table)
    capsys.readouterr()
    assert run(bag, model_path, "--output", str(out)) == 1
    assert run(bag, model_path, "--csv", str(table)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("exists; pass --overwrite" in line for line in err)
    assert (tree_digest(out), tree_digest(table)) == before
    assert run(bag, model_path, "--output", str(out), "--csv", str(table), "--overwrite") == 0
    assert len(read_bag(out)["/twist"]) == FRAMES


def test_overwrite_never_removes_a_folder_that_is_not_a_bag(work: Path, bag: Path, model_path: Path, capsys) -> None:
    folder = work / "precious"
    folder.mkdir()
    (folder / "notes.txt").write_text("keep me")
    assert run(bag, model_path, "--output", str(folder), "--overwrite") == 1
    assert "is not a ROS 2 bag directory" in capsys.readouterr().err
    assert (folder / "notes.txt").read_text() == "keep me"


def test_output_named_bag_and_output_inside_the_input_are_refused(
    work: Path, bag: Path, model_path: Path, capsys
) -> None:
    assert run(bag, model_path, "--output", str(work / "out.bag")) == 1
    assert run(bag, model_path, "--output", str(bag / "inside")) == 1
    err = capsys.readouterr().err
    assert "reads as a ROS 1 bag" in err and "would overwrite the input" in err


def test_the_input_bag_is_never_modified(work: Path, model_path: Path) -> None:
    source = write_bag(work / "untouched")
    before = tree_digest(source)
    assert (
        run(
            source,
            model_path,
            "--output",
            str(work / "untouched_out"),
            "--copy-input",
            "--csv",
            str(work / "untouched.csv"),
            "--report",
            str(work / "untouched_report"),
        )
        == 0
    )
    assert tree_digest(source) == before


def test_missing_topic_lists_the_available_topics_and_types(bag: Path, model_path: Path, capsys) -> None:
    assert main([str(bag), "--image-topic", "/camera/color", "--model", str(model_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "image topic /camera/color is not in" in err[0]
    assert "/camera/image_raw [sensor_msgs/msg/Image, 40 msgs]" in err[0]
    assert "/ground_truth/twist [geometry_msgs/msg/TwistStamped" in err[0]


def test_a_topic_of_the_wrong_type_is_named(bag: Path, model_path: Path, capsys) -> None:
    assert run(bag, model_path, "--gt-twist-topic", "/ground_truth/imu") == 1
    err = capsys.readouterr().err
    assert "--gt-twist-topic topic /ground_truth/imu has type sensor_msgs/msg/Imu, expected" in err


def test_exposure_time_comes_from_sequence_yaml_or_is_required(work: Path, model_path: Path, capsys) -> None:
    source = write_bag(work / "no_exposure", exposure=None)
    assert run(source, model_path) == 1
    assert "pass --exposure-time SECONDS" in capsys.readouterr().err
    rep = work / "no_exposure_report"
    assert run(source, model_path, "--exposure-time", "0.02", "--report", str(rep)) == 0
    assert json.loads((rep / "metrics.json").read_text())["exposure_time"] == 0.02
    (source / "sequence.yaml").write_text("camera:\n  exposure_time: 0.004\n")
    assert run(source, model_path, "--report", str(rep), "--overwrite") == 0
    assert json.loads((rep / "metrics.json").read_text())["exposure_time"] == 0.004


def test_a_file_that_is_not_a_bag_gives_one_clear_line(work: Path, model_path: Path, capsys) -> None:
    junk = work / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all" * 100)
    assert run(junk, model_path) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("blur-imu-replay: error: cannot open mcap file")
    assert run(work / "missing_bag", model_path) == 1
    assert "does not exist" in capsys.readouterr().err


def test_an_empty_directory_is_not_called_a_truncated_bag(work: Path, model_path: Path, capsys) -> None:
    empty = work / "empty_dir"
    empty.mkdir()
    assert run(empty, model_path) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"input {empty} is a directory with no bag in it" in err[0], err
    assert "truncated" not in err[0] and "reindex" not in err[0]


COMPRESSED_BAG = Path(__file__).resolve().parent / "data" / "rotation_compressed"


@pytest.mark.skipif(not COMPRESSED_BAG.is_dir(), reason="test/data/rotation_compressed not recorded")
def test_compressed_frames_over_max_image_pixels_are_rejected_from_their_header(
    work: Path, model_path: Path, monkeypatch
) -> None:
    from blur_imu_ros import decoding

    params = work / "small_limit.yaml"
    params.write_text("blur_imu_node:\n  ros__parameters:\n    max_image_pixels: 64\n")
    monkeypatch.setattr(decoding.cv2, "imdecode", lambda *a: pytest.fail("decoded before the size check"))
    report = work / "small_limit_report"
    assert (
        main(
            [
                str(COMPRESSED_BAG),
                "--image-topic",
                "/camera/image_raw/compressed",
                "--model",
                str(model_path),
                "--params",
                str(params),
                "--report",
                str(report),
                "--no-progress",
            ]
        )
        == 0
    )
    metrics = json.loads((report / "metrics.json").read_text())
    assert metrics["rejected_by_reason"] == {"too_large": 12} and metrics["estimates_out"] == 0  # 12 frames


def _write_bag_with_bad_inputs(source: Path, path: Path) -> Path:
    """``source`` with images the node rejects (one per reason) and an undecodable depth image on /camera/depth."""
    store = jazzy_typestore()
    writer = Writer(path, version=9)
    writer.set_custom_data(EXPOSURE_TIME_KEY, "0.01")
    writer.open()
    conns: dict[str, object] = {}
    images: list[tuple[int, object]] = []
    with AnyReader([source], default_typestore=store) as reader:
        for conn, ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == IMAGE:
                images.append((ns, msg))
                continue
            if conn.topic not in conns:
                conns[conn.topic] = writer.add_connection(conn.topic, conn.msgtype, typestore=store)
            writer.write(conns[conn.topic], ns, store.serialize_cdr(msg, conn.msgtype))
    image_conn = writer.add_connection(IMAGE, "sensor_msgs/msg/Image", typestore=store)
    depth_conn = writer.add_connection("/camera/depth", "sensor_msgs/msg/Image", typestore=store)
    for k, (ns, msg) in enumerate(images):
        if k == 5:
            msg = dataclasses.replace(msg, encoding="rgb16")
        elif k == 8:
            msg = dataclasses.replace(msg, data=msg.data[:-10])
        elif k == 11:
            msg = dataclasses.replace(msg, header=images[10][1].header)
        elif k == 14:
            back = round((T0 + 13 / RATE - 0.005) * 1e9)
            stamp = dataclasses.replace(msg.header.stamp, sec=back // 10**9, nanosec=back % 10**9)
            msg = dataclasses.replace(msg, header=dataclasses.replace(msg.header, stamp=stamp))
        elif k == 20:
            writer.write(depth_conn, ns, store.serialize_cdr(msg, "sensor_msgs/msg/Image"))  # rgb8: no depth
        writer.write(image_conn, ns, store.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    writer.close()
    return path


def test_rejections_are_counted_as_the_node_counts_them(work: Path, bag: Path, model_path: Path) -> None:
    bad = _write_bag_with_bad_inputs(bag, work / "bad_inputs")
    rep = work / "bad_inputs_report"
    assert run(bad, model_path, "--depth-topic", "/camera/depth", "--report", str(rep)) == 0
    metrics = json.loads((rep / "metrics.json").read_text())
    expected = {"bad_depth": 1, "data_size": 1, "stamp_backwards": 1, "stamp_repeated": 1, "unsupported_encoding": 1}
    assert metrics["rejected_by_reason"] == expected and metrics["frames_rejected"] == 5
    assert metrics["frames_in"] == FRAMES - 4
    node = SyncRun()  # the node's own intake, fed the same messages
    steps = {
        "/camera/camera_info": node.intake.camera_info,
        IMAGE: node.intake.image,
        "/camera/depth": node.intake.depth,
    }
    with AnyReader([bad], default_typestore=jazzy_typestore()) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic in steps:
                node.send(steps[conn.topic], reader.deserialize(raw, conn.msgtype))
    assert node.rejected == expected


class _InterruptAfter:
    """The pooling model, sending this process SIGINT (Ctrl-C) during its n-th inference."""

    def __init__(self, path: Path, n: int) -> None:
        self.runner = ModelRunner(path)
        self.metadata = self.runner.metadata
        self.calls, self.n = 0, n

    def run(self, image: np.ndarray):
        self.calls += 1
        if self.calls == self.n:
            os.kill(os.getpid(), signal.SIGINT)
        return self.runner.run(image)


def test_ctrl_c_leaves_a_readable_bag_csv_and_metrics_of_the_part_processed(
    work: Path, bag: Path, model_path: Path
) -> None:
    out, table, rep = work / "interrupted", work / "interrupted.csv", work / "interrupted_report"
    options = ReplayOptions(
        input=bag,
        image_topic=IMAGE,
        output=out,
        csv=table,
        report=rep,
        progress=False,
        gt_imu_topic="/ground_truth/imu",
    )
    before = signal.getsignal(signal.SIGINT)  # default_int_handler, or SIG_IGN when pytest runs in the background
    result = replay(options, model=_InterruptAfter(model_path, 6))
    assert result.status == "interrupted" and result.exit_code == 130
    metrics = json.loads((rep / "metrics.json").read_text())
    assert metrics["status"] == "interrupted"
    assert metrics["frames_in"] == 6  # the frame being processed is finished, then the replay stops
    assert metrics["estimates_out"] == 6 == len(read_csv(table)) == len(read_bag(out)["/imu/data_raw"])
    assert signal.getsignal(signal.SIGINT) is before  # the handler is restored
