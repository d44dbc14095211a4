"""Benchmarks side by side (``blur-imu-bench``): accuracy against peers, the exposure sweep, stage costs,
scaling, and the node through DDS (bench/bench_node.py of the source checkout). ROS-free itself."""

from .cli import main

__all__ = ["main"]
