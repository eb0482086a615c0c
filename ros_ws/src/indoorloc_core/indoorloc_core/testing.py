"""Test support: run node executables as real processes over DDS, isolated and cleaned up.

Used by the packages' integration tests. Process handling is the launcher's
(`live.launcher.GraphProcesses`): each executable is resolved through the ament index as
`ros2 run` does, started in its own process group with the given ROS_DOMAIN_ID, and
stopped (group-wide, SIGINT then SIGTERM then SIGKILL) on exit."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any

from .live.launcher import GraphProcesses, NodeSpec


def isolated_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
    return env


def pick_domain_id(offset: int = 0) -> int:
    """A domain id for this test process (1..100 keeps clear of the default 0)."""
    return 1 + (os.getpid() + offset) % 100


class NodeProcesses(GraphProcesses):
    """Context manager: start `(package, executable, ros_args)` triples as processes on an
    isolated domain (the launcher's process handling); stop them all on exit."""

    def __init__(self, nodes: Sequence[tuple[str, str, Sequence[str]]], domain_id: int) -> None:
        specs = [NodeSpec(pkg, exe, exe, extra_args=tuple(args)) for pkg, exe, args in nodes]
        super().__init__(specs, env=isolated_env(domain_id))

    def log(self, exe: str) -> str:
        """The last lines the process printed."""
        proc = next(p for p in self.procs if p.spec.name == exe)
        return "\n".join(proc.tail)

    def alive(self) -> dict[str, int | None]:
        return {p.spec.name: p.popen.poll() for p in self.procs}


def wait_for(predicate: Callable[[], bool], timeout_s: float, step: Callable[[], None]) -> bool:
    """Call `step` until `predicate()` holds or `timeout_s` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        step()
    return predicate()


class Probe:
    """An rclpy node in the test process on the same isolated domain (its own context)."""

    def __init__(self, domain_id: int, name: str = "indoorloc_probe") -> None:
        import rclpy

        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin(self, seconds: float = 0.1) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def node_names(self) -> set[str]:
        return set(self.node.get_node_names())

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)

    def __enter__(self) -> Probe:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def yaml_problems(path: Any, node: str, params: Sequence[Any],
                  node_only: Sequence[str] = ("input_reliability", "input_depth")) -> list[str]:
    """What is wrong with a node's shipped parameters YAML against its `ParamSpec`s: keys
    missing or unknown (`node_only`: the ROS node's own keys, not the component's), values
    other than the defaults (type included), keys without a comment above them (or above
    the run of keys they stand in) that gives the default. Empty when the file documents
    every parameter."""
    from pathlib import Path

    from .params import load_ros_params

    path = Path(path)
    values = load_ros_params(path)[node]
    names = {p.name for p in params}
    problems = [f"{k}: not in the YAML" for k in sorted(names - set(values))]
    problems += [f"{k}: not a parameter" for k in sorted(set(values) - names - set(node_only))]
    for p in params:
        if p.name in values and (values[p.name] != p.default
                                 or type(values[p.name]) is not type(p.default)):
            problems.append(f"{p.name}: {values[p.name]!r} in the YAML, default {p.default!r}")
    text = [line.strip() for line in path.read_text(encoding="utf-8").splitlines()]
    for i, line in enumerate(text):
        key = line.split(":")[0]
        if key not in names:
            continue
        j = i - 1  # keys documented as a group share the comment above the group
        while j >= 0 and text[j] and not text[j].startswith("#"):
            j -= 1
        comment = []
        while j >= 0 and text[j].startswith("#"):
            comment.append(text[j])
            j -= 1
        if not any("Default:" in c for c in comment):
            problems.append(f"{key}: no comment with its default above it")
    return problems
