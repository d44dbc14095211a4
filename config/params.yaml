# Parameters of blur_imu_node (docs/design.md "Node"), ROS 2 parameter-file format:
#   ros2 run blur_imu_ros node --ros-args --params-file config/params.yaml
# Every parameter with its default. Doubles must be written with a decimal point (500.0, not 500).
blur_imu_node:
  ros__parameters:
    # --- Model (read-only: loaded once at start-up)
    # ONNX flow+depth model meeting docs/design.md's contract; empty: the shipped model
    model_path: ""
    # onnxruntime execution providers in order of preference (CPU is always the last fallback)
    providers: ["CPUExecutionProvider"]
    # onnxruntime intra-op threads per inference thread (0: onnxruntime's default) (range [0, 256])
    num_threads: 1
    # threads that run the network and the solve on the newest frames at the same time (one per core) (range [1, 64])
    inference_workers: 2
    # threads of OpenCV's own pool for the image work (undistortion, resizing, tracking; 0: OpenCV's default, one per core): the inference threads already keep the cores busy (range [0, 256])
    opencv_threads: 1
    # rclpy executor that runs the callbacks: events (rclpy.experimental.EventsExecutor, far less Python per message; single_threaded where this rclpy lacks it) or single_threaded (SingleThreadedExecutor) (events | single_threaded; read-only)
    executor: "events"
    # --- Inputs (image_transport and qos_reliability are read-only)
    # subscribe to 'image' (raw) or 'image/compressed' (jpeg/png) (raw | compressed; read-only)
    image_transport: "raw"
    # reliability of the image and camera_info subscriptions (sensor-data QoS otherwise) (best_effort | reliable; read-only)
    qos_reliability: "best_effort"
    # images with more pixels (width*height) are rejected (range [64, 1073741824])
    max_image_pixels: 16777216
    # --- Camera (changeable at run time)
    # shutter open time tau (s) (range [1e-06, 1.0])
    exposure_time: 0.01
    # what an image's header.stamp marks: the shutter opening (start), middle or end of the exposure (start | middle | end)
    exposure_stamp: "start"
    # fallback focal length x (px) when no calibrated camera_info arrives; 0: unset (range [0.0, 10000000.0])
    fx: 0.0
    # fallback focal length y (px); 0: unset (range [0.0, 10000000.0])
    fy: 0.0
    # fallback principal point x (px); -1: image centre (width-1)/2 (range [-1.0, 10000000.0])
    cx: -1.0
    # fallback principal point y (px); -1: image centre (height-1)/2 (range [-1.0, 10000000.0])
    cy: -1.0
    # the images are already rectified (image_proc's image_rect): no undistortion, intrinsics from camera_info P; false: undo camera_info's distortion (plumb_bob, rational_polynomial, equidistant)
    input_rectified: false
    # rolling-shutter readout (s): row r starts readout_time*r/height after row 0 (line time x rows); 0: global shutter (range [0.0, 0.999])
    readout_time: 0.0
    # --- Estimator (changeable at run time)
    # fused: the frame's blur and its registrations to the neighbouring frames in one solve; blur: the frame's blur alone (the paper's method); frames: the registrations alone (fused | blur | frames)
    estimator: "fused"
    # direction-of-time check: previous and next frame, previous only, or none (three_frame | previous_only | none)
    disambiguation: "three_frame"
    # a longer interval between image stamps (s) starts a new stream (range [0.001, 3600.0])
    max_frame_gap: 0.5
    # fraction of the flow grid dropped at each border before the solve (range [0.0, 0.499])
    border_crop: 0.05
    # use every k-th flow grid point in the solve (range [1, 64])
    sample_stride: 1
    # IRLS loss of the motion-field solve (none | huber | cauchy)
    robust_loss: "cauchy"
    # scale of the robust loss (px of the flow grid) (range [1e-06, 1000.0])
    robust_scale: 1.0
    # stddev of a zero-mean prior on the linear velocity in the solve (m/s); 0: no prior (range [0.0, 1000.0])
    linear_velocity_prior: 0.3
    # stddev of a zero-mean prior on the angular velocity in the solve (rad/s); 0: no prior (range [0.0, 1000.0])
    angular_velocity_prior: 1.5
    # |photometric margin| below which the direction of motion counts as ambiguous (range [0.0, 0.999])
    ambiguity_threshold: 0.02
    # factor on the least-squares covariance (range [1e-06, 1000000.0])
    covariance_scale: 400.0
    # floor of the reported angular stddev (rad/s) (range [1e-09, 1000.0])
    min_angular_stddev: 0.005
    # floor of the reported linear stddev (m/s) (range [1e-09, 1000.0])
    min_linear_stddev: 0.005
    # --- Outputs
    # frame_id of the outputs; empty: the image's (its optical frame)
    frame_id: ""
    # rotation from the camera optical frame into the output frame: quaternion x y z w or a row-major 3x3 matrix (9 values); rotates velocities and covariances
    output_frame_rotation: [0.0, 0.0, 0.0, 1.0]
    # also publish debug/flow (colour-coded, rgb8) and debug/depth (32FC1, m)
    publish_debug: false
    # diagnostics report ERROR after this long without an image (s) (range [0.01, 3600.0])
    image_timeout: 2.0
    # period of the /diagnostics status (s) (range [0.05, 60.0]; read-only)
    diagnostic_period: 1.0
