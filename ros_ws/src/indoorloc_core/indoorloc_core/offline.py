"""The offline runner: a recording through the graph's components, in stamp order, without
middleware, as fast as it goes; every emitted topic is written to a new MCAP recording."""

from __future__ import annotations

import os
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import bagio
from .component import Component, Output
from .errors import BagError


@dataclass
class OfflineReport:
    input_messages: int = 0
    recording_s: float = 0.0
    wall_s: float = 0.0
    outputs: dict[str, int] = field(default_factory=dict)
    notices: list[str] = field(default_factory=list)

    @property
    def speed(self) -> float:
        """Multiple of real time (recording seconds per wall-clock second)."""
        return self.recording_s / self.wall_s if self.wall_s > 0 else float("inf")


class Router:
    """Delivers messages to subscribed components and their outputs onwards, breadth first,
    exactly as the live graph's topics do (minus the middleware)."""

    def __init__(self, components: Sequence[Component]) -> None:
        self.components = list(components)
        self.subscribers: dict[str, list[Component]] = {}
        for comp in self.components:
            for topic in comp.inputs:
                self.subscribers.setdefault(topic, []).append(comp)
        self.produced = {t for c in self.components for t in c.outputs}
        self.ticks: list[tuple[Component, float, int | None]] = [
            (c, c.tick_period_s, None) for c in self.components if c.tick_period_s
        ]

    @property
    def external_inputs(self) -> set[str]:
        """Topics the components consume that no component produces: read from the bag."""
        return set(self.subscribers) - self.produced

    def route(self, outputs: list[Output], stamp_ns: int) -> list[Output]:
        """Deliver `outputs` onwards; return everything emitted, in emission order."""
        emitted: list[Output] = []
        queue = deque(outputs)
        while queue:
            out = queue.popleft()
            emitted.append(out)
            for comp in self.subscribers.get(out.topic, ()):
                queue.extend(comp.peek(out.topic, stamp_ns, out.msg))
                queue.extend(comp.receive(out.topic, stamp_ns, out.msg))
        return emitted

    def deliver(self, topic: str, stamp_ns: int, msg: Any) -> list[Output]:
        outs: list[Output] = []
        for comp in self.subscribers.get(topic, ()):
            outs.extend(comp.peek(topic, stamp_ns, msg))
            outs.extend(comp.receive(topic, stamp_ns, msg))
        return self.route(outs, stamp_ns)

    def tick_until(self, now_ns: int) -> list[tuple[int, list[Output]]]:
        """Run every tick due at or before `now_ns`, in time order."""
        done: list[tuple[int, list[Output]]] = []
        for i, (comp, period, nxt) in enumerate(self.ticks):
            step = int(period * 1e9)
            if nxt is None:
                nxt = now_ns + step
            while nxt <= now_ns:
                done.append((nxt, self.route(comp.tick(nxt), nxt)))
                nxt += step
            self.ticks[i] = (comp, period, nxt)
        done.sort(key=lambda item: item[0])
        return done

    def start(self, now_ns: int) -> list[Output]:
        outs: list[Output] = []
        for comp in self.components:
            outs.extend(comp.start(now_ns))
        return self.route(outs, now_ns)

    def finish(self, now_ns: int) -> list[Output]:
        """The end of the input: what components still hold (`wait_for`) is handled."""
        outs: list[Output] = []
        for comp in self.components:
            outs.extend(comp.release_held())
        return self.route(outs, now_ns)


def run_offline(
    bag: str | os.PathLike[str],
    out_bag: str | os.PathLike[str],
    components: Sequence[Component],
    overwrite: bool = False,
    progress: Callable[[float, float], None] | None = None,
) -> OfflineReport:
    """Feed `bag` through `components`; write all emitted messages to `out_bag` (atomic).

    An output message is logged at the recording time at which it was emitted; its header
    stamp is whatever the component set (normally the measurement time)."""
    bag = Path(bag)
    available = bagio.topics(bag)
    router = Router(components)
    report = OfflineReport()
    wanted = router.external_inputs & set(available)
    if not wanted:
        raise BagError(
            f"{bag}: none of the graph's input topics are in the recording "
            f"(expected some of {', '.join(sorted(router.external_inputs))})"
        )
    for comp in components:
        missing = comp.missing_inputs(set(available) | router.produced)
        if missing and len(missing) == len(comp.inputs):
            report.notices.append(
                f"{comp.name}: none of its inputs ({', '.join(sorted(comp.inputs))}) "
                f"are in {bag}"
            )
    total = sum(available[t].count for t in wanted)
    t_wall = time.perf_counter()
    first: int | None = None
    last = 0
    last_progress = t_wall

    with bagio.BagWriter(out_bag, overwrite=overwrite) as writer:

        def write(outs: list[Output], log_ns: int) -> None:
            for out in outs:
                writer.write(out.topic, log_ns, out.msg)
                report.outputs[out.topic] = report.outputs.get(out.topic, 0) + 1

        for m in bagio.iter_messages(bag, wanted):
            if first is None:
                first = m.stamp_ns
                write(router.start(first), first)
            if m.stamp_ns < last:
                raise BagError(f"{bag}: messages out of time order at {m.topic}")
            last = m.stamp_ns
            for tick_ns, outs in router.tick_until(m.stamp_ns):
                write(outs, tick_ns)
            write(router.deliver(m.topic, m.stamp_ns, m.msg), m.stamp_ns)
            report.input_messages += 1
            if progress is not None and report.input_messages % 2000 == 0:
                now = time.perf_counter()
                if now - last_progress > 1.0:
                    last_progress = now
                    progress(report.input_messages / max(total, 1), (last - first) / 1e9)
        if first is not None:
            write(router.finish(last), last)
        report.wall_s = time.perf_counter() - t_wall
        report.recording_s = (last - first) / 1e9 if first is not None else 0.0
    for comp in components:
        report.notices.extend(f"{comp.name}: {n}" for n in comp.notices)
    return report


def print_progress(fraction: float, recording_s: float) -> None:
    """A one-line progress meter on stderr."""
    sys.stderr.write(f"\r  {100 * fraction:5.1f} %  {recording_s:7.1f} s of recording")
    sys.stderr.flush()
