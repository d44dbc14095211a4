# blur-imu-train --config config/train.yaml  (keys: blur_imu_ros.training.train.TrainConfig)
train_dir: runs/data/train
val_dir: runs/data/val
out_dir: runs/train
steps: 16000
batch_size: 12
crop: [128, 160]
lr: 0.002
warmup_steps: 300
threads: 1
pose_start_step: 5000
weight_pose: 0.05
val_every: 1000
checkpoint_minutes: 3
max_pool: 8000
blur_sampling: 0.0  # the shipped model: 6.0 (blur-weighted) for steps 0-4445, then 0.0 (uniform) to 8000
bootstrap_fraction: 0.5
net:
  widths: [24, 32, 48, 64, 96, 128]
  orientation_bins: 16
  length_bins: 14
  min_length: 0.3
  max_length: 80.0
