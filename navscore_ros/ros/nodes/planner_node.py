"""planner_node: a frozen planner on ROS: ``/navscore/scene`` in, ``/navscore/candidates`` out.

Parameters (``--ros-args -p name:=value`` or ``--params-file config/planners.yaml``):

    profile       (str)  dd20 | mf8 (built-in learned planners) | logged (replay recorded pools)
    checkpoint    (str)  built-in planners: checkpoint path ('' = the shipped checkpoints/planners/<profile>.pt)
    device        (str)  cpu | cuda | cuda:N | auto (CUDA when present); cuda without CUDA: a startup error
    engine        (str)  built-in planners' network: auto (ONNX Runtime on the CPU, torch on CUDA) | onnx | torch
                         ('' = auto, or ``$NAVSCORE_ENGINE``; core/inference.py)
    threads       (int)  CPU threads of torch and of numpy's BLAS (default 1: fastest in a graph of several
                         processes on few cores; 0 = their defaults)
    pools         (str)  logged: bag (with /navscore/candidates) or .npz dump with the recorded pools
    pool_planner  (str)  logged: which planner's pools, when the source holds several ('' = the only one)
    input_topic   (str)  default /navscore/scene; output_topic (str) default /navscore/candidates

Behaviour: each Scene message is converted, planned on, and answered with one CandidatePool message (same
header stamp as the scene). A missing, corrupt or incompatible checkpoint (or pool source), an unknown profile
or device, a bad topic name or a parameter this node does not declare is a clear startup error (one ``cannot
start: ...`` line, exit status 2). A scene that fails conversion/validation, or that the planner cannot plan
on (e.g. no recorded pool for its token), is logged as one warning and skipped; the node keeps serving. Counts
(received, published, skipped by reason, dropped: scenes lost before this node took them, seen from the
publisher's sequence numbers and warned) are logged at exit.

Run: ``make run NODE=planner_node ARGS="--ros-args -p profile:=dd20"``.
"""

from __future__ import annotations

from navscore_msgs.msg import CandidatePool, Scene
from rclpy.node import Node

from navscore_ros.core.planners import LoggedPoolPlanner, PlannerCheckpointError, PlannerInputError, load_planner
from navscore_ros.foundation.compute import set_cpu_threads
from navscore_ros.names import CANDIDATES_TOPIC, SCENE_TOPIC
from navscore_ros.ros import common, convert


class PlannerNode(Node):
    def __init__(self):
        super().__init__("planner_node")
        self.profile = str(common.declare(self, "profile", "dd20", "dd20 | mf8 | logged",
                                          common.one_of("dd20", "mf8", "logged")))
        self.checkpoint = str(common.declare(self, "checkpoint", "", "checkpoint path ('' = shipped)"))
        self.device = str(common.declare(self, "device", "cpu", "cpu | cuda | auto", common.torch_device))
        self.engine = str(common.declare(self, "engine", "", "auto | onnx | torch ('' = auto or $NAVSCORE_ENGINE)",
                                         common.inference_engine))
        threads = int(common.declare(self, "threads", 1, "torch + BLAS CPU threads (0 = default)", common.torch_threads))
        self.pools = str(common.declare(self, "pools", "", "logged: bag or .npz with recorded pools"))
        self.pool_planner = str(common.declare(self, "pool_planner", "", "logged: planner name to replay"))
        in_topic = str(common.declare(self, "input_topic", SCENE_TOPIC, "scene topic", common.topic_name))
        out_topic = str(common.declare(self, "output_topic", CANDIDATES_TOPIC, "candidate pool topic",
                                       common.topic_name))
        common.refuse_unknown_parameters(self)
        set_cpu_threads(threads)
        self.planner = self._load_planner()
        self.counts = common.Counts("planner_node", ("received", "published"))
        self.publisher = self.create_publisher(CandidatePool, out_topic, common.reliable_qos(10))
        self.subscription = common.subscribe_counted(self, self.counts, Scene, in_topic, self._on_scene,
                                                     common.reliable_qos(10))
        self.get_logger().info(f"planner {self.planner.name!r} ({self.planner.num_proposals} proposals, "
                               f"{self.planner.context_dim}-wide context): {in_topic} -> {out_topic}")

    def _load_planner(self):
        try:
            if self.profile == "logged":
                if not self.pools:
                    raise common.NodeStartupError("profile 'logged' needs parameter 'pools' (a bag or .npz)")
                planner_name = self.pool_planner or None
                if self.pools.endswith(".npz"):
                    return LoggedPoolPlanner.from_npz(self.pools, planner_name)
                return LoggedPoolPlanner.from_bag(self.pools, planner_name)
            # core.planners.load_planner imports torch (core.planners.learned) only now
            return load_planner(self.checkpoint or None, self.profile, self.device, engine=self.engine or None)
        except (PlannerCheckpointError, PlannerInputError, ValueError, RuntimeError) as exc:
            if isinstance(exc, common.NodeStartupError):
                raise
            raise common.NodeStartupError(str(exc)) from None

    def _on_scene(self, msg) -> None:
        token = getattr(msg, "token", "?")
        try:
            scene = convert.msg_to_scene(msg)
        except Exception as exc:  # a bad scene must not stop the node: log it and keep serving
            self.counts.skip("invalid scene")
            common.log_bad_request(self, f"skipping scene {token!r}", exc)
            return
        try:
            pool = self.planner.propose(scene)
            out = convert.pool_to_msg(pool, timestamp_us=scene.timestamp_us)
        except Exception as exc:  # e.g. no recorded pool for this token: log it and keep serving
            self.counts.skip("cannot plan")
            common.log_bad_request(self, f"skipping scene {token!r}", exc)
            return
        self.publisher.publish(out)
        self.counts.add("published")
        self.get_logger().debug(f"planned scene {scene.token}")


def main(args: list[str] | None = None) -> int:
    return common.run_node(PlannerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
