"""Import real recorded scenes from ScenarioNet scenario descriptions into navscore scenes.

ScenarioNet (metadriverse/scenarionet) converts nuScenes, nuPlan, Waymo, Argoverse 2 and Lyft into one
pickled dict per scenario ("ScenarioDescription"): ``metadata`` (``sdc_id``, ``ts`` at 10 Hz, ...),
``tracks[id]`` (``type`` and per-step ``state`` arrays in global metres), ``map_features[id]`` (``type``,
``polyline``, optionally ``polygon``) and ``dynamic_map_states`` (traffic lights). This module cuts such a
scenario into NAVSIM-style windows and converts each into a :class:`~navscore_ros.core.scene.Scene`:

- **Windows** at ``stride_s`` (default 1 s; 0.5 s reproduces NAVSIM's overlap and fills
  ``previous_token``): 1.5 s history (4 logged states at -1.5, -1.0, -0.5, 0 s), 4 s future
  (human trajectory = the SDC's 8 poses at 0.5 s), agents over t = 0..4 s at 10 Hz (41 steps).
- **Ego frame** = the rear axle at t0. ScenarioNet's SDC position is the box centre, so the rear axle is
  placed ``rear_axle_to_center`` metres behind it along the heading (see :data:`PACIFICA_REAR_AXLE_FRACTION`).
- **Ego box quirk**: nuScenes' SDC has length and width swapped (1.73 / 4.08); :func:`sdc_box_size`
  returns them as (longer, shorter).
- **Drivable area** = even-odd fill of all ``boundary_*`` rings (symmetric difference of the ring
  polygons, built with shapely), clipped to a square around the ego, stored as ROADBLOCK polygons with holes.
- **Lanes**: ``LANE_SURFACE_STREET`` features carrying a ``polygon`` are nuScenes *lanes* (their polygon is
  used); those without one are *lane connectors* (ScenarioNet's nuScenes converter gives connectors no
  polygon; they are the curved ones: 38-45 % turn by > 0.5 rad against 1-12 % of the polygon features), so
  their centerline is buffered by ``connector_half_width``. ScenarioNet's ``speed_limit_kmh`` (a constant
  100 placeholder in its nuScenes converter) is not trusted: speed limits are left NaN (PDM-Closed's 15 m/s
  fallback).
- **Route** = the lanes the logged ego path follows: every 10 Hz SDC pose from the window's first history
  state to the end of the log is matched to the lane whose polygon holds the box centre with the smallest
  lateral + heading cost (heading within 60 deg); the route centerline is each matched lane's centerline
  between the ego's entry and exit projections, concatenated in driving order, continued past the log end
  along the straightest successor lanes up to ``route_ahead_m``.
- **Traffic lights** from ``dynamic_map_states`` when present: a light whose ``lane`` is a lane connector
  becomes a :class:`TrafficLight` red at the steps its state is a STOP/RED state.
- **Agents**: VEHICLE / PEDESTRIAN / CYCLIST / TRAFFIC_CONE / TRAFFIC_BARRIER -> AgentType; boxes from the
  track's own length/width/height at its first valid step in the window.

Bad input raises :class:`ScenarioNetError` naming the file, the window and the field. :func:`import_scenarionet`
(batch) skips the bad file or window, counts it and returns an :class:`ImportReport` listing every skip.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from scipy.signal import savgol_filter
from shapely.geometry import LineString, MultiPolygon, Polygon

from navscore_ros.core.data.safe_pickle import CorruptPickleError, UnsafePickleError, load_restricted
from navscore_ros.core.geometry import global_to_local, rotate_vectors, wrap_angle
from navscore_ros.core.scene import (
    SIM_STEPS,
    TRAJ_STEPS,
    AgentTracks,
    AgentType,
    DrivingCommand,
    EgoStatus,
    MapLayers,
    MapPolygon,
    MapType,
    Scene,
    SceneValidationError,
    TrafficLight,
)

#: nuPlan's Chrysler Pacifica: rear axle to box centre (1.461 m) over length (5.176 m). The SDC's rear
#: axle is placed this fraction of its (swap-corrected) length behind the logged box centre: 1.15 m for
#: nuScenes' 4.08 m Renault Zoe. A documented approximation: the Zoe's true offset is not in the files.
PACIFICA_REAR_AXLE_FRACTION = 1.461 / 5.176

HISTORY_STEPS = 15  # 1.5 s at 10 Hz before t0
FUTURE_STEPS = 40  # 4.0 s at 10 Hz after t0
HISTORY_OFFSETS = np.array([-15, -10, -5, 0])  # 10 Hz steps of the 4 history states
FUTURE_OFFSETS = np.arange(1, TRAJ_STEPS + 1) * 5  # 10 Hz steps of the 8 human poses (0.5 s apart)

TYPE_MAP = {
    "VEHICLE": AgentType.VEHICLE,
    "PEDESTRIAN": AgentType.PEDESTRIAN,
    "CYCLIST": AgentType.BICYCLE,
    "TRAFFIC_CONE": AgentType.TRAFFIC_CONE,
    "TRAFFIC_BARRIER": AgentType.BARRIER,
}
#: ScenarioNet / MetaDrive light states that mean "red" (stop); everything else counts as not red (NAVSIM).
RED_LIGHT_STATES = frozenset({"LANE_STATE_STOP", "LANE_STATE_ARROW_STOP", "LANE_STATE_FLASHING_STOP",
                              "TRAFFIC_LIGHT_RED", "RED", "STOP"})


class ScenarioNetError(ValueError):
    """A scenario file, scenario or window cannot be imported; the message names file, scene and field."""

    def __init__(self, source: str, item: str, field_name: str, problem: str):
        self.source = source
        self.item = item
        self.field = field_name
        self.problem = problem
        super().__init__(f"{source}: {item}: field {field_name!r}: {problem}")


@dataclass(frozen=True)
class SkippedItem:
    """One file or window a batch import skipped, and why."""

    source: str
    item: str
    reason: str


@dataclass
class ImportReport:
    """What :func:`import_scenarionet` did: files read, scenes written, every skipped item with its reason."""

    out_dir: Path | None = None
    files: int = 0
    files_read: int = 0
    scenes_written: int = 0
    scenes_per_file: dict[str, int] = field(default_factory=dict)
    skipped: list[SkippedItem] = field(default_factory=list)

    @property
    def skipped_count(self) -> int:
        return len(self.skipped)

    def summary(self) -> str:
        lines = [f"import-scenarionet: {self.files} file(s), {self.files_read} read, "
                 f"{self.scenes_written} scene(s) written to {self.out_dir}, {self.skipped_count} item(s) skipped"]
        lines += [f"  skipped {s.source} {s.item}: {s.reason}" for s in self.skipped]
        return "\n".join(lines)


@dataclass(frozen=True)
class ImportOptions:
    """Knobs of the conversion (defaults reproduce the shipped ``bags/nuscenes_mini``)."""

    stride_s: float = 1.0
    split: str = "test"
    map_radius_m: float = 60.0  # half-size of the ego-aligned square of map kept per window
    connector_half_width: float = 1.75  # buffer of connector centerlines [m]
    rear_axle_to_center: float | None = None  # None: PACIFICA_REAR_AXLE_FRACTION x SDC length
    route_ahead_m: float = 120.0  # extend the centerline past the log end along successor lanes
    max_match_heading: float = math.radians(60.0)
    simplify_tol_m: float = 0.05  # shapely simplify tolerance for stored polygons


# --------------------------------------------------------------------------------------------- reading


def load_scenario(path: str | Path) -> dict:
    """Read one ScenarioNet pickle with the restricted unpickler and check its top-level layout."""
    source = str(path)
    try:
        data = load_restricted(path)
    except (UnsafePickleError, CorruptPickleError) as exc:
        raise ScenarioNetError(source, "file", "<pickle>", str(exc)) from None
    if not isinstance(data, dict):
        raise ScenarioNetError(source, "file", "<root>", f"expected a scenario dict, got {type(data).__name__}")
    for key in ("metadata", "tracks", "map_features"):
        if not isinstance(data.get(key), dict):
            raise ScenarioNetError(source, "file", key, "missing or not a dict: not a ScenarioNet scenario")
    return data


def iter_scenario_files(paths: Iterable[str | Path]) -> list[Path]:
    """Expand files and directories (``*.pkl`` inside, sorted; ScenarioNet's ``dataset_*.pkl`` indexes skipped)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(f for f in p.glob("*.pkl") if not f.name.startswith("dataset_"))
        else:
            out.append(p)
    return out


def sdc_box_size(scenario: dict, source: str = "<scenario>") -> tuple[float, float, float]:
    """(length, width, height) of the SDC. nuScenes swaps length and width: the longer one is the length."""
    state = _sdc_track(scenario, source)["state"]
    valid = np.asarray(state["valid"]).astype(bool)
    dims = [float(np.asarray(state[k]).reshape(-1)[valid][0]) for k in ("length", "width", "height")]
    return max(dims[0], dims[1]), min(dims[0], dims[1]), dims[2]


def _sdc_track(scenario: dict, source: str) -> dict:
    sid = str(scenario.get("id", scenario.get("metadata", {}).get("scenario_id", "?")))
    sdc_id = scenario.get("metadata", {}).get("sdc_id")
    if sdc_id is None:
        raise ScenarioNetError(source, f"scenario {sid}", "metadata.sdc_id", "missing: no SDC track named")
    track = scenario.get("tracks", {}).get(sdc_id)
    if track is None:
        raise ScenarioNetError(source, f"scenario {sid}", f"tracks[{sdc_id!r}]", "no SDC track in the scenario")
    return track


# --------------------------------------------------------------------------------------------- the map


@dataclass
class _Lane:
    id: str
    type: MapType
    centerline: np.ndarray  # (N, 2) global
    headings: np.ndarray  # (N,) global
    polygon: Polygon  # global


@dataclass
class _ScenarioMap:
    drivable: shapely.Geometry  # global even-odd fill of the boundary rings
    lanes: list[_Lane]
    tree: shapely.STRtree  # over lane polygons
    successors: dict[int, list[int]]  # lane index -> lane indices starting where it ends


def _polyline(feature: dict) -> np.ndarray:
    return np.asarray(feature["polyline"], dtype=np.float64).reshape(-1, np.asarray(feature["polyline"]).shape[-1])


def _largest_polygon(geom) -> Polygon | None:
    geom = shapely.make_valid(geom)
    polys = [g for g in getattr(geom, "geoms", [geom]) if isinstance(g, Polygon) and not g.is_empty]
    polys += [p for g in getattr(geom, "geoms", []) if isinstance(g, MultiPolygon) for p in g.geoms]
    return max(polys, key=lambda g: g.area) if polys else None


def build_map(scenario: dict, source: str, options: ImportOptions = ImportOptions()) -> _ScenarioMap:
    """Global drivable area, lanes and lane connectors, and the successor graph of one scenario."""
    sid = str(scenario.get("id", "?"))
    rings = []
    lanes: list[_Lane] = []
    for fid, feat in scenario["map_features"].items():
        fid = str(fid)
        try:
            if fid.startswith("boundary_"):
                pts = _polyline(feat)[:, :2]
                if len(pts) >= 3:
                    rings.append(shapely.make_valid(Polygon(pts)))
            elif feat.get("type") == "LANE_SURFACE_STREET":
                line = _polyline(feat)
                if len(line) < 2 or not np.all(np.isfinite(line[:, :2])):
                    continue
                xy = line[:, :2]
                d = np.diff(xy, axis=0)
                keep = np.r_[True, np.hypot(d[:, 0], d[:, 1]) > 1e-6]
                xy = xy[keep]
                if len(xy) < 2:
                    continue
                d = np.diff(xy, axis=0)
                seg_h = np.arctan2(d[:, 1], d[:, 0])
                headings = np.r_[seg_h, seg_h[-1]]
                if "polygon" in feat and len(feat["polygon"]) >= 3:
                    kind = MapType.LANE
                    poly = _largest_polygon(Polygon(np.asarray(feat["polygon"], dtype=np.float64)[:, :2]))
                else:
                    kind = MapType.LANE_CONNECTOR
                    poly = LineString(xy).buffer(options.connector_half_width, cap_style="flat", quad_segs=2)
                    poly = _largest_polygon(poly)
                if poly is None:
                    continue
                lanes.append(_Lane(fid, kind, xy, headings, poly))
        except (KeyError, TypeError, ValueError) as exc:
            raise ScenarioNetError(source, f"scenario {sid}", f"map_features[{fid!r}]", f"unreadable: {exc}") from None
    if not rings:
        raise ScenarioNetError(source, f"scenario {sid}", "map_features[boundary_*]", "no drivable-area boundary rings")
    drivable = rings[0]
    for ring in rings[1:]:
        drivable = shapely.symmetric_difference(drivable, ring)  # even-odd fill
    if not lanes:
        raise ScenarioNetError(source, f"scenario {sid}", "map_features[LANE_SURFACE_STREET]", "no lanes")
    tree = shapely.STRtree([ln.polygon for ln in lanes])
    # successor graph: lanes whose first point is within 0.5 m of this lane's last point, heading within 45 deg
    starts = np.array([ln.centerline[0] for ln in lanes])
    start_h = np.array([ln.headings[0] for ln in lanes])
    successors: dict[int, list[int]] = {}
    for i, ln in enumerate(lanes):
        dist = np.hypot(*(starts - ln.centerline[-1]).T)
        ok = (dist < 0.5) & (np.abs(wrap_angle(start_h - ln.headings[-1])) < math.radians(45.0))
        ok[i] = False
        successors[i] = [int(j) for j in np.flatnonzero(ok)]
    return _ScenarioMap(drivable, lanes, tree, successors)


def _nearest_on_polyline(xy: np.ndarray, p: np.ndarray) -> tuple[float, float, int]:
    """(distance, arc length, segment index) of the closest point of polyline ``xy`` to point ``p``."""
    a, b = xy[:-1], xy[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    proj = a + t[:, None] * ab
    d = np.hypot(*(proj - p).T)
    k = int(np.argmin(d))
    seg_len = np.hypot(*ab.T)
    s = float(np.sum(seg_len[:k]) + t[k] * seg_len[k])
    return float(d[k]), s, k


def match_lanes(smap: _ScenarioMap, centers: np.ndarray, headings: np.ndarray, max_heading: float,
                moving: np.ndarray | None = None) -> np.ndarray:
    """Lane index matched to each SDC pose (box centre, heading), -1 where none fits.

    A lane fits when its polygon contains the centre (or lies within 1 m of it) and its local
    centerline heading is within ``max_heading``; the best has the smallest lateral distance +
    2 m/rad x heading error. A standing ego (``moving`` False) whose heading is unreliable still
    needs the heading test: parked cars face their lane.
    """
    out = np.full(len(centers), -1, dtype=np.int64)
    points = shapely.points(centers)
    pairs = smap.tree.query(points, predicate="dwithin", distance=1.0)
    best = np.full(len(centers), np.inf)
    for pi, li in zip(*pairs, strict=True):
        lane = smap.lanes[li]
        d, _, k = _nearest_on_polyline(lane.centerline, centers[pi])
        herr = abs(float(wrap_angle(headings[pi] - lane.headings[k])))
        if herr > max_heading:
            continue
        cost = d + 2.0 * herr
        if cost < best[pi]:
            best[pi], out[pi] = cost, li
    return out


def _route_for_window(smap: _ScenarioMap, matched: np.ndarray, centers: np.ndarray, first: int,
                      route_ahead_m: float) -> tuple[list[int], np.ndarray]:
    """Route lane indices (driving order) and global centerline from matches at steps >= ``first``."""
    seq = matched[first:]
    pts = centers[first:]
    runs: list[tuple[int, int, int]] = []  # (lane, first step, last step)
    for t, li in enumerate(seq):
        if li < 0:
            continue
        if runs and runs[-1][0] == li:
            runs[-1] = (li, runs[-1][1], t)
        else:
            runs.append((int(li), t, t))
    if not runs:
        return [], np.zeros((0, 2))
    pieces: list[np.ndarray] = []
    for r, (li, t_in, t_out) in enumerate(runs):
        xy = smap.lanes[li].centerline
        line = LineString(xy)
        s_in = 0.0 if r == 0 else line.project(shapely.Point(pts[t_in]))
        s_out = line.length if r == len(runs) - 1 else line.project(shapely.Point(pts[t_out]))
        if s_out <= s_in + 1e-6:
            continue
        pieces.append(_sub_polyline(xy, s_in, s_out))
    order = list(dict.fromkeys(li for li, _, _ in runs))
    # extend past the log end along the straightest successors
    last = runs[-1][0]
    ahead = sum(_length(p) for p in pieces) - LineString(np.concatenate(pieces)).project(
        shapely.Point(centers[-1])) if pieces else 0.0
    visited = set(order)
    while ahead < route_ahead_m:
        succ = [j for j in smap.successors.get(last, []) if j not in visited]
        if not succ:
            break
        h_end = smap.lanes[last].headings[-1]
        nxt = min(succ, key=lambda j: abs(float(wrap_angle(smap.lanes[j].headings[-1] - h_end))))
        pieces.append(smap.lanes[nxt].centerline)
        order.append(nxt)
        visited.add(nxt)
        ahead += _length(smap.lanes[nxt].centerline)
        last = nxt
    if not pieces:
        return order, np.zeros((0, 2))
    line = np.concatenate(pieces)
    d = np.hypot(*np.diff(line, axis=0).T)
    line = line[np.r_[True, d > 0.05]]
    return order, line


def _length(xy: np.ndarray) -> float:
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))


