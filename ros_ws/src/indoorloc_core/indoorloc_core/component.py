"""The unit the graph is made of: a ROS-free component with declared topics and parameters.

A component turns input messages into output messages. The live node
(`indoorloc_core.rosnode.ComponentNode`) and the offline runner (`indoorloc_core.offline`)
drive the very same component objects, so one test of a component covers both paths.
Messages are built with the component's `MsgTypes` flavour (rclpy live, rosbags offline)
and read by attribute, which both flavours share."""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from .errors import IndoorlocError
from .msgs import ROSBAGS, MsgTypes


class ParameterError(IndoorlocError):
    """A parameter value is of the wrong type or out of its range."""


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter: declared once, documented, range-checked in both paths."""

    name: str
    default: Any
    description: str
    min: float | None = None
    max: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()

    def check(self, value: Any) -> Any:
        """Return `value` converted to the default's type, or raise ParameterError."""
        kind = type(self.default)
        try:
            if kind is bool:
                if not isinstance(value, bool):
                    raise TypeError
                out: Any = value
            elif kind is int:
                if isinstance(value, bool) or not float(value).is_integer():
                    raise TypeError
                out = int(value)
            elif kind is float:
                if isinstance(value, bool):
                    raise TypeError
                out = float(value)
                if not math.isfinite(out):
                    raise ParameterError(f"parameter '{self.name}': not finite: {value!r}")
            elif kind is str:
                if not isinstance(value, str):
                    raise TypeError
                out = value
            else:
                out = value
        except (TypeError, ValueError):
            raise ParameterError(
                f"parameter '{self.name}': expected {kind.__name__}, got {value!r}"
            ) from None
        if self.min is not None and out < self.min:
            raise ParameterError(f"parameter '{self.name}': {out} is below {self.min}")
        if self.max is not None and out > self.max:
            raise ParameterError(f"parameter '{self.name}': {out} is above {self.max}")
        if self.choices and out not in self.choices:
            raise ParameterError(
                f"parameter '{self.name}': {out!r} is not one of {', '.join(self.choices)}"
            )
        return out


def resolve_params(specs: Sequence[ParamSpec], values: Mapping[str, Any]) -> dict[str, Any]:
    """Defaults overridden by `values`, each checked; unknown names are an error."""
    known = {s.name: s for s in specs}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ParameterError(f"unknown parameter(s): {', '.join(unknown)}")
    return {s.name: s.check(values.get(s.name, s.default)) for s in specs}


@dataclass(frozen=True)
class Output:
    """A message a component emits on `topic`."""

    topic: str
    msg: Any


@dataclass
class Counters:
    """What a component received, dropped and emitted, for diagnostics and tests."""

    received: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    emitted: dict[str, int] = field(default_factory=dict)

    def bump(self, table: dict[str, int], key: str) -> None:
        table[key] = table.get(key, 0) + 1


