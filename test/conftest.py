"""Test-wide settings: DDS traffic stays on this machine, in a test-only domain."""

import os
import tempfile

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "87")
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="blur_imu_ros_test_log_"))
