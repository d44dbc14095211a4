# blur-imu-train --config config/train.yaml  (keys: blur_imu_ros.training.train.TrainConfig)
# The last of the shipped model's five runs (models/MODEL_CARD.md): a warm start (init_from) from the
# final checkpoint of run 4 (step 20000 of runs 3-4), with the pose loss through the differentiable
# least squares weighted 1.0 instead of 0.05. Runs 3-4 were the same config with weight_pose 0.05,
# lr 1e-3, init_from run 2's checkpoint at step 10334 (which added the wide structure-tensor inputs).
# Without those checkpoints, drop init_from to train this network from scratch.
train_dir: runs/data/train
val_dir: runs/data/val
out_dir: runs/train_s6
steps: 8000
batch_size: 12
crop: [128, 160]
lr: 0.0005
warmup_steps: 200
threads: 2
bf16: true
pose_start_step: 0
weight_pose: 1.0
val_every: 1000
checkpoint_minutes: 3
max_pool: 12000
blur_sampling: 0.0  # run 1: 6.0 (blur-weighted) for steps 0-4445, then 0.0 (uniform)
bootstrap_fraction: 0.5
net:
  widths: [24, 32, 48, 64, 96, 128]
  orientation_bins: 16
  length_bins: 14
  min_length: 0.3
  max_length: 80.0
  context_windows: [3, 7]
init_from: runs/train_s5/last.pt
