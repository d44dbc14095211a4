# blur-imu-train --config config/train_depth.yaml  (keys: blur_imu_ros.training.train.TrainConfig)
# A fine-tune of the shipped model for the shape of its depth (models/TRAINING_NOTES.md, "Depth shape"): the same
# losses as its last run plus the scale-free log-depth variance (weight_depth_shape), from the ONNX model
# itself (BatchNorm statistics frozen), on 6016 rendered rooms:
#   blur-imu-synth samples --out runs/data/depth_train --count 6016 --seed 41 --shard-size 64
#   blur-imu-synth samples --out runs/data/val --count 128 --seed 99001 --shard-size 64
train_dir: runs/data/depth_train
val_dir: runs/data/val
out_dir: runs/train_depth
steps: 6000
batch_size: 12
crop: [128, 160]
lr: 0.0003
warmup_steps: 200
threads: 1
bf16: true
pose_start_step: 0
weight_pose: 1.0
weight_depth_shape: 4.0
val_every: 1000
checkpoint_minutes: 3
max_pool: 6016
blur_sampling: 0.0
bootstrap_fraction: 0.5
net:
  widths: [24, 32, 48, 64, 96, 128]
  orientation_bins: 16
  length_bins: 14
  min_length: 0.3
  max_length: 80.0
  context_windows: [3, 7]
init_from: models/blur_imu_unet.onnx
