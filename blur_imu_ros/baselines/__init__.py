"""Baselines the benchmark compares the method with (ROS-free): classical two-frame visual odometry."""

from .two_frame_vo import PairMotion, VoConfig, VoResult, pair_motion, visual_odometry

__all__ = ["PairMotion", "VoConfig", "VoResult", "pair_motion", "visual_odometry"]
