"""Salvage of damaged bags (blur_imu_ros/bag_salvage.py): the readable part of truncated sqlite3 and mcap files,
directly and through blur-imu-replay, which keeps what was read and says where the bag failed."""

from __future__ import annotations

import json
from pathlib import Path

import onnx_graphs
import pytest
from rosbags.highlevel import AnyReader
from texture_bag import FRAMES, IMAGE, read_bag, read_csv, write_bag

from blur_imu_ros.bag_salvage import SalvageError, salvage
from blur_imu_ros.bagio import jazzy_typestore
from blur_imu_ros.replay import main


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("salvage")


@pytest.fixture(scope="module")
def model_path(work: Path) -> Path:
    return onnx_graphs.save(onnx_graphs.pooling_model(48, 64, 4), work / "pooling.onnx")


@pytest.fixture(scope="module")
def bag(work: Path) -> Path:
    return write_bag(work / "seq")


@pytest.fixture(scope="module")
def mcap_bag(work: Path) -> Path:
    return write_bag(work / "seq_chunks", storage="mcap")  # ~2.4 MB: three 1 MB chunks


def _truncated_copy(bag: Path, folder: Path, suffix: str, fraction: float) -> Path:
    """``bag`` with its storage file cut to ``fraction`` of its bytes (metadata.yaml intact)."""
    folder.mkdir()
    (folder / "metadata.yaml").write_bytes((bag / "metadata.yaml").read_bytes())
    storage = next(bag.glob(f"*{suffix}"))
    data = storage.read_bytes()
    (folder / storage.name).write_bytes(data[: int(len(data) * fraction)])
    return folder


def _images(path: Path) -> list[int]:
    """Recording times (ns) of the image messages of a bag or storage file."""
    with AnyReader([path], default_typestore=jazzy_typestore()) as reader:
        return [ns for conn, ns, _ in reader.messages() if conn.topic == IMAGE]


def run(bag: Path, model: Path, *extra: str) -> int:
    return main([str(bag), "--image-topic", IMAGE, "--model", str(model), "--no-progress", *extra])


@pytest.mark.parametrize(
    ("suffix", "fraction", "cause"),
    [(".db3", 0.5, "sqlite3: database disk image is malformed"), (".mcap", 0.8, "cut (the data ends after")],
)
def test_a_truncated_storage_file_keeps_its_readable_messages_in_order(
    work: Path, bag: Path, mcap_bag: Path, suffix: str, fraction: float, cause: str
) -> None:
    source = bag if suffix == ".db3" else mcap_bag
    damaged = _truncated_copy(source, work / f"cut{suffix}", suffix, fraction)
    before = tuple(p.read_bytes() for p in sorted(damaged.iterdir()))
    out = work / f"salvaged{suffix}"
    out.mkdir()
    rescued = salvage(damaged, out, "cut")
    assert tuple(p.read_bytes() for p in sorted(damaged.iterdir())) == before  # the input is only read
    assert rescued.path.parent == out and rescued.reason is not None and cause in rescued.reason
    stamps, original = _images(rescued.path), _images(source)
    assert 5 < len(stamps) < FRAMES and stamps == original[: len(stamps)]
    assert stamps[-1] <= rescued.last_good_ns


def test_what_cannot_be_salvaged_says_why(work: Path, bag: Path) -> None:
    twice = work / "two_files"
    twice.mkdir()
    db = next(bag.glob("*.db3"))
    for name in ("a.db3", "b.db3"):
        (twice / name).write_bytes(db.read_bytes())
    with pytest.raises(SalvageError, match="2 storage files"):
        salvage(twice, work, "x")
    junk = work / "junk.db3"
    junk.write_bytes(b"not a database" * 10)
    with pytest.raises(SalvageError, match="no SQLite header"):
        salvage(junk, work, "x")
    with pytest.raises(SalvageError, match=r"only a \.db3 or \.mcap"):
        salvage(work / "old.bag", work, "x")


def test_a_replay_of_a_truncated_sqlite_bag_keeps_what_was_read_and_says_where_it_failed(
    work: Path, bag: Path, model_path: Path, capsys
) -> None:
    damaged = _truncated_copy(bag, work / "truncated", ".db3", 0.5)
    out, rep = work / "truncated_out", work / "truncated_report"
    assert run(damaged, model_path, "--output", str(out), "--report", str(rep)) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{damaged} is damaged after message" in err and "database disk image is malformed" in err
    metrics = json.loads((rep / "metrics.json").read_text())
    assert metrics["status"] == "failed" and "damaged after message" in metrics["error"]
    assert 5 < metrics["frames_in"] < FRAMES
    assert len(read_bag(out)["/twist"]) == metrics["estimates_out"] == metrics["frames_in"]


def test_a_replay_of_a_truncated_mcap_bag_keeps_the_complete_chunks(
    work: Path, mcap_bag: Path, model_path: Path, capsys
) -> None:
    damaged = _truncated_copy(mcap_bag, work / "truncated_mcap", ".mcap", 0.8)
    table = work / "truncated_mcap.csv"
    assert run(damaged, model_path, "--csv", str(table)) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "is damaged after message" in err and "File end magic is invalid" in err
    rows = read_csv(table)
    assert 5 < len(rows) < FRAMES
