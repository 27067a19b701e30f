"""ScenarioNet scenario -> navscore scenes: the SDC track, the windows, the agents.

This module owns the conversion of one loaded scenario (:func:`convert_scenario`, lenient;
:func:`scenario_to_scenes`, strict) into :class:`~navscore_ros.core.scene.Scene` windows; the map of each
window comes from :mod:`.maps`.

- **Windows** at ``stride_s`` (default 0.5 s, NAVSIM's 2 Hz frames, so every window but a log's first
  has ``previous_token`` and EC is defined): 1.5 s history (4 logged states at -1.5, -1.0, -0.5, 0 s),
  4 s future (human trajectory = the SDC's 8 poses at 0.5 s), agents over t = 0..4 s at 10 Hz (41 steps).
- **Ego frame** = the rear axle at t0. Which SDC point the file's positions are depends on the source
  (:mod:`.ego_point`: nuScenes = the rear axle, Waymo = the box centre, else the track's
  ``position_reference`` or a slip regression); the other point sits ``rear_axle_to_center`` metres
  along the heading (see :data:`PACIFICA_REAR_AXLE_FRACTION`). Route matching uses the box centre.
- **Map extent**: a square of half-size :func:`map_radius` around the ego, which covers how far a
  candidate gets in 4 s at the t0 speed (60..100 m; NAVSIM queries 100 m).
- **Ego box quirk**: nuScenes' SDC has length and width swapped (1.73 / 4.08);
  :func:`~navscore_ros.core.data.scenarionet.reading.sdc_box_size` returns them as (longer, shorter).
- **Ego motion**: velocities and accelerations are Savitzky-Golay derivatives of the rear-axle positions.
- **Agents**: VEHICLE / PEDESTRIAN / CYCLIST / TRAFFIC_CONE / TRAFFIC_BARRIER -> AgentType; boxes from the
  track's own length/width/height at its first valid step in the window; states rounded to a sub-mm
  binary grid (:func:`quantize_states`) so the bags stay small.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import shapely
from scipy.signal import savgol_filter
from shapely.geometry import LineString

from navscore_ros.core.data.scenarionet.ego_point import REAR_AXLE, EgoReference, resolve_ego_reference
from navscore_ros.core.data.scenarionet.maps import (
    ScenarioMap,
    build_map,
    ego_map_polygons,
    match_lanes,
    route_for_window,
    traffic_lights,
)
from navscore_ros.core.data.scenarionet.reading import (
    DEFAULT_OPTIONS,
    ImportOptions,
    ScenarioNetError,
    SkippedItem,
    sdc_box_size,
    sdc_track,
)
from navscore_ros.core.geometry import global_to_local, rotate_vectors
from navscore_ros.core.scene import (
    SIM_STEPS,
    TRAJ_STEPS,
    AgentTracks,
    AgentType,
    DrivingCommand,
    EgoStatus,
    MapLayers,
    Scene,
    SceneValidationError,
)
from navscore_ros.core.sim import PACIFICA

#: nuPlan's Chrysler Pacifica: rear axle to box centre (1.461 m) over length (5.176 m). The SDC's rear
#: axle is placed this fraction of its (swap-corrected) length behind the logged box centre: 1.15 m for
#: nuScenes' 4.08 m Renault Zoe. A documented approximation: the Zoe's true offset is not in the files.
PACIFICA_REAR_AXLE_FRACTION = 1.461 / 5.176

REACH_ACCEL = 2.0  # m/s^2 a candidate may add over the horizon (map_radius)
REACH_MARGIN = 20.0  # m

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


def _token(dataset: str, scenario_id: str, t0_step: int) -> str:
    """16 hex characters (NAVSIM-like; 17 would read as 'synthetic'), deterministic per window."""
    return hashlib.sha1(f"scenarionet/{dataset}/{scenario_id}/{t0_step}".encode()).hexdigest()[:16]


def _driving_command(human: np.ndarray) -> DrivingCommand:
    """nuScenes-style command (as in UniAD/VAD): lateral offset of the 4 s human pose beyond +-2 m."""
    y = float(human[-1, 1])
    return DrivingCommand.LEFT if y > 2.0 else DrivingCommand.RIGHT if y < -2.0 else DrivingCommand.STRAIGHT


def convert_scenario(scenario: dict, source: str, options: ImportOptions = DEFAULT_OPTIONS
                     ) -> tuple[list[Scene], list[SkippedItem]]:
    """All windows of one scenario: (valid scenes, skipped windows with reasons).

    Scenario-level problems (no SDC track, no map, unusable time axis) raise :class:`ScenarioNetError`;
    window-level problems (NaN states, no route, a scene that fails validation) skip that window only.
    """
    meta = scenario.get("metadata", {})
    sid = str(scenario.get("id", meta.get("scenario_id", "?")))
    item = f"scenario {sid}"
    dataset = str(meta.get("dataset", "unknown"))
    sdc = sdc_track(scenario, source)
    try:
        st = sdc["state"]
        pos = np.asarray(st["position"], dtype=np.float64)[:, :2]
        head = np.asarray(st["heading"], dtype=np.float64).reshape(-1)
        valid = np.asarray(st["valid"]).astype(bool).reshape(-1)
    except (KeyError, TypeError, ValueError) as exc:
        raise ScenarioNetError(source, item, "tracks[sdc].state", f"unreadable: {exc}") from None
    n = len(pos)
    if len(head) != n or len(valid) != n:
        raise ScenarioNetError(source, item, "tracks[sdc].state",
                               f"position/heading/valid lengths {n}/{len(head)}/{len(valid)} differ")
    ts = np.asarray(meta.get("ts", np.arange(n) * 0.1), dtype=np.float64).reshape(-1)
    if len(ts) != n or n < 2 or not np.allclose(np.diff(ts), 0.1, atol=0.02):
        raise ScenarioNetError(source, item, "metadata.ts", "expected a 10 Hz time axis matching the SDC track")
    offset = rear_axle_offset(scenario, source, options)
    try:
        reference = ego_reference(scenario, source, options)
    except ValueError as exc:
        raise ScenarioNetError(source, item, "tracks[sdc].metadata.position_reference", str(exc)) from None
    smap = build_map(scenario, source, options)
    lane_index = {ln.id: i for i, ln in enumerate(smap.lanes)}

    # rear-axle poses and box centres of the whole log (global); NaNs stay NaN and are caught per window
    ahead = offset * np.column_stack([np.cos(head), np.sin(head)])
    rear_xy, center_xy = (pos, pos + ahead) if reference.point == REAR_AXLE else (pos - ahead, pos)
    rear = np.column_stack([rear_xy, head])
    finite = np.all(np.isfinite(rear), axis=1) & valid
    centers_ok = np.where(finite[:, None], center_xy, 0.0)
    matched = match_lanes(smap, centers_ok, np.nan_to_num(head), options.max_match_heading)
    matched[~finite] = -1

    stride = int(round(options.stride_s / 0.1))
    if stride < 1 or abs(stride * 0.1 - options.stride_s) > 1e-6:
        raise ScenarioNetError(source, item, "stride_s",
                               f"must be a positive multiple of 0.1 s, got {options.stride_s}")
    scenes: list[Scene] = []
    skipped: list[SkippedItem] = []
    made: dict[int, str] = {}
    for t0 in range(HISTORY_STEPS, n - FUTURE_STEPS, stride):
        token = _token(dataset, sid, t0)
        witem = f"scenario {sid} window t0={ts[t0]:.1f}s (token {token})"
        try:
            scene = _window_scene(scenario, source, witem, token, sid, t0, rear, centers_ok, finite, matched, smap,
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


def rear_axle_offset(scenario: dict, source: str, options: ImportOptions = DEFAULT_OPTIONS) -> float:
    """Rear axle to box centre of the SDC [m]: the option, else :data:`PACIFICA_REAR_AXLE_FRACTION` x length."""
    if options.rear_axle_to_center is not None:
        return float(options.rear_axle_to_center)
    return PACIFICA_REAR_AXLE_FRACTION * sdc_box_size(scenario, source)[0]


def ego_reference(scenario: dict, source: str, options: ImportOptions = DEFAULT_OPTIONS) -> EgoReference:
    """Which SDC point the scenario's positions are, decided as :func:`.ego_point.resolve_ego_reference` does."""
    return resolve_ego_reference(scenario, options.ego_reference, rear_axle_offset(scenario, source, options))


