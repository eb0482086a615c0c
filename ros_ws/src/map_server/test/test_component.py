"""MapServerComponent without ROS: the three latched outputs, message adapters in both
flavours, and reload (parameter change and trigger) that swaps atomically or not at all."""

from pathlib import Path

import numpy as np
import pytest

from indoorloc_core import msgs
from indoorloc_core.component import ParameterError
from indoorloc_core.mapsrc import MarkerSpec, write_markers, write_walls
from map_server.bundle import build_bundle, save_bundle
from map_server.component import MapServerComponent
from map_server.errors import MapError
from map_server.messages import (
    grid_from_msg,
    markers_from_array,
    markers_marker_array,
    planes_marker_array,
    walls_from_planes,
)

WALLS_A = np.array([[0, 0, 10, 0], [10, 0, 10, 5], [0, 0, 0, 5]], float)
WALLS_B = np.array([[0, 0, 20, 0], [20, 0, 20, 8]], float)
TAGS = (MarkerSpec(4, 5.0, 0.01, 1.5, 90.0, 0.25), MarkerSpec(9, 10.0, 2.0, 1.2, 180.0, 0.2))


def _bundle(path: Path, walls: np.ndarray, name: str, markers: tuple = ()) -> Path:
    return save_bundle(build_bundle(walls, markers, name=name), path, overwrite=True)


def _by_topic(outs: list) -> dict:
    return {o.topic: o.msg for o in outs}


def _headers(outs: dict) -> list:
    """Every header: the grid's own and those of the arrays' markers."""
    return [h for m in outs.values()
            for h in ([mk.header for mk in m.markers] if hasattr(m, "markers") else [m.header])]


@pytest.mark.parametrize("flavour", ["rosbags", "rclpy"])
def test_adapters_roundtrip(flavour: str) -> None:
    types = msgs.ROSBAGS if flavour == "rosbags" else msgs.RCLPY
    planes = planes_marker_array(WALLS_A, 5, "map", types)
    assert len(planes.markers) == 1 and planes.markers[0].type == msgs.LINE_LIST
    assert np.allclose(walls_from_planes(planes), WALLS_A)
    table = markers_marker_array(TAGS, "tag36h11", 5, "map", types)
    assert table.markers[0].action == msgs.ACTION_DELETEALL
    assert table.markers[1].ns == "fiducials/tag36h11"
    back = markers_from_array(table)
    assert [m.id for m in back] == [4, 9]
    for got, want in zip(back, TAGS):
        assert got.x == pytest.approx(want.x) and got.size_m == pytest.approx(want.size_m)
        assert got.yaw_deg == pytest.approx(want.yaw_deg)


def test_start_emits_three_latched_topics_with_one_stamp(tmp_path: Path) -> None:
    path = _bundle(tmp_path / "a", WALLS_A, "a", TAGS)
    comp = MapServerComponent({"map_path": str(path)})
    assert comp.latched == {"/map/planes", "/map/markers", "/map"}
    outs = _by_topic(comp.start(42))
    assert set(outs) == set(comp.outputs)
    assert {msgs.stamp_to_ns(h.stamp) for h in _headers(outs)} == {42}
    assert np.allclose(walls_from_planes(outs["/map/planes"]), WALLS_A)
    assert [m.id for m in markers_from_array(outs["/map/markers"])] == [4, 9]
    grid = grid_from_msg(outs["/map"])
    assert grid.resolution_m == pytest.approx(0.05) and (grid.data == 100).any()


def test_plain_folder_and_frame_override(tmp_path: Path) -> None:
    write_walls(tmp_path / "walls.csv", WALLS_A)
    write_markers(tmp_path / "markers.csv", TAGS)
    comp = MapServerComponent({"map_path": str(tmp_path), "frame_id": "floor1"})
    outs = _by_topic(comp.start(0))
    assert {h.frame_id for h in _headers(outs)} == {"floor1"}


