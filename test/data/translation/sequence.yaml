exposure_time: 0.02
exposure_stamp: start
fps: 30.0
num_frames: 12
seed: 7
preset: translation
width: 320
height: 240
intrinsics:
  fx: 208.50167280488495
  fy: 210.1580676441518
  cx: 156.86827658852272
  cy: 113.08773876094763
encoding: rgb8
compressed: false
storage: sqlite3
frame_id: camera_optical_frame
topics:
  image: /camera/image_raw
  camera_info: /camera/camera_info
  ground_truth_imu: /ground_truth/imu
  ground_truth_twist: /ground_truth/twist
start_ns: 1700000000000000000
generator: blur_imu_ros.synth (physically rendered motion blur)
command: blur-imu-synth sequence --out translation --seed 7 --preset translation --exposure
  0.020 --frames 12 --fps 30 --size 320x240 --overwrite
