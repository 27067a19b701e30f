"""scorer_node: the learned scorer on ROS: ``/navscore/candidates`` in, ``/navscore/selection`` out.

For every CandidatePool it predicts the nine EPDMS sub-scores of each candidate, composes them with the
metric's formula, picks the argmax (``core/scorer/runtime.py::PoolScorer``, the same computation as
``navscore eval``) and publishes:

    /navscore/selection          navscore_msgs/Selection: chosen index + trajectory, the nine predictions
                                 and the composed score of every candidate, the checkpoint id
    /navscore/selection/path     nav_msgs/Path: the chosen trajectory (frame ``ego_t0``), for RViz/Foxglove
    /navscore/selection/markers  visualization_msgs/MarkerArray: every candidate as a line strip coloured by
                                 its composed score (red 0 .. green 1), the chosen one thicker

Parameters (``--ros-args -p name:=value``):

    checkpoint    (str)  scorer checkpoint ('' = the default shipped scorer of each pool's planner:
                         checkpoints/scorers/<planner>_plain.pt, the best shipped one on held-out logs
                         (docs/SCORER.md), loaded at startup for dd20 and mf8, or for ``planner`` only;
                         the design scorers are checkpoints/scorers/<planner>_design.pt)
    planner       (str)  the pools' planner ('' = the checkpoint's; with the shipped scorers: dd20 and mf8)
    composition   (str)  epdms | epdms_no_ec ('' = the checkpoint's own)
    device        (str)  cpu | cuda | auto (CUDA when present)
    markers       (bool) also publish the Path and MarkerArray (default true)
    markers_max_hz (float) ... at most this often (> 0; default 10.0: the latest pool; building a MarkerArray
                         in Python costs ~2 ms, more than scoring, and a display needs no more)
    threads       (int)  torch CPU threads (default 1: in a graph of several processes on few cores, one
                         thread each is fastest; 0 = torch's default)
    stats_json    (str)  write the counts to this file at exit ('' = don't)
    input_topic, output_topic  (str)  /navscore/candidates, /navscore/selection

The shipped scorers predict EC from the candidate and the context alone (no previous-trajectory input),
so the composition needs no memory of earlier selections; the realised EC of the driven picks is computed
offline from the recorded previous selections of each log (``navscore eval-bag``).

Startup errors (exit status 2, one ``cannot start: ...`` line): a missing or corrupt checkpoint, one trained
on another planner or reading another context width than the planner's, an unknown composition or device,
``device:=cuda`` without CUDA, a parameter out of range, a bad topic name, or a parameter this node does not
declare (``ros/common.py::declare``, ``refuse_unknown_parameters``). A pool that cannot be scored (NaN or
wrong-shaped trajectories, an empty pool, a planner without a scorer, another context width) is logged as one
warning naming the scene and the reason, counted, and skipped; the node keeps serving. Counts (received,
selected, skipped by reason, dropped: pools lost before this node took them, seen from the publisher's
sequence numbers and warned) are logged at exit (``ros/common.py::run_node``).

Run: ``make run NODE=scorer_node`` or ``ros2 run navscore_ros scorer_node --ros-args -p planner:=mf8``.
"""

from __future__ import annotations

import time

import numpy as np
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Path
from navscore_msgs.msg import CandidatePool, Selection
from rclpy.node import Node
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from navscore_ros.names import CANDIDATES_TOPIC, SELECTION_MARKERS_TOPIC, SELECTION_PATH_TOPIC, SELECTION_TOPIC
from navscore_ros.ros import common, convert

BUILT_IN = ("dd20", "mf8")


def _composition_check(node: Node, value: str) -> str | None:
    """'' (the checkpoint's own) or one of the scorer's compositions."""
    from navscore_ros.core.scorer.compose import COMPOSITIONS  # imports torch, as _load does next anyway

    return common.one_of("", *COMPOSITIONS)(node, value)


