"""Physically rendered synthetic motion blur with exact ground truth (issue 3).

Training samples: `render_training_sample(seed, SynthConfig())` -> `Sample`.
"""

from .render import Sample, SynthConfig, render_training_sample

__all__ = ["Sample", "SynthConfig", "render_training_sample"]
