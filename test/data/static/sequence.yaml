exposure_time: 0.006
exposure_stamp: start
fps: 30.0
num_frames: 12
seed: 303
preset: static
width: 320
height: 240
intrinsics:
  fx: 285.24905390383884
  fy: 284.7745239657628
  cx: 151.10522173717408
  cy: 121.19765921907732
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
command: blur-imu-synth sequence --out static --seed 303 --preset static --exposure
  0.006 --frames 12 --fps 30 --size 320x240 --overwrite
