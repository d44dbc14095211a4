"""`make demo`'s program: the node as a subprocess, fed a recorded bag over DDS, then the error table and report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import onnx_graphs
import pytest
import yaml

REPO = Path(__file__).resolve().parent.parent
BAG = REPO / "test" / "data" / "rotation"


@pytest.mark.skipif(not (BAG / "metadata.yaml").is_file(), reason="test/data/rotation is absent (make_bags.sh)")
def test_demo_plays_a_bag_into_the_node_over_dds_and_reports_the_error(tmp_path: Path) -> None:
    model = onnx_graphs.save(onnx_graphs.pooling_model(120, 160, 4), tmp_path / "pooling.onnx")
    params = yaml.safe_load((REPO / "config" / "params.yaml").read_text())
    params["blur_imu_node"]["ros__parameters"]["model_path"] = str(model)
    params_file = tmp_path / "params.yaml"
    params_file.write_text(yaml.safe_dump(params))
    report = tmp_path / "report"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "blur_imu_ros.demo",
            "--bag",
            str(BAG),
            "--report",
            str(report),
            "--params",
            str(params_file),
        ],
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "12 frames on /camera/image_raw" in done.stdout
    assert "| \u03c9 (rad/s) |" in done.stdout and f"report: {report.resolve()}" in done.stdout
    metrics = json.loads((report / "metrics.json").read_text())
    assert metrics["frames_in"] == 12
    assert 1 <= metrics["estimates_out"] <= 12  # the node may skip frames while its worker is busy
    assert metrics["compared_angular"] == metrics["estimates_out"]
    assert (report / "timeseries.png").is_file() and (report / "node.log").is_file()
