from pathlib import Path

import pytest

from indoorloc_core.component import (
    Component,
    Output,
    ParameterError,
    ParamSpec,
    resolve_params,
)
from indoorloc_core.errors import IndoorlocError
from indoorloc_core.params import for_node, load_ros_params

SPECS = (
    ParamSpec("gate", 3.0, "gate in sigma", min=0.0, max=10.0),
    ParamSpec("count", 2, "a count", min=1),
    ParamSpec("mode", "rigid", "transform", choices=("rigid", "similarity")),
    ParamSpec("on", True, "switch"),
)


def test_defaults_and_overrides() -> None:
    cfg = resolve_params(SPECS, {"gate": 4, "mode": "similarity"})
    assert cfg == {"gate": 4.0, "count": 2, "mode": "similarity", "on": True}
    assert isinstance(cfg["gate"], float)


@pytest.mark.parametrize(
    "values, match",
    [
        ({"gate": 11.0}, "above 10"),
        ({"gate": float("nan")}, "not finite"),
        ({"count": 0}, "below 1"),
        ({"count": 1.5}, "expected int"),
        ({"mode": "affine"}, "not one of"),
        ({"on": "yes"}, "expected bool"),
        ({"gaet": 1.0}, "unknown parameter"),
    ],
)
def test_bad_values_are_refused(values: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        resolve_params(SPECS, values)


def test_ros_params_file(tmp_path: Path) -> None:
    f = tmp_path / "p.yaml"
    f.write_text(
        "/**:\n  ros__parameters:\n    use_sim_time: true\n"
        "plane_matcher:\n  ros__parameters:\n    gate: 2.5\n    ransac:\n      iters: 50\n"
    )
    p = load_ros_params(f)
    assert for_node(p, "plane_matcher") == {"use_sim_time": True, "gate": 2.5, "ransac.iters": 50}
    assert for_node(p, "other") == {"use_sim_time": True}


def test_ros_params_errors(tmp_path: Path) -> None:
    f = tmp_path / "p.yaml"
    f.write_text("node:\n  gate: 1\n")
    with pytest.raises(IndoorlocError, match="no 'ros__parameters'"):
        load_ros_params(f)
    f.write_text("a: [1,\n")
    with pytest.raises(IndoorlocError, match="not valid YAML"):
        load_ros_params(f)


# ------------------------------------------------------------- wait_for (follower/leader)
class _Follower(Component):
    """Records the order in which it handles a leader and a follower topic."""

    name = "follower"
    inputs = {"/lead": "std_msgs/msg/Empty", "/follow": "std_msgs/msg/Empty",
              "/other": "std_msgs/msg/Empty"}
    wait_for = {"/follow": "/lead"}
    wait_for_max_s = 0.5

    def __init__(self) -> None:
        super().__init__()
        self.log: list[tuple[str, int]] = []

    def handle(self, topic: str, stamp_ns: int, msg: object) -> list[Output]:
        self.log.append((topic, stamp_ns))
        return [Output(topic, stamp_ns)]


MS = 1_000_000


def _feed(comp: Component, seq: list[tuple[str, int]]) -> list[Output]:
    outs: list[Output] = []
    for topic, t in seq:
        outs.extend(comp.receive(topic, t * MS, None))
    return outs


def test_a_follower_waits_for_its_leader_at_the_same_stamp() -> None:
    c = _Follower()
    outs = _feed(c, [("/lead", 0), ("/follow", 100), ("/lead", 100), ("/lead", 133)])
    assert c.log == [("/lead", 0), ("/lead", 100 * MS), ("/follow", 100 * MS),
                     ("/lead", 133 * MS)]
    assert [o.topic for o in outs] == [t for t, _ in c.log]  # outputs in handling order


def test_the_handling_order_does_not_depend_on_the_arrival_order() -> None:
    a, b = _Follower(), _Follower()
    _feed(a, [("/lead", 0), ("/lead", 100), ("/follow", 100), ("/follow", 120),
              ("/lead", 133), ("/other", 140), ("/lead", 166)])
    _feed(b, [("/lead", 0), ("/follow", 100), ("/lead", 100), ("/follow", 120),
              ("/other", 140), ("/lead", 133), ("/lead", 166)])
    # a follower stamped between two leader messages goes before the later one; a topic
    # outside `wait_for` is handled at once, whatever is held
    want = [("/lead", 0), ("/lead", 100), ("/follow", 100), ("/follow", 120), ("/lead", 133),
            ("/lead", 166)]
    ordered = [[e for e in c.log if e[0] != "/other"] for c in (a, b)]
    assert ordered[0] == ordered[1] == [(t, s * MS) for t, s in want]
    assert ("/other", 140 * MS) in a.log and ("/other", 140 * MS) in b.log


def test_a_follower_is_not_held_forever_when_the_leader_stops() -> None:
    c = _Follower()
    _feed(c, [("/lead", 0), ("/follow", 100), ("/follow", 400)])
    assert c.log == [("/lead", 0)]
    _feed(c, [("/follow", 650)])  # 0.5 s past the first follower's stamp
    assert c.log == [("/lead", 0), ("/follow", 100 * MS)]
    c.release_held(1200 * MS)  # a driver's timer, the inputs quiet
    assert c.log[-2:] == [("/follow", 400 * MS), ("/follow", 650 * MS)]
    assert c.release_held() == []


def test_the_end_of_the_input_releases_everything_held() -> None:
    c = _Follower()
    _feed(c, [("/lead", 0), ("/follow", 50)])
    assert [o.topic for o in c.release_held()] == ["/follow"]
    assert c.log == [("/lead", 0), ("/follow", 50 * MS)]


def test_yaml_problems_names_what_the_yaml_misses(tmp_path: Path) -> None:
    from indoorloc_core.testing import yaml_problems

    specs = [ParamSpec("rate_hz", 10.0, "how often"), ParamSpec("name", "a", "what"),
             ParamSpec("x_m", 0.0, "x"), ParamSpec("y_m", 0.0, "y")]
    good = ("node:\n  ros__parameters:\n    # How often. Default: 10.0.\n    rate_hz: 10.0\n"
            "    # What. Default: a.\n    name: a\n    # Where, m. Default: 0.0.\n"
            "    x_m: 0.0\n    y_m: 0.0\n    input_depth: 10\n")
    f = tmp_path / "p.yaml"
    f.write_text(good)
    assert yaml_problems(f, "node", specs) == []
    bad = (good.replace("rate_hz: 10.0", "rate_hz: 10")  # an int, the default a float
           .replace("    # What. Default: a.\n    name: a\n", "")  # missing
           .replace("Where, m. Default: 0.0.", "Where, m.")  # no default given
           + "    extra: 1\n")  # unknown
    f.write_text(bad)
    assert yaml_problems(f, "node", specs) == [
        "name: not in the YAML", "extra: not a parameter",
        "rate_hz: 10 in the YAML, default 10.0",
        "x_m: no comment with its default above it", "y_m: no comment with its default above it"]
