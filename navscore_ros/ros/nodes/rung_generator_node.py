"""rung_generator_node: the rung generator (paper §4, Algorithm 1) as a ROS 2 service.

Serves ``navscore_msgs/srv/GenerateRungs`` on ``/navscore/generate_rungs``: a scene and its planner pool
in, the designed rungs out (design, 0-based index, target and achieved margin, delta, masked flag and
reason, trajectory, EPDMS labels). The work is ``navscore_ros.core.rungs.generate_rungs``; this node only
converts messages and reads parameters.

Parameters (``--ros-args -p name:=value``): :class:`RungParams`.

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

from dataclasses import dataclass, replace
from pathlib import Path

from navscore_msgs.msg import Rung
from navscore_msgs.srv import GenerateRungs
from rclpy.node import Node

from navscore_ros.core import rungs
from navscore_ros.ros import counting, errors, lifecycle, params
from navscore_ros.ros.messages import labels_to_subscores, rclpy_factory
from navscore_ros.wire import mapping
from navscore_ros.wire.names import RUNGS_SERVICE


def _n_grid_check(_node: Node, value: int) -> str | None:
    """0 (the config's) or a grid of at least 2 magnitudes (what RungConfig accepts)."""
    return None if value == 0 or value >= 2 else f"must be 0 (the config's) or >= 2, got {value}"


@dataclass(frozen=True)
class RungParams:
    # the rung config YAML ('' = the package's config/rungs.yaml)
    config: str = params.param("", "rung config YAML ('' = config/rungs.yaml)")
    evaluator: str = params.param("", "'' = config | sim | identity", params.one_of("", "sim", "identity"))
    # N_Delta trial magnitudes (0 = the config's, else >= 2)
    n_grid: int = params.param(0, "0 = config; N_Delta trial magnitudes", _n_grid_check)
    n_bisect: int = params.param(-1, "-1 = config; bisection iterations", params.at_least(-1, "-1 = the config's"))
    # label the emitted rungs with labeling.label (one call per request)
    label: bool = params.param(True, "label emitted rungs (EPDMS sub-scores)")
    service: str = params.param(RUNGS_SERVICE, "service name", params.service_name)


class RungGeneratorNode(Node):
    def __init__(self):
        super().__init__("rung_generator_node")
        self.params = p = params.declare_all(self, RungParams)
        from navscore_ros.core.labeling import warm_up

        warm_up()  # the labeler's compiled kernels load now, not during the first request
        path = Path(p.config) if p.config else rungs.DEFAULT_CONFIG_PATH  # checkout's, else the installed one
        try:
            cfg = rungs.load_config(path)
            overrides = {}
            if p.evaluator:
                overrides["evaluator"] = p.evaluator
            if p.n_grid > 0:
                overrides["n_grid"] = p.n_grid
            if p.n_bisect >= 0:
                overrides["n_bisect"] = p.n_bisect
            self.cfg = replace(cfg, **overrides) if overrides else cfg
        except (OSError, ValueError) as exc:
            raise errors.NodeStartupError(f"rung config {path}: {exc}") from None
        self.service = self.create_service(GenerateRungs, p.service, self._on_request)
        self.counts = counting.Counts("rung_generator_node", ("received", "answered"))
        self.get_logger().info(f"serving GenerateRungs on {p.service} (config {path}, evaluator "
                               f"{self.cfg.evaluator}, n_grid {self.cfg.n_grid}, n_bisect {self.cfg.n_bisect})")

    def _on_request(self, request, response):
        token = getattr(request.scene, "token", "?")
        self.counts.add("received")
        try:
            scene = mapping.msg_to_scene(request.scene)
            pool = mapping.msg_to_pool(request.pool)
            designs = tuple(request.designs) or None
            # the pool itself, not its trajectories: generate_rungs rejects a pool of another scene
            result = rungs.generate_rungs(scene, pool, self.cfg, designs=designs, label=self.params.label)
            response.rungs = self._to_msgs(result)
        except Exception as exc:  # a bad request must not stop the node: answer it and keep serving
            self.counts.skip(f"rejected ({type(exc).__name__})")
            response.rungs = []
            response.success = False
            response.message = lifecycle.log_bad_request(self, f"GenerateRungs for scene {token!r} rejected", exc)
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
        emitted_labels = labels_to_subscores(result.labels) if result.labels is not None else []
        out, j = [], 0
        for rung in result.rungs:
            if result.labels is not None and not rung.masked:
                labels = emitted_labels[j]
                j += 1
            else:
                labels = mapping.subscores_to_msg({}, rclpy_factory(), "")
            out.append(Rung(
                design=rung.design, index=int(rung.index), target_margin=float(rung.target_margin),
                achieved_margin=float(rung.achieved_margin), delta=float(rung.delta), masked=bool(rung.masked),
                reason=rung.reason, trajectory=mapping.trajectories_to_msgs(rclpy_factory(), rung.trajectory[None])[0],
                labels=labels,
            ))
        return out


def main(args: list[str] | None = None) -> int:
    return lifecycle.run_node(RungGeneratorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

