"""Synthetic absolute fixes for tests and benchmarks (never part of the graph: the graph's
nodes do not read ground truth).

`TruthFixSource` is a component that subscribes to `/ground_truth/pose` and publishes a
fix on a chosen topic (default `/relocalization/fix`): the true pose plus Gaussian noise
of the sigma it reports, at a chosen rate and time window, with optional planted
outliers (a position offset of `outlier_m`, reported with the usual covariance) and an
optional constant offset it does not report (a biased source). Used
through `indoorloc_core.offline.run_offline` like any component."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from indoorloc_core import msgs
from indoorloc_core.component import Component, Output, ParamSpec
from indoorloc_core.geometry import quat_from_yaw, yaw_from_quat


class TruthFixSource(Component):
    """Ground truth + noise as fixes (see the module docstring)."""

    name = "truth_fix_source"
    inputs = {"/ground_truth/pose": "geometry_msgs/msg/PoseStamped"}
    outputs = {"/relocalization/fix": "geometry_msgs/msg/PoseWithCovarianceStamped"}
    params = (
        ParamSpec("topic", "/relocalization/fix", "output topic"),
        ParamSpec("period_s", 2.0, "time between fixes (s)", min=0.01),
        ParamSpec("sigma_m", 0.1, "position noise and reported sigma (m)", min=1e-4),
        ParamSpec("yaw_sigma_deg", 2.0, "yaw noise and reported sigma (deg); <= 0: no yaw"),
        ParamSpec("start_s", 0.0, "first fix this long after the first truth pose (s)"),
        ParamSpec("stop_s", 1e9, "no fixes after this long (s)"),
        ParamSpec("outlier_every", 0, "every n-th fix is an outlier (0: none)", min=0),
        ParamSpec("outlier_m", 5.0, "offset of an outlier (m)"),
        ParamSpec("seed", 0, "random seed", min=0),
        ParamSpec("only_first", False, "emit one fix only (a known start)"),
        ParamSpec("offset_x_m", 0.0, "constant offset added to every fix, unreported (m)"),
        ParamSpec("offset_y_m", 0.0, "... along y (m)"),
    )

    def __init__(self, values: Mapping[str, Any] | None = None,
                 types: msgs.MsgTypes = msgs.ROSBAGS) -> None:
        super().__init__(values, types)
        self.outputs = {self.config["topic"]: "geometry_msgs/msg/PoseWithCovarianceStamped"}
        self.rng = np.random.default_rng(int(self.config["seed"]))
        self.t0: int | None = None
        self.next_ns: int | None = None
        self.emitted = 0
        self.outliers: list[int] = []

    def handle(self, topic: str, stamp_ns: int, msg: Any) -> list[Output]:
        c = self.config
        if self.t0 is None:
            self.t0 = stamp_ns
            self.next_ns = stamp_ns + int(c["start_s"] * 1e9)
        assert self.next_ns is not None
        if stamp_ns < self.next_ns or (stamp_ns - self.t0) * 1e-9 > c["stop_s"]:
            return []
        if c["only_first"] and self.emitted:
            return []
        self.next_ns = stamp_ns + int(c["period_s"] * 1e9)
        p, q = msg.pose.position, msg.pose.orientation
        s = c["sigma_m"]
        x = p.x + c["offset_x_m"] + s * self.rng.standard_normal()
        y = p.y + c["offset_y_m"] + s * self.rng.standard_normal()
        self.emitted += 1
        if c["outlier_every"] and self.emitted % c["outlier_every"] == 0:
            a = self.rng.uniform(0, 2 * math.pi)
            x += c["outlier_m"] * math.cos(a)
            y += c["outlier_m"] * math.sin(a)
            self.outliers.append(stamp_ns)
        cov = np.zeros((6, 6))
        cov[0, 0] = cov[1, 1] = s * s
        cov[2, 2] = 0.1**2
        cov[3, 3] = cov[4, 4] = 1e6
        ys = math.radians(c["yaw_sigma_deg"])
        yaw = yaw_from_quat(q.x, q.y, q.z, q.w)
        if ys > 0:
            yaw += ys * self.rng.standard_normal()
            cov[5, 5] = ys * ys
        else:
            cov[5, 5] = 1e6
        fix = msgs.pose_with_covariance_stamped(
            stamp_ns, "map", (x, y, p.z), quat_from_yaw(yaw), cov, self.types)
        return [Output(c["topic"], fix)]
