"""Test-only reader of the NAVSIM golden cases (``../shared/spec/navsim_golden/``, README there).

``load_case(path, expected)`` turns one scene JSON (global map frame) into the project's scene model
(ego frame at t0 = the golden ``ego`` pose, via ``geometry.global_to_local``) and returns the
candidates, the reference poses, the previous frame (for EC) and NAVSIM's expected rows, with NAVSIM's
simulated states moved into the ego frame as well.

Conversions:
- agent boxes: centre and heading -> ego frame; velocities are *global* in the JSON: rotated into the
  ego frame. ``null`` steps are invalid steps (NAVSIM's one-frame object quirk is the data's job: the
  JSON already repeats such objects);
- polygons and centerline -> ego frame; ROADBLOCK_CONNECTOR kept as MapType.ROADBLOCK_CONNECTOR (the
  metric ignores it, as NAVSIM does);
- red lights -> TrafficLight with 41 steps (a shorter list holds its last value);
- history ``[t, x, y, heading, vx, vy, ax, ay]`` -> EgoStatus history (poses in the t0 ego frame,
  velocities/accelerations in each state's own frame, as given);
- reference trajectory (global, ``reference_interval`` apart, index 0 = t0) -> (41, 3) ego-frame poses
  at 0.1 s (resampled and held at its end, as NAVSIM does);
- ``scene_type == "synthetic"`` -> no human trajectory (NAVSIM's filter runs only on originals).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navscore_ros.core.geometry import global_to_local, rotate_vectors, wrap_angle
from navscore_ros.core.scene import (
    SIM_DT,
    SIM_STEPS,
    AgentTracks,
    AgentType,
    EgoStatus,
    MapLayers,
    MapPolygon,
    MapType,
    Scene,
    TrafficLight,
)

SUBSCORE_KEYS = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC")


@dataclass
class PreviousFrame:
    """The previous frame for EC: its logged ego dynamics and the agent's output there (its own frame)."""

    dt: float
    velocity: np.ndarray  # (2,)
    acceleration: np.ndarray  # (2,)
    candidates: np.ndarray  # (N or 1, 8, 3), local to the previous ego pose
    interval: float


@dataclass
class GoldenCase:
    name: str
    scene: Scene
    candidates: np.ndarray  # (N, 8, 3) ego frame
    candidate_interval: float
    reference: np.ndarray  # (41, 3) ego frame, 0.1 s
    previous: PreviousFrame | None
    expected: list[dict]  # NAVSIM's rows; "states" (41, 11) in the ego frame
    human: dict | None  # NAVSIM's human scores; "states" (41, 11) in the ego frame
    notes: dict


def _pose(d: dict) -> np.ndarray:
    return np.array([d["x"], d["y"], d["heading"]], dtype=np.float64)


def _states_to_local(states, origin: np.ndarray) -> np.ndarray:
    arr = np.asarray(states, dtype=np.float64).copy()
    arr[:, :3] = global_to_local(arr[:, :3], origin)
    return arr


def _resample_global_poses(poses: np.ndarray, interval: float) -> np.ndarray:
    """(K, 3) poses at t = interval * k -> 41 poses at 0.1 s, held past the end; headings unwrapped."""
    t = interval * np.arange(len(poses))
    q = np.clip(SIM_DT * np.arange(SIM_STEPS), 0.0, t[-1])
    heading = np.unwrap(poses[:, 2])
    out = np.stack([np.interp(q, t, poses[:, 0]), np.interp(q, t, poses[:, 1]), np.interp(q, t, heading)], -1)
    out[:, 2] = wrap_angle(out[:, 2])
    return out


def _agents(items: list[dict], origin: np.ndarray) -> AgentTracks:
    if not items:
        return AgentTracks.empty()
    a = len(items)
    states = np.zeros((a, SIM_STEPS, 5))
    valid = np.zeros((a, SIM_STEPS), bool)
    for i, item in enumerate(items):
        if len(item["states"]) != SIM_STEPS:
            raise ValueError(f"agent {item['id']!r}: {len(item['states'])} states, expected {SIM_STEPS}")
        for k, s in enumerate(item["states"]):
            if s is None:
                continue
            valid[i, k] = True
            states[i, k, :3] = global_to_local(np.asarray(s[:3], float), origin)
            states[i, k, 3:5] = rotate_vectors(np.asarray(s[3:5], float), -origin[2])
    return AgentTracks(
        ids=tuple(str(it["id"]) for it in items),
        types=np.array([AgentType[it["type"].upper()] for it in items]),
        length=np.array([it["length"] for it in items], float),
        width=np.array([it["width"] for it in items], float),
        height=np.array([it.get("height", 1.5) for it in items], float),
        states=states,
        valid=valid,
    )


