"""labeler_node: NAVSIM simulation + EPDMS labels as a ROS 2 service.

Serves ``navscore_msgs/srv/LabelCandidates`` on ``/navscore/label_candidates``: a scene and N candidate
trajectories in; one ``SubScores`` per trajectory (NaN = undefined) and the simulated states (row-major
N x 41 x 11, NAVSIM StateIndex columns) out. The work is ``navscore_ros.core.labeling.label``; this node
only converts messages.

Request ``previous_states``: the previous frame's simulated states for EC, N*41*11 values (paired by
index) or 41*11 (one rollout for all), or empty (EC NaN); finite and within the physical bounds of
``core.metric.score.STATE_BOUNDS`` (positions 2 km, heading 100 rad, speed 70 m/s, acceleration 100 m/s^2,
...). Scene and trajectories are validated by the core (``core/scene.py``: headings within 100 rad,
coordinates, speeds, accelerations within their bounds).

A bad request (scene or trajectories that fail validation, wrong previous_states size or a value beyond
its bound, an error inside the labeler) is answered ``success=false`` with a message naming the scene and
field; the node logs one warning and keeps serving. Counts (requests received, answered, rejected by exception type) are logged
at exit.

Parameters: :class:`LabelerParams` (a service name ROS refuses, or a parameter this node does not declare,
is one ``cannot start: ...`` line and exit status 2).
Run: ``make run NODE=labeler_node`` (or ``ros2 run navscore_ros labeler_node``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from navscore_msgs.srv import LabelCandidates
from rclpy.node import Node

from navscore_ros.core import labeling
from navscore_ros.core.metric.score import check_states
from navscore_ros.core.scene import SIM_STEPS
from navscore_ros.ros import counting, lifecycle, params
from navscore_ros.ros.messages import labels_to_subscores
from navscore_ros.wire import mapping
from navscore_ros.wire.names import LABEL_SERVICE

STATE_DIM = 11


@dataclass(frozen=True)
class LabelerParams:
    service: str = params.param(LABEL_SERVICE, "service name", params.service_name)


class LabelerNode(Node):
    def __init__(self):
        super().__init__("labeler_node")
        self._label = labeling.label
        self.params = params.declare_all(self, LabelerParams)
        labeling.warm_up()  # the compiled kernels load now, not during the first request
        self.counts = counting.Counts("labeler_node", ("received", "answered"))
        self.create_service(LabelCandidates, self.params.service, self._serve)
        self.get_logger().info(f"serving LabelCandidates on {self.params.service}")

    def _serve(self, request, response):
        token = request.scene.token or "<empty>"
        self.counts.add("received")
        try:
            scene = mapping.msg_to_scene(request.scene)
            trajs = mapping.msgs_to_trajectories(request.trajectories, token, "trajectories")
            if len(trajs) == 0:
                raise ValueError(f"scene {token!r}: field 'trajectories': empty request")
            prev = np.asarray(request.previous_states, np.float64)
            previous = None
            if prev.size == len(trajs) * SIM_STEPS * STATE_DIM:
                previous = prev.reshape(len(trajs), SIM_STEPS, STATE_DIM)
            elif prev.size == SIM_STEPS * STATE_DIM:
                previous = prev.reshape(SIM_STEPS, STATE_DIM)
            elif prev.size:
                raise ValueError(f"scene {token!r}: field 'previous_states': {prev.size} values, expected "
                                 f"{len(trajs)}*{SIM_STEPS}*{STATE_DIM}, {SIM_STEPS}*{STATE_DIM} or none")
            if previous is not None:  # finite and within the physical bounds (metric.score.STATE_BOUNDS)
                check_states(token, previous, "previous_states", len(trajs))
            labels = self._label(scene, trajs, previous=previous)
            response.scores = labels_to_subscores(labels)
            response.simulated_states = np.ascontiguousarray(labels.states, np.float64).ravel()
            response.success = True
            response.message = f"labeled {len(trajs)} trajectories"
            self.counts.add("answered")
        except Exception as exc:  # answer every failure and keep serving
            response.scores = []
            response.simulated_states = np.zeros(0)
            response.success = False
            response.message = lifecycle.log_bad_request(self, f"LabelCandidates for scene {token!r} rejected", exc)
            self.counts.skip(f"rejected ({type(exc).__name__})")
        return response


def main(args: list[str] | None = None) -> int:
    return lifecycle.run_node(LabelerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
