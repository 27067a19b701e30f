"""planner_node: a frozen planner on ROS: ``/navscore/scene`` in, ``/navscore/candidates`` out.

Parameters (``--ros-args -p name:=value`` or ``--params-file config/planners.yaml``): :class:`PlannerParams`.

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

from dataclasses import dataclass

from navscore_msgs.msg import CandidatePool, Scene
from rclpy.node import Node

from navscore_ros.core.planners import LoggedPoolPlanner, PlannerCheckpointError, PlannerInputError, load_planner
from navscore_ros.foundation.compute import set_cpu_threads
from navscore_ros.ros import counting, errors, lifecycle, params, qos
from navscore_ros.ros.messages import rclpy_factory
from navscore_ros.wire import mapping
from navscore_ros.wire.names import CANDIDATES_TOPIC, SCENE_TOPIC


@dataclass(frozen=True)
class PlannerParams:
    # dd20 | mf8: the built-in learned planners; logged: replay recorded pools (``pools``)
    profile: str = params.param("dd20", "dd20 | mf8 | logged", params.one_of("dd20", "mf8", "logged"))
    # built-in planners ('' = the shipped checkpoints/planners/<profile>.pt)
    checkpoint: str = params.param("", "checkpoint path ('' = shipped)")
    # cpu | cuda | cuda:N | auto (CUDA when present); cuda without CUDA is a startup error
    device: str = params.param("cpu", "cpu | cuda | auto", params.torch_device)
    # the built-in planners' network: auto = ONNX Runtime on the CPU, torch on CUDA (core/inference.py)
    engine: str = params.param("", "auto | onnx | torch ('' = auto or $NAVSCORE_ENGINE)", params.inference_engine)
    # CPU threads of torch and numpy's BLAS: 1 is fastest in a graph of several processes on few cores
    threads: int = params.param(1, "torch + BLAS CPU threads (0 = default)", params.torch_threads)
    # logged: a bag (with /navscore/candidates) or an .npz dump of the recorded pools
    pools: str = params.param("", "logged: bag or .npz with recorded pools")
    # logged: which planner's pools, when the source holds several ('' = the only one)
    pool_planner: str = params.param("", "logged: planner name to replay")
    input_topic: str = params.param(SCENE_TOPIC, "scene topic", params.topic_name)
    output_topic: str = params.param(CANDIDATES_TOPIC, "candidate pool topic", params.topic_name)


class PlannerNode(Node):
    def __init__(self):
        super().__init__("planner_node")
        self.params = p = params.declare_all(self, PlannerParams)
        set_cpu_threads(p.threads)
        self.planner = self._load_planner()
        self.counts = counting.Counts("planner_node", ("received", "published"))
        self.publisher = self.create_publisher(CandidatePool, p.output_topic, qos.reliable_qos(10))
        self.subscription = counting.subscribe_counted(self, self.counts, Scene, p.input_topic, self._on_scene,
                                                       qos.reliable_qos(10))
        self.get_logger().info(f"planner {self.planner.name!r} ({self.planner.num_proposals} proposals, "
                               f"{self.planner.context_dim}-wide context): {p.input_topic} -> {p.output_topic}")

    def _load_planner(self):
        p = self.params
        try:
            if p.profile == "logged":
                if not p.pools:
                    raise errors.NodeStartupError("profile 'logged' needs parameter 'pools' (a bag or .npz)")
                planner_name = p.pool_planner or None
                if p.pools.endswith(".npz"):
                    return LoggedPoolPlanner.from_npz(p.pools, planner_name)
                return LoggedPoolPlanner.from_bag(p.pools, planner_name)
            # core.planners.load_planner imports torch (core.planners.learned) only now
            return load_planner(p.checkpoint or None, p.profile, p.device, engine=p.engine or None)
        except (PlannerCheckpointError, PlannerInputError, ValueError, RuntimeError) as exc:
            if isinstance(exc, errors.NodeStartupError):
                raise
            raise errors.NodeStartupError(str(exc)) from None

    def _on_scene(self, msg) -> None:
        token = getattr(msg, "token", "?")
        try:
            scene = mapping.msg_to_scene(msg)
        except Exception as exc:  # a bad scene must not stop the node: log it and keep serving
            self.counts.skip("invalid scene")
            lifecycle.log_bad_request(self, f"skipping scene {token!r}", exc)
            return
        try:
            pool = self.planner.propose(scene)
            out = mapping.pool_to_msg(pool, rclpy_factory(), timestamp_us=scene.timestamp_us)
        except Exception as exc:  # e.g. no recorded pool for this token: log it and keep serving
            self.counts.skip("cannot plan")
            lifecycle.log_bad_request(self, f"skipping scene {token!r}", exc)
            return
        self.publisher.publish(out)
        self.counts.add("published")
        self.get_logger().debug(f"planned scene {scene.token}")


def main(args: list[str] | None = None) -> int:
    return lifecycle.run_node(PlannerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
