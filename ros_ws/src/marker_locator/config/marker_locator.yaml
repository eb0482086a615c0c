# Parameters of the marker_locator node (ROS 2 parameters file; the offline runner reads the
# same file, so live and offline runs use the same values). The node detects the tags of the
# marker table (/map/markers, from map_server) in the camera frames and publishes
# /marker_locator/fix (geometry_msgs/PoseWithCovarianceStamped, base_link in map) for each
# frame that gives one. Everything is explained in docs/marker_locator.md.
marker_locator:
  ros__parameters:
    # QoS reliability of the input subscriptions: best_effort matches both reliable and
    # best-effort publishers (phone bridges often publish sensor data best effort);
    # reliable never drops but only matches reliable publishers. Live only; read-only.
    # Default: best_effort. [ADVANCED]
    input_reliability: best_effort
    # History depth of the input subscriptions (messages). Default: 200. [ADVANCED]
    input_depth: 200

    # --- estimator -------------------------------------------------------------------
    # Distance estimator of the published fix: pinhole (d = f W / w on the tag's longest
    # side), mlp (the distance network, 11-8-1) or pnp (space resection, the camera pose from
    # the corners). Default: mlp.
    method: mlp
    # Distance network file (JSON, made by `./indoorloc marker train`); empty: the packaged
    # default model (trained on simulated 640x480 frames). Default: "".
    model_file: ""
    # Covariance calibration (JSON, made by `./indoorloc marker calibrate`); empty: the
    # packaged default (calibrated on simulated recordings). Default: "".
    covariance_file: ""

    # --- detection -------------------------------------------------------------------
    # Fiducial family: tag36h11 (the contract's default), tag36h10, tag25h9, tag16h5,
    # aruco_original, aruco_mip_36h12 or aruco_NxN_K (N 4-7, K 50/100/250/1000).
    # Default: tag36h11.
    tag_family: tag36h11
    # Reject a tag whose code needed more corrected bits (0 .. the family's maximum: 5 for
    # tag36h11). Fewer: fewer wrong ids, fewer far detections. Default: 3.
    max_corrected_bits: 3
    # Reject a tag whose image perimeter is smaller, pixels (4 .. 10000). 32 px is a 0.25 m
    # tag at about 15 m with fx = 500. Default: 32.0.
    min_perimeter_px: 32.0
    # Sub-pixel corner refinement window, in tag modules (cells) (0.05 .. 5); OpenCV's own
    # default 0.3 leaves ~0.75 px corner errors on small tags. Default: 1.0. [ADVANCED]
    refine_window_modules: 1.0
    # Cap of the refinement half-window, pixels (1 .. 50). Default: 5. [ADVANCED]
    refine_window_max_px: 5
    # Ignore tags with a corner closer than this to the image border, pixels (0 .. 100).
    # Default: 3. [ADVANCED]
    border_distance_px: 3

    # --- heading and attitude --------------------------------------------------------
    # Heading for the pinhole and mlp fixes: auto (the tags' own heading, fused with the IMU
    # orientation when /imu/data carries one, else with the gyro-carried heading of earlier
    # sightings), tag (the tags' own only), imu (the IMU orientation, else the tags) or pdr
    # (/pdr/odom's yaw, else the tags; opt-in: pdr_fusion also consumes these fixes, and
    # live and offline runs then differ by pdr_fusion's timing). Default: auto.
    heading_source: auto
    # Map yaw of the x axis of the IMU orientation's world frame, degrees (-360 .. 360).
    # Android's rotation vector is east-north-up with magnetic north: minus the local
    # declination (east positive) for a true-north map. Default: 0.0.
    imu_yaw_offset_deg: 0.0
    # Map yaw of pdr_odom's x axis (magnetic east), degrees (-360 .. 360): minus the
    # declination (east positive) for a true-north map. Default: 0.0.
    pdr_yaw_offset_deg: 0.0
    # Sigma of an external heading whose message gives no yaw variance, degrees
    # (0.01 .. 180). Default: 5.0.
    heading_sigma_deg: 5.0
    # External headings older than this are not used, seconds (0 .. 60). Default: 1.0.
    # [ADVANCED]
    heading_max_age_s: 1.0
    # The heading tracker: carry the confident tag headings by /vio/odom's rotation or the
    # bias-corrected gyro (a small Kalman filter that learns the gyro bias) to resolve
    # later ambiguous views and, in auto, to fuse with the tags' heading.
    # Default: true.
    track_heading: true
    # How long after its last update a carried heading is used, seconds (0 .. 3600).
    # Default: 60.0. [ADVANCED]
    track_max_age_s: 60.0
    # The carried heading is a small Kalman filter (docs/marker_locator.md, section 4): its
    # state is the heading, the gyro bias (3 axes, rad/s) and the gyro scale error; every
    # confident tag heading corrects the heading and teaches the bias; its sigma grows from
    # the bias uncertainty and the gyro noise. With /vio/odom fresh, VIO's rotation between
    # frames carries the heading instead of the gyro.
    # Angle random walk of the gyro, degrees per sqrt(second) (0 .. 10). Phone MEMS gyros
    # (BMI160 / LSM6DS class) are 0.005-0.01. Default: 0.01. [ADVANCED]
    track_gyro_noise_deg_per_sqrt_s: 0.01
    # Prior sigma of each axis of the gyro bias before tag headings teach it, degrees per
    # second (0 .. 30). A raw phone gyro: ~1 (0.3-1 is common; unknown until learnt).
    # Default: 1.0.
    track_gyro_bias_sigma_deg_per_s: 1.0
    # Random walk of the gyro bias, degrees per second per sqrt(second) (0 .. 1).
    # Default: 0.002. [ADVANCED]
    track_gyro_bias_rw_deg_per_s_sqrt_s: 0.002
    # Prior sigma of the gyro's scale-factor error, a fraction (0 .. 0.5). Default: 0.01.
    # [ADVANCED]
    track_gyro_scale_sigma: 0.01
    # Yaw random walk of a heading carried by /vio/odom's rotation between frames, degrees
    # per sqrt(second) (0 .. 10); chosen on simulator seeds 0-2 (0.2 / 0.5 / 1.0 tried).
    # Default: 0.5. [ADVANCED]
    track_vio_yaw_noise_deg_per_sqrt_s: 0.5
    # Correlation time of the heading error that successive views of the same tags share
    # (the tracker's state c; its share of the variance, tag_yaw_corr, is calibrated in the
    # covariance file), seconds (0.01 .. 3600). Chosen on simulator seeds 0-2: the
    # correlation of the normalised errors was 0.76 / 0.70 / 0.63 / 0.46 / 0.39 at
    # 0.25 / 1 / 2 / 4.5 / 9 s apart. Default: 10.0. [ADVANCED]
    track_tag_error_tau_s: 10.0
    # /vio/odom older than this no longer carries the heading: the gyro does, seconds
    # (0 .. 10). Default: 0.2. [ADVANCED]
    track_vio_timeout_s: 0.2
    # Time constant of the gravity filter (complementary with the gyro, low-pass without),
    # seconds (0.01 .. 60). Default: 1.0. [ADVANCED]
    gravity_tau_s: 1.0
    # An IMU gap longer than this restarts the gravity filter and ends the carried heading,
    # seconds (0.01 .. 10). Default: 0.5. [ADVANCED]
    gravity_max_gap_s: 0.5
    # Accuracy of the estimated gravity direction, degrees (0.01 .. 45): the weight of the
    # tilt prior in the resection and the fixes' roll/pitch sigma. Default: 1.5. [ADVANCED]
    tilt_sigma_deg: 1.5

    # --- ambiguity and acceptance ----------------------------------------------------
    # One of the two resection poses of a tag wins when its chi-square is lower by this much
    # (0 .. 1000). 16 picked a wrong pose in 1 of ~1270 simulated decisions, 9 in 10 of ~1390
    # (docs/marker_locator.md). Default: 16.0. [ADVANCED]
    ambiguity_margin_chi2: 16.0
    # Two remaining poses closer than this many sigmas (Mahalanobis, horizontal position)
    # are merged into one fix; further apart the frame gives no fix (0 .. 100).
    # Default: 2.0. [ADVANCED]
    ambiguity_max_sigma: 2.0
    # Tags nearer than this are not used, metres (0 .. 100). Default: 0.2.
    min_distance_m: 0.2
    # Tags further than this are not used, metres (0.1 .. 1000). Default: 15.0.
    max_distance_m: 15.0
    # Fixes with a larger horizontal sigma (larger axis) are withheld, metres
    # (0.01 .. 1000). Default: 5.0.
    max_sigma_m: 5.0

    # --- camera mounting -------------------------------------------------------------
    # Camera centre in base_link, metres (-10 .. 10). Default: 0.0 (the contract's).
    camera_x_m: 0.0
    camera_y_m: 0.0
    camera_z_m: 0.0
    # The camera turned from the contract mounting (optical axis along base_link +x, image
    # x to base_link -y) about base_link's x, y, z axes (R = Rz Ry Rx), degrees
    # (-360 .. 360). E.g. camera_yaw_deg: 180 for a camera looking backwards.
    # Default: 0.0.
    camera_roll_deg: 0.0
    camera_pitch_deg: 0.0
    camera_yaw_deg: 0.0

    # --- misc ------------------------------------------------------------------------
    # Images received without any /camera/camera_info before the node warns (1 .. 10000).
    # Default: 5. [ADVANCED]
    camera_info_grace: 5
    # Frame of the published fix. Read-only. Default: map. [ADVANCED]
    frame_id: map
