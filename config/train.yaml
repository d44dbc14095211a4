# blur-imu-train --config config/train.yaml  (keys: blur_imu_ros.training.train.TrainConfig)
# The last of the shipped model's three runs (models/MODEL_CARD.md): a warm start (init_from) from the
# checkpoint of run 2 at step 10334, which adds the wide structure-tensor inputs (net.context_windows).
# Without that checkpoint, drop init_from to train this network from scratch.
train_dir: runs/data/train
val_dir: runs/data/val
out_dir: runs/train_s4
steps: 7900
batch_size: 12
crop: [128, 160]
lr: 0.001
warmup_steps: 300
threads: 1
pose_start_step: 0
weight_pose: 0.05
val_every: 1000
checkpoint_minutes: 3
max_pool: 8000
blur_sampling: 0.0  # run 1: 6.0 (blur-weighted) for steps 0-4445, then 0.0 (uniform)
bootstrap_fraction: 0.5
net:
  widths: [24, 32, 48, 64, 96, 128]
  orientation_bins: 16
  length_bins: 14
  min_length: 0.3
  max_length: 80.0
  context_windows: [3, 7]
init_from: runs/s2_for_s4.pt