def map_radius(speed: float, options: ImportOptions = DEFAULT_OPTIONS) -> float:
    """Half-size of a window's map square: ``map_radius_m`` when set, else the farthest a candidate's front
    bumper gets within the horizon (4 s at the t0 speed, plus 2 m/s^2 of acceleration, plus the Pacifica's
    4.05 m front overhang) and a 20 m margin, within [``map_radius_min_m``, ``map_radius_max_m``]. At
    14.8 m/s that is 99 m, at a standstill 60 m. A crop any closer would fail DAC at its own edge."""
    if options.map_radius_m is not None:
        return float(options.map_radius_m)
    horizon = FUTURE_STEPS * 0.1
    reach = speed * horizon + 0.5 * REACH_ACCEL * horizon ** 2 + PACIFICA.front_length + REACH_MARGIN
    return float(np.clip(reach, options.map_radius_min_m, options.map_radius_max_m))


def _smoothed_derivatives(xy: np.ndarray, at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration (global, (len(at), 2)) at log steps ``at`` by Savitzky-Golay fits of the
    rear-axle positions (finite differences, smoothed). nuScenes' 10 Hz ego poses carry timing jitter (a
    single 0.1 s step can read 20 % fast), so the fits are quadratic over 1.5 s (velocity) and 2.1 s
    (acceleration)."""
    vel = savgol_filter(xy, min(15, len(xy) // 2 * 2 - 1), 2, deriv=1, delta=0.1, axis=0, mode="interp")
    acc = savgol_filter(xy, min(21, len(xy) // 2 * 2 - 1), 2, deriv=2, delta=0.1, axis=0, mode="interp")
    return vel[at], acc[at]


def _window_scene(scenario: dict, source: str, item: str, token: str, sid: str, t0: int, rear: np.ndarray,
                  centers: np.ndarray, finite: np.ndarray, matched: np.ndarray, smap: ScenarioMap,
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
    route_idx, centerline_g = route_for_window(smap, matched, centers, t0 - HISTORY_STEPS, options.route_ahead_m)
    if not route_idx or len(centerline_g) < 2:
        raise ScenarioNetError(source, item, "map.route",
                               "no lane matches the logged ego path (window without a route)")

    # map within an ego-aligned square that covers the horizon's reach at the ego's speed
    radius = map_radius(float(np.hypot(*vel_g[-1])), options)
    polygons = ego_map_polygons(smap, origin, route_idx, radius, options)
    route_ids = {smap.lanes[i].id for i in route_idx}
    centerline = global_to_local(centerline_g, origin)
    # keep the centerline near the ego: from 30 m behind the ego's projection to the route end
    line = LineString(centerline)
    s_ego = line.project(shapely.Point(0.0, 0.0))
    cum = np.r_[0.0, np.cumsum(np.hypot(*np.diff(centerline, axis=0).T))]
    keep = (cum >= s_ego - 30.0) & (cum <= s_ego + options.route_ahead_m + 60.0)
    if keep.sum() >= 2:
        centerline = centerline[keep]
    lights = traffic_lights(scenario, lane_index, smap, t0)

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
            dims = [float(np.asarray(st[k], dtype=np.float64).reshape(-1)[steps][first])
                    for k in ("length", "width", "height")]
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
        states.append(quantize_states(np.column_stack([local, vel])))
        valids.append(valid)
        ids.append(str(tid))
        types.append(int(TYPE_MAP.get(str(track.get("type", "")), AgentType.GENERIC_OBJECT)))
        sizes.append(dims)
    if not ids:
        return AgentTracks.empty()
    sizes_a = np.asarray(sizes)
    return AgentTracks(tuple(ids), np.asarray(types, np.int64), sizes_a[:, 0], sizes_a[:, 1], sizes_a[:, 2],
                       np.asarray(states), np.asarray(valids))


def quantize_states(states: np.ndarray) -> np.ndarray:
    """Agent states (..., 5: x, y, heading, vx, vy) on a binary grid: 2^-10 m (m/s) and 2^-16 rad.

    The rounding (at most 0.5 mm, 0.5 mm/s, 8e-6 rad) is far below the annotations' own precision
    (centimetres), and values with short binary fractions compress: it halves the zstd-compressed bag
    (294 nuScenes windows: 13.9 MB -> 7.7 MB), most of which is agent states."""
    out = np.array(states, dtype=np.float64)
    out[..., [0, 1, 3, 4]] = np.round(out[..., [0, 1, 3, 4]] * 2.0 ** 10) / 2.0 ** 10
    out[..., 2] = np.round(out[..., 2] * 2.0 ** 16) / 2.0 ** 16
    return out


def scenario_to_scenes(scenario: dict, source: str, stride_s: float = DEFAULT_OPTIONS.stride_s, **options) -> list[Scene]:
    """Convert one loaded scenario into its windows (pure; strict: the first bad window raises).

    ``options`` are :class:`ImportOptions` fields (``split``, ``map_radius_m``, ...).
    """
    scenes, skipped = convert_scenario(scenario, source, ImportOptions(stride_s=stride_s, **options))
    if skipped:
        first = skipped[0]
        raise ScenarioNetError(first.source, first.item, "window", first.reason)
    return scenes
