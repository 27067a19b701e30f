"""The scorer's inference engines: one pool in, the nine predictions out (what ``runtime.predict_pool`` runs).

:class:`PoolGraph` is the scorer's forward for ONE pool whose candidates are all real, written for export:
the same function as :meth:`Scorer.probabilities` on a batch of one, with the arithmetic rearranged where
it is exact in real numbers:

- the context arrives without its padded tokens (:func:`real_tokens`): a key masked with -inf has weight
  exactly 0, so dropping it changes nothing but the work;
- the trajectory normalisation is folded into the first embedding layer, every LayerNorm's affine part
  into the linear map it feeds, the attention scale 1/sqrt(head width) into the query projections;
- the three layers' cross-attention keys and values are one matmul, and heads are split once per layer.

What is left is plain ONNX (MatMul, Add, LayerNormalization, Softmax, Gelu, reshapes), about half the nodes
of the model's own forward exported. :func:`pool_network` returns the function ``(trajectories (N, 8, 3),
context (T, D)) -> (N, 9) float64`` of the chosen engine: torch runs the model's own forward (training's),
ONNX Runtime runs the exported PoolGraph of the checkpoint (cached under its sha256, core/inference.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navscore_ros.core.inference import build_graph, cached_network, check_agreement, export_onnx, graph_metadata
from navscore_ros.core.scorer.model import POSES, TRAJ_DIM, C, Scorer, context_mask

PoolNetwork = Callable[[np.ndarray, np.ndarray], np.ndarray]


def real_tokens(context: np.ndarray) -> np.ndarray:
    """The context (T, D) without its padded (all-zero) tokens; token 0 alone when every token is padded
    (the model's null token: it keeps token 0 as the only key then)."""
    real = np.any(context != 0, axis=1)
    return np.ascontiguousarray(context[real] if real.any() else context[:1])


class PoolGraph(nn.Module):
    """One pool through the nine networks: (N, 8, 3) trajectories, (T, D) real context tokens -> (N, 9)
    probabilities. Built from a :class:`Scorer`'s weights (copied, rearranged as the module docstring says)."""

    def __init__(self, model: Scorer):
        super().__init__()
        cfg = model.cfg
        self.width, self.heads, self.layers = cfg.width, cfg.heads, cfg.layers
        self.head_dim = cfg.width // cfg.heads
        sd = {k: v.detach().to("cpu", torch.float32).clone() for k, v in model.state_dict().items()}
        scale = 1.0 / math.sqrt(self.head_dim)

        def linear(name: str, norm: str | None = None, query_columns: int = 0) -> None:
            """Register ``name``'s weight (C, d_in, d_out) and bias (C, 1, d_out), the LayerNorm ``norm``
            before it folded in: (LN(x) * g + b) W + c = LN(x) (g W) + (b W + c)."""
            w, b = sd[f"{name}.weight"], sd[f"{name}.bias"]
            if norm is not None:
                g, beta = sd[f"{norm}.weight"], sd[f"{norm}.bias"]
                w, b = g[:, :, None] * w, torch.einsum("cw,cwo->co", beta, w) + b
            if query_columns:
                w, b = w.clone(), b.clone()
                w[..., :query_columns] *= scale
                b[..., :query_columns] *= scale
            self._add(name, w, b)

        # (x - mean) / std, then embed.fc1: x (W1 / std) + (b1 - (mean / std) W1)
        mean, std = sd["traj_mean"], sd["traj_std"]
        w1 = sd["embed.fc1.weight"]
        self._add("embed.fc1", w1 / std[None, :, None],
                  sd["embed.fc1.bias"] - torch.einsum("d,cdo->co", mean / std, w1))
        linear("embed.fc2")
        linear("context_proj")
        for i in range(cfg.layers):
            p = f"layers.{i}."
            linear(p + "self_qkv", p + "norm1", query_columns=cfg.width)
            linear(p + "self_out")
            linear(p + "cross_q", p + "norm2", query_columns=cfg.width)
            linear(p + "cross_out")
            linear(p + "ffn.fc1", p + "norm3")
            linear(p + "ffn.fc2")
        self._add("cross_kv", torch.cat([sd[f"layers.{i}.cross_kv.weight"] for i in range(cfg.layers)], -1),
                  torch.cat([sd[f"layers.{i}.cross_kv.bias"] for i in range(cfg.layers)], -1))
        linear("head.fc1", "norm")
        linear("head.fc2")

    def _add(self, name: str, weight: Tensor, bias: Tensor) -> None:
        key = name.replace(".", "_")
        self.register_buffer(key + "_w", weight.contiguous())
        self.register_buffer(key + "_b", bias[:, None].contiguous())

    def _linear(self, name: str, x: Tensor) -> Tensor:
        key = name.replace(".", "_")
        return torch.matmul(x, getattr(self, key + "_w")) + getattr(self, key + "_b")

    def _norm(self, x: Tensor) -> Tensor:
        return F.layer_norm(x, (self.width,))

    def _split(self, x: Tensor, parts: int) -> tuple[Tensor, ...]:
        """(C, L, parts*W) -> parts tensors (C, heads, L, head_dim)."""
        x = x.reshape(C, x.shape[1], parts * self.heads, self.head_dim).transpose(1, 2)
        return x.split(self.heads, dim=1)

    def _attend(self, q: Tensor, k: Tensor, v: Tensor) -> Tensor:
        """Queries pre-scaled; -> (C, L, W)."""
        out = torch.matmul(torch.softmax(torch.matmul(q, k.transpose(-1, -2)), dim=-1), v)
        return out.transpose(1, 2).reshape(C, out.shape[2], self.width)

    def forward(self, trajectories: Tensor, context: Tensor) -> Tensor:
        n = trajectories.shape[0]
        x = self._linear("embed.fc2", F.gelu(self._linear("embed.fc1", trajectories.reshape(n, TRAJ_DIM))))
        kv = self._split(self._linear("cross_kv", self._linear("context_proj", context)), 2 * self.layers)
        for i in range(self.layers):
            p = f"layers.{i}."
            q, k, v = self._split(self._linear(p + "self_qkv", self._norm(x)), 3)
            x = x + self._linear(p + "self_out", self._attend(q, k, v))
            (q,) = self._split(self._linear(p + "cross_q", self._norm(x)), 1)
            x = x + self._linear(p + "cross_out", self._attend(q, kv[2 * i], kv[2 * i + 1]))
            x = x + self._linear(p + "ffn.fc2", F.gelu(self._linear(p + "ffn.fc1", self._norm(x))))
        logits = self._linear("head.fc2", F.gelu(self._linear("head.fc1", self._norm(x))))  # (C, N, 1)
        return torch.sigmoid(logits.reshape(C, n).transpose(0, 1))


def torch_pool_network(model: Scorer, device: str | torch.device = "cpu") -> PoolNetwork:
    """The model's own forward on one pool (batch of one, every candidate real)."""

    def run(traj: np.ndarray, context: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            t = torch.from_numpy(traj)[None].to(device)
            c = torch.from_numpy(context)[None].to(device)
            mask = torch.ones(t.shape[:2], dtype=torch.bool, device=device)
            return model.probabilities(t, mask, c, context_mask(c))[0].double().cpu().numpy()

    return run


def _probe(cfg, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A fixed pool of 13 candidates and a context of 42 tokens, 9 of them padding."""
    rng = np.random.default_rng(seed)
    traj = (rng.standard_normal((13, POSES, 3)) * [8.0, 2.0, 0.2]).astype(np.float32)
    context = rng.standard_normal((42, cfg.context_dim)).astype(np.float32)
    context[-9:] = 0.0
    return traj, context


def onnx_pool_network(model: Scorer, checkpoint_sha256: str | None) -> tuple[PoolNetwork, object]:
    """The exported PoolGraph of ``model`` on ONNX Runtime (one thread) and its :class:`~navscore_ros.core.
    inference.Graph`; cached under ``checkpoint_sha256`` (None: exported in memory, not cached)."""
    if next(model.parameters()).device.type != "cpu":
        raise ValueError("the onnx engine exports a CPU model")
    reference = torch_pool_network(model)

    def export(path):
        graph = PoolGraph(model).eval()
        traj, context = _probe(model.cfg)
        export_onnx(graph, (torch.from_numpy(traj), torch.from_numpy(real_tokens(context))), path,
                    ["trajectories", "context"], ["probabilities"],
                    {"trajectories": {0: "candidates"}, "context": {0: "tokens"}, "probabilities": {0: "candidates"}},
                    graph_metadata("scorer", checkpoint_sha256))

    def check(graph) -> None:
        for seed, n in ((0, 13), (1, 1)):
            traj, context = _probe(model.cfg, seed)
            traj = traj[:n]
            got = graph.run({"trajectories": traj, "context": real_tokens(context)})
            check_agreement(got, [reference(traj, context)], "scorer graph")

    graph = build_graph("scorer", checkpoint_sha256, export, check)

    def run(traj: np.ndarray, context: np.ndarray) -> np.ndarray:
        out = graph.run({"trajectories": traj, "context": real_tokens(context)})[0]
        return out.astype(np.float64)

    return run, graph


def pool_network(model: Scorer, device: str | torch.device = "cpu", engine: str | None = None) -> PoolNetwork:
    """The function one pool runs through: ``(trajectories (N, 8, 3) float32, context (T, D) float32) ->
    predictions (N, 9) float64``. ``engine`` (core/inference.py: auto | torch | onnx, None = the default):
    "auto" is ONNX Runtime for a CPU model loaded from a checkpoint (:func:`~navscore_ros.core.scorer.model.
    load_scorer` records its sha256), torch otherwise (on CUDA, and for a model being trained). Built once
    per model and engine (the model keeps it; a model whose weights changed since gets a new one)."""
    sha = model.checkpoint_sha256
    return cached_network(model.runtime_cache, engine, device, model, sha,
                          lambda name: torch_pool_network(model, device) if name == "torch"
                          else onnx_pool_network(model, sha)[0])