class ScorerNode(Node):
    def __init__(self):
        super().__init__("scorer_node")
        checkpoint = str(common.declare(self, "checkpoint", "", "scorer checkpoint ('' = shipped per planner)"))
        planner = str(common.declare(self, "planner", "", "the pools' planner ('' = the checkpoint's)"))
        composition = str(common.declare(self, "composition", "", "epdms | epdms_no_ec ('' = checkpoint's)",
                                         _composition_check))
        device = str(common.declare(self, "device", "cpu", "cpu | cuda | auto", common.torch_device))
        self.markers = bool(common.declare(self, "markers", True, "publish Path + MarkerArray"))
        self.markers_period_s = 1.0 / float(common.declare(self, "markers_max_hz", 10.0,
                                                           "max rate of Path + MarkerArray", common.above(0)))
        threads = int(common.declare(self, "threads", 1, "torch CPU threads (0 = default)", common.torch_threads))
        self._markers_at = 0.0
        self.stats_json = str(common.declare(self, "stats_json", "", "write counts here at exit"))
        in_topic = str(common.declare(self, "input_topic", CANDIDATES_TOPIC, "candidate pool topic",
                                      common.topic_name))
        out_topic = str(common.declare(self, "output_topic", SELECTION_TOPIC, "selection topic", common.topic_name))
        common.refuse_unknown_parameters(self)
        common.set_torch_threads(threads)
        self.scorers = self._load(checkpoint, planner, composition or None, device)
        self.counts = common.Counts("scorer_node", ("received", "selected"))
        self.latency_ms: list[float] = []
        self.publisher = self.create_publisher(Selection, out_topic, common.reliable_qos(10))
        if self.markers:
            self.path_pub = self.create_publisher(Path, SELECTION_PATH_TOPIC, common.reliable_qos(10))
            self.marker_pub = self.create_publisher(MarkerArray, SELECTION_MARKERS_TOPIC, common.reliable_qos(10))
        self.subscription = common.subscribe_counted(self, self.counts, CandidatePool, in_topic, self._on_pool,
                                                     common.reliable_qos(10))
        loaded = ", ".join(f"{p}: {s.checkpoint_id} ({s.composition})" for p, s in self.scorers.items())
        self.get_logger().info(f"scorer for {loaded}: {in_topic} -> {out_topic}")

    def _load(self, checkpoint: str, planner: str, composition: str | None, device: str) -> dict:
        """{planner: PoolScorer}: one checkpoint, or the shipped scorer of every built-in planner."""
        from navscore_ros.core.planners.learned import pick_device
        from navscore_ros.core.scorer.runtime import PoolScorer

        try:
            dev = str(pick_device(device))  # CUDA availability: checked by common.torch_device
            if checkpoint:
                scorer = PoolScorer.load(checkpoint, planner or None, composition, dev)
                return {scorer.planner or planner or "": scorer}
            if planner and planner not in BUILT_IN:
                raise ValueError(f"no shipped scorer for planner {planner!r} (have {', '.join(BUILT_IN)}): "
                                 "set parameter 'checkpoint'")
            return {p: PoolScorer.shipped(p, composition, dev) for p in ([planner] if planner else BUILT_IN)}
        except (ValueError, RuntimeError, OSError) as exc:
            raise common.NodeStartupError(str(exc)) from None

    def _on_pool(self, msg) -> None:
        start = time.perf_counter()
        token = getattr(msg, "scene_token", "?")
        try:
            pool = convert.msg_to_pool(msg)
        except Exception as exc:  # NaN, wrong lengths, empty pool, ...: log, count, keep serving
            self.counts.skip("invalid pool")
            common.log_bad_request(self, f"skipping pool of scene {token!r}", exc)
            return
        scorer = self.scorers.get(pool.planner, self.scorers.get(""))
        if scorer is None:
            self.counts.skip("no scorer for planner")
            self.get_logger().warning(f"skipping pool of scene {token!r}: no scorer for planner {pool.planner!r} "
                                      f"(have {', '.join(self.scorers)})")
            return
        try:
            selection = scorer.select(pool)
        except ValueError as exc:  # ScorerInputError (context width, planner) or a model-side shape error
            self.counts.skip(getattr(exc, "reason", "cannot score"))
            common.log_bad_request(self, f"skipping pool of scene {token!r}", exc)
            return
        stamp_us = msg.header.stamp.sec * 1_000_000 + msg.header.stamp.nanosec // 1000
        self.publisher.publish(convert.selection_to_msg(selection, timestamp_us=stamp_us))
        self.latency_ms.append((time.perf_counter() - start) * 1e3)
        self.counts.add("selected")
        if self.markers and time.monotonic() - self._markers_at >= self.markers_period_s:
            self._markers_at = time.monotonic()
            self.path_pub.publish(path_msg(selection, msg.header))
            self.marker_pub.publish(markers_msg(pool, selection, msg.header))

    def destroy_node(self):
        if self.stats_json:  # the counts line itself is logged by common.run_node
            lat = np.asarray(self.latency_ms)
            pct = {f"p{q}_ms": round(float(np.percentile(lat, q)), 3) for q in (50, 99)} if lat.size else {}
            self.counts.write_json(self.stats_json, latency=pct,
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
    return common.run_node(ScorerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
