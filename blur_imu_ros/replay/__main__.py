"""``python -m blur_imu_ros.replay``: the same as ``blur-imu-replay``."""

import sys

from .cli import main

sys.exit(main())
