"""The live tools over real Fast DDS: launch (and a node dying), play (offset, loop,
map re-publication), record, and `run` against `offline` on the same input."""

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from indoorloc_core import bagio, msgs
from indoorloc_core.live.launcher import GraphProcesses, LaunchError, graph_specs
from indoorloc_core.live.player import Player, PlayOptions
from indoorloc_core.live.recorder import Recorder
from indoorloc_core.live.session import Session
from indoorloc_core.testing import isolated_env, pick_domain_id

T0 = 1_700_000_000_000_000_000


@pytest.fixture()
def domain(monkeypatch: pytest.MonkeyPatch) -> int:
    d = pick_domain_id(7)
    for k, v in isolated_env(d).items():
        if k.startswith("ROS_"):
            monkeypatch.setenv(k, v)
    return d


def _bag(path: Path, seconds: float = 2.0, hz: float = 20.0) -> Path:
    with bagio.BagWriter(path) as w:
        w.write("/map/planes", T0, msgs.marker_array(
            [msgs.line_marker(T0, "map", "walls", 0, 0, [(0, 0, 5, 0)])]))
        for i in range(int(seconds * hz)):
            t = T0 + int(i * 1e9 / hz)
            w.write("/vio/odom", t, msgs.odometry(t, "odom", "base_link", (i, 0, 0),
                                                  (0, 0, 0, 1), np.eye(6) * 0.01))
    return path


def test_play_with_offset_and_loop_is_recorded(tmp_path: Path, domain: int) -> None:
    bag = _bag(tmp_path / "in")
    with Session("test_recorder", domain) as rec_s, Session("test_player", domain) as play_s:
        rec = Recorder(rec_s.node, tmp_path / "rec", ["/vio/odom", "/map/planes"])
        player = Player(play_s.node, bag, PlayOptions(rate=4.0, loop=True, start_offset_s=1.0))
        deadline = time.monotonic() + 10
        while len(rec.subs) < 2 and time.monotonic() < deadline:
            rec.discover()
            time.sleep(0.1)
        assert player.wait_for_subscribers(player.topics, 10) == []
        stop = threading.Event()
        t = threading.Thread(target=lambda: (time.sleep(0.45), stop.set()))
        t.start()
        # 1 s of recording left after the offset, at 4x: 0.25 s per pass: about two passes
        stats = player.play(stop)
        t.join()
        time.sleep(0.5)
        rec.close()
    assert stats.loops >= 2
    got = [m for m in bagio.iter_messages(tmp_path / "rec")]
    odom_x = [m.msg.pose.pose.position.x for m in got if m.topic == "/vio/odom"]
    assert odom_x and min(odom_x) == 20.0  # the first second was skipped
    assert odom_x.count(20.0) >= 2  # looped
    maps = [m for m in got if m.topic == "/map/planes"]
    assert len(maps) >= 2  # the map (before the offset) is re-published on every pass
    assert maps[0].msg.markers[0].points[1].x == 5.0


def test_launch_reports_a_dying_node(domain: int) -> None:
    specs = graph_specs(["map_server", "plane_matcher"])
    with GraphProcesses(specs, env=dict(os.environ)) as graph:
        graph.wait_up(30, domain)
        victim = next(p for p in graph.procs if p.spec.name == "plane_matcher")
        os.killpg(victim.popen.pid, signal.SIGKILL)
        with pytest.raises(LaunchError, match=r"node plane_matcher exited with code -9"):
            graph.watch(lambda: False)
    assert all(p.popen.poll() is not None for p in graph.procs)


def test_launch_refuses_unknown_nodes() -> None:
    with pytest.raises(LaunchError, match="unknown node"):
        graph_specs(["teleporter"])


def test_run_matches_offline(tmp_path: Path, domain: int) -> None:
    from indoorloc_core.graph import build_components
    from indoorloc_core.live.run import EVENT_DRIVEN, PERIODIC_TOPICS, compare, run_live
    from indoorloc_core.offline import run_offline
    from indoorloc_core.sim.scenario import run as simulate

    # long enough for plane, marker and fused outputs (the first plane fix takes ~30 s)
    simulate("corridor_loop", 5, tmp_path / "sim", duration_s=45.0, camera_rate_hz=2.0)
    bag = tmp_path / "sim" / "input"
    comps = build_components({"map_server": {"map_path": str(tmp_path / "sim")}})
    run_offline(bag, tmp_path / "offline", comps)
    report = run_live(bag, tmp_path / "sim", tmp_path / "live", rate=2.0)
    assert report.played["/vio/odom"] == bagio.topics(bag)["/vio/odom"].count
    table = compare(tmp_path / "offline", tmp_path / "live")
    print(table)
    assert {"/pdr/steps", "/localization/odom"} <= set(table), table
    assert table, "nothing to compare"
    for topic in PERIODIC_TOPICS:  # timer-driven: present, but not stamp-for-stamp
        if table.get(topic, {}).get("offline"):
            assert table.pop(topic)["live"] > 0, topic
    for topic, row in table.items():
        # every output of the offline run is produced live; at equal stamps with the same
        # values (the stated tolerance: 95 % of them within 5 cm, since live the fused pose
        # is published at arrival from a correction up to 50 ms older; event-driven exact)
        # (timer-driven messages are stamped on the live timer: counts, not stamps, match)
        assert row["live"] >= 0.9 * row["offline"], (topic, row)
        if row["p95_position_diff_m"] is not None:
            assert row["p95_position_diff_m"] <= 0.05, (topic, row)
        if topic in EVENT_DRIVEN:
            assert row["matched"] >= 0.95 * row["offline"], (topic, row)
            assert (row["max_position_diff_m"] or 0.0) <= 0.001, (topic, row)


def test_latency_is_measured_from_the_first_publication_of_the_stamp(tmp_path: Path) -> None:
    from indoorloc_core.live.bench_latency import _latencies

    # two inputs share stamp T0 (published at 1.000 s and 1.004 s of wall time), one T0+1
    log = tmp_path / "publish.csv"
    log.write_text(f"/vio/odom,{T0},1000000000\n/vio/planes,{T0},1004000000\n"
                   f"/vio/odom,{T0 + 1},2000000000\n")
    out = tmp_path / "rec"
    with bagio.BagWriter(out) as w:  # recorded (log time = receive wall time)
        w.write("/fix", 1_012_500_000, msgs.point_stamped(T0, "map", (0, 0, 0)))
        w.write("/fix", 2_003_000_000, msgs.point_stamped(T0 + 1, "map", (0, 0, 0)))
        w.write("/fix", 2_500_000_000, msgs.point_stamped(T0 + 7, "map", (0, 0, 0)))  # no input
    lat = _latencies(log, out)
    assert lat == {"/fix": pytest.approx([12.5, 3.0])}
