"""Test-wide settings: DDS traffic stays on this machine, in a test-only domain (ROS_DOMAIN_ID, 87 unless set).

Every DDS test runs in that one domain, so runs with different ROS_DOMAIN_IDs on one machine never meet.
"""

import os
import tempfile

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "87")
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="blur_imu_ros_test_log_"))
