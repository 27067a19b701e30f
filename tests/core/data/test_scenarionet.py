"""ScenarioNet importer on the 10 real nuScenes files: windows, frames, map, route, bad input, determinism."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import shapely

from navscore_ros.core.data.scenarionet import (
    PACIFICA_REAR_AXLE_FRACTION,
    ImportOptions,
    ScenarioNetError,
    convert_scenario,
    import_scenarionet,
    load_scenario,
    scenario_to_scenes,
    sdc_box_size,
)
from navscore_ros.core.geometry import local_to_global, wrap_angle
from navscore_ros.core.scene import AgentType, MapType

# nuPlan Pacifica about the rear axle (the metric's ego footprint)
FRONT, REAR, HALF_W = 4.049, 1.127, 2.297 / 2


@pytest.fixture(scope="module")
def raw(scenarionet_dir):
    return {p.stem.split("_")[-1]: load_scenario(p) for p in sorted(scenarionet_dir.glob("*.pkl"))}


@pytest.fixture(scope="module")
def converted(raw):
    out = {}
    for name, scenario in raw.items():
        scenes, skipped = convert_scenario(scenario, name)
        out[name] = (scenes, skipped)
    return out


def _t0_step(scene) -> int:
    return int(round(scene.timestamp_us / 1e5))


def _rear_offset(scenario) -> float:
    return PACIFICA_REAR_AXLE_FRACTION * sdc_box_size(scenario)[0]


def test_every_file_gives_valid_windows(converted, raw):
    tokens = []
    for name, (scenes, skipped) in converted.items():
        n = raw[name]["length"]
        expected = len(range(15, n - 40, 5))  # default stride 0.5 s (NAVSIM's 2 Hz frames)
        assert not skipped, (name, skipped[:2])
        assert len(scenes) == expected >= 26
        assert [s.previous_token for s in scenes] == ["", *[s.token for s in scenes[:-1]]]
        for s in scenes:
            assert s.log_name == raw[name]["id"] == name
            assert s.split == "test" and len(s.token) == 16
            np.testing.assert_allclose(s.ego.history_times, [-1.5, -1.0, -0.5, 0.0])
            np.testing.assert_array_equal(s.ego.history_poses[-1], 0.0)
            assert s.map.traffic_lights == ()  # dynamic_map_states is empty in these files
            assert s.map.of_type(MapType.ROADBLOCK) and s.map.of_type(MapType.LANE)
        tokens += [s.token for s in scenes]
    assert len(set(tokens)) == len(tokens)


def test_ego_inside_drivable_area_at_t0(converted):
    inside = []
    corners = [shapely.Point(x, y) for x, y in ((FRONT, HALF_W), (FRONT, -HALF_W), (-REAR, -HALF_W), (-REAR, HALF_W))]
    for scenes, _ in converted.values():
        for s in scenes:
            area = shapely.union_all([shapely.Polygon(p.exterior, p.holes) for p in s.map.of_type(MapType.ROADBLOCK)])
            inside.append(all(area.contains(c) for c in corners))
    assert np.mean(inside) >= 0.98, np.mean(inside)


def test_human_and_history_are_the_logged_sdc_track(converted, raw):
    """nuScenes' ego pose is the rear axle: the scene's rear-axle poses are the logged positions, unshifted."""
    for name, (scenes, _) in converted.items():
        st = raw[name]["tracks"]["ego"]["state"]
        for s in scenes[::8]:
            t0 = _t0_step(s)
            for local, steps in ((s.human_trajectory, t0 + 5 * np.arange(1, 9)), (s.ego.history_poses, t0 + np.array([-15, -10, -5, 0]))):
                glob = local_to_global(local, s.ego_pose_global)
                np.testing.assert_allclose(glob[:, :2], st["position"][steps, :2], atol=1e-6)
                np.testing.assert_allclose(wrap_angle(glob[:, 2] - st["heading"][steps]), 0.0, atol=1e-9)
            # ego velocity at t0: the logged mean speed over +-0.5 s (the raw 10 Hz speed jitters), forward
            logged = np.hypot(*(st["position"][t0 + 5, :2] - st["position"][t0 - 5, :2])) / 1.0
            assert abs(np.hypot(*s.ego.velocity) - logged) < 0.3
            assert abs(s.ego.velocity[1]) < 0.3 + 0.05 * logged


def test_length_width_swap_of_the_sdc(raw):
    st = raw["scene-0061"]["tracks"]["ego"]["state"]
    assert st["length"][0, 0] < st["width"][0, 0]  # the quirk is in the source
    length, width, _ = sdc_box_size(raw["scene-0061"])
    assert (length, width) == (pytest.approx(4.08), pytest.approx(1.73))
    assert _rear_offset(raw["scene-0061"]) == pytest.approx(4.08 * 1.461 / 5.176)


def test_agent_boxes_are_the_logged_tracks(converted, raw):
    name = "scene-0061"
    scenes, _ = converted[name]
    s = scenes[3]
    t0 = _t0_step(s)
    ag = s.agents
    assert len(ag) > 20
    assert ag.valid.any(axis=1).all()
    vehicles = ag.types == AgentType.VEHICLE
    assert vehicles.sum() >= 3 and np.mean(ag.length[vehicles] > ag.width[vehicles]) > 0.9
    assert ag.length.max() < 20 and ag.width.min() > 0.05
    assert set(ag.types.tolist()) <= {int(t) for t in AgentType}
    assert {AgentType.PEDESTRIAN, AgentType.TRAFFIC_CONE, AgentType.BARRIER} <= set(AgentType(t) for t in ag.types)
    for i in np.flatnonzero(ag.valid[:, 0])[:10]:
        track = raw[name]["tracks"][ag.ids[i]]["state"]
        glob = local_to_global(ag.states[i, 0, :3], s.ego_pose_global)  # states on a 2^-10 m grid
        np.testing.assert_allclose(glob[:2], track["position"][t0, :2], atol=1e-3)
        np.testing.assert_allclose(np.hypot(*ag.states[i, 0, 3:]), np.hypot(*track["velocity"][t0]), atol=1e-3)
        assert ag.length[i] == pytest.approx(track["length"][t0, 0])


def test_route_covers_the_logged_path(converted):
    inside = []
    for scenes, _ in converted.values():
        for s in scenes:
            assert s.map.route_lane_ids and len(s.map.centerline) >= 2
            ids = {p.id for p in s.map.polygons}
            assert s.map.route_lane_ids <= ids
            route = shapely.union_all([shapely.Polygon(p.exterior, p.holes) for p in s.map.polygons
                                       if p.id in s.map.route_lane_ids])
            h = s.human_trajectory
            centres = h[:, :2] + 1.461 * np.c_[np.cos(h[:, 2]), np.sin(h[:, 2])]
            inside += [route.contains(shapely.Point(c)) for c in centres]
            line = shapely.LineString(s.map.centerline)
            assert max(line.distance(shapely.Point(c)) for c in centres) < 2.5
    assert np.mean(inside) > 0.95


def test_half_second_stride_links_previous_tokens(raw):
    scenes = scenario_to_scenes(raw["scene-0103"], "scene-0103", stride_s=0.5)
    assert len(scenes) == len(range(15, raw["scene-0103"]["length"] - 40, 5))
    assert scenes[0].previous_token == ""
    for prev, cur in zip(scenes[:-1], scenes[1:], strict=True):
        assert cur.previous_token == prev.token
        assert cur.timestamp_us - prev.timestamp_us == 500_000


def test_deterministic(raw, converted):
    again, _ = convert_scenario(raw["scene-0916"], "scene-0916")
    first, _ = converted["scene-0916"]
    assert [s.token for s in again] == [s.token for s in first]
    for a, b in zip(again, first, strict=True):
        np.testing.assert_array_equal(a.agents.states, b.agents.states)
        np.testing.assert_array_equal(a.map.centerline, b.map.centerline)
        assert [p.id for p in a.map.polygons] == [p.id for p in b.map.polygons]


# ----------------------------------------------------------------------------------------- bad input


def test_missing_sdc_track(raw):
    bad = copy.deepcopy(raw["scene-0757"])
    del bad["tracks"]["ego"]
    with pytest.raises(ScenarioNetError, match="no SDC track") as err:
        scenario_to_scenes(bad, "bad.pkl")
    assert "bad.pkl" in str(err.value) and "scene-0757" in str(err.value)


def test_nan_sdc_state_skips_only_the_windows_that_use_it(raw):
    bad = copy.deepcopy(raw["scene-0757"])
    bad["tracks"]["ego"]["state"]["position"][100, 0] = np.nan
    scenes, skipped = convert_scenario(bad, "nan.pkl")
    good, _ = convert_scenario(raw["scene-0757"], "ok.pkl")
    assert skipped and len(scenes) + len(skipped) == len(good)
    for s in skipped:
        assert "log step 100" in s.reason and "tracks[sdc].state" in s.reason and "scene-0757" in s.item
    for s in scenes:  # survivors do not cover step 100
        t0 = _t0_step(s)
        assert not (t0 - 15 <= 100 <= t0 + 40)
    with pytest.raises(ScenarioNetError, match="log step 100"):
        scenario_to_scenes(bad, "nan.pkl")


def test_nan_agent_state_names_the_track(raw):
    bad = copy.deepcopy(raw["scene-0757"])
    tid = next(k for k, t in bad["tracks"].items() if k != "ego" and t["state"]["valid"][20:60].all())
    bad["tracks"][tid]["state"]["position"][30, 1] = np.inf
    _, skipped = convert_scenario(bad, "nan_agent.pkl")
    assert skipped and all(tid in s.reason for s in skipped)


def test_window_without_route(raw):
    bad = copy.deepcopy(raw["scene-0757"])
    bad["tracks"]["ego"]["state"]["heading"] = bad["tracks"]["ego"]["state"]["heading"] + np.pi  # faces every lane backwards
    scenes, skipped = convert_scenario(bad, "wrongway.pkl")
    assert not scenes and skipped
    assert all("without a route" in s.reason and "map.route" in s.reason for s in skipped)


def test_batch_import_skips_and_counts_bad_files(tmp_path, scenarionet_dir):
    src = tmp_path / "src"
    src.mkdir()
    good = scenarionet_dir / "sd_nuscenes_v1.0-mini_scene-0757.pkl"
    (src / "a_good.pkl").write_bytes(good.read_bytes())
    (src / "b_truncated.pkl").write_bytes(good.read_bytes()[:5000])
    (src / "c_notpickle.pkl").write_bytes(b"hello world, not a pickle at all")
    report = import_scenarionet([src], tmp_path / "bag", stride_s=1.0)
    assert report.files == 3 and report.files_read == 1
    assert report.skipped_count == 2
    reasons = {s.source.rsplit("/", 1)[-1]: s.reason for s in report.skipped}
    assert "truncated" in reasons["b_truncated.pkl"] and "corrupt" in reasons["c_notpickle.pkl"]
    assert "2 item(s) skipped" in report.summary()
    from navscore_ros.core.data.bags import read_scenes

    back = list(read_scenes(tmp_path / "bag"))
    assert len(back) == report.scenes_written == len(scenario_to_scenes(load_scenario(good), str(good), stride_s=1.0))
    first = scenario_to_scenes(load_scenario(good), str(good), stride_s=1.0)[0]
    assert back[0].token == first.token
    np.testing.assert_allclose(back[0].human_trajectory, first.human_trajectory)


def test_bad_stride(raw):
    with pytest.raises(ScenarioNetError, match="stride_s"):
        convert_scenario(raw["scene-0757"], "x.pkl", ImportOptions(stride_s=0.25))


# ----------------------------------------------------------------------------------------- shipped sample, metric


def test_shipped_bag_is_the_current_import(repo, converted):
    from navscore_ros.core.data.bags import FLOAT_CONTRACT, diff_messages, read_scenes
    from navscore_ros.wire.names import SCENE_TOPIC

    bag = repo / "bags" / "nuscenes_mini"
    size = sum(f.stat().st_size for f in bag.iterdir())
    assert size < 10 * 2**20
    assert (bag / "NOTICE").is_file() and "non-commercial" in (bag / "NOTICE").read_text().lower()
    shipped = list(read_scenes(bag))
    fresh = [s for name in sorted(converted) for s in converted[name][0]]
    assert len({s.log_name for s in shipped}) == 10
    assert [s.token for s in shipped] == [s.token for s in fresh], "regenerate: see bags/nuscenes_mini/README.md"
    # every field of every scene under the float contract of `navscore bags diff` (issue 22, item 12: on
    # another CPU a fresh import differs from the shipped bag by up to 4.5e-10 in 1,730 values)
    diff = diff_messages({SCENE_TOPIC: shipped}, {SCENE_TOPIC: fresh}, FLOAT_CONTRACT)
    assert diff.equal, [d.line() for d in diff.differences]
    assert diff.messages == {SCENE_TOPIC: (294, 294)} and diff.max_abs_diff < 1e-6


def test_logged_human_passes_the_metric(converted):
    """The labeler on the logged human: inside the drivable area, on route, no at-fault collision.

    The PDM-Closed reference only normalises EP; the human's own resampled poses stand in for it here.
    """
    from navscore_ros.core.labeling import label
    from navscore_ros.core.sim import reference_poses

    dac, nc, ddc = [], [], []
    for scenes, _ in converted.values():
        for s in scenes[::3]:
            lab = label(s, s.human_trajectory[None], reference=reference_poses(s.human_trajectory[None])[0])
            dac.append(lab.DAC[0])
            nc.append(lab.NC[0])
            ddc.append(lab.DDC[0])
    assert np.mean(np.asarray(dac) == 1) >= 0.95
    assert np.mean(np.asarray(nc) == 1) >= 0.9
    assert np.mean(np.asarray(ddc) == 1) >= 0.9


def test_traffic_lights_from_dynamic_map_states(raw):
    """ScenarioNet layout: dynamic_map_states[id] = {'lane': lane id, 'state': {'object_state': [per step]}}."""
    sc = copy.deepcopy(raw["scene-0061"])
    first, _ = convert_scenario(sc, "tl.pkl")
    conn = next(p.id for p in first[0].map.polygons if p.type == MapType.LANE_CONNECTOR)
    n = sc["length"]
    states = ["LANE_STATE_STOP"] * 30 + ["LANE_STATE_GO"] * (n - 30)
    sc["dynamic_map_states"] = {"tl_1": {"type": "TRAFFIC_LIGHT", "lane": conn, "state": {"object_state": states}},
                                "tl_2": {"type": "TRAFFIC_LIGHT", "lane": "no-such-lane", "state": {"object_state": states}}}
    scenes, _ = convert_scenario(sc, "tl.pkl")
    lights = scenes[0].map.traffic_lights  # t0 = step 15: red for steps 15..29
    assert [tl.lane_connector_id for tl in lights] == [conn]
    np.testing.assert_array_equal(lights[0].red, np.arange(15, 15 + 41) < 30)