def _map(m: dict, lights: list[dict], origin: np.ndarray) -> MapLayers:
    polys = []
    for p in m["polygons"]:
        ext = global_to_local(np.asarray(p["exterior"], float)[:, :2], origin)
        holes = tuple(global_to_local(np.asarray(h, float)[:, :2], origin) for h in p.get("holes", []))
        polys.append(MapPolygon(str(p["id"]), MapType[p["type"]], ext, holes))
    centerline = global_to_local(np.asarray(m["centerline"], float)[:, :2], origin)
    tls = []
    for light in lights:
        red = list(light["red"])[:SIM_STEPS]
        red = red + [red[-1]] * (SIM_STEPS - len(red))
        tls.append(TrafficLight(str(light["lane_connector_id"]), np.array(red, bool)))
    return MapLayers(tuple(polys), frozenset(str(i) for i in m["route_lane_ids"]), centerline, tuple(tls))


def _ego(d: dict, history: list | None, origin: np.ndarray) -> EgoStatus:
    vel = np.array([d.get("vx", 0.0), d.get("vy", 0.0)], float)
    acc = np.array([d.get("ax", 0.0), d.get("ay", 0.0)], float)
    if not history:
        return EgoStatus(vel, acc)
    h = np.asarray(history, float)
    return EgoStatus(vel, acc, history_times=h[:, 0], history_poses=global_to_local(h[:, 1:4], origin),
                     history_velocities=h[:, 4:6], history_accelerations=h[:, 6:8])


def load_case(path: Path, expected: dict | None = None) -> GoldenCase:
    """Read one golden scene JSON (and its entry in ``expected_navsim.json``, if given)."""
    path = Path(path)
    d = json.loads(path.read_text())
    origin = _pose(d["ego"])
    scene_type = d.get("scene_type", "original" if d.get("human_trajectory") is not None else "synthetic")
    human = d.get("human_trajectory") if scene_type == "original" else None
    scene = Scene(
        token=d["token"],
        log_name=d.get("log_name", ""),
        ego=_ego(d["ego"], d.get("history"), origin),
        agents=_agents(d.get("agents") or [], origin),
        map=_map(d["map"], d.get("red_lights") or [], origin),
        human_trajectory=None if human is None else np.asarray(human, float),
        timestamp_us=int(d.get("timestamp_us", 1_600_000_000_000_000)),
        ego_pose_global=origin,
    )
    ref = _resample_global_poses(np.asarray(d["reference_trajectory"], float), float(d.get("reference_interval", 0.1)))
    reference = global_to_local(ref, origin)
    prev = None
    pf = d.get("previous_frame")
    if pf:
        pe = pf["ego"]
        prev = PreviousFrame(
            dt=float(pf.get("dt", 0.5)),
            velocity=np.array([pe.get("vx", 0.0), pe.get("vy", 0.0)], float),
            acceleration=np.array([pe.get("ax", 0.0), pe.get("ay", 0.0)], float),
            candidates=np.asarray(pf["previous_candidates"], float),
            interval=float(pf.get("candidate_interval", 0.5)),
        )
    rows, human_row, notes = [], None, {}
    if expected is not None:
        entry = expected["scenes"][path.stem]
        notes = entry.get("notes") or {}
        for c in entry["candidates"]:
            row = {k: (np.nan if c.get(k) is None else float(c[k])) for k in SUBSCORE_KEYS + ("EPDMS", "pdm_score")}
            row["unfiltered"] = {k: (np.nan if v is None else float(v)) for k, v in c["unfiltered"].items()}
            row["filtered_by_human"] = list(c.get("filtered_by_human", []))
            row["states"] = _states_to_local(c["simulated_states"], origin)
            rows.append(row)
        if entry.get("human"):
            h = entry["human"]
            human_row = {k: float(h[k]) for k in ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "pdm_score")}
            human_row["states"] = _states_to_local(h["simulated_states"], origin)
    return GoldenCase(path.stem, scene, np.asarray(d["candidates"], float), float(d.get("candidate_interval", 0.5)),
                      reference, prev, rows, human_row, notes)


def load_all(golden_dir: Path) -> list[GoldenCase]:
    golden_dir = Path(golden_dir)
    expected = json.loads((golden_dir / "expected_navsim.json").read_text())
    return [load_case(p, expected) for p in sorted(golden_dir.glob("c*.json"))]
