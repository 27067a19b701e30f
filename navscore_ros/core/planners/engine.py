"""The built-in planners' inference engines: one featurised scene (+ its noise) in, one pool out.

:func:`scene_network` returns the function ``LearnedPlanner.infer`` runs per scene,
``(features of one scene, noise (1, N, K, 3)) -> (trajectories (1, N, 8, 3), scores (1, N), context (1, T, D))``
float32, for the chosen engine (core/inference.py): torch runs the model, ONNX Runtime runs the model's
forward exported from the checkpoint (cached under its sha256). Shapes are fixed (one scene, T = the
FeatureSpec's token slots, N proposals), so the graph is the model's own forward traced as it is. The
generation noise is drawn outside the graph, from the scene token as before (``learned.scene_noise``),
so both engines plan from the same noise and give the same pools within float32 rounding.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor, nn

from navscore_ros.core.inference import build_graph, check_agreement, export_onnx, graph_metadata
from navscore_ros.core.planners.features import SceneFeatures

FEATURES = tuple(SceneFeatures.__dataclass_fields__)  # ego, route, agents, agents_mask, polygons, polygons_mask, route_rollout
OUTPUTS = ("trajectories", "scores", "context")

SceneNetwork = Callable[[dict[str, np.ndarray], np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


class SceneGraph(nn.Module):
    """A planner model with positional inputs (the features in :data:`FEATURES` order, then the noise) and
    the confidence softmax inside: the graph that is exported."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, *inputs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        features = dict(zip(FEATURES, inputs[:-1], strict=True))
        traj, logits, context = self.model(features, inputs[-1])
        return traj, torch.softmax(logits, dim=-1), context


def torch_scene_network(model: nn.Module, device: torch.device | str = "cpu") -> SceneNetwork:
    graph = SceneGraph(model)

    def run(features: dict[str, np.ndarray], noise: np.ndarray):
        with torch.no_grad():
            inputs = [torch.from_numpy(np.ascontiguousarray(features[k])).to(device) for k in FEATURES]
            outs = graph(*inputs, torch.from_numpy(noise).to(device))
        return tuple(t.float().cpu().numpy() for t in outs)

    return run


def probe_inputs(model: nn.Module, seed: int = 0) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Fixed random features of one scene (about half the agent and polygon slots padded) and noise."""
    rng = np.random.default_rng(seed)
    spec = model.cfg.features
    k, p = spec.max_agents, spec.max_polygons
    features = {
        "ego": rng.standard_normal((1, spec.ego_dim)),
        "route": rng.standard_normal((1, spec.route_dim)),
        "agents": rng.standard_normal((1, k, spec.agent_dim)),
        "agents_mask": rng.random((1, k)) < 0.5,
        "polygons": rng.standard_normal((1, p, spec.polygon_dim)),
        "polygons_mask": rng.random((1, p)) < 0.5,
        "route_rollout": np.cumsum(rng.random((1, 8, 3)) * [3.0, 0.3, 0.02], axis=1),
    }
    features = {name: a if a.dtype == bool else a.astype(np.float32) for name, a in features.items()}
    noise = rng.standard_normal(model.noise_shape(1)).astype(np.float32)
    return features, noise


def onnx_scene_network(model: nn.Module, checkpoint_sha256: str | None) -> tuple[SceneNetwork, object]:
    """The model's forward exported from ``model`` (on the CPU), on ONNX Runtime (one thread), and its
    :class:`~navscore_ros.core.inference.Graph`; cached under ``checkpoint_sha256`` (None: not cached)."""
    if next(model.parameters()).device.type != "cpu":
        raise ValueError("the onnx engine exports a CPU model")
    reference = torch_scene_network(model)
    kind = f"planner-{model.cfg.profile}"

    def export(path) -> None:
        features, noise = probe_inputs(model)
        inputs = tuple(torch.from_numpy(features[k]) for k in FEATURES) + (torch.from_numpy(noise),)
        export_onnx(SceneGraph(model), inputs, path, [*FEATURES, "noise"], list(OUTPUTS),
                    metadata=graph_metadata(kind, checkpoint_sha256))

    def check(graph) -> None:
        for seed in (0, 1):
            features, noise = probe_inputs(model, seed)
            check_agreement(graph.run({**features, "noise": noise}), list(reference(features, noise)), f"{kind} graph")

    graph = build_graph(kind, checkpoint_sha256, export, check)

    def run(features: dict[str, np.ndarray], noise: np.ndarray):
        return tuple(graph.run({**features, "noise": noise}))

    return run, graph
