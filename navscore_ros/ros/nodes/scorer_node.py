"""scorer_node: the scorer on ROS: ``/navscore/candidates`` (+ ``/navscore/scene``) in, ``/navscore/selection`` out.

For every CandidatePool it predicts the nine EPDMS sub-scores of each candidate, replaces those the scorer
computes exactly at t0 (the shipped defaults: DAC, DDC, EP, LK, HC from the pool's scene, EC against the
trajectory it deployed in the previous frame), composes them with the metric's formula, picks the argmax
(``core/scorer/runtime.py::PoolScorer``, the same computation as ``navscore eval``) and publishes:

    /navscore/selection          navscore_msgs/Selection: chosen index + trajectory, the nine predictions
                                 and the composed score of every candidate, the checkpoint id
    /navscore/selection/path     nav_msgs/Path: the chosen trajectory (frame ``ego_t0``), for RViz/Foxglove
    /navscore/selection/markers  visualization_msgs/MarkerArray: every candidate as a line strip coloured by
                                 its composed score (red 0 .. green 1), the chosen one thicker

Parameters (``--ros-args -p name:=value``): :class:`ScorerParams`.

Scenes and memory. A scorer with exact components needs each pool's scene: the node keeps the last
``scene_buffer`` scenes by token, each made ready when it arrives (``runtime.prepare_scene``: its checksum and
the exact components' scene tables, built while the planner plans on the scene, so a pool pays only for its
own candidates), and a pool that arrives before its scene waits (at most ``scene_buffer``
pools; the oldest beyond that is skipped "no scene", as is any still waiting at exit). The scorer remembers,
per planner, the trajectory it deployed last (``core/scorer/memory.py``): EC of a pool is exact against it
when the pool's scene is that scene's successor (same log, its previous token, 0 < dt <= 0.55 s), and the
memory is dropped on a log change, a gap or a time jump. The counts say which: ``memory used`` and
``memory reset: first | log change | gap | time jump``.

Startup errors (exit status 2, one ``cannot start: ...`` line): a missing or corrupt checkpoint, one trained
on another planner or reading another context width than the planner's, an unknown composition or device,
``device:=cuda`` without CUDA, a parameter out of range, a bad topic name, or a parameter this node does not
declare (``ros/params.py::declare_all``). A pool that cannot be scored (NaN or
wrong-shaped trajectories, an empty pool, a planner without a scorer, another context width) is logged as one
warning naming the scene and the reason, counted, and skipped; the node keeps serving. Counts (received,
selected, skipped by reason, dropped: pools lost before this node took them, seen from the publisher's
sequence numbers and warned) are logged at exit (``ros/lifecycle.py::run_node``).

Run: ``make run NODE=scorer_node`` or ``ros2 run navscore_ros scorer_node --ros-args -p planner:=mf8``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Path
from navscore_msgs.msg import CandidatePool, Scene, Selection
from rclpy.node import Node
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from navscore_ros.core.scorer.memory import RESETS, SelectionMemory
from navscore_ros.foundation.compute import set_cpu_threads
from navscore_ros.ros import counting, errors, lifecycle, params, qos
from navscore_ros.ros.messages import rclpy_factory
from navscore_ros.wire import mapping
from navscore_ros.wire.names import (
    CANDIDATES_TOPIC,
    SCENE_TOPIC,
    SELECTION_MARKERS_TOPIC,
    SELECTION_PATH_TOPIC,
    SELECTION_TOPIC,
)

BUILT_IN = ("dd20", "mf8")


def _composition_check(node: Node, value: str) -> str | None:
    """'' (the checkpoint's own) or one of the scorer's compositions."""
    from navscore_ros.core.scorer.compose import COMPOSITIONS  # imports torch, as _load does next anyway

    return params.one_of("", *COMPOSITIONS)(node, value)


def _exact_check(node: Node, value: str) -> str | None:
    from navscore_ros.core.scorer.exact import parse_exact  # deferred: shapely and scipy, 1.8 s, loaded by _load anyway

    try:
        parse_exact(value)
    except ValueError as exc:
        return f"{value!r}: {exc}"
    return None


def _margin_check(node: Node, value: float) -> str | None:
    return None if value == -1.0 or 0.0 <= value <= 1.0 else f"must be -1 (the checkpoint's) or in [0, 1], got {value}"


@dataclass(frozen=True)
class ScorerParams:
    # '' = the default shipped scorer of each pool's planner: checkpoints/scorers/<planner>_default.pt, chosen
    # on the experiment's val logs (docs/SCORER.md), loaded at startup for dd20 and mf8, or for ``planner``
    # only; the paper's plain and design scorers are checkpoints/scorers/<planner>_{plain,design}.pt
    checkpoint: str = params.param("", "scorer checkpoint ('' = shipped per planner)")
    # '' with the shipped scorers: dd20 and mf8
    planner: str = params.param("", "the pools' planner ('' = the checkpoint's)")
    composition: str = params.param("", "epdms | epdms_no_ec ('' = checkpoint's)", _composition_check)
    # components computed exactly, comma-separated from DAC,DDC,EP,LK,HC,EC ('' = the checkpoint's own,
    # 'all' = the six, 'none' = every one predicted)
    exact: str = params.param("", "exact components ('' = checkpoint's, all, none, list)", _exact_check)
    # keep the planner's own pick unless the best composed score is more than this above it (-1 = the
    # checkpoint's own; 0 = the argmax; at most 1)
    switch_margin: float = params.param(-1.0, "keep the own pick unless the best is this much higher "
                                        "(-1 = checkpoint's)", _margin_check)
    # cpu | cuda | cuda:N | auto (CUDA when present)
    device: str = params.param("cpu", "cpu | cuda | auto", params.torch_device)
    # the network's inference engine: auto = ONNX Runtime on the CPU, torch on CUDA (core/inference.py)
    engine: str = params.param("", "auto | onnx | torch ('' = auto or $NAVSCORE_ENGINE)", params.inference_engine)
    # also publish the Path and MarkerArray
    markers: bool = params.param(True, "publish Path + MarkerArray")
    # ... at most this often (the latest pool): building a MarkerArray in Python costs ~2 ms, more than
    # scoring, and a display needs no more
    markers_max_hz: float = params.param(10.0, "max rate of Path + MarkerArray", params.above(0))
    # CPU threads of torch and numpy's BLAS: in a graph of several processes on few cores, one each is fastest
    threads: int = params.param(1, "torch + BLAS CPU threads (0 = default)", params.torch_threads)
    stats_json: str = params.param("", "write counts here at exit")  # '' = don't
    input_topic: str = params.param(CANDIDATES_TOPIC, "candidate pool topic", params.topic_name)
    output_topic: str = params.param(SELECTION_TOPIC, "selection topic", params.topic_name)
    scene_topic: str = params.param(SCENE_TOPIC, "scene topic (exact components)", params.topic_name)
    # scenes kept for their pools, and pools kept waiting for their scene
    scene_buffer: int = params.param(32, "scenes / waiting pools kept", params.at_least(1))


class ScorerNode(Node):
    def __init__(self):
        super().__init__("scorer_node")
        self.params = params.declare_all(self, ScorerParams)
        cfg = self.params
        self.markers_period_s = 1.0 / cfg.markers_max_hz
        self._markers_at = 0.0
        set_cpu_threads(cfg.threads)
        from navscore_ros.core.scorer.exact import parse_exact

        margin = cfg.switch_margin
        self.scorers = self._load(cfg.checkpoint, cfg.planner, cfg.composition or None, cfg.device,
                                  parse_exact(cfg.exact), None if margin < 0 else margin, cfg.engine or None)
        self.needs_scene = any(s.needs_scene for s in self.scorers.values())
        if self.needs_scene:  # the labeler's compiled kernels (simulator, map rules) load now, not on the first pool
            from navscore_ros.core.labeling import warm_up

            warm_up()
        events = ("received", "selected")
        if self.needs_scene:
            events += ("scenes", "memory used", *(f"memory reset: {r}" for r in RESETS))
        self.counts = counting.Counts("scorer_node", events)
        self.memory = {p: SelectionMemory() for p in self.scorers}
        self.scenes: dict[str, object] = {}  # token -> PreparedScene (or the Scene it failed for), the last ones
        self.waiting: dict[str, tuple[object, float]] = {}  # token -> (pool message, arrival time)
        self.latency_ms: list[float] = []
        self.publisher = self.create_publisher(Selection, cfg.output_topic, qos.reliable_qos(10))
        if cfg.markers:
            self.path_pub = self.create_publisher(Path, SELECTION_PATH_TOPIC, qos.reliable_qos(10))
            self.marker_pub = self.create_publisher(MarkerArray, SELECTION_MARKERS_TOPIC, qos.reliable_qos(10))
        self.subscription = counting.subscribe_counted(self, self.counts, CandidatePool, cfg.input_topic,
                                                       self._on_pool, qos.reliable_qos(10))
        if self.needs_scene:
            self.scene_subscription = counting.subscribe_counted(self, self.counts, Scene, cfg.scene_topic,
                                                                 self._on_scene, qos.reliable_qos(10), event="scenes")
        loaded = ", ".join(f"{p}: {s.checkpoint_id} ({s.composition}"
                           + (f"; exact {' '.join(s.exact)}" if s.exact else "")
                           + (f"; switch margin {s.switch_margin:g}" if s.switch_margin else "") + ")"
                           for p, s in self.scorers.items())
        self.get_logger().info(f"scorer for {loaded}: {cfg.input_topic}"
                               + (f" + {cfg.scene_topic}" if self.needs_scene else "") + f" -> {cfg.output_topic}")

    def _load(self, checkpoint: str, planner: str, composition: str | None, device: str,
              exact: tuple[str, ...] | None, margin: float | None, engine: str | None) -> dict:
        """{planner: PoolScorer}: one checkpoint, or the shipped scorer of every built-in planner."""
        from navscore_ros.core.scorer.runtime import PoolScorer
        from navscore_ros.foundation.compute import pick_device

        try:
            dev = str(pick_device(device))  # CUDA availability: checked by params.torch_device
            if checkpoint:
                scorer = PoolScorer.load(checkpoint, planner or None, composition, dev, exact, margin, engine)
                return {scorer.planner or planner or "": scorer}
            if planner and planner not in BUILT_IN:
                raise ValueError(f"no shipped scorer for planner {planner!r} (have {', '.join(BUILT_IN)}): "
                                 "set parameter 'checkpoint'")
            return {p: PoolScorer.shipped(p, composition, dev, exact, margin, engine)
                    for p in ([planner] if planner else BUILT_IN)}
        except (ValueError, RuntimeError, OSError) as exc:
            raise errors.NodeStartupError(str(exc)) from None

    def _on_scene(self, msg) -> None:
        token = getattr(msg, "token", "?")
        try:
            scene = mapping.msg_to_scene(msg)
        except Exception as exc:  # a scene beyond the physical bounds, wrong lengths: its pool will wait in vain
            self.counts.skip("invalid scene")
            lifecycle.log_bad_request(self, f"skipping scene {token!r}", exc)
            return
        from navscore_ros.core.scorer.runtime import prepare_scene

        try:
            ready = prepare_scene(scene)
        except Exception:  # a scene the exact components cannot use: select() meets the same error with its pool
            ready = scene
        self.scenes.pop(scene.token, None)
        self.scenes[scene.token] = ready
        while len(self.scenes) > self.params.scene_buffer:
            self.scenes.pop(next(iter(self.scenes)))
        waiting = self.waiting.pop(scene.token, None)
        if waiting is not None:
            self._score(*waiting)

    def _on_pool(self, msg) -> None:
        start = time.perf_counter()
        token = str(getattr(msg, "scene_token", "?"))
        if self.needs_scene and token not in self.scenes:  # the pool came first: wait for its scene
            self.waiting[token] = (msg, start)
            while len(self.waiting) > self.params.scene_buffer:
                old = next(iter(self.waiting))
                self.waiting.pop(old)
                self.counts.skip("no scene")
                self.get_logger().warning(f"skipping pool of scene {old!r}: its scene did not arrive while "
                                          f"{self.params.scene_buffer} later pools came (scene_buffer)")
            return
        self._score(msg, start)

    def _score(self, msg, start: float) -> None:
        token = getattr(msg, "scene_token", "?")
        try:
            pool = mapping.msg_to_pool(msg)
        except Exception as exc:  # NaN, wrong lengths, empty pool, ...: log, count, keep serving
            self.counts.skip("invalid pool")
            lifecycle.log_bad_request(self, f"skipping pool of scene {token!r}", exc)
            return
        key = pool.planner if pool.planner in self.scorers else ""
        scorer = self.scorers.get(key)
        if scorer is None:
            self.counts.skip("no scorer for planner")
            self.get_logger().warning(f"skipping pool of scene {token!r}: no scorer for planner {pool.planner!r} "
                                      f"(have {', '.join(self.scorers)})")
            return
        scene = self.scenes.get(pool.scene_token) if scorer.needs_scene else None
        memory = self.memory[key] if scorer.needs_scene else None
        try:
            selection = scorer.select(pool, scene, memory)
        except ValueError as exc:  # ScorerInputError (context width, planner, scene) or a model-side shape error
            self.counts.skip(getattr(exc, "reason", "cannot score"))
            lifecycle.log_bad_request(self, f"skipping pool of scene {token!r}", exc)
            return
        if memory is not None:
            self.counts.add("memory used" if memory.outcome == "used" else f"memory reset: {memory.outcome}")
        stamp_us = msg.header.stamp.sec * 1_000_000 + msg.header.stamp.nanosec // 1000
        self.publisher.publish(mapping.selection_to_msg(selection, rclpy_factory(), timestamp_us=stamp_us))
        self.latency_ms.append((time.perf_counter() - start) * 1e3)
        self.counts.add("selected")
        if self.params.markers and time.monotonic() - self._markers_at >= self.markers_period_s:
            self._markers_at = time.monotonic()
            self.path_pub.publish(path_msg(selection, msg.header))
            self.marker_pub.publish(markers_msg(pool, selection, msg.header))

    def destroy_node(self):
        for token in self.waiting:  # nothing is lost silently: a pool whose scene never came is counted
            self.counts.skip("no scene")
            self.get_logger().warning(f"pool of scene {token!r} never scored: its scene did not arrive")
        self.waiting.clear()
        if self.params.stats_json:  # the counts line itself is logged by lifecycle.run_node
            lat = np.asarray(self.latency_ms)
            pct = {f"p{q}_ms": round(float(np.percentile(lat, q)), 3) for q in (50, 99)} if lat.size else {}
            self.counts.write_json(self.params.stats_json, latency=pct,
                                   scorers={p: s.checkpoint_id for p, s in self.scorers.items()})
        return super().destroy_node()


def path_msg(selection, header) -> Path:
    """The chosen trajectory as nav_msgs/Path (poses at 0.5 s steps, stamped relative to the scene's t0)."""
    out = Path(header=header)
    for k, (x, y, yaw) in enumerate(selection.trajectory):
        pose = PoseStamped(header=header)
        ns = header.stamp.nanosec + int((k + 1) * 0.5e9)
        pose.header.stamp.sec, pose.header.stamp.nanosec = header.stamp.sec + ns // 1_000_000_000, ns % 1_000_000_000
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        pose.pose.orientation.z, pose.pose.orientation.w = float(np.sin(yaw / 2)), float(np.cos(yaw / 2))
        out.poses.append(pose)
    return out


def markers_msg(pool, selection, header) -> MarkerArray:
    """Every candidate as a LINE_STRIP from the ego origin, coloured by composed score (red 0 -> green 1);
    the chosen one wider and opaque. One DELETEALL first so a smaller pool leaves no stale strips."""
    out = MarkerArray(markers=[Marker(header=header, ns="navscore_pool", action=Marker.DELETEALL)])
    for i, (traj, score) in enumerate(zip(pool.trajectories, selection.scores, strict=True)):
        s = float(np.clip(score, 0.0, 1.0))
        chosen = i == selection.index
        m = Marker(header=header, ns="navscore_pool", id=i, type=Marker.LINE_STRIP, action=Marker.ADD)
        m.scale.x = 0.35 if chosen else 0.12
        m.color = ColorRGBA(r=1.0 - s, g=s, b=0.1, a=1.0 if chosen else 0.6)
        m.pose.orientation.w = 1.0
        m.points = [Point(x=0.0, y=0.0, z=0.0)] + [Point(x=float(x), y=float(y), z=0.0) for x, y, _ in traj]
        out.markers.append(m)
    return out


def main(args: list[str] | None = None) -> int:
    return lifecycle.run_node(ScorerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
