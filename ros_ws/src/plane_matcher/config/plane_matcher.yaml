# Parameters of the plane_matcher node (ROS 2 parameters file; the offline runner reads the same
# file, so live and offline runs use the same values). Every parameter is read when the node
# starts (read-only). The algorithm and the meaning of each step: docs/plane_matcher.md.
plane_matcher:
  ros__parameters:
    # ------------------------------------------------------------------ node
    # QoS reliability of the input subscriptions: best_effort matches both reliable and
    # best-effort publishers (phone bridges often publish sensor data best effort);
    # reliable never drops but only matches reliable publishers. Live only; read-only.
    # Default: best_effort. [ADVANCED]
    input_reliability: best_effort
    # History depth of the input subscriptions (messages). Default: 200. [ADVANCED]
    input_depth: 200
    # Frame of the map: header of /plane_matcher/fix and parent of /plane_matcher/map_to_odom.
    # Default: map. [ADVANCED]
    map_frame: map
    # Frame of the VIO: /vio/planes markers in another frame are dropped (and counted);
    # child of /plane_matcher/map_to_odom. Default: odom. [ADVANCED]
    odom_frame: odom
    # Minimum time between two matches (s, recording/ROS time). A /vio/planes update that
    # arrives sooner is merged into the next match, run on a later message. 0 = match on
    # every update. Default: 0.4.
    match_interval_s: 0.4
    # A match needs a VIO pose at most this old (s) relative to the planes update; else it
    # waits for the next /vio/odom. Default: 0.5. [ADVANCED]
    max_vio_age_s: 0.5
    # Seed of the random draws of detected pairs: results are reproducible. Default: 0.
    # [ADVANCED]
    seed: 0

    # ------------------------------------------------------------------ transform
    # rigid: x, y, yaw (VIO is metric; the default). similarity: x, y, yaw and scale.
    # Default: rigid.
    transform_model: rigid
    # similarity only: standard deviation of the prior on ln(scale) around 1 (-).
    # Default: 0.05. [ADVANCED]
    scale_prior_sigma: 0.05

    # ------------------------------------------------------------------ working set
    # Planes within this distance of the device (in odom) take part in a match (m).
    # Default: 20.0.
    working_radius_m: 20.0
    # At most this many planes per match, the most informative (length / sigma^2).
    # Default: 40.
    max_planes: 40
    # Detected planes shorter than this are ignored (m). Default: 0.3.
    min_plane_length_m: 0.3
    # Planes whose line was registered more than this distance walked ago are ignored (m);
    # by then their sigma is about 1 m. Default: 50.0. [ADVANCED]
    max_plane_path_m: 50.0
    # Noise of a freshly registered plane's endpoints across its line (m); also the
    # reference of the reliability weights (a fresh plane counts 1). Default: 0.05.
    plane_noise_m: 0.05
    # Noise added per metre walked since a plane's line was registered: VIO drift moves the
    # odom frame under old planes. sigma = hypot(plane_noise_m, plane_drift_per_m * d) (m/m).
    # Default: 0.02.
    plane_drift_per_m: 0.02
    # A plane the detector re-observed (an ADD that extends it: the detector extends a plane
    # only through a view within its association tolerance of the plane's line, so the
    # drift across it since then is bounded) counts as no older than this plus the metres
    # walked since, both for its sigma above and for max_plane_path_m: a wall seen again on
    # a second lap stays in the working set. A large value (1e9) turns this off (m).
    # Default: 5.0. [ADVANCED]
    reobserved_age_m: 5.0
    # The published covariance (not the matching) counts the drift all old planes share at
    # the rate VIO really drifts, measured from the change of the accepted transforms
    # between two of them this far apart in metres walked (up to twice it; drift_rate.py);
    # it starts from plane_drift_per_m. 0 = keep plane_drift_per_m (m). Default: 10.0.
    drift_pair_m: 10.0
    # The measured drift rate is a running average over about this distance walked (m).
    # Default: 30.0.
    drift_average_m: 30.0
    # VIO drift is correlated (linear in the distance walked, not sqrt): along a direction
    # that no fresh plane (registered in the last few metres) has constrained for D metres
    # walked, e.g. along a corridor whose only cross walls were seen long ago, the fix's
    # published position sigma is at least sqrt(2) x the measured per-axis drift rate x D
    # (all of the drift may lie along the track: a VIO scale error;
    # drift_rate.StaleDirections). The tracker's own estimate, window and gates are not
    # changed. false = the match's own covariance only. Default: true. [ADVANCED]
    stale_drift_cov: true
    # A plane update that turns its line by more than this re-registers it (deg); a plane that
    # only grows along its line keeps its registration. Default: 0.5. [ADVANCED]
    line_change_deg: 0.5
    # ... or that moves its line sideways by more than this (m). Default: 0.02. [ADVANCED]
    line_change_m: 0.02

    # ------------------------------------------------------------------ pairs (steps 1-3)
    # Two detected planes form a pair when their lines differ by at least this (deg).
    # Default: 45.0.
    min_pair_angle_deg: 45.0
    # ... and their segments are at most this far apart (m). Default: 6.0.
    pair_max_spacing_m: 6.0
    # A model pair matches a detected pair when their line-angle differences agree within
    # this (deg). Default: 5.0.
    pair_angle_tol_deg: 5.0
    # ... and the detected spacing lies in the model pair's spacing range within this (m).
    # Default: 0.5.
    pair_spacing_tol_m: 0.5
    # Detected pairs drawn per match. Default: 12. [ADVANCED]
    max_det_pairs: 12
    # Hypothesis clusters scored per match, at most. Default: 400. [ADVANCED]
    max_hypotheses: 400

    # ------------------------------------------------------------------ scoring (steps 4-7)
    # A transformed detection is an inlier of a model segment when the lines differ by less
    # than this (deg) ... Default: 5.0.
    inlier_angle_tol_deg: 5.0
    # ... its endpoints lie within this distance of the segment's line (RMS, m) ...
    # Default: 0.3.
    inlier_dist_tol_m: 0.3
    # ... and at least this fraction of its length lies inside the segment's extent (-).
    # Default: 0.5.
    min_overlap: 0.5
    # The model extent is lengthened by this at both ends for the overlap (m). Default: 0.2.
    # [ADVANCED]
    extent_tol_m: 0.2
    # A match needs at least this many inlier planes. Default: 4.
    min_inliers: 4
    # ... and this inlier support: inliers weighted by their reliability min(1,
    # plane_noise_m / sigma), so a fresh plane counts 1, a stale one less (-). Default: 2.0.
    min_support: 2.0
    # ... but while tracking, a match needs only this inlier support (with min_inliers,
    # min_fresh_fraction and the prior's gate still applied): the detector registers a
    # wall's line once and only extends it, so on a long straight every wall ages with the
    # distance walked and the support of a good lock decays below min_support although its
    # inliers agree with the prior; relocking (min_support) is what needs the margin (-).
    # Default: 0.5.
    track_min_support: 0.5
    # ... and at least this fraction of the fresh planes (reliability weight >= 0.5, i.e.
    # registered in the last few metres) must be inliers: a transform only old planes
    # support no longer describes where the device is (-). Default: 0.5.
    min_fresh_fraction: 0.5

    # ------------------------------------------------------------------ refinement
    # Distinct best hypothesis clusters refined by least squares in a local search.
    # Default: 3. [ADVANCED]
    refine_top: 3
    # ... and after a global search, whose refined rivals decide the ambiguity test.
    # Default: 6. [ADVANCED]
    refine_top_global: 6
    # Gauss-Newton iterations, each re-associating the detections. Default: 5. [ADVANCED]
    refine_iterations: 5
    # Huber threshold of the robust least squares (sigmas). Default: 2.0. [ADVANCED]
    huber_k: 2.0
    # Refine with one-sided extent residuals too: a detected plane lies within its wall (or
    # chain of collinear walls). This is what fixes the position along a corridor. Default: true.
    extent_constraints: true
    # Noise of a detected plane's extent ends (m). Default: 0.1. [ADVANCED]
    extent_noise_m: 0.1
    # Collinear walls separated by gaps up to this form one chain for the extent and overlap
    # tests (a detector may merge coplanar walls across a door) (m). Default: 1.0. [ADVANCED]
    chain_gap_m: 1.0
    # A direction the planes constrain worse than this (m, yaw and scale at a 5 m lever) is
    # taken from the prior alone (a corridor's length with only parallel walls in view).
    # Default: 2.0. [ADVANCED]
    null_sigma_m: 2.0

    # ------------------------------------------------------------------ ambiguity, time
    # A distinct rival with at least this fraction of the best candidate's quality makes a
    # match ambiguous: no fix (a wrong lock is worse than none) (-). Default: 0.8.
    ambiguity_ratio: 0.8
    # Candidates are distinct when their device positions differ by more than this (m) ...
    # Default: 1.0.
    ambiguity_separation_m: 1.0
    # ... or their headings by more than this (deg). Default: 10.0.
    ambiguity_separation_deg: 10.0
    # Lost: a candidate must stay among the best, consistent with itself, this many updates
    # (with no rival close to it over them) before the matcher locks onto it. Default: 3.
    confirm_updates: 3
    # Tracking: a clearly better candidate inconsistent with the prior must win this many
    # updates in a row to replace it. Default: 4.
    switch_updates: 4
    # Tracking: this many updates in a row without an acceptable match make the matcher
    # lost (global relocalization). Default: 6.
    lost_after_updates: 6
    # Lost because the matches stopped fitting (not ended by the outside sources): the
    # lock's last estimate, carried by VIO with the drift model, chooses among the
    # candidates as an outside prior does, until its position sigma exceeds
    # max_prior_sigma_m. Default: true.
    lost_memory: true
    # Mahalanobis gate (chi-square, 3 dof) of a match against the propagated prior (-).
    # Default: 16.3 (99.9 %). [ADVANCED]
    gate_chi2: 16.3
    # A prior looser than this position sigma (m) is dropped for a global search.
    # Default: 3.0. [ADVANCED]
    max_prior_sigma_m: 3.0
    # Prior growth between matches: position random walk (m per sqrt(m) walked).
    # Default: 0.05.
    drift_xy_m_per_sqrt_m: 0.05
    # Prior growth: heading random walk (deg per sqrt(m) walked). Default: 0.3.
    drift_yaw_deg_per_sqrt_m: 0.3
    # Prior growth: heading random walk while standing (deg per sqrt(s)). Default: 0.02.
    # [ADVANCED]
    drift_yaw_deg_per_sqrt_s: 0.02
    # Prior growth: scale random walk (similarity only; per sqrt(m) walked).
    # Default: 0.002. [ADVANCED]
    drift_scale_per_sqrt_m: 0.002
    # Local search window: the prior's uncertainty times this (sigmas). Default: 3.0.
    # [ADVANCED]
    window_sigmas: 3.0
    # Local search window cap (m). Default: 3.0. [ADVANCED]
    window_max_m: 3.0
    # Local search heading window cap (deg). Default: 20.0. [ADVANCED]
    window_max_yaw_deg: 20.0
    # Tracking fast path: with a prior tighter than this (position sigma, m) the prior is
    # refined directly, without hypotheses ... Default: 0.3. [ADVANCED]
    fast_sigma_m: 0.3
    # ... except every this many updates, which run the full local search and its ambiguity
    # test; 1 = never take the fast path. Default: 4. [ADVANCED]
    verify_every: 4
    # A fast-path result with less than this fraction of the last full search's support
    # runs the full search in the same update (-). Default: 0.7. [ADVANCED]
    fast_min_ratio: 0.7
    # /plane_matcher/fix is published only when its position sigma is at most this (m);
    # /plane_matcher/map_to_odom is published for every accepted match. Default: 1.0.
    max_fix_sigma_m: 1.0

    # ------------------------------------------------------------------ outside priors
    # Sources independent of the plane fixes that may break a tie the planes cannot: when
    # relocalizing, a candidate whose likelihood under these priors is prior_decisive_ratio
    # times smaller than that of the top candidate they fit best is ruled out (a 180 deg
    # twin of a symmetric corridor). They never move an estimate and are not used while
    # tracking. /localization/odom is NOT a source: it is made from the plane fixes.
    # docs/plane_matcher.md, "Outside priors".
    # Use the heading of /pdr/odom (pdr_fusion's dead reckoning: gyro + magnetometer, which
    # never reads a plane fix). Default: true.
    prior_pdr_heading: true
    # Use /marker_locator/fix (a tag sighting: position and yaw, in map_frame). Default: true.
    prior_marker_fix: true
    # Map yaw of pdr_odom's x axis (magnetic east), deg: minus the site's magnetic
    # declination (east positive; pdr_fusion's magnetic_declination_deg) for a plan whose y
    # is true north, plus the plan's own rotation; marker_locator's pdr_yaw_offset_deg has
    # the same meaning. Default: 0.0.
    pdr_yaw_offset_deg: 0.0
    # Sigma of an outside heading, at least (deg): /pdr/odom's heading (its own variance
    # when larger) and a marker fix's yaw. Generous: magnetometers indoors are often 10-30 deg
    # off near steel. Default: 25.0.
    prior_heading_sigma_deg: 25.0
    # Sigma of an outside position, at least (m): a marker fix's position covariance is
    # raised to it. Default: 1.0.
    prior_position_sigma_m: 1.0
    # Outside priors older than this at a match are not used (s); a used one is carried to
    # the match through VIO, its sigma grown by the drift_* random walks. Default: 5.0.
    prior_max_age_s: 5.0
    # Likelihood ratio (-) at which a prior rules out a candidate in favour of the top
    # candidate it fits best (which must pass gate_chi2 against it). Default: 100.0.
    # [ADVANCED]
    prior_decisive_ratio: 100.0
    # The top candidates a prior may choose from: quality at least this fraction of the
    # best's, i.e. candidates the planes rate as good as the best (the twins of a symmetric
    # building tie). Looser lets a prior pick a worse candidate while the right one is
    # missing from the search (-). Default: 0.9. [ADVANCED]
    prior_tie_ratio: 0.9

    # ------------------------------------------------------------------ model
    # Spacing of the points sampled along the model's segments for its spatial index (m).
    # Default: 0.5. [ADVANCED]
    index_step_m: 0.5
    # Model segments shorter than this are ignored (m). Default: 0.1. [ADVANCED]
    min_model_segment_m: 0.1

    # ------------------------------------------------------------------ lock confirmation
    # When lost, a lock also needs this many planes that came into view after its
    # hypothesis was first seen to lie on its walls (predicted planes, not the ones it was
    # found on; 0 = off), two of them (when 2 or more are asked for) crossing at
    # min_pair_angle_deg or more: parallel new planes (one corridor's walls) do not confirm
    # the position along the corridor. Default: 3.
    confirm_new_planes: 3

    # ------------------------------------------------------------------ lock watch
    # When tracking, the outside priors (the same statements, with the same sigmas, as
    # above) are compared with the lock under their joint covariance; the lock is dropped
    # back to LOST (and that hypothesis vetoed until a source agrees with it again) when at
    # least lock_drop_statements distinct statements contradict it (0 = off), ...
    # Default: 3.
    lock_drop_statements: 3
    # ... made over at least this distance walked (m), so that one view repeated is one
    # statement, ... Default: 3.0.
    lock_drop_path_m: 3.0
    # ... each beyond the chi-square gate of this probability at its dimension (1 for a
    # heading, 2 for a position), all explained by one rigid transform at the same
    # probability and that transform distinct from the lock (ambiguity_separation_m /
    # _deg): a source biased by less than that can never end a lock (-). Default: 0.001.
    lock_drop_p: 0.001
