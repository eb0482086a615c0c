"""The thin rclpy shell around a component: parameters, topics, timers, logging.

Everything the node computes is done by the component (ROS-free); this file only declares
parameters with descriptors, converts nothing (components build rclpy messages through
`msgs.RCLPY`), and wires subscriptions, publishers and the tick timer."""

from __future__ import annotations

import heapq
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
import rclpy.executors
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from .component import Component, Output, ParameterError
from .errors import IndoorlocError
from .msgs import RCLPY

LATCHED_QOS = QoSProfile(
    depth=1,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


def input_qos(reliability: str, depth: int) -> QoSProfile:
    """Subscriptions: BEST_EFFORT (default) matches both reliable and best-effort sensor
    publishers; RELIABLE never drops but only matches reliable publishers."""
    return QoSProfile(
        depth=depth,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE
        if reliability == "reliable"
        else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


OUTPUT_QOS = QoSProfile(
    depth=50,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def _descriptor(spec: Any) -> ParameterDescriptor:
    d = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if isinstance(spec.default, float) and (spec.min is not None or spec.max is not None):
        d.floating_point_range = [
            FloatingPointRange(
                from_value=float(spec.min if spec.min is not None else -1e300),
                to_value=float(spec.max if spec.max is not None else 1e300),
                step=0.0,
            )
        ]
    elif isinstance(spec.default, int) and not isinstance(spec.default, bool) and (
        spec.min is not None or spec.max is not None
    ):
        d.integer_range = [
            IntegerRange(
                from_value=int(spec.min if spec.min is not None else -(2**62)),
                to_value=int(spec.max if spec.max is not None else 2**62),
                step=1,
            )
        ]
    return d


class ComponentNode(Node):
    """Runs one component live. Topic names are the component's; remap them as usual."""

    def __init__(self, component_cls: type[Component]) -> None:
        super().__init__(component_cls.name)
        self._last_stamp_ns: int | None = None
        self._last_stamp_wall_ns = 0
        specs = list(component_cls.params)
        self.declare_parameter(
            "input_reliability", "best_effort",
            ParameterDescriptor(
                description="QoS reliability of input subscriptions: best_effort (matches "
                "any publisher) or reliable", read_only=True,
                additional_constraints="one of: best_effort, reliable",
            ),
        )
        self.declare_parameter(
            "input_depth", 200,
            ParameterDescriptor(description="QoS history depth of input subscriptions "
                                "[ADVANCED]", read_only=True),
        )
        for spec in specs:
            self.declare_parameter(spec.name, spec.default, _descriptor(spec))
        values = {s.name: self.get_parameter(s.name).value for s in specs}
        try:
            self.component = component_cls(values, RCLPY)
        except ParameterError as exc:
            self.get_logger().fatal(str(exc))
            raise SystemExit(2) from None
        self._specs = {s.name: s for s in specs}
        self._pending: Any = None  # the commit of a change accepted by _on_set_parameters
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        if component_cls.triggers:
            trigger_type = RCLPY("std_srvs/srv/Trigger")
            for name in component_cls.triggers:
                self.create_service(
                    trigger_type, f"~/{name}",
                    lambda req, resp, name=name: self._on_trigger(name, resp),
                )

        self._pubs = {}
        for topic, typename in component_cls.outputs.items():
            qos = LATCHED_QOS if topic in component_cls.latched else OUTPUT_QOS
            self._pubs[topic] = self.create_publisher(RCLPY(typename), topic, qos)
        reliability = self.get_parameter("input_reliability").value
        depth = int(self.get_parameter("input_depth").value)
        self._subs = []
        for topic, typename in component_cls.inputs.items():
            qos = LATCHED_QOS if topic.startswith("/map/") else input_qos(reliability, depth)
            self._subs.append(
                self.create_subscription(
                    RCLPY(typename), topic,
                    lambda msg, topic=topic: self._on_message(topic, msg), qos,
                )
            )
        if component_cls.tick_period_s:
            self.create_timer(component_cls.tick_period_s, self._on_tick)
        self._reorder_ns = int(component_cls.reorder_window_s * 1e9)
        self._held: list[tuple[int, int, str, Any]] = []  # heap of (stamp, seq, topic, msg)
        self._seq = 0
        self._last_arrival = time.monotonic()
        if self._reorder_ns > 0 or component_cls.wait_for:
            # a steady-clock timer: it runs when sim time stands still. A reorder window
            # is released every 10 ms; held followers only wait for a leader that stopped
            # (at most `wait_for_max_s`), so 0.1 s does there (each wake-up of an rclpy
            # executor costs a fraction of a millisecond of CPU the other nodes want)
            from rclpy.clock import Clock, ClockType

            steady = Clock(clock_type=ClockType.STEADY_TIME)
            period = 0.01 if self._reorder_ns > 0 else 0.1
            self.create_timer(period, self._release_due, clock=steady)
        self._publish(self.component.start(self._now_ns()))
        self.get_logger().info(
            f"up: inputs {sorted(component_cls.inputs)} outputs {sorted(component_cls.outputs)}"
        )

    def _now_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def _data_now_ns(self) -> int:
        """Now on the time base of the messages' stamps, so that ticks (timeouts,
        diagnostics) and headerless messages see the same time as in the offline runner:
        the ROS clock under use_sim_time, else the newest stamp received plus the wall
        time since it arrived (the node clock before any stamped message)."""
        if self._last_stamp_ns is None or self.get_parameter("use_sim_time").value:
            return self._now_ns()
        return self._last_stamp_ns + (time.monotonic_ns() - self._last_stamp_wall_ns)

    def _on_set_parameters(self, params: Sequence[Any]) -> SetParametersResult:
        """Validate; the component prepares the change (and may refuse it) here, and it is
        committed in `_on_parameters_set` once rclpy has stored the new values."""
        self._pending = None
        changes = {}
        for p in params:
            spec = self._specs.get(p.name)
            if spec is None:
                continue
            try:
                changes[p.name] = spec.check(p.value)
            except ParameterError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if changes:
            try:
                self._pending = self.component.reconfigure(changes, self._now_ns())
            except IndoorlocError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            except Exception as exc:  # a component bug refuses the change, not the node
                return SetParametersResult(successful=False,
                                           reason=f"{type(exc).__name__}: {exc}")
        return SetParametersResult(successful=True)

    def _on_parameters_set(self, params: Sequence[Any]) -> None:
        commit, self._pending = self._pending, None
        if commit is not None:
            self._publish(commit())
            self.get_logger().info(
                "parameters changed: " + ", ".join(f"{p.name}={p.value!r}" for p in params)
            )

    def _on_trigger(self, name: str, response: Any) -> Any:
        try:
            report, outs = self.component.trigger(name, self._now_ns())
        except IndoorlocError as exc:
            response.success, response.message = False, str(exc)
            self.get_logger().error(f"~/{name} refused: {exc}")
            return response
        except Exception as exc:  # a component bug fails the call, not the node
            response.success, response.message = False, f"{type(exc).__name__}: {exc}"
            self.get_logger().error(f"~/{name} failed: {response.message}")
            return response
        self._publish(outs)
        response.success, response.message = True, report
        self.get_logger().info(f"~/{name}: {report}")
        return response

    def _on_message(self, topic: str, msg: Any) -> None:
        h = getattr(msg, "header", None)
        if h is not None:
            stamp_ns = int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec)
            if self._last_stamp_ns is None or stamp_ns > self._last_stamp_ns:
                self._last_stamp_ns, self._last_stamp_wall_ns = stamp_ns, time.monotonic_ns()
        else:
            stamp_ns = self._data_now_ns()
        self._last_arrival = time.monotonic()
        try:
            self._publish(self.component.peek(topic, stamp_ns, msg))
        except Exception as exc:  # a component bug must not kill the node on one message
            self.get_logger().error(f"{topic}: peek failed, {type(exc).__name__}: {exc}",
                                    throttle_duration_sec=5.0)
        if self._reorder_ns > 0:
            heapq.heappush(self._held, (stamp_ns, self._seq, topic, msg))
            self._seq += 1
            self._release(self._data_now_ns() - self._reorder_ns)
            return
        self._handle(topic, stamp_ns, msg)

    def _release_due(self) -> None:
        """Release what the window has passed; everything once the inputs go quiet (end of
        a replay, a stalled clock) for longer than the window plus 0.2 s of wall time."""
        quiet = time.monotonic() - self._last_arrival > self._reorder_ns / 1e9 + 0.2
        self._release(2**63 - 1 if quiet else self._data_now_ns() - self._reorder_ns)
        if self.component.wait_for:  # followers whose leader stopped, or all once quiet
            horizon = None if quiet else self._data_now_ns() - self._reorder_ns
            self._publish_safely("held messages",
                                 lambda: self.component.release_held(horizon))

    def _release(self, upto_ns: int) -> None:
        """Hand the held messages stamped at or before `upto_ns` over in stamp order."""
        while self._held and self._held[0][0] <= upto_ns:
            stamp_ns, _, topic, msg = heapq.heappop(self._held)
            self._handle(topic, stamp_ns, msg)

    def _handle(self, topic: str, stamp_ns: int, msg: Any) -> None:
        self._publish_safely(topic, lambda: self.component.receive(topic, stamp_ns, msg))

    def _publish_safely(self, what: str, work: Callable[[], list[Output]]) -> None:
        try:
            outs = work()
        except Exception as exc:  # a component bug must not kill the node on one message
            self.get_logger().error(
                f"{what}: message dropped, {type(exc).__name__}: {exc}",
                throttle_duration_sec=5.0,
            )
            return
        self._publish(outs)

    def _on_tick(self) -> None:
        now = self._data_now_ns() - self._reorder_ns
        if self._reorder_ns > 0:
            self._release(now)
        self._publish(self.component.tick(now))

    def _publish(self, outs: list[Output]) -> None:
        for text in self.component.notices:
            self.get_logger().warning(text)
        self.component.notices.clear()
        for out in outs:
            pub = self._pubs.get(out.topic)
            if pub is not None:
                pub.publish(out.msg)


def main(component_cls: type[Component], args: list[str] | None = None) -> int:
    """Entry point of every node executable."""
    rclpy.init(args=args if args is not None else sys.argv)
    node = None
    try:
        node = ComponentNode(component_cls)
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
