# blur-imu-train --config config/train_photo.yaml  (keys: blur_imu_ros.training.train.TrainConfig)
# Fine-tuning of the shipped model on rooms textured with the photo bank (docs/textures.md, `make textures`):
# a warm start from models/blur_imu_unet.onnx (its BatchNorm statistics frozen, as folded into it), the pose
# loss through the differentiable least squares weighted 1.0 from the start, bootstrap crops cut from the
# bank's train split. Data:
#   blur-imu-synth samples --out runs/data/photo_train --count 8192 --seed 21 --shard-size 128 \
#       --texture-dir data/textures/photos
#   blur-imu-synth samples --out runs/data/photo_val --count 128 --seed 99021 --shard-size 128 \
#       --texture-dir data/textures/photos --texture-split validation
train_dir: runs/data/photo_train
val_dir: runs/data/photo_val
out_dir: runs/train_photo
steps: 8000
batch_size: 12
crop: [128, 160]
lr: 0.0003
warmup_steps: 200
threads: 1
bf16: true
pose_start_step: 0
weight_pose: 1.0
val_every: 1000
checkpoint_minutes: 3
max_pool: 12000
blur_sampling: 0.0
bootstrap_fraction: 0.5
texture_dirs: [data/textures/photos]
net:
  widths: [24, 32, 48, 64, 96, 128]
  orientation_bins: 16
  length_bins: 14
  min_length: 0.3
  max_length: 80.0
  context_windows: [3, 7]
init_from: models/blur_imu_unet.onnx
