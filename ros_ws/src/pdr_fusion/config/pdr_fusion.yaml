# Parameters of the pdr_fusion node (ROS 2 parameters file; the offline runner reads the same
# file, so live and offline runs use the same values). Every key: meaning, unit, default;
# [ADVANCED] marks keys that rarely need touching. The models behind them: docs/pdr_fusion.md.
pdr_fusion:
  ros__parameters:
    # QoS reliability of the input subscriptions: best_effort matches both reliable and
    # best-effort publishers (phone bridges often publish sensor data best effort);
    # reliable never drops but only matches reliable publishers. Live only; read-only.
    # Default: best_effort. [ADVANCED]
    input_reliability: best_effort
    # History depth of the input subscriptions (messages). Default: 200. [ADVANCED]
    input_depth: 200

    # ---- The walker and the phone
    # Height of the user (m), input of the step-length model. Default: 1.75. Range: 0.5 ..
    # 2.5.
    user_height_m: 1.75
    # Body axis that points along the walking direction (contract base_link: x, the camera's
    # look direction; an Android phone held for texting: y). Default: x. One of: x, -x, y, -y,
    # z, -z.
    walk_axis: x
    # Step signal: vertical (f . up - g), magnitude (|f| - g), or auto (vertical with a gyro,
    # magnitude without). Default: auto. One of: auto, vertical, magnitude.
    step_signal: auto
    # SL = h (a f + b) + c: a (1/Hz). Default: 0.1297. Range: 0.0 .. 1.0. [ADVANCED]
    step_length_a: 0.1297
    # SL = h (a f + b) + c: b. Default: 0.1388. Range: -1.0 .. 1.0. [ADVANCED]
    step_length_b: 0.1388
    # SL = h (a f + b) + c: c (m). Default: 0.0508. Range: -1.0 .. 1.0. [ADVANCED]
    step_length_c: 0.0508

    # ---- Step detection (steps.py)
    # Low-pass corner of the step signal (Hz). Default: 3.0. Range: 0.5 .. 20.0. [ADVANCED]
    step_lowpass_hz: 3.0
    # Floor of the peak threshold (m/s^2). Default: 0.6. Range: 0.05 .. 10.0. [ADVANCED]
    step_threshold_min_mps2: 0.6
    # Peak threshold as a fraction of the mean of the last 4 step peaks. Default: 0.3. Range:
    # 0.0 .. 1.0. [ADVANCED]
    step_threshold_fraction: 0.3
    # Absolute minimum time between steps (s). Default: 0.25. Range: 0.05 .. 2.0. [ADVANCED]
    step_min_interval_s: 0.25
    # Minimum time between steps as a fraction of the median of the last 4 step periods.
    # Default: 0.6. Range: 0.0 .. 1.0. [ADVANCED]
    step_interval_fraction: 0.6
    # A longer pause ends a walking bout (s). Default: 1.5. Range: 0.3 .. 10.0. [ADVANCED]
    step_max_period_s: 1.5
    # Steps in rhythm before a bout's steps are emitted. Default: 4. Range: 1 .. 20.
    # [ADVANCED]
    step_min_walk_steps: 4
    # Relative deviation of a period from the bout's median period allowed before walking is
    # confirmed. Default: 0.25. Range: 0.01 .. 5.0. [ADVANCED]
    step_rhythm_tolerance: 0.25
    # A period longer than this times the median of the last 4 step periods breaks a
    # confirmed bout (slowing into a stop, handling the phone after a walk): that step starts
    # a new bout, emitted only once it is confirmed in turn (ratio). Default: 1.6. Range:
    # 1.05 .. 10.0. [ADVANCED]
    step_bout_break_ratio: 1.6

    # ---- Gravity direction (gravity.py)
    # Time constant of the accelerometer correction of the gyro-propagated gravity direction
    # (s). Default: 5.0. Range: 0.05 .. 100.0. [ADVANCED]
    gravity_tau_complementary_s: 5.0
    # Time constant of the gravity low-pass without a gyro (s). Default: 1.0. Range: 0.05 ..
    # 100.0. [ADVANCED]
    gravity_tau_lowpass_s: 1.0
    # | |f| - g | below which the accelerometer corrects gravity at full gain (m/s^2).
    # Default: 2.0. Range: 0.01 .. 50.0. [ADVANCED]
    gravity_dynamic_tolerance_mps2: 2.0

    # ---- Heading Kalman filter and magnetic disturbance detection (heading.py)
    # Angle random walk of the heading integration, incl. tilt and scale errors (deg/sqrt(s)).
    # Default: 0.1. Range: 0.0001 .. 10.0. [ADVANCED]
    gyro_noise_deg_rt_s: 0.1
    # Random walk of the vertical gyro bias (deg/s/sqrt(s)). Default: 0.006. Range: 0.0 ..
    # 10.0. [ADVANCED]
    gyro_bias_rw_deg_s_rt_s: 0.006
    # Initial sigma of the vertical gyro bias (deg/s). Default: 0.5. Range: 0.0001 .. 100.0.
    # [ADVANCED]
    gyro_bias_sigma0_deg_s: 0.5
    # Sigma of one magnetometer heading (deg). Default: 10.0. Range: 0.1 .. 180.0. [ADVANCED]
    mag_heading_sigma_deg: 10.0
    # Minimum time between magnetometer updates (s). Default: 0.1. Range: 0.0 .. 10.0.
    # [ADVANCED]
    mag_update_period_s: 0.1
    # Field magnitude deviation counted as disturbance (uT). Default: 3.0. Range: 0.01 ..
    # 100.0. [ADVANCED]
    mag_norm_tolerance_ut: 3.0
    # Inclination deviation counted as disturbance (deg). Default: 3.0. Range: 0.01 .. 90.0.
    # [ADVANCED]
    mag_dip_tolerance_deg: 3.0
    # Disagreement of magnetometer and gyro heading changes over mag_window_s counted as
    # disturbance (deg). Default: 4.0. Range: 0.01 .. 180.0. [ADVANCED]
    mag_gyro_tolerance_deg: 4.0
    # Window of the magnetometer/gyro consistency test (s). Default: 1.0. Range: 0.1 .. 10.0.
    # [ADVANCED]
    mag_window_s: 1.0
    # Innovation gate of magnetometer updates (chi-square, 1 dof). Default: 10.83. Range: 0.1
    # .. 1000000.0. [ADVANCED]
    mag_gate_chi2: 10.83
    # Reference field magnitude (uT); 0: learn it. Default: 0.0. Range: 0.0 .. 1000.0.
    mag_norm_ut: 0.0
    # Reference inclination (deg, down positive); used when mag_norm_ut > 0. Default: 0.0.
    # Range: -90.0 .. 90.0.
    mag_dip_deg: 0.0
    # Seconds of magnetometer data to start the heading and the learnt references from (s).
    # Default: 2.0. Range: 0.1 .. 60.0. [ADVANCED]
    mag_reference_s: 2.0
    # Window of the running medians of field magnitude and dip over gyro-consistent samples,
    # the learnt references (s): long enough that disturbances are a minority in it.
    # Default: 60.0. Range: 1.0 .. 3600.0. [ADVANCED]
    mag_reference_window_s: 60.0
    # Start the heading from all magnetometer samples, their spread in its variance, when
    # none agreed with the gyro and the references for this long (s). Default: 10.0. Range:
    # 0.1 .. 600.0. [ADVANCED]
    mag_start_timeout_s: 10.0
    # Prior sigma per axis of the residual hard-iron offset left by the phone's own
    # calibration, estimated with the gyro (uT); 0: not estimated. Default: 5.0. Range: 0.0
    # .. 1000.0. [ADVANCED]
    hard_iron_sigma0_ut: 5.0
    # Random walk of the hard-iron offset (uT/sqrt(s)). Default: 0.01. Range: 0.0 .. 10.0.
    # [ADVANCED]
    hard_iron_rw_ut_per_sqrt_s: 0.01
    # Time between the two magnetometer samples of a hard-iron pair (s). Default: 1.0.
    # Range: 0.05 .. 10.0. [ADVANCED]
    hard_iron_window_s: 1.0
    # Sigma per axis of one sample of a hard-iron pair: sensor noise plus the field's change
    # over the metre walked (uT). Default: 2.0. Range: 0.01 .. 100.0. [ADVANCED]
    hard_iron_pair_sigma_ut: 2.0
    # Innovation gate of a hard-iron pair (chi-square, 3 dof). Default: 11.34. Range: 0.1 ..
    # 1000000.0. [ADVANCED]
    hard_iron_gate_chi2: 11.34
    # Magnetic declination of the site (deg, east positive): prior of the map <- pdr_odom
    # rotation (map y = true north). Default: 0.0. Range: -180.0 .. 180.0.
    magnetic_declination_deg: 0.0

    # ---- Fusion filter: motion models, priors (fusion.py)
    # VIO relative position random walk per distance (m/sqrt(m)). Default: 0.06. Range: 0.0 ..
    # 10.0. [ADVANCED]
    vio_pos_noise_m_per_sqrt_m: 0.06
    # VIO relative position random walk per time (m/sqrt(s)). Default: 0.005. Range: 0.0 ..
    # 10.0. [ADVANCED]
    vio_pos_noise_m_per_sqrt_s: 0.005
    # VIO yaw drift random walk (deg/sqrt(s)). Default: 0.15. Range: 0.0 .. 100.0. [ADVANCED]
    vio_yaw_noise_deg_per_sqrt_s: 0.15
    # VIO yaw error per radian turned. Default: 0.005. Range: 0.0 .. 1.0. [ADVANCED]
    vio_yaw_noise_per_rad: 0.005
    # A faster VIO displacement is a jump (m/s). Default: 3.0. Range: 0.1 .. 100.0. [ADVANCED]
    vio_max_speed_mps: 3.0
    # A faster VIO rotation is a jump (deg/s). Default: 230.0. Range: 1.0 .. 5000.0.
    # [ADVANCED]
    vio_max_yaw_rate_dps: 230.0
    # Yaw uncertainty added at a VIO jump (deg). Default: 3.0. Range: 0.0 .. 180.0. [ADVANCED]
    vio_jump_yaw_sigma_deg: 3.0
    # After a VIO gap, a VIO/PDR yaw-change disagreement above this means the odom frame was
    # reset (deg). Default: 10.0. Range: 0.1 .. 180.0. [ADVANCED]
    vio_reset_yaw_tolerance_deg: 10.0
    # Step length noise, absolute part (m). Default: 0.08. Range: 0.0 .. 2.0. [ADVANCED]
    step_length_sigma_m: 0.08
    # Step length noise, relative part. Default: 0.1. Range: 0.0 .. 1.0. [ADVANCED]
    step_length_fraction: 0.1
    # Per-step heading noise of PDR (deg). Default: 3.0. Range: 0.0 .. 90.0. [ADVANCED]
    step_heading_sigma_deg: 3.0
    # Random walk of the map <- pdr_odom heading offset (deg/sqrt(s)). Default: 0.2. Range:
    # 0.0 .. 100.0. [ADVANCED]
    pdr_heading_rw_deg_per_sqrt_s: 0.2
    # Random walk of the step-length bias (m/sqrt(s)). Default: 0.002. Range: 0.0 .. 1.0.
    # [ADVANCED]
    length_bias_rw_m_per_sqrt_s: 0.002
    # Random walk of the walking-direction offset (deg/sqrt(s)). Default: 0.05. Range: 0.0 ..
    # 100.0. [ADVANCED]
    mount_rw_deg_per_sqrt_s: 0.05
    # Position random walk with IMU but no steps and no VIO (m/sqrt(s)). Default: 0.03. Range:
    # 0.0 .. 100.0. [ADVANCED]
    still_pos_noise_m_per_sqrt_s: 0.03
    # Position random walk with neither VIO nor IMU (m/sqrt(s)). Default: 1.5. Range: 0.0 ..
    # 100.0. [ADVANCED]
    blind_pos_noise_m_per_sqrt_s: 1.5
    # Step length vs VIO displacement noise (m). Default: 0.08. Range: 0.001 .. 5.0.
    # [ADVANCED]
    calib_length_sigma_m: 0.08
    # Step direction vs VIO displacement noise (deg). Default: 4.0. Range: 0.01 .. 90.0.
    # [ADVANCED]
    calib_direction_sigma_deg: 4.0
    # PDR heading vs VIO orientation noise (deg). Default: 2.0. Range: 0.01 .. 90.0.
    # [ADVANCED]
    calib_axis_sigma_deg: 2.0
    # Prior sigma of the map <- pdr_odom rotation (deg). Default: 20.0. Range: 0.1 .. 180.0.
    # [ADVANCED]
    heading_offset_sigma0_deg: 20.0
    # Prior sigma of the step-length bias (m). Default: 0.15. Range: 0.001 .. 5.0. [ADVANCED]
    length_bias_sigma0_m: 0.15
    # Prior sigma of the walking-direction offset (deg). Default: 15.0. Range: 0.01 .. 180.0.
    # [ADVANCED]
    mount_sigma0_deg: 15.0

    # ---- Absolute fixes: covariance handling and Mahalanobis gates
    # Floor added to every fix's position sigma (m). Default: 0.02. Range: 0.0 .. 100.0.
    # [ADVANCED]
    fix_min_sigma_m: 0.02
    # Floor of a fix's yaw sigma (deg). Default: 0.5. Range: 0.0 .. 90.0. [ADVANCED]
    fix_min_yaw_sigma_deg: 0.5
    # A fix's yaw with a larger sigma is ignored (deg). Default: 45.0. Range: 0.1 .. 180.0.
    # [ADVANCED]
    fix_max_yaw_sigma_deg: 45.0
    # Fixes older than this (against the filter time) are dropped (s). Default: 2.0. Range:
    # 0.0 .. 60.0.
    fix_max_age_s: 2.0
    # Without any yaw: distance between the first two fixes that starts the filter; also
    # the VIO-carried motion over which one source's rejected fixes must agree to restart
    # or overturn the filter (m). Default: 3.0. Range: 0.1 .. 1000.0. [ADVANCED]
    init_baseline_m: 3.0
    # Correlation time of one source's fix errors: a fix dt after the previous accepted one of
    # its source counts with its covariance times max(1, tau / dt) (s). Default: 1.0. Range:
    # 0.0 .. 3600.0. [ADVANCED]
    fix_correlation_time_s: 1.0
    # Fixes over which a source's covariance scale follows its normalised innovations
    # (adaptive R; 0: off). Default: 20.0. Range: 0.0 .. 1000000.0. [ADVANCED]
    fix_adaptive_window: 20.0
    # Largest factor on a source's reported covariance. Default: 100.0. Range: 1.0 ..
    # 1000000.0. [ADVANCED]
    fix_max_cov_scale: 100.0
    # Steady-state sigma of the plane matcher's slowly varying error, a state of the filter:
    # its fixes share the same planes' drift for tens of metres, so they are not independent
    # (m; 0: none). Default: 0.2. Range: 0.0 .. 100.0. [ADVANCED]
    plane_bias_sigma_m: 0.2
    # Correlation time of that error (s; first-order Gauss-Markov). Default: 30.0. Range:
    # 0.1 .. 1000000.0. [ADVANCED]
    plane_bias_time_s: 30.0
    # Steady-state sigma of the plane matcher's slowly varying yaw error (the same planes
    # give the same orientation error for tens of seconds; a state of the filter with
    # plane_bias_time_s; deg, 0: none, the default: 1.5 helped the simulator's seeds 0-9 a
    # little and hurt corridor_short, see docs/pdr_fusion.md). Default: 0.0. Range: 0.0 ..
    # 45.0. [ADVANCED]
    plane_yaw_bias_sigma_deg: 0.0
    # Steady-state sigma of the marker locator's slowly varying position error, a state of
    # the filter like the plane matcher's (its fixes share one heading tracker's and one
    # tag's error for tens of seconds) (m; 0: none; with marker_bias_from_data the largest
    # it can become). Default: 0.1. Range: 0.0 .. 100.0. [ADVANCED]
    marker_bias_sigma_m: 0.1
    # Steady-state sigma of the marker locator's slowly varying heading error, a state of
    # the filter: it enters the fix's yaw and, through the fix's own position-yaw
    # covariance (the lever arm), its position (deg; 0: none; with marker_bias_from_data the
    # largest it can become). Default: 10.0. Range: 0.0 .. 180.0. [ADVANCED]
    marker_yaw_bias_sigma_deg: 10.0
    # Correlation time of the marker locator's errors (s; first-order Gauss-Markov).
    # Default: 30.0. Range: 0.1 .. 1000000.0. [ADVANCED]
    marker_bias_time_s: 30.0
    # Experimental: the marker bias states' sigmas (marker_bias_sigma_m,
    # marker_yaw_bias_sigma_deg) are the largest they can become: each follows how far the
    # accepted marker fixes stay off the filter's prediction, one sign, over
    # marker_bias_time_s (covariance matching); false, the default: always the configured
    # sigmas (true lets a marker heading bias larger than the gate overturn the plane
    # matcher, see docs/pdr_fusion.md). Default: false. [ADVANCED]
    marker_bias_from_data: false
    # Huber weighting of accepted fixes: a fix whose normalised innovation exceeds this
    # chi-square probability counts with its covariance inflated until it meets it (1:
    # off). Default: 0.95. Range: 0.5 .. 1.0. [ADVANCED]
    fix_robust_prob: 0.95
    # Steady-state sigma of VIO's slowly varying position error per metre walked (scale
    # error, slow drift), a state of the filter: learnt while fixes come, it keeps
    # correcting VIO's displacement between them (a 2D vector, m/m; 0: none). Default:
    # 0.02. Range: 0.0 .. 1.0. [ADVANCED]
    vio_drift_sigma: 0.02
    # Correlation time of that error (s; first-order Gauss-Markov). Default: 25.0. Range:
    # 0.1 .. 1000000.0. [ADVANCED]
    vio_drift_time_s: 25.0
    # Steady-state sigma of VIO's yaw-rate bias, a state of the filter: learnt from yaw
    # fixes, it keeps turning the map <- odom rotation between them (deg/s; 0: none, the
    # default: with plane_yaw_bias_sigma_deg it helped only VIO + planes runs, see
    # docs/pdr_fusion.md). Default: 0.0. Range: 0.0 .. 10.0. [ADVANCED]
    vio_yaw_rate_bias_sigma_deg_s: 0.0
    # Correlation time of VIO's yaw-rate bias (s; first-order Gauss-Markov). Default:
    # 300.0. Range: 0.1 .. 1000000.0. [ADVANCED]
    vio_yaw_rate_bias_time_s: 300.0
    # This many consecutive, mutually consistent rejected fixes of one source, confirmed by
    # another source or by init_baseline_m of VIO-carried motion, restart the position from
    # them; as many, consistent with one another over init_baseline_m of VIO motion,
    # overturn a hypothesis that rests on one other source alone, quiet rule waived, with
    # their yaw when it follows VIO's turns (0: never). Default: 5. Range: 0 .. 1000.
    # [ADVANCED]
    reacquire_after_rejections: 5
    # No restart from a source while another source had a fix accepted this recently (s).
    # Default: 10.0. Range: 0.0 .. 3600.0. [ADVANCED]
    reacquire_quiet_s: 10.0
    # A start resting on one source is published once a fix of another source is accepted
    # with it, or after this long with no other source's fix rejected against it in that
    # time (s; 0: publish from the first fix). Default: 10.0. Range: 0.0 .. 3600.0.
    start_confirm_s: 10.0
    # Slack of the agreement between a re-acquiring source and the independent source that
    # confirms it (m). Default: 0.3. Range: 0.0 .. 100.0. [ADVANCED]
    reacquire_confirm_m: 0.3
    # Gate of /plane_matcher/fix: accept if the Mahalanobis distance is within this chi-square
    # probability. Default: 0.999. Range: 0.5 .. 0.999999999999.
    gate_prob_plane_matcher: 0.999
    # Gate of /marker_locator/fix (chi-square probability). Default: 0.999. Range: 0.5 ..
    # 0.999999999999.
    gate_prob_marker_locator: 0.999
    # Gate of /relocalization/fix (chi-square probability). Default: 0.999. Range: 0.5 ..
    # 0.999999999999.
    gate_prob_relocalization: 0.999

    # ---- Timeouts, diagnostics and frames
    # /imu/data is stale after this long without a message (s). Default: 0.5. Range: 0.01 ..
    # 60.0.
    imu_timeout_s: 0.5
    # /imu/mag is stale after this long (s). Default: 1.0. Range: 0.01 .. 60.0.
    mag_timeout_s: 1.0
    # /vio/odom is stale after this long; PDR takes over (s). Default: 0.5. Range: 0.01 ..
    # 60.0.
    vio_timeout_s: 0.5
    # A fix topic that has delivered is reported stale after this long without a fix (s).
    # Default: 60.0. Range: 0.1 .. 3600.0.
    fix_timeout_s: 60.0
    # Period of /diagnostics (s). Default: 1.0. Range: 0.1 .. 60.0.
    diagnostics_period_s: 1.0
    # Frame of /localization/odom and fixes. Default: map. [ADVANCED]
    map_frame: map
    # Child frame of /localization/map_to_odom. Default: odom. [ADVANCED]
    odom_frame: odom
    # Child frame of the odometry outputs. Default: base_link. [ADVANCED]
    base_frame: base_link
    # Frame of /pdr/steps and /pdr/odom. Default: pdr_odom. [ADVANCED]
    pdr_frame: pdr_odom