def _sub_polyline(xy: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """The part of polyline ``xy`` between arc lengths ``s0`` < ``s1`` (end points interpolated)."""
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
    inner = xy[(s > s0) & (s < s1)]
    p0 = np.array([np.interp(s0, s, xy[:, 0]), np.interp(s0, s, xy[:, 1])])
    p1 = np.array([np.interp(s1, s, xy[:, 0]), np.interp(s1, s, xy[:, 1])])
    return np.vstack([p0, inner, p1])


# --------------------------------------------------------------------------------------------- windows


def _token(dataset: str, scenario_id: str, t0_step: int) -> str:
    """16 hex characters (NAVSIM-like; 17 would read as 'synthetic'), deterministic per window."""
    return hashlib.sha1(f"scenarionet/{dataset}/{scenario_id}/{t0_step}".encode()).hexdigest()[:16]


def _finite_or_raise(source: str, item: str, name: str, arr: np.ndarray, steps: np.ndarray) -> None:
    bad = ~np.all(np.isfinite(arr.reshape(len(arr), -1)), axis=1)
    if bad.any():
        raise ScenarioNetError(source, item, name, f"non-finite value at log step {int(steps[np.argmax(bad)])}")


def _poly_to_local(poly: Polygon, origin: np.ndarray, tol: float) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    if tol > 0:
        poly = poly.simplify(tol, preserve_topology=True)
    ext = global_to_local(np.asarray(poly.exterior.coords)[:-1, :2], origin)
    holes = tuple(global_to_local(np.asarray(r.coords)[:-1, :2], origin) for r in poly.interiors if len(r.coords) >= 4)
    return ext, holes


def _polygons_of(geom) -> list[Polygon]:
    if geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    return [p for g in getattr(geom, "geoms", []) for p in _polygons_of(g)]


def _traffic_lights(scenario: dict, lane_ids: dict[str, int], smap: _ScenarioMap, t0: int) -> list[TrafficLight]:
    """Red-light masks over the 41 steps for lights on lane connectors (``dynamic_map_states``)."""
    out = []
    for key, light in (scenario.get("dynamic_map_states") or {}).items():
        lane = str(light.get("lane", key)) if isinstance(light, dict) else str(key)
        li = lane_ids.get(lane)
        if li is None or smap.lanes[li].type != MapType.LANE_CONNECTOR:
            continue
        states = (light.get("state") or {}).get("object_state") if isinstance(light, dict) else None
        if states is None:
            continue
        states = list(states)
        idx = np.clip(np.arange(t0, t0 + SIM_STEPS), 0, len(states) - 1) if states else []
        red = np.array([str(states[i]) in RED_LIGHT_STATES for i in idx], dtype=bool)
        if len(red) == SIM_STEPS:
            out.append(TrafficLight(lane, red))
    return out


def _driving_command(human: np.ndarray) -> DrivingCommand:
    """nuScenes-style command (as in UniAD/VAD): lateral offset of the 4 s human pose beyond +-2 m."""
    y = float(human[-1, 1])
    return DrivingCommand.LEFT if y > 2.0 else DrivingCommand.RIGHT if y < -2.0 else DrivingCommand.STRAIGHT


def convert_scenario(scenario: dict, source: str, options: ImportOptions = ImportOptions()
                     ) -> tuple[list[Scene], list[SkippedItem]]:
    """All windows of one scenario: (valid scenes, skipped windows with reasons).

    Scenario-level problems (no SDC track, no map, unusable time axis) raise :class:`ScenarioNetError`;
    window-level problems (NaN states, no route, a scene that fails validation) skip that window only.
    """
    meta = scenario.get("metadata", {})
    sid = str(scenario.get("id", meta.get("scenario_id", "?")))
    item = f"scenario {sid}"
    dataset = str(meta.get("dataset", "unknown"))
    sdc = _sdc_track(scenario, source)
    try:
        st = sdc["state"]
        pos = np.asarray(st["position"], dtype=np.float64)[:, :2]
        head = np.asarray(st["heading"], dtype=np.float64).reshape(-1)
        valid = np.asarray(st["valid"]).astype(bool).reshape(-1)
    except (KeyError, TypeError, ValueError) as exc:
        raise ScenarioNetError(source, item, "tracks[sdc].state", f"unreadable: {exc}") from None
    n = len(pos)
    if len(head) != n or len(valid) != n:
        raise ScenarioNetError(source, item, "tracks[sdc].state", f"position/heading/valid lengths {n}/{len(head)}/{len(valid)} differ")
    ts = np.asarray(meta.get("ts", np.arange(n) * 0.1), dtype=np.float64).reshape(-1)
    if len(ts) != n or n < 2 or not np.allclose(np.diff(ts), 0.1, atol=0.02):
        raise ScenarioNetError(source, item, "metadata.ts", "expected a 10 Hz time axis matching the SDC track")
    length, width, _ = sdc_box_size(scenario, source)
    offset = options.rear_axle_to_center if options.rear_axle_to_center is not None else PACIFICA_REAR_AXLE_FRACTION * length
    smap = build_map(scenario, source, options)
    lane_index = {ln.id: i for i, ln in enumerate(smap.lanes)}

    # rear-axle poses of the whole log (global); NaNs stay NaN and are caught per window
    rear = np.column_stack([pos[:, 0] - offset * np.cos(head), pos[:, 1] - offset * np.sin(head), head])
    finite = np.all(np.isfinite(rear), axis=1) & valid
    speed = np.zeros(n)
    speed[1:] = np.hypot(*np.diff(np.nan_to_num(pos), axis=0).T) / 0.1
    centers_ok = np.where(finite[:, None], pos, 0.0)
    matched = match_lanes(smap, centers_ok, np.nan_to_num(head), options.max_match_heading)
    matched[~finite] = -1

    stride = int(round(options.stride_s / 0.1))
    if stride < 1 or abs(stride * 0.1 - options.stride_s) > 1e-6:
        raise ScenarioNetError(source, item, "stride_s", f"must be a positive multiple of 0.1 s, got {options.stride_s}")
    scenes: list[Scene] = []
    skipped: list[SkippedItem] = []
    made: dict[int, str] = {}
    for t0 in range(HISTORY_STEPS, n - FUTURE_STEPS, stride):
        token = _token(dataset, sid, t0)
        witem = f"scenario {sid} window t0={ts[t0]:.1f}s (token {token})"
        try:
            scene = _window_scene(scenario, source, witem, token, sid, t0, rear, pos, finite, matched, smap,
                                  lane_index, ts, options)
        except ScenarioNetError as exc:
            skipped.append(SkippedItem(source, witem, f"field {exc.field!r}: {exc.problem}"))
            continue
        except SceneValidationError as exc:
            skipped.append(SkippedItem(source, witem, str(exc)))
            continue
        prev = made.get(t0 - 5, "")
        if prev:
            object.__setattr__(scene, "previous_token", prev)
        made[t0] = token
        scenes.append(scene)
    return scenes, skipped


def _smoothed_derivatives(xy: np.ndarray, at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration (global, (len(at), 2)) at log steps ``at`` by Savitzky-Golay fits of the
    rear-axle positions (finite differences, smoothed). nuScenes' 10 Hz ego poses carry timing jitter (a
    single 0.1 s step can read 20 % fast), so the fits are quadratic over 1.5 s (velocity) and 2.1 s
    (acceleration)."""
    vel = savgol_filter(xy, min(15, len(xy) // 2 * 2 - 1), 2, deriv=1, delta=0.1, axis=0, mode="interp")
    acc = savgol_filter(xy, min(21, len(xy) // 2 * 2 - 1), 2, deriv=2, delta=0.1, axis=0, mode="interp")
    return vel[at], acc[at]


def _window_scene(scenario: dict, source: str, item: str, token: str, sid: str, t0: int, rear: np.ndarray,
                  centers: np.ndarray, finite: np.ndarray, matched: np.ndarray, smap: _ScenarioMap,
                  lane_index: dict[str, int], ts: np.ndarray, options: ImportOptions) -> Scene:
    steps = np.arange(t0 - HISTORY_STEPS, t0 + FUTURE_STEPS + 1)
    if not finite[steps].all():
        bad = int(steps[np.argmax(~finite[steps])])
        raise ScenarioNetError(source, item, "tracks[sdc].state", f"SDC pose invalid or non-finite at log step {bad}")
    origin = rear[t0].copy()
    lo, hi = steps[0], steps[-1] + 1  # only the window's own (checked) poses
    vel_g, acc_g = _smoothed_derivatives(rear[lo:hi, :2], np.r_[t0 + HISTORY_OFFSETS] - lo)
    hist_steps = t0 + HISTORY_OFFSETS
    hist_poses = global_to_local(rear[hist_steps], origin)
    hist_poses[-1] = 0.0
    hist_vel = np.stack([rotate_vectors(v, -h) for v, h in zip(vel_g, rear[hist_steps, 2], strict=True)])
    hist_acc = np.stack([rotate_vectors(a, -h) for a, h in zip(acc_g, rear[hist_steps, 2], strict=True)])
    human = global_to_local(rear[t0 + FUTURE_OFFSETS], origin)

    # route from the first history pose to the log end
    route_idx, centerline_g = _route_for_window(smap, matched, centers, t0 - HISTORY_STEPS, options.route_ahead_m)
    if not route_idx or len(centerline_g) < 2:
        raise ScenarioNetError(source, item, "map.route", "no lane matches the logged ego path (window without a route)")

    # map within an ego-aligned square
    r = options.map_radius_m
    c, s = math.cos(origin[2]), math.sin(origin[2])
    corners = np.array([[r, r], [-r, r], [-r, -r], [r, -r]])
    window = Polygon(origin[:2] + corners @ np.array([[c, s], [-s, c]]))
    polygons: list[MapPolygon] = []
    for k, part in enumerate(_polygons_of(shapely.intersection(smap.drivable, window))):
        if part.area < 0.5:
            continue
        ext, holes = _poly_to_local(part, origin, options.simplify_tol_m)
        if len(ext) >= 3:
            polygons.append(MapPolygon(f"drivable_{k}", MapType.ROADBLOCK, ext, holes))
    route_ids = {smap.lanes[i].id for i in route_idx}
    near = set(int(i) for i in smap.tree.query(window, predicate="intersects")) | set(route_idx)
    for li in sorted(near):
        lane = smap.lanes[li]
        ext, holes = _poly_to_local(lane.polygon, origin, options.simplify_tol_m)
        if len(ext) >= 3:
            polygons.append(MapPolygon(lane.id, lane.type, ext, holes))
    centerline = global_to_local(centerline_g, origin)
    # keep the centerline near the ego: from 30 m behind the ego's projection to the route end
    line = LineString(centerline)
    s_ego = line.project(shapely.Point(0.0, 0.0))
    cum = np.r_[0.0, np.cumsum(np.hypot(*np.diff(centerline, axis=0).T))]
    keep = (cum >= s_ego - 30.0) & (cum <= s_ego + options.route_ahead_m + 60.0)
    if keep.sum() >= 2:
        centerline = centerline[keep]
    lights = _traffic_lights(scenario, lane_index, smap, t0)

    agents = _agents(scenario, source, item, t0, origin)
    ego = EgoStatus(
        velocity=rotate_vectors(vel_g[-1], -origin[2]),
        acceleration=rotate_vectors(acc_g[-1], -origin[2]),
        driving_command=_driving_command(human),
        history_times=HISTORY_OFFSETS * 0.1,
        history_poses=hist_poses,
        history_velocities=hist_vel,
        history_accelerations=hist_acc,
    )
    meta = scenario.get("metadata", {})
    return Scene(
        token=token,
        log_name=sid,
        ego=ego,
        agents=agents,
        map=MapLayers(tuple(polygons), frozenset(route_ids), centerline, tuple(lights)),
        human_trajectory=human,
        split=options.split,
        timestamp_us=int(round(float(ts[t0]) * 1e6)),
        ego_pose_global=origin,
        map_name=str(meta.get("map", "")),
    )


def _agents(scenario: dict, source: str, item: str, t0: int, origin: np.ndarray) -> AgentTracks:
    """Every non-SDC track valid at some step of t0..t0+4 s, in the ego frame (41 steps at 10 Hz)."""
    sdc_id = scenario["metadata"]["sdc_id"]
    steps = np.arange(t0, t0 + SIM_STEPS)
    ids, types, sizes, states, valids = [], [], [], [], []
    for tid, track in scenario["tracks"].items():
        if tid == sdc_id:
            continue
        try:
            st = track["state"]
            valid = np.asarray(st["valid"]).astype(bool).reshape(-1)
            if len(valid) <= steps[-1] or not valid[steps].any():
                continue
            valid = valid[steps]
            p = np.asarray(st["position"], dtype=np.float64)[steps, :2]
            h = np.asarray(st["heading"], dtype=np.float64).reshape(-1)[steps]
            v = np.asarray(st["velocity"], dtype=np.float64)[steps, :2]
            first = int(np.argmax(valid))
            dims = [float(np.asarray(st[k], dtype=np.float64).reshape(-1)[steps][first]) for k in ("length", "width", "height")]
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ScenarioNetError(source, item, f"tracks[{tid!r}].state", f"unreadable: {exc}") from None
        local = np.column_stack([p, h])
        bad = valid & ~np.all(np.isfinite(np.column_stack([local, v])), axis=1)
        if bad.any():
            raise ScenarioNetError(source, item, f"tracks[{tid!r}].state",
                                   f"non-finite state at log step {int(steps[np.argmax(bad)])}")
        if min(dims) <= 0 or not all(map(math.isfinite, dims)):
            dims = [max(d, 0.1) if math.isfinite(d) else 0.1 for d in dims]
        local = global_to_local(np.where(valid[:, None], local, 0.0), origin)
        vel = rotate_vectors(np.where(valid[:, None], v, 0.0), -origin[2])
        states.append(np.column_stack([local, vel]))
        valids.append(valid)
        ids.append(str(tid))
        types.append(int(TYPE_MAP.get(str(track.get("type", "")), AgentType.GENERIC_OBJECT)))
        sizes.append(dims)
    if not ids:
        return AgentTracks.empty()
    sizes_a = np.asarray(sizes)
    return AgentTracks(tuple(ids), np.asarray(types, np.int64), sizes_a[:, 0], sizes_a[:, 1], sizes_a[:, 2],
                       np.asarray(states), np.asarray(valids))


# --------------------------------------------------------------------------------------------- public API


def scenario_to_scenes(scenario: dict, source: str, stride_s: float = 1.0, **options) -> list[Scene]:
    """Convert one loaded scenario into its windows (pure; strict: the first bad window raises).

    ``options`` are :class:`ImportOptions` fields (``split``, ``map_radius_m``, ...).
    """
    scenes, skipped = convert_scenario(scenario, source, ImportOptions(stride_s=stride_s, **options))
    if skipped:
        first = skipped[0]
        raise ScenarioNetError(first.source, first.item, "window", first.reason)
    return scenes


def iter_import(paths: Sequence[str | Path], report: ImportReport, options: ImportOptions = ImportOptions()
                ) -> Iterator[Scene]:
    """Stream the scenes of many files; bad files and windows are skipped and recorded in ``report``."""
    files = iter_scenario_files(paths)
    report.files = len(files)
    for path in files:
        try:
            scenario = load_scenario(path)
            scenes, skipped = convert_scenario(scenario, str(path), options)
        except ScenarioNetError as exc:
            report.skipped.append(SkippedItem(str(path), exc.item, f"field {exc.field!r}: {exc.problem}"))
            continue
        except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
            report.skipped.append(SkippedItem(str(path), "file", f"cannot read: {exc}"))
            continue
        report.files_read += 1
        report.skipped += skipped
        report.scenes_per_file[str(path)] = len(scenes)
        yield from scenes


def import_scenarionet(paths: Sequence[str | Path] | str | Path, out_dir: str | Path, stride_s: float = 1.0,
                       **options) -> ImportReport:
    """Convert ScenarioNet files (or directories of them) into one scene bag at ``out_dir``.

    Skips and counts bad files / windows (see :class:`ImportReport`); never silently. ``options`` are
    :class:`ImportOptions` fields. The bag is written with ``navscore_ros.core.data.bags.BagWriter``.
    """
    from navscore_ros.core.data.bags import BagWriter  # FOUNDATION's writer

    if isinstance(paths, (str, Path)):
        paths = [paths]
    opts = ImportOptions(stride_s=stride_s, **options)
    report = ImportReport(out_dir=Path(out_dir))
    with BagWriter(out_dir) as writer:
        for scene in iter_import(paths, report, opts):
            writer.write_scene(scene)
            report.scenes_written += 1
    return report


# --------------------------------------------------------------------------------------------- command line


def regenerate_bag(paths: Sequence[str | Path], out_dir: str | Path, stride_s: float = 1.0, **options) -> ImportReport:
    """Import into ``out_dir``, replacing only its bag files (``metadata.yaml``, ``*.mcap``): other files
    there (README.md, NOTICE) are kept. The bag is first written beside it, then moved in."""
    import shutil
    import tempfile

    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{out.name}_build_", dir=out.parent) as tmp:
        staged = Path(tmp) / out.name
        report = import_scenarionet(paths, staged, stride_s, **options)
        out.mkdir(exist_ok=True)
        for old in [out / "metadata.yaml", *out.glob("*.mcap")]:
            old.unlink(missing_ok=True)
        for new in staged.iterdir():
            shutil.move(str(new), out / new.name)
    report.out_dir = out
    return report


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m navscore_ros.core.data.scenarionet FILE_OR_DIR... --out DIR [--stride S]``.

    The same conversion as ``navscore scenes import-scenarionet``; prints the report, exit code 0 when
    at least one scene was written, 1 otherwise.
    """
    import argparse

    parser = argparse.ArgumentParser(prog="python -m navscore_ros.core.data.scenarionet", description=main.__doc__)
    parser.add_argument("paths", nargs="+", help="ScenarioNet .pkl files or directories of them")
    parser.add_argument("--out", required=True, help="output bag directory (its bag files are replaced)")
    parser.add_argument("--stride", type=float, default=1.0, help="seconds between windows (0.5 = NAVSIM)")
    parser.add_argument("--split", default="test", choices=("train", "val", "test", ""))
    args = parser.parse_args(argv)
    report = regenerate_bag(args.paths, args.out, args.stride, split=args.split)
    print(report.summary())
    return 0 if report.scenes_written else 1


if __name__ == "__main__":
    raise SystemExit(main())
