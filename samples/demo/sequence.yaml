exposure_time: 0.01
exposure_stamp: start
fps: 30.0
num_frames: 300
seed: 27
preset: mixed
width: 320
height: 240
intrinsics:
  fx: 197.90309791875364
  fy: 197.1661632724449
  cx: 168.7628588493528
  cy: 111.70831559934227
encoding: rgb8
compressed: true
storage: sqlite3
frame_id: camera_optical_frame
topics:
  image: /camera/image_raw/compressed
  camera_info: /camera/camera_info
  ground_truth_imu: /ground_truth/imu
  ground_truth_twist: /ground_truth/twist
start_ns: 1700000000000000000
generator: blur_imu_ros.synth (physically rendered motion blur)
command: blur-imu-synth sequence --out demo --seed 27 --preset mixed --exposure 0.010
  --frames 300 --fps 30 --size 320x240 --compressed --jpeg-quality 75 --overwrite
