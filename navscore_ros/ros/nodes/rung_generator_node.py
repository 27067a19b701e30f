"""rung_generator_node: the rung generator (paper §4, Algorithm 1) as a ROS 2 service.

Serves ``navscore_msgs/srv/GenerateRungs`` on ``/navscore/generate_rungs``: a scene and its planner pool
in, the designed rungs out (design, 0-based index, target and achieved margin, delta, masked flag and
reason, trajectory, EPDMS labels). The work is ``navscore_ros.core.rungs.generate_rungs``; this node only
converts messages and reads parameters.

Parameters (``--ros-args -p name:=value``):

    config      (str)   rung config YAML ('' = the package's config/rungs.yaml)
    evaluator   (str)   '' = the config's; sim | identity
    n_grid      (int)   0 = the config's; N_Delta trial magnitudes (else >= 2)
    n_bisect    (int)   -1 = the config's; bisection iterations (else >= 0)
    label       (bool)  true: label the emitted rungs with labeling.label (one call per request)
    service     (str)   default /navscore/generate_rungs

Request ``designs``: any of lateral, longitudinal, random_lateral, random_longitudinal; empty = the
config's ``designs``. Masked rungs carry the human trajectory, NaN delta / achieved margin and NaN labels.

A bad request (scene or pool that fails validation, including values beyond the physical bounds of
``core/scene.py`` such as a heading beyond 100 rad; a pool of another scene: its ``scene_token`` is not
the scene's, or its ``scene_sha256``, when given, is not the checksum of this scene's content; no human
trajectory, empty pool, NaN poses, unknown design) is answered ``success=false``
with a message naming the scene and field; the node logs one warning and keeps serving. A bad config, a parameter out of range,
a bad service name or a parameter this node does not declare is a startup error (one ``cannot start:
...`` line, exit status 2). Counts (requests received, answered, rejected by exception type) are
logged at exit.

Run: ``make run NODE=rung_generator_node`` (or ``ros2 run navscore_ros rung_generator_node``).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from navscore_msgs.msg import Rung
from navscore_msgs.srv import GenerateRungs
from rclpy.node import Node

from navscore_ros.core import rungs
from navscore_ros.names import RUNGS_SERVICE
from navscore_ros.ros import common, convert


def _n_grid_check(_node: Node, value: int) -> str | None:
    """0 (the config's) or a grid of at least 2 magnitudes (what RungConfig accepts)."""
    return None if value == 0 or value >= 2 else f"must be 0 (the config's) or >= 2, got {value}"


class RungGeneratorNode(Node):
    def __init__(self):
        super().__init__("rung_generator_node")
        config = str(common.declare(self, "config", "", "rung config YAML ('' = config/rungs.yaml)"))
        evaluator = str(common.declare(self, "evaluator", "", "'' = config | sim | identity",
                                       common.one_of("", "sim", "identity")))
        n_grid = int(common.declare(self, "n_grid", 0, "0 = config; N_Delta trial magnitudes", _n_grid_check))
        n_bisect = int(common.declare(self, "n_bisect", -1, "-1 = config; bisection iterations",
                                      common.at_least(-1, "-1 = the config's")))
        self.label = bool(common.declare(self, "label", True, "label emitted rungs (EPDMS sub-scores)"))
        service = str(common.declare(self, "service", RUNGS_SERVICE, "service name", common.service_name))
        common.refuse_unknown_parameters(self)
        from navscore_ros.core.labeling import warm_up

        warm_up()  # the labeler's compiled kernels load now, not during the first request
        path = Path(config) if config else rungs.DEFAULT_CONFIG_PATH  # checkout's, else the installed one
        try:
            cfg = rungs.load_config(path)
            overrides = {}
            if evaluator:
                overrides["evaluator"] = evaluator
            if n_grid > 0:
                overrides["n_grid"] = n_grid
            if n_bisect >= 0:
                overrides["n_bisect"] = n_bisect
            self.cfg = replace(cfg, **overrides) if overrides else cfg
        except (OSError, ValueError) as exc:
            raise common.NodeStartupError(f"rung config {path}: {exc}") from None
        self.service = self.create_service(GenerateRungs, service, self._on_request)
        self.counts = common.Counts("rung_generator_node", ("received", "answered"))
        self.get_logger().info(f"serving GenerateRungs on {service} (config {path}, evaluator "
                               f"{self.cfg.evaluator}, n_grid {self.cfg.n_grid}, n_bisect {self.cfg.n_bisect})")

    def _on_request(self, request, response):
        token = getattr(request.scene, "token", "?")
        self.counts.add("received")
        try:
            scene = convert.msg_to_scene(request.scene)
            pool = convert.msg_to_pool(request.pool)
            designs = tuple(request.designs) or None
            # the pool itself, not its trajectories: generate_rungs rejects a pool of another scene
            result = rungs.generate_rungs(scene, pool, self.cfg, designs=designs, label=self.label)
            response.rungs = self._to_msgs(result)
        except Exception as exc:  # a bad request must not stop the node: answer it and keep serving
            self.counts.skip(f"rejected ({type(exc).__name__})")
            response.rungs = []
            response.success = False
            response.message = common.log_bad_request(self, f"GenerateRungs for scene {token!r} rejected", exc)
            return response
        emitted = len(result.emitted)
        response.success = True
        response.message = (f"scene {scene.token!r}: {emitted} of {len(result.rungs)} rungs emitted, "
                            f"R = {result.headroom:.2f} m, {result.simulations} simulations")
        self.counts.add("answered")
        self.get_logger().debug(response.message)
        return response

    @staticmethod
    def _to_msgs(result) -> list:
        """The rungs as ``Rung`` messages; emitted rungs carry their labels (in ``emitted`` order), masked
        ones (and all, with ``label`` false) NaN sub-scores."""
        emitted_labels = convert.labels_to_subscores(result.labels) if result.labels is not None else []
        out, j = [], 0
        for rung in result.rungs:
            if result.labels is not None and not rung.masked:
                labels = emitted_labels[j]
                j += 1
            else:
                labels = convert.subscores_to_msg({}, "")
            out.append(Rung(
                design=rung.design, index=int(rung.index), target_margin=float(rung.target_margin),
                achieved_margin=float(rung.achieved_margin), delta=float(rung.delta), masked=bool(rung.masked),
                reason=rung.reason, trajectory=convert.trajectories_to_msgs(rung.trajectory[None])[0],
                labels=labels,
            ))
        return out


def main(args: list[str] | None = None) -> int:
    return common.run_node(RungGeneratorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

