"""pdr_fusion component (ROS-free): pedestrian dead reckoning and the multi-level fusion
filter behind `/localization/odom`.

Wiring (the algorithms are in `pdr.py` and `fusion.py`):

* `/imu/data`, `/imu/mag` -> `PdrEngine` -> `/pdr/steps` (one per step) and `/pdr/odom`
  (per step and per tick); each step also goes to the fusion filter (PDR prediction, or
  calibration against VIO);
* `/vio/odom` -> `FusionFilter.vio` (prediction from pose differences);
  `/localization/odom` and `/localization/map_to_odom` per VIO pose once a fix has been
  accepted, published at the pose's arrival (`peek`, ahead of the reorder window);
* `/plane_matcher/fix`, `/marker_locator/fix`, `/relocalization/fix` -> gated updates;
* tick (`tick_period_s`): random walks up to now, `/localization/odom` while VIO is not
  driving, staleness of every input, `/diagnostics` every `diagnostics_period_s` and on
  every change of an input's state.

Every input message is counted; one with a stamp not newer than the previous one on its
topic is dropped and counted as out of order, one with a non-finite or degenerate value
as invalid (`counters.dropped["<topic>:out_of_order"]`, `"<topic>:invalid"`)."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from indoorloc_core import msgs
from indoorloc_core.component import Component, Output, ParamSpec
from indoorloc_core.geometry import wrap_angle

from . import adapters
from .fusion import SOURCES, Fix, FusionConfig, FusionFilter, PdrHeading, VioPose
from .gravity import GravityConfig
from .heading import AXES, HeadingConfig
from .pdr import SIGNALS, PdrConfig, PdrEngine, Step
from .steps import StepConfig, StepLengthModel

IMU, MAG, VIO = "/imu/data", "/imu/mag", "/vio/odom"
FIX_TOPICS = {
    "/plane_matcher/fix": "plane_matcher",
    "/marker_locator/fix": "marker_locator",
    "/relocalization/fix": "relocalization",
}
ODOM_OUT, M2O_OUT = "/localization/odom", "/localization/map_to_odom"
STEPS_OUT, PDR_OUT, DIAG_OUT = "/pdr/steps", "/pdr/odom", "/diagnostics"
TICK_S = 0.1


def _p(name: str, default: Any, description: str, lo: float | None = None,
       hi: float | None = None, choices: tuple[str, ...] = ()) -> ParamSpec:
    return ParamSpec(name, default, description, min=lo, max=hi, choices=choices)


PARAMS: tuple[ParamSpec, ...] = (
    # ---- the walker and the phone
    _p("user_height_m", 1.75, "height of the user (m), input of the step-length model", 0.5, 2.5),
    _p("walk_axis", "x", "body axis that points along the walking direction (contract "
       "base_link: x, the camera's look direction; an Android phone held for texting: y)",
       choices=tuple(AXES)),
    _p("step_signal", "auto", "step signal: vertical (f . up - g), magnitude (|f| - g), or "
       "auto (vertical with a gyro, magnitude without)", choices=SIGNALS),
    _p("step_length_a", 0.1297, "SL = h (a f + b) + c: a (1/Hz)", 0.0, 1.0),
    _p("step_length_b", 0.1388, "SL = h (a f + b) + c: b", -1.0, 1.0),
    _p("step_length_c", 0.0508, "SL = h (a f + b) + c: c (m)", -1.0, 1.0),
    # ---- step detection
    _p("step_lowpass_hz", 3.0, "low-pass corner of the step signal (Hz)", 0.5, 20.0),
    _p("step_threshold_min_mps2", 0.6, "floor of the peak threshold (m/s^2)", 0.05, 10.0),
    _p("step_threshold_fraction", 0.3, "peak threshold as a fraction of the mean of the "
       "last 4 step peaks", 0.0, 1.0),
    _p("step_min_interval_s", 0.25, "absolute minimum time between steps (s)", 0.05, 2.0),
    _p("step_interval_fraction", 0.6, "minimum time between steps as a fraction of the "
       "median of the last 4 step periods", 0.0, 1.0),
    _p("step_max_period_s", 1.5, "a longer pause ends a walking bout (s)", 0.3, 10.0),
    _p("step_min_walk_steps", 4, "steps in rhythm before a bout's steps are emitted", 1, 20),
    _p("step_rhythm_tolerance", 0.25, "relative deviation of a period from the bout's "
       "median period allowed before walking is confirmed", 0.01, 5.0),
    _p("step_bout_break_ratio", 1.6, "a period longer than this times the median of the "
       "last 4 step periods breaks a confirmed bout: its step starts a new bout that must be "
       "confirmed in turn", 1.05, 10.0),
    # ---- gravity
    _p("gravity_tau_complementary_s", 5.0, "time constant of the accelerometer "
       "correction of the gyro-propagated gravity direction (s)", 0.05, 100.0),
    _p("gravity_tau_lowpass_s", 1.0, "time constant of the gravity low-pass without a "
       "gyro (s)", 0.05, 100.0),
    _p("gravity_dynamic_tolerance_mps2", 2.0, "| |f| - g | below which the accelerometer "
       "corrects gravity at full gain (m/s^2)", 0.01, 50.0),
    # ---- heading filter
    _p("gyro_noise_deg_rt_s", 0.1, "angle random walk of the heading "
       "integration, incl. tilt and scale errors (deg/sqrt(s))", 1e-4, 10.0),
    _p("gyro_bias_rw_deg_s_rt_s", 0.006, "random walk of the vertical gyro "
       "bias (deg/s/sqrt(s))", 0.0, 10.0),
    _p("gyro_bias_sigma0_deg_s", 0.5, "initial sigma of the vertical gyro "
       "bias (deg/s)", 1e-4, 100.0),
    _p("mag_heading_sigma_deg", 10.0, "sigma of one magnetometer heading (deg)", 0.1, 180.0),
    _p("mag_update_period_s", 0.1, "minimum time between magnetometer updates (s)", 0.0, 10.0),
    _p("mag_norm_tolerance_ut", 3.0, "field magnitude deviation counted as disturbance "
       "(uT)", 0.01, 100.0),
    _p("mag_dip_tolerance_deg", 3.0, "inclination deviation counted as disturbance (deg)",
       0.01, 90.0),
    _p("mag_gyro_tolerance_deg", 4.0, "disagreement of magnetometer and gyro heading "
       "changes over mag_window_s counted as disturbance (deg)", 0.01, 180.0),
    _p("mag_window_s", 1.0, "window of the magnetometer/gyro consistency test (s)", 0.1, 10.0),
    _p("mag_gate_chi2", 10.83, "innovation gate of magnetometer updates (chi-square, 1 "
       "dof)", 0.1, 1e6),
    _p("mag_norm_ut", 0.0, "reference field magnitude (uT); 0: learn it", 0.0, 1000.0),
    _p("mag_dip_deg", 0.0, "reference inclination (deg, down positive); used when "
       "mag_norm_ut > 0", -90.0, 90.0),
    _p("mag_reference_s", 2.0, "seconds of magnetometer data to start the heading and the "
       "learnt references from (s)", 0.1, 60.0),
    _p("mag_reference_window_s", 60.0, "window of the running medians of field magnitude "
       "and dip over gyro-consistent samples, the learnt references (s): long enough that "
       "disturbances are a minority in it", 1.0, 3600.0),
    _p("mag_start_timeout_s", 10.0, "start the heading from all magnetometer samples, "
       "their spread in its variance, when none agreed with the gyro and the references "
       "for this long (s)", 0.1, 600.0),
    _p("hard_iron_sigma0_ut", 5.0, "prior sigma per axis of the residual hard-iron offset "
       "left by the phone's own calibration, estimated with the gyro (uT); 0: not "
       "estimated", 0.0, 1000.0),
    _p("hard_iron_rw_ut_per_sqrt_s", 0.01, "random walk of the hard-iron offset "
       "(uT/sqrt(s))", 0.0, 10.0),
    _p("hard_iron_window_s", 1.0, "time between the two magnetometer samples of a "
       "hard-iron pair (s)", 0.05, 10.0),
    _p("hard_iron_pair_sigma_ut", 2.0, "sigma per axis of one sample of a hard-iron pair: "
       "sensor noise plus the field's change over the metre walked (uT)", 0.01, 100.0),
    _p("hard_iron_gate_chi2", 11.34, "innovation gate of a hard-iron pair (chi-square, 3 "
       "dof)", 0.1, 1e6),
    _p("magnetic_declination_deg", 0.0, "magnetic declination of the site (deg, east "
       "positive): prior of the map <- pdr_odom rotation (map y = true north)", -180.0, 180.0),
    # ---- fusion: motion models
    _p("vio_pos_noise_m_per_sqrt_m", 0.06, "VIO relative position random walk per "
       "distance (m/sqrt(m))", 0.0, 10.0),
    _p("vio_pos_noise_m_per_sqrt_s", 0.005, "VIO relative position random walk per time "
       "(m/sqrt(s))", 0.0, 10.0),
    _p("vio_yaw_noise_deg_per_sqrt_s", 0.15, "VIO yaw drift random walk (deg/sqrt(s))",
       0.0, 100.0),
    _p("vio_yaw_noise_per_rad", 0.005, "VIO yaw error per radian turned", 0.0, 1.0),
    _p("vio_max_speed_mps", 3.0, "a faster VIO displacement is a jump (m/s)", 0.1, 100.0),
    _p("vio_max_yaw_rate_dps", 230.0, "a faster VIO rotation is a jump (deg/s)", 1.0, 5000.0),
    _p("vio_jump_yaw_sigma_deg", 3.0, "yaw uncertainty added at a VIO jump (deg)", 0.0, 180.0),
    _p("vio_reset_yaw_tolerance_deg", 10.0, "after a VIO gap, a VIO/PDR yaw-change "
       "disagreement above this means the odom frame was reset (deg)", 0.1, 180.0),
    _p("step_length_sigma_m", 0.08, "step length noise, absolute part (m)", 0.0, 2.0),
    _p("step_length_fraction", 0.1, "step length noise, relative part", 0.0, 1.0),
    _p("step_heading_sigma_deg", 3.0, "per-step heading noise of PDR (deg)", 0.0, 90.0),
    _p("pdr_heading_rw_deg_per_sqrt_s", 0.2, "random walk of the map <- pdr_odom heading "
       "offset (deg/sqrt(s))", 0.0, 100.0),
    _p("length_bias_rw_m_per_sqrt_s", 0.002, "random walk of the step-length bias "
       "(m/sqrt(s))", 0.0, 1.0),
    _p("mount_rw_deg_per_sqrt_s", 0.05, "random walk of the walking-direction offset "
       "(deg/sqrt(s))", 0.0, 100.0),
    _p("still_pos_noise_m_per_sqrt_s", 0.03, "position random walk with IMU but no steps "
       "and no VIO (m/sqrt(s))", 0.0, 100.0),
    _p("blind_pos_noise_m_per_sqrt_s", 1.5, "position random walk with neither VIO nor "
       "IMU (m/sqrt(s))", 0.0, 100.0),
    _p("calib_length_sigma_m", 0.08, "step length vs VIO displacement noise (m)", 0.001, 5.0),
    _p("calib_direction_sigma_deg", 4.0, "step direction vs VIO displacement noise (deg)",
       0.01, 90.0),
    _p("calib_axis_sigma_deg", 2.0, "PDR heading vs VIO orientation noise (deg)", 0.01, 90.0),
    _p("heading_offset_sigma0_deg", 20.0, "prior sigma of the map <- pdr_odom rotation "
       "(deg)", 0.1, 180.0),
    _p("length_bias_sigma0_m", 0.15, "prior sigma of the step-length bias (m)", 0.001, 5.0),
    _p("mount_sigma0_deg", 15.0, "prior sigma of the walking-direction offset (deg)",
       0.01, 180.0),
    # ---- fixes
    _p("fix_min_sigma_m", 0.02, "floor added to every fix's position sigma (m)", 0.0, 100.0),
    _p("fix_min_yaw_sigma_deg", 0.5, "floor of a fix's yaw sigma (deg)", 0.0, 90.0),
    _p("fix_max_yaw_sigma_deg", 45.0, "a fix's yaw with a larger sigma is ignored (deg)",
       0.1, 180.0),
    _p("fix_max_age_s", 2.0, "fixes older than this (against the filter time) are dropped "
       "(s)", 0.0, 60.0),
    _p("init_baseline_m", 3.0, "without any yaw: distance between the first two fixes "
       "that starts the filter; also the VIO-carried motion over which one source's "
       "rejected fixes must agree to restart or overturn the filter (m)", 0.1, 1000.0),
    _p("fix_correlation_time_s", 1.0, "correlation time of one source's fix errors: a fix "
       "dt after the previous accepted one of its source counts with its covariance times "
       "max(1, tau / dt) (s)", 0.0, 3600.0),
    _p("fix_adaptive_window", 20.0, "fixes over which a source's covariance scale follows "
       "its normalised innovations (adaptive R; 0: off)", 0.0, 1e6),
    _p("fix_max_cov_scale", 100.0, "largest factor on a source's reported covariance",
       1.0, 1e6),
    _p("plane_bias_sigma_m", 0.2, "steady-state sigma of the plane matcher's slowly varying "
       "error, a state of the filter (its fixes share the same planes' drift for tens of "
       "metres) (m; 0: none)", 0.0, 100.0),
    _p("plane_bias_time_s", 30.0, "correlation time of that error (s; first-order "
       "Gauss-Markov)", 0.1, 1e6),
    _p("plane_yaw_bias_sigma_deg", 0.0, "steady-state sigma of the plane matcher's slowly "
       "varying yaw error (the same planes give the same orientation error for tens of "
       "seconds; a state of the filter with plane_bias_time_s; deg, 0: none, the default: "
       "1.5 helped the simulator's seeds 0-9 a little and hurt corridor_short, see "
       "docs/pdr_fusion.md)", 0.0, 45.0),
    _p("marker_bias_sigma_m", 0.1, "steady-state sigma of the marker locator's slowly "
       "varying position error, a state of the filter like the plane matcher's (its fixes "
       "share one heading tracker's and one tag's error for tens of seconds) (m; 0: none; "
       "with marker_bias_from_data the largest it can become)", 0.0, 100.0),
    _p("marker_yaw_bias_sigma_deg", 10.0, "steady-state sigma of the marker locator's slowly "
       "varying heading error, a state of the filter: it enters the fix's yaw and, through "
       "the fix's own position-yaw covariance (the lever arm), its position (deg; 0: none; "
       "with marker_bias_from_data the largest it can become)", 0.0, 180.0),
    _p("marker_bias_time_s", 30.0, "correlation time of the marker locator's errors (s; "
       "first-order Gauss-Markov)", 0.1, 1e6),
    _p("marker_bias_from_data", False, "experimental: the marker bias states' sigmas "
       "(marker_bias_sigma_m, marker_yaw_bias_sigma_deg) are the largest they can become: "
       "each follows how far the accepted marker fixes stay off the filter's prediction, "
       "one sign, over marker_bias_time_s (covariance matching); false, the default: always "
       "the configured sigmas (true lets a marker heading bias larger than the gate "
       "overturn the plane matcher, see docs/pdr_fusion.md)"),
    _p("fix_robust_prob", 0.95, "Huber weighting of accepted fixes: a fix whose normalised "
       "innovation exceeds this chi-square probability counts with its covariance inflated "
       "until it meets it (1: off)", 0.5, 1.0),
    _p("reacquire_confirm_m", 0.3, "slack of the agreement between a re-acquiring source "
       "and the independent source that confirms it (m)", 0.0, 100.0),
    _p("vio_drift_sigma", 0.02, "steady-state sigma of VIO's slowly varying position "
       "error per metre walked (scale error, slow drift), a state of the filter: learnt while "
       "fixes come, it keeps correcting VIO's displacement between them (a 2D vector, m/m; "
       "0: none)", 0.0, 1.0),
    _p("vio_drift_time_s", 25.0, "correlation time of that error (s; first-order "
       "Gauss-Markov)", 0.1, 1e6),
    _p("vio_yaw_rate_bias_sigma_deg_s", 0.0, "steady-state sigma of VIO's yaw-rate bias, a "
       "state of the filter: learnt from yaw fixes, it keeps turning the map <- odom "
       "rotation between them (deg/s; 0: none, the default: with plane_yaw_bias_sigma_deg it "
       "helped only VIO + planes runs, see docs/pdr_fusion.md)", 0.0, 10.0),
    _p("vio_yaw_rate_bias_time_s", 300.0, "correlation time of VIO's yaw-rate bias (s; "
       "first-order Gauss-Markov)", 0.1, 1e6),
    _p("reacquire_after_rejections", 5, "this many consecutive, mutually consistent "
       "rejected fixes of one source, confirmed by another source or by init_baseline_m of "
       "VIO-carried motion, restart the position from them; as many, consistent with one "
       "another over init_baseline_m of VIO motion, overturn a hypothesis that rests on one "
       "other source alone, quiet rule waived, with their yaw when it follows VIO's turns "
       "(0: never)", 0, 1000),
    _p("reacquire_quiet_s", 10.0, "no restart from a source while another source had a "
       "fix accepted this recently (s)", 0.0, 3600.0),
    _p("start_confirm_s", 10.0, "a start resting on one source is published once a fix of "
       "another source is accepted with it, or after this long with no other source's fix "
       "rejected against it in that time (s; 0: publish from the first fix)", 0.0, 3600.0),
    _p("gate_prob_plane_matcher", 0.999, "gate of /plane_matcher/fix: accept if the "
       "Mahalanobis distance is within this chi-square probability", 0.5, 1.0 - 1e-12),
    _p("gate_prob_marker_locator", 0.999, "gate of /marker_locator/fix (chi-square "
       "probability)", 0.5, 1.0 - 1e-12),
    _p("gate_prob_relocalization", 0.999, "gate of /relocalization/fix (chi-square "
       "probability)", 0.5, 1.0 - 1e-12),
    # ---- timeouts and outputs
    _p("imu_timeout_s", 0.5, "/imu/data is stale after this long without a message (s)",
       0.01, 60.0),
    _p("mag_timeout_s", 1.0, "/imu/mag is stale after this long (s)", 0.01, 60.0),
    _p("vio_timeout_s", 0.5, "/vio/odom is stale after this long; PDR takes over (s)",
       0.01, 60.0),
    _p("fix_timeout_s", 60.0, "a fix topic that has delivered is reported stale after "
       "this long without a fix (s)", 0.1, 3600.0),
    _p("diagnostics_period_s", 1.0, "period of /diagnostics (s)", 0.1, 60.0),
    _p("map_frame", "map", "frame of /localization/odom and fixes"),
    _p("odom_frame", "odom", "child frame of /localization/map_to_odom"),
    _p("base_frame", "base_link", "child frame of the odometry outputs"),
    _p("pdr_frame", "pdr_odom", "frame of /pdr/steps and /pdr/odom"),
)


def build_configs(cfg: Mapping[str, Any]) -> tuple[PdrConfig, FusionConfig]:
    """The core's frozen configurations from the node parameters."""
    rad = math.radians
    pdr = PdrConfig(
        walk_axis=cfg["walk_axis"],
        step_signal=cfg["step_signal"],
        gravity=GravityConfig(
            tau_complementary_s=cfg["gravity_tau_complementary_s"],
            tau_lowpass_s=cfg["gravity_tau_lowpass_s"],
            dynamic_tolerance_mps2=cfg["gravity_dynamic_tolerance_mps2"],
        ),
        steps=StepConfig(
            lowpass_hz=cfg["step_lowpass_hz"],
            threshold_min_mps2=cfg["step_threshold_min_mps2"],
            threshold_fraction=cfg["step_threshold_fraction"],
            min_interval_s=cfg["step_min_interval_s"],
            interval_fraction=cfg["step_interval_fraction"],
            max_period_s=cfg["step_max_period_s"],
            min_walk_steps=cfg["step_min_walk_steps"],
            rhythm_tolerance=cfg["step_rhythm_tolerance"],
            break_ratio=cfg["step_bout_break_ratio"],
        ),
        length=StepLengthModel(
            height_m=cfg["user_height_m"], a=cfg["step_length_a"], b=cfg["step_length_b"],
            c=cfg["step_length_c"],
        ),
        heading=HeadingConfig(
            gyro_noise_rad_rt_s=rad(cfg["gyro_noise_deg_rt_s"]),
            gyro_bias_rw_rad_s_rt_s=rad(cfg["gyro_bias_rw_deg_s_rt_s"]),
            gyro_bias_sigma0_rad_s=rad(cfg["gyro_bias_sigma0_deg_s"]),
            mag_sigma_rad=rad(cfg["mag_heading_sigma_deg"]),
            mag_update_period_s=cfg["mag_update_period_s"],
            mag_norm_tolerance_ut=cfg["mag_norm_tolerance_ut"],
            mag_dip_tolerance_deg=cfg["mag_dip_tolerance_deg"],
            mag_gyro_tolerance_deg=cfg["mag_gyro_tolerance_deg"],
            mag_window_s=cfg["mag_window_s"],
            mag_gate_chi2=cfg["mag_gate_chi2"],
            mag_norm_ut=cfg["mag_norm_ut"],
            mag_dip_deg=cfg["mag_dip_deg"],
            mag_reference_s=cfg["mag_reference_s"],
            mag_reference_window_s=cfg["mag_reference_window_s"],
            mag_start_timeout_s=cfg["mag_start_timeout_s"],
            hard_iron_sigma0_ut=cfg["hard_iron_sigma0_ut"],
            hard_iron_rw_ut_rt_s=cfg["hard_iron_rw_ut_per_sqrt_s"],
            hard_iron_window_s=cfg["hard_iron_window_s"],
            hard_iron_pair_sigma_ut=cfg["hard_iron_pair_sigma_ut"],
            hard_iron_gate_chi2=cfg["hard_iron_gate_chi2"],
        ),
        step_length_sigma_m=cfg["step_length_sigma_m"],
        step_heading_sigma_rad=rad(cfg["step_heading_sigma_deg"]),
    )
    fusion = FusionConfig(
        vio_pos_noise_m_per_sqrt_m=cfg["vio_pos_noise_m_per_sqrt_m"],
        vio_pos_noise_m_per_sqrt_s=cfg["vio_pos_noise_m_per_sqrt_s"],
        vio_yaw_noise_rad_per_sqrt_s=rad(cfg["vio_yaw_noise_deg_per_sqrt_s"]),
        vio_yaw_noise_per_rad=cfg["vio_yaw_noise_per_rad"],
        vio_max_speed_mps=cfg["vio_max_speed_mps"],
        vio_max_yaw_rate_rps=rad(cfg["vio_max_yaw_rate_dps"]),
        vio_timeout_s=cfg["vio_timeout_s"],
        vio_jump_yaw_sigma_rad=rad(cfg["vio_jump_yaw_sigma_deg"]),
        vio_reset_yaw_tolerance_rad=rad(cfg["vio_reset_yaw_tolerance_deg"]),
        step_length_sigma_m=cfg["step_length_sigma_m"],
        step_length_fraction=cfg["step_length_fraction"],
        step_heading_sigma_rad=rad(cfg["step_heading_sigma_deg"]),
        pdr_heading_rw_rad_per_sqrt_s=rad(cfg["pdr_heading_rw_deg_per_sqrt_s"]),
        length_bias_rw_m_per_sqrt_s=cfg["length_bias_rw_m_per_sqrt_s"],
        mount_rw_rad_per_sqrt_s=rad(cfg["mount_rw_deg_per_sqrt_s"]),
        still_pos_noise_m_per_sqrt_s=cfg["still_pos_noise_m_per_sqrt_s"],
        blind_pos_noise_m_per_sqrt_s=cfg["blind_pos_noise_m_per_sqrt_s"],
        calib_length_sigma_m=cfg["calib_length_sigma_m"],
        calib_direction_sigma_rad=rad(cfg["calib_direction_sigma_deg"]),
        calib_axis_sigma_rad=rad(cfg["calib_axis_sigma_deg"]),
        magnetic_declination_rad=rad(cfg["magnetic_declination_deg"]),
        heading_offset_sigma0_rad=rad(cfg["heading_offset_sigma0_deg"]),
        length_bias_sigma0_m=cfg["length_bias_sigma0_m"],
        mount_sigma0_rad=rad(cfg["mount_sigma0_deg"]),
        fix_min_sigma_m=cfg["fix_min_sigma_m"],
        fix_min_yaw_sigma_rad=rad(cfg["fix_min_yaw_sigma_deg"]),
        fix_max_yaw_sigma_rad=rad(cfg["fix_max_yaw_sigma_deg"]),
        fix_max_age_s=cfg["fix_max_age_s"],
        init_baseline_m=cfg["init_baseline_m"],
        fix_correlation_time_s=cfg["fix_correlation_time_s"],
        reacquire_after_rejections=cfg["reacquire_after_rejections"],
        reacquire_quiet_s=cfg["reacquire_quiet_s"],
        start_confirm_s=cfg["start_confirm_s"],
        fix_adaptive_window=cfg["fix_adaptive_window"],
        fix_max_cov_scale=cfg["fix_max_cov_scale"],
        plane_bias_sigma_m=cfg["plane_bias_sigma_m"],
        plane_bias_time_s=cfg["plane_bias_time_s"],
        plane_yaw_bias_sigma_rad=rad(cfg["plane_yaw_bias_sigma_deg"]),
        marker_bias_sigma_m=cfg["marker_bias_sigma_m"],
        marker_yaw_bias_sigma_rad=rad(cfg["marker_yaw_bias_sigma_deg"]),
        marker_bias_time_s=cfg["marker_bias_time_s"],
        marker_bias_from_data=cfg["marker_bias_from_data"],
        fix_robust_prob=cfg["fix_robust_prob"],
        reacquire_confirm_m=cfg["reacquire_confirm_m"],
        vio_drift_sigma=cfg["vio_drift_sigma"],
        vio_drift_time_s=cfg["vio_drift_time_s"],
        vio_yaw_rate_bias_sigma_rad_s=rad(cfg["vio_yaw_rate_bias_sigma_deg_s"]),
        vio_yaw_rate_bias_time_s=cfg["vio_yaw_rate_bias_time_s"],
        gate_prob_plane_matcher=cfg["gate_prob_plane_matcher"],
        gate_prob_marker_locator=cfg["gate_prob_marker_locator"],
        gate_prob_relocalization=cfg["gate_prob_relocalization"],
    )
    return pdr, fusion


