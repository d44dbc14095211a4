"""Physically rendered synthetic motion blur with exact ground truth (issue 3).

- training samples: `render_training_sample(seed, SynthConfig())` -> `Sample`
- training sets on disk: `write_dataset(dir, count, seed)`, read back with `Shard(path)[i]`
- continuous sequences: `render_sequence(seed, config, num_frames, fps, preset)` -> `Sequence`,
  recorded as bags with `write_bag(sequence, path, storage=...)`
- CLI: `blur-imu-synth samples ...` / `blur-imu-synth sequence ...` / `blur-imu-synth textures ...`
- photo textures: `SynthConfig(textures=TextureConfig(photo_dirs=...))`, `--texture-dir` (docs/textures.md)
"""

from .bags import write_bag
from .render import Sample, SynthConfig, render_training_sample
from .sequence import Sequence, render_sequence
from .shards import Shard, read_dataset, write_dataset

__all__ = [
    "Sample", "Sequence", "Shard", "SynthConfig", "read_dataset", "render_sequence", "render_training_sample",
    "write_bag", "write_dataset",
]  # fmt: skip
