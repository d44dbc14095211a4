"""The installed package has the ament layout that `ros2 run blur_imu_ros node` resolves."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory


@pytest.fixture(scope="module")
def prefix() -> Path:
    os.environ["AMENT_PREFIX_PATH"] = sys.prefix + os.pathsep + os.environ.get("AMENT_PREFIX_PATH", "")
    return Path(get_package_prefix("blur_imu_ros"))


def test_package_is_registered_in_the_ament_index_of_the_venv(prefix: Path) -> None:
    assert prefix.resolve() == Path(sys.prefix).resolve()
    assert (prefix / "share/ament_index/resource_index/packages/blur_imu_ros").is_file()


def test_ros2_run_executables_are_in_lib_package(prefix: Path) -> None:
    for exe in ("node", "replay"):
        path = prefix / "lib/blur_imu_ros" / exe
        assert path.is_file(), f"{path} missing"
        assert os.access(path, os.X_OK), f"{path} not executable"


def test_package_xml_and_config_are_in_share(prefix: Path) -> None:
    share = Path(get_package_share_directory("blur_imu_ros"))
    assert (share / "package.xml").read_text().count("<name>blur_imu_ros</name>") == 1
    assert (share / "config/params.yaml").is_file()
    assert (share / "launch/visual_imu.launch.py").is_file()


def test_lib_launcher_runs_the_installed_module(prefix: Path) -> None:
    out = subprocess.run(
        [str(prefix / "lib/blur_imu_ros/replay"), "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        env={"PATH": "/usr/bin:/bin", "AMENT_PREFIX_PATH": str(prefix)},
    )
    assert out.returncode == 0, out.stderr
    assert "--image-topic" in out.stdout
