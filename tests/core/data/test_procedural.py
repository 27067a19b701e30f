"""Procedural NAVSIM-like logs: determinism, splits, NAVSIM scene cutting, map consistency, feature
rates, bad input, and the `navscore scenes` / `render` / `bench scenes` commands."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import shapely

from navscore_ros.cli import main
from navscore_ros.core.data.procedural import (
    ConfigError,
    GenerationReport,
    ScenesConfig,
    generate_log,
    generate_scenes,
    load_config,
)
from navscore_ros.core.data.procedural.cutting import CutReport, cut_scene, cut_scenes
from navscore_ros.core.data.procedural.stats import scene_stats
from navscore_ros.core.geometry import local_to_global, wrap_angle
from navscore_ros.core.scene import MapType, SceneValidationError
from tests.cliutil import last_json

REPO = Path(__file__).resolve().parents[3]
SHORT = ScenesConfig().replace(log={"duration_s": [20.0, 20.0]})
NO_STARTS = {"standstill_prob": 0.0, "stop_and_go_prob": 0.0, "creep_prob": 0.0}
EGO_FRONT, EGO_REAR, EGO_HALF_WIDTH = 4.049, 1.127, 1.1485


@pytest.fixture(scope="module")
def logs():
    return [generate_log(7, "train", i, SHORT) for i in range(4)]


@pytest.fixture(scope="module")
def scenes_by_log(logs):
    return [list(cut_scenes(log, SHORT.scenes)) for log in logs]


def _same_scene(a, b) -> None:
    assert a.token == b.token and a.previous_token == b.previous_token and a.timestamp_us == b.timestamp_us
    np.testing.assert_array_equal(a.human_trajectory, b.human_trajectory)
    np.testing.assert_array_equal(a.agents.states, b.agents.states)
    assert a.agents.ids == b.agents.ids
    assert [p.id for p in a.map.polygons] == [p.id for p in b.map.polygons]
    for p, q in zip(a.map.polygons, b.map.polygons, strict=True):
        np.testing.assert_array_equal(p.exterior, q.exterior)
    np.testing.assert_array_equal(a.map.centerline, b.map.centerline)
    assert [t.red.tolist() for t in a.map.traffic_lights] == [t.red.tolist() for t in b.map.traffic_lights]


def test_same_seed_gives_identical_scenes(scenes_by_log):
    again = list(cut_scenes(generate_log(7, "train", 1, SHORT), SHORT.scenes))
    assert len(again) == len(scenes_by_log[1]) > 20
    for a, b in zip(again, scenes_by_log[1], strict=True):
        _same_scene(a, b)
    other = list(cut_scenes(generate_log(8, "train", 1, SHORT), SHORT.scenes))
    assert other[0].token != again[0].token
    assert not np.allclose(other[0].ego_pose_global, again[0].ego_pose_global)


def test_splits_are_disjoint_by_log():
    tokens, logs = {}, {}
    for split in ("train", "val", "test"):
        scenes = list(generate_scenes(split, 2, 7, SHORT))
        assert {s.split for s in scenes} == {split}
        tokens[split] = {s.token for s in scenes}
        logs[split] = {s.log_name for s in scenes}
        assert len(logs[split]) == 2
    for a, b in (("train", "val"), ("train", "test"), ("val", "test")):
        assert not tokens[a] & tokens[b]
        assert not logs[a] & logs[b]
    # the same log index in two splits is a different log (different map), not a relabelled copy
    a, b = generate_log(7, "val", 0, SHORT), generate_log(7, "test", 0, SHORT)
    assert len(a.road_map.polygons) != len(b.road_map.polygons) or not np.allclose(
        a.road_map.corridor.heading[:10], b.road_map.corridor.heading[:10])


def test_previous_token_chain_and_half_second_spacing(scenes_by_log):
    for scenes in scenes_by_log:
        assert scenes[0].previous_token == ""
        for prev, cur in zip(scenes, scenes[1:], strict=False):
            assert cur.previous_token == prev.token
            assert cur.timestamp_us - prev.timestamp_us == 500_000
            assert cur.log_name == prev.log_name
        assert len({s.token for s in scenes}) == len(scenes)
        # a 20 s log at 10 Hz has 201 steps: current frames 15, 20, ..., 160 -> 30 scenes
        assert len(scenes) == 30


def test_history_and_future_timing(scenes_by_log):
    for s in scenes_by_log[0]:
        np.testing.assert_allclose(s.ego.history_times, [-1.5, -1.0, -0.5, 0.0])
        np.testing.assert_allclose(s.ego.history_poses[-1], 0.0, atol=1e-9)
        assert s.human_trajectory.shape == (8, 3)
        assert s.agents.states.shape[1] == 41 and s.agents.valid.shape[1] == 41
        for tl in s.map.traffic_lights:  # 2 Hz status held for 5 steps
            assert all(len(set(tl.red[f * 5:f * 5 + 5].tolist())) == 1 for f in range(8))


def test_human_trajectory_matches_logged_ego_motion(scenes_by_log):
    """Pose j of the human future is the ego_pose_global of the scene 0.5 (j+1) s later; history pose
    -k is the ego pose of the scene k frames earlier; the ego speed matches the pose displacement."""
    scenes = scenes_by_log[2]
    for i, s in enumerate(scenes):
        for j in range(8):
            if i + j + 1 < len(scenes):
                later = scenes[i + j + 1].ego_pose_global
                glob = local_to_global(s.human_trajectory[j], s.ego_pose_global)
                np.testing.assert_allclose(glob[:2], later[:2], atol=1e-6)
                assert abs(wrap_angle(glob[2] - later[2])) < 1e-6
        for k in range(1, 4):
            if i - k >= 0:
                glob = local_to_global(s.ego.history_poses[3 - k], s.ego_pose_global)
                np.testing.assert_allclose(glob[:2], scenes[i - k].ego_pose_global[:2], atol=1e-6)
        step = np.hypot(*s.human_trajectory[0, :2])
        assert abs(step / 0.5 - s.ego.velocity[0]) < 0.35 * max(1.0, s.ego.velocity[0])


def _corners(poses: np.ndarray) -> np.ndarray:
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    out = []
    for dx, dy in ((EGO_FRONT, EGO_HALF_WIDTH), (EGO_FRONT, -EGO_HALF_WIDTH), (-EGO_REAR, EGO_HALF_WIDTH),
                   (-EGO_REAR, -EGO_HALF_WIDTH)):
        out.append(np.stack([poses[:, 0] + c * dx - s * dy, poses[:, 1] + s * dx + c * dy], 1))
    return np.concatenate(out)


def test_map_consistency(scenes_by_log):
    """Lanes tile their roadblocks; the human's box stays on drivable area (almost always); the route
    centerline runs inside the route lanes / connectors; connectors sit inside intersections."""
    on, total, cl_in, cl_total = 0, 0, 0, 0
    for scenes in scenes_by_log:
        for s in scenes[::3]:
            polys = {p.id: p for p in s.map.polygons}
            drivable = shapely.union_all([shapely.Polygon(p.exterior) for p in s.map.polygons if p.type.is_drivable])
            pts = _corners(np.vstack([np.zeros((1, 3)), s.human_trajectory]))
            on += int(shapely.contains_xy(drivable, pts[:, 0], pts[:, 1]).sum())
            total += len(pts)
            route = shapely.union_all([shapely.Polygon(polys[i].exterior) for i in s.map.route_lane_ids]).buffer(0.01)
            cl = s.map.centerline
            cl_in += int(shapely.contains_xy(route, cl[:, 0], cl[:, 1]).sum())
            cl_total += len(cl)
            assert s.map.route_lane_ids and all(polys[i].type in (MapType.LANE, MapType.LANE_CONNECTOR)
                                                for i in s.map.route_lane_ids)
            inter = shapely.union_all([shapely.Polygon(p.exterior) for p in s.map.of_type(MapType.INTERSECTION)]) \
                if s.map.of_type(MapType.INTERSECTION) else None
            for lc in s.map.of_type(MapType.LANE_CONNECTOR):
                assert inter is not None and inter.buffer(0.05).contains(shapely.Polygon(lc.exterior)), lc.id
    assert on / total > 0.98
    assert cl_in / cl_total > 0.99


def test_lanes_tile_their_roadblocks(logs):
    for log in logs:
        polys = {p.id: p for p in log.road_map.polygons}
        blocks = [p for p in polys.values() if p.type == MapType.ROADBLOCK and not p.id.startswith("rbs")]
        assert blocks
        for rb in blocks:
            block = shapely.Polygon(rb.ring)
            lanes = [shapely.Polygon(p.ring) for k, p in polys.items() if k.startswith("ln" + rb.id[2:])]
            assert lanes, rb.id
            union = shapely.union_all(lanes)
            assert block.buffer(0.01).contains(union), rb.id
            # the roadblock only overlaps its neighbours by 0.1 m at each end
            width = block.area / max(union.area, 1e-9) * 0 + (union.area / (block.length / 2))
            assert block.area - union.area < 0.3 * width + 0.01 * block.area, rb.id
            assert sum(la.area for la in lanes) == pytest.approx(union.area, rel=1e-3)  # no lane overlaps


def test_centerline_covers_driving_ahead(scenes_by_log):
    for s in scenes_by_log[0][::5]:
        cl = s.map.centerline
        assert np.hypot(*np.diff(cl, axis=0).T).sum() > 100.0
        assert np.min(np.hypot(cl[:, 0], cl[:, 1])) < 1.5  # passes by the ego
        d = np.diff(cl, axis=0)
        assert np.all(d[:, 0] * np.cos(np.arctan2(d[:, 1], d[:, 0])) + d[:, 1] * np.sin(np.arctan2(d[:, 1], d[:, 0])) > 0)


def test_feature_rates_follow_the_config():
    no_junctions = SHORT.replace(map={"junction_rate_per_km": 0.0})
    # (without near-standstill situations: a red-light queue start moves the ego elsewhere on the map)
    many = SHORT.replace(map={"junction_rate_per_km": 12.0}, traffic={"density": 2.0}, starts=NO_STARTS)
    empty = SHORT.replace(traffic={"density": 0.0})
    st0 = scene_stats(generate_scenes("val", 3, 3, no_junctions))
    st1 = scene_stats(generate_scenes("val", 3, 3, many))
    st2 = scene_stats(generate_scenes("val", 2, 3, empty))
    assert st0["fraction"]["junction"] == 0.0 and st0["fraction"]["red_light"] == 0.0
    assert st1["fraction"]["junction"] > 0.15 and st1["fraction"]["red_light"] > 0.05
    assert st1["fraction"]["lead_vehicle_30m"] > 0.2 and st1["fraction"]["curb_2m"] > 0.2
    assert st1["tracks_per_scene"]["mean"] > st0["tracks_per_scene"]["mean"] > 0
    assert st2["tracks_per_scene"]["max"] == 0 and st2["fraction"]["lead_vehicle_30m"] == 0.0
    seen = set(st0["tracks_by_type_per_scene"]) | set(st1["tracks_by_type_per_scene"])
    assert {"vehicle", "pedestrian", "bicycle"} <= seen and seen & {"traffic_cone", "barrier"}


def test_scene_with_nan_state_is_a_clear_error(logs):
    log = generate_log(7, "train", 0, SHORT)
    c = log.scene_steps()[4]
    log.states.mover_xyh[0, c + 10, 1] = np.nan  # the ego's logged pose 1 s into the future
    with pytest.raises(SceneValidationError) as exc:
        cut_scene(log, c, "", SHORT.scenes)
    assert exc.value.field.startswith("human_trajectory") and log.name in str(exc.value) and f"step {c}" in str(exc.value)
    log = generate_log(7, "train", 0, SHORT)
    log.states.mover_xyh[1:, c + 3, 0] = np.nan  # other vehicles
    with pytest.raises(SceneValidationError, match="agents.states"):
        cut_scene(log, c, "", dataclasses.replace(SHORT.scenes, agents_from_2hz=False))


def test_window_without_route_is_skipped_and_counted():
    log = generate_log(7, "train", 3, SHORT)
    steps = list(log.scene_steps())
    # the ego runs off the end of its route in the last windows
    log.road_map.polygons = [p for p in log.road_map.polygons if not p.on_route]
    report = CutReport()
    assert list(cut_scenes(log, SHORT.scenes, report)) == []
    assert report.skipped_no_route == len(steps) and report.scenes == 0
    rep = GenerationReport()
    out = list(generate_scenes("train", 1, 7, SHORT, rep))
    assert rep.scenes == len(out) and rep.skipped_no_route == 0 and rep.logs == 1


def test_config_file_mirrors_defaults_and_rejects_typos(tmp_path):
    assert load_config(REPO / "config" / "scenes.yaml") == ScenesConfig()
    assert load_config(REPO / "config" / "scenes_moving_starts.yaml") == ScenesConfig().replace(starts=NO_STARTS)
    bad = tmp_path / "bad.yaml"
    bad.write_text("map:\n  junction_rate: 3\n")
    with pytest.raises(ConfigError, match="map.junction_rate"):
        load_config(bad)
    bad.write_text("traffic:\n  density: -1\n")
    with pytest.raises(ConfigError, match="traffic.density"):
        load_config(bad)
    with pytest.raises(ValueError, match="unknown split"):
        next(generate_scenes("dev", 1, 0))


def test_cli_generate_stats_render_bench(tmp_path, capsys):
    cfg = tmp_path / "short.yaml"
    cfg.write_text("log:\n  duration_s: [20, 20]\n")
    out = tmp_path / "bag"
    assert main(["scenes", "generate", "--split", "test", "--logs", "2", "--seed", "5", "--out", str(out),
                 "--config", str(cfg), "--no-progress"]) == 0
    gen = last_json(capsys.readouterr().out)
    assert gen["scenes"] == 60 and gen["skipped_no_route"] == 0
    (out / "README.md").write_text("kept")
    assert main(["scenes", "generate", "--split", "test", "--logs", "1", "--seed", "5", "--out", str(out),
                 "--config", str(cfg), "--no-progress"]) == 1  # exists: refuses to overwrite
    assert main(["scenes", "generate", "--split", "test", "--logs", "2", "--seed", "5", "--out", str(out),
                 "--config", str(cfg), "--no-progress", "--replace"]) == 0
    assert (out / "README.md").read_text() == "kept"
    capsys.readouterr()
    assert main(["scenes", "stats", str(tmp_path)]) == 0
    stats = last_json(capsys.readouterr().out)
    assert stats["scenes"] == 60 and stats["logs"] == 2 and stats["splits"] == {"test": 60}
    from navscore_ros.core.data.bags import read_scenes

    first = next(iter(read_scenes(out)))
    _same_scene(first, next(generate_scenes("test", 1, 5, SHORT)))
    png = tmp_path / "scene.png"
    assert main(["render", str(out), "--token", first.token, "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000
    assert main(["render", str(out), "--token", "nope", "--out", str(png)]) == 1
    capsys.readouterr()
    assert main(["bench", "scenes", "--logs", "1", "--config", str(cfg)]) == 0
    last = last_json(capsys.readouterr().out)
    assert last["scenes"] == 30 and last["scenes_per_s"] > 0


def test_stats_with_human_labels():
    scenes = list(generate_scenes("test", 1, 11, SHORT))[:6]
    st = scene_stats(scenes, labels=True)
    h = st["human"]
    assert h["scenes_labeled"] == 6 and set(h["fail_rate"]) == {"NC", "DAC", "DDC", "TLC", "TTC", "LK", "HC", "EC"}
    assert 0.0 <= min(h["mean"].values()) and max(h["mean"].values()) <= 1.0 and h["ms_per_scene"] > 0
    # consecutive 0.5 s scenes of one log: every scene but the first has its previous frame, so EC is defined
    assert st["ec_coverage"] == pytest.approx(5 / 6, abs=1e-4) and h["ec_scenes"] == 5
    assert h["mean"]["EC"] is not None and "worst" not in h
    worst = scene_stats(scenes, labels=True, worst=2)["human"]["worst"]
    assert set(worst) == set(h["fail_rate"]) and all(len(rows) <= 2 for rows in worst.values())


# ------------------------------------------------------------------------- near-standstill situations


def _ego_speed(log) -> np.ndarray:
    return np.hypot(*log.states.mover_vel[0].T)


def _forward_steps(log) -> np.ndarray:
    """Displacement of the ego between consecutive 10 Hz poses, projected on its heading."""
    xyh = log.states.mover_xyh[0]
    d = np.diff(xyh[:, :2], axis=0)
    return d[:, 0] * np.cos(xyh[:-1, 2]) + d[:, 1] * np.sin(xyh[:-1, 2])


def _bumper_gap(log, k: int) -> np.ndarray:
    """Gap from the ego's front bumper to the rear bumper of mover k along the corridor, per step."""
    st = log.states
    return st.mover_s[k] - log.mover_size[k, 0] / 2 - (st.mover_s[0] + EGO_FRONT)


