# blur-imu-train --config config/train_zoom.yaml  (keys: blur_imu_ros.training.train.TrainConfig)
# config/train_depth_full.yaml (run E) with the rendered rooms magnified by 1-1.6x (zoom): the same surfaces
# under blur up to 1.6x as long in px, a camera of longer focal length (models/TRAINING_NOTES.md, "Zoom");
# the same 6016 rendered rooms:
#   blur-imu-synth samples --out runs/data/depth_train --count 6016 --seed 41 --shard-size 64
#   blur-imu-synth samples --out runs/data/val --count 128 --seed 99001 --shard-size 64
train_dir: runs/data/depth_train
val_dir: runs/data/val
out_dir: runs/train_zoom
steps: 3500
batch_size: 12
crop: [224, 320]
zoom: [1.0, 1.6]
lr: 0.0003
warmup_steps: 200
threads: 2
bf16: false  # bfloat16 autocast is ~10x slower on CPUs without native bf16 (AVX2 only; docs/training.md)
pose_start_step: 0
weight_pose: 1.0
weight_depth_shape: 10.0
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
