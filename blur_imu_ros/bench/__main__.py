"""python -m blur_imu_ros.bench: the same as blur-imu-bench."""

import sys

from .cli import main

sys.exit(main())
