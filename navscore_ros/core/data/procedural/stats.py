"""Scene statistics (``navscore scenes stats DIR``): counts and the rates of what makes trajectories fail.

Works on any scenes (procedural, imported, bags): per scene it checks

- ``lead_vehicle_30m``: a vehicle at t0 ahead along the route centerline (within 2 m of it laterally,
  heading within 45 degrees of the centerline) whose rear is at most 30 m beyond the ego's front bumper;
- ``junction``: the ego at t0 or a human-trajectory pose lies in an INTERSECTION polygon;
- ``red_light``: an on-route lane connector is red at some of the 41 steps;
- ``curb_2m``: the drivable-area boundary (union of ROADBLOCK / INTERSECTION / CARPARK_AREA) comes
  within 2 m of the human path (the rear-axle polyline from t0 through the 8 poses);

and ``ec_coverage``: the share of scenes whose ``previous_token`` names a scene seen earlier in the stream
(the frames on which EC is defined).

With ``labels=True``, the human trajectory's EPDMS sub-scores (unfiltered, from ``labeling.label``; EC
against the previous frame's simulated human states, over the frames that have one), their means and fail
rates (share of scenes below 1), and with ``worst=K`` the K lowest-scoring scenes per sub-score (token, log,
value; ties broken by stream order), so a rate can be traced to its scenes.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterable

import numpy as np
import shapely
from tqdm import tqdm

from navscore_ros.core import labeling
from navscore_ros.core.metric import SUBSCORES
from navscore_ros.core.scene import AgentType, MapType, Scene

EGO_FRONT = 4.049


def _lead_vehicle(scene: Scene, within: float = 30.0) -> bool:
    cl = scene.map.centerline
    ag = scene.agents
    if not len(ag):
        return False
    sel = ag.valid[:, 0] & (ag.types == int(AgentType.VEHICLE))
    if not sel.any():
        return False
    line = shapely.LineString(cl)
    pts = shapely.points(ag.states[sel, 0, :2])
    s_ag = shapely.line_locate_point(line, pts)
    s_ego = line.project(shapely.Point(0.0, 0.0))
    lateral = shapely.distance(line, pts)
    seg = np.clip(np.searchsorted(np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(cl, axis=0).T))]), s_ag) - 1,
                  0, len(cl) - 2)
    d = cl[seg + 1] - cl[seg]
    cl_heading = np.arctan2(d[:, 1], d[:, 0])
    dh = np.abs((ag.states[sel, 0, 2] - cl_heading + np.pi) % (2 * np.pi) - np.pi)
    gap = s_ag - ag.length[sel] / 2 - (s_ego + EGO_FRONT)
    return bool(np.any((s_ag > s_ego) & (gap <= within) & (lateral < 2.0) & (dh < np.pi / 4)))


def _junction(scene: Scene) -> bool:
    polys = scene.map.of_type(MapType.INTERSECTION)
    if not polys:
        return False
    pts = np.vstack([[0.0, 0.0], scene.human_trajectory[:, :2]]) if scene.human_trajectory is not None else np.zeros((1, 2))
    for p in polys:
        if shapely.contains_xy(shapely.Polygon(p.exterior, p.holes), pts[:, 0], pts[:, 1]).any():
            return True
    return False


def _red_light(scene: Scene) -> bool:
    return any(tl.red.any() and tl.lane_connector_id in scene.map.route_lane_ids for tl in scene.map.traffic_lights)


def _curb_distance(scene: Scene) -> float:
    polys = [shapely.Polygon(p.exterior, p.holes) for p in scene.map.of_type(MapType.ROADBLOCK, MapType.INTERSECTION,
                                                                             MapType.CARPARK_AREA)]
    if not polys or scene.human_trajectory is None:
        return float("inf")
    area = shapely.union_all([p.buffer(0) for p in polys]).buffer(0)  # polygonal, valid
    path = shapely.LineString(np.vstack([[0.0, 0.0], scene.human_trajectory[:, :2]]))
    return float(shapely.distance(shapely.boundary(area), path))


def scene_features(scene: Scene) -> dict[str, bool]:
    return {"lead_vehicle_30m": _lead_vehicle(scene), "junction": _junction(scene),
            "red_light": _red_light(scene), "curb_2m": _curb_distance(scene) < 2.0}


def scene_stats(scenes: Iterable[Scene], labels: bool = False, progress: bool = False, worst: int = 0) -> dict:
    """Aggregate statistics of ``scenes`` (one pass, streaming); see the module docstring."""
    n = 0
    seen: set[str] = set()
    with_previous = 0
    human_states: dict[str, np.ndarray] = {}  # the last scene of each log -> its simulated human states
    label_ids: list[tuple[str, str]] = []
    logs: set[str] = set()
    splits: Counter = Counter()
    n_tracks, n_agents_t0 = [], []
    types: Counter = Counter()
    feats: Counter = Counter()
    label_rows, label_time = [], 0.0
    it = scenes
    if progress:
        it = tqdm(scenes, desc="scenes", unit="scene")
    for scene in it:
        n += 1
        logs.add(scene.log_name)
        splits[scene.split or "-"] += 1
        ag = scene.agents
        n_tracks.append(len(ag))
        at0 = ag.valid[:, 0] if len(ag) else np.zeros(0, bool)
        n_agents_t0.append(int((at0 & (ag.types <= int(AgentType.BICYCLE))).sum()) if len(ag) else 0)
        for t in ag.types.tolist():
            types[AgentType(t).name.lower()] += 1
        for k, v in scene_features(scene).items():
            feats[k] += int(v)
        has_previous = bool(scene.previous_token) and scene.previous_token in seen
        with_previous += int(has_previous)
        seen.add(scene.token)
        if labels and scene.human_trajectory is not None:
            previous = human_states.get(scene.log_name) if has_previous else None
            row, states, dt = _human_labels(scene, previous)
            human_states[scene.log_name] = states
            label_rows.append(row)
            label_ids.append((scene.token, scene.log_name))
            label_time += dt
    out: dict = {
        "scenes": n, "logs": len(logs), "splits": dict(splits),
        "tracks_per_scene": _summary(n_tracks), "agents_at_t0_per_scene": _summary(n_agents_t0),
        "tracks_by_type_per_scene": {k: round(v / max(n, 1), 2) for k, v in sorted(types.items())},
        "fraction": {k: round(feats[k] / max(n, 1), 4) for k in ("lead_vehicle_30m", "junction", "red_light", "curb_2m")},
        "ec_coverage": round(with_previous / max(n, 1), 4),
    }
    if labels:
        arr = np.array(label_rows, dtype=np.float64).reshape(-1, len(SUBSCORES))
        rated = [k for k in SUBSCORES if k != "EP"]
        out["human"] = {
            "scenes_labeled": len(arr),
            "ec_scenes": int(np.isfinite(arr[:, SUBSCORES.index("EC")]).sum()),
            "mean": {k: _nanmean(arr[:, i]) for i, k in enumerate(SUBSCORES)},
            "fail_rate": {k: _fail_rate(arr[:, SUBSCORES.index(k)]) for k in rated},
            "reference": "reference.reference_trajectory (PDM-Closed)",
            "ms_per_scene": round(1000.0 * label_time / max(len(arr), 1), 2),
        }
        if worst > 0:
            out["human"]["worst"] = {k: _worst(arr[:, SUBSCORES.index(k)], label_ids, worst) for k in rated}
    return out


def _nanmean(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return _r(values.mean()) if len(values) else None


def _fail_rate(values: np.ndarray) -> float | None:
    """Share of the scenes where the sub-score is defined (EC: with a previous frame) that score below 1."""
    values = values[np.isfinite(values)]
    return _r(np.mean(values < 1.0)) if len(values) else None


def _worst(values: np.ndarray, ids: list[tuple[str, str]], k: int) -> list[dict]:
    """The (at most) ``k`` scenes with the lowest value below 1, lowest first (stable: stream order on ties)."""
    order = [int(i) for i in np.argsort(np.where(np.isfinite(values), values, np.inf), kind="stable")]
    return [{"token": ids[i][0], "log": ids[i][1], "value": _r(values[i])} for i in order[:k] if values[i] < 1.0]


def _r(x) -> float | None:
    return None if not np.isfinite(x) else round(float(x), 4)


def _summary(values: list[int]) -> dict:
    if not values:
        return {"mean": 0.0, "median": 0.0, "min": 0, "max": 0}
    a = np.asarray(values)
    return {"mean": round(float(a.mean()), 2), "median": float(np.median(a)), "min": int(a.min()), "max": int(a.max())}


def _human_labels(scene: Scene, previous: np.ndarray | None) -> tuple[list[float], np.ndarray, float]:
    """The human trajectory's unfiltered sub-scores (EP against the PDM-Closed reference; EC against
    ``previous``, the previous frame's simulated human states, NaN without), its simulated states and the
    seconds it took."""
    t = time.perf_counter()
    labels = labeling.label(scene, scene.human_trajectory[None], previous=previous)
    unfiltered = labels.unfiltered
    return [float(unfiltered[k][0]) for k in SUBSCORES], np.asarray(labels.states)[0], time.perf_counter() - t