@dataclass
class InputState:
    """Bookkeeping of one input topic for timeouts and diagnostics."""

    timeout_s: float | None
    received: int = 0
    invalid: int = 0
    out_of_order: int = 0
    last_ns: int | None = None
    first_ns: int | None = None
    stale: bool = False
    notes: dict[str, int] = field(default_factory=dict)

    def rate_hz(self) -> float:
        if self.first_ns is None or self.last_ns is None or self.last_ns <= self.first_ns:
            return 0.0
        return (self.received - self.invalid - self.out_of_order - 1) / (
            (self.last_ns - self.first_ns) * 1e-9)


class PdrFusionComponent(Component):
    name = "pdr_fusion"
    inputs = {
        IMU: "sensor_msgs/msg/Imu",
        MAG: "sensor_msgs/msg/MagneticField",
        VIO: "nav_msgs/msg/Odometry",
        "/plane_matcher/fix": "geometry_msgs/msg/PoseWithCovarianceStamped",
        "/marker_locator/fix": "geometry_msgs/msg/PoseWithCovarianceStamped",
        "/relocalization/fix": "geometry_msgs/msg/PoseWithCovarianceStamped",
    }
    outputs = {
        ODOM_OUT: "nav_msgs/msg/Odometry",
        M2O_OUT: "geometry_msgs/msg/TransformStamped",
        STEPS_OUT: "geometry_msgs/msg/Vector3Stamped",
        PDR_OUT: "nav_msgs/msg/Odometry",
        DIAG_OUT: "diagnostic_msgs/msg/DiagnosticArray",
    }
    params = PARAMS
    tick_period_s = TICK_S
    # the filters depend on the order of IMU, magnetometer, VIO and fix messages: live,
    # take them in stamp order as offline does
    reorder_window_s = 0.05
    # the heading filter must see the IMU and the magnetometer in stamp order (its
    # hard-iron pairs integrate the gyro between two magnetometer samples): a magnetometer
    # sample waits until the IMU has passed its stamp, whatever order the two topics
    # arrive in (live, across the reorder window, under load)
    wait_for = {MAG: IMU}

    def __init__(self, values: Mapping[str, Any] | None = None,
                 types: msgs.MsgTypes = msgs.ROSBAGS) -> None:
        super().__init__(values, types)
        self.pdr_config, self.fusion_config = build_configs(self.config)
        self.pdr = PdrEngine(self.pdr_config)
        self.fusion = FusionFilter(self.fusion_config)
        c = self.config
        self.state: dict[str, InputState] = {
            IMU: InputState(c["imu_timeout_s"]),
            MAG: InputState(c["mag_timeout_s"]),
            VIO: InputState(c["vio_timeout_s"]),
        }
        for t in FIX_TOPICS:
            self.state[t] = InputState(c["fix_timeout_s"])
        self.now_ns: int | None = None
        self._last_diag_ns: int | None = None
        self._last_heading_var: float | None = None
        self._vio_msg: Any = None
        self._vio_pose: VioPose | None = None
        # stamps of the VIO samples whose outputs `peek` published, not yet handled (live,
        # a few: those inside the node's reorder window), in arrival = stamp order
        self._peeked: deque[int] = deque()
        self._last_psi: float | None = None
        self._psi_hist: list[tuple[int, float]] = []
        self.steps_total = 0
        self._dirty = False
        self._warned: set[str] = set()
        self._held_fix: tuple[str, Fix] | None = None

    # ------------------------------------------------------------------ helpers
    def _fresh(self, topic: str, now_ns: int) -> bool:
        st = self.state[topic]
        return (st.last_ns is not None and st.timeout_s is not None
                and (now_ns - st.last_ns) * 1e-9 <= st.timeout_s)

    def _pdr_heading(self) -> PdrHeading | None:
        h = self.pdr.heading
        if not h.initialized:
            return None
        return PdrHeading(self.pdr.device_yaw(), h.psi, h.variance, h.referenced)

    def _pdr_dyaw_since(self, t_ns: int) -> float:
        """Change of the PDR heading since t_ns (from a short history)."""
        h = self._psi_hist
        if not h or self._last_psi is None:
            return 0.0
        for tt, psi in reversed(h):
            if tt <= t_ns:
                return float(wrap_angle(self._last_psi - psi))
        return float(wrap_angle(self._last_psi - h[0][1]))

    def _drop(self, topic: str, kind: str, st: InputState) -> list[Output]:
        if kind == "out_of_order":
            st.out_of_order += 1
        else:
            st.invalid += 1
        self.counters.bump(self.counters.dropped, f"{topic}:{kind}")
        return []

    # ------------------------------------------------------------------ messages
    def handle(self, topic: str, stamp_ns: int, msg: Any) -> list[Output]:
        st = self.state.get(topic)
        if st is None:
            return []
        self.counters.bump(self.counters.received, topic)
        st.received += 1
        if st.last_ns is not None and stamp_ns <= st.last_ns:
            return self._drop(topic, "out_of_order", st)
        if topic == IMU:
            outs = self._imu(stamp_ns, msg, st)
        elif topic == MAG:
            outs = self._mag(stamp_ns, msg, st)
        elif topic == VIO:
            outs = self._vio(stamp_ns, msg, st)
        else:
            outs = self._fix(topic, stamp_ns, msg, st)
        if self._dirty:
            outs.extend(self._diagnostics(self.now_ns or stamp_ns))
        return outs

    def _accept(self, st: InputState, stamp_ns: int) -> None:
        if st.first_ns is None:
            st.first_ns = stamp_ns
        st.last_ns = stamp_ns
        if st.stale:
            st.stale = False
            self._dirty = True
        self.now_ns = stamp_ns if self.now_ns is None else max(self.now_ns, stamp_ns)

    def _imu(self, t: int, msg: Any, st: InputState) -> list[Output]:
        sample = adapters.imu_sample(msg)
        if sample is None:
            return self._drop(IMU, "invalid", st)
        self._accept(st, t)
        accel, gyro = sample
        steps = self.pdr.imu(t, accel, gyro)
        if self.pdr.heading.initialized:
            psi = self.pdr.heading.psi
            self._last_psi = psi
            if not self._psi_hist or t - self._psi_hist[-1][0] >= 20_000_000:
                self._psi_hist.append((t, psi))
                if len(self._psi_hist) > 300:
                    del self._psi_hist[:100]
        outs: list[Output] = []
        if self._held_fix is not None and self.pdr.heading.initialized:
            source, fx = self._held_fix
            self._held_fix = None
            if not self.fusion.initialized:
                res = self.fusion.fix(source, fx, self._pdr_heading(),
                                      self._pdr_dyaw_since(fx.t_ns), t, True)
                if res.status == "initialized":
                    self._dirty = True
                    outs.extend(self._odom_out(t))
        for s in steps:
            outs.extend(self._step(s, t))
        return outs

    def _step(self, s: Step, now: int) -> list[Output]:
        self.steps_total += 1
        outs: list[Output] = []
        v = adapters.step_vector(s.t_ns, s.dx_m, s.dy_m, self.types, self.config["pdr_frame"])
        if v is not None:
            outs.append(Output(STEPS_OUT, v))
        outs.extend(self._pdr_odom(s.t_ns))
        var = self.pdr.heading.variance
        growth = 0.0 if self._last_heading_var is None else max(var - self._last_heading_var, 0.0)
        self._last_heading_var = var
        pdr = self._pdr_heading()
        if pdr is not None:
            res = self.fusion.step(s.t_ns, s.t_prev_ns, s.length_m, s.heading_rad, growth, pdr,
                                   now, self._fresh(IMU, now))
            if res == "predicted":
                outs.extend(self._odom_out(now))
        return outs

    def _mag(self, t: int, msg: Any, st: InputState) -> list[Output]:
        field_t = adapters.mag_sample(msg)
        if field_t is None:
            return self._drop(MAG, "invalid", st)
        self._accept(st, t)
        self.pdr.mag(t, field_t)
        return []

    def _vio(self, t: int, msg: Any, st: InputState) -> list[Output]:
        pose = adapters.vio_pose(t, msg, self.pdr.heading.axis_b)
        if pose is None:
            return self._drop(VIO, "invalid", st)
        self._accept(st, t)
        self._vio_msg = msg
        self._vio_pose = pose
        # did `peek` publish this sample's outputs already? (Live, the first fix may still
        # have been in the reorder window when the sample arrived: then it did not.)
        while self._peeked and self._peeked[0] < t:
            self._peeked.popleft()
        peeked = bool(self._peeked) and self._peeked[0] == t
        if peeked:
            self._peeked.popleft()
        self.fusion.vio(pose, self._pdr_heading(), self._fresh(IMU, t))
        return [] if peeked else self._odom_out(t) + self._m2o_out(t, pose)

    def _m2o_out(self, t: int, pose: VioPose) -> list[Output]:
        """/localization/map_to_odom at `t` from the correction as it stands at `pose`
        (a VIO delta moves p and p_vio together, apart from the drift v |d|, which
        `FusionFilter.map_to_odom` includes)."""
        m2o = self.fusion.map_to_odom(pose)
        if m2o is None or not self.fusion.vio_fresh(t):
            return []
        tr = adapters.transform(t, self.config["map_frame"], self.config["odom_frame"],
                                m2o[:2], self.fusion.z_m - pose.z if self.fusion.z_var < 1e3
                                else 0.0, m2o[2], self.types)
        return [Output(M2O_OUT, tr)] if tr is not None else []

    def _fix(self, topic: str, t: int, msg: Any, st: InputState) -> list[Output]:
        fx, reason = adapters.fix_from_msg(t, msg, self.config["map_frame"])
        if fx is None:
            if reason.startswith("frame_id") and topic not in self._warned:
                self._warned.add(topic)
                self.notice(f"{topic}: {reason}: such fixes are dropped")
            return self._drop(topic, "invalid", st)
        self._accept(st, t)
        now = max(self.now_ns or t, t)
        was = self.fusion.initialized
        res = self.fusion.fix(FIX_TOPICS[topic], fx, self._pdr_heading(),
                              self._pdr_dyaw_since(t), now, self._fresh(IMU, now))
        st.notes[res.status] = st.notes.get(res.status, 0) + 1
        if not self.fusion.initialized and not self.pdr.heading.initialized:
            # the first fix came before the PDR heading was up (its first seconds): hold
            # it and start from it once the heading is there (within fix_max_age_s)
            self._held_fix = (FIX_TOPICS[topic], fx)
        if res.status in ("accepted", "initialized", "reacquired"):
            if not was:
                self._dirty = True
            # with VIO running, the next VIO sample (at most a frame away) carries the
            # corrected pose at once (`peek`); without it, publish the corrected pose now
            return [] if self._peek_ok(now) else self._odom_out(now)
        return []

    # ------------------------------------------------------------------ outputs
    def _peek_ok(self, t: int) -> bool:
        """Whether a VIO sample at `t` gets its fused pose at arrival (`peek`): the filter is
        running on VIO already, so the correction as it stands applies to the new sample."""
        return self.fusion.initialized and self._vio_pose is not None and self.fusion.vio_fresh(t)

    def peek(self, topic: str, stamp_ns: int, msg: Any) -> list[Output]:
        """/localization/odom and /localization/map_to_odom for a VIO sample at once: the
        current map<-odom correction applied to it (live this runs before the reorder
        window, so neither output is delayed by it; the correction itself is updated in
        stamp order in `handle`)."""
        if topic != VIO or not self._peek_ok(stamp_ns):
            return []
        st = self.state.get(topic)
        if st is not None and st.last_ns is not None and stamp_ns <= st.last_ns:
            return []
        pose = adapters.vio_pose(stamp_ns, msg, self.pdr.heading.axis_b)
        if pose is None:
            return []
        outs = self._odom_out(stamp_ns, pose, msg) + self._m2o_out(stamp_ns, pose)
        if outs:
            self._peeked.append(stamp_ns)
        return outs

    def _odom_out(self, t: int, vio_pose: Any = None, vio_msg: Any = None) -> list[Output]:
        f = self.fusion
        if not f.initialized:
            return []
        if vio_pose is None:
            vio_pose, vio_msg = self._vio_pose, self._vio_msg
        vio_ok = f.vio_fresh(t) and vio_pose is not None
        pdr = self._pdr_heading()
        pose = f.pose(vio_pose if vio_ok else None, pdr, math.radians(0.2) ** 2)
        if pose is None:
            return []
        x, y, yaw, cov = pose
        c = self.config
        twist_l: tuple[float, float, float] = (0.0, 0.0, 0.0)
        twist_a: tuple[float, float, float] = (0.0, 0.0, 0.0)
        twist_cov = None
        if vio_ok:
            q = adapters.quat_multiply(adapters.yaw_quat(float(f.x[2])),
                                       adapters.vio_quat(vio_msg))
            tilt = adapters.vio_tilt_var(vio_msg)
            tw = vio_msg.twist
            twist_l = (tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z)
            twist_a = (tw.twist.angular.x, tw.twist.angular.y, tw.twist.angular.z)
            twist_cov = tw.covariance
        elif pdr is not None:
            q = adapters.quat_multiply(adapters.yaw_quat(float(f.x[3])), self.pdr.quaternion())
            tilt = math.radians(2.0) ** 2
        else:
            return []
        z_var = f.z_var if f.z_var < 1e3 else 1.0
        cov6 = adapters.pose_cov6(cov, z_var, tilt)
        m = adapters.odometry(t, c["map_frame"], c["base_frame"], (x, y, f.z_m), q, cov6,
                              self.types, twist_l, twist_a, twist_cov)
        return [Output(ODOM_OUT, m)] if m is not None else []

    def _pdr_odom(self, t: int) -> list[Output]:
        h = self.pdr.heading
        if not h.initialized:
            return []
        c = self.config
        cov = self.pdr.position_cov()
        cov3 = [[cov[0, 0], cov[0, 1], 0.0], [cov[1, 0], cov[1, 1], 0.0],
                [0.0, 0.0, min(h.variance, math.pi**2)]]
        cov6 = adapters.pose_cov6(np.asarray(cov3), 0.01, math.radians(2.0) ** 2)
        m = adapters.odometry(t, c["pdr_frame"], c["base_frame"],
                              (self.pdr.x_m, self.pdr.y_m, 0.0), self.pdr.quaternion(), cov6,
                              self.types)
        return [Output(PDR_OUT, m)] if m is not None else []

    # ------------------------------------------------------------------ tick
    def tick(self, now_ns: int) -> list[Output]:
        outs: list[Output] = []
        for st in self.state.values():
            if st.last_ns is None or st.timeout_s is None:
                continue
            stale = (now_ns - st.last_ns) * 1e-9 > st.timeout_s
            if stale != st.stale:
                st.stale = stale
                self._dirty = True
        imu_fresh = self._fresh(IMU, now_ns)
        f = self.fusion
        if f.initialized:
            f.advance(now_ns, imu_fresh)
            if not f.vio_fresh(now_ns):
                outs.extend(self._odom_out(now_ns))
        if self.pdr.heading.initialized and imu_fresh:
            outs.extend(self._pdr_odom(now_ns))
        period = self.config["diagnostics_period_s"]
        if self._dirty or self._last_diag_ns is None or (
                now_ns - self._last_diag_ns) * 1e-9 >= period - 1e-9:
            outs.extend(self._diagnostics(now_ns))
        return outs

    def _diagnostics(self, now_ns: int) -> list[Output]:
        self._dirty = False
        self._last_diag_ns = now_ns
        statuses: list[tuple[int, str, str, dict[str, Any]]] = []
        for topic, st in self.state.items():
            values: dict[str, Any] = {
                "received": st.received, "dropped_invalid": st.invalid,
                "dropped_out_of_order": st.out_of_order,
            }
            if st.last_ns is None:
                level, text = adapters.OK, "not received"
            else:
                age = (now_ns - st.last_ns) * 1e-9
                values["age_s"] = age
                values["rate_hz"] = st.rate_hz()
                if st.stale:
                    level, text = adapters.STALE, f"stale: no message for {age:.1f} s"
                else:
                    level, text = adapters.OK, "ok"
            for k, n in st.notes.items():
                values[f"fixes_{k}"] = n
            statuses.append((level, f"{self.name}: {topic}", text, values))
        statuses.append(self._filter_status(now_ns))
        statuses.append(self._pdr_status())
        return [Output(DIAG_OUT, adapters.diagnostic_array(now_ns, statuses, self.types))]

    def _filter_status(self, now_ns: int) -> tuple[int, str, str, dict[str, Any]]:
        f = self.fusion
        values: dict[str, Any] = {**f.counts}
        for s in SOURCES:
            for k, n in f.fix_counts[s].items():
                values[f"{s}_{k}"] = n
        if not f.initialized:
            return adapters.WARN, f"{self.name}: filter", \
                "waiting for the first accepted fix: no position published", values
        P = f.P
        values["sigma_x_m"] = math.sqrt(max(float(P[0, 0]), 0.0))
        values["sigma_y_m"] = math.sqrt(max(float(P[1, 1]), 0.0))
        values["theta_deg"] = math.degrees(float(f.x[2])) if f.theta_valid else "invalid"
        values["delta_deg"] = math.degrees(float(f.x[3])) if f.delta_valid else "invalid"
        values["step_length_bias_m"] = float(f.x[4])
        values["walk_offset_deg"] = math.degrees(float(f.x[5]))
        values["support"] = ", ".join(sorted(f.support))
        if not f.released:
            return adapters.WARN, f"{self.name}: filter", (
                "started from one source, waiting for its confirmation (start_confirm_s): "
                "no position published"), values
        vio = f.vio_fresh(now_ns)
        imu = self._fresh(IMU, now_ns)
        if vio:
            mode, level = "tracking with VIO", adapters.OK
        elif imu and f.delta_valid:
            mode, level = "tracking with PDR (no VIO)", adapters.OK
        else:
            mode, level = "no motion input: covariance growing", adapters.WARN
        values["mode"] = mode
        return level, f"{self.name}: filter", mode, values

    def _pdr_status(self) -> tuple[int, str, str, dict[str, Any]]:
        h = self.pdr.heading
        values: dict[str, Any] = {
            "steps": self.steps_total, "distance_m": self.pdr.distance_m,
            "mag_accepted": h.counts["accepted"], "mag_downweighted": h.counts["downweighted"],
            "mag_rejected": h.counts["rejected"], "gyro_bias_deg_s": math.degrees(h.bias),
            "hard_iron_ut": " ".join(f"{float(v):.2f}" for v in h.hard_iron),
            "mag_heading_restarts": h.counts["restarts"],
        }
        if not h.initialized:
            return adapters.OK, f"{self.name}: pdr", "heading not started", values
        values["heading_sigma_deg"] = math.degrees(math.sqrt(max(h.variance, 0.0)))
        src = "gyro + magnetometer" if h.has_gyro and h.referenced else (
            "magnetometer only" if h.referenced else "gyro only (heading not referenced)")
        if h.disturbed:
            src += ", magnetic disturbance"
        return adapters.OK, f"{self.name}: pdr", src, values
