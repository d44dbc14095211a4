exposure_time: 0.012
exposure_stamp: start
fps: 30.0
num_frames: 12
seed: 101
preset: rotation
width: 320
height: 240
intrinsics:
  fx: 166.43515561894327
  fy: 165.96720997509235
  cx: 165.29169677047773
  cy: 124.85892061513536
distortion:
  model: plumb_bob
  coefficients:
  - -0.15
  - 0.02
  - 0.0
  - 0.0
  - 0.0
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
start_ns: 1700000000000000000
generator: blur_imu_ros.synth (physically rendered motion blur)
command: blur-imu-synth sequence --out distorted --seed 101 --preset rotation --exposure
  0.012 --compressed --lens plumb_bob=-0.15,0.02,0,0,0 --frames 12 --fps 30 --size
  320x240 --overwrite