class Component:
    """Base class. Subclasses set the class attributes and implement `handle`/`tick`.

    `inputs` / `outputs` map topic names to ROS type names. `latched` lists outputs that
    are state (maps): published RELIABLE + TRANSIENT_LOCAL depth 1 live, so late subscribers
    get them. `tick_period_s` asks for `tick()` at that period of (recording or ROS) time.

    Live changes: a parameter update goes through `reconfigure()` (which may refuse it) and
    each name in `triggers` becomes a `std_srvs/srv/Trigger` service `~/<name>` handled by
    `trigger()`. The offline runner uses neither."""

    name: str = "component"
    inputs: Mapping[str, str] = {}
    outputs: Mapping[str, str] = {}
    latched: frozenset[str] = frozenset()
    params: Sequence[ParamSpec] = ()
    tick_period_s: float | None = None
    #: live only: hold inputs this long (in stamp time) and hand them over in stamp order,
    #: as the offline runner does, so that a component whose result depends on the order
    #: of messages across topics gives the same result live (at this much extra latency)
    reorder_window_s: float = 0.0
    #: follower topic -> leader topic: a follower message stamped t is handled only once
    #: the leader has been handled up to t (a leader message at the same stamp goes first),
    #: in both drivers, so that a result does not depend on which of two topics published
    #: at the same instant reaches the node first; held at most `wait_for_max_s` of stamp
    #: time (the leader may have stopped)
    wait_for: Mapping[str, str] = {}
    wait_for_max_s: float = 0.5
    triggers: Mapping[str, str] = {}  # Trigger service name -> what it does

    def __init__(self, values: Mapping[str, Any] | None = None, types: MsgTypes = ROSBAGS):
        self.types = types
        self.config = resolve_params(self.params, values or {})
        self.counters = Counters()
        self.notices: list[str] = []  # one-time messages for the user (logged by the driver)
        self._held: list[tuple[int, int, str, Any]] = []  # heap of (stamp, seq, topic, msg)
        self._held_seq = 0
        self._leader_ns: dict[str, int] = {}  # leader topic -> newest stamp handled
        self._newest_ns: int | None = None  # newest stamp received on any topic

    def notice(self, text: str) -> None:
        """Queue a one-line message for the user; the driver logs it once."""
        self.notices.append(text)

    def start(self, now_ns: int) -> list[Output]:
        """Called once before the first message; may emit (e.g. latched maps)."""
        return []

    def handle(self, topic: str, stamp_ns: int, msg: Any) -> list[Output]:
        """Process one input message. Must not raise on bad data: drop and count it."""
        return []

    def receive(self, topic: str, stamp_ns: int, msg: Any) -> list[Output]:
        """What the drivers call for each input message: `handle` it, or hold it as
        `wait_for` asks; returns the outputs of everything handled now, in order."""
        if not self.wait_for:
            return self.handle(topic, stamp_ns, msg)
        if self._newest_ns is None or stamp_ns > self._newest_ns:
            self._newest_ns = stamp_ns
        outs: list[Output] = []
        if topic in self.wait_for:
            heapq.heappush(self._held, (stamp_ns, self._held_seq, topic, msg))
            self._held_seq += 1
        elif topic in self.wait_for.values():
            # followers stamped before this leader message go first, then it, then those
            # at its stamp (the order of a recording that logs the leader first)
            outs.extend(self._release(ahead=(topic, stamp_ns - 1)))
            outs.extend(self.handle(topic, stamp_ns, msg))
            self._leader_ns[topic] = max(self._leader_ns.get(topic, stamp_ns), stamp_ns)
        else:
            outs.extend(self.handle(topic, stamp_ns, msg))
        outs.extend(self._release(self._newest_ns - int(self.wait_for_max_s * 1e9)))
        return outs

    def release_held(self, now_ns: int | None = None) -> list[Output]:
        """Handle the held messages older than `wait_for_max_s` at `now_ns` (all of them
        with None: the end of a recording); the drivers call it on a timer."""
        if not self._held:
            return []
        horizon = 2**63 - 1 if now_ns is None else now_ns - int(self.wait_for_max_s * 1e9)
        return self._release(horizon)

    def _release(self, horizon_ns: int = -(2**63), ahead: tuple[str, int] | None = None
                 ) -> list[Output]:
        """Handle held messages in stamp order while the oldest may go: its leader has
        been handled up to its stamp (`ahead` counts a leader as at least that far), or it
        is stamped at or before `horizon_ns`."""
        outs: list[Output] = []
        while self._held:
            stamp_ns, _, topic, msg = self._held[0]
            leader = self.wait_for[topic]
            lead = self._leader_ns.get(leader, -(2**63))
            if ahead is not None and ahead[0] == leader:
                lead = max(lead, ahead[1])
            if stamp_ns > lead and stamp_ns > horizon_ns:
                break
            heapq.heappop(self._held)
            outs.extend(self.handle(topic, stamp_ns, msg))
        return outs

    def peek(self, topic: str, stamp_ns: int, msg: Any) -> list[Output]:
        """Called for every input message before `handle`, and live at its arrival, ahead
        of any `reorder_window_s`: for low-latency outputs computed from the state as it
        stands (e.g. a pose extrapolated with the newest odometry). Must not change state."""
        return []

    def tick(self, now_ns: int) -> list[Output]:
        """Periodic work (timeouts, diagnostics)."""
        return []

    def reconfigure(
        self, changes: Mapping[str, Any], now_ns: int
    ) -> Callable[[], list[Output]]:
        """Validate new parameter values (name -> value) and prepare them; raise an
        IndoorlocError (e.g. ParameterError) with the reason to refuse the change.

        Returns the commit: called once the values are accepted, it applies them and
        returns what to publish. All the work that can fail belongs here, before the
        commit, so a refused change leaves the component as it was. The default checks
        each value against its ParamSpec and commits by updating `config`."""
        specs = {s.name: s for s in self.params}
        unknown = sorted(set(changes) - set(specs))
        if unknown:
            raise ParameterError(f"unknown parameter(s): {', '.join(unknown)}")
        checked = {k: specs[k].check(v) for k, v in changes.items()}

        def commit() -> list[Output]:
            self.config.update(checked)
            return []

        return commit

    def trigger(self, name: str, now_ns: int) -> tuple[str, list[Output]]:
        """Run the action behind the Trigger service `name` (one of `triggers`): returns a
        one-line report and what to publish, or raises IndoorlocError with the reason."""
        raise IndoorlocError(f"{self.name}: no trigger {name!r}")

    def missing_inputs(self, available: set[str]) -> list[str]:
        """Inputs absent from `available` (the offline runner reports them once)."""
        return sorted(t for t in self.inputs if t not in available)