@pytest.mark.parametrize("red_share", [1.0, 0.0])
def test_standstill_start_queue_pulls_away(red_share):
    """The ego starts stopped behind a queue (at a red light / behind stopped traffic); every queued
    vehicle, then the ego, moves off forward after the one ahead; no overlaps, no reversing."""
    cfg = SHORT.replace(starts={**NO_STARTS, "standstill_prob": 1.0, "red_light_share": red_share})
    log = generate_log(7, "train", 0, cfg)
    plan, st = log.starts, log.states
    assert plan is not None and plan.kinds == (("standstill", "red_light") if red_share else ("standstill",))
    queue = [int(k) for k in plan.queue]
    assert len(queue) == 3 and plan.leader == queue[0]
    v = _ego_speed(log)
    assert v[:15].max() < 0.05  # stopped for (at least) the first 1.5 s
    assert v.max() > 5.0 and v[-1] > 3.0  # and pulls away
    assert _forward_steps(log).min() >= -1e-6  # never backwards
    first_move = []
    for k in [0] + queue:
        assert (st.mover_lane[k, 0], st.mover_road[k, 0]) == (plan.ego_lane, st.mover_road[0, 0])
        speed = np.hypot(*st.mover_vel[k].T)
        assert speed.max() > 3.0
        first_move.append(int(np.argmax(speed > 0.3)))
        # vehicles face the lane direction
        lane_h = log.road_map.corridor.heading_at(st.mover_s[k, :20])
        assert np.abs(wrap_angle(st.mover_xyh[k, :20, 2] - lane_h)).max() < 0.05
    assert first_move == sorted(first_move, reverse=True) and first_move[0] > 15  # head first, the ego last
    # bumper-to-bumper gaps: ego -> leader -> ... -> head, never below 1.5 m while queued / pulling away
    chain = [0] + queue
    for back, front in zip(chain, chain[1:], strict=False):
        gap = st.mover_s[front] - log.mover_size[front, 0] / 2 - st.mover_s[back] - (
            EGO_FRONT if back == 0 else log.mover_size[back, 0] / 2)
        assert gap[:100].min() > 1.5, (back, front)
    if red_share:
        # the junction's light is red until the release and green after, and the scenes say so
        m, jn = log.road_map, plan.junction
        assert m.phases(np.array([jn]), plan.release_s - 0.05)[0] == 2 and m.phases(np.array([jn]), plan.release_s)[0] == 0
        scene = next(cut_scenes(log, cfg.scenes))
        ids = set(m.route_connector_ids[jn])
        lights = [tl for tl in scene.map.traffic_lights if tl.lane_connector_id in ids]
        assert lights
        t = st.times[15] + (np.arange(41) // 5) * 0.5
        for tl in lights:
            np.testing.assert_array_equal(tl.red, t < plan.release_s)
        line = m.junctions[jn].s0
        head = queue[-1]
        front = st.mover_s[head, 0] + log.mover_size[head, 0] / 2
        assert 1.0 < line - front < 4.0  # the head waits at the stop line


def test_stop_and_go_leader_makes_the_ego_stop_after_moving():
    log = generate_log(7, "train", 1, SHORT.replace(starts={**NO_STARTS, "stop_and_go_prob": 1.0}))
    plan = log.starts
    assert plan is not None and plan.kinds == ("stop_and_go",)
    v = _ego_speed(log)
    moved = np.maximum.accumulate(v) > 2.0
    stops = np.flatnonzero((v < 0.2) & moved)
    assert len(stops) and v[stops[0]:].max() > 2.0  # it stops after moving, then goes again
    assert _forward_steps(log).min() >= -1e-6
    gap = _bumper_gap(log, plan.leader)
    assert gap.min() > 1.5


def test_creeping_leader_makes_the_ego_creep():
    cfg = SHORT.replace(starts={**NO_STARTS, "creep_prob": 1.0})
    log = generate_log(7, "train", 0, cfg)
    plan = log.starts
    assert plan is not None and plan.kinds == ("creep",)
    lead = plan.leader
    assert cfg.starts.creep_speed_mps[0] <= plan.creep_v[lead] <= cfg.starts.creep_speed_mps[1]
    v, t = _ego_speed(log), log.states.times
    behind = (t > 4.0) & (t < plan.creep_until[lead])
    assert behind.sum() > 20 and _bumper_gap(log, lead)[behind].min() > 1.5
    assert v[behind].max() < plan.creep_v[lead] * 1.25 + 0.3  # creeps behind the crawl
    assert v[behind].mean() > 0.2 and v.max() > 3.0  # ... but does move, and speeds up afterwards
    assert _forward_steps(log).min() >= -1e-6


def test_without_standstill_situations_logs_equal_the_shipped_bag():
    """Probabilities 0 (config/scenes_moving_starts.yaml) reproduce bags/procedural_test; and a default-knob
    log that draws no situation is bit-identical to the same log without them."""
    from itertools import islice

    from navscore_ros.core.data.bags import read_scenes

    cfg = load_config(REPO / "config" / "scenes_moving_starts.yaml")
    log = generate_log(0, "test", 0, cfg)
    assert log.starts is None
    fresh = list(islice(cut_scenes(log, cfg.scenes), 3))
    shipped = list(islice(read_scenes(REPO / "bags" / "procedural_test"), 3))
    for a, b in zip(fresh, shipped, strict=True):
        assert a.token == b.token and a.previous_token == b.previous_token and a.timestamp_us == b.timestamp_us
        assert a.agents.ids == b.agents.ids
        for x, y in ((a.human_trajectory, b.human_trajectory), (a.agents.states, b.agents.states),
                     (a.ego.velocity, b.ego.velocity), (a.map.centerline, b.map.centerline),
                     (a.ego_pose_global, b.ego_pose_global)):
            np.testing.assert_allclose(x, y, atol=1e-9, rtol=0)
        assert [t.red.tolist() for t in a.map.traffic_lights] == [t.red.tolist() for t in b.map.traffic_lights]
    plain = [i for i in range(6) if generate_log(0, "test", i).starts is None]
    assert plain
    default, moving = generate_log(0, "test", plain[0]), generate_log(0, "test", plain[0], cfg)
    for key, value in default.states.__dict__.items():
        np.testing.assert_array_equal(value, getattr(moving.states, key))
    assert default.track_ids == moving.track_ids


SCENARIONET = REPO.parent / "shared" / "data" / "scenarionet_nuscenes_mini"


@pytest.mark.skipif(not SCENARIONET.exists(), reason="shared nuScenes sample not present")
def test_cli_import_scenarionet_wiring(tmp_path, capsys):
    src = sorted(SCENARIONET.glob("*.pkl"))[0]
    bad = tmp_path / "truncated.pkl"
    bad.write_bytes(src.read_bytes()[:100])
    out = tmp_path / "real"
    assert main(["scenes", "import-scenarionet", str(src), str(bad), "--out", str(out), "--stride", "2.0"]) == 0
    res = last_json(capsys.readouterr().out)
    assert res["scenes"] > 0 and res["skipped"] >= 1
    assert main(["scenes", "stats", str(out)]) == 0
    assert last_json(capsys.readouterr().out)["scenes"] == res["scenes"]
