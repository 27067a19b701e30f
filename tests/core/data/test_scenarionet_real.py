"""The importer scores real nuScenes scenes the way NAVSIM would: ego reference point, intersections, map extent,
stride (each fix on the ScenarioNet files in ../shared/data), and the scene statistics that show them."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import shapely

from navscore_ros.core.data.procedural.stats import scene_stats
from navscore_ros.core.data.scenarionet import (
    ImportOptions,
    ScenarioNetError,
    convert_scenario,
    load_scenario,
    sdc_box_size,
)
from navscore_ros.core.data.scenarionet.ego_point import (
    CENTER,
    REAR_AXLE,
    resolve_ego_reference,
    slip_offset,
    slip_samples,
)
from navscore_ros.core.data.scenarionet.scenes import map_radius, rear_axle_offset
from navscore_ros.core.geometry import local_to_global
from navscore_ros.core.labeling import label
from navscore_ros.core.scene import MapType


@pytest.fixture(scope="module")
def raw(scenarionet_dir):
    return {p.stem.split("_")[-1]: load_scenario(p) for p in sorted(scenarionet_dir.glob("*.pkl"))}


@pytest.fixture(scope="module")
def scenes(raw):
    return {name: convert_scenario(sc, name)[0] for name, sc in raw.items()}


def _pooled_slip(tracks) -> float:
    """d of lateral velocity = d x yaw rate, one regression over the turning steps of all ``tracks``."""
    samples = [slip_samples(st["position"], st["heading"], st["valid"]) for st in tracks]
    w = np.concatenate([s[0] for s in samples])
    lat = np.concatenate([s[1] for s in samples])
    return float(w @ lat / (w @ w))


# ----------------------------------------------------------------------------------------- 1. ego reference point


def test_slip_regression_puts_the_nuscenes_ego_on_its_rear_axle(raw):
    """A rear-axle point has no side slip; a box centre d ahead slips d x yaw rate. The evidence in the files."""
    sdc = _pooled_slip(sc["tracks"][sc["metadata"]["sdc_id"]]["state"] for sc in raw.values())
    vehicles = _pooled_slip(t["state"] for sc in raw.values() for k, t in sc["tracks"].items()
                            if k != sc["metadata"]["sdc_id"] and t["type"] == "VEHICLE")
    assert abs(sdc) < 0.2, sdc  # measured -0.07 m
    assert vehicles > 0.7, vehicles  # annotated box centres: measured +1.01 m
    d, n = slip_offset(**{k: raw["scene-0916"]["tracks"]["ego"]["state"][k] for k in ("position", "heading", "valid")})
    assert n >= 100 and abs(d) < 0.2
    # the SDC's positions moved 1.2 m forward along its heading read as a box centre
    st = raw["scene-0916"]["tracks"]["ego"]["state"]
    h = np.asarray(st["heading"]).reshape(-1)
    d_fwd, _ = slip_offset(np.asarray(st["position"])[:, :2] + 1.2 * np.c_[np.cos(h), np.sin(h)], h, st["valid"])
    assert d_fwd == pytest.approx(d + 1.2, abs=0.05)


def _with_sdc(sc: dict, shift: float = 0.0, dataset: str | None = None, reference: str | None = None) -> dict:
    out = copy.deepcopy(sc)
    st = out["tracks"]["ego"]["state"]
    h = np.asarray(st["heading"]).reshape(-1)
    st["position"][:, :2] += shift * np.c_[np.cos(h), np.sin(h)]
    if dataset is not None:
        out["metadata"]["dataset"] = dataset
    if reference is not None:
        out["tracks"]["ego"]["metadata"]["position_reference"] = reference
    return out


def test_ego_reference_is_decided_per_source(raw):
    sc = raw["scene-0916"]
    off = rear_axle_offset(sc, "x")
    assert off == pytest.approx(1.461 / 5.176 * 4.08)
    assert resolve_ego_reference(sc, "auto", off).point == REAR_AXLE  # nuScenes default
    assert resolve_ego_reference(sc, "auto", off).because == "dataset nuscenes"
    assert resolve_ego_reference(_with_sdc(sc, dataset="waymo"), "auto", off).point == CENTER
    assert resolve_ego_reference(_with_sdc(sc, reference="center"), "auto", off).point == CENTER
    assert resolve_ego_reference(_with_sdc(sc, reference="center"), "rear_axle", off).point == REAR_AXLE
    # an unknown source: the slip regression decides (and reports d)
    unknown = resolve_ego_reference(_with_sdc(sc, dataset="somewhere"), "auto", off)
    assert (unknown.point, unknown.because) == (REAR_AXLE, "slip regression") and abs(unknown.slip_d) < 0.2
    centred = resolve_ego_reference(_with_sdc(sc, shift=off, dataset="somewhere"), "auto", off)
    assert centred.point == CENTER and centred.slip_d == pytest.approx(off, abs=0.2)
    assert "slip regression d = " in centred.describe()
    with pytest.raises(ScenarioNetError, match="position_reference"):
        convert_scenario(_with_sdc(sc, reference="roof"), "bad.pkl")


def test_center_reference_places_the_rear_axle_behind_the_logged_point(raw, scenes):
    sc = raw["scene-0757"]
    off = rear_axle_offset(sc, "x")
    centre, _ = convert_scenario(sc, "x", ImportOptions(ego_reference="center"))
    for a, b in zip(scenes["scene-0757"][::9], centre[::9], strict=False):
        assert a.token == b.token
        pos, head = np.asarray(a.ego_pose_global[:2]), a.ego_pose_global[2]
        np.testing.assert_allclose(b.ego_pose_global[:2], pos - off * np.array([np.cos(head), np.sin(head)]), atol=1e-9)
    # a box-centre source declared so in its track metadata reads the same as --ego-reference center
    declared, _ = convert_scenario(_with_sdc(sc, reference="center"), "x")
    np.testing.assert_allclose(declared[0].ego_pose_global, centre[0].ego_pose_global, atol=1e-12)


# ----------------------------------------------------------------------------------------- 2. intersections


def _polygon(p) -> shapely.Polygon:
    return shapely.Polygon(p.exterior, p.holes)


def test_intersections_come_from_the_lane_connectors_inside_the_drivable_area(scenes):
    with_junction = 0
    for windows in scenes.values():
        for s in windows[::6]:
            isecs = s.map.of_type(MapType.INTERSECTION)
            with_junction += bool(isecs)
            if not isecs:
                continue
            drivable = shapely.union_all([_polygon(p).buffer(0) for p in s.map.of_type(MapType.ROADBLOCK)])
            junction = shapely.union_all([_polygon(p).buffer(0) for p in isecs])
            assert junction.difference(drivable.buffer(0.2)).area < 0.01 * junction.area  # never adds drivable area
            connectors = shapely.union_all([_polygon(p) for p in s.map.of_type(MapType.LANE_CONNECTOR)])
            assert junction.intersection(connectors).area > 0.3 * junction.area
    assert with_junction > 10


def test_explicit_intersection_flags_are_used_when_a_source_has_them(raw):
    sc = copy.deepcopy(raw["scene-0757"])
    lanes = [k for k, f in sc["map_features"].items() if f.get("type") == "LANE_SURFACE_STREET"]
    for k in lanes:
        sc["map_features"][k]["is_intersection"] = False  # the source says: no junction anywhere
    flagged_none, _ = convert_scenario(sc, "flags.pkl")
    assert all(not s.map.of_type(MapType.INTERSECTION) for s in flagged_none)


def test_intersections_exempt_correct_turns_from_lane_keeping(scenes):
    """A turn through a junction reads as off-lane without intersections (NAVSIM skips those steps)."""
    with_isec, without = [], []
    for windows in scenes.values():
        for s in windows[::3]:
            lk = label(s, s.human_trajectory[None]).unfiltered["LK"][0]
            with_isec.append(lk)
            bare = [p for p in s.map.polygons if p.type != MapType.INTERSECTION]
            stripped = dataclasses.replace(s, map=dataclasses.replace(s.map, polygons=tuple(bare)))
            without.append(label(stripped, s.human_trajectory[None]).unfiltered["LK"][0])
    fail_with, fail_without = np.mean(np.asarray(with_isec) < 1), np.mean(np.asarray(without) < 1)
    assert fail_with <= 0.12 and fail_without > fail_with + 0.05, (fail_with, fail_without)


# ----------------------------------------------------------------------------------------- 3. map extent


def test_map_covers_the_horizon_reach_at_speed(scenes):
    assert map_radius(0.0) == 60.0 and map_radius(30.0) == 100.0
    assert map_radius(14.8) == pytest.approx(14.8 * 4 + 16 + 4.049 + 20)
    fast = [s for w in scenes.values() for s in w if np.hypot(*s.ego.velocity) > 12.0]
    assert fast
    for s in fast:
        reach = map_radius(float(np.hypot(*s.ego.velocity)))
        xmax = max(float(np.max(p.exterior[:, 0])) for p in s.map.of_type(MapType.ROADBLOCK))
        assert xmax > 0.9 * reach  # the road ahead is kept to the reach, not cut at 60 m
    # scene-1077 drives 14.8 m/s: its human failed DAC on the old 60 m crop's edge
    dac = [label(s, s.human_trajectory[None]).unfiltered["DAC"][0] for s in scenes["scene-1077"][::2]]
    assert min(dac) == 1.0


def test_shipped_nuscenes_bag_stays_small(repo):
    bag = repo / "bags" / "nuscenes_mini"
    assert sum(f.stat().st_size for f in bag.iterdir()) < 10 * 2**20


# ----------------------------------------------------------------------------------------- 4. stride and statistics


def test_real_scenes_meet_the_navsim_sanity_aims(scenes):
    """Human fail rates on the imported nuScenes windows (every window; EC against the previous window)."""
    stream = [s for name in sorted(scenes) for s in scenes[name]]
    stats = scene_stats(stream, labels=True, worst=3)
    assert stats["ec_coverage"] >= 0.9
    assert stats["fraction"]["junction"] > 0.0
    human = stats["human"]
    assert human["ec_scenes"] == round(stats["ec_coverage"] * stats["scenes"])
    fail = human["fail_rate"]
    assert fail["NC"] <= 0.02 and fail["LK"] <= 0.12, fail
    # DAC: 8 of 294 windows, one tight left turn (scene-1094) the LQR-tracked human cuts by 0.7 m (see docs)
    assert fail["DAC"] <= 0.03, fail
    worst = human["worst"]["DAC"]
    assert 1 <= len(worst) <= 3 and all(r["value"] < 1 and len(r["token"]) == 16 for r in worst)
    assert {r["log"] for r in worst} == {"scene-1094"}


def test_ego_origin_is_the_logged_point_and_sdc_box_unchanged(raw, scenes):
    s = scenes["scene-0061"][10]
    t0 = int(round(s.timestamp_us / 1e5))
    st = raw["scene-0061"]["tracks"]["ego"]["state"]
    np.testing.assert_allclose(local_to_global(np.zeros(3), s.ego_pose_global)[:2], st["position"][t0, :2], atol=1e-9)
    assert sdc_box_size(raw["scene-0061"])[:2] == (pytest.approx(4.08), pytest.approx(1.73))
