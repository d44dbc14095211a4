exposure_time: 0.01
exposure_stamp: start
fps: 30.0
num_frames: 12
seed: 505
preset: mixed
width: 320
height: 240
intrinsics:
  fx: 177.6452501184927
  fy: 178.3676911272202
  cx: 163.5520552713837
  cy: 107.77557252066268
distortion: null
readout_time: 0.0
encoding: rgb8
compressed: true
storage: sqlite3
frame_id: camera_optical_frame
topics:
  image: /camera/image_raw/compressed
  camera_info: /camera/camera_info
  ground_truth_imu: /ground_truth/imu
  ground_truth_twist: /ground_truth/twist
  depth: /camera/aligned_depth_to_color/image_raw
start_ns: 1700000000000000000
textures:
  seed: 0
  procedural: 48
  skimage_photos: true
  photo_dirs: []
  split: validation
  procedural_share: 0.2
  tiles_per_photo: 4
generator: blur_imu_ros.synth (physically rendered motion blur)
command: blur-imu-synth sequence --out rgbd --seed 505 --preset mixed --exposure 0.010
  --compressed --depth --frames 12 --fps 30 --size 320x240 --overwrite
