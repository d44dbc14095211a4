"""ament_python package that is also pip-installable (see docs/design.md, Layout)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "blur_imu_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    description="A camera as an IMU: velocity from single motion-blurred frames",
    license="MIT",
    python_requires=">=3.10",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/models", glob("models/*.onnx") + glob("models/*.md")),
        (f"lib/{PACKAGE}", ["scripts/node", "scripts/replay"]),
    ],
    install_requires=[
        "ros-jazzy-rclpy[fastrtps]>=7,<8",
        "ros-jazzy-common-interfaces>=5,<6",
        "onnxruntime>=1.17,<2",
        "numpy>=1.26,<3",
        "opencv-python-headless>=4.8,<6",
        "rosbags>=0.10,<1",
        "rosbags-image>=0.9,<1",
        "tqdm>=4.60,<5",
        "matplotlib>=3.7,<4",
        "pyyaml>=6,<7",
    ],
    extras_require={
        "test": [
            "pytest>=8,<10",
            "hypothesis>=6.100,<7",
            "ruff>=0.5",
            "mypy>=2,<3",
            "onnx>=1.15,<2",
            "scikit-image>=0.22,<1",
        ],
        "train": ["torch==2.13.0", "onnx>=1.15,<2", "scikit-image>=0.22,<1"],
    },
    entry_points={
        "console_scripts": [
            "blur-imu-node = blur_imu_ros.ros.node:main",
            "blur-imu-replay = blur_imu_ros.replay:main",
            "blur-imu-synth = blur_imu_ros.synth.cli:main",
            "blur-imu-train = blur_imu_ros.training.train:main",
            "blur-imu-adapt = blur_imu_ros.training.adapt:main",
            "blur-imu-export = blur_imu_ros.training.export:main",
            "blur-imu-validate = blur_imu_ros.training.validate:main",
            "blur-imu-train-curve = blur_imu_ros.training.curve:main",
            "blur-imu-export-official = blur_imu_ros.training.official:main",
            "blur-imu-bench = blur_imu_ros.bench:main",
            "blur-imu-flow = blur_imu_ros.flow_cli:main",
        ],
    },
)