def test_bad_map_at_start_says_so_and_serves_nothing(tmp_path: Path) -> None:
    (tmp_path / "walls.csv").write_text("x1,y1,x2,y2\n0,0,1,one\n")
    comp = MapServerComponent({"map_path": str(tmp_path)})
    assert comp.start(0) == []
    assert any("map not loaded" in n and "walls.csv:2" in n for n in comp.notices)


def test_reload_by_parameter_swaps_everything(tmp_path: Path) -> None:
    a = _bundle(tmp_path / "a", WALLS_A, "a", TAGS)
    b = _bundle(tmp_path / "b", WALLS_B, "b")
    comp = MapServerComponent({"map_path": str(a)})
    comp.start(0)
    commit = comp.reconfigure({"map_path": str(b)}, 7)
    assert comp.map is not None and comp.map.name == "a"  # nothing swapped before the commit
    outs = _by_topic(commit())
    assert comp.map.name == "b" and comp.config["map_path"] == str(b)
    assert np.allclose(walls_from_planes(outs["/map/planes"]), WALLS_B)
    assert markers_from_array(outs["/map/markers"]) == []  # DELETEALL clears the old tags
    assert outs["/map"].info.width > 400


def test_bad_map_is_refused_and_the_old_one_kept(tmp_path: Path) -> None:
    a = _bundle(tmp_path / "a", WALLS_A, "a", TAGS)
    bad = _bundle(tmp_path / "bad", WALLS_B, "bad")
    (bad / "walls.f32").write_bytes((bad / "walls.f32").read_bytes()[:-1])
    comp = MapServerComponent({"map_path": str(a)})
    before = _by_topic(comp.start(0))
    with pytest.raises(MapError, match=r"walls\.f32: 31 bytes"):
        comp.reconfigure({"map_path": str(bad)}, 1)
    with pytest.raises(MapError, match="map folder not found"):
        comp.reconfigure({"map_path": str(tmp_path / "missing")}, 1)
    with pytest.raises(MapError, match="map_path is empty"):
        comp.reconfigure({"map_path": ""}, 1)
    with pytest.raises(ParameterError, match="below 0.005"):
        comp.reconfigure({"grid_resolution_m": 0.0}, 1)
    with pytest.raises(MapError, match="exceed the limit"):
        comp.reconfigure({"grid_resolution_m": 0.005, "grid_max_cells": 1000}, 1)
    assert comp.map is not None and comp.map.name == "a"
    assert comp.config["map_path"] == str(a) and comp.config["grid_max_cells"] == 25_000_000
    # the trigger re-serves the (unchanged) old map
    report, outs = comp.trigger("reload", 2)
    assert "serving map 'a'" in report and "3 segments, 2 markers" in report
    assert np.allclose(walls_from_planes(_by_topic(outs)["/map/planes"]),
                       walls_from_planes(before["/map/planes"]))


def test_trigger_reads_the_rebuilt_map(tmp_path: Path) -> None:
    a = _bundle(tmp_path / "a", WALLS_A, "a")
    comp = MapServerComponent({"map_path": str(a)})
    comp.start(0)
    _bundle(a, WALLS_B, "a2")  # rebuilt in place
    report, outs = comp.trigger("reload", 3)
    assert "'a2'" in report and np.allclose(walls_from_planes(outs[0].msg), WALLS_B)
    with pytest.raises(Exception, match="no trigger 'frobnicate'"):
        comp.trigger("frobnicate", 3)


def test_other_parameters_use_the_default_path(tmp_path: Path) -> None:
    comp = MapServerComponent({})
    assert comp.start(0) == []
    with pytest.raises(ParameterError, match="unknown parameter"):
        comp.reconfigure({"nope": 1}, 0)


def test_the_yaml_documents_every_parameter_with_its_default() -> None:
    from indoorloc_core.testing import yaml_problems

    path = Path(__file__).resolve().parents[1] / "config" / "map_server.yaml"
    assert yaml_problems(path, "map_server", MapServerComponent.params) == []
